"""Tests of the scene-file loader, the box decomposition and the FixedScene generator."""
from collections import deque
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import jaxnav
from jaxnav import grid as grid_math
from jaxnav.generators.scene_file import (
    PARAM_KEYS,
    FixedScene,
    SceneData,
    SceneError,
    check_scene,
    grid_to_boxes,
    load_scene,
    reachable,
    scene_env_params,
    scene_map,
)
from jaxnav.types import BOX_MULTIPLE, FREE, OBJECT, WALL, EnvParams

SCENES = Path(__file__).resolve().parent.parent / "scenes"
SHIPPED = ["office", "corridor", "tiny", "warehouse"]
ROBOT_RADIUS = 0.5

HEADER = "# a test scene\njaxnav-scene: 1\nresolution: 1.0\n"
GOOD = HEADER + "map:\n#####\n#S.G#\n#####\n"  # map: on line 4, rows on lines 5-7


def write(tmp_path, text, name="x.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def rasterize(boxes, labels, shape, res):
    """Paint the boxes back onto a grid; fails if a box is off the cell lattice or boxes overlap."""
    grid = np.zeros(shape, np.int8)
    cover = np.zeros(shape, int)
    for (x0, y0, x1, y1), lab in zip(boxes, labels):
        c = np.array([x0, y0, x1, y1]) / res
        assert np.allclose(c, np.round(c)), "box edge not on a cell edge"
        j0, i0, j1, i1 = np.round(c).astype(int)
        assert 0 <= j0 < j1 <= shape[1] and 0 <= i0 < i1 <= shape[0]
        grid[i0:i1, j0:j1] = lab
        cover[i0:i1, j0:j1] += 1
    assert cover.max(initial=0) <= 1, "boxes overlap"
    return grid


def box_distance(points, boxes):
    """Distance from each point [N, 2] to the nearest box [K, 4] or to the outside of the map."""
    lo, hi = boxes[None, :, :2], boxes[None, :, 2:]
    d = np.maximum(np.maximum(lo - points[:, None], points[:, None] - hi), 0.0)
    return np.sqrt((d**2).sum(-1)).min(axis=1, initial=np.inf)


def clearance(scene, points):
    """Centre-to-obstacle distance, counting the outside of the grid as wall."""
    boxes, _ = grid_to_boxes(scene.grid, scene.resolution)
    w, h = scene.width * scene.resolution, scene.height * scene.resolution
    edge = np.minimum.reduce([points[:, 0], points[:, 1], w - points[:, 0], h - points[:, 1]])
    return np.minimum(box_distance(points, boxes), edge)


def disc_connected(scene, radius, step=0.125):
    """BFS over a fine lattice of disc centres that keep the disc off every obstacle."""
    w, h = scene.width * scene.resolution, scene.height * scene.resolution
    xs, ys = np.arange(0.0, w + 1e-9, step), np.arange(0.0, h + 1e-9, step)
    pts = np.stack(np.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    free = (clearance(scene, pts) > radius).reshape(len(ys), len(xs))
    s = tuple(np.round(scene.start[::-1] / step).astype(int))
    g = tuple(np.round(scene.goal[::-1] / step).astype(int))
    assert free[s] and free[g]
    seen, todo = {s}, deque([s])
    while todo:
        i, j = todo.popleft()
        for n in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n] and n not in seen:
                seen.add(n)
                todo.append(n)
    return g in seen


def test_good_file_and_orientation(tmp_path):
    text = HEADER + "max_range: 4.5  # inline comment\nmax_steps: 50\nmap:\n#####\n#S..#\n#..G#\n##o##\n\n\n"
    scene = load_scene(write(tmp_path, text))
    assert scene.grid.dtype == np.int8 and scene.grid.shape == (4, 5)
    assert scene.grid[0].tolist() == [WALL, WALL, OBJECT, WALL, WALL]  # last text line = row 0
    assert scene.grid[3].tolist() == [WALL] * 5
    np.testing.assert_allclose(scene.start, [1.5, 2.5])
    np.testing.assert_allclose(scene.goal, [3.5, 1.5])
    assert scene.start.dtype == np.float32 and scene.resolution == 1.0
    assert scene.params == {"max_range": 4.5, "max_steps": 50} and isinstance(scene.params["max_steps"], int)
    assert scene.name == "x" and scene.path.endswith("x.txt")
    params = scene_env_params(scene, EnvParams(robot_radius=0.3))
    assert (params.max_range, params.max_steps, params.robot_radius, params.resolution) == (4.5, 50, 0.3, 1.0)


def test_header_start_goal(tmp_path):
    text = HEADER + "name: demo\nstart: 1.2 1.7\ngoal: 3.0 1.0\nmap:\n.....\n.....\n"
    scene = load_scene(write(tmp_path, text))
    assert scene.name == "demo"
    np.testing.assert_allclose(scene.start, [1.2, 1.7])
    assert not scene.grid.any()


@pytest.mark.parametrize(
    "text, line, what",
    [
        (GOOD.replace("#S.G#\n", "#S.G\n"), 6, "map row has 4 cells, expected 5"),
        (GOOD.replace("#S.G#", "#SxG#"), 6, "unknown map character 'x'"),
        (GOOD.replace("#S.G#", "#S G#"), 6, "unknown map character ' '"),
        (HEADER + "start: 1 1\n", 4, "missing 'map:' section"),
        ("", 1, "missing 'map:' section"),
        ("jaxnav-scene: 1\nmap:\n#S.G#\n", 2, "missing header key 'resolution'"),
        (HEADER + "resolution: 2.0\nmap:\n#S.G#\n", 4, "duplicate header key 'resolution' (first given on line 3)"),
        (HEADER + "foo: 1\nmap:\n#S.G#\n", 4, "unknown header key 'foo'; allowed keys: jaxnav-scene"),
        (HEADER + "resolution\nmap:\n#S.G#\n", 4, "expected 'key: value'"),
        (HEADER + "max_range:\nmap:\n#S.G#\n", 4, "'max_range' has no value"),
        (HEADER.replace("1.0", "abc") + "map:\n#S.G#\n", 3, "bad number for 'resolution'"),
        (HEADER.replace("1.0", "0") + "map:\n#S.G#\n", 3, "resolution must be > 0"),
        (HEADER + "max_steps: 1.5\nmap:\n#S.G#\n", 4, "bad number for 'max_steps'"),
        (HEADER + "d_win: nan\nmap:\n#S.G#\n", 4, "not finite"),
        (HEADER + "start: 1 x\nmap:\n....G\n", 4, "bad number for 'start'"),
        (HEADER + "start: 1\nmap:\n....G\n", 4, "'start' needs two numbers"),
        ("resolution: 1.0\nmap:\n#S.G#\n", 1, "missing version line 'jaxnav-scene: 1'"),
        (HEADER.replace("scene: 1", "scene: 2") + "map:\n#S.G#\n", 2, "unsupported format version '2'"),
        (HEADER + "start: 5.0 0.5\nmap:\n....G\n", 4, "start (5, 0.5) is outside the map"),
        (HEADER + "goal: 1.0 -0.1\nmap:\nS....\n", 4, "goal (1, -0.1) is outside the map"),
        (HEADER + "start: 0.5 0.5\nmap:\n#...G\n", 4, "start (0.5, 0.5) is inside an occupied cell"),
        (HEADER + "goal: 2.5 1.5\nmap:\n..o..\nS....\n", 4, "goal (2.5, 1.5) is inside an occupied cell"),
        (HEADER + "map:\n#S..#\n", 4, "missing goal: no 'goal:' header line and no 'G' cell"),
        (HEADER + "map:\n#..G#\n", 4, "missing start"),
        (HEADER + "map:\n#S..#\n#..S#\n#..G#\n", 6, "second 'S' cell (first on line 5)"),
        (HEADER + "map:\n#SG.#\n#..G#\n", 6, "second 'G' cell"),
        (HEADER + "start: 1.5 0.5\nmap:\n#S.G#\n", 6, "start given twice: header line 4"),
        (HEADER + "map:\n\n\n", 4, "empty map"),
        (HEADER + "map: rows\n#S.G#\n", 4, "'map:' must be alone"),
    ],
)
def test_errors(tmp_path, text, line, what):
    path = write(tmp_path, text, "bad_scene.txt")
    with pytest.raises(SceneError) as err:
        load_scene(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}:{line}: "), msg
    assert what in msg, msg
    assert isinstance(err.value, ValueError) and err.value.line == line


def test_hash_rows_in_map_are_walls(tmp_path):
    scene = load_scene(write(tmp_path, HEADER + "map:  # rows follow\n#S..\n#...\n#.G.\n"))
    assert scene.grid.shape == (3, 4) and scene.grid[:, 0].tolist() == [WALL] * 3
    np.testing.assert_allclose(scene.start, [1.5, 2.5])


def test_missing_file(tmp_path):
    path = tmp_path / "nope.txt"
    with pytest.raises(SceneError, match="nope.txt"):
        load_scene(path)


def test_max_boxes(tmp_path):
    path = write(tmp_path, GOOD)
    assert len(grid_to_boxes(load_scene(path).grid, 1.0)[1]) == 4
    load_scene(path, max_boxes=4)
    with pytest.raises(SceneError, match=r"x.txt:4: map decomposes into 4 boxes, more than max_boxes=2"):
        load_scene(path, max_boxes=2)
    with pytest.raises(SceneError, match="more than max_boxes=2"):
        scene_map(load_scene(path), max_boxes=2)
    m = scene_map(load_scene(path), max_boxes=5)
    assert m.boxes.shape == (4, 5) and m.box_valid.tolist() == [True] * 4 + [False]
    assert not np.asarray(m.boxes[:, 4:]).any()


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenes(name):
    scene = load_scene(SCENES / f"{name}.txt")
    assert isinstance(scene, SceneData) and scene.name == name
    assert set(scene.params) <= set(PARAM_KEYS)
    boxes, labels = grid_to_boxes(scene.grid, scene.resolution)
    np.testing.assert_array_equal(rasterize(boxes, labels, scene.grid.shape, scene.resolution), scene.grid)
    ends = np.stack([scene.start, scene.goal])
    assert (clearance(scene, ends) - ROBOT_RADIUS >= 1.0 - 1e-6).all()
    assert disc_connected(scene, ROBOT_RADIUS)


def test_shipped_sizes():
    sizes = {n: (load_scene(SCENES / f"{n}.txt").grid.shape, load_scene(SCENES / f"{n}.txt").resolution) for n in SHIPPED}
    assert sizes == {"office": ((30, 40), 0.5), "corridor": ((20, 60), 1.0), "tiny": ((10, 12), 1.0),
                     "warehouse": ((60, 80), 1.0)}
    assert (load_scene(SCENES / "office.txt").grid == OBJECT).any()


def test_grid_to_boxes_greedy_order():
    grid = np.array([[1, 1, 2], [1, 1, 0], [0, 1, 1]], np.int8)  # row 0 = bottom
    boxes, labels = grid_to_boxes(grid, 0.5)
    np.testing.assert_array_equal(boxes, [[0, 0, 1, 1], [1, 0, 1.5, 0.5], [0.5, 1, 1.5, 1.5]])
    np.testing.assert_array_equal(labels, [WALL, OBJECT, WALL])
    assert boxes.dtype == np.float32 and labels.dtype == np.int8
    b0, l0 = grid_to_boxes(np.zeros((3, 4), np.int8), 1.0)
    assert b0.shape == (0, 4) and l0.shape == (0,)


@settings(derandomize=True, deadline=None, database=None, max_examples=200)
@given(
    grid=hnp.arrays(np.int8, st.tuples(st.integers(1, 9), st.integers(1, 9)), elements=st.sampled_from([FREE, WALL, OBJECT])),
    res=st.sampled_from([0.25, 0.5, 1.0, 2.0]),
)
def test_grid_to_boxes_exact_cover(grid, res):
    boxes, labels = grid_to_boxes(grid, res)
    np.testing.assert_array_equal(rasterize(boxes, labels, grid.shape, res), grid)
    assert (labels != FREE).all()
    b2, l2 = grid_to_boxes(grid, res)
    np.testing.assert_array_equal(boxes, b2)
    np.testing.assert_array_equal(labels, l2)


def test_fixed_scene_jit_vmap():
    gen = FixedScene(SCENES / "tiny.txt")
    assert (gen.width, gen.height, gen.resolution) == (12, 10, 1.0)
    assert gen.env_params().max_steps == 200
    m = gen(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(m.grid), gen.scene.grid)
    assert m.grid.dtype == jnp.int8 and m.box_valid.dtype == jnp.bool_ and m.boxes.dtype == jnp.float32
    mj = jax.jit(gen)(jax.random.PRNGKey(1))
    jax.tree.map(np.testing.assert_array_equal, m, mj)
    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    for batched in (jax.vmap(gen)(keys), jax.jit(jax.vmap(gen))(keys)):
        for leaf, single in zip(jax.tree.leaves(batched), jax.tree.leaves(m)):
            assert leaf.shape == (3,) + single.shape
            np.testing.assert_array_equal(leaf, np.broadcast_to(single, leaf.shape))


def test_fixed_scene_from_scenedata_padded():
    scene = load_scene(SCENES / "office.txt")
    gen = FixedScene(scene, max_boxes=64)
    assert gen.scene is scene and gen.max_boxes == 64
    m = jax.jit(jax.vmap(gen))(jax.random.split(jax.random.PRNGKey(0), 3))
    assert m.boxes.shape == (3, 4, 64) and m.grid.shape == (3, 30, 40)


def test_connectivity_check_detects_a_narrow_gap():
    scene = load_scene(SCENES / "tiny.txt")
    narrowed = scene.grid.copy()
    narrowed[2, 5] = WALL  # leaves a 1 m gap: too narrow for a 0.5 m radius disc
    blocked = SceneData(narrowed, scene.resolution, scene.start, scene.goal, scene.name, scene.path, scene.params)
    assert disc_connected(scene, ROBOT_RADIUS) and not disc_connected(blocked, ROBOT_RADIUS)


# --------------------------------------------------------------------------------------------
# Issue 20: all-free maps, degenerate scenes, BOM, the map not folded as a constant
# --------------------------------------------------------------------------------------------
FREE_MAP = "..........\n.S......G.\n..........\n"  # 10 x 3 cells, no occupied cell


def ray_to_border(p, theta, size):
    """Distance from ``p`` along heading ``theta`` to the border of [0, W] x [0, H] (hand geometry)."""
    d = np.array([np.cos(theta), np.sin(theta)])
    t = [((size[k] if d[k] > 0 else 0.0) - p[k]) / d[k] for k in range(2) if abs(d[k]) > 1e-12]
    return min(t)


def test_all_free_scene_runs(tmp_path):
    """Used to fail in env.reset: 'zero-size array to reduction operation min' (no boxes)."""
    path = write(tmp_path, HEADER + "map:\n" + FREE_MAP)
    env, params = jaxnav.make(f"scene:{path}")
    obs, state = jax.jit(env.reset)(jax.random.key(0), params)
    assert env.generator.max_boxes == BOX_MULTIPLE  # padding boxes only
    assert not np.asarray(state.map.box_valid).any()
    # the readings are the distances to the border (the outside is wall), from the rim, / R
    theta = float(state.theta)
    want = [min(ray_to_border([1.5, 1.5], theta + np.deg2rad(40 * i), (10.0, 3.0)) - 0.5, params.max_range)
            / params.max_range for i in range(9)]
    np.testing.assert_allclose(np.asarray(obs[:9]), want, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(obs[11:]), 1.0)  # every ray ends on the border: a wall
    out = jax.jit(env.step)(jax.random.key(1), state, 7, params)  # one step back
    assert np.isfinite(np.asarray(out[0])).all() and np.isfinite(float(out[2]))


def degenerate_cases():
    wall = "....#....\n....#....\n.S..#..G.\n....#....\n....#....\n"  # a wall from border to border
    gap1 = "....#....\n....#....\n.S.....G.\n....#....\n....#....\n"  # a 1 m gap in it
    return [
        ("unreachable", wall, {}, "goal (7.5, 2.5) is unreachable from start (1.5, 2.5)"),
        ("gap too narrow", gap1, {}, "goal (7.5, 2.5) is unreachable from start (1.5, 2.5)"),
        ("start == goal", "start: 2.5 2.5\ngoal: 2.5 2.5\nmap:\n.....\n.....\n.....\n.....\n.....\n", {},
         "start (2.5, 2.5) is 0 m from goal (2.5, 2.5), within d_win=2"),
        ("start within d_win", ".........\n.S..G....\n.........\n", {}, "start (1.5, 1.5) is 3 m from goal (4.5, 1.5), "
         "within d_win=3"),
        ("start touches a wall", "#........\n#S.....G.\n#........\n", {}, "start (1.5, 1.5) has no room for the robot"),
        ("start touches the border", "start: 0.5 1.5\nmap:\n.........\n.......G.\n.........\n", {},
         "start (0.5, 1.5) has no room for the robot: its centre is 0.5 m from"),
        ("goal touches an object", ".........\n.S.....Go\n.........\n", {}, "goal (7.5, 1.5) has no room"),
        ("robot wider than the corridor", FREE_MAP, {"robot_radius": 1.6}, "start (1.5, 1.5) has no room for the "
         "robot: its centre is 1.5 m from the nearest obstacle or the map border, so the rim clearance -0.1 m is "
         "<= d_col=0.05 (robot_radius=1.6)"),
    ]


@pytest.mark.parametrize("name, body, over, what", degenerate_cases(), ids=[c[0] for c in degenerate_cases()])
def test_degenerate_scenes_refused(tmp_path, name, body, over, what):
    """Used to load and run silently: SPL nan, success or collision at step 0 in every episode."""
    text = HEADER + ("d_win: 3\n" if name == "start within d_win" else "") + ("" if "map:" in body else "map:\n") + body
    path = write(tmp_path, text, "degenerate.txt")
    load_scene(path)  # well-formed: refused only once the robot is known
    with pytest.raises(SceneError) as err:
        jaxnav.make(f"scene:{path}", **over)
    assert isinstance(err.value, ValueError) and str(err.value).startswith(f"{path}: "), str(err.value)
    assert what in str(err.value), str(err.value)
    with pytest.raises(SceneError, match="degenerate.txt"):  # the same check through load_scene / FixedScene
        load_scene(path, params=EnvParams(**over))
    with pytest.raises(SceneError, match="degenerate.txt"):
        FixedScene(path, params=EnvParams(**over))


def test_scene_check_follows_the_robot(tmp_path):
    """The check uses the final params: a 1 m gap passes a 0.4 m robot (make override or header)."""
    gap1 = "....#....\n....#....\n.S.....G.\n....#....\n....#....\n"
    path = write(tmp_path, HEADER + "map:\n" + gap1)
    env, params = jaxnav.make(f"scene:{path}", robot_radius=0.4)
    assert params.robot_radius == 0.4
    jaxnav.make(f"scene:{write(tmp_path, HEADER + 'robot_radius: 0.4' + chr(10) + 'map:' + chr(10) + gap1, 'y.txt')}")
    with pytest.raises(SceneError, match="unreachable"):
        jaxnav.make(f"scene:{path}", robot_radius=0.4, d_col=0.11)  # 0.4 + 0.11 > 0.5: no longer fits


def test_reachable_gap_widths():
    """Hand cases on scenes/tiny.txt (a 2 m gap): a disc passes iff radius + d_col < 1 m."""
    scene = load_scene(SCENES / "tiny.txt")
    assert reachable(scene, 0.5, 0.05) and reachable(scene, 0.94, 0.05)
    assert not reachable(scene, 0.95, 0.05) and not reachable(scene, 1.2)
    # grid.connected grows obstacles by whole cells and closes this gap (why check_scene does not use it)
    assert not bool(grid_math.connected(jnp.asarray(scene.grid), jnp.asarray(scene.start), jnp.asarray(scene.goal),
                                        1.0, 0.5))
    for name in SHIPPED + ["open"]:  # every shipped scene passes for its own params
        check_scene(load_scene(SCENES / f"{name}.txt"), scene_env_params(load_scene(SCENES / f"{name}.txt")))


@settings(derandomize=True, deadline=None, database=None, max_examples=40)
@given(
    grid=hnp.arrays(np.int8, st.tuples(st.integers(3, 7), st.integers(3, 7)), elements=st.sampled_from([FREE, FREE, OBJECT])),
    res=st.sampled_from([0.5, 1.0]),
    radius=st.sampled_from([0.2, 0.3, 0.45, 0.6]),
    cells=st.tuples(st.integers(0, 48), st.integers(0, 48)),
)
def test_reachable_matches_fine_bfs(grid, res, radius, cells):
    """``reachable`` against a BFS over a lattice 4x finer (``disc_connected``, independent code)."""
    free = np.argwhere(grid == FREE)
    if len(free) < 2:
        return
    a, b = free[cells[0] % len(free)], free[cells[1] % len(free)]
    start, goal = (np.array([(c[1] + 0.5) * res, (c[0] + 0.5) * res], np.float32) for c in (a, b))
    scene = SceneData(grid, res, start, goal, "h", "h.txt", {})
    if (clearance(scene, np.stack([start, goal])) <= radius).any() or (a == b).all():
        return
    assert reachable(scene, radius) == disc_connected(scene, radius, step=res / 8)


def test_utf8_bom_accepted(tmp_path):
    """A BOM used to turn the first header line into an unknown key / a refused line."""
    plain = load_scene(write(tmp_path, GOOD))
    for text in (GOOD, "jaxnav-scene: 1\nresolution: 1.0\nmap:\n#####\n#S.G#\n#####\n"):
        path = tmp_path / "bom.txt"
        path.write_bytes(b"\xef\xbb\xbf" + text.encode())
        scene = load_scene(path)
        np.testing.assert_array_equal(scene.grid, plain.grid)
        np.testing.assert_array_equal(scene.start, plain.start)


def test_fixed_map_is_not_constant_folded():
    """The scene's map must reach XLA as opaque data: with the map baked in as a constant, XLA
    constant-folded the planning grid's inflation (2 min for a 2000 x 2000 scene). The inflation
    (``grid.dilate``: ORs of shifted copies, or a reduce-window for large radii) must stay in the
    compiled program."""
    gen = FixedScene(SCENES / "tiny.txt")
    f = jax.jit(jax.vmap(lambda k: grid_math.planning_grid(gen(k), 1.0, 0.5)[0]))
    hlo = f.lower(jax.random.split(jax.random.key(0), 2)).compile().as_text()
    assert "reduce-window" in hlo or " or(" in hlo, "the planning grid was folded into a constant"
    np.testing.assert_array_equal(np.asarray(f(jax.random.split(jax.random.key(1), 2))[0]),
                                  np.asarray(grid_math.planning_grid(scene_map(gen.scene), 1.0, 0.5)[0]))


@pytest.mark.parametrize("sub", [2, 4])
def test_lattice_clearance_matches_distance_transform(sub):
    """The row-by-row disc dilation of ``_lattice_free`` against SciPy's exact Euclidean distance
    transform of the same occupied lattice points (built here cell by cell)."""
    from scipy import ndimage

    from jaxnav.generators.scene_file import _lattice_free

    for name in ("tiny", "office"):
        scene = load_scene(SCENES / f"{name}.txt")
        h, w = scene.grid.shape
        occ = np.zeros((sub * h + 1, sub * w + 1), bool)
        for i, j in np.argwhere(scene.grid != FREE):
            occ[sub * i:sub * i + sub + 1, sub * j:sub * j + sub + 1] = True
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        dist = ndimage.distance_transform_edt(~occ) * scene.resolution / sub
        for margin in (0.3, 0.5, 0.55, 1.0, 1.01, 2.37):
            np.testing.assert_array_equal(_lattice_free(scene, margin, sub), dist > margin)
