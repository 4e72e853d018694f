"""Reactive infrared navigator (thesis §6.3): wall following at the set distance, corners, goal."""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
from jaxnav import evaluation
from jaxnav.planners import reactive

CFG = reactive.ThermalConfig()
WALL_Y = 16.0  # the long wall's lower face (wall map)
BOX = (10.0, 12.0, 22.0, 20.0)  # x0, y0, x1, y1 of the box map's block


def wall_map():
    """A 1-cell wall along y in [16, 17) from x = 0 to 24; start below it, goal above and beyond."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[16, 0:24] = 1
    return helpers.small_map(g, (4.0, 12.0), (28.0, 28.0))


def box_map():
    """A 12 m x 8 m block right between start (below) and goal (above): two corners to turn."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    x0, y0, x1, y1 = (int(v) for v in BOX)
    g[y0:y1, x0:x1] = 2
    return helpers.small_map(g, (16.0, 4.0), (16.0, 28.0))


def open_map():
    return helpers.small_map(None, (3.0, 3.0), (29.0, 29.0))


HAND = [(wall_map, 0.0), (box_map, math.pi / 2), (open_map, -2.0)]  # (map, start heading)
WALL, BOXED, OPEN = 0, 1, 2


@pytest.fixture(scope="module")
def rolled():
    """One rollout of the navigator on the hand maps and the small profile's 4 random maps."""
    env, params = helpers.make_env("small")
    _, small_state = helpers.small_batch(0)
    maps = [f() for f, _ in HAND] + [jax.tree.map(lambda x: x[i], small_state.map) for i in range(helpers.SMALL_B)]
    thetas = [t for _, t in HAND] + [float(t) for t in np.asarray(small_state.start_theta)]
    n = len(maps)
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *maps)
    discs = jax.tree.map(lambda *x: jnp.stack(x), *[helpers.no_discs()] * n)
    policy = reactive.make_policy(params, CFG)

    @jax.jit
    def run(maps, discs, thetas):
        obs, state = jax.vmap(env.reset_episode, in_axes=(0, 0, 0, 0, None))(
            jax.random.split(jax.random.key(0), n), maps, discs, thetas, params)
        early = evaluation.rollout(env, params, policy, obs, state, jax.random.key(1), params.max_steps, record=n)
        full = evaluation.rollout(env, params, policy, obs, state, jax.random.key(1), params.max_steps, record=n,
                                  transitions=True)[:2]  # the scan over all max_steps
        return early, full

    (out, traj), full = jax.tree.map(np.asarray, run(stacked, discs, jnp.asarray(thetas, jnp.float32)))
    return dict(params=params, out=out, traj=traj, maps=maps, full=full)


def test_rollout_stops_early_without_changing_its_outputs(rolled):
    """``rollout`` leaves its loop once every first episode has ended: outcomes and recorded poses
    (frozen to the end pose up to max_steps) equal the scan over all max_steps bit for bit."""
    out, traj = rolled["full"]
    assert rolled["out"]["steps"].max() < rolled["params"].max_steps  # every episode ends early here
    assert helpers.tree_equal(rolled["out"], out)
    np.testing.assert_array_equal(rolled["traj"], traj)


def _path(rolled, i):
    return rolled["traj"][i, : rolled["out"]["steps"][i] + 1]


def test_follows_a_straight_wall_at_the_set_distance(rolled):
    r = rolled["params"].robot_radius
    p = _path(rolled, WALL)
    assert rolled["out"]["success"][WALL]
    steady = p[(p[:, 0] >= 9.0) & (p[:, 0] <= 20.0) & (p[:, 1] < WALL_Y)]  # along the wall, past the approach
    assert len(steady) >= 8
    gap = WALL_Y - steady[:, 1] - r  # rim-to-wall distance
    assert abs(gap.mean() - CFG.d_set) <= 0.25, gap
    assert gap.min() >= CFG.d_set - 0.5 and gap.max() <= CFG.d_set + 0.5, gap


def test_turns_at_corners(rolled):
    """The block lies on the straight line to the goal: the robot follows its lower face, turns at
    the lower right corner, follows the right face up, turns at the upper corner and reaches the goal."""
    r = rolled["params"].robot_radius
    x0, y0, x1, y1 = BOX
    p = _path(rolled, BOXED)
    assert rolled["out"]["success"][BOXED] and not rolled["out"]["collision"][BOXED]
    right_face = p[(p[:, 1] > y0 + 1.0) & (p[:, 1] < y1 - 1.0)]
    assert len(right_face) >= 4
    gap = right_face[:, 0] - x1 - r  # it went round on the right and kept the set distance
    assert np.all(gap > 0.0) and abs(gap.mean() - CFG.d_set) <= 0.5, gap
    for corner in ((x1, y0), (x1, y1)):  # hugged both corners instead of wandering off
        assert np.min(np.linalg.norm(p - np.array(corner), axis=-1)) <= r + CFG.d_set + 1.0


def test_reaches_the_goal_on_an_open_map(rolled):
    m = rolled["maps"][OPEN]
    out = rolled["out"]
    assert out["success"][OPEN]
    # Heading by the goal sector alone (40° sectors) costs little on an open map.
    euclid = float(np.linalg.norm(np.asarray(m.goal - m.start)))
    assert out["path_length"][OPEN] <= 1.15 * euclid


def test_runs_on_the_small_profile(rolled):
    out = rolled["out"]
    small = slice(len(HAND), None)
    assert out["finished"][small].all()
    assert out["success"][small].sum() >= helpers.SMALL_B - 1


def test_wall_law_turns_toward_the_set_distance():
    """A wall parallel to the heading on the left at centre distance D: the law turns toward the
    wall when D is above the set distance, away when below, and holds the heading at it; the
    mirrored law does the same on the right; an obstacle ahead turns away from the wall."""
    params = helpers.make_env("small")[1]
    r, big = params.robot_radius, params.max_range
    angles = np.deg2rad(40.0 * np.arange(9))

    def readings(dist_centre, side=1):
        s = np.sin(angles) * side
        d = np.where(s > 1e-6, dist_centre / np.maximum(s, 1e-6) - r, big)
        return np.clip(d, 0.0, big).astype(np.float32)

    set_c = r + CFG.d_set
    ds = np.array([set_c - 0.5, set_c, set_c + 0.5])
    left = jnp.asarray(np.stack([readings(x) for x in ds]))
    turn = np.asarray(jax.jit(jax.vmap(lambda d: reactive.follow_left(d, r, CFG)[0]))(left))
    assert turn[0] < 0 and abs(turn[1]) < 1e-5 and turn[2] > 0
    policy = jax.jit(reactive.make_policy(params, CFG))

    def obs_of(d, v):
        return np.concatenate([d / big, [v / 8.0, 0.0], np.zeros(9)]).astype(np.float32)

    # Goal behind the wall (sector 2, left): the action follows the law. Right wall: mirrored.
    o = np.stack([obs_of(readings(ds[0]), 2), obs_of(readings(ds[2]), 2),
                  obs_of(readings(ds[0], -1), 7), obs_of(readings(ds[2], -1), 7)])
    acts = np.asarray(policy(jnp.asarray(o), None))
    turns = np.asarray(reactive._TURNS)[acts]
    assert turns[0] < 0 and turns[1] > 0 and turns[2] > 0 and turns[3] < 0
    # Wall ahead as well as on the left: turn away (right).
    d = readings(ds[1]).copy()
    d[0] = 1.0
    a = int(np.asarray(policy(jnp.asarray(obs_of(d, 2)[None]), None))[0])
    assert np.asarray(reactive._TURNS)[a] < 0


def test_config_validation():
    with pytest.raises(ValueError, match="d_set"):
        reactive.ThermalConfig(d_set=0.0).validate()
    with pytest.raises(ValueError, match="wall_range"):
        reactive.ThermalConfig(d_set=2.0, wall_range=1.0).validate()
    with pytest.raises(ValueError, match="corner_turn_deg"):
        reactive.ThermalConfig(corner_turn_deg=90.0).validate()
    params = helpers.make_env("small")[1]
    if hasattr(params, "num_rays"):
        with pytest.raises(ValueError, match="num_rays=12"):
            reactive.make_policy(params.replace(num_rays=12))
