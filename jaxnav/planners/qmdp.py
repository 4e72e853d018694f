"""Acting on a pose belief (issue 17 item 4; thesis §4.2.2, the belief MDP of eq. 4.23–4.25): the
most-likely-state rule and QMDP, on the value-iteration cost-to-go of the known map.

``q_table`` gives Q(s, a) (metres, a cost) for every state s of the pose POMDP
(``jaxnav.localization``: free cell × heading bin) and each of the env's 8 actions: from the state's
representative pose (cell centre, bin centre) the noise-free motion of eq. 5.12 gives the next pose
p', and ``Q = step + cost_to_go(V, p')`` (``vi_planner.cost_to_go`` on V of ``dp.value_iteration``
over the planning grid) plus ``blocked_penalty`` when p' lies on a blocked or unreachable planning
cell and ``collision_penalty`` when the move from the representative pose collides for a robot grown
by ``pose_slack`` (any pose of the state; a swept-disc test, ``world.swept_collision``, or an end
clearance ≤ d_col + ``clearance_margin`` steps), plus
``turn_tiebreak`` × |turn| — the score of ``vi_planner.planner_action`` for each state.

- **QMDP** (``qmdp_action``): a = argmin_a Σ_s f(s) Q(s, a) — eq. 4.23's expected cost
  (``localization.expected_value``) of each action, as if the state became known after one step.
- **Most likely state** (``mode_action``): a = argmin_a Q(argmax f, a).
- **Explore until localized**: with a uniform heading prior every action has about the same
  expected cost, so while the belief's position spread (``Localizer.spread``) exceeds
  ``explore_spread`` metres the robot explores instead: the forward action whose swept path from
  the sensed points (``world.step_clearance`` over ``explore_steps`` steps) is the most open.
- Both rules are shielded by the readings (the robot's own sensors, not the belief): an action whose
  one-step swept clearance from the sensed points is ≤ d_col + margin costs ``shield_penalty`` more.

Readings ``z`` are the env's 9 ray readings in metres (thesis layout; ``sensors.require_thesis_rays``).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from jaxnav import geometry, sensors, world
from jaxnav.checks import checker
from jaxnav.localization import Localizer, PoseModel, expected_value
from jaxnav.planners.vi_planner import cost_to_go
from jaxnav.types import ACTION_B, NUM_ACTIONS, Discs


@dataclasses.dataclass(frozen=True)
class QMDPConfig:
    """Acting rules on a pose belief.

    rule: ``"qmdp"`` (argmin of the expected Q) or ``"mode"`` (Q of the most likely state).
    explore_spread: explore while the belief's position spread exceeds this (m); inf = never.
    explore_steps: look-ahead of the explore rule's clearance (step lengths).
    collision_penalty: added cost (m) in Q of a move that collides from a state's representative pose.
    blocked_penalty: added cost (m) in Q of a move that ends on a blocked planning cell (inflated,
      physically free: ``cost_to_go`` stays finite next to reachable cells).
      Both are moderate on purpose: the representative pose of a state near a wall collides where
      the true pose need not, and a large penalty on a little belief mass makes QMDP back off and
      oscillate; the hard safety net is the shield.
    shield_penalty: added cost (m) of an action whose swept path comes within d_col + margin of a
      point the robot senses (``world.step_clearance``): pose-free, so it holds whatever the belief.
    clearance_margin: safety margin over d_col, in step lengths (as ``vi_planner``).
    pose_slack: how far (m) the true pose may be from a state's representative pose: Q's collision
      test grows the robot by it. None = half the state cell's diagonal (the farthest a pose in the
      cell can be from its centre).
    turn_tiebreak: cost per radian turned (breaks ties toward straight moves).
    """

    rule: str = "qmdp"
    explore_spread: float = 2.0
    explore_steps: float = 3.0
    collision_penalty: float = 10.0
    blocked_penalty: float = 2.0
    shield_penalty: float = 1e3
    clearance_margin: float = 0.05
    pose_slack: float | None = None
    turn_tiebreak: float = 1e-3

    def validate(self) -> "QMDPConfig":
        need = checker(self, "QMDPConfig.")
        need(self.rule in ("qmdp", "mode"), "rule", "'qmdp', 'mode'")
        for name in ("explore_spread", "explore_steps", "collision_penalty", "blocked_penalty", "shield_penalty"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and v > 0, name, "floats > 0")
        need(self.pose_slack is None or (isinstance(self.pose_slack, (int, float)) and self.pose_slack >= 0),
             "pose_slack", "None or floats >= 0")
        for name in ("clearance_margin", "turn_tiebreak"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and v >= 0, name, "floats >= 0")
        return self


def q_table(loc: Localizer, model: PoseModel, v: jax.Array, cfg: QMDPConfig = QMDPConfig()) -> jax.Array:
    """Q(s, a) [8, n_headings, H, W] (m) on map ``model.map`` with cost-to-go ``v`` [H, W] (m, +inf
    where unreachable); see the module docstring. jit/vmap over maps."""
    p = loc.params
    m = model.map
    h, w = model.free.shape
    x, y = loc.centres((h, w))
    centre = jnp.stack(jnp.broadcast_arrays(x, y), -1).reshape(-1, 2)  # [HW, 2]
    res = float(p.resolution)
    slack = 0.5 * math.sqrt(2.0) * loc.cell if cfg.pose_slack is None else float(cfg.pose_slack)
    grown = p.replace(robot_radius=p.robot_radius + slack)  # any pose of the state, not only its centre
    margin = p.d_col + cfg.clearance_margin * p.step_length
    dummy = Discs(pos=jnp.zeros((0, 2)), vel=jnp.zeros((0, 2)), radius=jnp.zeros((0,)), active=jnp.zeros((0,), bool))

    def one_pose(a, theta, o):
        th = world.wrap_angle(theta + world.TURNS[a])
        nxt = o + world.STEP_SIGN[a] * p.step_length * geometry.unit(th)
        ctg = cost_to_go(v, nxt, res)
        cell = jnp.clip(jnp.floor(nxt[::-1] / res).astype(jnp.int32), 0, jnp.array([h - 1, w - 1]))
        blocked = ~jnp.isfinite(v[cell[0], cell[1]]) | ~jnp.isfinite(ctg)
        collide = (world.clearance(nxt, m, dummy, grown) <= margin) | world.swept_collision(o, nxt, m, grown)
        return (p.step_length + jnp.where(jnp.isfinite(ctg), ctg, 0.0) + cfg.blocked_penalty * blocked
                + cfg.collision_penalty * collide + cfg.turn_tiebreak * jnp.abs(world.TURNS[a]))

    def per_action(a):
        return jax.vmap(lambda th: jax.vmap(lambda o: one_pose(a, th, o))(centre).reshape(h, w))(loc.headings)

    return jax.lax.map(per_action, jnp.arange(NUM_ACTIONS))


def shield_cost(z: jax.Array, params, cfg: QMDPConfig = QMDPConfig()) -> jax.Array:
    """``shield_penalty`` [8] for each action whose one-step swept path comes within d_col +
    margin of a sensed point (``world.step_clearance``), else 0."""
    clear = world.step_clearance(z, params)
    return jnp.where(clear <= params.d_col + cfg.clearance_margin * params.step_length, cfg.shield_penalty, 0.0)


def explore_action(z: jax.Array, params, cfg: QMDPConfig = QMDPConfig()) -> jax.Array:
    """The action whose swept path of ``explore_steps`` steps from the sensed points is the most open,
    among those the shield lets through (B only when every forward action is shielded; ties: the
    smallest turn, then the lowest index)."""
    clear = jnp.minimum(world.step_clearance(z, params, cfg.explore_steps), 2.0 * params.max_range)  # [8], inf = open
    back = jnp.zeros((NUM_ACTIONS,)).at[ACTION_B].set(0.5 * cfg.shield_penalty)
    score = shield_cost(z, params, cfg) + back - clear + 1e-3 * jnp.abs(world.TURNS)
    return jnp.argmin(score).astype(jnp.int32)


def qmdp_action(loc: Localizer, q: jax.Array, f: jax.Array, z: jax.Array, cfg: QMDPConfig = QMDPConfig()) -> jax.Array:
    """The action of belief ``f`` [n_headings, H, W] with readings ``z`` [9] (m): QMDP or the
    most-likely-state rule (``cfg.rule``), shielded by the readings, exploring while the belief is
    spread (module docstring)."""
    sensors.require_thesis_rays(loc.params, "qmdp_action")
    if cfg.rule == "qmdp":
        cost = expected_value(f, q)  # [8]: eq. 4.23 with R = -Q
    else:
        n, h, w = f.shape
        k, r, c = jnp.unravel_index(jnp.argmax(f), (n, h, w))
        cost = q[:, k, r, c]
    cost = cost + shield_cost(z, loc.params, cfg)
    a = jnp.argmin(cost).astype(jnp.int32)
    return jnp.where(loc.spread(f) > cfg.explore_spread, explore_action(z, loc.params, cfg), a)
