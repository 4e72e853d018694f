"""Classical learners (SPEC §2): hand-computed Q-learning / SARSA / linear-SARSA updates, the
simultaneous-update rule, the discretization, and train.py → eval.py end to end for each."""
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
import jaxnav
from jaxnav.learners import linear_sarsa, tabular
from jaxnav.learners.td import qlearning_td, sarsa_td
from jaxnav.run.build import make_learner

ROOT = Path(__file__).resolve().parents[1]
EDGES = tabular.normalized_edges((1.0, 2.5), step_length=1.0, max_range=6.0)  # thesis-250: 1/6, 2.5/6


def obs_vector(d, v, seen=0.0, walls=None):
    """A 20-value observation (eq. 5.13): 9 readings / R, V/8, I, 9 wall flags."""
    walls = np.zeros(9) if walls is None else walls
    return jnp.asarray(np.concatenate([d, [v / 8.0, seen], walls]), jnp.float32)


# -- discretization ---------------------------------------------------------------------------
def test_state_count():
    assert tabular.num_states(3) == 3 ** 6 * 9 * 2 == 13122
    assert tabular.num_states(4) == 73728


def test_discretize_known_observations():
    # readings (/R, R = 6 m): ray 0 = 0.1 (0.6 m < 1 step: bin 0), ray 1 = 0.3 (1.8 m: bin 1), ray 8 = 1.0 (bin 2),
    # ray 2 = 0.5 (3 m >= 2.5 steps: bin 2), ray 7 = 0.05 (bin 0), rear rays 3-6 = 1, 0.2, 1, 1 -> min 0.2 (bin 1).
    d = np.array([0.1, 0.3, 0.5, 1.0, 0.2, 1.0, 1.0, 0.05, 1.0])
    # sectors in index order (front, front-left, front-right, left, right, rear) = bins (0, 1, 2, 2, 0, 1):
    # s = ((((0*3 + 1)*3 + 2)*3 + 2)*3 + 0)*3 + 1 = 154; V = 3, I = 1: index = (154*9 + 3)*2 + 1 = 2779.
    o1 = obs_vector(d, 3, seen=1.0, walls=np.ones(9))  # the wall flags do not enter the index
    # nothing in range: every sector in the top bin, s = 3^6 - 1 = 728; V = 0, I = 0: index = 728*18 = 13104.
    o2 = obs_vector(np.ones(9), 0)
    # the last index: all far, V = 8, I = 1 -> (728*9 + 8)*2 + 1 = 13121 = num_states - 1.
    o3 = obs_vector(np.ones(9), 8, seen=1.0)
    got = tabular.discretize(jnp.stack([o1, o2, o3]), EDGES)
    np.testing.assert_array_equal(got, [2779, 13104, 13121])


def test_discretize_env_observations_in_range():
    env, params = jaxnav.make("small")
    algo = make_learner("qlearning", tabular.qlearning_defaults(env="small", n_envs=4, num_updates=10))
    obs = jnp.stack([obs_vector(np.random.default_rng(i).random(9), i % 9, i % 2) for i in range(32)])
    s = np.asarray(algo.states(obs))
    assert s.min() >= 0 and s.max() < algo.n_states
    assert algo.edges == (0.25, 0.5, 1.0)  # small: R = 4 m, step 1 m; default edges 1, 2, 4 steps
    assert algo.n_states == tabular.num_states(4) == 4 ** 6 * 18


# -- the update rules, by hand ----------------------------------------------------------------
def test_qlearning_update_by_hand():
    # eq. 5.1, one robot. Q(s,a) = 0.2, Q(s',.) = [0.1, 0.6, -0.3] (max 0.6), r = 0.1, δ = 0.9, β = 0.5:
    # φ = 0.1 + 0.9*0.6 - 0.2 = 0.44; Q(s,a) <- 0.2 + 0.5*0.44 = 0.42.
    table = jnp.zeros((2, 3)).at[0, 1].set(0.2).at[1].set(jnp.array([0.1, 0.6, -0.3]))
    td = qlearning_td(table[0, 1], 0.1, 0.9, table[1])
    np.testing.assert_allclose(td, 0.44, atol=1e-6)
    new = tabular.apply_mean_td(table, jnp.array([0]), jnp.array([1]), td[None], jnp.array([True]), 0.5)
    np.testing.assert_allclose(new[0, 1], 0.42, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(new).ravel()[[0, 2, 3, 4, 5]], np.asarray(table).ravel()[[0, 2, 3, 4, 5]])
    # terminal collision (discount 0): φ = -1 - 0.2 = -1.2; Q <- 0.2 - 0.6 = -0.4.
    td = qlearning_td(table[0, 1], -1.0, 0.0, table[1])
    new = tabular.apply_mean_td(table, jnp.array([0]), jnp.array([1]), td[None], jnp.array([True]), 0.5)
    np.testing.assert_allclose(new[0, 1], -0.4, atol=1e-6)


def test_sarsa_update_by_hand():
    # eq. 5.2: same numbers but a' = 2 (the behaviour policy's action, Q(s',a') = -0.3, not the max 0.6):
    # φ = 0.1 + 0.9*(-0.3) - 0.2 = -0.37; Q(s,a) <- 0.2 + 0.5*(-0.37) = 0.015.
    table = jnp.zeros((2, 3)).at[0, 1].set(0.2).at[1].set(jnp.array([0.1, 0.6, -0.3]))
    td = sarsa_td(table[0, 1], 0.1, 0.9, table[1], jnp.array(2))
    np.testing.assert_allclose(td, -0.37, atol=1e-6)
    new = tabular.apply_mean_td(table, jnp.array([0]), jnp.array([1]), td[None], jnp.array([True]), 0.5)
    np.testing.assert_allclose(new[0, 1], 0.015, atol=1e-6)


def test_linear_sarsa_update_by_hand():
    # eq. 5.5/5.6 with 3 features. w = [0.5, -0.2, 0.1]; f(s,a) = [1, 0.5, 0], f(s',a') = [1, 0, 1]:
    # Q(s,a) = 0.5 - 0.1 = 0.4, Q(s',a') = 0.5 + 0.1 = 0.6; r = 0.1, δ = 0.9: φ = 0.1 + 0.54 - 0.4 = 0.24.
    # β = 0.5: w <- w + 0.5*0.24*[1, 0.5, 0] = [0.62, -0.14, 0.1].
    w = jnp.array([0.5, -0.2, 0.1])
    f_sa, f_next = jnp.array([1.0, 0.5, 0.0]), jnp.array([1.0, 0.0, 1.0])
    td = sarsa_td(f_sa @ w, 0.1, 0.9, (f_next @ w)[None], jnp.array(0))
    np.testing.assert_allclose(td, 0.24, atol=1e-6)
    w1 = linear_sarsa.linear_sarsa_update(w, f_sa[None], td[None], jnp.array([True]), 0.5)
    np.testing.assert_allclose(w1, [0.62, -0.14, 0.1], atol=1e-6)
    # two trained robots are averaged, an untrained one (safe state) is ignored:
    # second robot f = [0, 1, 0], φ = -0.4: mean of φ f = ([0.24, 0.12, 0] + [0, -0.4, 0]) / 2 = [0.12, -0.14, 0];
    # w <- w + 0.5*[0.12, -0.14, 0] = [0.56, -0.27, 0.1].
    f = jnp.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    w2 = linear_sarsa.linear_sarsa_update(w, f, jnp.array([0.24, -0.4, 9.0]), jnp.array([True, True, False]), 0.5)
    np.testing.assert_allclose(w2, [0.56, -0.27, 0.1], atol=1e-6)


def test_linear_features_by_hand():
    d = np.array([0.1, 0.3, 0.5, 1.0, 0.2, 1.0, 1.0, 0.05, 1.0])
    f = np.asarray(linear_sarsa.features(obs_vector(d, 0, seen=1.0), 1.0 / 6.0))  # [8, 15]
    assert f.shape == (8, linear_sarsa.N_FEATURES)
    np.testing.assert_array_equal(f[:, 0], 1.0)  # W_0's feature
    np.testing.assert_array_equal(f[:, 1:8], np.eye(8)[:, 1:])  # action indicators (F = reference)
    # goal in sector 0 (straight ahead): F aligns fully, L60 by cos 60° = 0.5, B by cos 180° = -1.
    np.testing.assert_allclose(f[[0, 3, 7], 8], [1.0, 0.5, -1.0], atol=1e-6)
    np.testing.assert_allclose(f[:, 9], f[:, 8])  # I = 1
    # L30 moves at +30°, between ray 0 (0°, 0.1) and ray 1 (40°, 0.3): 0.25*0.1 + 0.75*0.3 = 0.25;
    # B at 180°, halfway between ray 4 (0.2) and ray 5 (1.0): 0.6.
    np.testing.assert_allclose(f[[1, 7], 10], [0.25, 0.6], atol=1e-6)
    # the step reaches an obstacle (min of the rays within 40° of h_a < 1/6): F (rays 8, 0, 1: 0.1), L30 (0, 1: 0.1),
    # L45 and L60 (1, 2: 0.3) no, R30 (8, 0: 0.1), R45 and R60 (7, 8: 0.05), B (4, 5: 0.2) no.
    np.testing.assert_array_equal(f[:, 11], [1, 1, 0, 0, 1, 1, 1, 0])
    # within two steps (< 2/6): all but B (0.2 < 0.333 -> yes as well).
    np.testing.assert_array_equal(f[:, 12], [1, 1, 1, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(f[:, 14], 0.05)  # nearest reading


# -- the simultaneous-update rule -------------------------------------------------------------
def test_simultaneous_updates_average_the_td_errors():
    # Robots 0 and 1 hit entry (0, 1) (Q = 0.2) with φ = 0.4 and -0.2: Q <- 0.2 + 0.5*mean = 0.2 + 0.5*0.1 = 0.25.
    # Robot 2 hits (1, 0) alone with φ = 1: Q <- 0 + 0.5 = 0.5. Robot 3 also hits (0, 1) but is in a safe state.
    table = jnp.zeros((2, 3)).at[0, 1].set(0.2)
    args = (table, jnp.array([0, 0, 1, 0]), jnp.array([1, 1, 0, 1]), jnp.array([0.4, -0.2, 1.0, 5.0]),
            jnp.array([True, True, True, False]), 0.5)
    new = tabular.apply_mean_td(*args)
    expect = np.zeros((2, 3), np.float32)
    expect[0, 1], expect[1, 0] = 0.25, 0.5
    np.testing.assert_allclose(new, expect, atol=1e-7)
    # order of the robots does not matter (the same two errors, swapped)
    swapped = tabular.apply_mean_td(table, args[1], args[2], jnp.array([-0.2, 0.4, 1.0, 5.0]), args[4], 0.5)
    np.testing.assert_allclose(swapped, expect, atol=1e-7)


def test_simultaneous_updates_match_the_formula_and_are_deterministic():
    rng = np.random.default_rng(0)
    S, A, N = 7, 3, 257  # many robots per entry
    table = rng.normal(size=(S, A)).astype(np.float32)
    s, a = rng.integers(0, S, N), rng.integers(0, A, N)
    td = rng.normal(size=N).astype(np.float32)
    learn = rng.random(N) < 0.7
    fn = jax.jit(tabular.apply_mean_td)
    out = np.asarray(fn(jnp.asarray(table), s, a, td, learn, 0.3))
    expect = table.copy()
    for e in set(zip(s[learn], a[learn])):
        hit = (s == e[0]) & (a == e[1]) & learn
        expect[e] += 0.3 * td[hit].mean()  # Q[e] += β · mean of the TD errors on e
    np.testing.assert_allclose(out, expect, atol=1e-6)
    again = np.asarray(fn(jnp.asarray(table), s, a, td, learn, 0.3))
    np.testing.assert_array_equal(out, again)  # bitwise


# -- the learners' step -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_sarsa():
    cfg = tabular.sarsa_defaults(env="small", n_envs=16, num_updates=20, exploration="epsilon", epsilon=1.0)
    algo = make_learner("sarsa", cfg)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    return algo, rs


def test_sarsa_bootstraps_from_the_next_executed_action(small_sarsa):
    """With ε = 1 a' is random: SARSA's TD error must use Q(s', a') of the a' it then executes."""
    algo, rs = small_sarsa
    table = jax.random.normal(jax.random.PRNGKey(1), rs.params.shape)
    n = algo.config.n_envs
    obs2, env2, reward, term, trunc, info = jax.jit(algo.step_envs)(jax.random.PRNGKey(2), rs.env_state, rs.action)
    td, a_next = jax.jit(algo.td_errors)(table, rs.obs, rs.action, reward, term, trunc, info["final_observation"],
                                         obs2, env2, jax.random.PRNGKey(3), jnp.float32(1.0))
    s, s2 = np.asarray(algo.states(rs.obs)), np.asarray(algo.states(info["final_observation"]))
    t = np.asarray(table)
    live = ~np.asarray(term | trunc)
    assert live.any()
    idx = np.arange(n)
    expect = np.asarray(reward) + algo.config.gamma * t[s2, np.asarray(a_next)] - t[s, np.asarray(rs.action)]
    np.testing.assert_allclose(np.asarray(td)[live], expect[live], atol=1e-5)
    rule = np.asarray(jax.vmap(algo.env.safe_action)(env2))
    safe = np.asarray(algo.is_safe(env2))
    np.testing.assert_array_equal(np.asarray(a_next)[safe], rule[safe])  # a' follows the safe-state rule
    assert len(set(np.asarray(a_next)[idx[~safe]])) > 1  # ... and the random policy elsewhere


def test_safe_states_are_not_trained_on(small_sarsa):
    algo, rs = small_sarsa
    safe = np.asarray(algo.is_safe(rs.env_state))
    rs2, m = jax.jit(algo.step)(rs)
    changed = np.argwhere(np.asarray(rs2.params) != np.asarray(rs.params))
    trained = {(int(s), int(a)) for s, a, sf in zip(np.asarray(algo.states(rs.obs)), np.asarray(rs.action), safe)
               if not sf}
    assert {tuple(map(int, e)) for e in changed} <= trained
    assert set(m) == {"episodes", "successes", "collisions", "timeouts", "return_sum", "reward", "loss", "explore",
                      "safe_fraction"}


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"--bin-edges=\(2.0, 1.0\): allowed values are one or more increasing"):
        tabular.TabularConfig(bin_edges=(2.0, 1.0)).validate()
    with pytest.raises(ValueError, match="--beta=0.0: allowed values are > 0"):
        linear_sarsa.LinearSarsaConfig(beta=0.0).validate()
    with pytest.raises(ValueError, match="--exploration='softmax'"):
        tabular.TabularConfig(exploration="softmax").validate()
    assert tabular.TabularConfig(bin_edges=[1, 2]).bin_edges == (1.0, 2.0)  # JSON gives a list


# -- train.py -> eval.py ----------------------------------------------------------------------
LEARNERS = ("qlearning", "sarsa", "linear_sarsa")
SCENE = "scene:scenes/tiny.txt"  # a fixed scene: no map generator to compile in train.py's init or eval.py's maps


@pytest.mark.parametrize("algo", LEARNERS)
def test_train_py_and_eval_py(algo, tmp_path, capsys, monkeypatch):
    """A tiny train.py run of each classical learner, then eval.py on it; both through their main()
    in process (compile time dominates: no JAX start-up per run, eval's L* solver compiled once)."""
    monkeypatch.chdir(ROOT)  # as from the repository root (the scene path is relative to it)
    refresh = "10" if algo == "sarsa" else "0"  # TDLearner.refresh_maps (one more compile) once is enough
    args = ["--algo", algo, f"--{algo}.env", SCENE, f"--{algo}.n-envs", "8", f"--{algo}.num-updates", "20",
            f"--{algo}.maps-refresh-every", refresh, "--chunk", "10", "--no-progress", "--runs-dir", str(tmp_path),
            "--run-name", algo]
    assert helpers.train_module(monkeypatch).main(args) == 0, capsys.readouterr().err
    run = tmp_path / algo
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["config"]["env"] == SCENE
    assert [r["update"] for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())] == [10, 20]
    code = helpers.eval_module(monkeypatch).main([str(run), "--n-maps", "8", "--batch", "8", "--no-round-trip"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((run / "eval" / "eval.json").read_text())
    r = report["heldout"]
    assert report["algo"] == algo and r["n_episodes"] == 8
    assert r["success"]["count"] + r["collision"]["count"] + r["timeout"]["count"] == 8
    text = (run / "eval" / "report.md").read_text()
    assert text.startswith(f"# Evaluation of {algo}")


# -- tabular Q-learning reaches the value-iteration policy ------------------------------------
def test_qlearning_converges_to_the_value_iteration_policy():
    """The Q update and the simultaneous-update rule above, run on ``dp``'s grid MDP of a tiny map."""
    from jaxnav.planners import dp

    free = np.ones((5, 5), bool)
    free[1:4, 2] = False  # a wall with gaps above and below it
    free[0, 0] = False
    goal = (2, 4)
    v, _, converged = dp.value_iteration(jnp.asarray(free), jnp.array(goal))
    q_star = np.asarray(dp.q_values(v, jnp.asarray(free)))  # [8, H, W] optimal cost of each move (inf: not allowed)
    assert bool(converged)
    h, w = free.shape
    # The same MDP for Q-learning: reward = -(move length), γ = 1, the goal terminal. A move dp does not
    # allow (into a wall, off the grid, across a corner) leaves the robot in place at the move's cost,
    # so it is never optimal and the greedy policies compare on dp's allowed moves.
    nxt = np.zeros((h * w, 8), np.int32)
    for r in range(h):
        for c in range(w):
            for k, (dy, dx) in enumerate(dp.MOVES):
                rr, cc = r + dy, c + dx
                ok = 0 <= rr < h and 0 <= cc < w and free[rr, cc] and (not (dy and dx) or (free[r + dy, c] and free[r, c + dx]))
                nxt[r * w + c, k] = rr * w + cc if ok else r * w + c
    cost = np.broadcast_to(np.asarray(dp.MOVE_CELLS, np.float32), (h * w, 8))
    starts = np.array([r * w + c for r in range(h) for c in range(w) if free[r, c] and (r, c) != goal])
    goal_i = goal[0] * w + goal[1]

    def sweep(table, key):  # exploring starts: 512 random (s, a) pairs, one transition each, one batched update
        ks, ka = jax.random.split(key)
        s = jnp.asarray(starts)[jax.random.randint(ks, (512,), 0, len(starts))]
        a = jax.random.randint(ka, (512,), 0, 8)
        s2 = jnp.asarray(nxt)[s, a]
        td = qlearning_td(table[s, a], -jnp.asarray(cost)[s, a], (s2 != goal_i).astype(jnp.float32), table[s2])
        return tabular.apply_mean_td(table, s, a, td, jnp.ones((512,), bool), 0.5), None

    table, _ = jax.jit(lambda k: jax.lax.scan(sweep, jnp.zeros((h * w, 8)), jax.random.split(k, 300)))(
        jax.random.PRNGKey(0))
    q = -np.asarray(table).reshape(h, w, 8).transpose(2, 0, 1)  # learned cost of each move, [8, H, W]
    allowed = np.isfinite(q_star)
    allowed[:, goal[0], goal[1]] = False  # the goal is absorbing: nothing is learned there
    np.testing.assert_allclose(q[allowed], q_star[allowed], atol=1e-4)  # Q = Q* on every allowed move
    srt = np.sort(np.where(allowed, q_star, np.inf), axis=0)
    with np.errstate(invalid="ignore"):  # inf - inf on blocked cells
        unique = (srt[1] - srt[0] > 1e-3) & free
    unique[goal] = False
    assert unique.sum() >= 10
    np.testing.assert_array_equal(np.argmin(np.where(allowed, q, np.inf), axis=0)[unique],
                                  np.argmin(q_star, axis=0)[unique])
    np.testing.assert_array_equal(np.argmax(np.asarray(table), axis=1).reshape(h, w)[unique],
                                  np.argmin(q_star, axis=0)[unique])  # the greedy policy of the table itself
