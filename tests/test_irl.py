"""MaxEnt IRL (issue 18) on hand-made grids: the soft-VI gradient against finite differences, and a
known reward recovered well enough that its optimal policy is the expert's (NumPy references)."""
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxnav.learners import irl
from jaxnav.planners import dp

GAMMA, ITERS, HORIZON = 0.9, 120, 120


def _grid():
    free = np.ones((5, 6), bool)
    free[1:4, 2] = False  # a wall with gaps above and below
    goal = np.array([2, 5])
    # features: step cost, a "near wall" flag (the column beside the wall), goal indicator
    near = np.zeros((5, 6), bool)
    near[:, 3] = True
    at_goal = np.zeros((5, 6), bool)
    at_goal[goal[0], goal[1]] = True
    phi = np.stack([np.ones((5, 6)), near, at_goal], -1).astype(np.float32) * free[..., None]
    return free, goal, phi


def numpy_q(r, free, goal, gamma, hard=True, iters=400):
    """Reference (soft or hard) VI with explicit loops over cells and moves."""
    h, w = free.shape
    v = r.astype(np.float64).copy()
    for _ in range(iters):
        q = np.full((8, h, w), -np.inf)
        for i in range(h):
            for j in range(w):
                if not free[i, j]:
                    continue
                for k, (dy, dx) in enumerate(dp.MOVES):
                    a, b = i + dy, j + dx
                    ok = 0 <= a < h and 0 <= b < w and free[a, b]
                    if ok and dy and dx:
                        ok = free[i + dy, j] and free[i, j + dx]
                    if ok:
                        q[k, i, j] = r[i, j] + gamma * v[a, b]
        with np.errstate(divide="ignore", invalid="ignore"):
            nv = q.max(0) if hard else np.log(np.exp(q - q.max(0)).sum(0)) + q.max(0)
        nv[goal[0], goal[1]] = r[goal[0], goal[1]]
        v = np.where(free, nv, 0.0)
    return v, q


def test_soft_values_match_numpy():
    free, goal, phi = _grid()
    r = phi @ np.array([-0.5, -1.0, 3.0], np.float32)
    v, q = irl.soft_values(jnp.asarray(r), irl.allowed_moves(jnp.asarray(free)), jnp.asarray(goal), GAMMA, 300)
    v_ref, _ = numpy_q(r, free, goal, GAMMA, hard=False)
    np.testing.assert_allclose(np.asarray(v)[free], v_ref[free], atol=1e-4)


def test_gradient_matches_finite_differences():
    free, goal, phi = _grid()
    allowed = irl.allowed_moves(jnp.asarray(free))
    rho0 = free / free.sum()
    pi_e = irl.one_hot_policy(jnp.full(free.shape, 0), allowed)  # any expert: "always east" where allowed
    mu_e = irl.feature_counts(irl.occupancy(jnp.asarray(rho0, jnp.float32), pi_e, jnp.asarray(goal), GAMMA, HORIZON),
                              jnp.asarray(phi))
    args = (jnp.asarray(phi), allowed, jnp.asarray(goal), jnp.asarray(rho0, jnp.float32), mu_e)
    w = jnp.array([-0.3, 0.4, 1.0], jnp.float32)
    g = np.asarray(irl.gradient(w, *args, GAMMA, ITERS, HORIZON))
    f = jax.jit(lambda w: irl.objective(w, *args, GAMMA, ITERS))
    eps = 1e-2
    fd = np.array([(float(f(w.at[i].add(eps))) - float(f(w.at[i].add(-eps)))) / (2 * eps) for i in range(3)])
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=2e-3)


def test_known_reward_is_recovered_to_the_experts_policy():
    """Expert = the optimal policy of a known reward (NumPy VI); after MaxEnt IRL from every free
    cell, the optimal policy of the learned reward takes the expert's move wherever that is unique."""
    free, goal, phi = _grid()
    w_true = np.array([-1.0, -2.0, 5.0], np.float32)
    _, q_true = numpy_q(phi @ w_true, free, goal, GAMMA)
    expert = np.argmax(q_true, 0)
    srt = np.sort(q_true, 0)
    with np.errstate(invalid="ignore"):  # -inf - -inf on cells with fewer than 2 moves
        unique = free & (srt[-1] - srt[-2] > 1e-3)
    unique[goal[0], goal[1]] = False
    assert unique.sum() >= 15
    allowed = irl.allowed_moves(jnp.asarray(free))
    moves = jnp.where(jnp.asarray(free), jnp.asarray(expert), -1).at[goal[0], goal[1]].set(-1)
    rho0 = jnp.asarray(free / free.sum(), jnp.float32)
    occ = irl.occupancy(rho0, irl.one_hot_policy(moves, allowed), jnp.asarray(goal), GAMMA, HORIZON)
    mu_e = irl.feature_counts(occ, jnp.asarray(phi))
    args = (jnp.asarray(phi), allowed, jnp.asarray(goal), rho0, mu_e)
    tx = optax.adam(0.1)

    def body(c, _):
        w, s = c
        u, s = tx.update(-irl.gradient(w, *args, GAMMA, ITERS, HORIZON), s, w)
        return (optax.apply_updates(w, u), s), None

    w0 = jnp.zeros(3, jnp.float32)
    (w, _), _ = jax.jit(lambda w0: jax.lax.scan(body, (w0, tx.init(w0)), None, length=300))(w0)
    _, q = numpy_q(phi @ np.asarray(w), free, goal, GAMMA)
    np.testing.assert_array_equal(np.argmax(q, 0)[unique], expert[unique])


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match=r"--irl-gamma=1.0: allowed values are \(0, 1\)"):
        irl.IRLConfig(irl_gamma=1.0).validate()
    with pytest.raises(ValueError, match="--starts='x': allowed values are 'start', 'all'"):
        irl.IRLConfig(starts="x").validate()


def test_gradient_with_a_move_feature_matches_finite_differences():
    """r_w(s, a) = w_s.phi(s) + w_l * len(a): the move weight's gradient (expert minus soft-policy
    discounted move counts, none at the goal) against central differences of L(w), and the soft
    values against the NumPy reference with the move reward folded in."""
    free, goal, phi = _grid()
    allowed = irl.allowed_moves(jnp.asarray(free))
    rho0 = jnp.asarray(free / free.sum(), jnp.float32)
    psi = irl.MOVE_FEATURES
    pi_e = irl.one_hot_policy(jnp.full(free.shape, 1), allowed)  # any expert: "always north-east" where allowed
    occ = irl.occupancy(rho0, pi_e, jnp.asarray(goal), GAMMA, HORIZON)
    mu_e = irl.feature_counts(occ, jnp.asarray(phi), psi, pi_e, jnp.asarray(goal))
    assert mu_e.shape == (4,)
    args = (jnp.asarray(phi), allowed, jnp.asarray(goal), rho0, mu_e)
    w = jnp.array([-0.3, 0.4, 1.0, -0.5], jnp.float32)
    g = np.asarray(irl.gradient(w, *args, GAMMA, ITERS, HORIZON, psi))
    f = jax.jit(lambda w: irl.objective(w, *args, GAMMA, ITERS, psi))
    eps = 1e-2
    fd = np.array([(float(f(w.at[i].add(eps))) - float(f(w.at[i].add(-eps)))) / (2 * eps) for i in range(4)])
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=2e-3)
    # hard VI with the move reward: Q(s, a) = r(s) - 0.5 len(a) + gamma V(s'), by the NumPy loops
    r = np.asarray(phi) @ np.array([-0.3, 0.4, 1.0], np.float32)
    v, q = irl.soft_values(jnp.asarray(r), allowed, jnp.asarray(goal), GAMMA, 300, hard=True,
                           r_move=-0.5 * jnp.asarray(dp.MOVE_CELLS, jnp.float32))
    h, wd = free.shape
    v_ref = r.astype(np.float64).copy()
    for _ in range(300):
        nv = v_ref.copy()
        for i in range(h):
            for j in range(wd):
                if not free[i, j] or (i, j) == tuple(goal):
                    continue
                best = -np.inf
                for k, (dy, dx) in enumerate(dp.MOVES):
                    a, b = i + dy, j + dx
                    ok = 0 <= a < h and 0 <= b < wd and free[a, b] and (not (dy and dx) or (free[i + dy, j] and free[i, j + dx]))
                    if ok:
                        best = max(best, r[i, j] - 0.5 * dp.MOVE_CELLS[k] + GAMMA * v_ref[a, b])
                nv[i, j] = best if np.isfinite(best) else r[i, j]
        v_ref = nv
    np.testing.assert_allclose(np.asarray(v)[free], v_ref[free], atol=1e-4)


def test_irl_reward_env_pays_the_learned_reward(tmp_path):
    """``IRLRewardEnv``: a step's reward is the env's sparse reward + scale x (w.phi(cell after the step)
    + w_l x cells moved), phi from ``map_features`` of the state's map; bad ``irl_reward`` values name
    the field."""
    import json

    import jaxnav
    from jaxnav.run.build import irl_weights, make_learner

    env, params = jaxnav.make("small", reward="sparse", progress_weight=0.0)
    w = jnp.array([-1.0, 0.5, 0.25, 2.0, 3.0, -0.5], jnp.float32)
    wenv = irl.IRLRewardEnv(env, params, w)
    assert abs(wenv.scale - 0.01 / 1.5) < 1e-9
    obs, st = jax.jit(wenv.reset)(jax.random.PRNGKey(0))
    phi, *_ = irl.map_features(st.env.map, params)
    np.testing.assert_array_equal(np.asarray(st.phi), np.asarray(phi))
    _, es, r_env, *_ = jax.jit(env.step)(jax.random.PRNGKey(1), st.env, jnp.int32(0), params)
    _, st2, r, _, _, info = jax.jit(wenv.step)(jax.random.PRNGKey(1), st, jnp.int32(0))
    p0, p1 = np.asarray(st.env.pos), np.asarray(info["final_pos"])
    c = np.floor(p1[::-1] / params.resolution).astype(int)
    want = float(np.asarray(phi)[c[0], c[1]] @ np.asarray(w[:5]) - 0.5 * np.linalg.norm(p1 - p0) / params.resolution)
    assert abs(float(info["irl_reward"]) - want) < 1e-5
    assert abs(float(r) - (float(r_env) + wenv.scale * want)) < 1e-6
    with pytest.raises(ValueError, match="the IRL weights have shape"):
        irl.IRLRewardEnv(env, params, w[:5])
    with pytest.raises(ValueError, match="irl_reward='.*': no run folder there"):
        irl_weights(tmp_path / "none")
    (tmp_path / "config.json").write_text(json.dumps({"algo": "nnql", "config": {}}))
    with pytest.raises(ValueError, match="a 'nnql' run; allowed values are folders of `train.py --algo maxent_irl` runs"):
        make_learner("nnql", dict(env="small", irl_reward=str(tmp_path)))


def test_nnql_trains_on_a_maxent_irl_run(tmp_path, capsys, monkeypatch):
    """The README's path end to end at toy size: train.py --algo maxent_irl, then NNQL with
    --nnql.irl-reward on that run (the weights read from its checkpoint). Both through train.py's
    main() in process (no JAX start-up per run) on a fixed scene (no map generator to compile)."""
    import json

    import helpers

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # as from the repository root (the scene path is relative to it)
    scene = "scene:scenes/tiny.txt"
    train = helpers.train_module(monkeypatch).main
    run = lambda *a: train([*a, "--runs-dir", str(tmp_path), "--no-progress"])
    code = run("--algo", "maxent_irl", "--maxent_irl.env", scene, "--maxent_irl.n-envs", "2",
               "--maxent_irl.num-updates", "3", "--maxent_irl.soft-iters", "20", "--maxent_irl.horizon", "20",
               "--run-name", "irl")
    assert code == 0, capsys.readouterr().err
    code = run("--preset", "reactive", "--nnql.env", scene, "--nnql.n-envs", "4", "--nnql.num-updates", "10",
               "--nnql.irl-reward", str(tmp_path / "irl"), "--run-name", "on_irl")
    assert code == 0, capsys.readouterr().err
    cfg = json.loads((tmp_path / "on_irl" / "config.json").read_text())["config"]
    assert cfg["irl_reward"] == str(tmp_path / "irl")
