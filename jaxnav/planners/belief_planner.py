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
are never read. Stateless: the memory is the belief in the env state.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp

from jaxnav import belief as bl
from jaxnav import geometry, world
from jaxnav.checks import checker
from jaxnav.sensors import require_thesis_rays
from jaxnav.types import NUM_RAYS, EnvParams



@dataclass(frozen=True)
class BeliefPlannerConfig:
    """How the belief planner steers at its waypoint (see the module docstring)."""

    safety_distance: float = 0.25
    """clearance (m, rim) a step keeps from every point this step's rays hit"""
    safety_steps: float = 1.5
    """look-ahead of that check, in step lengths"""
    belief_margin: float = 0.1
    """clearance (m, rim) the swept step keeps from the belief's occupied cells"""
    turn_tiebreak: float = 0.05
    """metres of score per radian of turn (prefers straight moves on ties)"""

    def validate(self) -> "BeliefPlannerConfig":
        need = checker(self, "BeliefPlannerConfig.")
        need(self.safety_distance >= 0, "safety_distance", ">= 0")
        need(self.safety_steps > 0, "safety_steps", "> 0")
        need(self.belief_margin >= 0, "belief_margin", ">= 0")
        need(self.turn_tiebreak >= 0, "turn_tiebreak", ">= 0")
        return self


_NEAR = jnp.array([(a, b) for a in range(-2, 3) for b in range(-2, 3)], jnp.int32)  # [25, 2]


def belief_blocked(benv: bl.BeliefEnv, state, a: jax.Array, b: jax.Array, radius: float) -> jax.Array:
    """Whether the disc of ``radius`` swept along a -> b (a step of at most one cell) touches a cell the
    belief holds occupied: the exact swept-disc test (``geometry.swept_disc_boxes``) against the
    5 x 5 cells around the step's midpoint."""
    lay = benv.layout(state.env.map.shape)
    res = benv.geo.resolution
    mid = 0.5 * (a + b)
    c = jnp.floor(mid[::-1] / res).astype(jnp.int32)[None, :] + _NEAR  # [25, 2] (row, col)
    occ = bl.logodds_at(state.belief, c, state.env.time, lay, benv.cfg, benv.ev) > 0
    lo = c[:, ::-1].astype(jnp.float32) * res
    boxes = jnp.concatenate([lo, lo + res], axis=1).T  # [4, 25]
    hit, _ = geometry.swept_disc_boxes(a, b, boxes, occ, radius)
    return jnp.any(hit)


def act(benv: bl.BeliefEnv, obs: jax.Array, state, params: EnvParams, cfg: BeliefPlannerConfig) -> jax.Array:
    """One robot's action (unbatched ``BeliefState``)."""
    wp = state.plan.waypoint
    pos, theta = state.env.pos, state.env.theta
    heading = world.wrap_angle(theta + world.TURNS)
    nxt = pos[None, :] + (world.STEP_SIGN * params.step_length)[:, None] * geometry.unit(heading)  # [8, 2]
    score = jnp.linalg.norm(nxt - wp[None, :], axis=-1) + cfg.turn_tiebreak * jnp.abs(world.TURNS)
    room = world.step_clearance(obs[:NUM_RAYS] * params.max_range, params, cfg.safety_steps)  # [8]
    mem = jax.vmap(lambda q: belief_blocked(benv, state, pos, q, params.robot_radius + cfg.belief_margin))(nxt)
    safe = (room >= cfg.safety_distance) & ~mem
    a = jnp.argmin(jnp.where(safe, score, jnp.inf))
    return jnp.where(jnp.any(safe), a, jnp.argmax(room)).astype(jnp.int32)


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
