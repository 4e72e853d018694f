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

For maps too large for the Q table (8 × n_headings × H × W), ``particle_action`` acts on a particle
belief: Q of the estimate's pose (``pose_q``) or QMDP over a sample of the particles, with a shield
that also sees the walls between adjacent hits (``wall_clearance``; benchmarks/localization.py
``--full-size``).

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
    localized_mass: ``particle_action``'s localized test: the particles' weight within
      ``explore_spread`` m of the estimate must reach this share (the particles' spread itself is
      dominated by a few far ones: a kidnap term's injected poses, a second mode of 5%).
    lookahead_penalty: ``particle_action``'s added cost (m) of an action whose path, continued a
      second step the same way, would come within d_col + margin of what the robot senses (the walls
      between rays included): one step short of a wall, every action of eq. 5.12 (turns of 30-60°,
      then a 1 m step) may collide, so the robot should not walk head-on into one.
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
    localized_mass: float = 0.5
    lookahead_penalty: float = 20.0

    def validate(self) -> "QMDPConfig":
        need = checker(self, "QMDPConfig.")
        need(self.rule in ("qmdp", "mode"), "rule", "'qmdp', 'mode'")
        for name in ("explore_spread", "explore_steps", "collision_penalty", "blocked_penalty", "shield_penalty",
                     "lookahead_penalty"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and v > 0, name, "floats > 0")
        need(self.pose_slack is None or (isinstance(self.pose_slack, (int, float)) and self.pose_slack >= 0),
             "pose_slack", "None or floats >= 0")
        need(isinstance(self.localized_mass, (int, float)) and 0.0 < self.localized_mass <= 1.0, "localized_mass",
             "floats in (0, 1]")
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
    slack = 0.5 * math.sqrt(2.0) * loc.cell if cfg.pose_slack is None else float(cfg.pose_slack)
    grown = p.replace(robot_radius=p.robot_radius + slack)  # any pose of the state, not only its centre
    margin = p.d_col + cfg.clearance_margin * p.step_length

    def per_action(a):
        one = lambda th, o: _move_cost(p, m, v, a, th, o, cfg, grown, margin, True)
        return jax.vmap(lambda th: jax.vmap(lambda o: one(th, o))(centre).reshape(h, w))(loc.headings)

    return jax.lax.map(per_action, jnp.arange(NUM_ACTIONS))


def step_position(o: jax.Array, theta: jax.Array, a, params) -> jax.Array:
    """The position after action ``a`` from the pose (o, theta): eq. 5.12's noise-free step."""
    return o + world.STEP_SIGN[a] * params.step_length * geometry.unit(world.wrap_angle(theta + world.TURNS[a]))


def sample_indices(weight: jax.Array, samples: int) -> jax.Array:
    """Indices [samples] of a particle belief's weights [P] by a deterministic systematic pass
    (pointers (i + ½) / M into their CDF): the sample ``particle_action``'s QMDP rule averages over."""
    cdf = jnp.cumsum(weight)
    ptr = (jnp.arange(samples, dtype=jnp.float32) + 0.5) / samples * cdf[-1]
    return jnp.minimum(jnp.searchsorted(cdf, ptr, side="right"), weight.shape[0] - 1)


def _move_cost(p, m, v, a, theta, o, cfg: QMDPConfig, grown, margin, collision_test: bool):
    """Q of action ``a`` from the pose (o, theta): one noise-free step, then the cost-to-go, the
    blocked-cell and (``collision_test``) swept-collision penalties and the turn tie-break."""
    res = float(p.resolution)
    h, w = v.shape
    nxt = step_position(o, theta, a, p)
    ctg = cost_to_go(v, nxt, res)
    cell = jnp.clip(jnp.floor(nxt[::-1] / res).astype(jnp.int32), 0, jnp.array([h - 1, w - 1]))
    blocked = ~jnp.isfinite(v[cell[0], cell[1]]) | ~jnp.isfinite(ctg)
    q = (p.step_length + jnp.where(jnp.isfinite(ctg), ctg, 0.0) + cfg.blocked_penalty * blocked
         + cfg.turn_tiebreak * jnp.abs(world.TURNS[a]))
    if collision_test:
        dummy = Discs(pos=jnp.zeros((0, 2)), vel=jnp.zeros((0, 2)), radius=jnp.zeros((0,)), active=jnp.zeros((0,), bool))
        collide = (world.clearance(nxt, m, dummy, grown) <= margin) | world.swept_collision(o, nxt, m, grown)
        q = q + cfg.collision_penalty * collide
    return q


def pose_q(params, m, v: jax.Array, pos: jax.Array, theta: jax.Array, cfg: QMDPConfig = QMDPConfig(),
           collision_test: bool = True) -> jax.Array:
    """Q(pose, a) [8] (m) of one continuous pose on map ``m`` with cost-to-go ``v`` [H, W]: what
    ``q_table`` gives a state's representative pose, here for any pose (a particle, an estimate). The
    collision test grows the robot by ``cfg.pose_slack`` (None: 0, a pose is not a cell);
    ``collision_test=False`` keeps only the blocked-cell penalty of the planning grid (cheap: no box
    distances)."""
    slack = 0.0 if cfg.pose_slack is None else float(cfg.pose_slack)
    grown = params.replace(robot_radius=params.robot_radius + slack)
    margin = params.d_col + cfg.clearance_margin * params.step_length
    return jax.vmap(lambda a: _move_cost(params, m, v, a, theta, pos, cfg, grown, margin, collision_test))(
        jnp.arange(NUM_ACTIONS))


def particle_action(params, m, v: jax.Array, parts, z: jax.Array, cfg: QMDPConfig = QMDPConfig(), samples: int = 256,
                    collision_test: bool = False, extra_blocked: jax.Array | None = None) -> jax.Array:
    """The action of a particle belief (``localization.Particles``) with readings ``z`` [9] (m), for
    maps too large for ``q_table`` (8 × n_headings × H × W: 36 M entries a robot on 250 × 250).

    ``cfg.rule == "qmdp"``: a = argmin_a (1/M) Σ_i Q(x_i, a) over M = ``samples`` particles drawn
    from the weights by a deterministic systematic pass (pointers (i + ½)/M into their CDF): QMDP
    with the belief's sample in place of the state sum; ``collision_test`` (default off: M × 8 box
    distance sets a step) adds the swept-collision penalty, otherwise a next pose on a blocked
    planning cell (the grid inflated by the robot's radius) carries ``blocked_penalty``.
    ``"mode"``: Q of the estimate's pose (``localization.particle_estimate``, the densest 3 × 3-cell
    window), with the collision test. Both are shielded by the readings (``wall_clearance``: the
    sensed points and the walls between adjacent hits; ``extra_blocked`` [8], e.g. from a memory
    of earlier readings, shields more actions), take B only when every forward action is
    shielded (as the explore rule), avoid a step that a second one the same way would turn into a
    collision (``lookahead_penalty``) and explore until localized:
    while less than ``cfg.localized_mass`` of the weight lies within ``cfg.explore_spread`` m of the
    estimate (the particle version of ``qmdp_action``'s spread test, robust to a few far particles)."""
    from jaxnav.localization import particle_estimate, particle_localized

    sensors.require_thesis_rays(params, "particle_action")
    res = float(params.resolution)
    pos, theta = particle_estimate(parts, v.shape, res)
    localized = particle_localized(parts, v.shape, res, cfg.explore_spread, cfg.localized_mass)
    if cfg.rule == "qmdp":
        idx = sample_indices(parts.weight, samples)
        q = jax.vmap(lambda o, t: pose_q(params, m, v, o, t, cfg, collision_test))(parts.pos[idx], parts.theta[idx])
        cost = jnp.mean(q, axis=0)
    else:
        cost = pose_q(params, m, v, pos, theta, cfg, True)
    thr = params.d_col + cfg.clearance_margin * params.step_length
    blocked = wall_clearance(z, params) <= thr
    if extra_blocked is not None:
        blocked = blocked | extra_blocked
    ahead = wall_clearance(z, params, 2.0) <= thr  # a second step the same way would collide: a dead end ahead
    back = jnp.zeros((NUM_ACTIONS,)).at[ACTION_B].set(0.5 * cfg.shield_penalty)  # B last (no ray looks back)
    a = jnp.argmin(cost + cfg.shield_penalty * blocked + cfg.lookahead_penalty * ahead + back).astype(jnp.int32)
    return jnp.where(localized, a, explore_action(z, params, cfg, walls=True, extra_blocked=extra_blocked))


def shield_cost(z: jax.Array, params, cfg: QMDPConfig = QMDPConfig()) -> jax.Array:
    """``shield_penalty`` [8] for each action whose one-step swept path comes within d_col +
    margin of a sensed point (``world.step_clearance``), else 0."""
    clear = world.step_clearance(z, params)
    return jnp.where(clear <= params.d_col + cfg.clearance_margin * params.step_length, cfg.shield_penalty, 0.0)


def wall_clearance(z: jax.Array, params, steps: float = 1.0, gap: float = 2.0, samples: int = 3) -> jax.Array:
    """``world.step_clearance`` [8] against the sensed points *and* the walls between them: two
    adjacent rays that both hit, with end points at most ``gap`` m apart, are taken to see one surface,
    sampled at ``samples`` interior points. The 9 rays are 40° apart with none straight back (±160°),
    so a flat wall behind the robot is seen only at its two flanks: B toward it passes the point test
    of ``step_clearance`` (0.2 m clear) and collides (seen in the full-size runs)."""
    r, s = params.robot_radius, params.step_length * steps
    hit = z < params.max_range * (1.0 - 1e-4)
    rho = z + r
    pts = jnp.stack([rho * jnp.cos(world.RAY_ANGLES), rho * jnp.sin(world.RAY_ANGLES)], -1)  # [9, 2] robot frame
    nxt = jnp.roll(pts, -1, axis=0)
    both = hit & jnp.roll(hit, -1) & (jnp.linalg.norm(nxt - pts, axis=-1) <= gap)
    u = (jnp.arange(samples, dtype=jnp.float32) + 1.0) / (samples + 1.0)
    mid = pts[:, None, :] + u[None, :, None] * (nxt - pts)[:, None, :]  # [9, samples, 2]
    allp = jnp.concatenate([pts, mid.reshape(-1, 2)])
    ok = jnp.concatenate([hit, jnp.repeat(both, samples)])
    return points_clearance(allp, ok, params, steps)


def points_clearance(pts: jax.Array, ok: jax.Array, params, steps: float = 1.0) -> jax.Array:
    """Distance [8] from each action's swept path (``steps`` step lengths, B backwards) to the
    nearest of the robot-frame points ``pts`` [N, 2] where ``ok`` [N], minus r (m); points behind the
    motion are ignored (they only get farther away), as in ``world.step_clearance``."""
    r, s = params.robot_radius, params.step_length * steps
    head = world.MOTION_HEADING  # [8]
    f = pts[None, :, 0] * jnp.cos(head)[:, None] + pts[None, :, 1] * jnp.sin(head)[:, None]  # [8, N] along
    lat = -pts[None, :, 0] * jnp.sin(head)[:, None] + pts[None, :, 1] * jnp.cos(head)[:, None]
    along = jnp.clip(f, 0.0, s)
    dist = jnp.sqrt((f - along) ** 2 + lat ** 2)
    return jnp.min(jnp.where(ok[None, :] & (f > 0.0), dist, jnp.inf), axis=1) - r


def explore_action(z: jax.Array, params, cfg: QMDPConfig = QMDPConfig(), walls: bool = False,
                   extra_blocked: jax.Array | None = None) -> jax.Array:
    """The action whose swept path of ``explore_steps`` steps from the sensed points is the most open,
    among those the shield lets through (B only when every forward action is shielded; ties: the
    smallest turn, then the lowest index). ``walls``: both clearances from ``wall_clearance`` (the
    walls between adjacent hits too; ``particle_action``'s shield), else ``world.step_clearance``;
    ``extra_blocked`` [8]: actions shielded besides (``particle_action``'s)."""
    if walls:
        thr = params.d_col + cfg.clearance_margin * params.step_length
        clear = wall_clearance(z, params, cfg.explore_steps)
        shield = jnp.where(wall_clearance(z, params) <= thr, cfg.shield_penalty, 0.0)
    else:
        clear, shield = world.step_clearance(z, params, cfg.explore_steps), shield_cost(z, params, cfg)
    if extra_blocked is not None:
        shield = shield + jnp.where(extra_blocked, cfg.shield_penalty, 0.0)
    clear = jnp.minimum(clear, 2.0 * params.max_range)  # [8], inf = open
    back = jnp.zeros((NUM_ACTIONS,)).at[ACTION_B].set(0.5 * cfg.shield_penalty)
    score = shield + back - clear + 1e-3 * jnp.abs(world.TURNS)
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
