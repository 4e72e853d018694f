"""Pure 2-D geometry: exact ray casting against boxes, discs, the map border and grids.

Nothing here knows about robots or rewards (ARCHITECTURE.md). All functions are unbatched;
callers ``vmap``. A ray is an origin ``o`` [2] and unit directions ``d`` [n, 2]; distances are
along the ray from ``o``. ``INF`` means no hit.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

INF = jnp.float32(1e9)
_BIG = 1e30


def _safe_inv(d: jax.Array) -> jax.Array:
    """1/d with zero components mapped to a huge finite value (slab test stays exact)."""
    return jnp.where(jnp.abs(d) > 1e-12, 1.0 / jnp.where(jnp.abs(d) > 1e-12, d, 1.0), _BIG)


def unit(angles: jax.Array) -> jax.Array:
    """Unit vectors [..., 2] for angles [...] (rad)."""
    return jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)


def slab(o: jax.Array, ix: jax.Array, iy: jax.Array, x0, y0, x1, y1) -> tuple[jax.Array, jax.Array]:
    """The one slab test: entry/exit parameters t of the lines ``o + t d`` through the boxes
    [x0, x1] × [y0, y1] (broadcast against each other), given ``ix, iy = _safe_inv(d)``.

    A coordinate with d = 0 gives ±huge values on both ends inside its slab and the same sign
    outside, so axis-parallel lines stay exact. The line meets a box where ``t_in <= t_out``.
    """
    ax, bx = (x0 - o[0]) * ix, (x1 - o[0]) * ix
    ay, by = (y0 - o[1]) * iy, (y1 - o[1]) * iy
    t_in = jnp.maximum(jnp.minimum(ax, bx), jnp.minimum(ay, by))
    t_out = jnp.minimum(jnp.maximum(ax, bx), jnp.maximum(ay, by))
    return t_in, t_out


def ray_boxes(o: jax.Array, d: jax.Array, boxes: jax.Array, valid: jax.Array) -> jax.Array:
    """Entry distance of each ray into each axis-aligned box (``slab``).

    Args: o [2], d [n, 2] unit directions, boxes [4, K] rows (x0, y0, x1, y1), valid [K].
    Returns t [n, K]: 0 when ``o`` is inside the box, ``INF`` when the ray misses.
    Boxes are stored structure-of-arrays so K is the innermost axis, which XLA's CPU backend
    vectorizes far better than a trailing axis of 2 or 4 (docs/DESIGN.md "World").
    """
    inv = _safe_inv(d)
    t_in, t_exit = slab(o, inv[:, 0:1], inv[:, 1:2], boxes[0], boxes[1], boxes[2], boxes[3])  # [n, K]
    t_enter = jnp.maximum(t_in, 0.0)
    return jnp.where((t_exit >= t_enter) & valid, t_enter, INF)


def ray_border(o: jax.Array, d: jax.Array, size: jax.Array) -> jax.Array:
    """Distance [n] from ``o`` (inside the map [0, W] x [0, H]) to the map border along each ray."""
    inv = _safe_inv(d)
    lo = (0.0 - o) * inv
    hi = (size - o) * inv
    return jnp.maximum(jnp.min(jnp.maximum(lo, hi), axis=-1), 0.0)


def ray_discs(o: jax.Array, d: jax.Array, centres: jax.Array, radii: jax.Array, active: jax.Array) -> jax.Array:
    """Entry distance [n, M] of each ray into each disc (0 if ``o`` is inside, ``INF`` on a miss)."""
    oc = o - centres  # [M, 2]
    b = d @ oc.T  # [n, M]
    c = jnp.sum(oc * oc, axis=-1) - radii**2  # [M]
    disc = b * b - c[None, :]
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t_far = -b + sq
    t_near = jnp.maximum(-b - sq, 0.0)
    hit = (disc >= 0.0) & (t_far >= 0.0) & active[None, :]
    return jnp.where(hit, t_near, INF)


def first_hit(t: jax.Array, labels: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Nearest hit per ray: t [n, K] (>= 0) and labels [K] (1 wall / 2 object) -> (distance [n], label [n]).

    One reduction instead of a min and a label pass: the wall flag rides in the lowest mantissa
    bit of each distance (non-negative float32 order equals int32 order), so the min carries its
    label. The distance loses at most one ulp (~1.2e-7 relative). Label 0 where nothing is hit.
    """
    bits = jax.lax.bitcast_convert_type(t, jnp.int32)
    enc = (bits & ~1) | (labels[None, :] == 1).astype(jnp.int32)
    best = jnp.min(enc, axis=-1)
    t_min = jax.lax.bitcast_convert_type(best & ~1, jnp.float32)
    lab = jnp.where((best & 1) == 1, 1, 2)
    return t_min, jnp.where(t_min < INF, lab, 0).astype(jnp.int32)


def _point_box_gap2(p: jax.Array, boxes: jax.Array) -> jax.Array:
    gx = jnp.maximum(jnp.maximum(boxes[0] - p[0], p[0] - boxes[2]), 0.0)
    gy = jnp.maximum(jnp.maximum(boxes[1] - p[1], p[1] - boxes[3]), 0.0)
    return gx * gx + gy * gy


def point_box_distance(p: jax.Array, boxes: jax.Array, valid: jax.Array) -> jax.Array:
    """Euclidean distance [K] from point ``p`` [2] to each box [4, K] (0 inside, ``INF`` for padding)."""
    return jnp.where(valid, jnp.sqrt(_point_box_gap2(p, boxes)), INF)


def point_box_distance2(p: jax.Array, boxes: jax.Array, valid: jax.Array) -> jax.Array:
    """Squared distance [K] from point ``p`` [2] to each box [4, K] (0 inside, ``INF`` for padding):
    what ``world.clearance`` reduces (one sqrt, not K) and what the ray caster picks the boxes in
    reach by (``sensors.NEAR_BOXES``; the same expression, so XLA can compute it once per step)."""
    return jnp.where(valid, _point_box_gap2(p, boxes), INF)


def point_border_distance(p: jax.Array, size: jax.Array) -> jax.Array:
    """Distance from ``p`` to the nearest map border (negative outside the map)."""
    return jnp.minimum(jnp.min(p), jnp.min(size - p))


def point_disc_distance(p: jax.Array, centres: jax.Array, radii: jax.Array, active: jax.Array) -> jax.Array:
    """Distance [M] from ``p`` to each disc's edge (negative inside, ``INF`` for inactive discs)."""
    return jnp.where(active, jnp.linalg.norm(centres - p, axis=-1) - radii, INF)


def dda_trip_count(max_range: float, resolution: float) -> int:
    """Cells a ray of length ``max_range`` can cross: |dx| + |dy| <= sqrt(2) R, plus the ends."""
    return int(math.ceil(1.4143 * max_range / resolution)) + 3


def ray_grid(grid: jax.Array, resolution: float, o: jax.Array, d: jax.Array, n_cells: int) -> tuple[jax.Array, jax.Array]:
    """Exact grid traversal (Amanatides–Woo DDA) of one ray through an occupancy grid.

    Visits the cells the ray crosses, in order, for a fixed trip count ``n_cells`` (no
    unbounded loop). Outside the grid counts as wall (label 1).
    Args: grid int8 [H, W] (0 free), o [2], d [2] unit direction.
    Returns (distance to the first occupied cell or ``INF``, label of that cell or 0).
    """
    h, w = grid.shape
    ix = jnp.floor(o[0] / resolution).astype(jnp.int32)
    iy = jnp.floor(o[1] / resolution).astype(jnp.int32)
    step = jnp.where(d >= 0, 1, -1).astype(jnp.int32)
    inv = jnp.abs(_safe_inv(d))
    nxt = (jnp.stack([ix, iy]) + (step > 0)).astype(jnp.float32) * resolution
    t_max = jnp.where(jnp.abs(d) > 1e-12, (nxt - o) / jnp.where(jnp.abs(d) > 1e-12, d, 1.0), _BIG)
    t_delta = resolution * inv

    def body(_, carry):
        ix, iy, t_max, t_cur, hit_t, hit_l = carry
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        lab = jnp.where(inside, grid[jnp.clip(iy, 0, h - 1), jnp.clip(ix, 0, w - 1)].astype(jnp.int32), 1)
        new_hit = (hit_t >= INF) & (lab != 0)
        hit_t = jnp.where(new_hit, t_cur, hit_t)
        hit_l = jnp.where(new_hit, lab, hit_l)
        x_first = t_max[0] < t_max[1]
        t_cur = jnp.where(x_first, t_max[0], t_max[1])
        ix = jnp.where(x_first, ix + step[0], ix)
        iy = jnp.where(x_first, iy, iy + step[1])
        t_max = jnp.where(x_first, t_max.at[0].add(t_delta[0]), t_max.at[1].add(t_delta[1]))
        return ix, iy, t_max, t_cur, hit_t, hit_l

    init = (ix, iy, t_max, jnp.float32(0.0), INF, jnp.int32(0))
    *_, hit_t, hit_l = jax.lax.fori_loop(0, n_cells, body, init)
    return hit_t, hit_l


def point_segment_distance(p: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    """Distance from points ``p`` [..., 2] to the segment a→b ([2] each)."""
    ab = b - a
    t = jnp.clip(jnp.sum((p - a) * ab, axis=-1) / jnp.maximum(jnp.sum(ab * ab), 1e-12), 0.0, 1.0)
    q = a + t[..., None] * ab
    return jnp.linalg.norm(p - q, axis=-1)


def swept_disc_boxes(a: jax.Array, b: jax.Array, boxes: jax.Array, valid: jax.Array, radius) -> tuple[jax.Array, jax.Array]:
    """Exact disc-swept segment vs boxes: which boxes [4, K] lie within ``radius`` of segment a→b.

    A segment is within ρ of a box iff it meets the box's Minkowski sum with a disc of radius
    ρ: the box grown by ρ in x only, or grown by ρ in y only (``slab`` clips), or a disc of
    radius ρ around one of its 4 corners. With the map's boxes (every edge on a cell edge) this
    is the exact test against every occupied cell the swept disc touches; ρ = 0 is the plain
    segment–box test. Returns (hit [K] bool, length of the segment inside the box grown by ρ on
    all sides [K], m; 0 where no hit).
    """
    d = b - a
    inv = _safe_inv(d)
    ix, iy = inv[0], inv[1]
    x0, y0, x1, y1 = boxes[0], boxes[1], boxes[2], boxes[3]
    tx_in, tx_out = slab(a, ix, iy, x0 - radius, y0, x1 + radius, y1)
    ty_in, ty_out = slab(a, ix, iy, x0, y0 - radius, x1, y1 + radius)
    meets = lambda t_in, t_out: (jnp.maximum(t_in, 0.0) <= jnp.minimum(t_out, 1.0))
    corners = jnp.stack([jnp.stack([x0, y0], -1), jnp.stack([x1, y0], -1),
                         jnp.stack([x0, y1], -1), jnp.stack([x1, y1], -1)])  # [4, K, 2]
    near_corner = jnp.any(point_segment_distance(corners, a, b) <= radius, axis=0)
    hit = (meets(tx_in, tx_out) | meets(ty_in, ty_out) | near_corner) & valid
    tg_in, tg_out = slab(a, ix, iy, x0 - radius, y0 - radius, x1 + radius, y1 + radius)
    inside = jnp.maximum(jnp.minimum(tg_out, 1.0) - jnp.maximum(tg_in, 0.0), 0.0) * jnp.linalg.norm(d)
    return hit, jnp.where(hit, inside, 0.0)
