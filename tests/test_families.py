"""Map families of issue 16 (jaxnav/generators/families.py), on the registered 120 m profiles,
against NumPy references written here:

- the generator contract: grid == rasterized valid boxes, start/goal free, start and goal connected
  for the robot (BFS on a half-cell lattice with the obstacles inflated by the robot radius,
  Euclidean), no connectivity fallback, padded box list, vmap over keys == a loop, same key -> same
  map, different keys -> different maps;
- widths: every maximal free run of cells in every row and column is >= 4 m (doors, halls, hall
  openings, gaps between objects) where the family promises it (rooms, serpentine, clutter), and a
  robot of radius 1.7 m (too wide for a 3 m gap) still gets from start to goal;
- rooms: start and goal in different rooms, walls with one and with two open doors both occur;
- traps: the straight start->goal line first hits a trap's back wall between its arms, and a greedy
  walk (always to the neighbour nearest the goal) from the start gets stuck inside that trap;
- serpentine: the 8-connected shortest path (NumPy Dijkstra) is >= 2.5 x the straight distance;
- clutter: objects >= 1.5 m, pairwise gaps >= 4 m.
"""
from __future__ import annotations

import heapq
import math
from collections import deque

import jax
import numpy as np
import pytest

from helpers import tree_equal
from jaxnav.registry import PROFILES
from jaxnav.types import FREE, OBJECT, WALL

FAMILIES = ("rooms", "traps", "serpentine", "clutter")
N_KEYS = 3
WIDE = 4  # m: doors and corridors (the robot cannot turn in place)


# --------------------------------------------------------------------------------------------
# NumPy references
# --------------------------------------------------------------------------------------------
def paint(m):
    """The grid painted from the valid boxes; asserts every box lies on cell edges inside the map."""
    h, w = m.grid.shape
    grid = np.zeros((h, w), np.int8)
    for (x0, y0, x1, y1), lab, ok in zip(np.asarray(m.boxes).T, np.asarray(m.box_label), np.asarray(m.box_valid)):
        if ok:
            c = np.array([x0, y0, x1, y1])
            assert np.array_equal(c, np.round(c)) and 0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h, c
            sub = grid[int(y0):int(y1), int(x0):int(x1)]
            np.maximum(sub, lab, out=sub)
    return grid


def lattice_free(grid, radius):
    """[2H+1, 2W+1] points (x = col/2, y = row/2 m) whose disc of ``radius`` + 0.25 m misses every
    occupied cell and the outside of the map: a 4-connected walk on it is a path of the robot."""
    occ = np.pad(np.asarray(grid) != FREE, 8, constant_values=True)
    h, w = grid.shape
    rr = radius + 0.25
    ys, xs = np.arange(2 * h + 1) / 2, np.arange(2 * w + 1) / 2
    blocked = np.zeros((2 * h + 1, 2 * w + 1), bool)
    reach = int(math.ceil(rr)) + 1
    for di in range(-reach, reach + 1):
        ci = np.floor(ys).astype(int) + di  # cell rows near each point
        dy = np.maximum(np.maximum(ci - ys, ys - (ci + 1)), 0)
        for dj in range(-reach, reach + 1):
            cj = np.floor(xs).astype(int) + dj
            dx = np.maximum(np.maximum(cj - xs, xs - (cj + 1)), 0)
            near = dy[:, None] ** 2 + dx[None, :] ** 2 <= rr * rr
            blocked |= near & occ[np.ix_(ci + 8, cj + 8)]
    return ~blocked


def point(p):
    """Lattice point (row, col) of a position (x, y) in metres."""
    return int(round(2 * float(p[1]))), int(round(2 * float(p[0])))


def bfs(free, s, g):
    """4-connected BFS on the lattice from point s to point g."""
    if not (free[s] and free[g]):
        return False
    h, w = free.shape
    seen = np.zeros_like(free)
    seen[s] = True
    todo = deque([s])
    while todo:
        i, j = todo.popleft()
        if (i, j) == g:
            return True
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < h and 0 <= b < w and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                todo.append((a, b))
    return False


def runs(line):
    """Lengths of the maximal runs of True in a 1-D bool array."""
    x = np.concatenate([[0], line.astype(np.int8), [0]])
    d = np.flatnonzero(np.diff(x))
    return d[1::2] - d[::2]


def narrowest_run(grid):
    free = np.asarray(grid) == FREE
    return min(min(runs(r).min(initial=10 ** 6) for r in free), min(runs(c).min(initial=10 ** 6) for c in free.T))


def dijkstra_l8(grid, s, g):
    """8-connected shortest path (m, 1 m cells) from cell s to cell g over the cells free after growing
    the obstacles (and the outside) by one cell; diagonals only past two free side cells."""
    occ = np.pad(np.asarray(grid) != FREE, 1, constant_values=True)
    h, w = grid.shape
    grown = np.zeros((h, w), bool)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            grown |= occ[di:di + h, dj:dj + w]
    free = ~grown
    free[s] = free[g] = True
    dist = np.full((h, w), np.inf)
    dist[s] = 0.0
    heap = [(0.0, s)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == g:
            return d
        if d > dist[i, j]:
            continue
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                y, x = i + a, j + b
                if (a or b) and 0 <= y < h and 0 <= x < w and free[y, x]:
                    if a and b and not (free[i + a, j] and free[i, j + b]):
                        continue
                    nd = d + (math.sqrt(2.0) if a and b else 1.0)
                    if nd < dist[y, x]:
                        dist[y, x] = nd
                        heapq.heappush(heap, (nd, (y, x)))
    return math.inf


def cell(p):
    return int(math.floor(float(p[1]))), int(math.floor(float(p[0])))


def unbatch(tree, i):
    return jax.tree.map(lambda x: np.asarray(x[i]), tree)


# --------------------------------------------------------------------------------------------
# Maps: one compile per family, vmapped and looped (lax.map) in the same jit
# --------------------------------------------------------------------------------------------
_MAPS = {}


def family_maps(name):
    if name not in _MAPS:
        gen, params, _ = PROFILES[name]()
        keys = jax.random.split(jax.random.key(16), N_KEYS)
        f = jax.jit(lambda k: (jax.vmap(gen.generate)(k), jax.lax.map(gen.generate, k)))
        batched, looped = jax.device_get(f(keys))
        again = jax.device_get(f(keys)[0])
        _MAPS[name] = gen, params, batched, looped, again
    return _MAPS[name]


@pytest.mark.parametrize("name", FAMILIES)
def test_family_contract(name):
    gen, params, (maps, level), looped, again = family_maps(name)
    assert params.resolution == 1.0 and params.robot_radius == 0.5 and maps.grid.shape[1:] == (120, 120)
    assert tree_equal((maps, level), looped), "vmap over keys != loop over keys"
    assert tree_equal((maps, level), again), "same key, different map"
    assert len({maps.grid[i].tobytes() for i in range(N_KEYS)}) == N_KEYS, "different keys gave the same map"
    assert maps.boxes.shape[-1] == gen.max_boxes and gen.max_boxes % 8 == 0
    assert (np.asarray(level) == 0).all(), "connectivity fallback used"
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        grid = m.grid
        assert grid.dtype == np.int8
        np.testing.assert_array_equal(grid, paint(m), err_msg="grid != union of the valid boxes")
        assert grid[cell(m.start)] == FREE and grid[cell(m.goal)] == FREE
        lab = m.box_label[m.box_valid]
        assert set(lab.tolist()) <= {WALL, OBJECT} and m.box_valid.sum() > 0
        assert bfs(lattice_free(grid, params.robot_radius), point(m.start), point(m.goal)), "not connected"
        assert np.linalg.norm(m.goal - m.start) > 30.0


@pytest.mark.parametrize("name", ["rooms", "serpentine", "clutter"])
def test_doors_and_corridors_at_least_4m(name):
    """Every maximal free run of cells in every row and column is >= 4 cells (a door, hall, opening
    or gap of 3 m would show as a run of 3), and a 3.4 m wide robot gets from start to goal."""
    _, _, (maps, _), _, _ = family_maps(name)
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        assert narrowest_run(m.grid) >= WIDE
        assert bfs(lattice_free(m.grid, 1.7), point(m.start), point(m.goal)), "no >= 4 m wide route"


def test_rooms_layout():
    _, _, (maps, _), _, _ = family_maps("rooms")
    doors_per_line = []
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        grid = m.grid
        # start and goal in different rooms: the straight line between them crosses a wall
        t = np.linspace(0.0, 1.0, 2000)[:, None]
        pts = m.start + t * (m.goal - m.start)
        assert (grid[pts[:, 1].astype(int), pts[:, 0].astype(int)] != FREE).any()
        assert (grid == WALL).mean() > 0.03 and not (grid == OBJECT).any()
        # doors per wall line: vertical (1 cell thick) wall pieces grouped by column, the free gaps
        # between consecutive pieces that are open on both sides are doors
        boxes = m.boxes.T[m.box_valid].astype(int)
        for col in np.unique(boxes[boxes[:, 2] - boxes[:, 0] == 1][:, 0]):
            pieces = sorted((b[1], b[3]) for b in boxes if b[0] == col and b[2] == col + 1)
            n = 0
            for (_, e), (s, _) in zip(pieces, pieces[1:]):
                if s > e and (grid[e:s, col] == FREE).all() and col > 0 and (grid[e:s, col - 1] == FREE).all() \
                        and (grid[e:s, col + 1] == FREE).all():
                    assert s - e >= WIDE
                    n += 1
            if n:
                doors_per_line.append(n)
    assert 1 in doors_per_line and 2 in doors_per_line, "expected walls with one and with two open doors"


def disc_free(occ, q, radius):
    """The disc of ``radius`` at q (x, y) misses every occupied cell (``occ`` padded by 2 wall cells)."""
    j0, i0 = int(math.floor(q[0])), int(math.floor(q[1]))
    for i in range(i0 - 1, i0 + 2):
        for j in range(j0 - 1, j0 + 2):
            if occ[i + 2, j + 2]:
                dx = max(j - q[0], 0.0, q[0] - (j + 1))
                dy = max(i - q[1], 0.0, q[1] - (i + 1))
                if dx * dx + dy * dy < radius * radius:
                    return False
    return True


def greedy_stop(grid, start, goal, radius, step=0.25):
    """A greedy goal seeker: each step of ``step`` m goes in the free direction within ±75° of the
    goal bearing (15° apart) that gets nearest the goal, while that is strictly nearer. Returns
    where it stops."""
    occ = np.pad(np.asarray(grid) != FREE, 2, constant_values=True)
    p, g = np.asarray(start, float), np.asarray(goal, float)
    for _ in range(int(4 * sum(grid.shape) / step)):
        d0 = np.linalg.norm(g - p)
        if d0 < step:
            return g
        bearing = math.atan2(g[1] - p[1], g[0] - p[0])
        best, bd = None, d0 - 1e-6
        for k in range(-5, 6):
            a = bearing + math.radians(15 * k)
            q = p + step * np.array([math.cos(a), math.sin(a)])
            d = np.linalg.norm(g - q)
            if d < bd and disc_free(occ, q, radius):
                best, bd = q, d
        if best is None:
            return p
        p = best
    return p


def test_traps_open_towards_the_start():
    gen, params, (maps, _), _, _ = family_maps("traps")
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        boxes, valid = m.boxes.T, m.box_valid
        # the first box the straight line start -> goal meets
        t = np.linspace(0.0, 1.0, 4000)
        pts = m.start + t[:, None] * (m.goal - m.start)
        inside = (pts[:, None, 0] >= boxes[None, :, 0]) & (pts[:, None, 0] < boxes[None, :, 2]) & \
                 (pts[:, None, 1] >= boxes[None, :, 1]) & (pts[:, None, 1] < boxes[None, :, 3]) & valid[None]
        k = int(np.argmax(inside.any(1)))
        assert inside[k].any(), "the start-goal line misses every trap"
        first = int(np.flatnonzero(inside[k])[0])
        assert first < 5 * gen.n_max and first % 5 == 0, f"line first hits box {first}, not a trap's back wall"
        trap = boxes[first:first + 5][valid[first:first + 5]]
        hull = np.concatenate([trap[:, :2].min(0), trap[:, 2:].max(0)])
        # hit between the arms: the line's last free point before the wall lies inside the trap's hull
        p = pts[k - 1]
        assert (hull[:2] < p).all() and (p < hull[2:]).all()
        # the U's inside and the C's opening (between the lips) are >= 4 m; the back wall is thin
        # along the line's major axis, so its long side is the lateral axis
        back, arm_a, arm_b, lip_a, lip_b = boxes[first:first + 5]
        ax = 0 if back[2] - back[0] > back[3] - back[1] else 1
        if valid[first + 1] and valid[first + 2]:
            assert arm_b[ax] - arm_a[ax + 2] >= gen.inner_min
        if valid[first + 3] and valid[first + 4]:
            assert lip_b[ax] - lip_a[ax + 2] >= WIDE
        # a greedy goal-seeking walk from the start gets stuck inside that trap
        q = greedy_stop(m.grid, m.start, m.goal, params.robot_radius)
        assert np.linalg.norm(q - m.goal) > params.d_win + 5.0, "greedy walk reached the goal"
        assert (hull[:2] <= q).all() and (q <= hull[2:]).all(), f"greedy walk stuck at {q}, outside the trap {hull}"


def test_serpentine_path_much_longer_than_the_line():
    _, _, (maps, _), _, _ = family_maps("serpentine")
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        l8 = dijkstra_l8(m.grid, cell(m.start), cell(m.goal))
        assert l8 >= 2.5 * np.linalg.norm(m.goal - m.start), (l8, np.linalg.norm(m.goal - m.start))


def test_clutter_objects_and_gaps():
    _, _, (maps, _), _, _ = family_maps("clutter")
    for i in range(N_KEYS):
        m = unbatch(maps, i)
        b = m.boxes.T[m.box_valid]
        assert (m.box_label[m.box_valid] == OBJECT).all()
        assert len(b) >= 80 and ((b[:, 2:] - b[:, :2]) >= 1.5).all()
        gx = np.maximum(b[None, :, 0] - b[:, None, 2], b[:, None, 0] - b[None, :, 2])
        gy = np.maximum(b[None, :, 1] - b[:, None, 3], b[:, None, 1] - b[None, :, 3])
        gap = np.maximum(gx, gy) + np.diag(np.full(len(b), np.inf))
        assert gap.min() >= WIDE, "two objects closer than 4 m"
        assert b[:, :2].min() >= WIDE and (120 - b[:, 2:]).min() >= WIDE, "object closer than 4 m to the border"
