"""Issue 19 item 5's thesis options: eq. 5.8's two hidden layers (``--nnql.hidden 8,8``), B as an
instinct (``--nnql.b-instinct``, thesis L1027), and the stochastic policy evaluation (eq. 4.7) and
advantage (eq. 4.9) of ``planners.dp``. Toy sizes; no env is reset or stepped (the NNQL acting is
tested on hand-built observations and Q-values), and each jitted DP function compiles once.
"""
from __future__ import annotations

import functools
import importlib.util
import json
import math
import sys
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.learners import nnql
from jaxnav.learners.nnql import FIVE_ACTIONS, NNQLConfig, QNetwork
from jaxnav.planners import dp
from jaxnav.run.build import config_of, make_learner
from jaxnav.types import ACTION_B, FORWARD_ACTIONS, NUM_RAYS

ROOT = Path(__file__).resolve().parents[1]

# -- eq. 5.8: two hidden layers ---------------------------------------------------------------


class _OneHiddenLayer(nn.Module):
    """The Q-network as it was before ``hidden`` took a tuple (one hidden layer)."""

    hidden: int = 8

    @nn.compact
    def __call__(self, x):  # the old QNetwork.__call__, line for line
        x = nn.sigmoid(nn.Dense(self.hidden)(x))
        x = nn.Dense(8)(x)
        return nn.sigmoid(x)


def _sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def test_two_hidden_layers_shapes_and_forward_pass():
    net = QNetwork((8, 8))
    x = jax.random.normal(jax.random.PRNGKey(1), (3, 20))
    params = net.init(jax.random.PRNGKey(0), x)
    p = params["params"]
    assert sorted(p) == ["Dense_0", "Dense_1", "Dense_2"]
    assert [p[f"Dense_{i}"]["kernel"].shape for i in range(3)] == [(20, 8), (8, 8), (8, 8)]  # 20 -> 8 -> 8 -> 8
    a = np.asarray(x, np.float64)
    for i in range(3):  # eq. 5.8: a^(l+1) = f(w^(l) a^(l) + b^(l)), sigmoid throughout
        a = _sigmoid(a @ np.asarray(p[f"Dense_{i}"]["kernel"]) + np.asarray(p[f"Dense_{i}"]["bias"]))
    np.testing.assert_allclose(np.asarray(net.apply(params, x)), a, rtol=1e-5, atol=1e-6)


def test_int_hidden_gives_the_same_params_as_before():
    x = jnp.zeros((1, 20))
    old = _OneHiddenLayer(64).init(jax.random.PRNGKey(0), x)
    for hidden in (64, (64,)):
        new = QNetwork(hidden).init(jax.random.PRNGKey(0), x)
        assert jax.tree.structure(new) == jax.tree.structure(old)
        jax.tree.map(np.testing.assert_array_equal, new, old)


def test_hidden_config_loads_ints_and_lists_and_refuses_bad_values():
    # config.json: old runs store an int, new ones a list for a tuple (json has no tuples)
    assert config_of("nnql", {"hidden": 64}).hidden == 64
    cfg = config_of("nnql", json.loads(json.dumps({"hidden": [8, 8]})))
    assert cfg.hidden == (8, 8) and hash(cfg)
    algo = make_learner("nnql", NNQLConfig(env="small", n_envs=2, hidden=[8, 8]))
    shapes = jax.tree.map(lambda a: a.shape, algo.init_params(jax.random.PRNGKey(0), 20))["params"]
    assert [shapes[f"Dense_{i}"]["kernel"] for i in range(3)] == [(20, 8), (8, 8), (8, 8)]
    for bad in (0, -3, (), (8, 0), (8, -1), True, (8.0,)):
        with pytest.raises(ValueError, match=r"--hidden=.*allowed values are an integer >= 1 or a non-empty tuple"):
            NNQLConfig(hidden=bad).validate()


def test_cli_hidden_forms():
    spec = importlib.util.spec_from_file_location("train_script_options", ROOT / "train.py")
    train = importlib.util.module_from_spec(spec)
    sys.modules["train_script_options"] = train
    try:
        spec.loader.exec_module(train)
        import tyro

        parse = lambda *a: tyro.cli(train._args_class(), args=list(a), registry=train._registry()).nnql
        assert parse().hidden == NNQLConfig(**nnql.GENERALIST).hidden == 64
        assert parse("--nnql.hidden", "8").hidden == 8
        assert parse("--nnql.hidden", "8,8").hidden == (8, 8)
        assert parse("--nnql.hidden", "8", "8").hidden == (8, 8)
        assert parse("--nnql.b-instinct").b_instinct is True
        assert train.main(["--nnql.hidden", "8,0", "--runs-dir", "/nonexistent-jaxnav"]) == 2  # refused by validate
    finally:
        sys.modules.pop("train_script_options", None)


# -- B as an instinct (thesis L1027) ----------------------------------------------------------


R = 4.0  # sensor range of the 'small' profile


def _obs(d):
    """An observation with readings ``d`` [N, 9] (m, from the rim; R: nothing hit)."""
    d = np.asarray(d, np.float32)
    return jnp.asarray(np.concatenate([d / R, np.zeros((d.shape[0], 11), np.float32)], axis=1))


@functools.lru_cache(maxsize=None)
def _algo(action_set="all8"):
    return make_learner("nnql", NNQLConfig(env="small", n_envs=4, b_instinct=True, action_set=action_set))


def test_step_safe_from_the_rays():
    algo = _algo()
    assert algo.env_params.max_range == R
    open_, boxed, wall_ahead = [R] * 9, [0.02] * 9, [0.3, 0.3, R, R, R, R, R, R, 0.3]
    safe = np.asarray(algo.step_safe(_obs([open_, boxed, wall_ahead])))
    assert safe.shape == (3, 8)
    assert safe[0].all() and not safe[1].any()
    assert not safe[2, 0] and safe[2, ACTION_B]  # F runs into the wall ahead, B backs away from it


def test_b_instinct_never_picks_b_when_a_forward_step_is_safe():
    q = jnp.array([[0.1, 0.2, 0.3, 0.2, 0.1, 0.1, 0.1, 0.9],  # B has the largest Q: ignored
                   [0.1, 0.2, 0.3, 0.2, 0.1, 0.1, 0.1, 0.9],
                   [0.5, 0.2, 0.3, 0.2, 0.1, 0.1, 0.1, 0.9]])
    mask = np.ones((3, 8), bool)
    mask[1, :FORWARD_ACTIONS] = False  # no forward step safe (B itself neither): B
    mask[2, :FORWARD_ACTIONS] = False
    mask[2, 6] = True  # only R60 is safe: the greedy F stands (the choice is not masked), no B
    algo = _algo()
    a = np.asarray(algo.instinct_action(q, jnp.asarray(mask)))
    np.testing.assert_array_equal(a, [2, ACTION_B, 0])
    # exploring (Boltzmann at T = 1, near uniform): only forward actions where one is safe, B where none is
    qq, mm = jnp.tile(q[:1], (256, 1)), jnp.asarray(np.repeat(mask[:2], 128, axis=0))
    a = np.asarray(algo.instinct_action(qq, mm, jax.random.PRNGKey(0), jnp.float32(1.0)))
    assert set(a[:128].tolist()) == set(range(FORWARD_ACTIONS)) and (a[128:] == ACTION_B).all()
    # through act (the safe-state rule mocked out as "no safe state"), with the rays' own safety
    algo.safe_rule = lambda env_state, action, obs: action
    try:
        params = algo.init_params(jax.random.PRNGKey(0), 20)
        obs = _obs([[R] * 9, [0.02] * 9])
        q_net = algo.q_values(params, obs)
        a = np.asarray(algo.act(params, obs, None))
        assert a[0] == int(jnp.argmax(q_net[0, :FORWARD_ACTIONS])) and a[1] == ACTION_B
        a = np.asarray(algo.act(params, jnp.tile(obs[:1], (64, 1)), None, jax.random.PRNGKey(1), jnp.float32(0.5)))
        assert ACTION_B not in a.tolist()
    finally:
        del algo.safe_rule


def test_b_instinct_steps_are_not_trained_on():
    """Every robot senses itself boxed in (hand-set readings; the safe-state rule off, so the policy
    acts everywhere): the instinct backs up, and those B steps do not enter the replay store."""
    algo = make_learner("nnql", NNQLConfig(env="small", n_envs=4, b_instinct=True, safe_rule=False,
                                           replay_capacity=64, learning_starts=64, batch_size=8))
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    rs = rs.replace(obs=rs.obs.at[:, :NUM_RAYS].set(0.02 / R))
    acts = np.asarray(algo.instinct_action(algo.q_values(rs.params, rs.obs), algo.step_safe(rs.obs)))
    assert (acts == ACTION_B).all()
    rs2, _ = jax.jit(algo.step)(rs)
    assert int(rs2.buffer.count) == 0  # without the rule 4 (every robot's step) would be stored


def test_b_instinct_with_the_five_outputs():
    algo = _algo("five")
    q = jnp.array([[0.1, 0.2, 0.9, 0.3, 0.1]] * 2)  # net index 2 = L60
    mask = np.zeros((2, 8), bool)
    mask[0, 3] = True  # L60 safe
    mask[1, 2] = True  # only L45, not one of the five: no safe choice -> B
    np.testing.assert_array_equal(np.asarray(algo.instinct_action(q, jnp.asarray(mask))), [FIVE_ACTIONS[2], ACTION_B])


# -- eq. 4.7 / 4.9: stochastic policy evaluation and advantage --------------------------------

FREE = np.array([[1, 1, 1, 1],
                 [1, 0, 1, 1],
                 [1, 1, 1, 0]], bool)
GOAL = (0, 3)
CFG = dp.DPConfig(slip=0.2, gamma=0.9, max_iters=4096)


def _mdp_numpy(free, goal, slip):
    """T [8, n, n] and expected cost c [8, n] of the grid MDP (module docstring of dp), written
    from its definition; states are the free cells in row order; the goal absorbs at cost 0."""
    cells = [tuple(c) for c in np.argwhere(free)]
    idx = {c: i for i, c in enumerate(cells)}
    h, w = free.shape
    ok = lambda r, c: 0 <= r < h and 0 <= c < w and free[r, c]

    def allowed(cell, k):
        dy, dx = dp.MOVES[k]
        r, c = cell
        return ok(r + dy, c + dx) and (not (dy and dx) or (ok(r + dy, c) and ok(r, c + dx)))

    n = len(cells)
    T, C, A = np.zeros((8, n, n)), np.zeros((8, n)), np.zeros((8, n), bool)
    for s, cell in enumerate(cells):
        if cell == goal:
            continue
        for k in range(8):
            A[k, s] = allowed(cell, k)
            for m, p in ((k, 1 - slip), ((k + 1) % 8, slip / 2), ((k - 1) % 8, slip / 2)):
                dy, dx = dp.MOVES[m]
                go = allowed(cell, m)
                nxt = (cell[0] + dy, cell[1] + dx) if go else cell
                T[k, s, idx[nxt]] += p
                C[k, s] += p * dp.MOVE_CELLS[m if go else k]  # a bump costs the chosen move's length
    return cells, T, C, A


def _stochastic_pi(free, seed=0):
    """A random π(a|s) on the allowed moves of each cell, [8, H, W]."""
    allowed = np.asarray(dp.allowed_moves(free))
    w = np.random.default_rng(seed).uniform(0.1, 1.0, allowed.shape) * allowed
    return (w / np.maximum(w.sum(0, keepdims=True), 1e-12)).astype(np.float32)


@functools.lru_cache(maxsize=None)
def _pe(cfg):
    return jax.jit(functools.partial(dp.policy_evaluation, cfg=cfg))


def test_policy_evaluation_matches_a_linear_solve():
    cells, T, C, A = _mdp_numpy(FREE, GOAL, CFG.slip)
    pi = _stochastic_pi(FREE)
    v, sweeps, conv = _pe(CFG)(jnp.asarray(pi), jnp.asarray(FREE), jnp.asarray(GOAL))
    assert bool(conv) and int(sweeps) < CFG.max_iters
    p = np.stack([pi[:, r, c] for r, c in cells], axis=1)  # [8, n]
    P = np.einsum("ks,kst->st", p, T)  # P_π
    r = np.einsum("ks,ks->s", p, C)  # r_π (a cost)
    g = cells.index(GOAL)
    P[g], r[g] = 0.0, 0.0
    ref = np.linalg.solve(np.eye(len(cells)) - CFG.gamma * P, r)  # V = (I − γ P_π)^-1 r_π
    v = np.asarray(v)
    np.testing.assert_allclose([v[c] for c in cells], ref, rtol=1e-5, atol=1e-5)
    assert np.isinf(v[~FREE]).all() and v[GOAL] == 0.0

    # eq. 4.9: A = Q − V, with Q = c + γ T V (NumPy), and sum_a π(a|s) A(s, a) = 0
    adv = np.asarray(jax.jit(functools.partial(dp.advantage, cfg=CFG))(v, FREE, jnp.asarray(GOAL)))
    q_ref = C + CFG.gamma * np.einsum("kst,t->ks", T, ref)
    for s, (rr, cc) in enumerate(cells):
        if (rr, cc) == GOAL:
            assert (adv[:, rr, cc] == 0).all()
            continue
        k = A[:, s]
        np.testing.assert_allclose(adv[k, rr, cc], q_ref[k, s] - ref[s], rtol=1e-4, atol=1e-4)
        assert np.isinf(adv[~k, rr, cc]).all()
        assert abs(np.sum(pi[k, rr, cc] * adv[k, rr, cc])) < 1e-4


def test_deterministic_policy_equals_policy_iterations_evaluation():
    v_pi, pol, _, _, conv = jax.jit(functools.partial(dp.policy_iteration, cfg=CFG))(FREE, jnp.asarray(GOAL))
    assert bool(conv)
    pol = np.asarray(pol)
    onehot = (np.arange(8)[:, None, None] == pol[None]).astype(np.float32)  # -1 (goal, blocked): all zero
    v, _, conv = _pe(CFG)(jnp.asarray(onehot), jnp.asarray(FREE), jnp.asarray(GOAL))
    assert bool(conv)
    np.testing.assert_allclose(np.asarray(v), np.asarray(v_pi), rtol=1e-6)
    # the optimal policy's advantages: >= 0, and 0 at its own moves
    adv = np.asarray(dp.advantage(v_pi, FREE, GOAL, CFG))
    assert (adv >= -1e-5).all()
    active = pol >= 0
    np.testing.assert_allclose(np.take_along_axis(adv, np.maximum(pol, 0)[None], 0)[0][active], 0.0, atol=1e-5)


# -- the omni drive (Robotino's holonomic base) -----------------------------------------------


def test_omni_drive_moves_in_the_body_frame_and_keeps_the_heading():
    """Hand-worked: from (5, 5) at heading 0.3 rad, each action moves one step along heading + its
    angle (B: backwards) under both drives; 'diff' turns to that direction, 'omni' keeps 0.3."""
    import jaxnav
    from jaxnav import world
    from jaxnav.types import ACTION_STEP_SIGN, ACTION_TURNS_DEG

    _, diff = jaxnav.make("small")
    _, omni = jaxnav.make("small", drive="omni")
    move = jax.jit(jax.vmap(world.motion, in_axes=(None, None, None, 0, None)), static_argnums=4)
    pos0, th0, s = np.array([5.0, 5.0]), 0.3, diff.step_length
    for params, turns in ((diff, True), (omni, False)):
        pos, th, turn, moved = move(jax.random.key(0), jnp.asarray(pos0), jnp.float32(th0), jnp.arange(8), params)
        for a in range(8):
            d = th0 + math.radians(ACTION_TURNS_DEG[a])
            want = pos0 + ACTION_STEP_SIGN[a] * s * np.array([math.cos(d), math.sin(d)])
            np.testing.assert_allclose(np.asarray(pos[a]), want, atol=1e-5)
            want_th = math.atan2(math.sin(d), math.cos(d)) if turns else th0
            assert abs(float(th[a]) - want_th) < 1e-5, (a, turns)
            assert abs(float(turn[a]) - (abs(math.radians(ACTION_TURNS_DEG[a])) if turns else 0.0)) < 1e-6
            assert abs(float(moved[a]) - s) < 1e-6
    with pytest.raises(ValueError, match="drive='wheels': allowed values are 'diff', 'omni'"):
        jaxnav.make("small", drive="wheels")
    with pytest.raises(ValueError, match="drive"):
        NNQLConfig(drive="wheels").validate()
    assert make_learner("nnql", dict(nnql.GENERALIST, env="small", obs="reactive", drive="omni")).env_params.drive == "omni"
