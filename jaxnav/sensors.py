"""The 9-ray infrared range sensor model (thesis §4.5, eq. 5.13; SPEC §1 "Sensors").

Ray i points at heading ``theta + 40°·i``. Other layouts (e.g. a 200-beam lidar over 360°) come
from the static ``EnvParams.num_rays`` / ``ray_fov_deg`` (see ``ray_offsets_deg``). Each ray returns the exact distance from the
robot's rim to the first wall, object or disc, capped at ``R`` (``max_range``), and the label
of what it hit (0 when nothing is within range). Noise, dropout and the Robotino IR response
are optional and static in ``EnvParams``.

Boxes in reach (issue 22): a ray of ``sense_all`` matters only up to ``R + r`` from the robot's
centre, and only a box that near can be hit that near. So each step flags the boxes within
``R + r`` by their point-box distance (``geometry.point_box_distance2``, what ``world.clearance``
reduces), casts the rays against those only, in ``NEAR_BOXES`` slots, and falls back to every
box when more are in reach (overflow). Readings, labels and I_t are bit-identical to the full cast: every
hit within reach is on a selected box and the min over boxes is exact (a hit beyond reach may
differ, and reads as R, label 0, either way). Under ``vmap`` the fallback is taken by the whole
batch at once (``jax.custom_batching``: one ``lax.cond`` on "any robot overflows", across nested
vmaps too), since a per-robot select would pay for both casts. ``NEAR_BOXES = 0`` (env var
``JAXNAV_NEAR_BOXES=0`` before import) casts against every box, as before; so do maps with fewer
than ``near_min_boxes()`` boxes (48: at K = 32 the selection does not pay, on the CPU nor on an H100).
"""
from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import geometry
from jaxnav.types import NUM_RAYS, OBJECT, RAY_SPACING_DEG, WALL, Discs, EnvParams, Map

RAY_OFFSETS = jnp.deg2rad(jnp.arange(NUM_RAYS, dtype=jnp.float32) * RAY_SPACING_DEG)  # [9]
_OFF_COS, _OFF_SIN = jnp.cos(RAY_OFFSETS), jnp.sin(RAY_OFFSETS)


def ray_offsets_deg(num_rays: int = NUM_RAYS, fov_deg: float = 360.0) -> np.ndarray:
    """Ray offsets from the heading (degrees, counter-clockwise), a static layout.

    ``fov_deg == 360``: ``num_rays`` rays evenly around, ray 0 straight ahead, ``360/num_rays``
    apart (9 rays: the thesis's 40°). ``fov_deg < 360``: ``num_rays`` rays evenly from
    ``-fov/2`` to ``+fov/2``, both ends included (one ray: straight ahead).
    """
    if num_rays < 1 or not 0.0 < fov_deg <= 360.0:
        raise ValueError(f"num_rays={num_rays}, ray_fov_deg={fov_deg}: need num_rays >= 1 and 0 < ray_fov_deg <= 360")
    i = np.arange(num_rays, dtype=np.float64)
    if fov_deg >= 360.0:
        return i * (360.0 / num_rays)
    if num_rays == 1:
        return np.zeros(1)
    return -fov_deg / 2.0 + i * (fov_deg / (num_rays - 1))


def ray_directions(theta: jax.Array, num_rays: int = NUM_RAYS, fov_deg: float = 360.0) -> jax.Array:
    """Unit directions [num_rays, 2] of the rays: one sin/cos, then rotations of the fixed offsets.

    The thesis layout (9 rays, 360°) uses the module constants; other layouts are constants
    built at trace time from ``ray_offsets_deg``.
    """
    if num_rays == NUM_RAYS and fov_deg == 360.0:
        oc, os_ = _OFF_COS, _OFF_SIN
    else:
        off = np.deg2rad(ray_offsets_deg(num_rays, fov_deg))
        oc, os_ = jnp.asarray(np.cos(off), jnp.float32), jnp.asarray(np.sin(off), jnp.float32)
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * oc - s * os_, s * oc + c * os_], axis=-1)

# Robotino IR (Sharp GP2D120-like) response: volts = A / (d + B), reliable 0.04-0.30 m.
IR_A, IR_B = 0.4, 0.02  # in robotino mode ``sensor_noise`` is the std in volts


NEAR_BOXES = int(os.environ.get("JAXNAV_NEAR_BOXES") or 8)  # box slots the rays test each step (0 = all boxes)
# Maps with fewer boxes than this cast against all of them. On the CPU the full test of K = 32
# boxes vectorizes so well that the selection does not pay (thesis-250: x0.9-1.0; halls K = 64 and
# maze K = 112: x1.3-3.6). On one H100 thesis-250 (K = 32) ran at 0.96x (N = 65,536) and 0.87x
# (N = 262,144) of the full cast (benchmarks/results/env_throughput_issue22_near{1,0}_gpu-h100.md),
# so the GPU uses the same threshold. None = the default (``near_min_boxes``).
NEAR_MIN_BOXES: int | None = int(os.environ["JAXNAV_NEAR_MIN_BOXES"]) if os.environ.get("JAXNAV_NEAR_MIN_BOXES") \
    else None
_DEFAULT_NEAR_MIN_BOXES = 48
# Slack on the reach in the overflow test, far above float32 rounding of the distances involved.
_REACH_SLACK_REL, _REACH_SLACK_ABS = 1e-3, 1e-3


def _box_hits(o, d, boxes, label, valid):
    return geometry.first_hit(geometry.ray_boxes(o, d, boxes, valid), label)


def _near_select(o, boxes, valid, reach, m: int):
    """Indices [m] of the boxes within ``reach`` of ``o`` (in index order; ``K`` pads the unused
    slots) and whether more than ``m`` are (overflow: the caller then casts against all).

    Branch-free and gather-free: the in-reach flags are packed into 32-bit words and slot ``j``
    takes the ``j``-th set bit (its word by prefix popcounts, its bit by a 5-step popcount
    bisection), all slots at once. ``lax.top_k`` costs ~20x the whole cast on the CPU, and an
    unrolled lowest-bit loop ~10x on K = 112 (XLA re-emits the chain per slot).
    """
    lim = reach * (1.0 + _REACH_SLACK_REL) + _REACH_SLACK_ABS
    near = geometry.point_box_distance2(o, boxes, valid) < lim * lim  # [K]
    k = near.shape[0]
    u32 = jnp.uint32
    words = []
    for start in range(0, k, 32):
        flags = near[start:start + 32]
        bit = jnp.left_shift(u32(1), jnp.arange(flags.shape[0], dtype=u32))
        words.append(jax.lax.reduce(jnp.where(flags, bit, u32(0)), u32(0), jax.lax.bitwise_or, (0,)))
    words = jnp.stack(words)  # [n_words]
    count = jax.lax.population_count(words).astype(jnp.int32)
    incl = jnp.cumsum(count)
    excl = incl - count
    j = jnp.arange(m, dtype=jnp.int32)
    in_word = (j[:, None] >= excl[None, :]) & (j[:, None] < incl[None, :])  # [m, n_words]: slot j's word
    x = jnp.sum(jnp.where(in_word, words[None, :], u32(0)), axis=1, dtype=u32)
    rank = j - jnp.sum(jnp.where(in_word, excl[None, :], 0), axis=1)  # slot j = bit number `rank` of x
    w = jnp.sum(jnp.where(in_word, jnp.arange(words.shape[0], dtype=jnp.int32)[None, :], 0), axis=1)
    p = jnp.zeros((m,), u32)  # the largest p with popcount(x below bit p) <= rank: that bit
    for step in (16, 8, 4, 2, 1):
        cand = p + u32(step)
        below = jax.lax.population_count(x & (jnp.left_shift(u32(1), cand) - u32(1))).astype(jnp.int32)
        p = jnp.where(below <= rank, cand, p)
    idx = jnp.where(j < incl[-1], w * 32 + p.astype(jnp.int32), k)
    return idx, incl[-1] > m


def _near_hits(o, d, boxes, label, idx):
    """``_box_hits`` against the boxes ``idx`` [m] only (``K``: an empty slot). A selected box is
    valid (padding is never in reach), so only the boxes and labels are gathered."""
    k = boxes.shape[-1]
    i = jnp.minimum(idx, k - 1)
    sel_boxes = boxes.at[:, i].get(mode="promise_in_bounds")
    return _box_hits(o, d, sel_boxes, label.at[i].get(mode="promise_in_bounds"), idx < k)


@functools.lru_cache(maxsize=None)
def _near_caster(nb: int, m: int):
    """``(o, d, boxes, label, valid, reach) -> (t [n], label [n])`` of the box hits, for arguments
    with ``nb`` leading batch axes: the cast against the boxes in reach (``m`` slots) unless any
    robot of the batch overflows, then the full cast for all. Its vmap rule adds a batch axis
    (``nb + 1``), so the overflow test covers every vmapped axis and the ``cond`` stays a real
    branch (under plain vmap it would become a select that runs both casts)."""

    def batched(f, n_axes=nb):
        for _ in range(n_axes):
            f = jax.vmap(f)
        return f

    @jax.custom_batching.custom_vmap
    def fn(o, d, boxes, label, valid, reach):
        idx, over = batched(functools.partial(_near_select, m=m))(o, boxes, valid, reach)
        return jax.lax.cond(jnp.any(over),
                            lambda: batched(_box_hits)(o, d, boxes, label, valid),
                            lambda: batched(_near_hits)(o, d, boxes, label, idx))

    @fn.def_vmap
    def rule(axis_size, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]
        return _near_caster(nb + 1, m)(*args), (True, True)

    return fn


def near_min_boxes() -> int:
    """Fewest boxes a map needs for the cast against the boxes in reach: ``NEAR_MIN_BOXES``, else 48
    (read at trace time; every backend: see the note at ``NEAR_MIN_BOXES``)."""
    if NEAR_MIN_BOXES is not None:
        return NEAR_MIN_BOXES
    return max(_DEFAULT_NEAR_MIN_BOXES, NEAR_BOXES + 1)


def box_hits(o: jax.Array, d: jax.Array, m: Map, reach=None, near: int | None = None):
    """First box hit (centre-to-hit distance [n], label [n]) of rays from ``o`` along ``d`` [n, 2].

    ``reach`` None: every box. Otherwise only hits nearer than ``reach`` are exact (farther ones
    may read as farther or as no hit): the rays are cast against the boxes within ``reach``, in
    ``near`` slots (default ``NEAR_BOXES``), or against all boxes when more are in reach
    (anywhere in the batch). ``near`` given: used whatever the box count; else only on maps of
    ``near_min_boxes()`` boxes or more.
    """
    k = m.boxes.shape[-1]
    if near is None:
        near = NEAR_BOXES if k >= near_min_boxes() else 0
    if reach is None or near <= 0 or k <= near:
        return _box_hits(o, d, m.boxes, m.box_label, m.box_valid)
    reach = jnp.asarray(reach, jnp.float32)
    return _near_caster(0, int(near))(o, d, m.boxes, m.box_label, m.box_valid, reach)


def cast(o: jax.Array, d: jax.Array, m: Map, discs: Discs, params: EnvParams, grid_dda: int = 0, reach=None):
    """Exact centre-to-hit distance [n] and hit label [n] of rays from ``o`` along ``d`` [n, 2].

    ``grid_dda > 0`` traverses the grid cell by cell (Amanatides–Woo, that many cells per ray)
    instead of the analytic box test; both are exact and agree (tests/test_geometry.py).
    ``reach`` (analytic test only): hits beyond it need not be exact (``box_hits``); the sensor
    passes ``R + r``, so its capped readings are unchanged.
    """
    size = m.size(params.resolution)
    t_border = geometry.ray_border(o, d, size)
    if grid_dda:
        t_map, l_map = jax.vmap(lambda di: geometry.ray_grid(m.grid, params.resolution, o, di, grid_dda))(d)
        t_map = jnp.minimum(t_map, t_border)
        l_map = jnp.where(t_map >= t_border, WALL, l_map)
    else:
        # The border is merged after the reduction: appending it as a 33rd "box" would break
        # the K = 32 vector width of the slab test.
        t_box, l_box = box_hits(o, d, m, reach)
        t_map = jnp.minimum(t_box, t_border)
        l_map = jnp.where(t_border <= t_box, WALL, l_box)
    if discs.pos.shape[0] > 0:
        t_disc = jnp.min(geometry.ray_discs(o, d, discs.pos, discs.radius, discs.active), axis=-1)
        l_map = jnp.where(t_disc < t_map, OBJECT, l_map)
        t_map = jnp.minimum(t_map, t_disc)
    return t_map, l_map


def sense(key: jax.Array, pos: jax.Array, theta: jax.Array, m: Map, discs: Discs, params: EnvParams,
          grid_dda: int = 0) -> tuple[jax.Array, jax.Array]:
    """The 9 readings (metres from the rim, in [min_range, R]) and hit labels (0 = nothing in range)."""
    dist, lab, _ = sense_all(key, pos, theta, None, m, discs, params, grid_dda)
    return dist, lab


def sense_all(key: jax.Array, pos: jax.Array, theta: jax.Array, target, m: Map, discs: Discs,
              params: EnvParams, grid_dda: int = 0):
    """The 9 readings and labels, plus I_t (goal in range and in sight) when ``target`` is given.

    The line-of-sight ray to the goal is cast in the same batch as the 9 sensor rays
    (``params.num_rays`` rays in the layout of ``ray_offsets_deg``).
    """
    n = params.num_rays
    d = ray_directions(theta, n, params.ray_fov_deg)
    if target is not None:
        delta = target - pos
        goal_dist = jnp.linalg.norm(delta)
        d = jnp.concatenate([d, (delta / jnp.maximum(goal_dist, 1e-9))[None, :]], axis=0)
    # Hits beyond R + r from the centre read as R (label 0), and the goal ray only matters up
    # to the goal (<= R + r when I_t can be 1): so only boxes within R + r need be cast against.
    t, lab = cast(pos, d, m, discs, params, grid_dda, reach=params.max_range + params.robot_radius)
    visible = None
    if target is not None:
        visible = (goal_dist - params.robot_radius <= params.max_range) & (t[n] >= goal_dist)
        t, lab = t[:n], lab[:n]
    dist, lab = finish_readings(key, t - params.robot_radius, lab, params)
    return dist, lab, visible


def finish_readings(key: jax.Array, rim: jax.Array, lab: jax.Array, params: EnvParams):
    """Readings [n] and labels [n] from rim-to-hit distances ``rim`` [n] (``INF``-like when nothing
    is hit) and hit labels: cap at R, label 0 beyond R, then the optional noise, dropout and
    Robotino response, and the ``min_range`` fold. Shared by both backends (the MJX world's
    rangefinders measure from the rim directly).
    """
    dist = jnp.clip(rim, 0.0, params.max_range)
    in_range = rim < params.max_range
    lab = jnp.where(in_range, lab, 0)
    if params.sensor_noise > 0.0 or params.sensor_dropout > 0.0 or params.ir_robotino:
        k_noise, k_drop = jax.random.split(key)
        if params.ir_robotino:
            volts = IR_A / (dist + IR_B)
            volts = volts + params.sensor_noise * jax.random.normal(k_noise, dist.shape)  # noise in volts
            dist = IR_A / jnp.maximum(volts, 1e-6) - IR_B
        elif params.sensor_noise > 0.0:
            dist = dist + params.sensor_noise * params.max_range * jax.random.normal(k_noise, dist.shape)
        if params.sensor_dropout > 0.0:
            drop = jax.random.bernoulli(k_drop, params.sensor_dropout, dist.shape)
            dist = jnp.where(drop, params.max_range, dist)
            lab = jnp.where(drop, 0, lab)
        dist = jnp.clip(dist, 0.0, params.max_range)
    dist = jnp.maximum(dist, params.min_range)
    return dist, lab


def require_thesis_rays(params: EnvParams, who: str) -> None:
    """The one ray-layout guard: code that reads rays by index or assumes a fixed observation
    size (the control laws, the tabular/linear features, NNQL's 20 inputs) needs the thesis
    layout, 9 rays 40° apart over 360°."""
    n, fov = getattr(params, "num_rays", NUM_RAYS), getattr(params, "ray_fov_deg", 360.0)
    if n != NUM_RAYS or fov != 360.0:
        raise ValueError(f"{who} needs the thesis ray layout: EnvParams.num_rays={n!r} (allowed: {NUM_RAYS}), "
                         f"ray_fov_deg={fov!r} (allowed: 360.0)")
