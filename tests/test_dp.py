"""Value iteration, policy iteration and the VI planner (``jaxnav.planners.dp``; thesis Alg. 4.1/4.2).

Hand-computed Bellman backups (with and without slip, with corner cutting forbidden); VI against
the Bellman–Ford ``bfs_distance`` (bit for bit) and ``fast_distance`` on random grids, vmapped;
VI and PI agree (values and greedy policy) on hand grids and the tiny scene, with and without
slip; the iteration cap and the convergence flag; unreachable cells; vmap equals a loop; the
planner drives the robot to the goal in the env. Shapes are few and fixed so each jitted
function compiles once.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import evaluation
from jaxnav import grid
from jaxnav.planners import dp
from jaxnav.planners.vi_planner import VIPlanner
from jaxnav.generators import scene_file
from jaxnav.grid import bfs_distance, fast_distance

SQ2 = math.sqrt(2.0)
INF = np.inf
SLIP = dp.DPConfig(slip=0.2, tol=1e-6)


@functools.lru_cache(maxsize=None)
def _vi(cfg: dp.DPConfig, batched: bool = False):
    f = functools.partial(dp.value_iteration, cfg=cfg)
    return jax.jit(jax.vmap(f) if batched else f)


@functools.lru_cache(maxsize=None)
def _pi(cfg: dp.DPConfig):
    return jax.jit(functools.partial(dp.policy_iteration, cfg=cfg))


def vi(free, goal, cfg=dp.DPConfig()):
    v, it, conv = _vi(cfg)(jnp.asarray(free, bool), jnp.asarray(goal, jnp.int32))
    return np.asarray(v), int(it), bool(conv)


def pi(free, goal, cfg=dp.DPConfig()):
    v, pol, rounds, sweeps, conv = _pi(cfg)(jnp.asarray(free, bool), jnp.asarray(goal, jnp.int32))
    return np.asarray(v), np.asarray(pol), int(rounds), int(sweeps), bool(conv)


def tiny_free():
    """The tiny scene's own free cells (no inflation: with the robot radius grown to a whole cell
    its 2 m gap closes), 10 x 12; returns (free, goal cell, start cell)."""
    sc = scene_file.load_scene("scenes/tiny.txt")
    cell = lambda p: tuple(int(c) for c in np.floor(np.asarray(p)[::-1] / sc.resolution))
    return np.asarray(sc.grid) == 0, cell(sc.goal), cell(sc.start)


def hand_grids():
    """Hand grids at the tiny scene's shape (10 x 12, so every jitted function compiles once per
    config): a wall with a gap at the top row, a U-shaped pocket holding the goal, and a corner
    fenced off (unreachable)."""
    a = np.ones((10, 12), bool)
    a[0:9, 3] = False                           # wall in column 3, gap at the top row (9)
    b = np.ones((10, 12), bool)
    b[1, 1:6] = False
    b[1:7, 1] = False
    b[1:7, 5] = False                           # U open upwards, goal inside it
    c = np.ones((10, 12), bool)
    c[3, 0:3] = False
    c[3:10, 3] = False                          # rows 4-9, cols 0-2 are cut off
    return [(a, (0, 0)), (b, (2, 3)), (c, (0, 11))]


# ---------------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("field,value", [("tol", -1.0), ("max_iters", 0), ("sweeps_per_check", 0),
                                         ("slip", 1.0), ("slip", -0.1), ("gamma", 0.0), ("gamma", 1.5),
                                         ("eval_iters", 0), ("max_policy_iters", 2.5)])
def test_config_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(dp.DPConfig(), **{field: value}).validate()
    with pytest.raises(ValueError, match=field):
        dp.value_iteration(np.ones((3, 3), bool), (0, 0), dataclasses.replace(dp.DPConfig(), **{field: value}))


def test_moves_table():
    assert dp.MOVES == ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))
    assert dp.MOVE_CELLS == (1.0, SQ2, 1.0, SQ2, 1.0, SQ2, 1.0, SQ2)


# ---------------------------------------------------------------------------------------------
# One Bellman backup, by hand (eq. 4.29)
# ---------------------------------------------------------------------------------------------
V_HAND = np.array([[0, 5, 5],
                   [5, 5, 5],
                   [5, 5, 5]], np.float32)  # row 0 = y 0; goal (0, 0)


def test_bellman_backup_by_hand():
    free = np.ones((3, 3), bool)
    got = np.asarray(dp.bellman_backup(V_HAND, free, (0, 0)))
    # (0,1), (1,0): one straight step onto the goal; (1,1): the diagonal onto it; the rest one
    # step (1 or sqrt 2) onto a cell worth 5, the cheapest being 1 + 5.
    expect = np.array([[0, 1, 6],
                       [1, SQ2, 6],
                       [6, 6, 6]], np.float32)
    np.testing.assert_allclose(got, expect, rtol=0, atol=1e-6)


def test_bellman_backup_no_corner_cutting():
    free = np.ones((3, 3), bool)
    free[0, 1] = False
    got = np.asarray(dp.bellman_backup(V_HAND, free, (0, 0)))
    # (1,1) may not cut the corner of (0,1) onto the goal: its best is a straight step onto (1,0)
    # (worth 5); (0,2) may neither step onto (0,1) nor cut it diagonally.
    expect = np.array([[0, INF, 6],
                       [1, 6, 6],
                       [6, 6, 6]], np.float32)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(expect))
    np.testing.assert_allclose(got[np.isfinite(got)], expect[np.isfinite(expect)], rtol=0, atol=1e-6)


def test_bellman_backup_with_slip_by_hand():
    free = np.ones((3, 3), bool)
    cfg = dp.DPConfig(slip=0.2)
    q = np.asarray(dp.q_values(V_HAND, free, cfg))[:, 1, 0]     # cell (row 1, col 0)
    # Moves (dy, dx): E (0,1) NE (1,1) N (1,0) NW (1,-1) W (0,-1) SW (-1,-1) S (-1,0) SE (-1,1).
    # From (1,0) NW, W and SW leave the grid: not allowed. A slipped move that is not allowed
    # stays put (V = 5) and costs the chosen move's length.
    s_ = 1 + 0                 # S onto the goal
    se = SQ2 + 5               # SE onto (0,1): side cells (0,0), (1,1) free
    e_ = 1 + 5
    ne = SQ2 + 5
    n_ = 1 + 5
    expect = {
        0: 0.8 * e_ + 0.1 * (ne + se),               # E, slips to NE / SE
        1: 0.8 * ne + 0.1 * (n_ + e_),               # NE, slips to N / E
        2: 0.8 * n_ + 0.1 * ((1 + 5) + ne),          # N, slips to NW (stay, cost 1) / NE
        6: 0.8 * s_ + 0.1 * (se + (1 + 5)),          # S, slips to SE / SW (stay, cost 1)
        7: 0.8 * se + 0.1 * (s_ + e_),               # SE, slips to S / E
    }
    for k in (3, 4, 5):
        assert np.isinf(q[k]), k
    for k, val in expect.items():
        np.testing.assert_allclose(q[k], val, rtol=0, atol=1e-5, err_msg=dp.MOVE_NAMES[k])
    got = np.asarray(dp.bellman_backup(V_HAND, free, (0, 0), cfg))
    np.testing.assert_allclose(got[1, 0], expect[6], rtol=0, atol=1e-5)
    assert got[0, 0] == 0
    pol = np.asarray(dp.greedy_policy(got, free, (0, 0), cfg))
    assert pol[0, 0] == -1


# ---------------------------------------------------------------------------------------------
# Value iteration = breadth-first / Bellman–Ford shortest paths
# ---------------------------------------------------------------------------------------------
def test_vi_equals_bfs_on_random_grids_vmapped():
    rng = np.random.default_rng(0)
    n, h, w = 16, 24, 24
    free = np.stack([rng.random((h, w)) >= p for p in rng.uniform(0.0, 0.4, n)])
    goal = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], 1).astype(np.int32)
    free[np.arange(n), goal[:, 0], goal[:, 1]] = True
    v, it, conv = _vi(dp.DPConfig(), True)(jnp.asarray(free), jnp.asarray(goal))
    ref = jax.jit(jax.vmap(lambda f, g: bfs_distance(f, g, h * w)))(jnp.asarray(free), jnp.asarray(goal))
    np.testing.assert_array_equal(np.asarray(v), np.asarray(ref))          # bit for bit, inf included
    assert bool(conv.all()) and int(it.max()) <= dp.DPConfig().max_iters
    fd = np.asarray(jax.jit(jax.vmap(fast_distance))(jnp.asarray(free), jnp.asarray(goal)))
    np.testing.assert_array_equal(np.isinf(fd), np.isinf(np.asarray(v)))
    fin = np.isfinite(fd)
    np.testing.assert_allclose(np.asarray(v)[fin], fd[fin], rtol=0, atol=1e-3)
    # vmap over maps equals a loop over them (the unbatched path lays maps out differently)
    for i in (0, 7, 15):
        vi_i, it_i, conv_i = vi(free[i], goal[i])
        np.testing.assert_array_equal(vi_i, np.asarray(v[i]))
        assert it_i == int(it[i]) and conv_i == bool(conv[i])


def test_vi_hand_grids():
    a, ga = hand_grids()[0]
    v, it, conv = vi(a, ga)
    assert conv
    np.testing.assert_array_equal(v, np.asarray(bfs_distance(jnp.asarray(a), jnp.asarray(ga), a.size)))
    # By hand, (0,4) (right of the wall's foot) to the goal (0,0): up to (9,4) (9 straight), over
    # the gap to (9,2) (2 straight: the diagonals past (9,3) would cut the wall's top corner
    # (8,3)), then (9,2) -> (0,0): 2 diagonals + 7 straight.
    np.testing.assert_allclose(v[0, 4], 9 + 2 + 2 * SQ2 + 7, atol=1e-5)
    np.testing.assert_allclose(v[0, 2], 2, atol=1e-6)
    c, gc = hand_grids()[2]
    v, _, conv = vi(c, gc)
    assert conv and np.isinf(v[4:, 0:3]).all() and np.isinf(v[~c]).all()
    assert np.isfinite(v[:3]).all() and np.isfinite(v[:, 4:]).all()


def test_unreachable_and_blocked_goal():
    free = np.ones((10, 12), bool)
    free[:, 3] = False
    v, _, conv = vi(free, (2, 1))
    assert conv and np.isinf(v[:, 3:]).all() and np.isfinite(v[:, :3]).all() and v[2, 1] == 0
    free[2, 1] = False                           # goal on an obstacle: nothing reaches it
    v, _, conv = vi(free, (2, 1))
    assert conv and np.isinf(v).all()


def test_iteration_cap_and_convergence_flag():
    free, goal = hand_grids()[0]
    v_full, it_full, conv_full = vi(free, goal)
    assert conv_full and it_full > 12
    # too low a cap: not converged; the cap counts whole trips of sweeps_per_check sweeps
    v, it, conv = vi(free, goal, dp.DPConfig(max_iters=10, sweeps_per_check=4))
    assert not conv and it == 12
    assert np.isinf(v).sum() > np.isinf(v_full).sum()             # the wave has not arrived everywhere
    fin = np.isfinite(v)
    assert (v[fin] >= v_full[fin]).all()                           # from above: upper bounds
    # slip: the deterministic stage, then the slip stage, both counted
    _, it_s, conv_s = vi(free, goal, SLIP)
    assert conv_s and it_s > it_full


def test_slip_values_are_above_deterministic():
    free, goal, _ = tiny_free()
    v0, _, _ = vi(free, goal)
    v1, _, conv = vi(free, goal, SLIP)
    assert conv
    np.testing.assert_array_equal(np.isinf(v0), np.isinf(v1))
    fin = np.isfinite(v0)
    assert (v1[fin] >= v0[fin] - 1e-5).all() and (v1[fin] > v0[fin] + 1e-3).sum() > 10
    # at the fixpoint: one more backup changes nothing (within the tolerance)
    again = np.asarray(dp.bellman_backup(v1, free, goal, SLIP))
    np.testing.assert_allclose(again[fin], v1[fin], rtol=0, atol=1e-4)


def test_resolution_and_gamma():
    free, goal, _ = tiny_free()
    v1, _, _ = vi(free, goal)
    v_half = np.asarray(dp.value_iteration(free, goal, dp.DPConfig(), 0.5)[0])
    fin = np.isfinite(v1)
    np.testing.assert_array_equal(v_half[fin], (v1 * np.float32(0.5))[fin])
    # gamma < 1: V(s) = min over paths of sum gamma^t c_t; next to the goal it is one step
    vg = np.asarray(dp.value_iteration(free, goal, dp.DPConfig(gamma=0.9))[0])
    gy, gx = goal
    assert vg[gy, gx] == 0 and np.isclose(vg[gy, gx - 1], 1.0)
    assert np.isclose(vg[gy, gx - 2], 1 + 0.9 * 1.0, atol=1e-6)
    assert (vg[fin] <= v1[fin] + 1e-6).all() and (vg[fin] < 1 / (1 - 0.9) * SQ2 + 1e-4).all()


# ---------------------------------------------------------------------------------------------
# Policy iteration = value iteration
# ---------------------------------------------------------------------------------------------
def _policy_checks(free, goal, cfg, atol):
    v_vi, _, conv_vi = vi(free, goal, cfg)
    v_pi, pol, rounds, sweeps, conv_pi = pi(free, goal, cfg)
    assert conv_vi and conv_pi and rounds >= 1 and sweeps >= 1
    np.testing.assert_array_equal(np.isinf(v_vi), np.isinf(v_pi))
    fin = np.isfinite(v_vi)
    np.testing.assert_allclose(v_pi[fin], v_vi[fin], rtol=0, atol=atol)
    # the same greedy policy, wherever the best move is not a near-tie
    q = np.asarray(dp.q_values(v_vi, free, cfg))
    g_vi = np.asarray(dp.greedy_policy(v_vi, free, goal, cfg))
    g_pi = np.asarray(dp.greedy_policy(v_pi, free, goal, cfg))
    qs = np.sort(q, axis=0)
    if atol == 0:                                       # bit-equal values: the very same greedy policy
        np.testing.assert_array_equal(g_pi, g_vi)
    else:
        with np.errstate(invalid="ignore"):
            clear = (qs[1] - qs[0] > 10 * atol + 1e-6) & (g_vi >= 0)
        np.testing.assert_array_equal(g_pi[clear], g_vi[clear])
        assert clear.sum() > 0.25 * (g_vi >= 0).sum()
    # PI's own policy is optimal: Q(s, pi(s)) = min_a Q(s, a)
    act = pol >= 0
    np.testing.assert_array_equal(act, g_vi >= 0)
    q_pol = np.take_along_axis(q, np.maximum(pol, 0)[None], 0)[0]
    np.testing.assert_allclose(q_pol[act], qs[0][act], rtol=0, atol=10 * atol + 1e-5)
    return v_vi, pol


@pytest.mark.parametrize("cfg,atol", [(dp.DPConfig(), 0.0), (SLIP, 1e-4)], ids=["deterministic", "slip"])
def test_vi_and_pi_agree_on_tiny_scene(cfg, atol):
    free, goal, start = tiny_free()
    v, pol = _policy_checks(free, goal, cfg, atol)
    assert np.isfinite(v[start]) and pol[start] >= 0
    if cfg.slip == 0:
        np.testing.assert_array_equal(v, np.asarray(bfs_distance(jnp.asarray(free), jnp.asarray(goal), free.size)))
        # S (5,2) -> G (5,9) under the wall (column 5, rows 3..8) through the gap rows 1..2:
        # (5,2) -> (2,4): 2 diagonals + 1 straight [(3,4)->(2,5) would cut (3,5)], then (2,4) ->
        # (2,6) 2 straight, then (2,6) -> (5,9) 3 diagonals.
        np.testing.assert_allclose(v[start], 2 * SQ2 + 1 + 2 + 3 * SQ2, atol=1e-5)


@pytest.mark.parametrize("cfg,atol", [(dp.DPConfig(), 0.0), (SLIP, 1e-4)], ids=["deterministic", "slip"])
def test_vi_and_pi_agree_on_hand_grids(cfg, atol):
    for free, goal in hand_grids():
        _policy_checks(free, goal, cfg, atol)


def test_pi_cap_flags_not_converged():
    free, goal = hand_grids()[1]
    *_, rounds, _, conv = pi(free, goal, dataclasses.replace(dp.DPConfig(), max_policy_iters=1, eval_iters=8))
    assert rounds == 1 and not conv


def test_greedy_policy_follows_the_path():
    """Following the greedy moves from any reachable cell reaches the goal in exactly V metres."""
    free, goal, _ = tiny_free()
    v, _, _ = vi(free, goal)
    pol = np.asarray(dp.greedy_policy(v, free, goal))
    for start in [(5, 2), (8, 1), (1, 10)]:
        y, x = start
        length = 0.0
        for _ in range(free.size):
            if (y, x) == goal:
                break
            k = pol[y, x]
            assert k >= 0
            y, x = y + dp.MOVES[k][0], x + dp.MOVES[k][1]
            assert free[y, x]
            length += dp.MOVE_CELLS[k]
        assert (y, x) == goal
        np.testing.assert_allclose(length, v[start], atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Maps of the env: L*, the planner
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_batch():
    env, params = jaxnav.make("small")
    keys = evaluation.heldout_keys(3, 8)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    return env, params, obs, state


def test_l8_is_value_iteration(small_batch):
    """L8 (``grid.shortest_path_length``, Gauss–Seidel) equals value iteration's cost-to-go at the
    start bit for bit, and the Bellman–Ford reference."""
    env, params, _, state = small_batch
    l_eval = jax.jit(jax.vmap(lambda m: evaluation.l8_length(m, params.resolution, params.robot_radius)))(state.map)
    l_dp = jax.jit(jax.vmap(lambda m: grid.shortest_path_length(m, params.resolution, params.robot_radius)))(state.map)

    def vi(m):
        free, t, s = grid.planning_grid(m, params.resolution, params.robot_radius)
        return dp.value_iteration(free, t, dp.DPConfig(), params.resolution)[0][s[0], s[1]]

    def bfs(m):
        free, t, s = grid.planning_grid(m, params.resolution, params.robot_radius)
        return bfs_distance(free, t, free.size)[s[0], s[1]] * params.resolution

    np.testing.assert_array_equal(np.asarray(l_eval), np.asarray(l_dp))
    assert np.isfinite(np.asarray(l_dp)).all()
    np.testing.assert_array_equal(np.asarray(l_dp), np.asarray(jax.jit(jax.vmap(vi))(state.map)))
    np.testing.assert_array_equal(np.asarray(l_dp), np.asarray(jax.jit(jax.vmap(bfs))(state.map)))
    # straight-line bound: L* >= |goal - start| minus the two half cells
    d = np.linalg.norm(np.asarray(state.map.goal - state.map.start), axis=-1)
    assert (np.asarray(l_dp) >= d - SQ2 * params.resolution).all()


def test_planner_reaches_the_goal_round_trip(small_batch):
    """The oracle on 8 small maps, round trip (goal, then back to the start: both legs of V)."""
    env, params, obs, state = small_batch  # a reset does not depend on round_trip
    params = params.replace(round_trip=True, max_steps=2 * params.max_steps)
    planner = VIPlanner(env, params)

    def run(obs, state):
        v = planner.plan(state.map)
        return evaluation.rollout(env, params, planner.policy(v), obs, state, jax.random.PRNGKey(1),
                                  params.max_steps)[0], v

    out, v = jax.jit(run)(obs, state)
    assert v.shape == (8, 2) + state.map.grid.shape[1:]
    s = jax.vmap(lambda m: grid.planning_grid(m, params.resolution, params.robot_radius)[2])(state.map)
    assert (np.asarray(v[jnp.arange(8), 1, s[:, 0], s[:, 1]]) == 0).all()     # leg 1 leads to the start
    assert bool(out["success"].all()), out
    assert not bool(out["collision"].any())
    l_opt = 2 * np.asarray(jax.vmap(lambda m: grid.shortest_path_length(m, params.resolution, params.robot_radius))(state.map))
    res = evaluation.summarize(out, l_opt)
    assert res["spl"]["mean"] > 0.9, res["spl"]
    # No driven path (swept collisions) is shorter than the exact optimum, out and back.
    l_star = evaluation.optimal_lengths(state.map, params)
    assert np.all(np.asarray(out["path_length"]) >= l_star - 1e-3), (np.asarray(out["path_length"]), l_star)
    assert np.all(l_star <= l_opt)
