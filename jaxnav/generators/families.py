"""Structured map families of issue 16 ("Map families"): ``rooms``, ``traps``, ``serpentine``, ``clutter``.

Each is a frozen dataclass ``Generator(key) -> Map`` like ``lattice.Lattice`` and
``random_obstacles.RandomObstacles``: cell-aligned boxes in a fixed-size list (structure-of-arrays
[4, K], padded with ``pad_boxes``), the grid rasterized from the valid boxes, labels WALL
(structure) and OBJECT (objects), everything jittable and vmappable with fixed shapes. The map
border is the outer wall. Sizes are in cells (1 m at the default ``resolution=1.0``).

- ``Rooms``: a random binary space partition of the map, ``depth`` levels (``2**depth`` rooms of
  varying size). Each split wall gets one open door (so the rooms are connected by induction over
  the tree: no corridors) and a second door slot, open with probability ``p_extra`` (else it stays
  wall: a closed door). Doors are ``door_min``..``door_max`` cells wide and placed only where both
  sides of the wall are free over the whole door (never against a T-junction). Start and goal are
  in different rooms: the goal room is drawn among the rooms whose centre is at least
  ``far`` × the largest centre distance from the start room.
- ``Traps``: U/C-shaped concave obstacles across the straight start–goal line, opening towards the
  start (back wall across the line, two arms towards the start, on a C optional inward lips that
  keep an opening of >= 4 cells): the line enters the opening and ends on the back wall, a local
  minimum for a greedy goal-seeking policy. Traps are placed one after another along the line's
  major axis with a free gap between them; random OBJECT boxes stay away from the line and the traps.
- ``Serpentine``: ``n`` long parallel halls across the whole map (random orientation and widths
  >= ``hall_min``), separated by walls with an opening of ``open_min``..``open_max`` cells at one
  end; consecutive openings alternate ends with probability ``p_alternate``. Start at the closed end
  of the first hall, goal at the closed end of the last one.
- ``Clutter``: one OBJECT box of ``size_min``..``size_max`` cells per cell of a ``pitch`` lattice
  (kept with a per-map probability in [``keep_min``, ``keep_max``]), placed so that every gap between
  two objects and between an object and the border is >= ``gap`` cells. Objects >= 1.5 m cannot hide
  between two rays (40° apart) at 2 m: their chord there is 1.37 m.

Connectivity: ``Rooms``, ``Serpentine`` and ``Clutter`` are connected by construction; all four are
still checked with ``grid.connected`` (the robot's disc) and fall back within a bounded number of
candidates: ``Traps`` keeps the first connected one of ``tries`` candidates, the others their one
candidate; else each falls back to the empty map. ``check=False`` skips the flood fill where
the construction already guarantees connectivity and the map is large (the 250 m ``rooms`` and
``serpentine`` profiles; ``Rooms`` still falls back if a split wall got no door).
``generate(key)`` returns the map and the fallback level (0 = none) so the fallback rate can be
measured: ``python -m benchmarks.family_stats 1000`` prints it with the L8 statistics behind
the profiles' ``max_steps`` (docs/DESIGN.md "Map families").

Backend-exact: every quantity near a rounding threshold is integer arithmetic (or a NumPy-made
table of directions), so a key gives bit-identical maps on CPU and GPU (digests of 1000 maps per
profile compared).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav.grid import connected
from jaxnav.types import OBJECT, WALL, Map, pad_boxes


# --------------------------------------------------------------------------------------------
# Shared pieces
# --------------------------------------------------------------------------------------------
def rasterize(cells: jax.Array, labels: jax.Array, valid: jax.Array, height: int, width: int,
              present: tuple[int, ...] = (WALL, OBJECT)) -> jax.Array:
    """int8 grid [H, W] of boxes [K, 4] in cells, as ``random_obstacles.rasterize`` (a cell takes
    the largest label covering it; rows × columns interval masks and one matmul per label), for
    only the labels in ``present`` (static): the structured families use one label or two."""
    xs, ys = jnp.arange(width), jnp.arange(height)
    mx = ((xs[None, :] >= cells[:, 0:1]) & (xs[None, :] < cells[:, 2:3])).astype(jnp.float32)  # [K, W]
    my = ((ys[None, :] >= cells[:, 1:2]) & (ys[None, :] < cells[:, 3:4])).astype(jnp.float32)  # [K, H]
    grid = jnp.zeros((height, width), jnp.int8)
    for lab in sorted(present):
        sel = (valid & (labels == lab)) if len(present) > 1 else valid
        sel = sel.astype(jnp.float32)[:, None]
        grid = jnp.where((my * sel).T @ mx > 0.5, jnp.int8(lab), grid)
    return grid


def _map(cells: jax.Array, labels: jax.Array, valid: jax.Array, start, goal, height: int, width: int,
         resolution: float, present: tuple[int, ...] = (WALL, OBJECT)) -> Map:
    """Map from boxes in cells [K, 4] (int), clipped to the grid; empty boxes are invalid.
    ``present``: the labels that occur (static; every label of a valid box must be in it)."""
    lim = jnp.array([width, height, width, height])
    cells = jnp.clip(cells, 0, lim).astype(jnp.int32)
    valid = valid & (cells[:, 2] > cells[:, 0]) & (cells[:, 3] > cells[:, 1])
    cells = jnp.where(valid[:, None], cells, 0)
    grid = rasterize(cells, labels, valid, height, width, present)
    return Map(grid=grid, boxes=cells.T.astype(jnp.float32) * resolution, box_label=labels, box_valid=valid,
               start=jnp.asarray(start, jnp.float32), goal=jnp.asarray(goal, jnp.float32))


def _is_connected(m: Map, resolution: float, robot_radius: float) -> jax.Array:
    return connected(m.grid, m.start, m.goal, resolution, robot_radius)


def _empty(m: Map) -> Map:
    return m.replace(box_valid=jnp.zeros_like(m.box_valid), grid=jnp.zeros_like(m.grid))


def _checked(m: Map, resolution: float, robot_radius: float, check: bool = True) -> tuple[Map, jax.Array]:
    """``m`` if its start and goal are connected, else the empty map (fallback level 1).
    ``check=False`` (static) skips the flood fill: for families connected by construction whose
    large instances make it costly (docs/DESIGN.md "Map families")."""
    if not check:
        return m, jnp.int32(0)
    ok = _is_connected(m, resolution, robot_radius)
    return jax.tree.map(lambda a, b: jnp.where(ok, a, b), m, _empty(m)), jnp.where(ok, 0, 1).astype(jnp.int32)


_N_DIRECTIONS = 720  # start->goal bearings, 0.5° apart


def _directions() -> jax.Array:
    """Unit vectors [720, 2] computed in NumPy (float64, then float32): drawing an index keeps the
    maps bit-identical on every backend (no on-device sin/cos/sqrt near a rounding threshold)."""
    import numpy as np

    a = np.arange(_N_DIRECTIONS) * (2 * np.pi / _N_DIRECTIONS)
    return jnp.asarray(np.stack([np.cos(a), np.sin(a)], -1), jnp.float32)


def _endpoints(key: jax.Array, width: int, height: int, ring: tuple[float, float], jitter: float, margin: float):
    """Start and goal (cells, float) on opposite sides of a jittered map centre along a random
    direction, each ``ring`` × min(W, H) from it, kept ``margin`` cells inside the border."""
    k_c, k_phi, k_r = jax.random.split(key, 3)
    size = jnp.array([width, height], jnp.float32)
    c = size / 2 + jax.random.uniform(k_c, (2,), minval=-jitter, maxval=jitter) * size
    u = _directions()[jax.random.randint(k_phi, (), 0, _N_DIRECTIONS)]
    r = jax.random.uniform(k_r, (2,), minval=ring[0], maxval=ring[1]) * min(width, height)
    start = jnp.clip(c - r[0] * u, margin, size - margin)
    goal = jnp.clip(c + r[1] * u, margin, size - margin)
    return jnp.floor(start) + 0.5, jnp.floor(goal) + 0.5  # cell centres


def _box_point_distance2(boxes: jax.Array, p: jax.Array) -> jax.Array:
    """Squared distance [K] from point p [2] to boxes [K, 4] in cells."""
    g = jnp.maximum(jnp.maximum(boxes[:, :2] - p, p - boxes[:, 2:]), 0.0)
    return jnp.sum(g * g, -1)


def _round8(k: int) -> int:
    return k + (-k) % 8


# --------------------------------------------------------------------------------------------
# Rooms
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rooms:
    """Rooms of a random binary space partition joined by door gaps (see the module docstring)."""

    width: int = 120
    height: int = 120
    depth: int = 5
    wall: int = 1
    door_min: int = 4
    door_max: int = 6
    min_room: int = 8
    split_lo: float = 0.35
    split_hi: float = 0.65
    p_extra: float = 0.35
    door_sep: int = 3  # wall cells at least between the two doors of one wall
    far: float = 0.6
    room_margin: int = 3  # start/goal at least this far (cells) from their room's walls
    resolution: float = 1.0
    robot_radius: float = 0.5
    check: bool = True  # run grid.connected (connected by construction: False skips the flood fill)

    def __post_init__(self):
        if self.door_min < 4:
            raise ValueError(f"Rooms.door_min={self.door_min}: doors must be >= 4 cells "
                             "(the robot cannot turn in place)")
        if self.min_room < max(self.door_max, 2 * self.room_margin + 1):
            raise ValueError(f"Rooms.min_room={self.min_room} must be >= door_max and >= 2 * room_margin + 1")

    @property
    def n_walls(self) -> int:
        return 2 ** self.depth - 1

    @property
    def max_boxes(self) -> int:
        return _round8(3 * self.n_walls)

    def partition(self, key: jax.Array):
        """BSP: walls [2^d - 1, 4] (cells), wall is vertical [2^d - 1], wall valid [2^d - 1],
        leaf rooms [2^d, 4] and leaf alive [2^d] (a rect too small to split stays whole: its second
        child is dead)."""
        t, m = self.wall, self.min_room
        rects = jnp.array([[0, 0, self.width, self.height]], jnp.int32)
        alive = jnp.ones((1,), bool)
        walls, verts, valids = [], [], []
        for level in range(self.depth):
            ku, ka = jax.random.split(jax.random.fold_in(key, level))
            n = rects.shape[0]
            x0, y0, x1, y1 = rects.T
            wx, wy = x1 - x0, y1 - y0
            vert = (wx > wy) | ((wx == wy) & jax.random.bernoulli(ka, 0.5, (n,)))
            length = jnp.where(vert, wx, wy)
            lo = jnp.where(vert, x0, y0)
            u = jax.random.uniform(ku, (n,), minval=self.split_lo, maxval=self.split_hi)
            s = lo + jnp.floor(u * (length - t)).astype(jnp.int32)
            s = jnp.clip(s, lo + m, lo + length - t - m)
            ok = alive & (length >= 2 * m + t)
            wall = jnp.where(vert[:, None], jnp.stack([s, y0, s + t, y1], -1), jnp.stack([x0, s, x1, s + t], -1))
            left = jnp.where(vert[:, None], jnp.stack([x0, y0, s, y1], -1), jnp.stack([x0, y0, x1, s], -1))
            right = jnp.where(vert[:, None], jnp.stack([s + t, y0, x1, y1], -1), jnp.stack([x0, s + t, x1, y1], -1))
            left = jnp.where(ok[:, None], left, rects)
            rects = jnp.stack([left, right], 1).reshape(2 * n, 4)
            alive = jnp.stack([alive, ok], 1).reshape(2 * n)
            walls.append(wall)
            verts.append(vert)
            valids.append(ok)
        return jnp.concatenate(walls), jnp.concatenate(verts), jnp.concatenate(valids), rects, alive

    def _doors(self, key: jax.Array, walls, vert, wvalid):
        """Wall pieces [3 * n_walls, 4] (cells), their validity, and whether every split wall got
        its door (the certificate of connectivity by construction): each wall cut at its open door(s)."""
        h, w = self.height, self.width
        lmax = max(h, w)
        labels = jnp.full((walls.shape[0],), WALL, jnp.int8)
        grid = rasterize(walls, labels, wvalid, h, w, (WALL,))  # walls only, no doors yet
        free = grid == 0
        pos = jnp.arange(lmax)

        def one(k, box, v, ok):
            k1, k2, k3, k4, k5 = jax.random.split(k, 5)
            s, e = jnp.where(v, box[0], box[1]), jnp.where(v, box[2], box[3])  # across the wall: [s, e)
            a0, a1 = jnp.where(v, box[1], box[0]), jnp.where(v, box[3], box[2])  # along the wall: [a0, a1)
            col_a = jnp.pad(free[:, jnp.clip(s - 1, 0, w - 1)], (0, lmax - h))
            col_b = jnp.pad(free[:, jnp.clip(e, 0, w - 1)], (0, lmax - h))
            row_a = jnp.pad(free[jnp.clip(s - 1, 0, h - 1), :], (0, lmax - w))
            row_b = jnp.pad(free[jnp.clip(e, 0, h - 1), :], (0, lmax - w))
            both = jnp.where(v, col_a & col_b, row_a & row_b) & (pos >= a0) & (pos < a1)
            csum = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(both.astype(jnp.int32))])

            def starts(width_):  # door start positions p with [p, p + width_) all free on both sides
                end = jnp.clip(pos + width_, 0, lmax)
                return (csum[end] - csum[pos] == width_) & (pos + width_ <= lmax)

            w1 = jax.random.randint(k1, (), self.door_min, self.door_max + 1)
            w2 = jax.random.randint(k2, (), self.door_min, self.door_max + 1)
            c1 = starts(w1)
            p1 = jnp.argmax(jnp.where(c1, jax.random.uniform(k3, (lmax,)), -1.0))
            sep = self.door_sep
            c2 = starts(w2) & ((pos + w2 + sep <= p1) | (pos >= p1 + w1 + sep))
            p2 = jnp.argmax(jnp.where(c2, jax.random.uniform(k4, (lmax,)), -1.0))
            open2 = jnp.any(c2) & jax.random.bernoulli(k5, self.p_extra)
            p2, w2 = jnp.where(open2, p2, p1), jnp.where(open2, w2, w1)
            first = p1 <= p2
            lo_p, lo_w = jnp.where(first, p1, p2), jnp.where(first, w1, w2)
            hi_p, hi_w = jnp.where(first, p2, p1), jnp.where(first, w2, w1)
            along = jnp.array([[a0, lo_p], [lo_p + lo_w, hi_p], [hi_p + hi_w, a1]])
            has_door = ok & jnp.any(c1)  # False only for a dead wall (or a bug: the certificate catches it)
            along = jnp.where(has_door, along, jnp.array([[a0, a1], [a1, a1], [a1, a1]]))
            pieces = jnp.where(v, jnp.stack([jnp.full(3, s), along[:, 0], jnp.full(3, e), along[:, 1]], -1),
                               jnp.stack([along[:, 0], jnp.full(3, s), along[:, 1], jnp.full(3, e)], -1))
            pvalid = ok & (along[:, 1] > along[:, 0])
            return pieces, pvalid, has_door | ~ok

        keys = jax.random.split(key, walls.shape[0])
        pieces, pvalid, door_ok = jax.vmap(one)(keys, walls, vert, wvalid)
        return pieces.reshape(-1, 4), pvalid.reshape(-1), jnp.all(door_ok)

    def _endpoint(self, key, room):
        mg = self.room_margin
        lo = room[:2] + mg
        span = jnp.maximum(room[2:] - room[:2] - 2 * mg, 1)
        return (lo + jax.random.randint(key, (2,), 0, span)).astype(jnp.float32) + 0.5

    def candidate(self, key: jax.Array) -> Map:
        return self._candidate(key)[0]

    def _candidate(self, key: jax.Array) -> tuple[Map, jax.Array]:
        k_part, k_door, k_s, k_g, k_ps, k_pg = jax.random.split(key, 6)
        walls, vert, wvalid, rooms, alive = self.partition(k_part)
        pieces, pvalid, doors_ok = self._doors(k_door, walls, vert, wvalid)
        centres = (rooms[:, :2] + rooms[:, 2:]) / 2
        n = rooms.shape[0]
        i_s = jnp.argmax(jnp.where(alive, jax.random.uniform(k_s, (n,)), -1.0))
        dist2 = jnp.where(alive, jnp.sum((centres - centres[i_s]) ** 2, -1), -1.0)
        far = alive & (dist2 >= self.far ** 2 * jnp.max(dist2)) & (jnp.arange(n) != i_s)
        i_g = jnp.argmax(jnp.where(far, jax.random.uniform(k_g, (n,)), -1.0))
        start = self._endpoint(k_ps, rooms[i_s]) * self.resolution
        goal = self._endpoint(k_pg, rooms[i_g]) * self.resolution
        labels = jnp.full((pieces.shape[0],), WALL, jnp.int8)
        m = _map(pieces, labels, pvalid, start, goal, self.height, self.width, self.resolution, (WALL,))
        return m, doors_ok & (i_s != i_g)

    def generate(self, key: jax.Array) -> tuple[Map, jax.Array]:
        """(map, fallback level): 0 = the candidate, 1 = the empty map (when a split wall got no
        door or, with ``check``, the flood fill finds start and goal apart; never seen)."""
        m, cert = self._candidate(key)
        m = jax.tree.map(lambda a, b: jnp.where(cert, a, b), m, _empty(m))
        m, level = _checked(m, self.resolution, self.robot_radius, self.check)
        return pad_boxes(m), jnp.maximum(level, jnp.where(cert, 0, 1)).astype(jnp.int32)

    def __call__(self, key: jax.Array) -> Map:
        return self.generate(key)[0]


# --------------------------------------------------------------------------------------------
# Traps
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Traps:
    """U/C traps across the start–goal line, opening towards the start (see the module docstring).

    Box layout: trap i is boxes 5i..5i+4 = back wall, arm, arm, lip, lip (WALL); then
    ``n_objects_max`` OBJECT boxes; then padding.
    """

    width: int = 120
    height: int = 120
    n_min: int = 1
    n_max: int = 3
    inner_min: int = 10  # inside width of the U (cells)
    inner_max: int = 20
    depth_min: int = 8  # arm length (cells)
    depth_max: int = 16
    wall: int = 1
    gap_min: int = 6  # free cells along the line's major axis between two traps
    gap_max: int = 12
    p_c: float = 0.4  # probability of a C (inward lips at the mouth)
    opening_min: int = 4  # the C's opening stays >= this
    n_objects_min: int = 3
    n_objects_max: int = 8
    object_min: int = 2
    object_max: int = 6
    object_clear: int = 3  # cells from objects to the start-goal segment (square margin) and to the traps' hulls
    ring: tuple[float, float] = (0.28, 0.38)
    jitter: float = 0.06
    margin: float = 6.0
    first: float = 0.15  # the first mouth at >= first × the major extent of the line from the start
    last: float = 0.85  # the last back wall at <= last × that extent
    resolution: float = 1.0
    robot_radius: float = 0.5
    tries: int = 1  # candidates per map (a single one was connected in 1300 of 1300 draws)

    def __post_init__(self):
        if self.inner_min < self.opening_min + 4:
            raise ValueError(f"Traps.inner_min={self.inner_min} must be >= opening_min + 4 = {self.opening_min + 4}")
        if self.opening_min < 4:
            raise ValueError(f"Traps.opening_min={self.opening_min}: openings must be >= 4 cells")

    @property
    def max_boxes(self) -> int:
        return _round8(5 * self.n_max + self.n_objects_max)

    def _traps(self, key, start, goal):
        """Trap boxes [5 * n_max, 4] (cells, may overhang the map: clipped later), validity, hulls [n_max, 4]."""
        n, t = self.n_max, self.wall
        ks = jax.random.split(key, 7)
        # integer arithmetic only (start and goal are cell centres, so goal - start is whole):
        # the same maps on every backend
        d = jnp.floor(goal - start + 0.5).astype(jnp.int32)
        a = jnp.where(jnp.abs(d[0]) >= jnp.abs(d[1]), 0, 1)  # major axis
        b = 1 - a
        da, db = d[a], d[b]
        sigma = jnp.where(da >= 0, 1, -1)
        extent = jnp.maximum(jnp.abs(da), 1)  # major cells from start to goal
        sa = jnp.floor(start[a]).astype(jnp.int32)
        sb = jnp.floor(start[b]).astype(jnp.int32)
        count = jax.random.randint(ks[0], (), self.n_min, self.n_max + 1)
        depth = jax.random.randint(ks[1], (n,), self.depth_min, self.depth_max + 1)
        drift = -((-depth * jnp.abs(db)) // extent)  # ceil(depth * |slope|): the line's lateral drift over an arm
        inner = jax.random.randint(ks[2], (n,), self.inner_min, self.inner_max + 1)
        inner = jnp.maximum(inner, drift + self.opening_min + 4)
        gap = jax.random.randint(ks[3], (n,), self.gap_min, self.gap_max + 1).at[0].set(0)
        # along the line's major axis (cells from the start): [first, last] * extent holds the traps
        # in order, trap i taking gap_i + depth_i + wall; as many of the drawn ``count`` as fit
        # (the first always: extent >= ~47 cells, checked in tests); the slack is spread randomly
        # before and between them
        need = jnp.cumsum(gap + depth + t)
        first = jnp.floor(self.first * extent.astype(jnp.float32)).astype(jnp.int32)
        room = jnp.floor((self.last - self.first) * extent.astype(jnp.float32)).astype(jnp.int32)
        tvalid = ((jnp.arange(n) < count) & (need <= room)).at[0].set(True)
        slack = jnp.maximum(room - jnp.max(jnp.where(tvalid, need, 0)), 0)
        wts = jnp.where(tvalid, jax.random.randint(ks[6], (n,), 20, 101), 0)
        wts = jnp.concatenate([wts, jnp.full((1,), 60, jnp.int32)])  # the slack's share after the last trap
        share = (slack * wts // jnp.sum(wts))[:n]
        prog = first + jnp.cumsum(gap + share + depth) + jnp.arange(n) * t  # major cells start -> back wall
        back = sa + jnp.where(sigma > 0, 1, 0) + sigma * prog  # the back wall's face towards the start
        # lateral centre: where the line is halfway between mouth and back wall, rounded
        c = sb + 1 + (db * (2 * prog - depth)) // (2 * extent)
        l0 = c - inner // 2  # inner lateral [l0, l0 + inner)
        l1 = l0 + inner
        # lips (C shape): each <= (inner - drift - opening_min - 2) / 2, so the line still enters
        lip_max = (inner - drift - self.opening_min - 2) // 2
        lip = jnp.where(jax.random.bernoulli(ks[4], self.p_c, (n,)),
                        jax.random.randint(ks[5], (n,), 1, jnp.maximum(lip_max, 1) + 1), 0)
        lip = jnp.minimum(lip, jnp.maximum(lip_max, 0))
        # major intervals (sorted): back wall, arms, lips
        mouth = back - sigma * depth
        back_iv = jnp.where(sigma > 0, jnp.stack([back, back + t], -1), jnp.stack([back - t, back], -1))
        arm_iv = jnp.where(sigma > 0, jnp.stack([mouth, back], -1), jnp.stack([back, mouth], -1))
        lip_iv = jnp.where(sigma > 0, jnp.stack([mouth, mouth + t], -1), jnp.stack([mouth - t, mouth], -1))
        lat = jnp.stack([
            jnp.stack([l0 - t, l1 + t], -1),  # back
            jnp.stack([l0 - t, l0], -1),  # arm
            jnp.stack([l1, l1 + t], -1),  # arm
            jnp.stack([l0, l0 + lip], -1),  # lip
            jnp.stack([l1 - lip, l1], -1),  # lip
        ], 1)  # [n, 5, 2]
        maj = jnp.stack([back_iv, arm_iv, arm_iv, lip_iv, lip_iv], 1)  # [n, 5, 2]
        pvalid = jnp.stack([tvalid, tvalid, tvalid, tvalid & (lip > 0), tvalid & (lip > 0)], 1)
        boxes = jnp.where(a == 0, jnp.stack([maj[..., 0], lat[..., 0], maj[..., 1], lat[..., 1]], -1),
                          jnp.stack([lat[..., 0], maj[..., 0], lat[..., 1], maj[..., 1]], -1))
        hull = jnp.stack([jnp.min(boxes[:, :, 0], 1), jnp.min(boxes[:, :, 1], 1),
                          jnp.max(boxes[:, :, 2], 1), jnp.max(boxes[:, :, 3], 1)], -1)
        return boxes.reshape(-1, 4), pvalid.reshape(-1), hull, tvalid

    def candidate(self, key: jax.Array) -> Map:
        k_e, k_t, k_o = jax.random.split(key, 3)
        start, goal = _endpoints(k_e, self.width, self.height, self.ring, self.jitter, self.margin)
        tboxes, tvalid, hull, hvalid = self._traps(k_t, start, goal)
        k1, k2, k3, k4, k5 = jax.random.split(k_o, 5)
        n = self.n_objects_max
        cnt = jax.random.randint(k1, (), self.n_objects_min, n + 1)
        ow = jax.random.randint(k2, (n,), self.object_min, self.object_max + 1)
        oh = jax.random.randint(k3, (n,), self.object_min, self.object_max + 1)
        ox = jax.random.randint(k4, (n,), 0, self.width - ow + 1)
        oy = jax.random.randint(k5, (n,), 0, self.height - oh + 1)
        obj = jnp.stack([ox, oy, ox + ow, oy + oh], -1)
        # objects stay ``object_clear`` cells (square margin) off the start-goal segment and
        # Euclidean off the traps' hulls; integer tests in doubled coordinates (start, goal odd)
        cl = self.object_clear
        grown = 2 * (obj + jnp.array([-cl, -cl, cl, cl]))  # [n, 4]
        s2 = jnp.floor(2 * start).astype(jnp.int32)
        g2 = jnp.floor(2 * goal).astype(jnp.int32)
        d2 = g2 - s2
        lo, hi = jnp.minimum(s2, g2), jnp.maximum(s2, g2)
        overlap = (lo[0] <= grown[:, 2]) & (hi[0] >= grown[:, 0]) & (lo[1] <= grown[:, 3]) & (hi[1] >= grown[:, 1])
        cx = jnp.stack([grown[:, 0], grown[:, 2], grown[:, 0], grown[:, 2]], -1) - s2[0]
        cy = jnp.stack([grown[:, 1], grown[:, 1], grown[:, 3], grown[:, 3]], -1) - s2[1]
        cross = d2[0] * cy - d2[1] * cx  # side of the line of each grown corner
        hits = overlap & ~(jnp.all(cross > 0, -1) | jnp.all(cross < 0, -1))
        ovalid = (jnp.arange(n) < cnt) & ~hits
        gx = jnp.maximum(jnp.maximum(hull[None, :, 0] - obj[:, None, 2], obj[:, None, 0] - hull[None, :, 2]), 0)
        gy = jnp.maximum(jnp.maximum(hull[None, :, 1] - obj[:, None, 3], obj[:, None, 1] - hull[None, :, 3]), 0)
        ovalid &= jnp.all((gx * gx + gy * gy >= cl * cl) | ~hvalid[None, :], axis=1)
        cells = jnp.concatenate([tboxes, obj])
        valid = jnp.concatenate([tvalid, ovalid])
        labels = jnp.concatenate([jnp.full((tboxes.shape[0],), WALL, jnp.int8), jnp.full((n,), OBJECT, jnp.int8)])
        r = self.resolution
        return _map(cells, labels, valid, start * r, goal * r, self.height, self.width, r)

    def generate(self, key: jax.Array) -> tuple[Map, jax.Array]:
        """(map, fallback level): 0 = the first of ``tries`` candidates whose start and goal are
        connected (one vmapped flood fill), 1 = none is: the empty map."""
        res, rad = self.resolution, self.robot_radius
        if self.tries == 1:
            m, level = _checked(self.candidate(key), res, rad)
            return pad_boxes(m), level
        cands = jax.vmap(self.candidate)(jax.random.split(key, self.tries))
        ok = jax.vmap(lambda m: _is_connected(m, res, rad))(cands)
        chosen = jax.tree.map(lambda x: x[jnp.argmax(ok)], cands)
        any_ok = jnp.any(ok)
        m = jax.tree.map(lambda x, z: jnp.where(any_ok, x, z), chosen, _empty(chosen))
        return pad_boxes(m), jnp.where(any_ok, 0, 1).astype(jnp.int32)

    def __call__(self, key: jax.Array) -> Map:
        return self.generate(key)[0]


# --------------------------------------------------------------------------------------------
# Serpentine
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Serpentine:
    """Long parallel halls, openings mostly at alternating ends (see the module docstring).

    Box layout: wall j (between hall j and hall j + 1) is box j; then padding.
    """

    width: int = 120
    height: int = 120
    n_min: int = 6
    n_max: int = 10
    hall_min: int = 5
    wall: int = 1
    open_min: int = 5
    open_max: int = 8
    p_alternate: float = 0.8
    end_margin: int = 3  # start/goal this many cells from the closed end of their hall
    resolution: float = 1.0
    robot_radius: float = 0.5
    check: bool = True  # run grid.connected (connected by construction: False skips the flood fill)

    def __post_init__(self):
        need = self.n_max * self.hall_min + (self.n_max - 1) * self.wall
        if need > min(self.width, self.height):
            raise ValueError(f"Serpentine: n_max={self.n_max} halls of >= hall_min={self.hall_min} need {need} cells "
                             f"> min(width, height) = {min(self.width, self.height)}")
        if self.hall_min < 4 or self.open_min < 4:
            raise ValueError("Serpentine: hall_min and open_min must be >= 4 cells (the robot cannot turn in place)")

    @property
    def max_boxes(self) -> int:
        return _round8(self.n_max - 1)

    def candidate(self, key: jax.Array) -> Map:
        ks = jax.random.split(key, 7)
        n_max, t = self.n_max, self.wall
        along_x = jax.random.bernoulli(ks[0], 0.5)  # halls along x (walls horizontal) or along y
        lh = jnp.where(along_x, self.width, self.height)  # hall length
        ls = jnp.where(along_x, self.height, self.width)  # stacking extent
        n = jax.random.randint(ks[1], (), self.n_min, self.n_max + 1)
        idx = jnp.arange(n_max)
        live = idx < n
        extra = ls - (n - 1) * t - n * self.hall_min
        r = jnp.where(live, jax.random.randint(ks[2], (n_max,), 50, 151), 0)  # integer shares: exact on any backend
        widths = jnp.where(live, self.hall_min + extra * r // jnp.sum(r), 0)
        widths = widths + jnp.where(idx == n - 1, ls - (n - 1) * t - jnp.sum(widths), 0)
        lo = jnp.concatenate([jnp.zeros((1,), jnp.int32), jnp.cumsum(widths + t)[:-1]])  # hall i: [lo, lo + w)
        wall_lo = (lo + widths)[:-1]  # wall j: [wall_lo, wall_lo + t), j < n - 1
        e0 = jax.random.bernoulli(ks[3], 0.5)
        flips = jax.random.bernoulli(ks[4], self.p_alternate, (n_max - 1,)).at[0].set(False)
        ends = jnp.logical_xor(e0, jnp.cumsum(flips) % 2 == 1)  # True: opening at the high end
        opening = jax.random.randint(ks[5], (n_max - 1,), self.open_min, self.open_max + 1)
        a0 = jnp.where(ends, 0, opening)
        a1 = jnp.where(ends, lh - opening, lh)
        wvalid = idx[:-1] < n - 1
        # local (along, stacked) -> (x, y)
        boxes = jnp.where(along_x, jnp.stack([a0, wall_lo, a1, wall_lo + t], -1),
                          jnp.stack([wall_lo, a0, wall_lo + t, a1], -1))
        m = self.end_margin

        def point(hall, high_end):
            al = jnp.where(high_end, lh - m - 1, m).astype(jnp.float32) + 0.5
            st = (lo[hall] + widths[hall] / 2).astype(jnp.float32)
            st = jnp.floor(st) + 0.5
            return jnp.where(along_x, jnp.stack([al, st]), jnp.stack([st, al]))

        last_wall = jnp.maximum(n - 2, 0)
        start = point(0, ~ends[0])  # the end away from the first opening
        goal = point(n - 1, ~ends[last_wall])  # the end away from the last opening
        labels = jnp.full((n_max - 1,), WALL, jnp.int8)
        res = self.resolution
        return _map(boxes, labels, wvalid, start * res, goal * res, self.height, self.width, res, (WALL,))

    def generate(self, key: jax.Array) -> tuple[Map, jax.Array]:
        m, level = _checked(self.candidate(key), self.resolution, self.robot_radius, self.check)
        return pad_boxes(m), level

    def __call__(self, key: jax.Array) -> Map:
        return self.generate(key)[0]


# --------------------------------------------------------------------------------------------
# Clutter
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Clutter:
    """Dense objects on a jittered lattice, every gap >= ``gap`` cells (see the module docstring).

    Box layout: object (i, j) of the ``nx × ny`` lattice is box i * ny + j; then padding.
    """

    width: int = 120
    height: int = 120
    pitch: int = 8
    size_min: int = 2
    size_max: int = 4
    gap: int = 4
    keep_min: float = 0.6
    keep_max: float = 0.95
    clear: float = 3.0  # objects at least this far (cells) from start and goal
    ring: tuple[float, float] = (0.3, 0.4)
    jitter: float = 0.05
    margin: float = 4.0
    resolution: float = 1.0
    robot_radius: float = 0.5
    check: bool = True  # run grid.connected (connected by construction: False skips the flood fill)

    def __post_init__(self):
        if self.pitch < self.gap + self.size_max:
            raise ValueError(f"Clutter.pitch={self.pitch} must be >= gap + size_max = {self.gap + self.size_max}")

    @property
    def nx(self) -> int:
        return (self.width - self.gap) // self.pitch

    @property
    def ny(self) -> int:
        return (self.height - self.gap) // self.pitch

    @property
    def max_boxes(self) -> int:
        return _round8(self.nx * self.ny)

    def candidate(self, key: jax.Array) -> Map:
        k_e, k_keep, k_p, k_w, k_h, k_x, k_y = jax.random.split(key, 7)
        nx, ny, p, g = self.nx, self.ny, self.pitch, self.gap
        start, goal = _endpoints(k_e, self.width, self.height, self.ring, self.jitter, self.margin)
        ox, oy = (self.width - nx * p) // 2, (self.height - ny * p) // 2
        ci, cj = jnp.meshgrid(jnp.arange(nx), jnp.arange(ny), indexing="ij")
        cx, cy = (ox + ci * p).reshape(-1), (oy + cj * p).reshape(-1)
        k = nx * ny
        w = jax.random.randint(k_w, (k,), self.size_min, self.size_max + 1)
        h = jax.random.randint(k_h, (k,), self.size_min, self.size_max + 1)
        glo = g // 2  # each object keeps g // 2 cells to its lattice cell's low side, g - g // 2 to the high side
        x0 = cx + glo + jax.random.randint(k_x, (k,), 0, p - g - w + 1)
        y0 = cy + glo + jax.random.randint(k_y, (k,), 0, p - g - h + 1)
        obj = jnp.stack([x0, y0, x0 + w, y0 + h], -1)
        keep = jax.random.uniform(k_keep, (), minval=self.keep_min, maxval=self.keep_max)
        objf = obj.astype(jnp.float32)
        valid = jax.random.bernoulli(k_p, keep, (k,))
        clear2 = self.clear ** 2
        valid &= (_box_point_distance2(objf, start) >= clear2) & (_box_point_distance2(objf, goal) >= clear2)
        labels = jnp.full((k,), OBJECT, jnp.int8)
        r = self.resolution
        return _map(obj, labels, valid, start * r, goal * r, self.height, self.width, r, (OBJECT,))

    def generate(self, key: jax.Array) -> tuple[Map, jax.Array]:
        m, level = _checked(self.candidate(key), self.resolution, self.robot_radius, self.check)
        return pad_boxes(m), level

    def __call__(self, key: jax.Array) -> Map:
        return self.generate(key)[0]


# --------------------------------------------------------------------------------------------
# Measurement (docs/DESIGN.md "Map families"): python -m benchmarks.family_stats [n] [profile ...]
# --------------------------------------------------------------------------------------------
def measure(gen, n: int = 1000, seed: int = 0, chunk: int = 200, with_l8: bool = True) -> dict:
    """Statistics of ``n`` maps of ``gen``: fallback rate, L8 (8-connected shortest path on the
    planning grid, ``grid.shortest_path_length``) mean / p99.9 / max, the straight start–goal
    distance, the wall time to generate the maps (jitted, vmapped in chunks, after compiling) and a
    digest of the maps (the same on every backend)."""
    import hashlib
    import time

    import numpy as np

    from jaxnav.grid import shortest_path_length

    res, rad = gen.resolution, gen.robot_radius
    keys = jax.random.split(jax.random.key(seed), n)
    chunks = [keys[i:i + chunk] for i in range(0, n, chunk)]
    make = jax.jit(jax.vmap(gen.generate))
    jax.block_until_ready(make(chunks[0]))  # compile
    t0 = time.perf_counter()
    for c in chunks:
        jax.block_until_ready(make(c))
    gen_s = time.perf_counter() - t0
    l8 = jax.jit(jax.vmap(lambda m: (shortest_path_length(m, res, rad), jnp.linalg.norm(m.goal - m.start))))
    lens, eucl, levels = [], [], []
    digest = hashlib.sha256()
    for c in chunks:
        m, lev = make(c)
        for leaf in jax.tree.leaves(m):
            digest.update(np.asarray(leaf).tobytes())
        if not with_l8:
            levels.append(np.asarray(lev))
            continue
        a, b = l8(m)
        lens.append(np.asarray(a))
        eucl.append(np.asarray(b))
        levels.append(np.asarray(lev))
    levels = np.concatenate(levels)
    if not with_l8:
        return dict(n=n, fallback=float(np.mean(levels > 0)), gen_s=gen_s, sha=digest.hexdigest()[:16])
    lens, eucl = np.concatenate(lens), np.concatenate(eucl)
    return dict(sha=digest.hexdigest()[:16], n=n, fallback=float(np.mean(levels > 0)),
                unreachable=int(np.sum(~np.isfinite(lens))),
                l8_mean=float(np.mean(lens)), l8_p999=float(np.percentile(lens, 99.9)), l8_max=float(np.max(lens)),
                euclid_mean=float(np.mean(eucl)), ratio_min=float(np.min(lens / eucl)),
                ratio_mean=float(np.mean(lens / eucl)), gen_s=gen_s)
