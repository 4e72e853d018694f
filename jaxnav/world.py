"""The thesis's rules of the world: motion (eq. 5.12), clearance, the state property
(eq. 5.14), the reward table (Table 5.1), the goal-seeking safe-state rule (§5.3.6) and the
moving discs. Pure, unbatched functions of explicit arguments.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav import geometry
from jaxnav.types import (ACTION_STEP_SIGN, ACTION_TURNS_DEG, CS, DS, FORWARD_ACTIONS, FS, RAY_OFFSETS_DEG, SS, WS,
                          Discs, EnvParams, Map)

TURNS = jnp.deg2rad(jnp.array(ACTION_TURNS_DEG, jnp.float32))  # [8]
STEP_SIGN = jnp.array(ACTION_STEP_SIGN, jnp.float32)  # [8]
# Direction of each action's step relative to the heading before it (rad): its turn, B backwards.
MOTION_HEADING = jnp.concatenate([TURNS[:FORWARD_ACTIONS], jnp.array([jnp.pi], jnp.float32)])  # [8]
# The thesis's ray headings relative to the robot (rad, wrapped to [-pi, pi)): 0, 40, ..., 160, -160, ..., -40 deg.
RAY_ANGLES = jnp.deg2rad(jnp.array([((a + 180.0) % 360.0) - 180.0 for a in RAY_OFFSETS_DEG], jnp.float32))


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle wrapped to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def motion(key: jax.Array, pos: jax.Array, theta: jax.Array, action: jax.Array, params: EnvParams):
    """Eq. 5.12: turn by the action's angle, then one step (B: one step back, no turn).

    Optional wheel slip (thesis §4.5.1): Gaussian turn error and step-length error.
    ``params.drive == "omni"`` (Robotino's holonomic drive): the same step along the direction
    heading + the action's angle (+ the slip's error), the heading unchanged and no turn counted.
    Returns (new pos [2], new heading, |turn| rad, distance moved m).
    """
    turn = TURNS[action]
    step = STEP_SIGN[action] * params.step_length
    if params.heading_noise > 0.0 or params.step_noise > 0.0:
        k1, k2 = jax.random.split(key)
        turn = turn + params.heading_noise * jax.random.normal(k1)
        step = step * (1.0 + params.step_noise * jax.random.normal(k2))
    direction = wrap_angle(theta + turn)
    pos = pos + step * geometry.unit(direction)
    if params.drive == "omni":
        return pos, theta, jnp.zeros_like(turn), jnp.abs(step)
    return pos, direction, jnp.abs(turn), jnp.abs(step)


def clearance(pos: jax.Array, m: Map, discs: Discs, params: EnvParams) -> jax.Array:
    """d_ro: exact distance from the robot's rim to the nearest box, disc or map border (m)."""
    d2 = jnp.min(geometry.point_box_distance2(pos, m.boxes, m.box_valid), initial=geometry.INF)  # one sqrt, not K
    d_border = geometry.point_border_distance(pos, m.size(params.resolution))
    d = jnp.minimum(jnp.sqrt(d2), d_border)
    if discs.pos.shape[0] > 0:
        d = jnp.minimum(d, jnp.min(geometry.point_disc_distance(pos, discs.pos, discs.radius, discs.active)))
    return d - params.robot_radius


def swept_collision(a: jax.Array, b: jax.Array, m: Map, params: EnvParams) -> jax.Array:
    """Whether the robot disc, moved along the segment a→b, comes within ``d_col`` of a box on the
    way, given that it does not at either end (the env tests the end points with ``clearance``).

    The distance between a segment and a box is reached at a segment end (to the box) or at a box
    corner (to the segment), unless they intersect: so with both ends clear, the sweep collides
    iff the segment crosses a box (``geometry.slab``) or passes within ρ = r + d_col of a corner.
    Exact, and about half the work of the general ``geometry.swept_disc_boxes``. The border needs
    no sweep (the map is convex) and moving discs are tested at the step's end.
    """
    rho2 = (params.robot_radius + params.d_col) ** 2
    x0, y0, x1, y1 = m.boxes[0], m.boxes[1], m.boxes[2], m.boxes[3]
    d = b - a
    inv = geometry._safe_inv(d)
    t_in, t_out = geometry.slab(a, inv[0], inv[1], x0, y0, x1, y1)
    hit = jnp.maximum(t_in, 0.0) <= jnp.minimum(t_out, 1.0)
    dd = jnp.maximum(d[0] * d[0] + d[1] * d[1], 1e-12)
    for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        ex, ey = cx - a[0], cy - a[1]
        t = jnp.clip((ex * d[0] + ey * d[1]) / dd, 0.0, 1.0)
        ex, ey = ex - t * d[0], ey - t * d[1]
        hit = hit | (ex * ex + ey * ey <= rho2)
    return jnp.any(hit & m.box_valid)


def state_property(d_ro: jax.Array, d_rt: jax.Array, params: EnvParams) -> jax.Array:
    """Eq. 5.14 with SPEC §1's precedence: FS, then WS, then DS, CS, SS (d_bou = R)."""
    return jnp.select(
        [d_ro <= params.d_col, d_rt <= params.d_win, d_ro < params.d_cozy, d_ro < params.max_range],
        [FS, WS, DS, CS], SS).astype(jnp.int32)


def reward_table(p_prev: jax.Array, p: jax.Array, d_prev: jax.Array, d: jax.Array, params: EnvParams) -> jax.Array:
    """Thesis Table 5.1, every row. ``d_prev``/``d`` are d_min at t-1 and t (clearance, m).

    Distances are compared in step lengths (SPEC §1): the drop ``k = round((d_prev - d) / step)``.
    Rows, first match wins:
      WS <- any: +1;  FS <- any (the table lists FS <- DS): -1;
      CS <- SS: 0;  SS <- CS: 0;  CS <- DS: +0.5;  DS <- CS: 0;
      DS <- DS approaching (k >= 1): k >= 3: -1;  k == 2 and d <= d_warn: -0.5;
        k >= 2 and d >= d_warn: -0.2;  k == 1 and d <= d_warn: -0.2;
      unsafe <- unsafe (CS/DS <- CS/DS) evading (k <= -1): crossing out of the warning zone
        (d_prev < d_warn <= d): +0.6;  already outside it (d_warn <= d_prev): +0.4.
    Every other transition (the table lists none) gives 0.
    """
    k = jnp.round((d_prev - d) / params.step_length)
    unsafe_prev = (p_prev == CS) | (p_prev == DS)
    unsafe = (p == CS) | (p == DS)
    ds_ds = (p_prev == DS) & (p == DS)
    approach = ds_ds & (k >= 1)
    evade = unsafe_prev & unsafe & (k <= -1)
    conds = [
        p == WS,
        p == FS,
        (p_prev == DS) & (p == CS),
        approach & (k >= 3),
        approach & (k == 2) & (d <= params.d_warn),
        approach & (k >= 2) & (d >= params.d_warn),
        approach & (k == 1) & (d <= params.d_warn),
        evade & (d_prev < params.d_warn) & (d >= params.d_warn),
        evade & (d_prev >= params.d_warn),
    ]
    values = [1.0, -1.0, 0.5, -1.0, -0.5, -0.2, -0.2, 0.6, 0.4]
    return jnp.select(conds, values, 0.0).astype(jnp.float32)


def sparse_reward(p: jax.Array) -> jax.Array:
    """The sparse alternative to Table 5.1 (ablation): +1 on WS, -1 on FS, 0 otherwise."""
    return jnp.where(p == WS, 1.0, jnp.where(p == FS, -1.0, 0.0)).astype(jnp.float32)


def goal_seeking_action(pos: jax.Array, theta: jax.Array, target: jax.Array, drive: str = "diff") -> jax.Array:
    """Thesis §5.3.6 safe-state rule: the forward action whose turn points nearest the goal.

    ``drive="omni"`` (``EnvParams.drive``): the heading never turns, so the action whose motion
    direction (B: straight back) points nearest the goal, among all 8 (forward ones alone cannot
    head for a goal more than 60 deg off the fixed heading)."""
    bearing = jnp.arctan2(target[1] - pos[1], target[0] - pos[0])
    dirs = MOTION_HEADING if drive == "omni" else TURNS[:FORWARD_ACTIONS]
    err = jnp.abs(wrap_angle(bearing - (theta + dirs)))
    return jnp.argmin(err).astype(jnp.int32)


def move_discs(discs: Discs, m: Map, params: EnvParams) -> Discs:
    """Advance each disc one step; a disc that would touch a box or the border bounces back.

    The bounce reflects the velocity component(s) along which the move would collide.
    """
    size = m.size(params.resolution)

    def blocked(p, r):
        d_box = jnp.min(geometry.point_box_distance(p, m.boxes, m.box_valid), initial=geometry.INF)
        return (jnp.minimum(d_box, geometry.point_border_distance(p, size)) < r)

    def one(p, v, r):
        bx = blocked(p + v * jnp.array([1.0, 0.0]), r)
        by = blocked(p + v * jnp.array([0.0, 1.0]), r)
        v = v * jnp.where(jnp.array([bx, by]), -1.0, 1.0)
        new = p + v
        ok = ~blocked(new, r)
        return jnp.where(ok, new, p), v

    pos, vel = jax.vmap(one)(discs.pos, discs.vel, discs.radius)
    return discs.replace(pos=jnp.where(discs.active[:, None], pos, discs.pos),
                         vel=jnp.where(discs.active[:, None], vel, discs.vel))


def step_clearance(d: jax.Array, params: EnvParams, steps: float = 1.0) -> jax.Array:
    """Distance [8] from each action (thesis ray layout: readings ``d`` [9], m from the rim)'s swept path to the nearest sensed point, minus r (m).

    Each ray that hits gives a point ``(d_i + r) u(40°·i)`` in the robot frame; an action turns
    by its angle and moves its centre along a segment of ``steps`` step lengths (B: backwards),
    so its clearance is the smallest distance from that segment to a sensed point ahead of the
    motion (a point behind it only gets farther away), minus the radius.
    """
    r, s = params.robot_radius, params.step_length * steps
    hit = d < params.max_range * (1.0 - 1e-4)
    rho = d + r
    beta = RAY_ANGLES[None, :] - MOTION_HEADING[:, None]  # [8, 9]
    f = rho[None, :] * jnp.cos(beta)
    lat = rho[None, :] * jnp.sin(beta)
    along = jnp.clip(f, 0.0, s)
    dist = jnp.sqrt((f - along) ** 2 + lat**2)
    ahead = f > 0.0  # a point behind the motion only gets farther away
    return jnp.min(jnp.where(hit[None, :] & ahead, dist, jnp.inf), axis=1) - r
