"""The guided observation layout (jaxnav/guided.py) and the mixed-family batch
(jaxnav/generators/mixed.py), issue 16 items 1 and 4, against NumPy references: angles and
segment sampling in float64, hand-computed rewards, a NumPy rasterization of the box list."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
from jaxnav import sensors
from jaxnav.generators.mixed import Mixed
from jaxnav.guided import GUIDED_OBS_SIZE, ROUTE_SCALE, GuidedEnv
from jaxnav.types import ACTION_NAMES, FREE, NUM_RAYS, SS, WALL
from jaxnav import world
from jaxnav.planners import belief_planner


def l_map():
    """A wall across the map with a 4 m door at its right end: the goal is behind the wall, so the
    belief route (and the waypoint) turns away from the straight line to the goal."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[15:17, :26] = WALL
    return helpers.map_from_grid(g, (6.5, 8.5), (6.5, 27.5), 1.0, 16)


@functools.lru_cache(maxsize=None)
def genv_of(progress_weight: float = 0.1):
    env, params = helpers.make_env("small")
    params = params.replace(reward="sparse", progress_weight=progress_weight)
    return GuidedEnv(env, params=params), env, params


@functools.lru_cache(maxsize=None)
def reset_fn(genv, params):
    """``jit((key data, map, heading) -> genv.reset_episode)``: one compile of the guided reset, shared by
    the drive and the shield tests (``reset_at``)."""
    return jax.jit(lambda kd, m, theta: genv.reset_episode(jax.random.wrap_key_data(kd), m, helpers.no_discs(), theta,
                                                           params))


@functools.lru_cache(maxsize=None)
def drive_fn(genv, params, n_steps):
    """Roll ``n_steps`` of the belief planner (through the guided env's safe rule) from a reset (obs, state);
    returns the per-step (obs, state, reward, info) and the state before each step."""

    def run(key, obs, s):
        def body(carry, xs):
            obs, s = carry
            k = xs
            a = genv.apply_safe_rule(s, belief_planner.act(genv, obs, s, params, belief_planner.BeliefPlannerConfig()),
                                     params)
            obs2, s2, r, term, trunc, info = genv.step(k, s, a, params)
            return (obs2, s2), dict(obs_before=obs, pos_before=s.env.pos, theta_before=s.env.theta,
                                    wp_before=s.plan.waypoint, prop_before=s.env.prop, action=a, obs=obs2,
                                    pos=info["final_pos"], theta=s2.env.theta, reward=r, done=term | trunc,
                                    wp=s2.plan.waypoint, field=s2.plan.field, map=s2.env.map.grid)

        return jax.lax.scan(body, (obs, s), jax.random.split(key, n_steps))[1]

    return jax.jit(run)


def np_sector(pos, theta, target):
    """Index 0..8 of the ray heading (40 deg apart) nearest the bearing of ``target`` (float64)."""
    bearing = math.atan2(target[1] - pos[1], target[0] - pos[0])
    err = [abs((bearing - theta - math.radians(40 * i) + math.pi) % (2 * math.pi) - math.pi) for i in range(9)]
    return int(np.argmin(err))


def np_visible(grid, pos, target, r, big, res=1.0):
    """In range and no occupied cell on the segment pos -> target (sampled every 1 mm; outside the map = wall)."""
    pos, target = np.asarray(pos, np.float64), np.asarray(target, np.float64)
    d = np.linalg.norm(target - pos)
    if d - r > big:
        return False
    for t in np.linspace(0.0, 1.0, max(int(d / 1e-3), 2)):
        x, y = pos + t * (target - pos)
        i, j = int(math.floor(y / res)), int(math.floor(x / res))
        if not (0 <= i < grid.shape[0] and 0 <= j < grid.shape[1]) or grid[i, j] != FREE:
            return False
    return True


N_STEPS = 40


@pytest.fixture(scope="module")
def drive():
    genv, env, params = genv_of()
    key = jax.random.key(1)
    obs, s = reset_fn(genv, params)(jax.random.key_data(key), l_map(), jnp.float32(math.pi / 2))
    out = jax.tree.map(np.asarray, drive_fn(genv, params, N_STEPS)(key, obs, s))
    return genv, env, params, out


def test_guided_observation_against_references(drive):
    genv, env, params, out = drive
    assert out["obs"].shape == (N_STEPS, GUIDED_OBS_SIZE) == (N_STEPS, 21)
    grid = out["map"][0]
    lay = genv.layout(grid.shape)
    goal = np.array([6.5, 27.5])
    turned = 0
    for t in range(N_STEPS):
        if out["done"][t]:
            continue
        o, pos, theta, wp = out["obs"][t], out["pos"][t], out["theta"][t], out["wp"][t]
        # D and U are the plain observation's (eq. 5.13)
        plain = observe(env)(jax.random.key(0), _state_at(env, params, pos, theta), params)
        np.testing.assert_allclose(o[:NUM_RAYS], np.asarray(plain[:NUM_RAYS]), atol=1e-6)
        np.testing.assert_array_equal(o[NUM_RAYS + 2:20], np.asarray(plain[NUM_RAYS + 2:20]))
        # V: the sector of the waypoint, I: the waypoint in range and in sight on the true map
        assert round(o[NUM_RAYS] * 8) == np_sector(pos, theta, wp), t
        assert bool(o[NUM_RAYS + 1]) == np_visible(grid, pos, wp, params.robot_radius, params.max_range), t
        # the remaining belief route through the waypoint
        c = np.clip(np.floor(wp[::-1] / (lay.f * 1.0)).astype(int), 0, [lay.hc - 1, lay.wc - 1])
        v = 0.0 if np.all(wp == goal) else out["field"][t][c[0], c[1]] * (lay.f / 5.0)
        assert o[20] == pytest.approx(min((np.linalg.norm(wp - pos) + v) / ROUTE_SCALE, 1.0), abs=1e-5)
        turned += np_sector(pos, theta, wp) != np_sector(pos, theta, goal)
    assert turned > 0  # the waypoint is not the goal's bearing: the door is to the right
    # the ablation's aim="goal": V/I of the raw goal, the rest unchanged
    goal_env = GuidedEnv(env, params=params, aim="goal")
    t = int(np.nonzero(~out["done"])[0][-1])
    s = _state_at(env, params, out["pos"][t], out["theta"][t])
    from jaxnav import belief as bl
    p = bl.PlanState(flags=None, tile_t=None, field=jnp.asarray(out["field"][t]), target=jnp.asarray(goal, jnp.float32),
                     waypoint=jnp.asarray(out["wp"][t]))
    og = np.asarray(jax.jit(goal_env.guide)(jnp.asarray(out["obs"][t]), s.pos, s.theta, s, p, s.target, params))
    assert round(og[NUM_RAYS] * 8) == np_sector(out["pos"][t], out["theta"][t], goal)
    assert bool(og[NUM_RAYS + 1]) == np_visible(grid, out["pos"][t], goal, params.robot_radius, params.max_range)
    np.testing.assert_allclose(np.delete(og, [NUM_RAYS, NUM_RAYS + 1]), np.delete(out["obs"][t], [NUM_RAYS, NUM_RAYS + 1]),
                               atol=1e-6)


@functools.lru_cache(maxsize=None)
def observe(env):
    """``jax.jit(env.observation)`` (one compile; eager it compiles op by op, ~10x the CPU time)."""
    return jax.jit(env.observation)


def _state_at(env, params, pos, theta):
    m = l_map()
    _, s = helpers.place(env, m, float(theta), params)
    return s.replace(pos=jnp.asarray(pos, jnp.float32))


def test_progress_reward_is_potential_based_on_the_waypoint_and_the_safe_rule_aims_at_it(drive):
    genv, env, params, out = drive
    step = params.step_length
    safe_steps = 0
    for t in range(N_STEPS):
        if out["done"][t]:
            continue
        wp0, p0, p1 = out["wp_before"][t], out["pos_before"][t], out["pos"][t]
        prog = np.clip(np.linalg.norm(wp0 - p0) - np.linalg.norm(wp0 - p1), -step, step) / step
        assert out["reward"][t] == pytest.approx(0.1 * prog, abs=1e-5), t
        if out["prop_before"][t] == SS:
            safe_steps += 1
            bearing = math.atan2(wp0[1] - p0[1], wp0[0] - p0[0])
            turns = np.asarray(world.TURNS[:world.FORWARD_ACTIONS], np.float64)
            err = np.abs((bearing - out["theta_before"][t] - turns + math.pi) % (2 * math.pi) - math.pi)
            assert out["action"][t] == int(np.argmin(err)), t
    assert safe_steps > 0
    # once the wall is seen the waypoint leads to the door on the right, off the line to the goal
    assert np.any(out["wp_before"][:, 0] > 14.0)


def test_guided_config_builds_the_guided_env_and_nnql_trains_on_21_inputs():
    from jaxnav.learners import nnql
    from jaxnav.run import build

    cfg = nnql.NNQLConfig(env="small", obs="guided", n_envs=4, num_updates=3, batch_size=8, learning_starts=4,
                          replay_capacity=64, reward="sparse", progress_weight=0.1)
    algo = build.make_learner("nnql", cfg)
    assert isinstance(algo.env, GuidedEnv)
    rs = jax.eval_shape(algo.init, jax.random.key(0))  # shapes of the traced init (no run needed)
    assert rs.obs.shape == (4, 21) and rs.buffer.obs.shape[-1] == 21
    assert rs.params["params"]["Dense_0"]["kernel"].shape[0] == 21
    with pytest.raises(ValueError, match="obs"):
        nnql.NNQLConfig(obs="map").validate()


# --------------------------------------------------------------------------------------------
# The mixed batch
# --------------------------------------------------------------------------------------------
def _np_raster(m, shape):
    """NumPy rasterization of the valid boxes (cells whose centre lies in a box)."""
    g = np.zeros(shape, np.int8)
    b, lab, ok = np.asarray(m.boxes), np.asarray(m.box_label), np.asarray(m.box_valid)
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]] + 0.5
    for k in np.nonzero(ok)[0]:
        g[(xs > b[0, k]) & (xs < b[2, k]) & (ys > b[1, k]) & (ys < b[3, k])] = lab[k]
    return g


def test_mixed_batch_splits_statically_and_padding_keeps_the_world_exact():
    big = helpers.map_from_grid(np.pad(np.full((4, 4), WALL, np.int8), ((10, 18), (10, 18))), (3.5, 3.5),
                                (28.5, 28.5), 1.0, 8)
    g = np.zeros((20, 12), np.int8)
    g[8:10, 0:8] = WALL
    small = helpers.map_from_grid(g, (2.5, 2.5), (2.5, 17.5), 1.0, 4)
    mix = Mixed.of([("big", lambda k: big, 2.0), ("small", lambda k: small, 1.0)])
    assert mix.shape == (32, 32) and mix.max_boxes == 16
    assert mix.counts(7) == (5, 2) and mix.counts(3) == (2, 1) and sum(mix.counts(1000)) == 1000
    maps = mix.batch(jax.random.key(0), 7)
    assert maps.grid.shape == (7, 32, 32) and maps.boxes.shape == (7, 4, 16)
    np.testing.assert_array_equal(mix.family(7), [0, 0, 0, 0, 0, 1, 1])
    padded = jax.tree.map(lambda x: x[6], maps)
    grid = np.asarray(padded.grid)
    assert np.all(grid[:20, :12] == g) and np.all(grid[20:, :] == WALL) and np.all(grid[:, 12:] == WALL)
    np.testing.assert_array_equal(_np_raster(padded, (32, 32)), grid)  # boxes = grid
    # rays inside the small map hit the same things padded as unpadded (its border is now boxes)
    _, params = helpers.make_env("small")
    rng = np.random.default_rng(0)
    for _ in range(20):
        o = jnp.asarray(rng.uniform([0.6, 0.6], [11.4, 7.4]), jnp.float32)
        d = sensors.ray_directions(jnp.float32(rng.uniform(-math.pi, math.pi)))
        t0, l0 = sensors.cast(o, d, small, helpers.no_discs(), params)
        t1, l1 = sensors.cast(o, d, padded, helpers.no_discs(), params)
        np.testing.assert_allclose(np.asarray(t1), np.asarray(t0), atol=1e-5)
        np.testing.assert_array_equal(np.asarray(l1), np.asarray(l0))


def test_train_py_defaults_are_the_guided_generalist_and_eval_py_applies_them(tmp_path, capsys, monkeypatch):
    """``python train.py`` (no preset) trains NNQL with the guided observation; the run's config
    carries it, so ``eval.py --env`` evaluates on the guided env of another map (train.py and eval.py
    through their main() in process: no JAX start-up; trained on a fixed 12 x 10 scene, no map
    generator to compile, evaluated on the 20 x 20 one)."""
    import json
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # as from the repository root (the scene paths are relative to it)
    tiny = ["--nnql.env", "scene:scenes/tiny.txt", "--nnql.n-envs", "4", "--nnql.num-updates", "4",
            "--nnql.batch-size", "8", "--nnql.replay-capacity", "64", "--nnql.learning-starts", "4", "--chunk", "4",
            "--no-progress"]
    code = helpers.train_module(monkeypatch).main([*tiny, "--runs-dir", str(tmp_path), "--run-name", "g"])
    assert code == 0, capsys.readouterr().err
    cfg = json.loads((tmp_path / "g" / "config.json").read_text())["config"]
    assert (cfg["obs"], cfg["shield"], cfg["bearing"], cfg["updates_per_step"]) == ("guided", True, True, 4)
    ev = helpers.eval_module(monkeypatch)
    capsys.readouterr()
    code = ev.main([str(tmp_path / "g"), "--n-maps", "2", "--batch", "2", "--no-round-trip", "--env",
                    "scene:scenes/open.txt", "--json", "--out", str(tmp_path / "ev")])
    out, err = capsys.readouterr()
    assert code == 0, err
    r = json.loads(out.strip().splitlines()[-1])["envs"]["scene:scenes/open.txt"]
    assert abs(r["success"] + r["collision"] + r["timeout"] - 1.0) < 1e-9


@functools.lru_cache(maxsize=None)
def reset_at(x: float, y: float):
    """(obs, BeliefState) of the default guided env's episode on the L map from (x, y), facing east
    (the jitted reset of the drive, ``reset_fn``, shared by the shield tests)."""
    genv, env, params = genv_of()
    return reset_fn(genv, params)(jax.random.PRNGKey(0), l_map().replace(start=jnp.array([x, y], jnp.float32)),
                                  jnp.float32(0.0))


def test_shield_treats_a_never_observed_cell_beside_an_occupied_one_as_occupied():
    """guided.belief_blocked on a hand-made belief: occupied cell (10, 10), its east neighbour
    (10, 11) never observed, its west neighbour (10, 9) observed free, and an unknown cell (10, 14)
    with no occupied neighbour. A disc of radius 0.55 m ending 0.64 m from cell (10, 10)'s box and
    0.4 m from its neighbour's is blocked only on the unknown side."""
    from jaxnav.guided import belief_blocked

    genv, env, params = genv_of()
    _, s = reset_at(6.5, 8.5)
    b, a = s.belief, genv.layout(s.env.map.shape).apron
    static = jnp.full_like(b.static, -40).at[10 + a, 10 + a].set(80).at[10 + a, 11 + a].set(0)
    static = static.at[10 + a, 14 + a].set(0)
    tile_ep = jnp.full_like(b.tile_ep, b.episode)
    s = s.replace(belief=b.replace(static=static, objects=jnp.zeros_like(b.objects), tile_ep=tile_ep))
    fn = jax.jit(lambda s, p, q: belief_blocked(genv, s, p, q, 0.55))  # one compile (eager: op by op, ~8x the CPU)
    blocked = lambda p, q: bool(fn(s, jnp.array(p), jnp.array(q)))
    assert blocked((11.5, 9.0), (11.5, 9.6))       # touches the unknown cell beside the occupied one
    assert not blocked((9.5, 9.0), (9.5, 9.6))     # the mirror image: the neighbour was seen free
    assert blocked((10.5, 9.0), (10.5, 9.6))       # the occupied cell itself
    assert not blocked((14.5, 9.0), (14.5, 9.6))   # unknown, but nothing occupied beside it
    assert not blocked((11.5, 8.0), (11.5, 8.8))   # 1.2 m below: clear of everything


def test_shield_refuses_the_undo_of_the_last_step_unless_nothing_else_is_safe():
    """SteerConfig.no_return on a hand-set memory: the robot at (6.5, 13.5) facing east, 1.5 m below
    the L map's wall (in range: not the safe state), one step (1 m) east of where it was
    (``last_pos`` = (5.5, 13.5)). The
    backward step B would put it back there: the shield refuses it and executes a safe action whose
    predicted pose (eq. 5.12, noise-free) is at least half a step from ``last_pos``; with no memory
    (``last_pos`` = inf, an episode's start) or ``no_return=False`` B is executed as chosen."""
    from jaxnav.guided import SteerConfig, sensed_safe

    genv, env, params = genv_of()
    obs, s = reset_at(6.5, 13.5)
    assert int(s.env.prop) != SS
    back = ACTION_NAMES.index("B")
    rule = jax.jit(genv.apply_safe_rule)  # one compile (eager: op by op, ~9x the CPU time)
    assert np.isinf(np.asarray(s.plan.last_pos)).all()  # an episode starts with no memory
    assert int(rule(s, jnp.int32(back), params, obs)) == back
    moved = s.replace(plan=s.plan.replace(last_pos=jnp.array([5.5, 13.5], jnp.float32)))
    safe, _, nxt = jax.jit(lambda o, s: sensed_safe(genv, o, s, params, genv.shield))(obs, moved)
    assert bool(safe[back])  # B is safe by the rays: only the memory refuses it
    a = int(rule(moved, jnp.int32(back), params, obs))
    assert a != back and bool(safe[a])
    assert np.linalg.norm(np.asarray(nxt[a]) - np.array([5.5, 13.5])) >= 0.5 * params.step_length
    free = GuidedEnv(env, params=params, shield=SteerConfig(no_return=False))
    assert int(jax.jit(free.apply_safe_rule)(moved, jnp.int32(back), params, obs)) == back


def test_stall_detector_hands_a_limit_cycle_to_the_planner_and_lets_go():
    """``BeliefEnv._track`` against a NumPy reference of the rule: a robot swinging between two
    poses 1 m apart (a period-2 limit cycle) stays within ``stall_radius`` = 3 m of its anchor, so
    after ``stall_steps`` steps ``recover`` = ``recover_steps`` counts down; a robot driving on in
    a straight line never stalls; an episode's end clears everything. The guided env then executes
    the planner's action whatever the learner chose."""
    import dataclasses

    from jaxnav.guided import steer

    genv, env, params = genv_of()
    pc = dataclasses.replace(genv.plan_cfg, stall_steps=5, recover_steps=3)
    genv2 = GuidedEnv(env, params=params, plan=pc)
    obs, s = reset_at(6.5, 8.5)  # the default env's reset: the same state layout
    track = jax.jit(lambda p, a, b, d: genv2._track(p, a, b, d))

    def reference(path, done):
        anchor, stall, rec, out = np.full(2, np.inf), 0, 0, []
        for t in range(1, len(path)):
            left = done[t] or np.linalg.norm(path[t] - anchor) > pc.stall_radius
            anchor = path[t] if left else anchor
            stall = 0 if left else stall + 1
            trig = stall >= pc.stall_steps
            rec = 0 if done[t] else (pc.recover_steps if trig else max(rec - 1, 0))
            stall = 0 if trig else stall
            out.append(rec)
        return out

    swing = np.array([[6.5 + (t % 2), 8.5] for t in range(16)], np.float32)
    line = np.array([[2.5 + t, 8.5] for t in range(16)], np.float32)
    for path, done in ((swing, [False] * 16), (line, [False] * 16), (swing, [False] * 9 + [True] + [False] * 6)):
        p, got = s.plan, []
        for t in range(1, len(path)):
            p = track(p, jnp.asarray(path[t - 1]), jnp.asarray(path[t]), jnp.asarray(done[t]))
            got.append(int(p.recover))
        assert got == reference(path, done)
    assert max(reference(swing, [False] * 16)) == 3 and max(reference(line, [False] * 16)) == 0
    obs, s = reset_at(6.5, 13.5)  # below the wall: not the safe state
    assert int(s.env.prop) != SS
    rec = s.replace(plan=s.plan.replace(recover=jnp.int32(2)))
    planner = int(jax.jit(lambda o, s: steer(genv2, o, s, params, genv2.shield))(obs, rec))
    learner = ACTION_NAMES.index("L30") if planner != ACTION_NAMES.index("L30") else ACTION_NAMES.index("R30")
    rule = jax.jit(genv2.apply_safe_rule)  # one compile (eager: op by op)
    assert int(rule(s, jnp.int32(learner), params, obs)) == learner  # safe: the learner's
    assert int(rule(rec, jnp.int32(learner), params, obs)) == planner  # recovering: the planner's


def test_shield_counts_a_moving_objects_reading_nearer_by_its_lead():
    """SteerConfig.object_lead on a hand-worked case: one reading straight ahead at d = 2.0 m from
    the rim, every other ray free. The forward step's swept clearance over 1.5 step lengths is
    d - 1.5 = 0.5 m >= 0.25 m (safe). Labelled an object with discs moving 0.3 m a step, the
    reading counts 2 x 0.3 m nearer: 1.4 - 1.5 < 0.25 (refused). A wall, or discs standing still,
    keep it safe."""
    from jaxnav.guided import sensed_safe

    genv, env, params = genv_of()
    obs, s = reset_at(6.5, 8.5)
    assert params.step_length == 1.0 and genv.shield.safety_steps == 1.5 and genv.shield.object_lead == 2.0
    fwd = ACTION_NAMES.index("F")

    fn = jax.jit(lambda o, s, p: sensed_safe(genv, o, s, p, genv.shield)[0][fwd])  # one compile (eager: op by op)

    def forward_safe(wall: bool, speed: float) -> bool:
        o = jnp.ones_like(obs).at[0].set(2.0 / params.max_range).at[NUM_RAYS + 2:2 * NUM_RAYS + 2].set(0.0)
        o = o.at[NUM_RAYS + 2].set(1.0 if wall else 0.0)
        return bool(fn(o, s, params.replace(disc_speed=speed)))

    assert forward_safe(wall=True, speed=0.3) and forward_safe(wall=False, speed=0.0)
    assert not forward_safe(wall=False, speed=0.3)


def test_bearing_option_appends_the_relative_bearing_of_the_waypoint():
    """``bearing=True`` (``--nnql.bearing``): the 21 guided values unchanged, then (1 + sin, 1 + cos)/2
    of the waypoint's bearing relative to the heading, against math.atan2 on a hand-set pose:
    robot at (6.5, 8.5) heading 0.3 rad, waypoint at (9.5, 12.5) (bearing atan2(4, 3))."""
    from jaxnav import belief as bl

    genv, env, params = genv_of()
    gb = GuidedEnv(env, params=params, bearing=True)
    assert gb.observation_space(params).shape == (GUIDED_OBS_SIZE + 2,)
    s = _state_at(env, params, (6.5, 8.5), 0.3)
    lay = genv.layout(s.map.shape)
    p = bl.PlanState(flags=None, tile_t=None, field=jnp.zeros((lay.hc, lay.wc), jnp.int16),
                     target=jnp.asarray(s.target), waypoint=jnp.array([9.5, 12.5], jnp.float32))
    plain = observe(env)(jax.random.key(0), s, params)
    o21 = np.asarray(jax.jit(genv.guide)(plain, s.pos, s.theta, s, p, s.target, params))
    o23 = np.asarray(jax.jit(gb.guide)(plain, s.pos, s.theta, s, p, s.target, params))
    rel = math.atan2(4.0, 3.0) - 0.3
    np.testing.assert_allclose(o23[:GUIDED_OBS_SIZE], o21, atol=1e-6)
    np.testing.assert_allclose(o23[GUIDED_OBS_SIZE:], [0.5 * (1 + math.sin(rel)), 0.5 * (1 + math.cos(rel))], atol=1e-5)
