"""The MuJoCo MJX backend (issue 7, SPEC §1 "Second backend"): rangefinders agree with the raycast
world, contacts stop the robot at a wall and the episode reports the collision, the env contract
holds, the generated MJCF is what ``scenes/tiny.xml`` holds, and ``train.py --backend mjx`` runs.

MJX programs compile slowly on a CPU, so the module compiles each function once (module-scoped
fixtures, the small profile's shapes: 32 x 32 cells, K = 8 boxes) and starts the train.py
subprocess first, so its compile overlaps the in-process ones on the two cores.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mujoco.mjx")

import mujoco  # noqa: E402

import jaxnav  # noqa: E402
from helpers import SMALL_SHAPE, jitted, make_env, no_discs, reset_many, small_map, stack, step_batch  # noqa: E402
from jaxnav import sensors, world  # noqa: E402
from jaxnav.backends import mjcf  # noqa: E402
from jaxnav.backends.mjx import MjxNavEnv  # noqa: E402
from jaxnav.types import FS, NUM_RAYS, OBJECT, WALL, Discs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
F, L30, B = 0, 1, 7

# Readings of the two backends on the same map and pose, in metres. Both test the same merged,
# cell-aligned boxes, so the geometry is identical and only float32 separates them: MJX builds
# the rim site and the ray direction from the hinge quaternion (~1e-7 rad off the raycast
# world's cos/sin of θ), which moves a hit by ~1e-7 x range / sin(incidence), and computes the
# hit in the box's frame (a few ulp of 32 m = 3.8e-6 m). Measured over 14,000 free poses x 9
# rays on small maps: max 3.7e-5 m (2.7e-5 m on 250 m maps). 1e-4 m leaves a margin for grazing
# rays and is still 4 orders of magnitude below a cell.
RANGE_TOL = 1e-4


@pytest.fixture(scope="module", autouse=True)
def train_proc(tmp_path_factory):
    """``train.py --backend mjx`` with a tiny budget, started before everything else."""
    runs = tmp_path_factory.mktemp("mjx_runs")
    args = [sys.executable, "train.py", "--backend", "mjx", "--preset", "reactive", "--nnql.env", "small", "--nnql.n-envs", "2",
            "--nnql.num-updates", "4", "--nnql.batch-size", "8", "--nnql.learning-starts", "2", "--chunk", "2",
            "--no-progress", "--runs-dir", str(runs), "--run-name", "mjx"]
    proc = subprocess.Popen(args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    yield proc, runs / "mjx"
    if proc.poll() is None:
        proc.kill()


@pytest.fixture(scope="module")
def mjx_small():
    env, params = jaxnav.make("small", backend="mjx")
    return env, params


@pytest.fixture(scope="module")
def mjx_step(mjx_small):
    env, _ = mjx_small
    return jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))


def _place(env, m, theta, params):
    return jitted(env, "reset_episode")(jax.random.key(0), m, no_discs(), jnp.float32(theta), params)


def wall_map():
    """32 x 32 map with a full-height wall in column 20 (x in [20, 21]) and an object block."""
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[:, 20] = WALL
    g[4:8, 4:8] = 2
    return g


# --------------------------------------------------------------------------------------------
# Sensors
# --------------------------------------------------------------------------------------------
def test_rangefinders_agree_with_raycast(mjx_small):
    env, params = mjx_small
    ref, _ = make_env("small")
    _, st = reset_many(ref, jax.random.split(jax.random.key(11), 4), params)  # 4 random maps
    n_pose = 48

    def poses(m, key):
        k1, k2 = jax.random.split(key)
        pos = jax.random.uniform(k1, (n_pose, 2)) * m.size(params.resolution)
        return pos, jax.random.uniform(k2, (n_pose,), minval=-math.pi, maxval=math.pi)

    pos, theta = jax.vmap(poses)(st.map, jax.random.split(jax.random.key(12), 4))

    def both(s, p, th):
        s = s.replace(pos=p, theta=th)
        a = env.sense(jax.random.key(0), s, s.map.goal, params)
        b = ref.sense(jax.random.key(0), s, s.map.goal, params)
        return a, b, env.rangefinders(s, params), world.clearance(p, s.map, s.discs, params)

    f = jax.jit(jax.vmap(jax.vmap(both, in_axes=(None, 0, 0))))
    (d_mjx, l_mjx, i_mjx), (d_ray, l_ray, i_ray), rf, clear = jax.device_get(f(st, pos, theta))
    free = clear > 0  # poses where the robot overlaps nothing (the others cannot occur in MJX)
    assert free.sum() > 100 and (d_ray[free] < params.max_range).mean() > 0.15, "the poses must see things"
    np.testing.assert_allclose(d_mjx[free], d_ray[free], rtol=0, atol=RANGE_TOL)
    np.testing.assert_array_equal(l_mjx[free], l_ray[free])
    assert {WALL, OBJECT} <= set(np.unique(l_ray[free])), "both labels must occur"
    np.testing.assert_array_equal(i_mjx[free], i_ray[free])
    assert i_ray[free].any() and not i_ray[free].all()
    # MuJoCo's own rangefinder sensordata (-1 = nothing within the cutoff R) is what sense reads
    np.testing.assert_array_equal(np.where(rf < 0, params.max_range, rf)[free], d_mjx[free])


def test_mocap_discs_are_seen_like_raycast_discs():
    env, params = jaxnav.make("small", backend="mjx", n_discs=3)
    ref, _ = make_env("small")
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[:, 25] = WALL
    m = small_map(g, start=(10.0, 16.0))
    discs = Discs(pos=jnp.array([[13.0, 16.0], [10.0, 12.5], [6.0, 20.0]], jnp.float32),
                  vel=jnp.zeros((3, 2)), radius=jnp.array([1.0, 1.5, 1.0], jnp.float32),
                  active=jnp.array([True, True, False]))
    _, s = jitted(ref, "reset_episode")(jax.random.key(0), m, discs, jnp.float32(0.0), params)
    thetas = jnp.linspace(-math.pi, math.pi, 16, endpoint=False)

    def both(th):
        st = s.replace(theta=th)
        return env.sense(jax.random.key(0), st, st.map.goal, params), ref.sense(jax.random.key(0), st, st.map.goal, params)

    (d_mjx, l_mjx, _), (d_ray, l_ray, _) = jax.device_get(jax.jit(jax.vmap(both))(thetas))
    np.testing.assert_allclose(d_mjx, d_ray, rtol=0, atol=RANGE_TOL)
    np.testing.assert_array_equal(l_mjx, l_ray)
    assert (l_ray == OBJECT).sum() >= 8 and (d_ray < 2.5).any(), "the discs must be hit"


# --------------------------------------------------------------------------------------------
# Physics: free steps as in the raycast world, walls stop the robot
# --------------------------------------------------------------------------------------------
def test_free_steps_match_raycast_and_walls_stop_the_robot(mjx_small, mjx_step):
    env, params = mjx_small
    ref, _ = make_env("small")
    m = small_map(wall_map(), start=(19.0, 16.0), goal=(28.5, 28.5))  # rim 0.5 m from the wall
    m_free = small_map(wall_map(), start=(12.0, 16.0), goal=(28.5, 28.5))
    cases = [  # (map, heading, action)
        (m, 0.0, F),  # head-on into the wall
        (m, 0.0, L30),  # turn 30°, then into the wall at an angle
        (m, 0.0, B),  # step back, away from it
        (m_free, 1.0, F),  # free space
    ]
    states = stack([_place(env, mm, th, params)[1] for mm, th, _ in cases])
    actions = jnp.array([a for _, _, a in cases], jnp.int32)
    keys = jax.random.split(jax.random.key(5), len(cases))
    obs, st, rew, term, trunc, info = jax.device_get(mjx_step(keys, states, actions, params))
    obs_r, st_r, rew_r, term_r, trunc_r, info_r = jax.device_get(step_batch(ref)(keys, states, actions, params))
    pen = params.step_length / env.physics.substeps  # deepest a contact can start
    # head-on: the rim was 0.5 m from the wall; the robot stops there (the raycast robot runs 1 m
    # into it), and the episode ends in a collision (FS) in both backends
    assert info["collision"][0] and term[0] and info_r["collision"][0]
    assert 0.45 <= info["path_length"][0] <= 0.5 + pen + 1e-3, info["path_length"]
    assert info_r["path_length"][0] == pytest.approx(1.0)
    assert info["final_observation"][0][0] * params.max_range < 0.05, "it touches the wall it faced"
    # at 30° the wall is 0.5 / cos 30° = 0.577 m ahead along the path: stopped there (it may
    # slide along the frictionless wall, but never through it), collision reported
    assert info["collision"][1] and term[1]
    assert 0.5 <= info["path_length"][1] < 1.0
    # backward and free steps: no contact, exactly the raycast world's motion and observation
    for i in (2, 3):
        assert not term[i] and not trunc[i]
        np.testing.assert_allclose(st.pos[i], st_r.pos[i], atol=1e-5)
        np.testing.assert_allclose(st.theta[i], st_r.theta[i], atol=1e-6)
        np.testing.assert_allclose(obs[i], obs_r[i], atol=RANGE_TOL / params.max_range)
        assert rew[i] == pytest.approx(rew_r[i], abs=1e-5) and st.prop[i] == st_r.prop[i]
        assert info["path_length"][i] == pytest.approx(1.0, abs=1e-5)
    # after the collision the env restarted the episode on the same map (auto-reset)
    assert st.time[0] == 0 and np.allclose(st.pos[0], m.start)


def test_driving_into_a_wall_never_passes_it(mjx_small, mjx_step):
    """Forward steps straight at the wall from several distances: every step that reaches the
    wall stops on this side of it (path <= distance + step/substeps) and reports FS; the free
    steps before it are exactly one step length."""
    env, params = mjx_small
    gaps = (2.5, 1.75, 0.8, 0.2)  # rim-to-wall distances (m)
    states = stack([_place(env, small_map(wall_map(), start=(19.5 - g, 10.5), goal=(28.5, 28.5)), 0.0, params)[1]
                    for g in gaps])
    pen = params.step_length / env.physics.substeps
    key = jax.random.key(9)
    ended = np.zeros(len(gaps), bool)
    for t in range(4):
        key, k = jax.random.split(key)
        _, states, _, term, _, info = jax.device_get(mjx_step(jax.random.split(k, len(gaps)), states,
                                                              jnp.zeros((len(gaps),), jnp.int32), params))
        for i, g in enumerate(gaps):
            if ended[i]:
                continue
            reach = g - t * params.step_length  # distance left before this step
            if reach > params.step_length + params.d_col:
                assert not term[i] and info["path_length"][i] == pytest.approx((t + 1) * params.step_length, abs=1e-5)
            else:  # this step reaches the wall
                assert term[i] and info["prop"][i] == FS and info["collision"][i], (g, t)
                assert g - 0.05 <= info["path_length"][i] <= g + pen + 1e-3, (g, info["path_length"][i])
                ended[i] = True
    assert ended.all()


# --------------------------------------------------------------------------------------------
# The env contract (tests/helpers.check_env's assertions, on the shared jitted step)
# --------------------------------------------------------------------------------------------
def test_reset_step_contract(mjx_small, mjx_step):
    env, params = mjx_small
    assert isinstance(env, MjxNavEnv) and "mjx" in jaxnav.BACKENDS
    n, steps = 4, 30
    obs0, state = reset_many(env, jax.random.split(jax.random.key(3), n), params)
    assert obs0.shape == (n, jaxnav.OBS_SIZE) and state.map.grid.shape == (n,) + SMALL_SHAPE
    ref, _ = make_env("small")
    obs_ref = jax.vmap(ref.observation, in_axes=(0, 0, None))(jax.random.split(jax.random.key(0), n), state, params)
    np.testing.assert_allclose(obs0, obs_ref, atol=RANGE_TOL / params.max_range)  # same map, same pose
    space = env.observation_space(params)
    key = jax.random.key(4)
    done_any = False
    for t in range(steps):
        key, ka, ks = jax.random.split(key, 3)
        action = jax.random.randint(ka, (n,), 0, env.num_actions)
        obs, nxt, rew, term, trunc, info = mjx_step(jax.random.split(ks, n), state, action, params)
        assert set(info) == {"success", "collision", "timeout", "legs_done", "path_length", "energy", "steps",
                             "prop", "final_observation", "final_pos", "final_theta"}
        for o in (obs, info["final_observation"]):
            assert o.shape == (n, jaxnav.OBS_SIZE) and bool(jax.vmap(space.contains)(o).all())
        assert np.isfinite(np.asarray(rew)).all() and (np.abs(np.asarray(rew)) <= 1.0).all()
        assert not bool((term & trunc).any())
        done = np.asarray(term | trunc)
        np.testing.assert_array_equal(np.asarray(info["final_observation"])[~done], np.asarray(obs)[~done])
        np.testing.assert_array_equal(np.asarray(obs)[done], np.asarray(obs0)[done])  # cached reset observation
        np.testing.assert_array_equal(np.asarray(nxt.pos)[done], np.asarray(state.map.start)[done])
        assert (np.asarray(nxt.time)[done] == 0).all()
        np.testing.assert_array_equal(np.asarray(nxt.time)[~done], np.asarray(state.time)[~done] + 1)
        done_any |= bool(done.any())
        state = nxt
    assert done_any, "random actions on small maps end some episode within 30 steps"
    # the safe-state rule and the is_safe predicate are the shared NavEnv ones
    a = jax.vmap(env.apply_safe_rule, in_axes=(0, 0, None))(state, jnp.full((n,), B, jnp.int32), params)
    safe = np.asarray(jax.vmap(env.is_safe, in_axes=(0, None))(state, params))
    assert ((np.asarray(a) == B) | safe).all()


def test_make_mjx_errors():
    with pytest.raises(ValueError, match="raycast='grid'"):
        jaxnav.make("small", backend="mjx", raycast="grid")
    with pytest.raises(ValueError, match="only the 'mjx' backend"):
        jaxnav.make("small", physics=mjcf.MjxPhysics())
    with pytest.raises(ValueError, match=r"physics.substeps=0: allowed values are integers >= 1"):
        jaxnav.make("small", backend="mjx", physics=mjcf.MjxPhysics(substeps=0))
    with pytest.raises(ValueError, match="backend='bullet'"):
        jaxnav.make("small", backend="bullet")


# --------------------------------------------------------------------------------------------
# MJCF files
# --------------------------------------------------------------------------------------------
def test_scene_xml_file_is_current_and_measures_like_raycast():
    text = (ROOT / "scenes/tiny.xml").read_text()
    assert text == mjcf.scene_file_xml("scenes/tiny.txt"), \
        "scenes/tiny.xml is stale: python scenes/to_mjcf.py scenes/tiny.txt -o scenes/tiny.xml"
    model = mujoco.MjModel.from_xml_string(text)
    env, params = make_env("scene:scenes/tiny.txt")
    m = env.generator(jax.random.key(0))
    k = int(np.asarray(m.box_valid).sum())
    assert model.ngeom == 1 + 4 + k + 1 and model.nsensor == NUM_RAYS and model.nmat >= 1
    data = mujoco.MjData(model)
    sense = jax.jit(lambda th: sensors.sense(jax.random.key(0), m.start, th, m, no_discs(), params))
    for theta in (0.0, 0.7, 2.0, -2.5):  # C MuJoCo's rangefinders (not MJX) against the raycast world
        data.qpos[:] = 0.0
        data.qpos[2] = theta
        mujoco.mj_forward(model, data)
        rf = np.where(data.sensordata < 0, params.max_range, data.sensordata)
        dist, lab = sense(jnp.float32(theta))
        np.testing.assert_allclose(rf, np.asarray(dist), rtol=0, atol=RANGE_TOL)


# --------------------------------------------------------------------------------------------
# train.py --backend mjx
# --------------------------------------------------------------------------------------------
def test_train_py_backend_mjx(train_proc):
    proc, run = train_proc
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["config"]["backend"] == "mjx" and cfg["config"]["env"] == "small"
    assert (run / "metrics.jsonl").read_text().count("\n") == 2
