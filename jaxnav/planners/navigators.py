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
"""
from __future__ import annotations

from typing import Callable

NAVIGATORS = ("belief_planner", "known_map_planner", "value_iteration", "thermal")


def make(name: str, env, params) -> tuple[object, Callable]:
    """``(env to roll out, policy(obs [N, ...], state [N]) -> actions [N])`` of navigator ``name`` on
    the plain ``NavEnv`` ``env`` with ``params``; a name outside ``NAVIGATORS`` is refused by name."""
    from jaxnav import belief
    from jaxnav.planners import belief_planner, reactive
    from jaxnav.planners.vi_planner import VIPlanner

    if name in ("belief_planner", "known_map_planner"):
        benv = belief.BeliefEnv(env, plan=belief.PlanConfig(known_map=name == "known_map_planner"), params=params)
        return benv, belief_planner.make_policy(benv, params)
    if name == "value_iteration":
        planner = VIPlanner(env, params)
        return env, (lambda obs, st: planner.policy(planner.plan(st.map))(obs, st))
    if name == "thermal":
        return env, reactive.make_policy(params)
    raise ValueError(f"planner={name!r}: allowed values are {', '.join(map(repr, NAVIGATORS))}")
