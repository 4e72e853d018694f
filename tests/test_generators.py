"""Map generators: start and goal connected (independent NumPy BFS on the exact grid with the
obstacles inflated by the robot radius), grid == rasterized valid boxes, start/goal free,
the maze is a spanning tree, same key -> same map, different keys -> different maps.

The profile maps come from each profile's single jitted ``env.reset`` (``state.map`` is the
generator's map): the generators dominate compile time and test_env compiles the same resets.
"""
from __future__ import annotations

from collections import deque
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_env, reset_many, tree_equal
from jaxnav.grid import connected
from jaxnav.generators.lattice import Lattice
from jaxnav.generators.random_obstacles import RandomObstacles
from jaxnav.generators.scene_file import FixedScene
from jaxnav.types import FREE, OBJECT, WALL

SCENES = sorted((Path(__file__).resolve().parent.parent / "scenes").glob("*.txt"))


# --------------------------------------------------------------------------------------------
# NumPy references
# --------------------------------------------------------------------------------------------
def np_rasterize(m, res):
    """Paint the valid boxes (metres, [4, K]) on a grid; a cell takes the largest covering label."""
    h, w = m.grid.shape
    grid = np.zeros((h, w), np.int8)
    boxes = np.asarray(m.boxes, np.float64).T
    for (x0, y0, x1, y1), lab, ok in zip(boxes, np.asarray(m.box_label), np.asarray(m.box_valid)):
        if not ok:
            continue
        c = np.array([x0, y0, x1, y1]) / res
        assert np.allclose(c, np.round(c), atol=1e-4), f"box {c} not on cell edges"
        j0, i0, j1, i1 = np.round(c).astype(int)
        assert 0 <= j0 <= j1 <= w and 0 <= i0 <= i1 <= h, f"box {c} outside the {w}x{h} grid"
        sub = grid[i0:i1, j0:j1]
        np.maximum(sub, lab, out=sub)
    return grid


def robot_free(grid, res, radius):
    """Robot-centre lattice (spacing res/2, so cell centres AND cell edges) [2H+1, 2W+1]: a point is
    free when a disc of ``radius + res/4`` around it misses every occupied cell and the outside of
    the map (wall): the obstacles inflated by the robot radius, exactly (Euclidean distances to the
    cell squares). The res/4 margin makes a lattice path a real path: the distance to the obstacles
    is 1-Lipschitz, so it drops by at most res/4 between two neighbouring lattice points.
    Point (a, b) is at x = b * res / 2, y = a * res / 2.
    """
    occ = np.asarray(grid) != FREE
    h, w = occ.shape
    rr = radius + res / 4
    reach = int(np.ceil(rr / res)) + 1
    pad = reach + 1
    occ_pad = np.pad(occ, pad, constant_values=True)  # outside the map is wall
    a, b = np.arange(2 * h + 1), np.arange(2 * w + 1)
    y, x = a * res / 2, b * res / 2
    blocked = np.zeros((2 * h + 1, 2 * w + 1), bool)
    for di in range(-reach, reach + 1):
        ci = a // 2 + di
        gy = np.maximum.reduce([ci * res - y, np.zeros_like(y), y - (ci + 1) * res])
        for dj in range(-reach, reach + 1):
            cj = b // 2 + dj
            gx = np.maximum.reduce([cj * res - x, np.zeros_like(x), x - (cj + 1) * res])
            near = gy[:, None] ** 2 + gx[None, :] ** 2 <= rr * rr
            blocked |= near & occ_pad[np.ix_(ci + pad, cj + pad)]
    return ~blocked


def bfs_connected(free, s, g):
    """4-connected BFS over the lattice ``free`` from point s to point g (row, col)."""
    if not (free[s] and free[g]):
        return False
    h, w = free.shape
    flat = free.ravel()
    seen = np.zeros(h * w, bool)
    start, goal = s[0] * w + s[1], g[0] * w + g[1]
    seen[start] = True
    todo = deque([start])
    while todo:
        k = todo.popleft()
        if k == goal:
            return True
        i, j = divmod(k, w)
        for n, ok in ((k + w, i + 1 < h), (k - w, i > 0), (k + 1, j + 1 < w), (k - 1, j > 0)):
            if ok and flat[n] and not seen[n]:
                seen[n] = True
                todo.append(n)
    return False


def cell_of(p, res):
    return int(np.floor(p[1] / res)), int(np.floor(p[0] / res))


def lattice_of(p, res):
    """Nearest robot-lattice point (row, col) of a position (x, y)."""
    return int(np.round(2 * p[1] / res)), int(np.round(2 * p[0] / res))


def check_map(m, res, radius):
    """The generator contract for one map (NumPy)."""
    grid = np.asarray(m.grid)
    assert grid.dtype == np.int8 and set(np.unique(grid).tolist()) <= {FREE, WALL, OBJECT}
    np.testing.assert_array_equal(grid, np_rasterize(m, res), err_msg="grid != rasterized valid boxes")
    s, g = cell_of(np.asarray(m.start), res), cell_of(np.asarray(m.goal), res)
    assert grid[s] == FREE and grid[g] == FREE, "start/goal cell occupied"
    free = robot_free(grid, res, radius)
    ls, lg = lattice_of(np.asarray(m.start), res), lattice_of(np.asarray(m.goal), res)
    assert bfs_connected(free, ls, lg), "start and goal not connected for the robot (NumPy BFS)"


def unbatch(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


# --------------------------------------------------------------------------------------------
# Profile generators (through the shared single jitted reset)
# --------------------------------------------------------------------------------------------
GEN_PROFILES = {  # profile -> number of keys (thesis maps are 250 x 250: a few keys)
    "small": 4,
    "thesis-250": 3,
    "halls": 2,
    "maze": 2,
    "robotino": 2,
}


@pytest.mark.parametrize("name", list(GEN_PROFILES))
def test_profile_maps_connected_and_rasterized(name):
    env, params = make_env(name)
    n = GEN_PROFILES[name]
    keys = jax.random.split(jax.random.key(2024), n)
    _, states = reset_many(env, keys, params)
    maps = jax.device_get(states.map)
    gen = env.generator
    for i in range(n):
        m = unbatch(maps, i)
        check_map(m, params.resolution, params.robot_radius)
        lab, valid = np.asarray(m.box_label), np.asarray(m.box_valid)
        assert m.boxes.shape[-1] == gen.max_boxes and gen.max_boxes % 8 == 0  # padded box list
        if isinstance(gen, RandomObstacles):
            assert valid.any(), "all obstacles dropped (connectivity fallback on every try?)"
            assert (lab[valid] == OBJECT).all()
        elif gen.mode == "maze":  # spanning tree: nx * ny - 1 of the inner walls removed
            assert int((~valid[:gen.n_walls]).sum()) == gen.nx * gen.ny - 1
            assert not valid[gen.n_walls:].any() and (lab[:gen.n_walls] == WALL).all()
        else:  # halls: two wall pieces per wall, then the objects, then padding
            n_w, n_o = 2 * gen.n_walls, gen.n_objects
            assert (lab[:n_w] == WALL).all() and (lab[n_w:n_w + n_o] == OBJECT).all()
            assert not valid[n_w + n_o:].any()
    # same key -> same map; different keys -> different maps
    _, again = reset_many(env, keys[:1], params)
    assert tree_equal(unbatch(again.map, 0), unbatch(maps, 0))
    grids = {np.asarray(maps.grid[i]).tobytes() for i in range(n)}
    assert len(grids) == n, "different keys gave the same map"


def test_thesis_profile_layout():
    env, params = make_env("thesis-250")
    _, states = reset_many(env, jax.random.split(jax.random.key(2024), 3), params)
    assert states.map.grid.shape == (3, 250, 250)
    np.testing.assert_array_equal(np.asarray(states.map.start), [[10.0, 10.0]] * 3)
    np.testing.assert_array_equal(np.asarray(states.map.goal), [[240.0, 240.0]] * 3)
    n = np.asarray(states.map.box_valid).sum(-1)
    assert (n >= 1).all() and (n <= 30).all()


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_fixed_scenes(path):
    gen = FixedScene(path)
    params = gen.env_params()
    m = jax.device_get(gen(jax.random.key(0)))
    check_map(m, gen.resolution, params.robot_radius)
    assert tree_equal(m, jax.device_get(gen(jax.random.key(1))))  # the key is ignored


# --------------------------------------------------------------------------------------------
# Direct generator calls on small configs
# --------------------------------------------------------------------------------------------
def test_connected_agrees_with_numpy_bfs_where_it_says_connected():
    """``connected`` is conservative: whenever it accepts, the exact NumPy BFS agrees."""
    rng = np.random.default_rng(0)
    grids = []
    for density in np.linspace(0.0, 0.12, 24):
        g = (rng.random((12, 16)) < density).astype(np.int8) * OBJECT
        g[1, 1] = g[10, 14] = FREE
        grids.append(g)
    start, goal = jnp.array([1.5, 1.5]), jnp.array([14.5, 10.5])
    ok = np.asarray(jax.jit(jax.vmap(lambda g: connected(g, start, goal, 1.0, 0.5, 1)))(jnp.asarray(np.stack(grids))))
    assert ok.any() and not ok.all()
    for g, k in zip(grids, ok):
        if k:
            assert bfs_connected(robot_free(g, 1.0, 0.5), lattice_of(start, 1.0), lattice_of(goal, 1.0))


@pytest.mark.parametrize("coarsen", [1, 2])
def test_connected_treats_outside_as_wall(coarsen):
    """Robotino scale (r = 0.185 m, 0.05 m cells, as the robotino profile's generator): the only
    passage is a 0.35 m gap between the map's bottom border and a wall. The robot (0.37 m wide)
    cannot pass, so ``connected`` (documented as conservative: "connected" implies connected on
    the exact grid) must say False. An interior gap of the same width is rejected, a wide one accepted.
    """
    res, r = 0.05, 0.185
    h, w = 20, 40
    start, goal = np.array([0.3, 0.5]), np.array([1.7, 0.5])
    f = jax.jit(lambda g: connected(g, jnp.asarray(start), jnp.asarray(goal), res, r, coarsen))
    s, g_ = lattice_of(start, res), lattice_of(goal, res)

    border_gap = np.zeros((h, w), np.int8)
    border_gap[7:, 18:22] = WALL  # rows 0..6 (0.35 m) pass under the wall, along the border
    inner_gap = np.zeros((h, w), np.int8)
    inner_gap[:, 18:22] = WALL
    inner_gap[7:14, 18:22] = FREE  # the same 0.35 m gap, away from the border
    wide_gap = np.zeros((h, w), np.int8)
    wide_gap[:, 18:22] = WALL
    wide_gap[4:16, 18:22] = FREE  # 0.6 m
    for grid in (border_gap, inner_gap):
        assert not bfs_connected(robot_free(grid, res, r), s, g_)
    assert bfs_connected(robot_free(wide_gap, res, r), s, g_)
    assert not bool(f(jnp.asarray(inner_gap)))
    assert bool(f(jnp.asarray(wide_gap)))
    assert not bool(f(jnp.asarray(border_gap))), (
        "connected() passes the robot through a 0.35 m gap along the map border: the outside of "
        "the grid is not inflated (inflate() pads with free cells)")


# --------------------------------------------------------------------------------------------
# Lattice: maze spanning tree, halls
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("nx,ny", [(5, 3)])  # non-square on purpose; the 8 x 8 maze profile above
def test_maze_is_spanning_tree(nx, ny):
    """The open inner walls of a maze form a spanning tree of the rooms: nx*ny - 1 of them, joining
    every room (rebuilt from the map's box list: wall k is open iff box k is invalid), and every
    room is reachable by the robot (NumPy BFS)."""
    gen = Lattice(mode="maze", nx=nx, ny=ny, cell=6, wall=2)
    keys = jax.random.split(jax.random.key(nx * 10 + ny), 3)
    f = jax.jit(jax.vmap(gen))
    maps = jax.device_get(f(keys))
    n_v, n_walls = (nx - 1) * ny, (nx - 1) * ny + nx * (ny - 1)
    assert gen.n_walls == n_walls and maps.boxes.shape[-1] == gen.max_boxes >= n_walls
    for i in range(3):
        m = unbatch(maps, i)
        valid = np.asarray(m.box_valid)
        assert not valid[n_walls:].any()  # padding
        removed = int((~valid[:n_walls]).sum())
        assert removed == nx * ny - 1, f"{removed} walls removed, a spanning tree removes {nx * ny - 1}"
        check_map(m, 1.0, 0.5)
        ov = ~valid[:n_v].reshape(nx - 1, ny)  # ov[a, b] joins rooms (a, b) and (a + 1, b)
        oh = ~valid[n_v:n_walls].reshape(nx, ny - 1)  # oh[a, b] joins rooms (a, b) and (a, b + 1)
        boxes = np.asarray(m.boxes).T
        for a in range(nx - 1):  # the vertical wall boxes sit on x = (a + 1) * cell
            assert boxes[a * ny, 0] == (a + 1) * gen.cell
        seen, todo = {(0, 0)}, [(0, 0)]
        while todo:
            a, b = todo.pop()
            nbrs = []
            if a + 1 < nx and ov[a, b]:
                nbrs.append((a + 1, b))
            if a > 0 and ov[a - 1, b]:
                nbrs.append((a - 1, b))
            if b + 1 < ny and oh[a, b]:
                nbrs.append((a, b + 1))
            if b > 0 and oh[a, b - 1]:
                nbrs.append((a, b - 1))
            for n in nbrs:
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        assert len(seen) == nx * ny, "the open walls do not join every room"
        free = robot_free(m.grid, 1.0, 0.5)
        for ri in range(nx):
            for rj in range(ny):
                c = np.asarray(gen._room_centre(ri, rj))
                assert bfs_connected(free, lattice_of(np.asarray(m.start), 1.0), lattice_of(c, 1.0))
    assert len({maps.grid[i].tobytes() for i in range(3)}) == 3
    assert tree_equal(maps, jax.device_get(f(keys)))
