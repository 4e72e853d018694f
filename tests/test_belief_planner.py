"""Planning on the belief (issue 16 item 3): the coarse planning grid (jaxnav/grid.py), the
warm-started distance field against an exact replan, the waypoint, and the belief planner
(jaxnav/planners/belief_planner.py) against the reactive navigator on hand-built traps."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import helpers
from jaxnav import belief as bl
from jaxnav import evaluation, grid
from jaxnav.planners import belief_planner, reactive
from jaxnav.types import WALL

MAX_STEPS = 300


def utrap():
    """A U-shaped wall across the start-goal line, its opening toward the start."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[20:22, 8:25] = WALL
    g[10:22, 8:10] = WALL
    g[10:22, 23:25] = WALL
    return helpers.map_from_grid(g, (16.5, 5.5), (16.5, 28.5), 1.0, 16), math.pi / 2


def dead_end():
    """The robot starts in a 5 m corridor pointing at the goal, which lies beyond the closed end."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[13, 6:27] = WALL
    g[19, 6:27] = WALL
    g[13:20, 26] = WALL
    return helpers.map_from_grid(g, (8.5, 16.3), (29.5, 16.5), 1.0, 16), 0.0


def far_door():
    """A wall between start and goal whose only door (5 m) is at its far end."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[15:17, 0:27] = WALL
    return helpers.map_from_grid(g, (6.5, 6.5), (6.5, 27.5), 1.0, 16), math.pi / 2


def open_field():
    return helpers.map_from_grid(np.zeros(helpers.SMALL_SHAPE, np.int8), (3.5, 3.5), (28.5, 28.5), 1.0, 16), 0.7


HAND = {"utrap": utrap, "dead_end": dead_end, "far_door": far_door, "open": open_field}
TRAPS = ("utrap", "dead_end")  # where the reactive navigator fails


def _start(e, params, names):
    made = [HAND[k]() for k in names]
    n = len(made)
    return jax.vmap(e.reset_episode, in_axes=(0, 0, 0, 0, None))(
        jax.random.split(jax.random.key(0), n), helpers.stack([m for m, _ in made]),
        helpers.stack([helpers.no_discs()] * n), jnp.asarray([t for _, t in made], jnp.float32), params)


@pytest.fixture(scope="module")
def rolled():
    env, params = helpers.make_env("small")
    params = params.replace(max_steps=MAX_STEPS)
    benv = bl.BeliefEnv(env)
    lay = benv.layout(helpers.SMALL_SHAPE)
    names = tuple(HAND)
    policy = belief_planner.make_policy(benv, params)
    res = params.resolution

    def exact_error(s):
        """|warm field - exact replan| (m) at the robot's coarse cell, and the exact value there."""
        open8, gc = bl.route_graph(s.plan, s.belief, s.env.time, s.env.target, lay, benv.cfg, res)
        exact = grid.coarse_distance(open8, gc, lay.hc * lay.wc)
        c = bl.coarse_cell(s.env.pos, lay, res)
        ex, warm = exact[c[0], c[1]], s.plan.field[c[0], c[1]]
        ok = ex < grid.COARSE_CAP
        err = jnp.where(ok, jnp.abs(bl.field_metres(warm, lay, res) - bl.field_metres(ex, lay, res)), 0.0)
        return err, jnp.where(ok, bl.field_metres(ex, lay, res), jnp.nan)

    @jax.jit
    def run_belief():
        obs, s = _start(benv, params, names)
        n = obs.shape[0]

        def body(carry, k):
            obs, s, fin, out = carry
            a = policy(obs, s)
            obs, s2, _, term, trunc, info = jax.vmap(benv.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, n), s, a, params)
            err, ex = jax.vmap(exact_error)(s2)
            live = ~fin
            done = (term | trunc) & live
            out = {"success": out["success"] | (done & info["success"]),
                   "collision": out["collision"] | (done & info["collision"]),
                   "steps": jnp.where(done, info["steps"], out["steps"])}
            rec = dict(pos=s.env.pos, wp=s.plan.waypoint, err=err, exact=ex, live=live & ~done)
            return (obs, s2, fin | done, out), rec

        z = jnp.zeros((n,), bool)
        init = (obs, s, z, {"success": z, "collision": z, "steps": jnp.full((n,), MAX_STEPS)})
        (_, _, _, out), rec = jax.lax.scan(body, init, jax.random.split(jax.random.key(1), MAX_STEPS))
        return out, rec

    @jax.jit
    def run_reactive():
        obs, s = _start(env, params, names)
        return evaluation.rollout(env, params, reactive.make_policy(params), obs, s, jax.random.key(1), MAX_STEPS)[0]

    out, rec = jax.device_get(run_belief())
    return dict(names=names, belief=out, rec=rec, reactive=jax.device_get(run_reactive()), params=params, lay=lay)


def test_belief_planner_reaches_goals_where_the_reactive_navigator_fails(rolled):
    names, b, r = rolled["names"], rolled["belief"], rolled["reactive"]
    table = {k: (bool(b["success"][i]), int(b["steps"][i]), bool(r["success"][i])) for i, k in enumerate(names)}
    print("\n(belief success, steps, reactive success):", table)
    assert b["success"].all() and not b["collision"].any(), table
    for k in TRAPS:
        assert not r["success"][names.index(k)], table


def test_warm_field_error_at_the_robot_vs_exact_replan(rolled):
    rec = rolled["rec"]
    live = rec["live"] & np.isfinite(rec["exact"])  # the robot's coarse cell reachable on the belief
    err, exact = rec["err"][live], rec["exact"][live]
    rel = err / np.maximum(exact, 1.0)
    print(f"\nfield error at the robot vs exact replan ({rolled['lay'].hc}x{rolled['lay'].wc} coarse grid, "
          f"{bl.PlanConfig().sweeps} sweeps/step): mean {err.mean():.2f} m, p95 {np.percentile(err, 95):.2f} m, "
          f"max {err.max():.2f} m; exact on {np.mean(err == 0):.0%} of steps; mean relative {rel.mean():.1%}")
    assert np.mean(err == 0) >= 0.8 and rel.mean() <= 0.05


def test_waypoint_is_near_and_held(rolled):
    rec, params = rolled["rec"], rolled["params"]
    live = rec["live"]
    d = np.linalg.norm(rec["wp"] - rec["pos"], axis=-1)[live]
    assert d.max() <= bl.PlanConfig().lookahead + 2.0 * params.step_length + 1e-3
    changes = (np.any(rec["wp"][1:] != rec["wp"][:-1], axis=-1) & live[1:]).sum()
    assert changes <= 0.6 * live.sum(), (changes, live.sum())  # hysteresis: not a new waypoint every step


@functools.partial(jax.jit, static_argnums=1)
def _coarse_field(g, f):
    """(open8, distance field to cell (28, 4) // f) of the grid ``g`` grown by one cell, at coarse factor
    ``f`` (one compile per f for all the maps below; eager, every op compiles on its own)."""
    trav = ~grid.inflate(g, 1)
    node, east, north = grid.coarse_passability(jnp.pad(trav, 1), f)
    open8 = grid.coarse_open8(node, east, north)
    return open8, grid.coarse_distance(open8, jnp.array([28 // f, 4 // f]), 4096)


def test_coarse_passability_keeps_unaligned_doors_open_and_walls_closed():
    """A 4 m door whose opening straddles coarse blocks stays open; a wall straddling blocks stays closed."""
    for off in (0, 1, 2, 3):
        g = np.zeros((32, 32), bool)
        g[15:17, :] = True  # a 2-cell wall ...
        g[15:17, 9 + off:13 + off] = False  # ... with a 4 m door, shifted against the blocks
        for f in (1, 2, 4):
            _, v = _coarse_field(jnp.asarray(g), f)
            assert int(v[4 // f, 4 // f]) < grid.COARSE_CAP, (off, f)
    g = np.zeros((32, 32), bool)
    g[14:16, :] = True  # a closed wall; grown to rows 13-16 it straddles the 4-cell blocks 12-15 and 16-19
    for f in (1, 2, 4):
        open8, v = _coarse_field(jnp.asarray(g), f)
        assert int(v[4 // f, 4 // f]) == grid.COARSE_CAP, f
        # The octile warm start, relaxed long enough, reaches the exact field.
        v0 = grid.coarse_octile(v.shape, jnp.array([28 // f, 4 // f]))
        w = jax.lax.fori_loop(0, 400, lambda _, x: grid.coarse_relax(x, open8, jnp.array([28 // f, 4 // f])), v0)
        reach = v < grid.COARSE_CAP
        np.testing.assert_array_equal(np.asarray(w)[np.asarray(reach)], np.asarray(v)[np.asarray(reach)])


def _numpy_coarse_field(g: np.ndarray, inflate: int, f: int, hc: int, wc: int, goal_cell) -> np.ndarray:
    """Reference of the known-map field: the coarse graph of ``grid.coarse_passability`` /
    ``coarse_open8``'s docstrings built in NumPy from the true grid, then Dijkstra (costs 5 / 7)."""
    import heapq

    H, W = hc * f + 2, wc * f + 2
    occ = np.ones((H, W), bool)
    occ[1:1 + g.shape[0], 1:1 + g.shape[1]] = g != 0
    pad = np.pad(occ, inflate, constant_values=True)
    grown = np.zeros_like(occ)
    for di in range(2 * inflate + 1):
        for dj in range(2 * inflate + 1):
            grown |= pad[di:di + H, dj:dj + W]
    trav = ~grown
    core = trav[1:-1, 1:-1]
    node = core.reshape(hc, f, wc, f).any(axis=(1, 3))
    east = np.zeros((hc, wc), bool)
    north = np.zeros((hc, wc), bool)
    for i in range(hc):
        for j in range(wc):
            rows = range(1 + i * f, 1 + (i + 1) * f)
            east[i, j] = any(trav[r, (j + 1) * f] and trav[r, (j + 1) * f + 1] for r in rows)
            cols = range(1 + j * f, 1 + (j + 1) * f)
            north[i, j] = any(trav[(i + 1) * f, c] and trav[(i + 1) * f + 1, c] for c in cols)
    node[goal_cell] = True
    ok = lambda i, j: 0 <= i < hc and 0 <= j < wc and node[i, j]

    def straight(i, j, di, dj):  # the edge between (i, j) and its 4-neighbour
        if not (ok(i, j) and ok(i + di, j + dj)):
            return False
        if di == 0:
            return east[i, min(j, j + dj)]
        return north[min(i, i + di), j]

    dist = np.full((hc, wc), grid.COARSE_CAP, np.int64)
    dist[goal_cell] = 0
    heap = [(0, goal_cell)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if (di, dj) == (0, 0):
                    continue
                if di == 0 or dj == 0:
                    allowed, c = straight(i, j, di, dj), grid.COARSE_STRAIGHT
                else:  # both L-shaped detours open (the graph is symmetric: moves in = moves out)
                    allowed = (straight(i, j, di, 0) and straight(i + di, j, 0, dj)
                               and straight(i, j, 0, dj) and straight(i, j + dj, di, 0))
                    c = grid.COARSE_DIAG
                if allowed and d + c < dist[i + di, j + dj]:
                    dist[i + di, j + dj] = d + c
                    heapq.heappush(heap, (d + c, (i + di, j + dj)))
    return dist


def test_known_map_ablation_starts_from_the_true_maps_exact_field():
    """``PlanConfig.known_map``: at the reset the route field is the true map's exact one (a NumPy
    Dijkstra on the coarse graph built from the true grid), the first waypoint leads to the far
    door (the belief route, knowing nothing, aims straight at the wall), and the field stays exact."""
    env, params = helpers.make_env("small")
    m, theta = far_door()
    known = bl.BeliefEnv(env, plan=bl.PlanConfig(known_map=True))
    plain = bl.BeliefEnv(env)
    lay = known.layout(helpers.SMALL_SHAPE)

    @jax.jit
    def start_and_step():
        out = []
        for e in (known, plain):
            obs, s = e.reset_episode(jax.random.key(0), m, helpers.no_discs(), jnp.float32(theta), params)
            _, s2, *_ = e.step(jax.random.key(1), s, jnp.int32(0), params)
            out.append((s.plan.field, s.plan.waypoint, s2.plan.field))
        return out

    (field, wp, field2), (_, wp_plain, _) = jax.device_get(start_and_step())
    g = np.asarray(m.grid)
    gc = tuple(int(x) for x in np.floor(np.asarray(m.goal)[::-1] / (params.resolution * lay.f)))
    ref = _numpy_coarse_field(g, lay.inflate, lay.f, lay.hc, lay.wc, gc)
    np.testing.assert_array_equal(field.astype(np.int64), ref)
    np.testing.assert_array_equal(field2, field)  # the sweeps keep an exact field
    assert wp[0] > m.start[0] + 2.0, wp  # toward the door at the wall's far end (x > 27 m)
    assert abs(wp_plain[0] - m.start[0]) < 2.0, wp_plain  # the unknown map: straight at the goal
