"""Env contracts (STYLE.md "Reliability checks"): determinism, jit == no-jit, vmap == single calls,
observation space, truncation/termination/auto-reset, round trips, key reuse, trace counts,
dynamic discs, noise paths, ``make`` errors and the state's memory footprint.

Hand-built maps use the small profile's shapes (32 x 32, K = 8) so the small env's jitted
functions are compiled once for all of them (tests/helpers.py).
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from helpers import (SMALL_B, SMALL_SHAPE, assert_trees_close, check_env, jitted, make_env, place,
                     reset_batch, rollout_one, small, small_batch, small_map, stack, step_batch,
                     tree_equal)
from jaxnav import NavEnv
from jaxnav import env as env_module
from jaxnav.env import checked
from jaxnav.types import CS, DS, FS, OBJECT, SS, WALL, Discs, EnvState

N_STEPS = 60  # the one rollout length used for the small profile (one compile)
L60, F, B = 3, 0, 7


# --------------------------------------------------------------------------------------------
# Determinism, jit, vmap
# --------------------------------------------------------------------------------------------
def test_small_env_checker_and_determinism():
    env, params = make_env("small")
    a = check_env(env, params, SMALL_B, N_STEPS, key=jax.random.key(42))
    b = check_env(env, params, SMALL_B, N_STEPS, key=jax.random.key(42))
    assert tree_equal(a, b), "same key must give a bitwise-identical reset and trajectory"
    c = check_env(env, params, SMALL_B, N_STEPS, key=jax.random.key(43))
    assert not np.array_equal(a["state0"].map.grid, c["state0"].map.grid), "different keys, same maps"
    # the 4 maps of one batch differ from each other too
    grids = a["state0"].map.grid.reshape(SMALL_B, -1)
    assert len({g.tobytes() for g in grids}) == SMALL_B
    # the rollout actually does things: moves, ends episodes, sees walls/objects
    assert np.ptp(a["pos"][..., 0]) > 1.0
    assert (a["terminated"] | a["truncated"]).any()
    assert (a["obs"][..., :9] < 1.0).any()


def test_jit_matches_no_jit():
    env, params = make_env("scene:scenes/tiny.txt")
    key = jax.random.key(3)
    obs_j, state_j = jax.jit(env.reset)(key, params)
    step_j = jax.jit(env.step)
    outs_j = [step_j(jax.random.key(10 + k), state_j, jnp.int32(a), params) for k, a in enumerate([0, 3, 7, 5])]
    with jax.disable_jit():
        obs_e, state_e = env.reset(key, params)
        outs_e = [env.step(jax.random.key(10 + k), state_e, jnp.int32(a), params) for k, a in enumerate([0, 3, 7, 5])]
    assert_trees_close((obs_j, state_j), (obs_e, state_e))
    assert_trees_close(outs_j, outs_e)


def test_vmap_equals_single_calls():
    env, params = make_env("small")
    keys = jax.random.split(jax.random.key(5), SMALL_B)
    obs_b, state_b = reset_batch(env)(keys, params)
    reset1 = jitted(env, "reset")
    _, _, _, step1 = small()
    actions = jnp.array([0, 3, 5, 7], jnp.int32)
    step_keys = jax.random.split(jax.random.key(6), SMALL_B)
    out_b = step_batch(env)(step_keys, state_b, actions, params)
    for i in range(SMALL_B):
        obs_i, state_i = reset1(keys[i], params)
        assert_trees_close((obs_i, state_i), jax.tree.map(lambda x: x[i], (obs_b, state_b)))
        out_i = step1(step_keys[i], state_i, actions[i], params)
        assert_trees_close(out_i, jax.tree.map(lambda x: x[i], out_b))


# --------------------------------------------------------------------------------------------
# Truncation, termination, auto-reset
# --------------------------------------------------------------------------------------------
def test_truncation_contract():
    env, p, _, step = small()
    params = p.replace(max_steps=5)
    m = small_map(start=(16.5, 16.5), goal=(28.5, 28.5))  # empty 32 x 32 map
    obs0, state = place(env, m, 0.3, params)
    assert int(state.prop) == SS
    np.testing.assert_array_equal(np.asarray(state.reset_obs), np.asarray(obs0))
    for t in range(1, 6):
        prev = state
        key = jax.random.key(t)
        obs, state, r, term, trunc, info = step(key, state, jnp.int32(L60), params)  # small hexagon: always SS
        assert not bool(term)
        if t < 5:
            assert not bool(trunc) and int(state.time) == t and int(info["prop"]) == SS
            np.testing.assert_array_equal(np.asarray(info["final_observation"]), np.asarray(obs))
    assert bool(trunc) and not bool(term) and bool(info["timeout"]) and int(info["steps"]) == 5
    # final_observation is what the pre-reset state observes
    k_step, _ = jax.random.split(key)
    obs_st, state_st, *_ = jitted(env, "step_env")(k_step, prev, jnp.int32(L60), params)
    assert int(state_st.time) == 5
    np.testing.assert_array_equal(np.asarray(info["final_observation"]), np.asarray(obs_st))
    obs_pre = jitted(env, "observation")(jax.random.key(99), state_st, params)
    np.testing.assert_allclose(np.asarray(info["final_observation"]), np.asarray(obs_pre), atol=1e-6)
    assert not np.array_equal(np.asarray(obs_pre), np.asarray(obs0))
    # ... and the returned obs/state are the restarted episode on the same map
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs0))
    assert int(state.time) == 0 and int(state.leg) == 0
    np.testing.assert_array_equal(np.asarray(state.pos), [16.5, 16.5])
    assert float(state.theta) == pytest.approx(0.3) and float(state.path_length) == 0.0
    np.testing.assert_array_equal(np.asarray(state.map.grid), np.asarray(m.grid))
    assert float(info["path_length"]) == pytest.approx(5.0)  # statistics of the finished episode


def test_collision_terminates_and_resets():
    env, params, _, step = small()
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[:, 12] = OBJECT
    m = small_map(g, start=(10.5, 16.5), goal=(28.5, 28.5))
    obs0, state = place(env, m, 0.0, params)
    assert int(state.prop) == DS
    obs, state, r, term, trunc, info = step(jax.random.key(1), state, jnp.int32(F), params)
    assert bool(term) and not bool(trunc) and bool(info["collision"]) and not bool(info["success"])
    assert float(r) == -1.0 and int(info["prop"]) == FS
    fo = np.asarray(info["final_observation"])
    assert fo[0] == 0.0 and fo[11] == 0.0  # ray 0 touches the object (U flag 0: not a wall)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs0))
    assert int(state.time) == 0 and int(state.prop) == DS
    np.testing.assert_array_equal(np.asarray(state.pos), [10.5, 16.5])


def test_round_trip_needs_both_legs():
    env, p, _, _ = small()
    params = p.replace(round_trip=True, max_steps=150)
    step = jax.jit(env.step)
    safe = jax.jit(env.safe_action)
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[:10] = WALL
    g[22:] = WALL  # a 12 m wide corridor along x
    m = small_map(g, start=(4.5, 16.0), goal=(27.5, 16.0))
    _, state = place(env, m, 0.0, params)
    events = []
    for t in range(120):
        obs, state_new, r, term, trunc, info = step(jax.random.key(t), state, safe(state), params)
        assert not bool(info["collision"]) and not bool(trunc)
        events.append((int(state.leg), int(state_new.leg), bool(term), bool(info["success"]),
                       int(info["legs_done"]), float(r)))
        state = state_new
        if bool(term):
            break
    turn = [k for k, e in enumerate(events) if e[0] == 0 and e[1] == 1]
    assert len(turn) == 1, "the goal of leg 0 is reached exactly once"
    k = turn[0]
    assert not events[k][2] and not events[k][3] and events[k][4] == 1  # no termination at the goal
    assert k >= 20  # it really drove 23 m to the goal first
    last = events[-1]
    assert last[2] and last[3] and last[4] == 2, f"no success after the return leg: {events[-5:]}"
    assert all(e[1] == 1 for e in events[k:-1])  # leg stays 1 on the way back
    assert int(state.leg) == 0 and int(state.time) == 0  # auto-reset after success


# --------------------------------------------------------------------------------------------
# Keys and traces
# --------------------------------------------------------------------------------------------
NOISY = dict(sensor_noise=0.05, sensor_dropout=0.1, heading_noise=0.05, step_noise=0.1)


def test_no_key_reuse():
    """``jit`` runs the key-reuse checker on the traced jaxpr, so tracing (no compile) is the check.

    Covers reset (generator + discs + noisy observation), step (motion noise, noisy observation,
    noisy restart observation) and a scanned rollout, noiseless and noisy, with discs.
    """
    with jax.debug_key_reuse(True):
        with pytest.raises(jax.errors.KeyReuseError):  # the harness does catch a reuse
            jax.jit(lambda k: jax.random.normal(k) + jax.random.uniform(k)).trace(jax.random.key(0))
        for name in ("small", "thesis-250-dynamic"):
            env, p = make_env(name)
            for params in (p, p.replace(**NOISY)):
                obs, state = jax.eval_shape(env.reset, jax.random.key(0), params)
                jax.jit(env.reset).trace(jax.random.key(0), params)
                jax.jit(env.step).trace(jax.random.key(1), state, jnp.int32(2), params)
                # unbatched: JAX 0.10.2's checker flags vmap(scan over split keys) even when no key is
                # reused (jax.vmap(lambda k: lax.scan(f, 0, random.split(k, 5))) raises too)
                jax.jit(rollout_one(env, 5)).trace(state, jax.random.key(2), params)


def test_step_traced_once():
    env, params = make_env("small")

    def f(key, state, action, params):
        return env.step(key, state, action, params)

    step = jax.jit(chex.assert_max_traces(f, n=1))
    _, states = small_batch(11)
    for i in range(SMALL_B):  # different maps
        state = jax.tree.map(lambda x: x[i], states)
        for k in range(3):  # new keys, states and actions
            _, state, *_ = step(jax.random.key(10 * i + k), state, jnp.int32((i + k) % 8), params)
    chex.clear_trace_counter()


# --------------------------------------------------------------------------------------------
# Every profile: observations inside the space
# --------------------------------------------------------------------------------------------
# every registered profile (small is checked above with its own batch) and a scene file;
# big maps get 2 envs x 20 steps, the rest 2 x 30
PROFILES = sorted(set(jaxnav.PROFILES) - {"small"}) + ["scene:scenes/tiny.txt"]
SHORT = {"thesis-250": 20, "thesis-250-dynamic": 20, "halls": 20}


@pytest.mark.parametrize("name", PROFILES)
def test_profile_observations_inside_space(name):
    n_envs, n_steps = 2, SHORT.get(name, 30)
    env, params = make_env(name)
    traj = check_env(env, params, n_envs, n_steps, key=jax.random.key(1))
    assert env.name == name
    if env.n_discs:
        # the dynamic discs move (between steps of one episode; auto-reset puts them back)
        disc_step = np.linalg.norm(np.diff(traj["disc_pos"], axis=1), axis=-1)
        assert (disc_step > 0).any()
        assert traj["state0"].discs.active.any()


# --------------------------------------------------------------------------------------------
# Dynamic discs
# --------------------------------------------------------------------------------------------
def test_dynamic_discs_move_and_are_seen():
    _, p = make_env("small")
    params = p.replace(disc_speed=0.3, disc_radius=1.0)
    m = small_map(start=(4.5, 4.5), goal=(27.5, 27.5))
    env = NavEnv(lambda key: m, params, n_discs=2, name="discs")
    # reset places the discs at free places away from start and goal, moving at disc_speed
    _, s0 = jax.jit(env.reset)(jax.random.key(0), params)
    assert s0.discs.pos.shape == (2, 2) and bool(s0.discs.active.all())
    np.testing.assert_allclose(np.linalg.norm(np.asarray(s0.discs.vel), axis=-1), 0.3, atol=1e-6)
    far = np.linalg.norm(np.asarray(s0.discs.pos) - np.asarray(m.start), axis=-1)
    assert (far > 1.0 + 0.5 + params.max_range).all()
    # a disc 3 m ahead of the robot's centre, coming toward it at 0.3 m/step
    discs = Discs(pos=jnp.array([[13.5, 16.5], [25.0, 5.0]]), vel=jnp.array([[-0.3, 0.0], [0.0, 0.3]]),
                  radius=jnp.array([1.0, 1.0]), active=jnp.array([True, True]))
    m2 = small_map(start=(10.5, 16.5), goal=(27.5, 27.5))
    obs, state = jax.jit(env.reset_episode)(jax.random.key(0), m2, discs, jnp.float32(0.0), params)
    assert float(obs[0]) == pytest.approx((3.0 - 1.0 - 0.5) / params.max_range, abs=1e-6)
    assert float(obs[11]) == 0.0  # an object, not a wall
    assert float(state.clearance) == pytest.approx(1.5, abs=1e-6) and int(state.prop) == CS
    obs, state, r, term, _, info = jax.jit(env.step)(jax.random.key(1), state, jnp.int32(F), params)
    np.testing.assert_allclose(np.asarray(state.discs.pos), [[13.2, 16.5], [25.0, 5.3]], atol=1e-5)
    # robot at 11.5, disc edge at 12.2: 0.2 m from the rim
    assert float(obs[0]) == pytest.approx(0.2 / params.max_range, abs=1e-5)
    assert float(state.clearance) == pytest.approx(0.2, abs=1e-5) and int(state.prop) == DS
    assert float(r) == pytest.approx(0.0)  # DS <- CS
    np.testing.assert_array_equal(np.asarray(state.disc_init.pos), np.asarray(discs.pos))


# --------------------------------------------------------------------------------------------
# Noise paths
# --------------------------------------------------------------------------------------------
def test_sensor_and_motion_noise_stay_in_space():
    env, p = make_env("small")
    params = p.replace(**NOISY)
    clean = check_env(env, p, SMALL_B, N_STEPS, key=jax.random.key(42))
    # the same maps and start poses, restarted under the noisy params (reset = new map + reset_episode;
    # only reset_episode sees the noise, so this skips recompiling the generator)
    st = clean["state0"]
    reset_ep = jitted(env, "reset_episode")
    start = stack([reset_ep(jax.random.key(i), jax.tree.map(lambda x: x[i], st.map),
                            jax.tree.map(lambda x: x[i], st.discs), st.start_theta[i], params) for i in range(SMALL_B)])
    noisy = check_env(env, params, SMALL_B, N_STEPS, key=jax.random.key(42), start=start)
    np.testing.assert_array_equal(noisy["state0"].map.grid, clean["state0"].map.grid)  # same maps
    assert not np.array_equal(noisy["obs0"][:, :9], clean["obs0"][:, :9])  # sensor noise
    assert (noisy["obs"][..., :9] == 1.0).mean() >= 0.08  # dropout reads R about 10% of the time
    # motion noise: steps are no longer exactly one step length
    step_len = np.linalg.norm(np.diff(noisy["pos"], axis=1), axis=-1)
    ok = ~(noisy["terminated"] | noisy["truncated"])[:, 1:]
    assert np.abs(step_len[ok] - 1.0).max() > 1e-3


# --------------------------------------------------------------------------------------------
# Actions (issue 20): refused outside jit, checked mode under jit, nothing added to the plain step
# --------------------------------------------------------------------------------------------
BAD_ACTIONS = [8, 100, -1, -100, 1.5, 3.0, np.float32(2.0), jnp.float32(0.0), True, np.int64(8), jnp.int32(-1),
               jnp.array([1, 2], jnp.int32)]
ALLOWED = r"allowed values are integers 0\.\.7"


def one_small_state():
    _, states = small_batch(0)
    return jax.tree.map(lambda x: x[0], states)


def test_step_refuses_invalid_actions_outside_jit():
    """Used to run silently (8 and 100 acted as 7, -1 as 7, -100 as 0) or raise a raw TypeError (float)."""
    env, params, _, _ = small()
    state = one_small_state()
    for a in BAD_ACTIONS:
        for fn in (env.step, env.step_env):
            with pytest.raises(ValueError, match=rf"^action=.*: {ALLOWED}"):
                fn(jax.random.key(0), state, a, params)
    with pytest.raises(ValueError, match=r"action=8: allowed"):
        env.step(jax.random.key(0), state, 8, params)
    with pytest.raises(ValueError, match=rf"action=float32\[\]: {ALLOWED}"):  # a float dtype: refused when traced
        jax.jit(env.step)(jax.random.key(0), state, jnp.float32(1.0), params)
    space = env.action_space(params)
    assert all(bool(space.contains(a)) for a in (0, 7, np.int64(3), jnp.int32(5), jnp.arange(8)))
    assert not any(bool(space.contains(a)) for a in (8, -1, 1.5, 3.0, True, jnp.array([0, 8])))


def test_checked_step_under_jit():
    env, params, _, _ = small()
    _, states = small_batch(0)
    keys = jax.random.split(jax.random.key(1), SMALL_B)
    f = jax.jit(jax.vmap(env.checked_step, in_axes=(0, 0, 0, None)))
    good = jnp.array([0, 3, 5, 7], jnp.int32)
    err, out = f(keys, states, good, params)
    assert err.get() is None
    err.throw()  # no-op
    assert_trees_close(out, step_batch(env)(keys, states, good, params))
    err, _ = f(keys, states, jnp.array([0, 8, 3, -1], jnp.int32), params)
    assert "at mapped index 1: action=8: allowed values are integers 0..7" in err.get()
    assert "at mapped index 3: action=-1" in err.get()
    with pytest.raises(ValueError, match=rf"action=(8|-1): {ALLOWED}"):
        err.throw()


def test_checked_wraps_a_rollout():
    """``checked(fn)`` switches the check on for every env.step traced inside ``fn`` (here a scan)."""
    env, params, _, _ = small()

    def run(state, actions):
        def body(s, a):
            _, s, *_ = env.step(jax.random.key(0), s, a, params)
            return s, None
        return jax.lax.scan(body, state, actions)[0].time

    f = jax.jit(checked(run))
    state = one_small_state()
    err, _ = f(state, jnp.array([0, 1, 2], jnp.int32))
    assert err.get() is None
    err, _ = f(state, jnp.array([0, 9, 2], jnp.int32))
    with pytest.raises(ValueError, match=rf"action=9: {ALLOWED}"):
        err.throw()


def test_plain_jitted_step_does_no_checking(monkeypatch):
    """No extra work in the hot loop: the plain step's program is the one without any action check."""
    env, params, _, _ = small()
    args = (jax.random.key(0), one_small_state(), jnp.int32(3), params)
    plain = str(jax.make_jaxpr(env.step)(*args))
    monkeypatch.setattr(env_module, "check_action", lambda action: None)
    assert str(jax.make_jaxpr(env.step)(*args)) == plain
    assert "check" not in plain


# --------------------------------------------------------------------------------------------
# make() errors and memory
# --------------------------------------------------------------------------------------------
def test_make_errors():
    with pytest.raises(ValueError, match=r"unknown env profile 'nope'.*'thesis-250'.*'small'.*scene:PATH"):
        jaxnav.make("nope")
    with pytest.raises(ValueError, match=r"backend='mjx2'.*allowed values.*'raycast'"):
        jaxnav.make("small", backend="mjx2")
    with pytest.raises(ValueError, match=r"unknown EnvParams field.*'max_speed'.*allowed fields.*'max_range'"):
        jaxnav.make("small", max_speed=3.0)
    with pytest.raises(ValueError, match=r"step_length=5.0.*\(0, 2\*robot_radius \+ resolution = 2.0\]"):
        jaxnav.make("small", step_length=5.0)
    with pytest.raises(ValueError, match=r"step_length=0.0"):
        jaxnav.make("small", step_length=0.0)
    with pytest.raises(ValueError, match=r"raycast='dda'.*'boxes', 'grid'"):
        jaxnav.make("small", raycast="dda")
    env, params = jaxnav.make("small", max_steps=7, round_trip=True)
    assert params.max_steps == 7 and params.round_trip and env.default_params is params


def test_state_memory_thesis_250():
    env, params = make_env("thesis-250")
    obs, state = jax.eval_shape(env.reset, jax.random.key(0), params)
    assert isinstance(state, EnvState) and obs.shape == (jaxnav.OBS_SIZE,)
    nbytes = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(state))
    assert state.map.grid.shape == (250, 250) and state.map.grid.dtype == jnp.int8
    assert nbytes < 256 * 1024, f"EnvState of one thesis-250 env is {nbytes} bytes"
