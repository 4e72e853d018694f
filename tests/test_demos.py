"""Demonstrations (issue 18): recording checked against a replay of the env, the file round trip and
its errors, behaviour cloning and the demonstration-seeded NNQL loss against NumPy references."""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import demos as dm
from jaxnav.learners import bc
from jaxnav.learners.nnql import NNQLConfig
from jaxnav.run.build import make_learner
from jaxnav.run.demos import env_for
from jaxnav.types import SS

ROOT = Path(__file__).resolve().parents[1]
SCENE = "small"  # the 32 m random-obstacle profile (the planner succeeds on all its maps)
OPEN = f"scene:{ROOT / 'scenes' / 'open.txt'}"  # a fixed 20 m scene: no map generator to compile


@pytest.fixture(scope="module")
def vi_demos(tmp_path_factory):
    """4 'vi' episodes on the tiny scene (one recording, shared), saved to a file."""
    cfg = dm.DemoConfig(profile=SCENE, demonstrator="vi", episodes=4, seed=1)
    env, params = env_for(cfg)
    d = dm.collect(cfg, env, params)
    path = dm.save(tmp_path_factory.mktemp("demos") / "vi.npz", d)
    return d, path, env, params


def test_recorded_steps_replay_through_the_env(vi_demos):
    """Episode 0's actions, stepped through env.step from its reset state with the same keys as
    ``record`` (vmap over robots, then row 0), give the recorded observations and rewards."""
    d, _, env, params = vi_demos
    key = jax.random.fold_in(jax.random.PRNGKey(1), dm.DEMO_STREAM)
    k_maps, k_roll = jax.random.split(key)
    obs, st = jax.jit(env.reset_batch, static_argnums=1)(k_maps, 4, params)  # (eager: op by op, ~20 s)
    ep = d.episode == 0
    acts = d.action[ep]
    n = obs.shape[0]
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    keys = jax.random.split(k_roll, params.max_steps)
    for t, a in enumerate(acts):
        np.testing.assert_allclose(d.obs[ep][t], np.asarray(obs[0]), atol=1e-6)
        k = jax.random.split(keys[t])[0]  # rollout's body: (k, k_act) = split(k)
        obs, st, r, term, trunc, info = step(jax.random.split(k, n), st, jnp.full((n,), a, jnp.int32), params)
        np.testing.assert_allclose(d.reward[ep][t], float(r[0]), atol=1e-6)
        np.testing.assert_allclose(d.next_obs[ep][t], np.asarray(info["final_observation"][0]), atol=1e-6)
    assert bool(term[0] | trunc[0]) and len(acts) == d.steps[0]


def test_belief_planner_demo_replays_through_the_guided_env(tmp_path):
    """One ``belief_planner`` episode on the open scene is recorded on the guided env (21 values, the
    generalist's observation) and its actions, stepped back through that env from its reset state
    with ``record``'s keys, give the recorded observations and rewards; the file refuses a
    20-value learner. (A fixed scene: the guided reset and step dominate the compile time, a map
    generator would add to three compiles; ``record``'s map keys are checked on ``small`` above.)"""
    cfg = dm.DemoConfig(profile=OPEN, demonstrator="belief_planner", obs="guided", episodes=1, seed=2)
    env, params = env_for(cfg)
    d = dm.collect(cfg, env, params)
    assert d.obs_size == 21 and d.next_obs.shape[1] == 21 and d.success.all() and d.n == int(d.steps[0])
    k_maps, k_roll = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(2), dm.DEMO_STREAM))

    obs, st = jax.jit(env.reset_batch, static_argnums=1)(k_maps, 1, params)  # (eager: ~40 s)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    keys = jax.random.split(k_roll, params.max_steps)
    for t, a in enumerate(d.action):
        np.testing.assert_allclose(d.obs[t], np.asarray(obs[0]), atol=1e-6)
        k = jax.random.split(keys[t])[0]  # rollout's body: (k, k_act) = split(k)
        obs, st, r, term, trunc, info = step(jax.random.split(k, 1), st, jnp.full((1,), a, jnp.int32), params)
        np.testing.assert_allclose(d.reward[t], float(r[0]), atol=1e-6)
        np.testing.assert_allclose(d.next_obs[t], np.asarray(info["final_observation"][0]), atol=1e-6)
    assert bool(term[0]) and d.done[-1] == 1.0
    path = dm.save(tmp_path / "bp.npz", d)
    assert dm.load(path, obs_size=21).config["demonstrator"] == "belief_planner"
    with pytest.raises(dm.DemosError, match="observations of 21 values .* the learner takes 20"):
        dm.load(path, obs_size=20)


def test_vi_demonstrations_succeed_and_are_consistent(vi_demos):
    d, _, _, _ = vi_demos
    assert d.success.all() and d.n == int(d.steps.sum())
    for e in range(4):
        rows = np.flatnonzero(d.episode == e)
        np.testing.assert_array_equal(d.obs[rows[1:]], d.next_obs[rows[:-1]])  # s_{t+1} = s'_t in an episode
        assert d.done[rows[-1]] == 1.0 and d.done[rows[:-1]].sum() == 0  # success is terminal
    assert np.all(d.prop[d.obs[:, 10] > 0.5] >= 0)  # props are stored
    tr = d.trained(True)
    assert tr["action"].shape[0] == int(np.sum(d.prop != SS))


def test_file_round_trip_and_errors(vi_demos, tmp_path):
    d, path, _, _ = vi_demos
    back = dm.load(path, obs_size=20)
    for k in dm.ARRAYS + dm.EPISODE_ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(d, k))
    assert back.config["demonstrator"] == "vi" and back.config["episodes"] == 4 and back.config["seed"] == 1
    assert back.first(2).success.shape == (2,) and set(back.first(2).episode) <= {0, 1}
    with pytest.raises(dm.DemosError, match="does not exist"):
        dm.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(dm.DemosError, match="corrupt or not a jaxnav demos file"):
        dm.load(bad)
    raw = bytearray(path.read_bytes())  # damaged compressed members: zlib.error, BadZipFile, TokenError, ...
    for off in range(40, len(raw) - 8, max(1, len(raw) // 60)):
        hit = bytearray(raw)
        hit[off:off + 4] = bytes(b ^ 0x5A for b in hit[off:off + 4])
        bad.write_bytes(bytes(hit))
        try:
            dm.load(bad)
        except dm.DemosError:
            pass
    out = tmp_path / "half.npz"

    def half_written(file, **arrays):
        Path(file).write_bytes(b"PK\x03\x04")
        raise OSError("disk full")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(np, "savez_compressed", half_written)
        with pytest.raises(OSError, match="disk full"):
            dm.save(out, d)
    assert not out.exists() and list(tmp_path.glob("half*")) == []  # nothing half-written is left
    with pytest.raises(dm.DemosError, match="observations of 20 values .* the learner takes 21"):
        dm.load(path, obs_size=21)
    with pytest.raises(dm.DemosError, match="recorded with reward='sparse', progress_weight=0.1; this learner uses "
                                            "reward='thesis'"):
        dm.for_learner(path, make_learner("nnql", NNQLConfig(env=SCENE, n_envs=2)).env_params, 20, rewards=True)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="demonstrator='oracle': allowed values are 'vi', 'vi_noisy'"):
        dm.DemoConfig(demonstrator="oracle").validate()
    with pytest.raises(ValueError, match="obs='reactive': allowed values are 'guided' with demonstrator='belief_planner'"):
        dm.DemoConfig(demonstrator="belief_planner").validate()
    with pytest.raises(ValueError, match="demonstrator='belief_planner': allowed values are .* needs obs='guided'"):
        bc.BCConfig(demonstrator="belief_planner").validate()
    with pytest.raises(ValueError, match=r"epsilon=1.5: allowed values are \[0, 1\]"):
        dm.DemoConfig(epsilon=1.5).validate()
    with pytest.raises(ValueError, match="--demo-ratio=2.0: allowed values are"):
        NNQLConfig(demos="x.npz", demo_ratio=2.0).validate()
    with pytest.raises(ValueError, match="--demo-margin=0.1: allowed values are 0 without --demos"):
        NNQLConfig(demo_margin=0.1).validate()
    assert NNQLConfig().demos is None  # today's NNQL: no demonstrations


def test_cross_entropy_by_hand():
    logits = np.array([[1.0, 2.0, 0.5], [0.0, 0.0, 0.0]], np.float32)
    a = np.array([1, 2])
    ref = -np.log(np.exp(logits[np.arange(2), a]) / np.exp(logits).sum(1))
    np.testing.assert_allclose(bc.cross_entropy(jnp.asarray(logits), jnp.asarray(a)), ref, rtol=1e-6)


def test_bc_clones_the_demonstrations(vi_demos):
    """Fitted on 4 episodes of the planner, the network reproduces most demonstrated actions."""
    _, path, _, _ = vi_demos
    lrn = make_learner("bc", bc.BCConfig(env=SCENE, demos=str(path), n_envs=2, num_updates=300, reward="sparse",
                                         progress_weight=0.1, lr=1e-2))
    rs, m = jax.jit(bc.make_train(lrn.config, lrn.env, lrn.env_params))(jax.random.PRNGKey(0))
    data = lrn.dataset()
    acc = bc.accuracy(lrn, rs.params, data["obs"], data["action"])
    assert float(m["loss"][-1]) < float(m["loss"][0]) and acc >= 0.7, acc  # uniform guessing: 0.125


def test_demo_seeded_nnql_margin_loss_by_hand(vi_demos):
    """The mixed batch's loss equals a NumPy evaluation of TD error + the DQfD margin on the same rows
    (all demonstrations: demo_ratio 1, so the own store plays no part)."""
    _, path, _, _ = vi_demos
    cfg = NNQLConfig(env=SCENE, n_envs=2, num_updates=2, batch_size=8, replay_capacity=64, learning_starts=1,
                     reward="sparse", progress_weight=0.1, demos=str(path), demo_ratio=1.0, demo_margin=0.1,
                     demo_margin_weight=0.5, hidden=4)
    lrn = make_learner("nnql", cfg)
    k = jax.random.PRNGKey(5)

    def init_loss_run(key, k):  # one jitted program (eager: op by op, ~3x the CPU time of one compile)
        rs = lrn.init(key)
        return rs, lrn._demo_loss_fn(rs, rs.buffer, k)(rs.params), lrn.run(rs, 2)

    rs, loss, (rs2, m) = jax.jit(init_loss_run)(jax.random.PRNGKey(0), k)
    loss = float(loss)
    d = lrn.demo_arrays()
    idx = np.asarray(jax.random.randint(jax.random.split(k)[1], (8,), 0, d["action"].shape[0]))
    p = jax.tree.map(np.asarray, rs.params)["params"]
    sig = lambda x: 1 / (1 + np.exp(-x))
    net = lambda o: sig(sig(o @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"]) @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"])
    o, a = np.asarray(d["obs"])[idx], np.asarray(d["action"])[idx]
    q, qn = net(o), net(np.asarray(d["next_obs"])[idx])
    q_sa = q[np.arange(8), a]
    y = np.asarray(d["reward"])[idx] + 0.99 * (1 - np.asarray(d["done"])[idx]) * (2 * qn.max(1) - 1)
    y = (np.clip((2 * q_sa - 1) + (y - (2 * q_sa - 1)), -1, 1) + 1) / 2
    margin = np.where(np.arange(8)[None] == a[:, None], 0.0, 0.1)
    ref = np.mean((q_sa - y) ** 2) + 0.5 * np.mean((q + margin).max(1) - q_sa)
    np.testing.assert_allclose(loss, ref, rtol=1e-5)
    # run(rs, 2) above: learning starts at once, the store is pre-filled
    assert np.all(np.asarray(m["loss"]) > 0) and np.all(np.isfinite(np.asarray(m["loss"])))


def _demos_cli(monkeypatch, capsys, *args):
    """``python -m jaxnav.demos ARGS`` in process: ``runpy`` runs ``jaxnav/demos/__main__.py`` as ``-m``
    does (``sys.argv``, its ``sys.exit``); (exit status, stderr)."""
    import runpy

    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(sys, "argv", ["python -m jaxnav.demos", *map(str, args)])
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        runpy.run_module("jaxnav.demos", run_name="__main__", alter_sys=True)
    return e.value.code, capsys.readouterr().err


def test_demos_cli_thermal(tmp_path, monkeypatch, capsys):
    """``python -m jaxnav.demos`` writes a file with its config (the thermal follower, 2 episodes)."""
    out = tmp_path / "th.npz"
    code, err = _demos_cli(monkeypatch, capsys, "--out", out, "--demonstrator", "thermal", "--episodes", "2",
                           "--profile", SCENE)
    assert code == 0, err
    d = dm.load(out)
    assert d.config["demonstrator"] == "thermal" and d.success.shape == (2,)
    code, err = _demos_cli(monkeypatch, capsys, "--out", out, "--demonstrator", "checkpoint", "--checkpoint",
                           tmp_path / "nowhere")
    assert code == 2 and "no checkpoint folder" in err


def test_benchmark_no_safe_rule_reaches_the_evaluated_policy(monkeypatch):
    """``benchmarks/demonstrations.py --no-safe-rule``: the configs it trains and evaluates every learner with
    (NNQL, BC) have the safe-state rule (and, guided, the shield) off, so the held-out policy is the network's
    greedy action in SS too; without the flag the goal-seeking rule replaces it there."""
    monkeypatch.syspath_prepend(str(ROOT))  # the scripts are modules of the repository's benchmarks package
    from benchmarks.demonstrations import learner_configs, parse_args

    rs = None
    for flag in ([], ["--no-safe-rule"]):
        for obs in ("reactive", "guided"):
            for kind, cfg in zip(("nnql", "bc"), learner_configs(parse_args(["--env", SCENE, "--obs", obs, *flag]))):
                lrn = make_learner(kind, cfg)
                assert bool(lrn.env_params.safe_rule) != bool(flag), (kind, obs, flag)
                if obs == "guided":
                    assert (lrn.env.shield is None) == bool(flag), (kind, flag)
        nnql_cfg, _ = learner_configs(parse_args(["--env", "thesis-250", "--n-envs", "32", *flag]))  # open: starts in SS
        lrn = make_learner("nnql", nnql_cfg)
        if rs is None:  # the runner state of the first config serves both: the flag changes no state (checked)
            rs = jax.jit(lrn.init)(jax.random.PRNGKey(0))
        else:
            assert jax.tree.structure(jax.eval_shape(lrn.init, jax.random.PRNGKey(0))) == jax.tree.structure(rs)
        act = np.asarray(jax.jit(lambda p, o, s: lrn.policy(p)(o, s))(rs.params, rs.obs, rs.env_state))
        greedy = np.asarray(jnp.argmax(lrn.q_values(rs.params, rs.obs), axis=-1))
        in_ss = np.asarray(rs.env_state.prop) == SS
        assert in_ss.any() and np.array_equal(act[~in_ss], greedy[~in_ss])
        if flag:
            assert np.array_equal(act, greedy)  # the network alone
        else:
            rule = np.asarray(jax.vmap(lrn.env.safe_action)(rs.env_state))
            assert np.array_equal(act[in_ss], rule[in_ss]) and not np.array_equal(act, greedy)
