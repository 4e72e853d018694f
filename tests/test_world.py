"""The rules of the world: Table 5.1 rewards, eq. 5.14 state properties, eq. 5.12 motion and the
goal-seeking rule, with hand-computed values; the key reward rows also through the real env on
hand-built scenes (robot placed with ``env.reset_episode``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import SMALL_SHAPE, place, small, small_map
from jaxnav import world
from jaxnav.types import ACTION_NAMES, CS, DS, FS, SS, WALL, WS, Discs, EnvParams

P = EnvParams()  # thesis defaults: step 1, R 6, d_col 0.05, d_cozy 2, d_warn 1, d_win 2
reward_fn = jax.jit(world.reward_table)


def reward(p_prev, p, d_prev, d, params=P):
    return float(reward_fn(jnp.int32(p_prev), jnp.int32(p), jnp.float32(d_prev), jnp.float32(d), params))


# (name, p_prev, p, d_prev, d, step_length, expected) — every row of the docstring's table
TABLE = [
    # WS <- any: +1
    ("WS<-SS", SS, WS, 6.5, 6.0, 1.0, 1.0),
    ("WS<-CS", CS, WS, 3.0, 3.0, 1.0, 1.0),
    ("WS<-DS", DS, WS, 1.0, 0.1, 1.0, 1.0),
    ("WS<-DS approaching hard", DS, WS, 1.9, 0.1, 0.5, 1.0),  # WS wins over the approach rows
    # FS <- any: -1
    ("FS<-DS", DS, FS, 0.5, 0.0, 1.0, -1.0),
    ("FS<-SS", SS, FS, 7.0, 0.0, 1.0, -1.0),
    ("FS<-CS", CS, FS, 2.0, 0.05, 1.0, -1.0),
    # CS <- SS: 0; SS <- CS: 0; CS <- DS: +0.5; DS <- CS: 0
    ("CS<-SS", SS, CS, 6.2, 5.4, 1.0, 0.0),
    ("SS<-CS", CS, SS, 5.4, 6.2, 1.0, 0.0),
    ("CS<-DS", DS, CS, 1.8, 2.6, 1.0, 0.5),
    ("CS<-DS far evade", DS, CS, 0.5, 2.5, 1.0, 0.5),  # the +0.5 row wins over the evade rows
    ("DS<-CS", CS, DS, 2.4, 1.6, 1.0, 0.0),
    ("DS<-CS big drop", CS, DS, 4.0, 0.3, 1.0, 0.0),  # approach rows are DS <- DS only
    # DS <- DS approaching, k = round((d_prev - d) / step)
    ("approach k=3", DS, DS, 1.9, 0.4, 0.5, -1.0),  # k = 3
    ("approach k=4", DS, DS, 1.9, 0.1, 0.45, -1.0),  # k = 4
    ("approach k=2 d<=warn", DS, DS, 1.5, 0.5, 0.5, -0.5),
    ("approach k=2 d==warn", DS, DS, 1.5, 1.0, 0.25, -0.5),  # d <= d_warn row first
    ("approach k=2 d>=warn", DS, DS, 1.6, 1.1, 0.25, -0.2),
    ("approach k=1 d<=warn", DS, DS, 1.6, 0.7, 1.0, -0.2),  # k = round(0.9) = 1
    ("approach k=1 d>warn", DS, DS, 1.9, 1.2, 1.0, 0.0),  # not in the table
    ("approach k=0", DS, DS, 1.2, 0.9, 1.0, 0.0),  # k = round(0.3) = 0
    # unsafe <- unsafe evading (k <= -1)
    ("evade DS<-DS crossing out", DS, DS, 0.4, 1.3, 1.0, 0.6),
    ("evade CS<-CS crossing out", CS, CS, 0.9, 2.1, 1.0, 0.6),  # pure table: only p and d matter
    ("evade DS<-DS outside", DS, DS, 1.0, 1.9, 1.0, 0.4),  # d_prev == d_warn counts as outside
    ("evade CS<-CS outside", CS, CS, 2.5, 3.6, 1.0, 0.4),
    ("evade DS<-CS outside", CS, DS, 1.0, 2.0, 1.0, 0.4),  # pure-table row (unreachable physically)
    ("evade inside warn zone", DS, DS, 0.2, 0.7, 0.25, 0.0),  # k = -2 but d < d_warn: not listed
    ("evade k=0", CS, CS, 2.5, 2.9, 1.0, 0.0),  # k = round(-0.4) = 0
    # unlisted transitions
    ("SS<-SS", SS, SS, 7.0, 6.0, 1.0, 0.0),
    ("SS<-DS", DS, SS, 1.0, 7.0, 1.0, 0.0),
    ("DS<-SS", SS, DS, 7.0, 1.0, 1.0, 0.0),
    ("CS<-CS still", CS, CS, 3.0, 3.0, 1.0, 0.0),
    ("SS<-SS evading", SS, SS, 6.0, 9.0, 1.0, 0.0),  # evade rows need unsafe states
]


@pytest.mark.parametrize("name,p_prev,p,d_prev,d,step,expected", TABLE, ids=[t[0] for t in TABLE])
def test_reward_table_rows(name, p_prev, p, d_prev, d, step, expected):
    assert reward(p_prev, p, d_prev, d, P.replace(step_length=step)) == pytest.approx(expected, abs=1e-7)


def test_reward_table_vectorizes():
    rows = np.array([t[1:6] for t in TABLE])
    steps = rows[:, 4]
    got = jax.vmap(lambda a, b, c, d, s: world.reward_table(a, b, c, d, P.replace(step_length=s)))(
        jnp.asarray(rows[:, 0], jnp.int32), jnp.asarray(rows[:, 1], jnp.int32), jnp.asarray(rows[:, 2], jnp.float32),
        jnp.asarray(rows[:, 3], jnp.float32), jnp.asarray(steps, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), [t[6] for t in TABLE], atol=1e-7)
    assert got.dtype == jnp.float32


# --------------------------------------------------------------------------------------------
# State property (eq. 5.14)
# --------------------------------------------------------------------------------------------
PROP_CASES = [
    (0.0, 1.0, FS),  # FS before WS
    (0.05, 10.0, FS),  # d_ro == d_col counts as collision
    (-0.3, 10.0, FS),
    (0.06, 2.0, WS),  # d_rt == d_win wins
    (0.5, 1.0, WS),  # WS before DS
    (10.0, 0.0, WS),
    (0.06, 2.01, DS),
    (1.99, 50.0, DS),
    (2.0, 50.0, CS),  # d_ro == d_cozy is CS
    (5.99, 50.0, CS),
    (6.0, 50.0, SS),  # d_ro == R (d_bou) is SS
    (100.0, 50.0, SS),
]


@pytest.mark.parametrize("d_ro,d_rt,expected", PROP_CASES)
def test_state_property_precedence(d_ro, d_rt, expected):
    got = jax.jit(world.state_property)(jnp.float32(d_ro), jnp.float32(d_rt), P)
    assert int(got) == expected and got.dtype == jnp.int32


# --------------------------------------------------------------------------------------------
# Motion (eq. 5.12) and the goal-seeking rule (§5.3.6)
# --------------------------------------------------------------------------------------------
TURNS_DEG = {"F": 0, "L30": 30, "L45": 45, "L60": 60, "R30": -30, "R45": -45, "R60": -60, "B": 0}


@pytest.mark.parametrize("a", range(8), ids=ACTION_NAMES)
def test_motion_each_action(a):
    params = P.replace(step_length=0.8)
    pos0, th0 = np.array([5.0, 7.0]), 0.3
    pos, theta, turn, moved = jax.jit(world.motion)(jax.random.key(0), jnp.asarray(pos0, jnp.float32),
                                                   jnp.float32(th0), jnp.int32(a), params)
    name = ACTION_NAMES[a]
    th = th0 + np.deg2rad(TURNS_DEG[name])
    sign = -1.0 if name == "B" else 1.0
    expected = pos0 + sign * 0.8 * np.array([np.cos(th), np.sin(th)])
    np.testing.assert_allclose(np.asarray(pos), expected, atol=1e-5)
    assert float(theta) == pytest.approx(th, abs=1e-6)
    assert float(turn) == pytest.approx(abs(np.deg2rad(TURNS_DEG[name])), abs=1e-6)
    assert float(moved) == pytest.approx(0.8, abs=1e-6)


def test_motion_wraps_heading_and_back_step_keeps_heading():
    f = jax.jit(world.motion)
    _, theta, _, _ = f(jax.random.key(0), jnp.zeros(2), jnp.float32(3.0), jnp.int32(3), P)  # L60 from 3.0 rad
    assert -np.pi <= float(theta) < np.pi
    assert float(theta) == pytest.approx(3.0 + np.pi / 3 - 2 * np.pi, abs=1e-5)
    pos, theta, turn, _ = f(jax.random.key(0), jnp.zeros(2), jnp.float32(np.pi / 2), jnp.int32(7), P)
    np.testing.assert_allclose(np.asarray(pos), [0.0, -1.0], atol=1e-6)  # B: straight back, no turn
    assert float(theta) == pytest.approx(np.pi / 2, abs=1e-6) and float(turn) == 0.0


def test_motion_noise_changes_motion():
    params = P.replace(heading_noise=0.1, step_noise=0.2)
    f = jax.jit(world.motion)
    outs = [f(jax.random.key(k), jnp.zeros(2), jnp.float32(0.0), jnp.int32(0), params) for k in range(6)]
    thetas = {round(float(o[1]), 6) for o in outs}
    moved = np.array([float(o[3]) for o in outs])
    assert len(thetas) == 6 and np.ptp(moved) > 0
    np.testing.assert_allclose([np.linalg.norm(np.asarray(o[0])) for o in outs], moved, rtol=1e-5)


BEARINGS = [  # (theta, bearing of the goal in degrees, expected action)
    (0.0, 0.0, "F"), (0.0, 10.0, "F"), (0.0, 20.0, "L30"), (0.0, 50.0, "L45"), (0.0, 55.0, "L60"),
    (0.0, 100.0, "L60"), (0.0, -20.0, "R30"), (0.0, -40.0, "R45"), (0.0, -89.0, "R60"),
    (0.0, 170.0, "L60"), (0.0, -170.0, "R60"),  # behind: the largest turn on the nearer side
    (np.pi / 2, 120.0, "L30"), (3.0, -170.0, "L30"),  # across the +-pi seam
]


@pytest.mark.parametrize("theta,bearing,expected", BEARINGS)
def test_goal_seeking_action_nearest_turn(theta, bearing, expected):
    pos = np.array([3.0, 4.0])
    goal = pos + 5.0 * np.array([np.cos(np.deg2rad(bearing)), np.sin(np.deg2rad(bearing))])
    a = jax.jit(world.goal_seeking_action)(jnp.asarray(pos, jnp.float32), jnp.float32(theta),
                                           jnp.asarray(goal, jnp.float32))
    assert ACTION_NAMES[int(a)] == expected


def test_goal_seeking_action_matches_reference():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (200, 2))
    goal = rng.uniform(0, 10, (200, 2))
    theta = rng.uniform(-np.pi, np.pi, 200)
    got = np.asarray(jax.jit(jax.vmap(world.goal_seeking_action))(jnp.asarray(pos, jnp.float32),
                                                                    jnp.asarray(theta, jnp.float32),
                                                                    jnp.asarray(goal, jnp.float32)))
    turns = np.deg2rad([TURNS_DEG[n] for n in ACTION_NAMES[:7]])
    for k in range(200):
        bearing = np.arctan2(*(goal[k] - pos[k])[::-1])
        err = np.abs((bearing - theta[k] - turns + np.pi) % (2 * np.pi) - np.pi)
        assert got[k] < 7
        assert err[got[k]] <= err.min() + 1e-4


# --------------------------------------------------------------------------------------------
# move_discs
# --------------------------------------------------------------------------------------------
def test_move_discs_moves_and_bounces():
    m = small_map()
    discs = Discs(pos=jnp.array([[10.0, 10.0], [30.8, 10.0], [5.0, 5.0]]),
                  vel=jnp.array([[0.3, 0.4], [0.4, 0.0], [1.0, 0.0]]), radius=jnp.array([1.0, 1.0, 1.0]),
                  active=jnp.array([True, True, False]))
    out = jax.jit(world.move_discs)(discs, m, P)
    np.testing.assert_allclose(np.asarray(out.pos[0]), [10.3, 10.4], atol=1e-6)  # free flight
    np.testing.assert_allclose(np.asarray(out.vel[1]), [-0.4, 0.0], atol=1e-6)  # bounced off the x = 32 border
    np.testing.assert_allclose(np.asarray(out.pos[1]), [30.4, 10.0], atol=1e-5)
    np.testing.assert_array_equal(np.asarray(out.pos[2]), [5.0, 5.0])  # inactive: frozen


# --------------------------------------------------------------------------------------------
# The same rows through the real env on hand-built 32 x 32 scenes (small profile params:
# step 1, r 0.5, R 4, d_col 0.05, d_cozy 1.5, d_warn 1, d_win 1.5)
# --------------------------------------------------------------------------------------------
WALL_X = 12  # a full-height wall column covering x in [12, 13]


def wall_map(goal=(28.5, 28.5), start=(10.5, 16.5)):
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[:, WALL_X] = WALL
    return small_map(g, start=start, goal=goal)


def run_env(m, theta, actions, params=None):
    env, p, _, step = small()
    params = p if params is None else params
    _, state = place(env, m, theta, params)
    out = []
    for k, a in enumerate(actions):
        prev = state
        obs, state, r, term, trunc, info = step(jax.random.key(100 + k), state, jnp.int32(a), params)
        out.append((prev, obs, state, float(r), bool(term), bool(trunc), info))
    return out


def test_env_reward_ws():
    m = small_map(start=(10.5, 16.5), goal=(12.8, 16.5))  # empty map
    [(prev, _, state, r, term, trunc, info)] = run_env(m, 0.0, [0])
    assert int(prev.prop) == SS
    assert int(info["prop"]) == WS and r == 1.0 and term and not trunc and bool(info["success"])
    assert int(state.time) == 0  # auto-reset


def test_env_reward_fs_from_ds():
    [(prev, obs, state, r, term, trunc, info)] = run_env(wall_map(), 0.0, [0])  # F into the wall
    assert int(prev.prop) == DS and float(prev.clearance) == pytest.approx(1.0, abs=1e-6)
    assert int(info["prop"]) == FS and r == -1.0 and term and not trunc and bool(info["collision"])
    np.testing.assert_allclose(np.asarray(state.pos), [10.5, 16.5])  # restarted at the map's start


def test_env_reward_cs_from_ds():
    [(prev, _, state, r, term, _, info)] = run_env(wall_map(), np.pi, [0])  # F away from the wall
    assert int(prev.prop) == DS and int(state.prop) == CS
    assert float(state.clearance) == pytest.approx(2.0, abs=1e-5)
    assert r == 0.5 and not term


def test_env_reward_approach_k1_within_warn():
    # clearance 1.4 (DS), one step toward the wall -> 0.4: DS <- DS, k = 1, d <= d_warn: -0.2
    [(prev, _, state, r, term, _, _)] = run_env(wall_map(start=(WALL_X - 1.9, 16.5)), 0.0, [0])
    assert int(prev.prop) == DS and int(state.prop) == DS
    assert float(state.clearance) == pytest.approx(0.4, abs=1e-5)
    assert r == pytest.approx(-0.2) and not term


def test_env_reward_evade_crossing_out_of_warning_zone():
    # clearance 0.4 -> 1.4 facing away: DS <- DS, k = -1, d_prev < d_warn <= d: +0.6
    [(prev, _, state, r, term, _, _)] = run_env(wall_map(start=(WALL_X - 0.9, 16.5)), np.pi, [0])
    assert int(prev.prop) == DS and int(state.prop) == DS
    assert r == pytest.approx(0.6) and not term


def test_env_reward_ss_cs_rows_and_back_step():
    # start 4.5 m from the wall's face (clearance 4.0 = R: SS); F -> 3.0 (CS): 0; B -> 4.0 (SS): 0
    out = run_env(wall_map(start=(WALL_X - 4.5, 16.5)), 0.0, [0, 7])
    (p0, _, s1, r1, _, _, _), (_, _, s2, r2, _, _, _) = out
    assert (int(p0.prop), int(s1.prop), int(s2.prop)) == (SS, CS, SS)
    assert r1 == 0.0 and r2 == 0.0
    np.testing.assert_allclose(np.asarray(s2.pos), np.asarray(p0.pos), atol=1e-5)
    assert float(s2.theta) == pytest.approx(0.0, abs=1e-6)


# -- swept collisions (issue 11: a 1 m step must not pass a corner closer than d_col) ------------
def test_swept_collision_against_dense_sampling():
    """``world.swept_collision`` (with clear end points) equals a NumPy brute force that samples
    the segment densely, on random segments near random boxes (cases within 2e-3 m of the
    threshold are skipped: sampling cannot decide them)."""
    rng = np.random.default_rng(0)
    params = EnvParams()
    rho = params.robot_radius + params.d_col
    fn = jax.jit(jax.vmap(lambda a, b, bx: world.swept_collision(a, b, small_map().replace(
        boxes=bx, box_valid=jnp.ones((bx.shape[1],), bool)), params)))
    n, k = 400, 3
    lo = rng.uniform(0, 6, (n, 2, k))
    boxes = np.concatenate([lo, lo + rng.uniform(0.5, 3, (n, 2, k))], axis=1).astype(np.float32)  # [n, 4, k]
    a = rng.uniform(-1, 9, (n, 2)).astype(np.float32)
    ang = rng.uniform(-np.pi, np.pi, n)
    b = (a + np.stack([np.cos(ang), np.sin(ang)], -1)).astype(np.float32)
    t = np.linspace(0, 1, 4001)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]  # [n, T, 2]

    def dist(p, bx):  # point-box distance [n, T, k]
        gx = np.maximum(np.maximum(bx[:, None, 0] - p[..., 0:1], p[..., 0:1] - bx[:, None, 2]), 0)
        gy = np.maximum(np.maximum(bx[:, None, 1] - p[..., 1:2], p[..., 1:2] - bx[:, None, 3]), 0)
        return np.hypot(gx, gy).min(-1)

    dmin = dist(pts, boxes)  # [n, T]
    ends_clear = (dmin[:, 0] > rho) & (dmin[:, -1] > rho)
    decided = np.abs(dmin.min(-1) - rho) > 2e-3
    want = dmin.min(-1) <= rho
    got = np.asarray(fn(jnp.asarray(a), jnp.asarray(b), jnp.asarray(boxes)))
    use = ends_clear & decided
    assert use.sum() > 100 and want[use].any() and (~want[use]).any()
    np.testing.assert_array_equal(got[use], want[use])


def test_step_past_a_corner_collides_only_when_swept():
    """Both ends of the step keep d_ro > d_col, but the disc passes the corner (12, 17) at 0.525 m
    from the centre (< r + d_col = 0.55): FS with the swept test, DS without."""
    g = np.zeros(SMALL_SHAPE, np.int8)
    g[16, 12] = WALL  # box [12, 13] x [16, 17]
    m = small_map(g, start=(11.5, 17.45), goal=(28.0, 28.0))
    theta = float(np.arctan2(0.15, 1.0))
    env, p, _, _ = small()
    for swept, want in ((True, FS), (False, DS)):
        [(prev, _, state, _, term, _, info)] = run_env(m, theta, [0], p.replace(swept_collision=swept))
        end = np.asarray(prev.pos) + np.array([np.cos(theta), np.sin(theta)])  # the step's end point
        assert float(prev.clearance) > p.d_col and float(world.clearance(jnp.asarray(end, jnp.float32), m, prev.discs, p)) > p.d_col
        assert int(info["prop"]) == want and bool(info["collision"]) == (want == FS) and term == (want == FS)
