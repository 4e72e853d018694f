"""NNQL maths fixtures, the replay store, seeds, and a learning threshold on a fixed scene."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import replay
from jaxnav.learners.nnql import NNQLConfig, make_train, q_target, scale_q, unscale_q
from jaxnav.run.build import make_env, make_learner
from jaxnav.evaluation import rollout

SMALL = dict(env="small", n_envs=16, num_updates=30, batch_size=32, replay_capacity=2048, learning_starts=32,
             reward="sparse", progress_weight=0.1)


def test_scaling_round_trip():
    q = jnp.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(scale_q(q), [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(unscale_q(scale_q(q)), q)
    np.testing.assert_allclose(scale_q(jnp.array([-3.0, 2.0])), [0.0, 1.0])  # clipped to [-1, 1]


@pytest.mark.parametrize("q_sa,r,disc,q_next,beta,expected", [
    # Q(s,a)=0, r=0.5, max Q(s')=0.6: y = 0.5 + 0.99*0.6 = 1.094 -> clipped to 1 -> 1.0
    (0.5, 0.5, 0.99, [0.8, 0.2], 1.0, 1.0),
    # Q(s,a)=-0.5, r=-0.2, max Q(s')=0: y=-0.2; beta=0.5: -0.5 + 0.5*(0.3) = -0.35 -> 0.325
    (0.25, -0.2, 0.99, [0.5, 0.1], 0.5, 0.325),
    # terminal (discount 0) collision: y = -1 -> 0.0
    (0.7, -1.0, 0.0, [0.9, 0.9], 1.0, 0.0),
    # Q(s,a)=0.2, r=0, max Q(s')=0.4 (0.7 scaled): y = 0.396 -> 0.698
    (0.6, 0.0, 0.99, [0.7, 0.3, 0.1], 1.0, 0.698),
])
def test_q_target_eq_5_18(q_sa, r, disc, q_next, beta, expected):
    got = q_target(jnp.float32(q_sa), jnp.float32(r), jnp.float32(disc), jnp.array(q_next, jnp.float32), beta)
    np.testing.assert_allclose(got, expected, atol=1e-6)


def test_replay_masked_insert_and_wrap():
    buf = replay.init(4, 2)
    obs = jnp.arange(6, dtype=jnp.float32)[:, None] * jnp.ones((6, 2))
    items = dict(obs=obs, action=jnp.arange(6), target=jnp.zeros(6), reward=jnp.zeros(6), next_obs=obs,
                 done=jnp.zeros(6))
    mask = jnp.array([True, False, True, True, False, False])
    buf = replay.add(buf, mask, **items)
    assert int(buf.count) == 3 and int(buf.ptr) == 3
    np.testing.assert_array_equal(buf.action[:3], [0, 2, 3])
    buf = replay.add(buf, jnp.array([False, False, False, False, True, True]), **items)
    assert int(buf.count) == 4 and int(buf.ptr) == 1
    np.testing.assert_array_equal(buf.action, [5, 2, 3, 4])  # slot 0 overwritten in order


def test_seeds_give_independent_runs():
    train = jax.jit(jax.vmap(make_train(NNQLConfig(**SMALL), *make_env(NNQLConfig(**SMALL)))))
    rs, metrics = train(jax.random.split(jax.random.PRNGKey(0), 2))
    w = jax.tree.leaves(rs.params)[0]
    assert not np.allclose(w[0], w[1])
    assert not np.array_equal(rs.env_state.map.grid[0], rs.env_state.map.grid[1])
    assert metrics["loss"].shape == (2, SMALL["num_updates"])
    assert np.all(np.isfinite(metrics["loss"]))


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="--exploration='softmax': allowed values are 'boltzmann', 'epsilon'"):
        NNQLConfig(exploration="softmax").validate()
    with pytest.raises(ValueError, match="--gamma=1.5"):
        NNQLConfig(gamma=1.5).validate()


def test_safe_states_are_not_trained_on_and_use_the_rule():
    algo = make_learner("nnql", NNQLConfig(**SMALL))

    def init_step_act(key):  # one jitted program (init, a step and the exploring action compile together)
        rs = algo.init(key)
        safe = jax.vmap(algo.env.is_safe, in_axes=(0, None))(rs.env_state, algo.env_params)
        acts = algo.act(rs.params, rs.obs, rs.env_state, jax.random.PRNGKey(0), jnp.float32(1.0))
        return safe, algo.step(rs)[0], acts, jax.vmap(algo.env.safe_action)(rs.env_state)

    safe, rs2, acts, rule = jax.jit(init_step_act)(jax.random.PRNGKey(3))
    assert int(rs2.buffer.count) == int(jnp.sum(~safe))
    np.testing.assert_array_equal(np.asarray(acts)[np.asarray(safe)], np.asarray(rule)[np.asarray(safe)])


def test_nnql_learns_open_scene():
    """Brax-style learning threshold: greedy success on a small fixed scene after a small budget."""
    cfg = NNQLConfig(env="scene:scenes/open.txt", n_envs=128, num_updates=1200, batch_size=256,
                     replay_capacity=50_000, learning_starts=256, reward="sparse", progress_weight=0.1,
                     lr_end=1e-3, temperature_min=0.02)  # a constant rate learns fastest here; with swept
    # collisions (the disc may not graze the block's corners) the 0.002 floor reached 41%, train.py's 0.02 floor 87.5%
    algo = make_learner("nnql", cfg)
    rs, _ = jax.jit(make_train(cfg, algo.env, algo.env_params))(jax.random.PRNGKey(0))

    def greedy(params, k_reset):  # the 128 resets inside the rollout's jit (eager vmap: op by op, ~5x the CPU time)
        obs, st = jax.vmap(algo.env.reset, in_axes=(0, None))(jax.random.split(k_reset, 128), algo.env_params)
        return rollout(algo.env, algo.env_params, algo.policy(params), obs, st, jax.random.PRNGKey(1),
                       algo.env_params.max_steps)

    out, _ = jax.jit(greedy)(rs.params, jax.random.PRNGKey(9))
    success = float(np.mean(out["success"]))
    random_like = 0.25  # what 400 updates of 64 robots reach; a random policy collides almost always
    assert success >= 0.8, f"greedy success {success:.2f} after {cfg.num_updates} updates (random-ish: {random_like})"


def test_thesis16_inputs_and_five_actions():
    """Ablation layouts: 16 inputs (wall flags of the 5 front rays) and eq. 5.17's five outputs,
    whose greedy actions are always among F, L30, L60, R30, R60 outside the safe state."""
    import jaxnav
    from jaxnav.learners.nnql import FIVE_ACTIONS, OBS16, NNQLConfig

    assert len(OBS16) == 16 and OBS16[11:] == (11, 12, 13, 18, 19)
    assert [jaxnav.ACTION_NAMES[a] for a in FIVE_ACTIONS] == ["F", "L30", "L60", "R30", "R60"]
    algo = make_learner("nnql", NNQLConfig(env="small", n_envs=8, num_updates=4, batch_size=16, replay_capacity=64,
                           learning_starts=8, obs_layout="thesis16", action_set="five", safe_rule=False))
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))  # (eager: op by op, ~3x the CPU time of one compile)
    assert rs.params["params"]["Dense_0"]["kernel"].shape == (16, 8)
    assert rs.params["params"]["Dense_1"]["kernel"].shape == (8, 5)
    rs, m = jax.jit(algo.run, static_argnums=1)(rs, 4)
    a = jax.jit(lambda p, o, st: algo.policy(p)(o, st))(rs.params, rs.obs, rs.env_state)
    assert set(np.asarray(a).tolist()) <= set(FIVE_ACTIONS)
    assert set(np.asarray(algo.net_action(jnp.array(FIVE_ACTIONS))).tolist()) == set(range(5))
    with pytest.raises(ValueError, match="--obs-layout='x': allowed values are 'thesis20', 'thesis16'"):
        NNQLConfig(obs_layout="x").validate()
