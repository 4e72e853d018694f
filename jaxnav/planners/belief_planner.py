"""The belief planner (issue 16, item 3): a non-learning navigator on what the robot has sensed.

It runs on a ``belief.BeliefEnv`` with a route belief (``PlanConfig``): each step the env folds
the rays into the occupancy belief, relaxes the coarse distance field a few sweeps and picks the
guidance waypoint (the farthest point of the belief path in line of sight, with hysteresis;
``jaxnav/belief.py``). The policy steers at that waypoint: among the 8 actions it takes the one
whose predicted pose (the noise-free motion of eq. 5.12) is nearest the waypoint, plus
``turn_tiebreak`` x |turn| (rad), among the actions that are safe by what the robot sensed:

- the swept step keeps ``safety_distance`` (m, rim) from every point this step's rays hit
  (``world.step_clearance`` over ``safety_steps`` step lengths, as ``follower``'s swerve);
- the swept step keeps ``belief_margin`` (m, rim) from every cell the belief holds occupied (the
  memory of earlier rays: what lies between this step's rays, e.g. a wall's end face);

If no action is safe, the one with the most room by the rays. The map's true clearance and grid
are never read. Stateless: the memory is the belief in the env state. The steering and the
safety test live in ``jaxnav.guided`` (``steer``, ``sensed_safe``): the guided env's shield
uses the same ones for the learners.
"""
from __future__ import annotations

from typing import Callable

import jax

from jaxnav import belief as bl
from jaxnav.guided import SteerConfig, steer
from jaxnav.sensors import require_thesis_rays
from jaxnav.types import EnvParams



BeliefPlannerConfig = SteerConfig  # how the planner steers at its waypoint (jaxnav.guided.SteerConfig)


def act(benv: bl.BeliefEnv, obs: jax.Array, state, params: EnvParams, cfg: BeliefPlannerConfig) -> jax.Array:
    """One robot's action (unbatched ``BeliefState``): ``guided.steer``."""
    return steer(benv, obs, state, params, cfg)


def make_policy(benv: bl.BeliefEnv, params: EnvParams, cfg: BeliefPlannerConfig = BeliefPlannerConfig()) -> Callable:
    """Env policy ``(obs [N, 20], BeliefState [N]) -> actions [N]`` for ``benv`` (a ``BeliefEnv``
    with a route belief)."""
    cfg = cfg.validate()
    require_thesis_rays(params, "belief_planner.make_policy")
    if benv.plan_cfg is None:
        raise ValueError("belief_planner.make_policy needs a BeliefEnv with a route belief: plan=PlanConfig() "
                         "(allowed values: a PlanConfig)")

    def policy(obs, state):
        return jax.vmap(lambda o, s: act(benv, o, s, params, cfg))(obs, state)

    return policy
