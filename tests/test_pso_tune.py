"""PSO controller tuning (issue 19 item 2, jaxnav/learners/pso_tune.py): the swarm update against NumPy on
a hand example, a particle's fitness against independently rolled-out episodes (a plain env.step loop),
the best fitness over a toy run through the real trainer, eval.py on that run, and the config errors."""
import importlib.util
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from jaxnav.learners import pso_tune
from jaxnav.planners import pso
from jaxnav.run import checkpoint, files, trainer
from jaxnav.run.build import make_learner

ROOT = Path(__file__).resolve().parents[1]
ITERS = 8
TOY = dict(env="small", n_envs=4, n_particles=8, num_updates=ITERS, reward="sparse", progress_weight=0.1)


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """One toy run (the NNQL 20 -> 8 -> 8 network, 8 particles x 4 small maps, 8 iterations) through the
    trainer that train.py drives, one iteration per chunk (one compiled chunk): (run folder, state, learner)."""
    run_dir = tmp_path_factory.mktemp("pso_tune") / "toy"
    rs, algo = trainer.train(run_dir, "pso_tune", TOY, seed=0, chunk=1, progress=False, plots=False)
    return run_dir, rs, algo


def reference_episodes(algo, params, obs, st, key):
    """The first episode of the greedy policy of ``params`` on each map, with a plain Python loop over
    env.step (the keys as ``evaluation.rollout`` splits them): (returns [K], successes [K])."""
    env, p = algo.env, algo.env_params
    step = _jitted_step(env, p)
    pol = jax.jit(lambda w, o, s: algo.policy(w)(o, s))
    k = obs.shape[0]
    ret, succ, done = np.zeros(k), np.zeros(k, bool), np.zeros(k, bool)
    for k_t in jax.random.split(key, int(p.max_steps)):
        a = pol(params, obs, st)
        obs, st, r, term, trunc, info = step(jax.random.split(k_t, k), st, a)
        ret += np.where(done, 0.0, np.asarray(r))
        end = (np.asarray(term) | np.asarray(trunc)) & ~done
        succ = np.where(end, np.asarray(info["success"]), succ)
        done |= end
        if done.all():
            break
    assert done.all()  # every episode ends by max_steps (truncation)
    return ret, succ


_STEPS = {}


def _jitted_step(env, p):
    if id(env) not in _STEPS:
        _STEPS[id(env)] = jax.jit(lambda k, s, a: jax.vmap(env.step, in_axes=(0, 0, 0, None))(k, s, a, p))
    return _STEPS[id(env)]


# (1) the swarm update ---------------------------------------------------------------------------
def test_swarm_step_and_bests_against_numpy_by_hand():
    # 3 particles in 2-D. w = 0.5, c1 = 1, c2 = 2, |v| <= 0.8, positions in [-1, 0.75].
    x = np.array([[0.0, 0.0], [0.5, -0.5], [-1.0, 0.75]], np.float32)
    v = np.array([[2.0, -0.2], [0.0, 0.4], [-0.6, 0.0]], np.float32)
    pb = np.array([[0.4, 0.0], [0.5, -0.5], [-0.2, 0.6]], np.float32)
    gb = np.array([0.5, -0.5], np.float32)
    key = jax.random.PRNGKey(3)
    r1, r2 = np.asarray(jax.random.uniform(key, (2, 3, 2)))  # the draws swarm_step makes from this key
    x2, v2 = jax.jit(pso.swarm_step)(key, x, v, pb, gb, 0.5, 1.0, 2.0, 0.8, -1.0, 0.75)
    # NumPy, eq. 6.1/6.2 by the book, one component at a time
    v_ref, x_ref = np.zeros_like(v), np.zeros_like(x)
    for i in range(3):
        for d in range(2):
            vi = 0.5 * v[i, d] + 1.0 * r1[i, d] * (pb[i, d] - x[i, d]) + 2.0 * r2[i, d] * (gb[d] - x[i, d])
            v_ref[i, d] = min(max(vi, -0.8), 0.8)
            x_ref[i, d] = min(max(x[i, d] + v_ref[i, d], -1.0), 0.75)
    np.testing.assert_allclose(np.asarray(v2), v_ref, atol=1e-6)
    np.testing.assert_allclose(np.asarray(x2), x_ref, atol=1e-6)
    # particle 1 sits on its personal and the global best: only inertia moves it, 0.5 * (0, 0.4)
    np.testing.assert_allclose(np.asarray(v2)[1], [0.0, 0.2], atol=1e-7)
    # particle 0, first weight: 0.5 * 2 + (pulls >= 0) > 0.8 is clamped to 0.8, and 0 + 0.8 clipped to 0.75
    assert float(v2[0, 0]) == pytest.approx(0.8) and float(x2[0, 0]) == pytest.approx(0.75)
    # the bests (lower is better, strict improvement), carrying an extra per-particle leaf along
    f, pb_f = np.array([1.0, 2.0, -1.0], np.float32), np.array([1.0, 3.0, 0.0], np.float32)
    aux, pb_aux = np.array([10.0, 20.0, 30.0], np.float32), np.array([1.0, 2.0, 3.0], np.float32)
    (pbx, pba), pbf, (gbx, gba), gbf = pso.update_bests((x2, aux), jnp.asarray(f), (pb, pb_aux), jnp.asarray(pb_f))
    better = f < pb_f  # [False (a tie keeps the old one), True, True]
    np.testing.assert_array_equal(np.asarray(pbx), np.where(better[:, None], np.asarray(x2), pb))
    np.testing.assert_array_equal(np.asarray(pba), [1.0, 20.0, 30.0])
    np.testing.assert_array_equal(np.asarray(pbf), [1.0, 2.0, -1.0])
    assert float(gbf) == -1.0 and float(gba) == 30.0
    np.testing.assert_array_equal(np.asarray(gbx), np.asarray(x2)[2])
    assert float(pso.inertia_weight(0, 5, 0.9, 0.4)) == 0.9 and abs(float(pso.inertia_weight(4, 5, 0.9, 0.4)) - 0.4) < 1e-7


# (2) the fitness of a particle ---------------------------------------------------------------------
def test_fitness_is_the_mean_of_independent_episodes(toy_run):
    """After the run: each personal best's stored fitness (and success) is the mean over the 4 fixed maps
    of its greedy episodes, rolled out again one particle at a time with a plain env.step loop; the
    state's params are the global best's."""
    _, rs, algo = toy_run
    pb_fit = -np.asarray(rs.pb_cost)
    for p in range(algo.config.n_particles):
        ret, succ = reference_episodes(algo, algo.unravel(rs.pb_x[p]), rs.obs, rs.env_state, rs.eval_key)
        np.testing.assert_allclose(pb_fit[p], ret.mean(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(float(rs.pb_success[p]), succ.mean(), atol=1e-7)
    best = int(np.argmax(pb_fit))
    flat, _ = ravel_pytree(rs.params)
    np.testing.assert_array_equal(np.asarray(flat), np.asarray(rs.pb_x[best]))


def test_linear_sarsa_fitness_and_success_fitness(toy_run):
    """The other controller (the 15 linear-SARSA weights) and the 'success' fitness, on the same maps."""
    _, rs, nn = toy_run
    algo = make_learner("pso_tune", dict(TOY, controller="linear_sarsa", fitness="success"))
    assert algo.dim == 15
    xs = jax.random.uniform(jax.random.PRNGKey(5), (2, 15), minval=-1.0, maxval=1.0)
    fit, out = jax.jit(algo.evaluate)(xs, rs.obs, rs.env_state, rs.eval_key)
    for p in range(2):
        ret, succ = reference_episodes(algo, xs[p], rs.obs, rs.env_state, rs.eval_key)
        np.testing.assert_allclose(float(fit[p]), succ.mean(), atol=1e-7)
        np.testing.assert_allclose(np.asarray(out["return"][p]), ret, rtol=1e-5, atol=1e-5)


# (3) the best fitness over iterations --------------------------------------------------------------
def test_best_fitness_never_decreases_and_improves(toy_run):
    run_dir, rs, algo = toy_run
    rows = files.read_metrics(run_dir / "metrics.jsonl")
    assert [r["update"] for r in rows] == list(range(1, ITERS + 1))
    per_iter = algo.config.n_particles * algo.config.n_envs * int(algo.env_params.max_steps)
    assert [r["env_steps"] for r in rows] == [u * per_iter for u in range(1, ITERS + 1)]
    assert all(r["episodes"] == 8 * 4 for r in rows)
    best = np.array([r["best_fitness"] for r in rows])
    assert np.all(np.diff(best) >= 0), best
    assert np.allclose(-np.array([r["loss"] for r in rows]), best)
    assert best[-1] > best[0] + 0.3, best  # the swarm finds better weights within a few iterations
    assert abs(best[-1] - float(-np.asarray(rs.pb_cost).min())) < 1e-6
    assert rows[0]["explore"] == pytest.approx(0.9) and rows[-1]["explore"] == pytest.approx(0.4)
    assert checkpoint.complete_steps(run_dir / "checkpoints") == [4, 8]


def test_eval_py_on_a_pso_tune_run(toy_run, tmp_path):
    run_dir, rs, algo = toy_run
    spec = importlib.util.spec_from_file_location("_jaxnav_eval_cli_pso", ROOT / "eval.py")
    ev = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ev)
    out = tmp_path / "ev"
    assert ev.main([str(run_dir), "--n-maps", "8", "--batch", "8", "--no-round-trip", "--out", str(out)]) == 0
    report = json.loads((out / "eval.json").read_text())
    r = report["heldout"]
    assert report["algo"] == "pso_tune" and report["step"] == ITERS and r["n_episodes"] == 8
    assert r["success"]["count"] + r["collision"]["count"] + r["timeout"]["count"] == 8
    assert report["env_steps"] == ITERS * 8 * 4 * int(algo.env_params.max_steps)


# (4) config errors ---------------------------------------------------------------------------------
def test_bad_config_values_name_the_field_and_the_allowed_values():
    with pytest.raises(ValueError, match=r"--controller='dqn': allowed values are 'nnql', 'linear_sarsa'"):
        pso_tune.PSOTuneConfig(controller="dqn").validate()
    with pytest.raises(ValueError, match=r"--fitness='spl': allowed values are 'return', 'success'"):
        make_learner("pso_tune", dict(TOY, fitness="spl"))
    with pytest.raises(ValueError, match=r"--n-particles=1: allowed values are integers >= 2"):
        pso_tune.PSOTuneConfig(n_particles=1).validate()
    with pytest.raises(ValueError, match=r"--max-rounds=3: allowed values are 0"):
        pso_tune.PSOTuneConfig(max_rounds=3).validate()
