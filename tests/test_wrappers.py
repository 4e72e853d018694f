"""The gymnax face (jaxnav/wrappers.py, issue 14): gymnax spaces and params, the 5-tuple step
against ``NavEnv.step`` at a collision, a goal, a timeout and a continuing step (vmapped), the
map pool's redraw at episode end, the safe-state rule option, and rejax PPO training on it.

Hand-built maps use the small profile's shapes (tests/helpers.py) so the env's jitted functions
are shared with test_env; the PPO run is a tiny budget (compile time dominates).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import (SMALL_SHAPE, assert_trees_close, jitted, make_env, place, reset_many, small_map, stack,
                     step_batch, tree_equal)
from jaxnav.types import DS, OBJECT, SS
from jaxnav.wrappers import GymnaxEnv, GymnaxParams, GymnaxState

gymnax = pytest.importorskip("gymnax")  # the `test` extra installs it (with rejax)

F, L60 = 0, 3
POOL = 3


def _scenarios(env, params):
    """Four episode states on hand-built small maps: [collision, goal, timeout, continuing] with
    the actions that produce them."""
    wall = np.zeros(SMALL_SHAPE, np.int8)
    wall[:, 12] = OBJECT
    col = place(env, small_map(wall, start=(10.5, 16.5), goal=(28.5, 28.5)), 0.0, params)[1]  # F hits the object
    goal = place(env, small_map(start=(16.5, 16.5), goal=(19.0, 16.5)), 0.0, params)[1]  # F: 1.5 m = d_win
    late = place(env, small_map(start=(8.5, 8.5), goal=(28.5, 28.5)), 0.3, params)[1]
    late = late.replace(time=jnp.int32(params.max_steps - 1))  # the next step times out
    free = place(env, small_map(start=(8.5, 8.5), goal=(28.5, 28.5)), 0.3, params)[1]
    return [col, goal, late, free], jnp.array([F, F, L60, L60], jnp.int32)


def test_spaces_params_and_reset_match_env():
    env, params = make_env("small")
    g = GymnaxEnv(env)
    gp = g.default_params
    assert isinstance(g, gymnax.environments.environment.Environment)
    assert isinstance(g.action_space(gp), gymnax.environments.spaces.Discrete) and g.action_space(gp).n == 8
    box = g.observation_space(gp)
    assert isinstance(box, gymnax.environments.spaces.Box) and box.shape == (20,)
    assert isinstance(gp, GymnaxParams) and gp.max_steps_in_episode == params.max_steps == 150
    key = jax.random.key(7)
    obs, state = g.reset(key, gp)
    obs_e, state_e = jitted(env, "reset")(key, params)
    assert tree_equal((obs, state.env_state), (obs_e, state_e)) and state.pool is None
    assert bool(box.contains(obs))
    with pytest.raises(ValueError, match="map_pool"):
        GymnaxEnv(env, map_pool=0)


def test_step_matches_env_collision_goal_timeout_vmapped():
    """vmap(GymnaxEnv.step) == vmap(NavEnv.step) for the same keys, plus done/truncated/discount."""
    env, params = make_env("small")
    g = GymnaxEnv(env)
    states, actions = _scenarios(env, params)
    s = stack(states)
    keys = jax.random.split(jax.random.key(1), 4)
    obs, gs, r, done, info = jax.jit(jax.vmap(g.step, in_axes=(0, 0, 0, None)))(
        keys, GymnaxState(env_state=s, pool_index=jnp.zeros(4, jnp.int32)), actions, g.default_params)
    obs_e, s_e, r_e, term, trunc, info_e = step_batch(env)(keys, s, actions, params)
    assert_trees_close((obs, gs.env_state, r), (obs_e, s_e, r_e))
    assert r.dtype == jnp.float32 and done.dtype == jnp.bool_
    np.testing.assert_array_equal(done, [True, True, True, False])
    np.testing.assert_array_equal(done, term | trunc)
    np.testing.assert_array_equal(info["terminated"], [True, True, False, False])
    np.testing.assert_array_equal(info["truncated"], [False, False, True, False])
    np.testing.assert_array_equal(info["discount"], [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(info["collision"], [True, False, False, False])
    np.testing.assert_array_equal(info["success"], [False, True, False, False])
    np.testing.assert_array_equal(info["final_observation"], info_e["final_observation"])
    # auto-reset on the same map: the episode's start observation, time 0, same grid
    for i in range(3):
        np.testing.assert_array_equal(obs[i], states[i].reset_obs)
        assert int(gs.env_state.time[i]) == 0
    np.testing.assert_array_equal(gs.env_state.map.grid, s.map.grid)
    assert int(gs.env_state.time[3]) == 1


def test_map_pool_redraws_at_episode_end_and_safe_rule():
    """With ``map_pool``: each episode end moves to the next pooled map (cyclically) and its
    start; a continuing step stays. With ``safe_rule``: SS states execute the goal-seeking action."""
    env, params = make_env("small")
    g = GymnaxEnv(env, params, map_pool=POOL, safe_rule=True)
    gp = g.default_params
    # reset: POOL maps drawn once, the first one played, all distinct
    obs, st = g.reset(jax.random.key(3), gp)
    assert st.pool.map.grid.shape == (POOL, *SMALL_SHAPE) and int(st.pool_index) == 0
    assert len({np.asarray(x).tobytes() for x in st.pool.map.grid}) == POOL
    obs_e, s_e = jitted(env, "reset")(jax.random.split(jax.random.key(3), POOL)[1], params)
    assert_trees_close((obs_e, s_e), jax.tree.map(lambda x: x[1], (st.pool.reset_obs, st.pool)))
    np.testing.assert_array_equal(obs, st.pool.reset_obs[0])
    # stepping through a hand-built pool: collision -> map 1, goal -> map 2, timeout -> map 0
    states, actions = _scenarios(env, params)
    pool = stack(states[:3])
    step = jax.jit(g.step)
    s = GymnaxState(env_state=states[0], pool=pool, pool_index=jnp.int32(0))
    for i in range(3):
        assert int(states[i].prop) == (DS if i == 0 else SS)
        nxt = (i + 1) % POOL
        obs, s, r, done, info = step(jax.random.key(10 + i), s, actions[i], gp)
        assert bool(done) and int(s.pool_index) == nxt
        assert tree_equal(s.env_state, states[nxt]) and tree_equal(obs, states[nxt].reset_obs)
        assert float(info["discount"]) == (1.0 if i == 2 else 0.0) and bool(info["truncated"]) == (i == 2)
        # the executed action: the policy's in DS, the goal-seeking rule's in SS
        want = actions[i] if i == 0 else env.safe_action(states[i])
        assert int(info["action"]) == int(want)
    assert int(info["action"]) != L60  # the rule overrode the policy's L60 in the timeout state
    # a continuing step keeps its map and pool entry and equals NavEnv.step with the rule's action
    s = GymnaxState(env_state=states[3], pool=pool, pool_index=jnp.int32(1))
    obs, s2, r, done, info = step(jax.random.key(20), s, jnp.int32(L60), gp)
    obs_e, s_e, r_e, *_ = jitted(env, "step")(jax.random.key(20), states[3], env.safe_action(states[3]), params)
    assert not bool(done) and int(s2.pool_index) == 1
    assert tree_equal((obs, s2.env_state, r), (obs_e, s_e, r_e))


def _first_episode(genv, actor, n_steps):
    """jit f(actor_params, env states [N], key) -> (return, success) of each state's first episode."""
    gp = genv.default_params

    def one(actor_params, s, key):
        def body(c, k):
            s, obs, over, ret, succ = c
            k_act, k_step = jax.random.split(k)
            a = actor.apply(actor_params, obs[None], k_act, method="act")[0]
            obs, s, r, done, info = genv.step(k_step, s, a, gp)
            ret = ret + jnp.where(over, 0.0, r)
            succ = succ | (~over & info["success"])
            return (s, obs, over | done, ret, succ), None

        c0 = (GymnaxState(env_state=s), s.reset_obs, jnp.bool_(False), jnp.float32(0.0), jnp.bool_(False))
        (_, _, _, ret, succ), _ = jax.lax.scan(body, c0, jax.random.split(key, n_steps))
        return ret, succ

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))


def test_rejax_ppo_trains_on_it():
    """A real gymnax-ecosystem trainer: rejax PPO, tiny budget, on GymnaxEnv(small) with a map
    pool and the safe-state rule; its policy beats its own initial (near-uniform) policy."""
    rejax = pytest.importorskip("rejax")
    env, params = make_env("small")
    g = GymnaxEnv(env, params, map_pool=4, safe_rule=True)
    algo = rejax.PPO.create(env=g, env_params=g.default_params, num_envs=16, num_steps=32, num_epochs=2,
                            num_minibatches=4, learning_rate=3e-3, total_timesteps=16 * 32 * 8,
                            eval_freq=16 * 32 * 8, skip_initial_evaluation=True)
    # rejax's own evaluation compiles a second reset + rollout; this test evaluates below instead
    algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.float32(0.0))
    ts, _ = jax.jit(algo.train)(jax.random.key(0))
    assert int(ts.global_step) == 16 * 32 * 8
    # an untrained policy (jitted: eager, its initializers compile op by op, ~4x the CPU time)
    p0 = jax.jit(lambda k: algo.initialize_network_params(k)["actor_ts"].params)(jax.random.key(0))
    p1 = ts.actor_ts.params
    assert all(bool(jnp.isfinite(x).all()) for x in jax.tree.leaves(p1))
    # held-out maps (keys unseen by training), the first episode of each
    _, held = reset_many(env, jax.random.split(jax.random.key(123), 32), params)
    ev = _first_episode(GymnaxEnv(env, params, safe_rule=True), algo.actor, params.max_steps)
    keys = jax.random.split(jax.random.key(9), 32)
    ret0, succ0 = ev(p0, held, keys)
    ret1, succ1 = ev(p1, held, keys)
    print(f"rejax PPO 4096 steps: success {float(succ0.mean()):.2f} -> {float(succ1.mean()):.2f}, "
          f"return {float(ret0.mean()):.2f} -> {float(ret1.mean()):.2f}")
    assert np.isfinite(np.asarray(ret1)).all()
    assert float(ret1.mean()) > float(ret0.mean()) + 1.0 and float(succ1.mean()) > float(succ0.mean())
