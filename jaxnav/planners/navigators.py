"""The non-learning navigators by name, each as ``(env, policy)`` for ``evaluation.evaluate_policy``:
what ``eval.py --planner NAME`` evaluates and ``benchmarks.generalization --methods`` compares the
learners with (SPEC §8: every learner is measured against the planners on the same maps).

- ``belief_planner``: steers at the waypoint of the route on its own occupancy belief (issue 16;
  ``planners.belief_planner``); the env is wrapped in ``belief.BeliefEnv`` with a route belief.
- ``known_map_planner``: the same with the true map's route (``PlanConfig.known_map``): the
  known-map ablation, exploring's cost removed.
- ``value_iteration``: the VI oracle (``planners.vi_planner``): the cost-to-go of the whole true
  map, planned per step (it sees the map).
- ``thermal``: the infrared wall follower of thesis §6.3 (``planners.reactive``): the rays only.
- ``pf_mode``, ``pf_qmdp``, ``pf_greedy``: the known map, an unknown pose (issue 17; thesis §4.2.2,
  §4.4.2): Monte Carlo localization and the VI cost-to-go of the known map, acting on the
  estimate's pose (exploring until localized), on QMDP over the particles, or on the estimate from
  the first step (``planners.localized``); the env is wrapped in ``localized.PFNavEnv``. Options
  (``make``'s keywords): ``particles``, ``prior`` ("uniform": an unknown start, or "known"),
  ``kidnap_at``, ``p_kidnap``.
"""
from __future__ import annotations

from typing import Callable

NAVIGATORS = ("belief_planner", "known_map_planner", "value_iteration", "thermal", "pf_mode", "pf_qmdp", "pf_greedy")
POSE_BELIEF = ("pf_mode", "pf_qmdp", "pf_greedy")  # the navigators that localize (the others read the true pose)


def make(name: str, env, params, **options) -> tuple[object, Callable]:
    """``(env to roll out, policy(obs [N, ...], state [N]) -> actions [N])`` of navigator ``name`` on
    the plain ``NavEnv`` ``env`` with ``params``; a name outside ``NAVIGATORS`` is refused by name.
    ``options``: the ``POSE_BELIEF`` navigators' (``localized.PFNavEnv``'s keywords); refused for
    the others."""
    from jaxnav import belief
    from jaxnav.planners import belief_planner, reactive
    from jaxnav.planners.vi_planner import VIPlanner

    if name in POSE_BELIEF:
        from jaxnav.planners import localized

        penv = localized.PFNavEnv(env, params, **options)
        return penv, localized.make_policy(penv, params, name[3:])
    if name in NAVIGATORS and options:
        raise ValueError(f"planner={name!r} reads the true pose: options {sorted(options)} are for "
                         f"{', '.join(map(repr, POSE_BELIEF))}")
    if name in ("belief_planner", "known_map_planner"):
        benv = belief.BeliefEnv(env, plan=belief.PlanConfig(known_map=name == "known_map_planner"), params=params)
        return benv, belief_planner.make_policy(benv, params)
    if name == "value_iteration":
        planner = VIPlanner(env, params)
        return env, (lambda obs, st: planner.policy(planner.plan(st.map))(obs, st))
    if name == "thermal":
        return env, reactive.make_policy(params)
    raise ValueError(f"planner={name!r}: allowed values are {', '.join(map(repr, NAVIGATORS))}")
