"""The value-iteration planner: the oracle row of every comparison (SPEC §2 ``value_iteration``).

It sees the whole map. ``VIPlanner.plan`` solves the grid MDP of each map by value iteration
(``planners/dp.py``, thesis Alg. 4.2); ``planner_action`` drives the env's robot on it: among
the 8 env actions it takes the one whose predicted next pose (the noise-free motion model of
eq. 5.12) does not collide and has the lowest cost-to-go, read off V by a local continuous
extension (``cost_to_go``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav import geometry, world
from jaxnav.grid import planning_grid, world_to_cell
from jaxnav.planners.dp import DPConfig, value_iteration

_INF = float("inf")
_OFFSETS = jnp.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)], jnp.int32)  # [9, 2]


def cost_to_go(v: jax.Array, p: jax.Array, resolution: float) -> jax.Array:
    """Cost-to-go (m) of a point ``p`` = (x, y) metres from a cell value grid ``v`` [H, W]:
    min over the 3×3 cells c around p's cell of V(c) + |p − centre(c)|.

    At a cell centre this is V itself (a cell's best move leads to a neighbour whose centre is
    exactly the move cost away), between centres it falls at rate 1 toward the next cell of an
    optimal path, and it is finite next to the reachable cells even where V is +inf.
    """
    h, w = v.shape
    rc = world_to_cell(p, resolution)[None, :] + _OFFSETS  # [9, 2] (row, col)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w)
    rcc = jnp.clip(rc, 0, jnp.array([h - 1, w - 1]))
    centre = (rcc[:, ::-1].astype(jnp.float32) + 0.5) * resolution  # (x, y)
    val = v[rcc[:, 0], rcc[:, 1]] + jnp.linalg.norm(centre - p[None, :], axis=-1)
    return jnp.min(jnp.where(inside, val, _INF))


def planner_action(v_legs: jax.Array, state, params, clearance_margin: float = 0.05,
                   blocked_penalty: float = 1e4, turn_tiebreak: float = 1e-3) -> jax.Array:
    """The oracle's action for one robot: among the 8 env actions, the one whose predicted pose
    (noise-free eq. 5.12 motion) keeps a clearance > d_col + ``clearance_margin`` × step length
    from the boxes, the border and the moving discs where they will be after the step
    (``world.move_discs``, as the env moves them), and has the lowest ``cost_to_go`` on V of the
    current leg (``v_legs`` [legs, H, W]: leg 0 = to the goal, leg 1 = back to the start in
    round-trip mode), plus one step length (all actions move one step, so it only matters for the
    ordering with the penalties). A pose whose cell is blocked or unreachable on the planning grid
    costs ``blocked_penalty`` more (inflated cells are physically free, so the robot may cross
    them, but only when nothing else does); ``turn_tiebreak`` × |turn| (rad) breaks ties toward
    straight moves. If every action collides, the one with the largest clearance. Pure; vmap over
    robots.
    """
    legs = v_legs.shape[0]
    v = v_legs[jnp.clip(state.leg, 0, legs - 1)]
    res = params.resolution
    theta = world.wrap_angle(state.theta + world.TURNS)  # [8]
    pos = state.pos[None, :] + (world.STEP_SIGN * params.step_length)[:, None] * geometry.unit(theta)  # [8, 2]
    discs = world.move_discs(state.discs, state.map, params) if state.discs.pos.shape[0] else state.discs
    clear = jax.vmap(world.clearance, in_axes=(0, None, None, None))(pos, state.map, discs, params)
    ctg = jax.vmap(lambda p: cost_to_go(v, p, res))(pos)
    h, w = v.shape
    cell = jnp.clip(jnp.floor(pos[:, ::-1] / res).astype(jnp.int32), 0, jnp.array([h - 1, w - 1]))  # (row, col)
    blocked = ~jnp.isfinite(v[cell[:, 0], cell[:, 1]])
    score = (params.step_length + ctg + jnp.where(blocked, blocked_penalty, 0.0)
             + turn_tiebreak * jnp.abs(world.TURNS))
    ok = clear > params.d_col + clearance_margin * params.step_length
    score = jnp.where(ok, score, _INF)
    a = jnp.argmin(score)
    return jnp.where(jnp.isfinite(score[a]), a, jnp.argmax(clear)).astype(jnp.int32)


class VIPlanner:
    """Value-iteration planner for an env (the oracle: it sees the whole map).

    ``V = planner.plan(maps)`` — maps batched [N] (``state.map``) — gives V [N, legs, H, W]
    (metres, deterministic ``cfg`` values; legs = 2 in round-trip mode: to the goal and back to
    the start); ``planner.policy(V)`` is a ``policy(obs [N, obs_size], env_state [N]) -> actions [N]``
    for ``evaluation.rollout``. The robot does not use the safe-state rule: the oracle drives
    every step.
    """

    def __init__(self, env, params, cfg: DPConfig = DPConfig(), clearance_margin: float = 0.05):
        """``clearance_margin``: safety margin over d_col, in step lengths (see ``planner_action``)."""
        self.env = env
        self.params = params
        self.cfg = cfg.validate()
        self.clearance_margin = float(clearance_margin)

    def plan_one(self, m) -> jax.Array:
        p = self.params
        targets = [m.goal, m.start] if p.round_trip else [m.goal]
        out = []
        for t in targets:
            free, tc, _ = planning_grid(m, p.resolution, p.robot_radius, t)
            out.append(value_iteration(free, tc, self.cfg, p.resolution)[0])
        return jnp.stack(out)

    def plan(self, maps) -> jax.Array:
        return jax.vmap(self.plan_one)(maps)

    def policy(self, v: jax.Array):
        params, margin = self.params, self.clearance_margin

        def act(obs, env_state):
            return jax.vmap(lambda vv, s: planner_action(vv, s, params, margin))(v, env_state)

        return act
