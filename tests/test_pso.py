"""PSO path planner (thesis §6.2, eq. 6.1/6.2) and its path follower in the env."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
from jaxnav import evaluation, geometry
from jaxnav.planners import follower, pso
from jaxnav.types import Discs

CFG = pso.PSOConfig(n_particles=32, n_iters=60, n_waypoints=4)  # small swarm: fast tests


def wall_grid():
    """32 x 32 cells: a 2-cell-thick wall across y in [15, 17) from x = 0 to 24 (a gap at x > 24)."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[15:17, 0:24] = 1
    return g


DISC = Discs(pos=jnp.array([[16.0, 16.0]]), vel=jnp.zeros((1, 2)), radius=jnp.array([1.5]), active=jnp.array([True]))
NO_DISC = DISC.replace(active=jnp.array([False]))


def hand_maps():
    """[empty, wall (start below, goal above), wall (other start/goal), empty + disc, empty + disc]."""
    empty = helpers.small_map(None, (3.0, 3.0), (29.0, 29.0))
    return [empty, helpers.small_map(wall_grid(), (16.0, 4.0), (16.0, 28.0)),
            helpers.small_map(wall_grid(), (5.0, 5.0), (10.0, 28.0)), empty, empty]


N_HAND = 5
BLIND_DISC, SWERVE_DISC = 3, 4  # robots on the disc maps: blind follower, 'swerve' follower


@pytest.fixture(scope="module")
def planned():
    """One plan_batch over the hand maps and the small profile's 4 random maps, then one rollout
    of the follower on all of them (discs: one static disc on the straight line of maps 3 and 4)."""
    env, params = helpers.make_env("small")
    _, small_state = helpers.small_batch(0)
    maps = hand_maps() + [jax.tree.map(lambda x: x[i], small_state.map) for i in range(helpers.SMALL_B)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *maps)
    n = len(maps)
    discs = jax.tree.map(lambda *x: jnp.stack(x), *[DISC if i in (BLIND_DISC, SWERVE_DISC) else NO_DISC for i in range(n)])
    keys = jax.random.split(jax.random.key(0), n)

    @jax.jit
    def run(keys, maps, discs):
        obs, state = jax.vmap(env.reset_episode, in_axes=(0, 0, 0, 0, None))(
            jax.random.split(jax.random.key(1), n), maps, discs, jnp.full((n,), np.pi / 4, jnp.float32), params)
        plans = pso.plan_batch(keys, state.map, params, CFG)
        blind = follower.follower_policy(plans[0], params)
        swerve = follower.follower_policy(plans[0], params, follower.FollowerConfig(safety="swerve"))
        policy = lambda o, s: jnp.where(jnp.arange(n) == SWERVE_DISC, swerve(o, s), blind(o, s))
        out, _ = evaluation.rollout(env, params, policy, obs, state, jax.random.key(2), params.max_steps)
        return plans, out

    batch, out = jax.tree.map(np.asarray, run(keys, stacked, discs))
    return dict(params=params, maps=maps, keys=keys, batch=batch, out=out)


def brute_force_clearance(path, grid, n=4000):
    """Smallest distance (m, 1 m cells) from densely sampled path points to any occupied cell
    (an independent reference: NumPy, point-to-cell distances, no box list)."""
    occ = np.argwhere(grid != 0)  # (row, col)
    lo = np.stack([occ[:, 1], occ[:, 0]], -1).astype(np.float64)
    best = np.inf
    for a, b in zip(path[:-1], path[1:]):
        t = np.linspace(0.0, 1.0, n)[:, None]
        p = a + t * (b - a)
        gap = np.maximum(np.maximum(lo[None] - p[:, None], p[:, None] - (lo[None] + 1.0)), 0.0)
        best = min(best, float(np.sqrt((gap**2).sum(-1)).min()))
    return best


def test_empty_map_gives_the_straight_line(planned):
    path, cost, free = (x[0] for x in planned["batch"])
    m = planned["maps"][0]
    euclid = float(np.linalg.norm(np.asarray(m.goal - m.start)))
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum())
    assert free
    assert length <= 1.02 * euclid
    np.testing.assert_allclose(path[0], m.start)
    np.testing.assert_allclose(path[-1], m.goal)


@pytest.mark.parametrize("i", [1, 2])
def test_wall_map_gives_a_collision_free_path(planned, i):
    path, cost, free = (x[i] for x in planned["batch"])
    params = planned["params"]
    assert path.shape == (CFG.n_waypoints + 2, 2)
    assert free
    # The straight line crosses the wall; the plan goes round it, and a dense independent check
    # agrees that it keeps r + margin from every wall cell.
    rho = params.robot_radius + CFG.margin
    assert brute_force_clearance(path, np.asarray(planned["maps"][i].grid)) >= rho - 1e-3
    m = planned["maps"][i]
    straight = np.stack([np.asarray(m.start), np.asarray(m.goal)])
    assert brute_force_clearance(straight, np.asarray(m.grid)) < rho
    # The swarm improved on its start (the straight line, which collides) and never got worse.
    hist = np.asarray(pso.plan_history(planned["keys"][i], m, params, CFG))
    assert hist.shape == (CFG.n_iters,)
    assert np.all(np.diff(hist) <= 0)
    np.testing.assert_allclose(hist[-1], planned["batch"][1][i], rtol=1e-6)
    assert hist[-1] < hist[0]


def test_same_key_same_plan_other_key_other_plan(planned):
    params, m, key = planned["params"], planned["maps"][1], planned["keys"][1]
    a = jax.tree.map(np.asarray, pso.plan(key, m, params, CFG))
    b = jax.tree.map(np.asarray, pso.plan(key, m, params, CFG))
    assert helpers.tree_equal(a, b)
    c = jax.tree.map(np.asarray, pso.plan(jax.random.key(123), m, params, CFG))
    assert c[2]  # also collision free
    assert not np.array_equal(a[0], c[0])


def test_vmap_over_maps_equals_a_loop(planned):
    params = planned["params"]
    for i, m in enumerate(planned["maps"][:3]):
        one = jax.tree.map(np.asarray, pso.plan(planned["keys"][i], m, params, CFG))
        helpers.assert_trees_close(one, tuple(x[i] for x in planned["batch"]), rtol=1e-5, atol=1e-4)


def test_exact_segment_check_catches_a_clipped_corner():
    """One occupied cell [10, 11] x [10, 11]: a segment passing its corner (11, 11) at 0.995 ρ
    hits, one at 1.005 ρ does not; points sampled every 0.25 m along the hitting segment all stay
    farther than ρ from the cell, so a sampling check would miss it."""
    boxes = jnp.array([[10.0], [10.0], [11.0], [11.0]])
    valid = jnp.array([True])
    rho = 1.0
    hits = jax.jit(geometry.swept_disc_boxes)
    n = jnp.array([1.0, -1.0]) / np.sqrt(2.0)  # the segment runs along this direction past the corner
    normal = jnp.array([1.0, 1.0]) / np.sqrt(2.0)
    corner = jnp.array([11.0, 11.0])
    for scale, expect in ((0.995, True), (1.005, False)):
        mid = corner + scale * rho * normal
        a, b = mid - 5.125 * n, mid + 5.125 * n
        hit, inside = hits(a, b, boxes, valid, rho)
        assert bool(hit[0]) == expect
        assert (float(inside[0]) > 0) == expect
    mid = corner + 0.995 * rho * normal
    a, b = mid - 5.125 * n, mid + 5.125 * n
    samples = a + np.arange(0, 10.25 + 1e-9, 0.25)[:, None] * np.asarray(n)  # includes both ends
    gap = np.maximum(np.maximum(np.array([10.0, 10.0]) - samples, samples - np.array([11.0, 11.0])), 0.0)
    assert np.sqrt((gap**2).sum(-1)).min() > rho
    # No radius: a segment cutting 0.14 m off the cell's corner (x + y = 21.9) hits; x + y = 22.1 misses.
    hit0, _ = hits(jnp.array([9.9, 12.0]), jnp.array([12.0, 9.9]), boxes, valid, 0.0)
    miss0, _ = hits(jnp.array([10.1, 12.0]), jnp.array([12.0, 10.1]), boxes, valid, 0.0)
    assert bool(hit0[0]) and not bool(miss0[0])


def test_segment_check_matches_brute_force():
    rng = np.random.default_rng(0)
    boxes = np.sort(rng.uniform(0, 20, (2, 2, 6)), axis=0)  # [lo/hi, x/y, K]
    boxes = np.concatenate([boxes[0], boxes[1]]).astype(np.float32)  # [4, K] x0, y0, x1, y1
    valid = jnp.asarray(rng.uniform(size=6) < 0.8)
    seg = rng.uniform(-2, 22, (200, 2, 2)).astype(np.float32)
    rho = 0.7
    fn = jax.jit(jax.vmap(lambda s: geometry.swept_disc_boxes(s[0], s[1], jnp.asarray(boxes), valid, rho)[0]))
    hit = np.asarray(fn(jnp.asarray(seg)))
    t = np.linspace(0, 1, 20001)[:, None]
    checked = 0
    for i, (a, b) in enumerate(seg.astype(np.float64)):
        p = a + t * (b - a)
        gx = np.maximum(np.maximum(boxes[0][None] - p[:, :1], p[:, :1] - boxes[2][None]), 0)
        gy = np.maximum(np.maximum(boxes[1][None] - p[:, 1:], p[:, 1:] - boxes[3][None]), 0)
        dist = np.sqrt(gx**2 + gy**2).min(0)  # [K]
        clear = np.abs(dist - rho) > 2e-3  # skip grazing cases the sampling cannot decide
        ref = (dist <= rho) & np.asarray(valid)
        np.testing.assert_array_equal(hit[i][clear], ref[clear], err_msg=f"segment {i}")
        checked += int(clear.sum())
    assert checked > 1000 and hit.any() and not hit.all()


def test_config_validation():
    with pytest.raises(ValueError, match="n_particles"):
        pso.PSOConfig(n_particles=1).validate()
    with pytest.raises(ValueError, match="v_clamp"):
        pso.PSOConfig(v_clamp=0.0).validate()
    with pytest.raises(ValueError, match="w_collision"):
        pso.PSOConfig(w_collision=0.0).validate()
    with pytest.raises(ValueError, match="safety.*'none', 'swerve'"):
        follower.FollowerConfig(safety="brake").validate()


def test_follower_reaches_the_goal(planned):
    out, (wp, cost, free) = planned["out"], planned["batch"]
    assert out["finished"].all()
    static = np.array([i not in (BLIND_DISC, SWERVE_DISC) for i in range(len(free))])
    assert free[static].sum() >= static.sum() - 1
    # A collision-free plan followed on a static map reaches the goal without collision.
    ok = static & free
    assert out["success"][ok].all() and not out["collision"][ok].any()
    # The follower keeps to the plan: the driven length is within 10% of the plan's.
    plan_len = np.linalg.norm(np.diff(wp, axis=1), axis=-1).sum(-1)
    assert np.all(out["path_length"][ok] <= 1.1 * plan_len[ok] + 1.0)


def test_blind_follower_hits_a_disc_the_plan_did_not_see(planned):
    """Issue 5: the plan knows only the static map, so on an empty map with a disc on the
    straight line the plan is the straight line; followed blindly it runs into the disc (the
    collision counts), while the 'swerve' reflex goes round it."""
    out, (wp, cost, free) = planned["out"], planned["batch"]
    for i in (BLIND_DISC, SWERVE_DISC):
        assert free[i]
        np.testing.assert_allclose(wp[i], wp[0])  # the plan does not see the disc
    assert out["collision"][BLIND_DISC]
    assert out["success"][SWERVE_DISC]
