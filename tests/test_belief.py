"""The occupancy belief (jaxnav/belief.py, issue 16 item 2), against independent references:
a NumPy grid traversal (Amanatides-Woo in float64) and brute-force Bayes in probability space."""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

import helpers
from jaxnav import belief as bl
from jaxnav.planners import reactive
from jaxnav.types import OBJECT, WALL

R_SMALL = 4.0  # the small profile's range


# --------------------------------------------------------------------------------------------
# Maps, envs and NumPy references
# --------------------------------------------------------------------------------------------
def clutter_map(start=(5.3, 4.7), goal=(27.5, 27.5)):
    """Walls and objects of several shapes (32 x 32, K = 16)."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[10:12, 3:14] = WALL
    g[18:27, 20] = WALL
    g[5:8, 18:22] = OBJECT
    g[22:24, 8:11] = OBJECT
    g[14:16, 25:29] = OBJECT
    return helpers.map_from_grid(g, start, goal, 1.0, 16)


def door_map(start=(15.7, 12.4)):
    """A 2-cell WALL across the map at rows 15-16 with a 4 m door at x in [14, 18)."""
    g = np.zeros(helpers.SMALL_SHAPE, np.int8)
    g[15:17, :14] = WALL
    g[15:17, 18:] = WALL
    return helpers.map_from_grid(g, start, (16.0, 29.0), 1.0, 16)


@functools.lru_cache(maxsize=None)
def benv_of(noise: float = 0.0, dropout: float = 0.0, **cfg):
    env, params = helpers.make_env("small")
    params = params.replace(sensor_noise=noise, sensor_dropout=dropout)
    benv = bl.BeliefEnv(env, bl.BeliefConfig(**cfg), plan=None, params=params)
    return benv, params


@functools.lru_cache(maxsize=None)
def reset_batch(benv):
    return jax.jit(jax.vmap(benv.reset_episode, in_axes=(0, 0, 0, 0, None)))


def start_many(benv, params, maps, thetas, seed=0):
    n = len(maps)
    return reset_batch(benv)(jax.random.split(jax.random.key(seed), n), helpers.stack(maps),
                             helpers.stack([helpers.no_discs()] * n), jnp.asarray(thetas, jnp.float32), params)


def np_cells(o, u, length, res=1.0):
    """Cells (row, col) a segment o + t u, t in [0, length], crosses: Amanatides-Woo in float64."""
    o, u = np.asarray(o, np.float64), np.asarray(u, np.float64)
    c = np.floor(o / res).astype(int)
    step = np.where(u > 0, 1, -1)
    with np.errstate(divide="ignore"):
        t_max = np.where(u != 0, ((c + (step > 0)) * res - o) / u, np.inf)
        t_delta = np.where(u != 0, res / np.abs(u), np.inf)
    out = [(c[1], c[0])]
    while True:
        k = int(np.argmin(t_max))
        if t_max[k] > length:
            return out
        c[k] += step[k]
        t_max[k] += t_delta[k]
        out.append((c[1], c[0]))


def np_evidence(pos, theta, obs, r, big, margin, noise_sigma=0.0, n_rays=9):
    """Per ray: (crossed cells, hit cell or None, hit is an object, max-range reading)."""
    out = []
    for i in range(n_rays):
        a = float(theta) + math.radians(40.0 * i)
        u = np.array([math.cos(a), math.sin(a)])
        d = float(obs[i]) * big
        band = max(1e-4 * big, 3 * noise_sigma)
        hit = d < big - band
        if hit:
            crossed = np_cells(pos, u, d + r - 0.01 - 2 * noise_sigma)
            p = np.asarray(pos, np.float64) + (d + r + 0.01 + min(2 * noise_sigma, 0.5)) * u
            cell = (int(np.floor(p[1])), int(np.floor(p[0])))
        else:
            crossed, cell = np_cells(pos, u, big + r - max(margin, band + 0.01)), None
        out.append((crossed, cell, hit and obs[n_rays + 2 + i] < 0.5, not hit))
    return out


def inside(c, shape=helpers.SMALL_SHAPE):
    return 0 <= c[0] < shape[0] and 0 <= c[1] < shape[1]


# --------------------------------------------------------------------------------------------
# Noise off: every cell a ray crossed (or hit) is classified exactly; nothing else is touched
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def drive_fn(benv, params, n_steps):
    policy = reactive.make_policy(params)

    def run(obs, state, key):
        def body(carry, k):
            obs, s = carry
            a = policy(obs, s.env)
            obs2, s2, *_ = jax.vmap(benv.step, in_axes=(0, 0, 0, None))(jax.random.split(k, obs.shape[0]), s, a,
                                                                       params)
            return (obs2, s2), (obs2, s2.env.pos, s2.env.theta, s2.env.time, jax.vmap(benv.logodds)(s2))

        return jax.lax.scan(body, (obs, state), jax.random.split(key, n_steps))[1]

    return jax.jit(run)


def test_noise_free_rays_classify_every_crossed_cell_exactly():
    benv, params = benv_of(obj_decay=0, obj_ttl=10_000)  # a static world: no forgetting
    maps = [clutter_map(), clutter_map((24.6, 3.3)), door_map()]
    obs0, s0 = start_many(benv, params, maps, [0.4, 2.0, 1.5])
    n_steps = 30
    obs, pos, theta, time, logodds = jax.device_get(drive_fn(benv, params, n_steps)(obs0, s0, jax.random.key(1)))
    r, big, margin = params.robot_radius, params.max_range, benv.cfg.max_range_margin
    prior = benv.ev.prior
    for b, m in enumerate(maps):
        truth = np.asarray(m.grid)
        # The belief at the end of the first episode (it restarts at every reset) and its observations.
        ends = [t for t in range(n_steps) if time[t, b] == 0]
        end = ends[0] - 1 if ends else n_steps - 1
        L = logodds[end, b]
        recs = [(np.asarray(obs0[b]), np.asarray(s0.env.pos[b]), float(s0.env.theta[b]))]
        recs += [(obs[t, b], pos[t, b], theta[t, b]) for t in range(end + 1)]
        free, occ = set(), set()
        for o, p, th in recs:
            for crossed, cell, _, _ in np_evidence(p, th, o, r, big, margin):
                free.update(c for c in crossed if inside(c))
                if cell is not None and inside(cell):
                    occ.add(cell)
        assert len(free) > 100 and len(occ) >= 4, (len(free), len(occ))
        assert not free & occ
        for c in free:
            assert truth[c] == 0 and L[c] < 0, (b, c, truth[c], L[c])
        for c in occ:
            assert truth[c] != 0 and L[c] > 0, (b, c, truth[c], L[c])
        untouched = np.ones(truth.shape, bool)
        for c in free | occ:
            untouched[c] = False
        assert (L[untouched] == prior).all(), np.argwhere(untouched & (L != prior))[:5]


# --------------------------------------------------------------------------------------------
# One update is Bayes' rule (brute force, in probabilities); untouched cells keep the prior
# --------------------------------------------------------------------------------------------
def _bayes_reference(benv, params, obs, pos, theta):
    cfg, geo = benv.cfg, benv.geo
    sigma = geo.sigma
    logit = lambda p: math.log(p / (1 - p))
    lr_hit = math.exp(logit(0.5 + (cfg.p_hit - 0.5) * (1.0 if sigma == 0 else math.erf(1.0 / (2 * math.sqrt(2) * sigma)))))
    lr_free = cfg.p_pass / (1 - cfg.p_pass)
    lr_free_max = lr_free ** (1.0 - geo.sensor_dropout)
    num = np.ones(helpers.SMALL_SHAPE)  # product of P(z | occupied) / P(z | free) per cell
    count = np.zeros(helpers.SMALL_SHAPE, int)
    for crossed, cell, _, is_max in np_evidence(pos, theta, obs, params.robot_radius, params.max_range,
                                                cfg.max_range_margin, sigma):
        for c in crossed:
            if inside(c):
                num[c] *= lr_free_max if is_max else lr_free
                count[c] += 1
        if cell is not None and inside(cell):
            num[cell] *= lr_hit
            count[cell] += 1
    p0 = cfg.prior
    post = p0 * num / (p0 * num + (1 - p0))
    # The integer belief saturates at [l_min, l_max] (the robot's own cell: every ray crosses it).
    return np.clip(np.log(post / (1 - post)), cfg.l_min * cfg.unit, cfg.l_max * cfg.unit), count


def test_one_update_equals_brute_force_bayes_and_untouched_cells_keep_the_prior():
    for noise, dropout in ((0.0, 0.0), (0.02, 0.25)):
        benv, params = benv_of(noise, dropout, prior=0.3)
        maps = [clutter_map((6.3, 8.6)), clutter_map((17.4, 9.1))]
        obs, s = jax.device_get(start_many(benv, params, maps, [0.7, -1.9], seed=3))
        L = np.asarray(jax.vmap(benv.logodds)(s))
        u = benv.cfg.unit
        for b in range(len(maps)):
            ref, count = _bayes_reference(benv, params, obs[b], s.env.pos[b], float(s.env.theta[b]))
            touched = count > 0
            assert touched.sum() > 25
            # Each class's evidence is rounded once to whole units: 1/2 unit per term, prior included.
            err = np.abs(L[b] * u - ref)
            assert (err[touched] <= 0.5 * u * (count[touched] + 1) + 1e-6).all(), err[touched].max()
            assert (L[b][~touched] == benv.ev.prior).all()  # untouched: the prior, exactly
            assert benv.ev.prior == round(math.log(0.3 / 0.7) / u)
        if dropout:  # a max-range reading is discounted by the dropout probability
            assert benv.ev.free_max == round(0.75 * math.log(0.3 / 0.7) / u)


# --------------------------------------------------------------------------------------------
# Doors stay free after the robot looks through them from any side
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def fold_fn(benv):
    lay = benv.layout(helpers.SMALL_SHAPE)

    def fold(obs, pos, theta):
        def body(b, x):
            o, p, th = x
            b, _ = bl.update(b, p, th, o, 0, benv.geo, lay, benv.cfg, benv.ev)
            return b, None

        b, _ = jax.lax.scan(body, bl.init_belief(lay, benv.cfg), (obs, pos, theta))
        return bl.logodds_grid(b, 0, lay, benv.cfg, benv.ev)

    return jax.jit(fold)


@functools.partial(jax.jit, static_argnums=1)
def _door_field(occupied, f):
    """The planning grid (``occupied`` grown by the robot radius, unknown = free) at coarse factor ``f``:
    distance field to cell (28, 16) // f (one compile per f; eager, every op compiles on its own)."""
    from jaxnav import grid

    trav = ~grid.inflate(occupied, 1)
    node, east, north = grid.coarse_passability(jnp.pad(trav, 1), f)
    return grid.coarse_distance(grid.coarse_open8(node, east, north), jnp.array([28 // f, 16 // f]), 4096)


def test_door_cells_stay_free_looking_through_a_4m_door_from_any_side():
    from jaxnav import grid

    poses = [(x, y, th) for x, y in ((15.9, 12.6), (12.3, 13.1), (20.2, 11.7), (16.2, 19.3), (11.8, 18.9),
                                     (20.6, 20.2), (13.1, 14.0), (19.2, 17.8))
             for th in (-0.9, 0.35, 1.6, 2.7)]
    door = (slice(15, 17), slice(14, 18))
    for noise, dropout in ((0.0, 0.0), (0.02, 0.25)):
        benv, params = benv_of(noise, dropout)
        maps = [door_map((x, y)) for x, y, _ in poses]
        obs, s = start_many(benv, params, maps, [th for *_, th in poses], seed=7)
        L = np.asarray(fold_fn(benv)(obs, s.env.pos, s.env.theta))
        assert (L[door] < 0).all(), L[door]  # every door cell seen, and free
        assert (L[15:17, 10:14] > 0).sum() >= 4 and (L[15:17, 18:22] > 0).sum() >= 4  # the jambs are seen
        # The planning grid (grown by the robot radius, unknown = free) keeps the door open.
        for f in (1, 2, 4):
            v = _door_field(jnp.asarray(L > 0), f)
            assert int(v[8 // f, 16 // f]) < grid.COARSE_CAP, (noise, f)  # below the wall -> above it


# --------------------------------------------------------------------------------------------
# OBJECT evidence decays and expires; new episodes start from the prior, lazily
# --------------------------------------------------------------------------------------------
def _obs(readings, wall_flags, big=R_SMALL):
    return jnp.concatenate([jnp.asarray(readings, jnp.float32) / big, jnp.zeros(2),
                            jnp.asarray(wall_flags, jnp.float32)])


def test_object_evidence_decays_and_expires_wall_evidence_stays():
    benv, params = benv_of(obj_decay=1, obj_ttl=30)
    lay, cfg, ev, geo = benv.layout(helpers.SMALL_SHAPE), benv.cfg, benv.ev, benv.geo
    upd = jax.jit(lambda b, p, th, o, t: bl.update(b, p, th, o, t, geo, lay, cfg, ev)[0])
    read = jax.jit(lambda b, c, t: bl.logodds_at(b, c, t, lay, cfg, ev))
    pos = jnp.array([10.5, 10.5])
    big = params.max_range
    # Ray 0 (east) hits an object face at x = 13, ray 4 (160 deg) a wall face at x = 8; the rest see nothing.
    a = math.radians(160.0)
    t_wall = (10.5 - 8.0) / -math.cos(a)
    first = _obs([2.0, big, big, big, t_wall - 0.5] + [big] * 4, [0, 0, 0, 0, 1] + [0] * 4)
    obj_cell = jnp.array([10, 13])
    wall_cell = jnp.array([math.floor(10.5 + t_wall * math.sin(a)), 7])
    b = upd(bl.init_belief(lay, cfg), pos, 0.0, first, 0)
    assert int(read(b, obj_cell, 0)) == ev.occ and int(read(b, wall_cell, 0)) == ev.occ
    # Later steps: the robot turned 20 deg (between the two cells' rays), nothing in range.
    quiet = _obs([big] * 9, [0] * 9)
    seen = []
    for t in range(1, 26):
        b = upd(b, pos, math.radians(20.0), quiet, t)
        seen.append(int(read(b, obj_cell, t)))
    assert seen[0] == ev.occ - 1 and all(x >= y for x, y in zip(seen, seen[1:])) and seen[-1] == 0
    assert int(read(b, wall_cell, 25)) == ev.occ  # static evidence does not decay
    # Expiry without decay (the robot far away): object evidence reads 0 after obj_ttl steps.
    b = upd(bl.init_belief(lay, cfg), pos, 0.0, first, 0)
    assert int(read(b, obj_cell, 29)) == ev.occ and int(read(b, obj_cell, 30)) == 0
    assert int(read(b, wall_cell, 30)) == ev.occ


def test_new_episode_reads_the_prior_and_resets_lazily():
    benv, params = benv_of()
    maps = [clutter_map()]
    obs, s = start_many(benv, params, maps, [0.4])
    s = jax.tree.map(lambda x: x[0], s)
    lay = benv.layout(helpers.SMALL_SHAPE)
    b = s.belief
    assert (np.asarray(benv.logodds(s)) != benv.ev.prior).sum() > 30
    b2 = b.replace(episode=b.episode + 1)  # what an auto-reset does: O(1), no array is rewritten
    L2 = np.asarray(bl.logodds_grid(b2, 0, lay, benv.cfg, benv.ev))
    assert (L2 == benv.ev.prior).all()
    np.testing.assert_array_equal(np.asarray(b2.static), np.asarray(b.static))


def test_memory_per_env_on_250m_maps():
    """Bytes per env of the belief and the route belief on thesis-250's 250 x 250 grid (reported)."""
    env, params = helpers.make_env("small")
    geo = bl.Geometry.of(params.replace(max_range=6.0))
    cfg, pcfg = bl.BeliefConfig(), bl.PlanConfig()
    lay = bl.make_layout((250, 250), geo, cfg, pcfg)
    assert (lay.f, lay.hc, lay.wc) == (2, 128, 128)  # 2 m coarse cells, padded to whole tiles
    b = bl.memory_bytes(jax.eval_shape(lambda: bl.init_belief(lay, cfg)))
    p = bl.memory_bytes(jax.eval_shape(lambda: bl.init_plan(lay, jnp.zeros(2))))
    print(f"\nbelief memory per env (250 x 250 map): occupancy {b / 1024:.1f} KiB, route {p / 1024:.1f} KiB")
    assert b <= 140 * 1024 and p <= 52 * 1024  # the object flags' age per tile (2 KiB), not per coarse cell


def test_object_blockage_of_the_route_expires_obj_ttl_steps_after_its_tile_was_last_written():
    """Hand example on a 64 x 64 grid (8-cell tiles, 2-cell coarse cells: 4 x 4 coarse cells per
    tile): coarse cell (5, 9) (tile (1, 2)) is open in the static flags and closed by an object, its
    tile last written at step 40; coarse cell (20, 20) (tile (5, 5)) likewise, written at step 0. The
    route graph reads each closed while ``time - written < obj_ttl`` and open after; a stale tile
    (another episode) reads as free whatever its flags."""
    env, params = helpers.make_env("small")
    geo = bl.Geometry.of(params)
    cfg, pcfg = bl.BeliefConfig(obj_ttl=30), bl.PlanConfig()
    lay = bl.make_layout((64, 64), geo, cfg, pcfg)
    assert (lay.f, lay.tile, lay.hc, lay.ht) == (2, 8, 32, 8)
    b = bl.init_belief(lay, cfg).replace(episode=jnp.int32(3))
    b = b.replace(tile_ep=b.tile_ep.at[1:-1, 1:-1].set(3))  # every tile of this episode
    p = bl.init_plan(lay, jnp.zeros(2))
    free_bits = bl._pack(*(jnp.ones((lay.hc, lay.wc), bool),) * 3)
    flags = free_bits | (free_bits << 3)
    for c in [(5, 9), (20, 20)]:
        flags = flags.at[c].set(free_bits[c] | 0)  # object bits: node closed
    tile_t = p.tile_t.at[1, 2].set(40).at[5, 5].set(0)
    p = p.replace(flags=flags, tile_t=tile_t)
    target = jnp.array([60.5, 60.5])

    def node_open(time, belief=b):
        node = bl._route_nodes(p, belief, jnp.int32(time), target, lay, cfg, geo.resolution)[0]
        return bool(node[5, 9]), bool(node[20, 20])

    assert node_open(0) == (False, False)
    assert node_open(29) == (False, False)
    assert node_open(30) == (False, True)  # (20, 20): obj_ttl steps after its tile's write
    assert node_open(69) == (False, True)
    assert node_open(70) == (True, True)
    stale = b.replace(tile_ep=b.tile_ep.at[2, 3].set(2))  # tile (1, 2) of the last episode
    assert node_open(0, stale) == (True, False)
