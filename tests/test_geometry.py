"""Ray casting and the other geometry primitives against slow NumPy references.

The reference intersects every ray with EVERY occupied grid cell as a square (float64 slab
test per cell) plus the map border, so it checks both the analytic box path of
``sensors.cast`` (boxes from the generator / ``grid_to_boxes``) and the DDA grid path
independently of how the boxes were built.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from helpers import SMALL_B, make_env, map_from_grid, no_discs, small_batch
from jaxnav import geometry, sensors
from jaxnav.generators.random_obstacles import RandomObstacles
from jaxnav.types import NUM_RAYS, OBJECT, WALL, Discs, EnvParams

TOL = 1e-5  # relative to the capped range

# --------------------------------------------------------------------------------------------
# NumPy references (float64)
# --------------------------------------------------------------------------------------------


def ref_slab(o, d, x0, y0, x1, y1):
    """Entry distance of ray o + t d (t >= 0) into each closed box; inf on a miss (float64)."""
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    t_lo = np.zeros_like(x0, dtype=np.float64)
    t_hi = np.full_like(x0, np.inf, dtype=np.float64)
    for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
        if abs(d[k]) < 1e-15:
            inside = (o[k] >= lo) & (o[k] <= hi)
            t_hi = np.where(inside, t_hi, -np.inf)
        else:
            a, b = (lo - o[k]) / d[k], (hi - o[k]) / d[k]
            t_lo = np.maximum(t_lo, np.minimum(a, b))
            t_hi = np.minimum(t_hi, np.maximum(a, b))
    return np.where(t_hi >= t_lo, t_lo, np.inf)


def ref_border(o, d, width, height):
    t = np.inf
    for k, size in enumerate((width, height)):
        if d[k] > 1e-15:
            t = min(t, (size - o[k]) / d[k])
        elif d[k] < -1e-15:
            t = min(t, -o[k] / d[k])
    return max(t, 0.0)


def ref_cast(grid, res, o, dirs):
    """Per ray: (distance to the first occupied cell or the border, {labels tied at that distance})."""
    grid = np.asarray(grid)
    h, w = grid.shape
    ii, jj = np.nonzero(grid)
    x0, y0 = jj * res, ii * res
    x1, y1 = x0 + res, y0 + res
    labels = grid[ii, jj].astype(int)
    ts, label_sets = [], []
    for d in np.asarray(dirs, np.float64):
        t_cells = ref_slab(o, d, x0, y0, x1, y1)
        t_b = ref_border(np.asarray(o, np.float64), d, w * res, h * res)
        t_all = np.concatenate([t_cells, [t_b]])
        lab_all = np.concatenate([labels, [WALL]])
        t_min = t_all.min()
        ts.append(t_min)
        label_sets.append(set(lab_all[t_all <= t_min + 1e-7].tolist()))
    return np.array(ts), label_sets


def ref_ray_discs(o, d, c, r):
    oc = np.asarray(o, np.float64) - np.asarray(c, np.float64)
    b = float(np.dot(d, oc))
    cc = float(np.dot(oc, oc)) - r * r
    disc = b * b - cc
    if disc < 0:
        return np.inf
    sq = np.sqrt(disc)
    t_far = -b + sq
    if t_far < 0:
        return np.inf
    return max(-b - sq, 0.0)


def ref_point_box(p, box):
    x0, y0, x1, y1 = box
    dx = max(x0 - p[0], 0.0, p[0] - x1)
    dy = max(y0 - p[1], 0.0, p[1] - y1)
    return float(np.hypot(dx, dy))


# --------------------------------------------------------------------------------------------
# Jitted functions under test (compiled once per shape, reused by every example)
# --------------------------------------------------------------------------------------------
def _cast_fn(grid_dda: int):
    def f(m, params, o, theta):
        return sensors.cast(o, sensors.ray_directions(theta), m, no_discs(), params, grid_dda=grid_dda)
    return f


@functools.lru_cache(maxsize=None)
def cast_many(grid_dda: int):
    """(maps [B], params, o [B, P, 2], theta [B, P]) -> t, labels [B, P, 9]."""
    inner = jax.vmap(_cast_fn(grid_dda), in_axes=(None, None, 0, 0))
    return jax.jit(jax.vmap(inner, in_axes=(0, None, 0, 0)))


@functools.lru_cache(maxsize=None)
def cast_one(grid_dda: int):
    return jax.jit(_cast_fn(grid_dda))


@functools.lru_cache(maxsize=None)
def sense_one(grid_dda: int):
    return jax.jit(lambda m, params, o, theta: sensors.sense(jax.random.key(0), o, theta, m, no_discs(), params,
                                                              grid_dda=grid_dda))


def ray_dirs_np(theta):
    return np.asarray(sensors.ray_directions(jnp.float32(theta)), np.float64)


def assert_cast_matches_ref(grid, res, o, theta, t, lab, cap, where=""):
    """One pose: capped distances within TOL * cap of the reference, labels agree except ties."""
    dirs = ray_dirs_np(theta)  # the float32 directions the env actually uses
    t_ref, lab_ref = ref_cast(grid, res, o, dirs)
    t = np.asarray(t, np.float64)
    np.testing.assert_allclose(np.minimum(t, cap), np.minimum(t_ref, cap), rtol=0, atol=TOL * cap,
                               err_msg=f"{where} o={o} theta={theta}")
    for i in range(NUM_RAYS):
        if t_ref[i] < cap * (1 - TOL):
            if int(lab[i]) not in lab_ref[i]:
                # a near-tie within float32 resolution is not a disagreement
                near = ref_cast_labels_within(grid, res, o, dirs[i], t_ref[i] + TOL * cap)
                assert int(lab[i]) in near, (f"{where} ray {i}: label {int(lab[i])} vs reference {lab_ref[i]} "
                                             f"(t={t[i]}, t_ref={t_ref[i]}, o={o}, theta={theta})")


def ref_cast_labels_within(grid, res, o, d, t_max):
    grid = np.asarray(grid)
    h, w = grid.shape
    ii, jj = np.nonzero(grid)
    t_cells = ref_slab(o, d, jj * res, ii * res, jj * res + res, ii * res + res)
    out = set(grid[ii, jj][t_cells <= t_max].astype(int).tolist())
    if ref_border(np.asarray(o, np.float64), d, w * res, h * res) <= t_max:
        out.add(WALL)
    return out


# --------------------------------------------------------------------------------------------
# Agreement with the reference on generated and hand-built maps
# --------------------------------------------------------------------------------------------
def test_cast_matches_reference_random_obstacles():
    """RandomObstacles maps of the small profile (the batched reset shared with test_env)."""
    env, params = make_env("small")
    assert isinstance(env.generator, RandomObstacles)
    maps = small_batch(7)[1].map
    n_maps, n_poses = SMALL_B, 32
    rng = np.random.default_rng(0)
    o = rng.uniform([0.01, 0.01], [31.99, 31.99], (n_maps, n_poses, 2)).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, (n_maps, n_poses)).astype(np.float32)
    cap = params.max_range + params.robot_radius
    dda = geometry.dda_trip_count(cap, params.resolution)
    results = {name: jax.device_get(cast_many(g)(maps, params, o, theta)) for name, g in (("boxes", 0), ("dda", dda))}
    grids = np.asarray(maps.grid)
    assert (grids == OBJECT).any(), "the maps should hold obstacles"
    for b in range(n_maps):
        for p in range(n_poses):
            for name, (t, lab) in results.items():
                assert_cast_matches_ref(grids[b], 1.0, o[b, p], theta[b, p], t[b, p], lab[b, p], cap,
                                        where=f"{name} map {b} pose {p}")


def random_label_grid(rng, h, w, density):
    g = np.zeros((h, w), np.int8)
    occ = rng.random((h, w)) < density
    g[occ] = rng.choice([WALL, OBJECT], occ.sum())
    return g


MIX_SHAPE, MIX_K = (10, 12), 128  # non-square on purpose (x/y swaps)


def stack_maps(maps):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *maps)


def test_cast_matches_reference_mixed_labels_half_metre_cells():
    """Walls and objects mixed cell by cell, 0.5 m cells: boxes and DDA both equal the reference."""
    rng = np.random.default_rng(1)
    res, n_maps, n_poses = 0.5, 6, 16
    params = EnvParams(resolution=res, robot_radius=0.25, max_range=2.5, d_cozy=1.0)
    grids = [random_label_grid(rng, *MIX_SHAPE, 0.25) for _ in range(n_maps)]
    maps = stack_maps([map_from_grid(g, (0.1, 0.1), (0.2, 0.2), res, MIX_K) for g in grids])
    h, w = MIX_SHAPE
    o = rng.uniform([0.01, 0.01], [w * res - 0.01, h * res - 0.01], (n_maps, n_poses, 2)).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, (n_maps, n_poses)).astype(np.float32)
    cap = params.max_range + params.robot_radius
    dda = geometry.dda_trip_count(cap, res)
    for name, g in (("boxes", 0), ("dda", dda)):
        t, lab = jax.device_get(cast_many(g)(maps, params, o, theta))
        for b in range(n_maps):
            for p in range(n_poses):
                assert_cast_matches_ref(grids[b], res, o[b, p], theta[b, p], t[b, p], lab[b, p], cap,
                                        where=f"{name} map {b} pose {p}")


def test_cast_origin_inside_obstacle_reads_zero():
    g = np.zeros(MIX_SHAPE, np.int8)
    g[4, 5] = OBJECT
    m = map_from_grid(g, (0.1, 0.1), (0.2, 0.2), 1.0, MIX_K)
    params = EnvParams(max_range=3.0)
    for g_dda in (0, geometry.dda_trip_count(3.5, 1.0)):
        t, lab = cast_one(g_dda)(m, params, jnp.array([5.5, 4.5]), jnp.float32(0.3))
        np.testing.assert_array_equal(np.asarray(t), 0.0)
        np.testing.assert_array_equal(np.asarray(lab), OBJECT)


def test_cast_empty_map_hits_border_as_wall():
    g = np.zeros(MIX_SHAPE, np.int8)  # 12 m wide, 10 m high
    m = map_from_grid(g, (0.1, 0.1), (0.2, 0.2), 1.0, MIX_K)
    params = EnvParams(max_range=20.0, d_cozy=2.0)
    o = np.array([3.0, 2.5], np.float32)
    for g_dda in (0, geometry.dda_trip_count(20.5, 1.0)):
        t, lab = cast_one(g_dda)(m, params, jnp.asarray(o), jnp.float32(0.0))
        t_ref, _ = ref_cast(g, 1.0, o, ray_dirs_np(0.0))
        np.testing.assert_allclose(np.asarray(t), t_ref, atol=1e-4)
        assert np.asarray(t)[0] == np.float32(9.0)  # ray 0 along +x to the right border
        np.testing.assert_array_equal(np.asarray(lab), WALL)


# --------------------------------------------------------------------------------------------
# Hypothesis properties
# --------------------------------------------------------------------------------------------
PROP_RES = 0.5
PROP_PARAMS = EnvParams(resolution=PROP_RES, robot_radius=0.25, max_range=2.0, d_cozy=1.0)
PROP_DDA = geometry.dda_trip_count(PROP_PARAMS.max_range + PROP_PARAMS.robot_radius, PROP_RES)

cells = st.sampled_from([0, 0, 0, WALL, OBJECT])
frac = st.floats(0.05, 0.95)
angle = st.floats(-3.14159, 3.14159)


def pose_in_cell(i, j, fx, fy, res=PROP_RES):
    return np.array([(j + fx) * res, (i + fy) * res], np.float32)


def readings_both(m, o, theta):
    out = []
    for g_dda in (0, PROP_DDA):
        dist, lab = sense_one(g_dda)(m, PROP_PARAMS, jnp.asarray(o), jnp.float32(theta))
        out.append((np.asarray(dist), np.asarray(lab)))
    return out


@settings(max_examples=40)
@given(grid=hnp.arrays(np.int8, MIX_SHAPE, elements=cells), i=st.integers(0, MIX_SHAPE[0] - 1),
       j=st.integers(0, MIX_SHAPE[1] - 1), fx=frac, fy=frac, theta=angle)
def test_readings_bounded(grid, i, j, fx, fy, theta):
    m = map_from_grid(grid, (0.1, 0.1), (0.2, 0.2), PROP_RES, MIX_K)
    o = pose_in_cell(i, j, fx, fy)
    (d_box, l_box), (d_dda, l_dda) = readings_both(m, o, theta)
    for dist, lab in ((d_box, l_box), (d_dda, l_dda)):
        assert dist.shape == (NUM_RAYS,) and np.isfinite(dist).all()
        assert (dist >= 0).all() and (dist <= PROP_PARAMS.max_range).all()
        assert set(lab.tolist()) <= {0, WALL, OBJECT}
        # label 0 (nothing in range) exactly when the reading is capped at R
        np.testing.assert_array_equal(lab == 0, dist >= PROP_PARAMS.max_range)
    np.testing.assert_allclose(d_box, d_dda, atol=TOL * PROP_PARAMS.max_range)


INNER = (5, 6)  # content region (rows, cols) embedded in a wall-filled MIX_SHAPE grid


def embed(inner, oy, ox):
    g = np.full(MIX_SHAPE, WALL, np.int8)
    g[oy:oy + INNER[0], ox:ox + INNER[1]] = inner
    return g


@settings(max_examples=40)
@given(inner=hnp.arrays(np.int8, INNER, elements=cells), oy=st.integers(0, MIX_SHAPE[0] - INNER[0]),
       ox=st.integers(0, MIX_SHAPE[1] - INNER[1]), i=st.integers(0, INNER[0] - 1), j=st.integers(0, INNER[1] - 1),
       fx=frac, fy=frac, theta=angle)
def test_translation_invariance(inner, oy, ox, i, j, fx, fy, theta):
    """Shifting map content and pose by whole cells gives the same readings (content walled in)."""
    g0, g1 = embed(inner, 1, 1), embed(inner, oy, ox)
    m0 = map_from_grid(g0, (0.1, 0.1), (0.2, 0.2), PROP_RES, MIX_K)
    m1 = map_from_grid(g1, (0.1, 0.1), (0.2, 0.2), PROP_RES, MIX_K)
    o0 = pose_in_cell(1 + i, 1 + j, fx, fy)
    o1 = pose_in_cell(oy + i, ox + j, fx, fy)
    r0, r1 = readings_both(m0, o0, theta), readings_both(m1, o1, theta)
    _, ties = ref_cast(g0, PROP_RES, o0, ray_dirs_np(theta))
    for (d0, l0), (d1, l1) in zip(r0, r1):
        np.testing.assert_allclose(d0, d1, atol=1e-4)
        for k in range(NUM_RAYS):
            assert l0[k] == l1[k] or {int(l0[k]), int(l1[k])} <= ties[k]


@settings(max_examples=40)
@given(grid=hnp.arrays(np.int8, MIX_SHAPE, elements=st.sampled_from([0, 0, 0, 0, WALL, OBJECT])),
       i=st.integers(0, MIX_SHAPE[0] - 1), j=st.integers(0, MIX_SHAPE[1] - 1), fx=frac, fy=frac, theta=angle,
       ai=st.integers(0, MIX_SHAPE[0] - 1), aj=st.integers(0, MIX_SHAPE[1] - 1), label=st.sampled_from([WALL, OBJECT]))
def test_adding_obstacle_never_lengthens_a_reading(grid, i, j, fx, fy, theta, ai, aj, label):
    o = pose_in_cell(i, j, fx, fy)
    more = grid.copy()
    more[ai, aj] = label
    m0 = map_from_grid(grid, (0.1, 0.1), (0.2, 0.2), PROP_RES, MIX_K)
    m1 = map_from_grid(more, (0.1, 0.1), (0.2, 0.2), PROP_RES, MIX_K)
    for (d0, _), (d1, _) in zip(readings_both(m0, o, theta), readings_both(m1, o, theta)):
        assert (d1 <= d0 + 1e-5).all(), (d0, d1)


# --------------------------------------------------------------------------------------------
# Discs, point-box distance, segment test, border, first_hit
# --------------------------------------------------------------------------------------------
def test_ray_discs_matches_reference():
    rng = np.random.default_rng(3)
    n_o, m = 40, 5
    f = jax.jit(jax.vmap(geometry.ray_discs, in_axes=(0, None, None, None, None)))
    o = rng.uniform(-5, 5, (n_o, 2)).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, 16)
    d = np.stack([np.cos(theta), np.sin(theta)], -1).astype(np.float32)
    c = rng.uniform(-5, 5, (m, 2)).astype(np.float32)
    r = rng.uniform(0.3, 2.0, m).astype(np.float32)
    active = np.array([True, True, True, True, False])
    t = np.asarray(f(o, d, c, r, active))
    assert t.shape == (n_o, 16, m)
    n_hit = 0
    for a in range(n_o):
        for k in range(16):
            for q in range(m):
                ref = ref_ray_discs(o[a], d[k].astype(np.float64), c[q], float(r[q])) if active[q] else np.inf
                oc = o[a].astype(np.float64) - c[q]
                b = float(np.dot(d[k], oc))
                if abs(b * b - (oc @ oc - r[q] ** 2)) < 1e-3:
                    continue  # tangent: ill-conditioned
                if np.isinf(ref):
                    assert t[a, k, q] >= float(geometry.INF)
                else:
                    n_hit += 1
                    np.testing.assert_allclose(t[a, k, q], ref, atol=1e-4)
    assert n_hit > 50


def test_ray_discs_cases():
    d = jnp.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    c = jnp.array([[5.0, 0.0]])
    r = jnp.array([1.0])
    t = np.asarray(geometry.ray_discs(jnp.zeros(2), d, c, r, jnp.array([True])))[:, 0]
    assert t[0] == 4.0  # straight at it
    assert t[1] >= float(geometry.INF)  # behind the origin
    assert t[2] >= float(geometry.INF)  # passes by
    t_in = np.asarray(geometry.ray_discs(jnp.array([5.2, 0.0]), d, c, r, jnp.array([True])))
    np.testing.assert_array_equal(t_in, 0.0)  # origin inside the disc


def test_point_box_distance_matches_reference():
    rng = np.random.default_rng(4)
    lo = rng.uniform(0, 10, (12, 2))
    hi = lo + rng.uniform(0.1, 4, (12, 2))
    boxes = np.concatenate([lo, hi], -1).astype(np.float32)  # [K, 4]
    valid = np.ones(12, bool)
    valid[-2:] = False
    pts = rng.uniform(-2, 14, (60, 2)).astype(np.float32)
    f = jax.jit(jax.vmap(geometry.point_box_distance, in_axes=(0, None, None)))
    got = np.asarray(f(pts, boxes.T, valid))
    n_inside = 0
    for a, p in enumerate(pts):
        for k in range(12):
            if not valid[k]:
                assert got[a, k] >= float(geometry.INF)
                continue
            ref = ref_point_box(p.astype(np.float64), boxes[k].astype(np.float64))
            n_inside += ref == 0
            np.testing.assert_allclose(got[a, k], ref, atol=1e-5)
    assert n_inside > 0
    # the squared distance (clearance, and the boxes in reach of the rays): the same gaps, no sqrt
    got2 = np.asarray(jax.jit(jax.vmap(geometry.point_box_distance2, in_axes=(0, None, None)))(pts, boxes.T, valid))
    np.testing.assert_array_equal(got2[:, ~valid], float(geometry.INF))
    np.testing.assert_array_equal(np.sqrt(got2[:, valid]), got[:, valid])


def test_point_border_and_disc_distance():
    size = jnp.array([10.0, 6.0])
    assert float(geometry.point_border_distance(jnp.array([2.0, 5.0]), size)) == 1.0
    assert float(geometry.point_border_distance(jnp.array([-1.0, 3.0]), size)) == -1.0
    dd = geometry.point_disc_distance(jnp.array([0.0, 0.0]), jnp.array([[3.0, 4.0], [0.5, 0.0]]),
                                      jnp.array([1.0, 1.0]), jnp.array([True, True]))
    np.testing.assert_allclose(np.asarray(dd), [4.0, -0.5])


def test_swept_disc_boxes_cases():
    boxes = jnp.array([[2.0, 2.0, 3.0, 3.0], [10.0, 10.0, 11.0, 11.0]]).T  # [4, 2]
    valid = jnp.array([True, False])

    def hit(a, b, inflate=0.0, v=valid):
        return np.asarray(geometry.swept_disc_boxes(jnp.array(a), jnp.array(b), boxes, v, inflate)[0])

    assert hit([0.0, 2.5], [5.0, 2.5])[0]  # crosses
    assert not hit([0.0, 2.5], [1.9, 2.5])[0]  # stops short
    assert hit([0.0, 2.5], [2.0, 2.5])[0]  # ends on the face
    assert hit([2.2, 2.2], [2.8, 2.8])[0]  # inside
    assert hit([2.5, 2.5], [2.5, 2.5])[0]  # zero length inside
    assert not hit([0.5, 0.5], [0.5, 0.5])[0]  # zero length outside
    assert not hit([0.0, 3.3], [5.0, 3.3])[0]  # passes 0.3 above
    assert hit([0.0, 3.3], [5.0, 3.3], inflate=0.5)[0]
    assert not hit([0.0, 3.3], [5.0, 3.3], inflate=0.2)[0]
    assert not hit([9.0, 10.5], [12.0, 10.5])[1]  # padding box never hit
    assert hit([9.0, 10.5], [12.0, 10.5], v=jnp.array([True, True]))[1]
    assert not hit([5.0, 2.5], [8.0, 2.5])[0]  # box behind the segment


def test_ray_border_and_first_hit():
    size = jnp.array([10.0, 6.0])
    d = jnp.array([[1.0, 0.0], [0.0, -1.0], [-0.6, 0.8]])
    t = np.asarray(geometry.ray_border(jnp.array([4.0, 2.0]), d, size))
    np.testing.assert_allclose(t, [6.0, 2.0, min(4.0 / 0.6, 4.0 / 0.8)], rtol=1e-6)
    tt = jnp.array([[3.0, 3.0, 5.0], [geometry.INF, geometry.INF, geometry.INF], [7.0, 2.0, 2.5]])
    t_min, lab = geometry.first_hit(tt, jnp.array([WALL, OBJECT, WALL], jnp.int8))
    np.testing.assert_array_equal(np.asarray(t_min), [3.0, float(geometry.INF), 2.0])
    np.testing.assert_array_equal(np.asarray(lab), [OBJECT, 0, OBJECT])  # tie -> larger label


def test_sense_rim_distance_and_min_range():
    """A wall 3 m ahead of the centre reads 3 - r from the rim; min_range folds short readings."""
    g = np.zeros(MIX_SHAPE, np.int8)
    g[:, 8] = WALL
    m = map_from_grid(g, (0.1, 0.1), (0.2, 0.2), 1.0, MIX_K)
    params = EnvParams(resolution=1.0, robot_radius=0.5, max_range=4.0)
    f = jax.jit(lambda p, o: sensors.sense(jax.random.key(0), o, jnp.float32(0.0), m, no_discs(), p))
    dist, lab = f(params, jnp.array([5.0, 5.5]))
    assert abs(float(dist[0]) - 2.5) < 1e-6 and int(lab[0]) == WALL
    dist2, _ = f(params.replace(min_range=3.0), jnp.array([5.0, 5.5]))
    assert float(dist2[0]) == 3.0
    # a disc in front of the wall is an OBJECT and shadows the wall
    discs = Discs(pos=jnp.array([[6.5, 5.5]]), vel=jnp.zeros((1, 2)), radius=jnp.array([0.5]),
                  active=jnp.array([True]))
    dist3, lab3 = jax.jit(sensors.sense)(jax.random.key(0), jnp.array([5.0, 5.5]), jnp.float32(0.0), m, discs, params)
    assert abs(float(dist3[0]) - 0.5) < 1e-6 and int(lab3[0]) == OBJECT
