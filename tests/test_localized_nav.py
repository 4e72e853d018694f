"""The known-map, unknown-pose navigators of ``jaxnav.planners.localized`` (issue 17 (b), (d)) and
``eval.py --planner pf_mode --localize ...``.

References: the env's own sensor at a pose (what a robot there reads) decides whether the readings
agree with an estimate, counted in NumPy; ``qmdp.particle_action`` / ``qmdp.explore_action`` called
directly give the action either way; the VI oracle with the true pose on the same held-out maps.
"""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
import jaxnav
from jaxnav import evaluation, sensors
from jaxnav.localization import Particles
from jaxnav.planners import localized, navigators
from jaxnav.planners.qmdp import QMDPConfig, particle_action, wall_clearance

ENV = "scene:scenes/tiny.txt"


@pytest.fixture(scope="module")
def nav():
    env, params = jaxnav.make(ENV)
    penv = localized.PFNavEnv(env, params, particles=64, prior="known")
    reset = jax.jit(jax.vmap(penv.reset, in_axes=(0, None)), static_argnums=1)
    # The agreement gate alone (the shield's memory, its wedges and the progress monitor have their own tests).
    gate = localized.make_policy(penv, params, "mode", use_memory=False, wedges=False, monitor=False)
    return (env, params, penv, jax.jit(gate),
            jax.jit(jax.vmap(penv.step, in_axes=(0, 0, 0, None)), static_argnums=3), reset)


def _at(st, pos, theta):
    n = st.parts.pos.shape[-2]
    return st.replace(parts=Particles(pos=jnp.broadcast_to(pos, (1, n, 2)).astype(jnp.float32),
                                      theta=jnp.broadcast_to(theta, (1, n)).astype(jnp.float32),
                                      weight=jnp.full((1, n), 1.0 / n, jnp.float32)))


def test_acts_on_the_estimate_only_when_the_readings_agree(nav):
    """All particles at the true pose: the action is ``particle_action``'s. All at another free
    pose whose readings (the env's sensor there) differ on more than 2 of the 9 rays by > 0.5 m:
    the robot explores (``wall_explore_action``) instead of following the plan of the wrong place."""
    env, params, penv, policy, _, reset = nav
    obs, st = reset(evaluation.heldout_keys(0, 1), params)
    z = obs[0, :9] * params.max_range
    s0 = jax.tree.map(lambda a: a[0], st)
    cfg = QMDPConfig(rule="mode")
    plan = jax.jit(lambda m, v, parts, z: particle_action(params, m, v, parts, z, cfg))
    act_plan = int(plan(s0.map, s0.v[0], s0.parts, z))
    act_explore = int(jax.jit(lambda z: localized.wall_explore_action(z, params, cfg))(z))
    assert int(policy(obs, st)[0]) == act_plan

    read = jax.jit(lambda p, t: sensors.sense(jax.random.PRNGKey(0), p, t, s0.map, s0.discs, params)[0][:9])
    sense = lambda p, t: np.asarray(read(p, t))
    np.testing.assert_allclose(sense(s0.pos, s0.theta), np.asarray(z), atol=1e-5)  # noise-free: the same readings
    tried = 0
    for goal_side in (s0.map.goal, (s0.map.goal + s0.pos) / 2):
        for dth in (np.pi, np.pi / 2, -np.pi / 2):
            p, t = jnp.asarray(goal_side, jnp.float32), s0.theta + dth
            agree = int(np.sum(np.abs(sense(p, t) - np.asarray(z)) <= 0.5))
            wrong = _at(st, p, t)
            a_plan_wrong = int(plan(s0.map, s0.v[0], jax.tree.map(lambda a: a[0], wrong.parts), z))
            want = a_plan_wrong if agree >= 7 else act_explore
            assert int(policy(obs, wrong)[0]) == want, (goal_side, dth, agree)
            tried += agree < 7
    assert tried >= 3  # the wrong poses did exercise the explore branch


def test_wall_explorer_goes_straight_in_the_open_and_never_takes_a_shielded_step():
    """Nothing within R: straight ahead (the forward action with no turn). Random readings: the
    chosen action's one-step path clears d_col + margin from the sensed points and the walls between
    them (``qmdp.wall_clearance``, computed apart) whenever some forward action does; B otherwise."""
    from jaxnav import world
    from jaxnav.types import ACTION_B

    env, params = jaxnav.make(ENV)
    cfg = QMDPConfig(rule="mode")
    act = jax.jit(jax.vmap(lambda z: localized.wall_explore_action(z, params, cfg)))
    straight = int(np.flatnonzero((np.asarray(world.TURNS) == 0) & (np.arange(8) != ACTION_B))[0])
    assert int(act(jnp.full((1, 9), params.max_range))[0]) == straight
    z = jax.random.uniform(jax.random.PRNGKey(3), (256, 9), minval=0.05, maxval=params.max_range)
    z = jnp.where(jax.random.uniform(jax.random.PRNGKey(4), (256, 9)) < 0.4, params.max_range, z)
    near = jax.random.uniform(jax.random.PRNGKey(5), (256, 9), minval=0.02, maxval=0.6)  # boxed in, the back open
    z = z.at[128:].set(near[128:].at[:, [4, 5]].set(params.max_range))
    a = np.asarray(act(z))
    clear = np.asarray(jax.vmap(lambda zz: wall_clearance(zz, params))(z))  # [256, 8]
    thr = params.d_col + cfg.clearance_margin * params.step_length
    fwd_ok = (np.delete(clear, ACTION_B, axis=1) > thr).any(axis=1)
    back_only = ~fwd_ok & (clear[:, ACTION_B] > thr)
    assert fwd_ok.sum() > 50 and back_only.sum() > 5, (fwd_ok.sum(), back_only.sum())  # both cases drawn
    assert (clear[np.arange(256), a] > thr)[fwd_ok].all()
    assert (a[fwd_ok] != ACTION_B).all() and (a[back_only] == ACTION_B).all()


def test_a_finished_episode_stays_frozen_and_round_trips_plan_both_legs(nav):
    """No auto-reset: once ``finished``, a step changes neither the robot nor its particles. In
    round-trip mode V has a leg to the goal and one back to the start: each 0 at its own target."""
    env, params, penv, policy, step, reset = nav
    keys = evaluation.heldout_keys(0, 2)
    obs, st = reset(keys, params)
    st = st.replace(finished=jnp.array([True, False]))
    a = jnp.zeros((2,), jnp.int32)
    _, st2, _, _, _, _ = step(keys, st, a, params)
    for leaf0, leaf1 in zip(jax.tree.leaves((st.env, st.parts, st.hist)), jax.tree.leaves((st2.env, st2.parts, st2.hist))):
        np.testing.assert_array_equal(np.asarray(leaf0[0]), np.asarray(leaf1[0]))
    assert float(jnp.linalg.norm(st2.env.pos[1] - st.env.pos[1])) > 0  # the other robot moved
    _, s = jax.jit(penv.reset, static_argnums=1)(keys[0], params.replace(round_trip=True))
    assert s.v.shape[0] == 2
    for leg, target in ((0, s.map.goal), (1, s.map.start)):
        r, c = (np.asarray(target)[::-1] / params.resolution).astype(int)
        assert float(s.v[leg, r, c]) <= params.resolution and float(np.nanmin(np.where(np.isfinite(s.v[leg]), s.v[leg], np.nan))) == 0.0


def test_histogram_proposal_is_the_exact_filter_on_the_same_steps(nav):
    """The navigator's histogram proposal (``PFNavEnv(proposal="histogram")``, the default) equals
    eq. 4.20 of a separate ``Localizer`` with the same settings fed the same actions and readings
    (its free-space score computed on the fly, not from the navigator's per-map table), to 1e-5 after
    every step, and sums to 1. ``hist_agrees`` by hand: all the mass on one cell agrees with an
    estimate 1.4 m from its centre and not with one 3 m away."""
    from jaxnav.localization import LocalizationConfig, Localizer

    env, params, penv, policy, step, reset = nav
    assert penv.proposal == "histogram" and penv.hloc.n_headings == localized.HIST_HEADINGS  # "auto" on a 12 x 10 map
    ref = Localizer(penv.hloc.params, LocalizationConfig(n_headings=localized.HIST_HEADINGS, sensor_model="field",
                                                         sigma_min=1.0, p_kidnap=localized.HIST_P_KIDNAP,
                                                         free_space_step=localized.FREE_SPACE_STEP))
    keys = evaluation.heldout_keys(0, 1)
    obs, st = reset(keys, params)
    model = jax.tree.map(lambda a: a[0], st.model)
    upd = jax.jit(ref.update)
    f = jax.jit(ref.correct)(model, ref.uniform_prior(model), obs[0, :9] * params.max_range)
    np.testing.assert_allclose(np.asarray(st.hist[0]), np.asarray(f), atol=1e-5)
    for i in range(4):  # the navigator's own actions (an episode's end would freeze its histogram)
        a = policy(obs, st)
        obs, st, *_ = step(jax.random.split(jax.random.fold_in(keys[0], i), 1), st, a, params)
        assert not bool(st.finished[0])
        f = upd(model, f, a[0], obs[0, :9] * params.max_range)
        np.testing.assert_allclose(np.asarray(st.hist[0]), np.asarray(f), atol=1e-5)
        np.testing.assert_allclose(float(jnp.sum(st.hist[0])), 1.0, atol=1e-5)
    one = jnp.zeros_like(st.hist[0]).at[0, 2, 2].set(1.0)  # the cell centred on (2.5, 2.5) m (1 m cells)
    assert bool(penv.hist_agrees(one, jnp.array([3.5, 3.5])))
    assert not bool(penv.hist_agrees(one, jnp.array([5.5, 2.5])))


def test_reaches_goals_from_an_unknown_start_like_the_oracle():
    """Uniform prior over a known maze (64 m, something to see everywhere): on 6 held-out maps the
    navigator (1,024 particles, 400 steps) reaches at least 5 goals and never collides; the VI oracle
    with the true pose reaches all 6. (Measured: 6 of 6; 512 particles: 5.) The readings' proposal: the
    histogram one (the default here) has its own test above and takes 8x the time (123 vs 15 s)."""
    env, params = jaxnav.make("maze")
    params = params.replace(max_steps=400)
    keys = evaluation.heldout_keys(0, 6)
    penv, pol = navigators.make("pf_mode", env, params, particles=1024, prior="uniform", proposal="readings")
    res, _ = evaluation.evaluate_policy(penv, params, pol, keys, 6)
    _, oracle = navigators.make("value_iteration", env, params)
    ref, _ = evaluation.evaluate_policy(env, params, oracle, keys, 6)
    assert ref["success"]["count"] == 6
    assert res["collision"]["count"] == 0
    assert res["success"]["count"] >= 5, res["success"]


def test_eval_py_pf_planner(tmp_path, capsys, monkeypatch):
    """``eval.py --planner pf_mode --localize known``: the report names the filter's settings; a
    pose-belief navigator without --localize, --localize with a navigator that reads the true pose,
    and the filter's options given to such a navigator are refused by name."""
    from jaxnav.planners import navigators

    ev = helpers.eval_module(monkeypatch)
    out = tmp_path / "ev"
    assert ev.main(["--planner", "pf_greedy", "--env", ENV, "--localize", "known", "--particles", "32", "--n-maps", "2",
                    "--batch", "2", "--no-round-trip", "--out", str(out)]) == 0
    report = json.loads((out / "eval.json").read_text())
    assert report["planner"] == "pf_greedy"
    assert report["localize"] == {"prior": "known", "particles": 32, "kidnap_at": None, "p_kidnap": 0.05,
                                  "free_space_step": 1.0, "proposal": "auto"}
    md = (out / "report.md").read_text()
    assert "Monte Carlo localization, prior `known`, 32 particles" in md and "free-space score of readings at R every 1.0 m" in md
    assert "injected poses drawn from the histogram filter" in md
    capsys.readouterr()
    for argv, msg in [(["--planner", "pf_mode", "--env", ENV], "acts on a pose belief: give --localize uniform"),
                      (["--planner", "value_iteration", "--env", ENV, "--localize", "uniform"],
                       "--localize: allowed only with a checkpoint or --planner pf_mode"),
                      (["--planner", "value_iteration", "--env", ENV, "--free-space-step", "1"],
                       "--free-space-step: allowed only with --planner pf_mode"),
                      (["--planner", "pf_mode", "--env", ENV, "--localize", "uniform", "--free-space-step", "-1"],
                       "--free-space-step=-1.0: allowed values are numbers >= 0"),
                      (["--planner", "pf_mode", "--env", ENV, "--localize", "uniform", "--proposal", "grid"],
                       "--proposal='grid': allowed values are 'auto', 'readings', 'histogram'"),
                      (["--planner", "thermal", "--env", ENV, "--proposal", "readings"],
                       "--proposal: allowed only with --planner pf_mode")]:
        assert ev.main(argv) == 2
        assert msg in capsys.readouterr().err
    env, params = jaxnav.make(ENV)
    with pytest.raises(ValueError, match="reads the true pose"):
        navigators.make("thermal", env, params, particles=8)
    with pytest.raises(ValueError, match="prior='x': allowed values are 'uniform', 'known'"):
        navigators.make("pf_mode", env, params, prior="x")
    with pytest.raises(ValueError, match="the histogram proposal feeds the kidnap term"):
        navigators.make("pf_mode", env, params, p_kidnap=0.0, proposal="histogram")
    assert navigators.make("pf_mode", env, params, p_kidnap=0.0)[0].proposal == "readings"  # "auto" without one
    big, big_params = jaxnav.make("thesis-250")
    assert navigators.make("pf_mode", big, big_params, particles=8)[0].proposal == "readings"  # 250 x 250 cells


def test_carried_points_match_the_motion_model():
    """``carry_points`` (odometry) equals the robot-frame coordinates of fixed world points before and
    after ``world.motion`` (noise-free eq. 5.12), computed by rigid transforms in NumPy, for every
    action and both drives."""
    from jaxnav import world

    _, params = jaxnav.make(ENV)
    rng = np.random.default_rng(0)
    world_pts = rng.uniform(-5, 5, (20, 2))
    pos0, th0 = np.array([1.0, 2.0]), 0.7

    def frame(p, pos, th):  # world -> robot frame
        c, s = np.cos(th), np.sin(th)
        d = p - pos
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)

    for drive in ("diff", "omni"):
        prm = params.replace(drive=drive) if drive == "omni" else params
        for a in range(8):
            pos1, th1, _, _ = world.motion(jax.random.PRNGKey(0), jnp.asarray(pos0, jnp.float32), jnp.float32(th0),
                                           jnp.int32(a), prm)
            got = np.asarray(localized.carry_points(jnp.asarray(frame(world_pts, pos0, th0), jnp.float32), jnp.int32(a), prm))
            np.testing.assert_allclose(got, frame(world_pts, np.asarray(pos1), float(th1)), atol=1e-4)


def test_the_shield_sees_into_the_wedge_between_rays():
    """The collision found on a held-out rooms map: a door jamb between the 0° ray (reading R) and
    the -40° ray (0.57 m). A box placed there (``world.clearance`` with the map's own box test, so
    the truth is the env's) is hit by F's swept step; the readings' shield (``qmdp.wall_clearance``)
    lets F through, the wedge shield blocks it. In the open it blocks nothing."""
    from jaxnav import geometry

    _, params = jaxnav.make(ENV)
    cfg = QMDPConfig(rule="mode")
    thr = params.d_col + cfg.clearance_margin * params.step_length
    z = jnp.full((9,), params.max_range).at[3].set(4.5).at[8].set(0.57)
    # A 0.2 m-thick jamb whose left face the -40° ray hits, reaching to 0.3 m right of F's line (robot
    # at the origin, heading +x): the 0° ray passes it, the -40° ray meets its face first.
    hit = (0.57 + params.robot_radius) * np.array([np.cos(np.deg2rad(-40)), np.sin(np.deg2rad(-40))])
    box = jnp.array([[hit[0]], [-3.0], [hit[0] + 0.2], [-0.3]], jnp.float32)  # x0, y0, x1, y1 [4, 1]
    assert -3.0 < hit[1] < -0.3 and 0.3 / np.tan(np.deg2rad(40)) < hit[0]  # the ray's first contact is the face
    xs = np.linspace(0, params.step_length, 21)
    gap = np.maximum(np.maximum(box[0, 0] - xs, xs - box[2, 0]), 0.0) ** 2 + max(float(box[1, 0]), 0.0 - float(box[3, 0]), 0.0) ** 2
    assert np.allclose(gap[::10], [float(geometry.point_box_distance2(jnp.array([x, 0.0]), box, jnp.array([True]))[0])
                                   for x in xs[::10]])  # the env's own box distance agrees with the NumPy one
    swept = float(np.sqrt(gap.min())) - params.robot_radius
    assert swept < 0  # F runs into it
    assert float(wall_clearance(z, params)[0]) > thr  # the 9 readings alone do not stop F
    assert bool(localized.wedge_blocked(z, params, cfg)[0])
    assert not bool(jnp.any(localized.wedge_blocked(jnp.full((9,), params.max_range), params, cfg)))


def test_the_progress_monitor_distrusts_an_estimate_that_makes_no_progress(nav):
    """An estimate that stays put (the robot circling on another place's plan): after STALL_STEPS
    steps the monitor orders STALL_EXPLORE steps of exploring, counting down; an estimate whose
    cost-to-go falls a step length a step never fires it."""
    env, params, penv, _, _, reset = nav
    _, st = reset(evaluation.heldout_keys(0, 1), params)
    s = jax.tree.map(lambda a: a[0], st)
    mon = jax.jit(lambda s, parts: penv._monitor(s, s.env, parts, params))
    fired = None
    for t in range(localized.STALL_STEPS + 5):
        s = s.replace(**mon(s, s.parts))
        if fired is None and int(s.calm) > 0:
            fired = t
    assert fired == localized.STALL_STEPS - 1 and int(s.calm) == localized.STALL_EXPLORE - 5
    # progress: the estimate walks down the cost-to-go field (a particle cloud at each better cell)
    s = jax.tree.map(lambda a: a[0], st)
    v = np.asarray(s.v[0])
    r, c = np.unravel_index(np.nanargmax(np.where(np.isfinite(v), v, np.nan)), v.shape)
    n = s.parts.pos.shape[0]
    for t in range(12):
        nbr = [(r + dr, c + dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)
               if 0 <= r + dr < v.shape[0] and 0 <= c + dc < v.shape[1] and np.isfinite(v[r + dr, c + dc])]
        r, c = min(nbr, key=lambda rc: v[rc])
        p = (np.array([c, r]) + 0.5) * params.resolution
        parts = Particles(pos=jnp.broadcast_to(jnp.asarray(p, jnp.float32), (n, 2)), theta=s.parts.theta,
                          weight=s.parts.weight)
        s = s.replace(**mon(s, parts))
        assert int(s.calm) == 0


def test_heading_concentration_against_numpy():
    """The weighted mean resultant length of the headings within 2 m of a position, computed in
    NumPy: 1 for equal headings, ~0 for opposite ones of equal weight, particles farther away ignored;
    and the gate: a belief whose headings are spread makes the policy explore."""
    rng = np.random.default_rng(1)
    n = 64
    pos = rng.uniform(0, 4, (n, 2)).astype(np.float32)
    theta = rng.uniform(-np.pi, np.pi, n).astype(np.float32)
    w = rng.uniform(0.1, 1.0, n).astype(np.float32)
    w /= w.sum()
    centre = np.array([2.0, 2.0], np.float32)
    near = np.sum((pos - centre) ** 2, axis=1) <= 4.0
    ref = np.hypot(np.sum(w[near] * np.cos(theta[near])), np.sum(w[near] * np.sin(theta[near]))) / w[near].sum()
    got = localized.heading_concentration(Particles(pos=jnp.asarray(pos), theta=jnp.asarray(theta), weight=jnp.asarray(w)),
                                          jnp.asarray(centre))
    np.testing.assert_allclose(float(got), ref, rtol=1e-5)
    same = Particles(pos=jnp.asarray(pos), theta=jnp.full((n,), 0.3), weight=jnp.asarray(w))
    assert abs(float(localized.heading_concentration(same, jnp.asarray(centre))) - 1.0) < 1e-5
    opposite = Particles(pos=jnp.full((n, 2), 2.0), theta=jnp.where(jnp.arange(n) % 2 == 0, 0.0, np.pi),
                         weight=jnp.full((n,), 1.0 / n))
    assert float(localized.heading_concentration(opposite, jnp.asarray(centre))) < 1e-5


def test_a_belief_without_a_heading_explores(nav):
    """All particles at the true position but with headings spread around the circle: the estimate's
    heading means nothing, so the robot explores (``wall_explore_action`` with the same shield) where
    the policy without the heading gate acts on the estimate's plan (8 held-out starts; those where
    the two actions differ decide)."""
    env, params, penv, _, _, reset = nav
    obs, st = reset(evaluation.heldout_keys(0, 8), params)
    n = st.parts.pos.shape[1]
    spread = st.replace(parts=Particles(pos=jnp.broadcast_to(st.env.pos[:, None, :], (8, n, 2)),
                                        theta=jnp.broadcast_to(jnp.linspace(-np.pi, np.pi, n, endpoint=False), (8, n)),
                                        weight=jnp.full((8, n), 1.0 / n, jnp.float32)))
    cfg = QMDPConfig(rule="mode")
    gated = jax.jit(localized.make_policy(penv, params, "mode", agree_tol=None, monitor=False))
    ungated = jax.jit(localized.make_policy(penv, params, "mode", agree_tol=None, monitor=False, min_heading_conc=0.0))
    explore = jax.jit(jax.vmap(lambda o, s: localized.wall_explore_action(
        o[:9] * params.max_range, params, cfg, 2.0,
        localized.memory_blocked(s, params, cfg) | localized.wedge_blocked(o[:9] * params.max_range, params, cfg))))
    a_g, a_u, a_e = (np.asarray(f(obs, spread)) for f in (gated, ungated, explore))
    np.testing.assert_array_equal(a_g, a_e)
    assert (a_u != a_e).sum() >= 2, (a_u, a_e)  # the gate decided somewhere


def test_belief_shield_blocks_what_the_belief_expects_to_collide():
    """``belief_blocked``: a 1 m wall block 0.5 m ahead of the robot's rim (rooms' r = 0.5 m, d_col
    0.05 m, 1 m steps), worked by hand: straight on, ±30° and ±45° come within r + d_col of the
    block; ±60° pass it 0.62 m from its corner and B steps away. With 3/4 of the belief's weight at
    that pose (the rest in the open) exactly those five are blocked; with 1/4 none is (the expected
    collision is under one half)."""
    _, params = jaxnav.make("rooms")
    grid = np.zeros((10, 10), np.int8)
    grid[5, 6] = 1  # the box [6, 7] x [5, 6]
    m = helpers.map_from_grid(grid, (2.0, 2.0), (8.0, 8.0))
    pos = jnp.array([[5.0, 5.5]] * 4 + [[2.0, 2.0]] * 4, jnp.float32)
    theta = jnp.zeros((8,), jnp.float32)
    fn = jax.jit(lambda w: localized.belief_blocked(Particles(pos=pos, theta=theta, weight=w), m, params))
    want = np.array([True, True, True, False, True, True, False, False])  # actions 0, 30, 45, 60, -30, -45, -60, B
    w_wall = jnp.array([3 / 16] * 4 + [1 / 16] * 4)
    np.testing.assert_array_equal(np.asarray(fn(w_wall)), want)
    np.testing.assert_array_equal(np.asarray(fn(w_wall[::-1])), np.zeros(8, bool))
