"""First-visit Monte Carlo control (thesis §4.4.2, jaxnav/learners/mc.py): returns, first-visit flags and
the table update against a NumPy reference on a hand-made episode, and a toy run that learns."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import evaluation
from jaxnav.learners import mc
from jaxnav.run.build import make_learner


def numpy_first_visit(entries, rewards, gamma):
    """Sutton & Barto's first-visit MC by the book: G backwards, the first occurrence of each entry."""
    g, out = 0.0, np.zeros(len(rewards))
    for t in reversed(range(len(rewards))):
        g = rewards[t] + gamma * g
        out[t] = g
    first = np.array([e >= 0 and e not in list(entries[:t]) for t, e in enumerate(entries)])
    return out, first


def test_first_visit_returns_and_update_by_hand():
    # 2 states × 2 actions (entries s·2 + a). Robot 0's episode, 5 steps, ends after the last one:
    #   t:      0    1    2    3    4
    #   entry:  1    2    1   -1    3      (entry 1 = (s0, a1) repeats; t = 3 is a safe-state step)
    #   reward: 0.1  0    0.2  0.5 -1
    # γ = 0.5: G_4 = -1, G_3 = 0.5 - 0.5 = 0, G_2 = 0.2 + 0 = 0.2, G_1 = 0 + 0.1 = 0.1, G_0 = 0.1 + 0.05 = 0.15.
    # First visits: t = 0 (entry 1), 1 (entry 2), 4 (entry 3); t = 2 repeats entry 1, t = 3 is not trained on.
    # Robot 1 (episode of 2 steps: entries 2, 0, rewards 1, 1): G = [1.5, 1]; robot 2 still runs (length 0 here).
    # With Q = 0 and β = 0.5: Q[1] = 0.5·0.15 = 0.075, Q[2] = 0.5·mean(0.1, 1.5) = 0.4, Q[3] = -0.5, Q[0] = 0.5.
    gamma, beta = 0.5, 0.5
    eps = [([1, 2, 1, -1, 3], [0.1, 0.0, 0.2, 0.5, -1.0]), ([2, 0], [1.0, 1.0]), ([3, 3, 3], [0.0, 0.0, 0.0])]
    buf = mc.empty_buffer(3, 6)
    record = jax.jit(mc.record)
    for t in range(5):
        entry = jnp.array([e[0][t] if t < len(e[0]) else -1 for e in eps])
        reward = jnp.array([e[1][t] if t < len(e[1]) else 0.0 for e in eps])
        buf = record(buf, jnp.full((3,), t), entry, reward)
    length = jnp.array([5, 2, 0])
    table, g, mask, sq = jax.jit(mc.first_visit_update)(jnp.zeros((2, 2)), buf, length, gamma, beta)
    g0, f0 = numpy_first_visit(*eps[0], gamma)
    g1, f1 = numpy_first_visit(*eps[1], gamma)
    np.testing.assert_allclose(g0, [0.15, 0.1, 0.2, 0.0, -1.0], atol=1e-7)  # the hand values above
    np.testing.assert_array_equal(f0, [True, True, False, False, True])
    np.testing.assert_allclose(np.asarray(g)[0, :5], g0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(g)[1, :2], g1, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(mask)[0, :5], f0)
    np.testing.assert_array_equal(np.asarray(mask)[1, :2], f1)
    assert not np.asarray(mask)[2].any() and not np.asarray(mask)[:, 5].any()  # no episode / beyond its end
    # NumPy reference of the table update: the mean of (G − Q) over the first visits on each entry, times β.
    ref = np.zeros(4)
    items = [(e, gg) for (ents, _), gs, fs in ((eps[0], g0, f0), (eps[1], g1, f1))
             for e, gg, f in zip(ents, gs, fs) if f]
    for e in {e for e, _ in items}:
        ref[e] += beta * np.mean([gg - 0.0 for ee, gg in items if ee == e])
    np.testing.assert_allclose(ref, [0.5, 0.075, 0.4, -0.5], atol=1e-7)
    np.testing.assert_allclose(np.asarray(table).ravel(), ref, atol=1e-6)
    np.testing.assert_allclose(float(sq), sum(gg ** 2 for _, gg in items), atol=1e-5)


def test_first_visit_ignores_stale_entries_of_an_earlier_episode():
    buf = mc.empty_buffer(1, 4)
    buf = mc.record(buf, jnp.array([0]), jnp.array([5]), jnp.array([0.0]))
    buf = mc.record(buf, jnp.array([1]), jnp.array([6]), jnp.array([0.0]))
    buf = mc.record(buf, jnp.array([0]), jnp.array([6]), jnp.array([0.0]))  # a new episode starts at t = 0
    buf = mc.record(buf, jnp.array([1]), jnp.array([6]), jnp.array([0.0]))  # repeats t = 0's entry, not stale t = 1's
    np.testing.assert_array_equal(np.asarray(buf.first)[0, :2], [True, False])


def test_config_error_names_the_field():
    with pytest.raises(ValueError, match="--episode-slots=-1: allowed values are integers >= 0"):
        mc.MCConfig(episode_slots=-1).validate()


def test_toy_run_improves_over_the_untrained_policy():
    cfg = mc.train_py_defaults(env="small", n_envs=32, num_updates=300, maps_refresh_every=0, epsilon=0.3,
                               epsilon_decay=0.9, episode_slots=8)
    algo = make_learner("mc", cfg)
    env, params = algo.env, algo.env_params
    keys = evaluation.heldout_keys(0, 32)

    @jax.jit
    def success(table):  # greedy policy (with the safe-state rule) on 32 held-out maps
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        out, _ = evaluation.rollout(env, params, algo.policy(table), obs, st, jax.random.PRNGKey(1), params.max_steps)
        return jnp.mean(out["success"])

    rs, m = jax.jit(mc.make_train(cfg, env, params))(jax.random.PRNGKey(0))
    before, after = float(success(jnp.zeros_like(rs.params))), float(success(rs.params))
    assert int(m["episodes"].sum()) > 100 and int(rs.dropped) < int(m["episodes"].sum()) // 10
    assert after >= before + 0.3, (before, after)
