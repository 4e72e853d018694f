"""The pose POMDP of jaxnav.localization (issue 17) against independent references.

- T: every row sums to 1, and each action's stencil matches a Monte Carlo of the env's own
  ``world.motion`` (poses uniform in a cell and a heading bin, binned after the move).
- Z: the noise-free readings of every state equal a float64 NumPy raycast (test_geometry's
  ``ref_cast``, every occupied cell as a square); the reading density integrates to 1.
- Eq. 4.20: the jitted, vmapped histogram filter equals a brute-force NumPy enumeration (dense T
  built state by state from the stencil and the blocked-move rule, Z from the float64 raycast and a
  float64 reading model) on 3×3 maps with 4 headings, to 1e-6, and sums to 1 after every step.
- Eq. 4.22: Pr(o | f, a) sums to 1 over a discretized o (3 bins per ray: all 3^9 vectors).
- Noise off, lattice moves, an asymmetric map: the belief collapses onto the true state.
- The particle filter agrees with the histogram filter (total variation after binning).
"""
from __future__ import annotations

import functools
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import map_from_grid, no_discs as _no_discs
from jaxnav import sensors, world
from jaxnav.localization import (LocalizationConfig, Localizer, motion_stencil, systematic_resample,
                                 total_variation)
from jaxnav.planners.qmdp import QMDPConfig, qmdp_action, q_table
from jaxnav.types import NUM_ACTIONS, EnvParams
from test_geometry import ref_cast

NOISY = EnvParams(max_range=6.0, heading_noise=0.15, step_noise=0.1, sensor_noise=0.03, sensor_dropout=0.05)
GRIDS_3X3 = [np.array([[0, 0, 1], [0, 0, 0], [0, 0, 0]], np.int8),
             np.array([[0, 0, 0], [0, 2, 0], [0, 0, 1]], np.int8)]


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


# The env's own sensor and motion, jitted once for every test (eager calls cost seconds at -O0).
_sense = jax.jit(lambda key, pos, theta, m, params: sensors.sense(key, pos, theta, m, _no_discs(), params)[0])
_motion = jax.jit(lambda key, pos, theta, a, params: world.motion(key, pos, theta, a, params)[:2])


# --------------------------------------------------------------------------------------------
# NumPy references (float64)
# --------------------------------------------------------------------------------------------
def ref_reading_prob(z, e, rm):
    """p(z | e) of one reading, float64: the module docstring's mixture, written out again."""
    phi = lambda x: 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))
    pg = 1.0 - rm.p_dropout - rm.p_outlier
    lo, hi = rm.min_range, rm.max_range
    if z >= hi * (1 - 1e-6):
        return rm.p_dropout + pg * (1.0 - phi((hi - e) / rm.sigma))
    if z <= lo + 1e-6 * hi:
        return pg * phi((lo - e) / rm.sigma)
    return pg * math.exp(-0.5 * ((z - e) / rm.sigma) ** 2) / (rm.sigma * math.sqrt(2 * math.pi)) + rm.p_outlier / (hi - lo)


def ref_states(free, n):
    return [(k, r, c) for k in range(n) for r in range(free.shape[0]) for c in range(free.shape[1]) if free[r, c]]


def ref_transition(stencil, free, a):
    """Dense T(s, a, s') [S, S], state by state: stencil weights, blocked moves stay in their cell."""
    n, d = stencil.n_headings, stencil.d
    h, w = free.shape
    states = ref_states(free, n)
    index = {s: i for i, s in enumerate(states)}
    t = np.zeros((len(states), len(states)))
    for (k, r, c), i in index.items():
        for jj in range(stencil.w_source.shape[2]):
            k2 = (k + stencil.j_min[a] + jj) % n
            for dr in range(-d, d + 1):
                for dc in range(-d, d + 1):
                    wgt = stencil.w_source[a, k, jj, dr + d, dc + d]
                    if wgt == 0.0:
                        continue
                    r2, c2 = r + dr, c + dc
                    if 0 <= r2 < h and 0 <= c2 < w and free[r2, c2]:
                        t[i, index[(k2, r2, c2)]] += wgt
                    else:
                        t[i, index[(k2, r, c)]] += wgt
    return t


def ref_expected(grid, params, n):
    """Noise-free readings [S, 9] of every state from the float64 reference raycast."""
    free = grid == 0
    out = []
    for k, r, c in ref_states(free, n):
        theta = 2 * math.pi * k / n
        theta = (theta + math.pi) % (2 * math.pi) - math.pi
        offs = np.deg2rad(sensors.ray_offsets_deg())
        dirs = np.stack([np.cos(theta + offs), np.sin(theta + offs)], -1)
        t, _ = ref_cast(grid, params.resolution, np.array([c + 0.5, r + 0.5]) * params.resolution, dirs)
        out.append(np.maximum(np.clip(t - params.robot_radius, 0.0, params.max_range), params.min_range))
    return np.array(out)


def to_flat(f, free):
    """A belief [n, H, W] as the vector over ref_states."""
    f = np.asarray(f, np.float64)
    return np.array([f[k, r, c] for k, r, c in ref_states(free, f.shape[0])])


# --------------------------------------------------------------------------------------------
# Shared jitted functions (compiled once per shape)
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def loc_3x3():
    loc = Localizer(NOISY, LocalizationConfig(n_headings=4))
    maps = stack([map_from_grid(g, (0.5, 0.5), (2.5, 2.5), max_boxes=4) for g in GRIDS_3X3])
    return loc, maps, jax.jit(jax.vmap(loc.model))(maps)


@functools.lru_cache(maxsize=None)
def jit_update(loc):
    return jax.jit(jax.vmap(loc.update))


# --------------------------------------------------------------------------------------------
# Config
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("field,value,allowed", [
    ("n_headings", 0, "integers >= 1 (default 72)"), ("sensor_model", "lidar", "'rays', 'field'"),
    ("p_outlier", 1.0, "floats in [0, 1)"), ("sigma_min", -1.0, "None or floats > 0"), ("field_factor", 0, "integers >= 1"),
    ("resample_threshold", 2.0, "floats in [0, 1]")])
def test_config_errors_name_the_field(field, value, allowed):
    with pytest.raises(ValueError, match=re.escape(f"LocalizationConfig.{field}={value!r}: allowed values are {allowed}")):
        LocalizationConfig(**{field: value}).validate()
    with pytest.raises(ValueError, match="QMDPConfig.rule='x'"):
        QMDPConfig(rule="x").validate()


# --------------------------------------------------------------------------------------------
# T
# --------------------------------------------------------------------------------------------
def test_stencil_rows_sum_to_one_and_default_turns_are_whole_bins():
    st = motion_stencil(72, 1.0, 1.0, 0.0, 0.0)
    np.testing.assert_allclose(st.w_source.sum(axis=(2, 3, 4)), 1.0, atol=1e-12)
    assert st.w_source.shape[2] == 1  # noise off, 5° bins: every turn of eq. 5.12 is one heading offset
    assert list(st.j_min) == [0, 6, 9, 12, -6, -9, -12, 0]
    st = motion_stencil(4, 1.0, 1.0, 0.15, 0.1)
    np.testing.assert_allclose(st.w_source.sum(axis=(2, 3, 4)), 1.0, atol=1e-12)


def test_stencil_matches_monte_carlo_of_world_motion():
    """Poses uniform in cell (0, 0) and heading bin k, moved by world.motion (the env's slip noise),
    binned: the empirical distribution over (heading offset, cell offset) matches the stencil."""
    n, params = 8, NOISY
    st = motion_stencil(n, 1.0, 1.0, params.heading_noise, params.step_noise, 16, 9)
    w = 2 * math.pi / n
    p = 40_000
    key = jax.random.PRNGKey(1)
    k_pos, k_th, k_move = jax.random.split(key, 3)
    pos = jax.random.uniform(k_pos, (p, 2)) + 10.0  # cell (10, 10): no border
    for a, k in ((0, 0), (2, 1), (6, 3), (7, 2)):
        theta = (k + jax.random.uniform(jax.random.fold_in(k_th, a), (p,)) - 0.5) * w
        keys = jax.random.split(jax.random.fold_in(k_move, a), p)
        new, th, _, _ = jax.vmap(world.motion, in_axes=(0, 0, 0, None, None))(keys, pos, theta, jnp.int32(a), params)
        kb = np.floor(np.asarray(th) / w + 0.5).astype(int) % n
        dc = np.floor(np.asarray(new[:, 0])).astype(int) - 10
        dr = np.floor(np.asarray(new[:, 1])).astype(int) - 10
        emp = np.zeros_like(st.w_source[a, k])
        jj = (kb - k - st.j_min[a]) % n
        assert jj.max() < emp.shape[0] and np.abs(dr).max() <= st.d and np.abs(dc).max() <= st.d
        np.add.at(emp, (jj, dr + st.d, dc + st.d), 1.0 / p)
        tv = 0.5 * np.abs(emp - st.w_source[a, k]).sum()
        assert tv < 0.02, (a, k, tv)


# --------------------------------------------------------------------------------------------
# Z
# --------------------------------------------------------------------------------------------
def test_expected_readings_equal_float64_raycast():
    loc, maps, models = loc_3x3()
    for b, g in enumerate(GRIDS_3X3):
        ref = ref_expected(g, NOISY, 4)
        e = np.asarray(models.expected[b])[..., 0, :]  # [n, H, W, 9] (one sub-pose: the centre)
        got = np.array([e[k, r, c] for k, r, c in ref_states(g == 0, 4)])
        np.testing.assert_allclose(got, ref, atol=1e-5)


@pytest.mark.parametrize("ir", [False, True])
def test_reading_density_integrates_to_one(ir):
    params = EnvParams(max_range=0.3, min_range=0.04, sensor_noise=0.01, ir_robotino=True, resolution=0.05) if ir \
        else NOISY
    rm = Localizer(params, LocalizationConfig(n_headings=4)).readings
    lo, hi = rm.min_range, rm.max_range
    zs = np.linspace(lo, hi, 8_001)[1:-1]
    ll = jax.jit(rm.log_likelihood)
    for e in (lo, 0.5 * (lo + hi), 0.9 * hi, hi):
        dens = np.exp(np.asarray(ll(jnp.asarray(zs, jnp.float32), jnp.float32(e))), dtype=np.float64)
        ends = np.exp(np.asarray(ll(jnp.array([lo, hi], jnp.float32), jnp.float32(e))), dtype=np.float64)
        total = np.trapezoid(dens, zs) + ends.sum()
        assert abs(total - 1.0) < 2e-3, (ir, e, total)
        bins = np.asarray(rm.bin_probs(jnp.float32(e), jnp.linspace(lo, hi, 5)))
        assert abs(bins.sum() - 1.0) < 1e-5
        if not ir:  # the float64 reference of the same mixture
            for z in (lo, 0.3 * hi, e if lo < e < hi else 0.5 * hi, hi):
                p = float(np.exp(ll(jnp.float32(z), jnp.float32(e))))
                assert abs(p - ref_reading_prob(z, e, rm)) < 1e-5 * max(1.0, p)


# --------------------------------------------------------------------------------------------
# Eq. 4.20 and 4.22
# --------------------------------------------------------------------------------------------
def test_histogram_filter_equals_bruteforce_enumeration():
    loc, maps, models = loc_3x3()
    update = jit_update(loc)
    rm = loc.readings
    refs = []
    for b, g in enumerate(GRIDS_3X3):
        free = g == 0
        t = [ref_transition(loc.stencil, free, a) for a in range(NUM_ACTIONS)]
        np.testing.assert_allclose(np.stack(t).sum(-1), 1.0, atol=1e-12)
        refs.append((free, t, ref_expected(g, NOISY, 4)))
    f = jax.vmap(loc.uniform_prior)(models)
    f_ref = [to_flat(f[b], refs[b][0]) for b in range(2)]
    err = 0.0
    rng = np.random.default_rng(0)
    key = jax.random.PRNGKey(3)
    pos = jnp.array([[1.3, 0.6], [0.4, 2.2]])
    theta = jnp.array([0.3, -2.0])
    for step in range(5):
        actions = rng.integers(0, NUM_ACTIONS, size=2)
        key, k_move, k_sense = jax.random.split(key, 3)
        z = []
        for b in range(2):  # the true robot: the env's motion and sensor with their noise
            p2, th2 = _motion(jax.random.fold_in(k_move, b), pos[b], theta[b], jnp.int32(actions[b]), NOISY)
            p2 = jnp.clip(p2, 0.55, 2.45)
            pos, theta = pos.at[b].set(p2), theta.at[b].set(th2)
            m_b = jax.tree.map(lambda x: x[b], maps)
            z.append(_sense(jax.random.fold_in(k_sense, b), p2, th2, m_b, NOISY))
        z = jnp.stack(z)
        zn = np.asarray(z, np.float64)
        f_prev = f
        f = update(models, f, jnp.asarray(actions, jnp.int32), z)
        for b in range(2):
            free, t, e = refs[b]
            pred = t[actions[b]].T @ to_flat(f_prev[b], free)  # eq. 4.20 from the same f_t
            chained = t[actions[b]].T @ f_ref[b]  # and from the reference's own f_t
            lik = np.array([np.prod([ref_reading_prob(zn[b, i], e[s, i], rm) for i in range(9)])
                            for s in range(len(e))])
            post = lik * pred
            np.testing.assert_allclose(to_flat(f[b], free), post / post.sum(), atol=1e-6, err_msg=f"step {step} robot {b}")
            f_ref[b] = lik * chained / np.sum(lik * chained)  # float32 rounding compounds over steps: 1e-5
            np.testing.assert_allclose(to_flat(f[b], free), f_ref[b], atol=1e-5, err_msg=f"step {step} robot {b}")
            assert abs(float(jnp.sum(f[b])) - 1.0) < 1e-5
            assert float(jnp.sum(jnp.where(models.free[b][None], 0.0, f[b]))) == 0.0


def test_observation_probability_sums_to_one_over_discretized_o():
    loc, maps, models = loc_3x3()
    model = jax.tree.map(lambda x: x[0], models)
    f = jit_update(loc)(models, jax.vmap(loc.uniform_prior)(models), jnp.array([1, 1]), models.expected[:, 1, 1, 1, 0])[0]
    edges = jnp.array([0.0, 1.0, 2.0, 6.0])
    combos = jnp.asarray(np.stack(np.meshgrid(*[np.arange(3)] * 9, indexing="ij"), -1).reshape(-1, 9))
    total = jax.jit(lambda a: jax.vmap(lambda o: loc.binned_observation_probability(model, f, a, o, edges))(combos))
    for a in (0, 3, 7):
        pr = total(jnp.int32(a))
        assert abs(float(jnp.sum(pr)) - 1.0) < 1e-5, a
        assert float(jnp.min(pr)) >= 0.0


# --------------------------------------------------------------------------------------------
# Collapse, particles, acting
# --------------------------------------------------------------------------------------------
ASYM = np.zeros((8, 10), np.int8)
ASYM[2:4, 2:5] = 1  # an L of walls and an object: no symmetry of the map maps it onto itself
ASYM[4:6, 2] = 1
ASYM[5:7, 7] = 2


@pytest.mark.parametrize("sensor_model", ["rays", "field"])
def test_noise_free_lattice_moves_collapse_onto_the_true_state(sensor_model):
    params = EnvParams(max_range=6.0)
    loc = Localizer(params, LocalizationConfig(n_headings=36, sigma_min=0.05, p_outlier=0.01, sensor_model=sensor_model,
                                               field_factor=4))
    m = map_from_grid(ASYM, (0.5, 0.5), (9.5, 7.5), max_boxes=8)
    model = jax.jit(loc.model)(m)
    pos, theta = jnp.array([6.5, 1.5]), jnp.float32(0.0)
    sense = lambda p, t: _sense(jax.random.PRNGKey(0), p, t, m, params)
    f = loc.correct(model, loc.uniform_prior(model), sense(pos, theta))
    update = jax.jit(loc.update)
    probs = []
    for a in (0, 0, 7, 0, 7, 7):  # F, F, B, ...: whole cells along +x, headings unchanged
        pos, theta = _motion(jax.random.PRNGKey(0), pos, theta, jnp.int32(a), params)
        f = update(model, f, jnp.int32(a), sense(pos, theta))
        k, r, c = loc.state_of(pos, theta)
        probs.append(float(f[k, r, c]))
    if sensor_model == "rays":
        assert probs[-1] > 0.99 and max(probs[:3]) > 0.5, probs
        np.testing.assert_allclose(loc.mode(f)[0], pos, atol=1e-5)
    else:  # the likelihood field is blunter (max-range readings say nothing; interpolation blurs the surface)
        assert min(probs) > 0.1 and probs[-1] > 0.3, probs


def test_systematic_resample_keeps_counts_within_one():
    w = np.random.default_rng(0).dirichlet(np.ones(50)).astype(np.float32)
    w = jnp.asarray(w / w.sum())
    idx = np.asarray(systematic_resample(jax.random.PRNGKey(1), w))
    counts = np.bincount(idx, minlength=50)
    expect = np.asarray(w) * 50
    assert np.all(np.abs(counts - expect) < 1.0 + 1e-4)


def test_particle_filter_agrees_with_histogram_filter():
    """Both filters on a small noisy map, two robots vmapped, the same actions and readings; total
    variation of the binned particles against the histogram belief (reported):

    - one step from the same belief: particles drawn from the histogram's f_t (uniform within each
      state, as the histogram assumes), one ``pf_step``, against the histogram's f_{t+1};
    - free running: both filters from the same uniform prior for three steps.

    The histogram scores a state by the mean likelihood of 27 sub-poses (``z_subsamples=3``; by the
    centre alone it is ~0.5 away). Free running, the particles keep where in a cell the pose is and
    the histogram cannot (its belief is uniform within a state), so the gap grows as the belief gets
    sharper than a cell; 0.5 m × 15° states bring it to <= 0.11 (docs/LOCALIZATION.md)."""
    params = EnvParams(max_range=6.0, heading_noise=0.2, step_noise=0.2, sensor_noise=0.1)
    cfg = LocalizationConfig(n_headings=12, sigma_min=1.0, z_subsamples=3, resample_threshold=0.5)
    loc = Localizer(params, cfg)
    exact = params.replace(heading_noise=0.0, step_noise=0.0)
    grid = np.zeros((6, 7), np.int8)
    grid[2:4, 4] = 1
    grid[4, 1] = 1
    m = map_from_grid(grid, (0.5, 0.5), (6.5, 5.5), max_boxes=8)
    n_part, robots = 50_000, 2
    actions = jnp.array([[0, 0], [2, 4], [7, 7]], jnp.int32)  # [T, robots]: collision-free paths
    pos, theta = jnp.array([[1.5, 1.5], [5.5, 4.8]]), jnp.array([0.1, 3.14])

    @jax.jit
    def run(key, pos, theta):
        k_init, k_run = jax.random.split(key)
        model = loc.model(m)
        f0 = loc.uniform_prior(model)
        parts = jax.vmap(lambda k: loc.sample_particles(k, f0, n_part))(jax.random.split(k_init, robots))
        binned = jax.vmap(lambda pp: loc.bin_particles(pp, f0.shape[1:]))
        pf_step = jax.vmap(loc.pf_step, in_axes=(0, None, 0, 0, 0))

        def step(carry, x):
            f, parts, pos, theta = carry
            a, k = x
            k_m, k_s, k_pf, k_draw, k_one = jax.random.split(k, 5)
            pos, theta, _, _ = jax.vmap(world.motion, in_axes=(0, 0, 0, 0, None))(
                jax.random.split(k_m, robots), pos, theta, a, exact)  # a likely path of the noisy model
            clear = jax.vmap(lambda q: world.clearance(q, m, _no_discs(), params))(pos)
            z = jax.vmap(lambda p, t, kk: sensors.sense(kk, p, t, m, _no_discs(), params)[0])(
                pos, theta, jax.random.split(k_s, robots))
            drawn = jax.vmap(lambda kk, ff: loc.sample_particles(kk, ff, n_part))(jax.random.split(k_draw, robots), f)
            one = pf_step(jax.random.split(k_one, robots), model, drawn, a, z)
            f = jax.vmap(loc.update, in_axes=(None, 0, 0, 0))(model, f, a, z)
            parts = pf_step(jax.random.split(k_pf, robots), model, parts, a, z)
            tv_one = jax.vmap(total_variation)(f, binned(one))
            tv_run = jax.vmap(total_variation)(f, binned(parts))
            gap = jnp.linalg.norm(jax.vmap(loc.mean_position)(f) - jnp.sum(parts.weight[..., None] * parts.pos, axis=1),
                                  axis=-1)
            return (f, parts, pos, theta), (jnp.stack([tv_one, tv_run, gap]), clear)

        f = jnp.broadcast_to(f0, (robots,) + f0.shape)
        return jax.lax.scan(step, (f, parts, pos, theta), (actions, jax.random.split(k_run, actions.shape[0])))[1]

    stats, clear = run(jax.random.PRNGKey(7), pos, theta)
    assert float(jnp.min(clear)) > params.d_col  # the true robots never collide (the env would end the episode)
    tv_one, tv_run, gap = np.moveaxis(np.asarray(stats), 1, 0)  # [T, robots] each
    print(f"particle vs histogram filter (1 m x 30 deg states), per step x robot: total variation one step from "
          f"the same belief\n{np.round(tv_one, 3)}\nfree running\n{np.round(tv_run, 3)}\n"
          f"free-running mean-position gap (m)\n{np.round(gap, 3)}")
    # Measured (this seed): one step <= 0.17, free running <= 0.14 after one step and <= 0.45 after three, gap <= 0.25 m.
    # Two particle filters of 50,000 differ by 0.03-0.2 from each other on these beliefs (Monte Carlo noise).
    assert tv_one.max() < 0.25, tv_one
    assert tv_run[0].max() < 0.2 and tv_run.max() < 0.6 and gap.max() < 0.4, (tv_run, gap)


def test_qmdp_on_a_point_belief_drives_to_the_goal():
    """Known start (a point prior), noise off: QMDP on the belief reaches the goal of a small map."""
    from jaxnav.grid import planning_grid
    from jaxnav.planners.dp import value_iteration
    params = EnvParams(max_range=6.0, d_win=1.0)
    loc = Localizer(params, LocalizationConfig(n_headings=36, sigma_min=0.3))
    grid = np.zeros((12, 12), np.int8)
    grid[4:8, 3:7] = 1  # a block between start and goal, and an object
    grid[8:10, 8] = 2
    m = map_from_grid(grid, (2.5, 2.5), (10.5, 9.5), max_boxes=8)
    cfg = QMDPConfig()

    @jax.jit
    def plan(m):
        model = loc.model(m)
        free, tc, _ = planning_grid(m, params.resolution, params.robot_radius)
        return model, q_table(loc, model, value_iteration(free, tc)[0], cfg)

    model, q = plan(m)
    pos, theta = jnp.array([2.5, 2.5]), jnp.float32(0.0)
    sense = lambda p, t: sensors.sense(jax.random.PRNGKey(0), p, t, m, _no_discs(), params)[0]
    f = loc.point_prior(model, pos, theta)

    def step(carry, _):
        f, pos, theta, done = carry
        z = sense(pos, theta)
        a = qmdp_action(loc, q, f, z, cfg)
        p2, t2, _, _ = world.motion(jax.random.PRNGKey(0), pos, theta, a, params)
        f2 = loc.update(model, f, a, sense(p2, t2))
        keep = lambda x, y: jnp.where(done, x, y)
        done2 = done | (jnp.linalg.norm(p2 - m.goal) <= params.d_win)
        pos = keep(pos, p2)
        return (keep(f, f2), pos, keep(theta, t2), done2), world.clearance(pos, m, _no_discs(), params)

    (f, pos, theta, done), clear = jax.jit(lambda c: jax.lax.scan(step, c, None, length=25))(
        (f, pos, theta, jnp.bool_(False)))
    assert bool(done), pos
    assert float(jnp.min(clear)) > params.d_col


def test_kidnap_term_of_t_and_recovery_after_a_kidnapping():
    """``p_kidnap``: the prediction is exactly (1 - p) T f + p U (U uniform over S; rows of T still
    sum to 1), the particle filter redraws about that share uniformly, and after the robot is carried
    off (unknown to the filter) the belief with the kidnap term finds its new pose, the plain one not."""
    params = EnvParams(max_range=6.0)
    cfg = dict(n_headings=36, sigma_min=0.05, p_outlier=0.01)
    plain, kid = Localizer(params, LocalizationConfig(**cfg)), Localizer(params, LocalizationConfig(**cfg, p_kidnap=0.02))
    m = map_from_grid(ASYM, (0.5, 0.5), (9.5, 7.5), max_boxes=8)
    model = jax.jit(plain.model)(m)
    f = plain.point_prior(model, jnp.array([6.5, 1.5]), jnp.float32(0.0))
    for a in (0, 3, 7):
        want = 0.98 * plain.predict(model, f, jnp.int32(a)) + 0.02 * plain.uniform_prior(model)
        got = kid.predict(model, f, jnp.int32(a))
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-7)
        assert abs(float(jnp.sum(got)) - 1.0) < 5e-5  # float32 sums of 2,880 states
    parts = plain.sample_particles(jax.random.PRNGKey(1), f, 4000)
    moved = jax.jit(kid.move_particles)(jax.random.PRNGKey(2), model, parts, jnp.int32(0))
    stay = jax.jit(plain.move_particles)(jax.random.PRNGKey(2), model, parts, jnp.int32(0))
    jumped = float(jnp.mean(jnp.any(jnp.abs(moved.pos - stay.pos) > 1e-6, axis=-1)))
    assert 0.01 < jumped < 0.03, jumped  # 2% of 4,000 (a redraw can land on its own place: never in practice)

    sense = lambda p, t: _sense(jax.random.PRNGKey(0), p, t, m, params)
    pos, theta = jnp.array([6.5, 1.5]), jnp.float32(0.0)
    beliefs = {}
    for name, loc in (("plain", plain), ("kidnap", kid)):
        update = jax.jit(loc.update)
        f = loc.correct(model, loc.uniform_prior(model), sense(pos, theta))
        p, t = pos, theta
        for a in (0, 0, 7):
            p, t = _motion(jax.random.PRNGKey(0), p, t, jnp.int32(a), params)
            f = update(model, f, jnp.int32(a), sense(p, t))
        p, t = jnp.array([1.5, 6.5]), jnp.float32(0.0)  # carried off to the other side of the walls
        probs = []
        for a in (0, 0, 7, 7, 0, 7):
            p, t = _motion(jax.random.PRNGKey(0), p, t, jnp.int32(a), params)
            f = update(model, f, jnp.int32(a), sense(p, t))
            k, r, c = loc.state_of(p, t)
            probs.append(float(f[k, r, c]))
        beliefs[name] = probs
    assert beliefs["kidnap"][-1] > 0.9 and beliefs["plain"][-1] < 0.5, beliefs


def test_localized_env_tracks_the_pose_and_sees_a_kidnapping():
    """``LocalizedEnv`` (issue 17 (c)): started at the true pose (noise-free 'small' world) its
    estimate stays within 0.6 m while the robot drives toward the goal, and at reset V/I equal the
    env's own (the estimate is the true pose); the kidnapping at step 3 shows as a jump of the
    estimate's error; bad settings name the field. (One wrapper, one compile.)"""
    import jaxnav
    from jaxnav.localization import LocalizedEnv

    env, params = jaxnav.make("small")
    loc_cfg = LocalizationConfig(n_headings=36, sensor_model="rays")
    kid = LocalizedEnv(env, params, loc_cfg, particles=64, prior="known", kidnap_at=3)
    key = jax.random.PRNGKey(4)
    obs, st = jax.jit(kid.reset)(key)
    obs_env, _ = jax.jit(env.reset)(jax.random.split(key)[0], params)
    np.testing.assert_allclose(np.asarray(obs), np.asarray(obs_env), atol=1e-6)
    toward_goal = jax.jit(lambda s: world.goal_seeking_action(s.pos, s.theta, s.target))  # from the true pose
    step = jax.jit(kid.step)
    errs = []
    for t in range(5):
        obs, st, _, term, trunc, info = step(jax.random.PRNGKey(10 + t), st, toward_goal(st))
        errs.append(float(info["est_error"]))
        assert t >= 3 or not bool(term | trunc)
    assert max(errs[:3]) < 0.6 and errs[3] > 1.0, errs
    for bad, msg in ((dict(prior="x"), "prior='x': allowed values are 'uniform', 'known'"),
                     (dict(particles=1), "particles=1: allowed values are integers >= 2"),
                     (dict(kidnap_at=10**6), "kidnap_at=1000000: allowed values are None or 0 .. max_steps - 1")):
        with pytest.raises(ValueError, match=re.escape(msg)):
            LocalizedEnv(env, params, loc_cfg, **bad)


def test_rollout_keeps_the_estimate_error_over_the_episode():
    """``evaluation.rollout`` on a pose-belief env (``reports_est_error``): ``est_error_at`` equals a
    step-by-step loop over the same jitted env step and keys (the error after t steps of each robot's
    first episode; at its end if it ended before t; NaN beyond max_steps), here with a kidnapping at
    step 20 so the error jumps; ``summarize`` reports its median and the share within 1 m."""
    import jaxnav
    from jaxnav import evaluation
    from jaxnav.localization import LocalizedEnv

    env, params = jaxnav.make("small")
    params = params.replace(max_steps=60)
    loc = LocalizedEnv(env, params, LocalizationConfig(n_headings=36, sensor_model="rays"), particles=16,
                       prior="known", kidnap_at=20)
    n, key = 6, jax.random.PRNGKey(8)
    obs, st = jax.jit(jax.vmap(loc.reset, in_axes=(0, None)))(evaluation.heldout_keys(0, n), params)
    policy = lambda o, s: jax.vmap(lambda q: world.goal_seeking_action(q.pos, q.theta, q.target))(s)
    out, _ = jax.jit(lambda o, s: evaluation.rollout(loc, params, policy, o, s, key, params.max_steps))(obs, st)

    step = jax.jit(lambda k, o, s: jax.vmap(loc.step, in_axes=(0, 0, 0, None))(jax.random.split(k, n), s,
                                                                               policy(o, s), params))
    errs, end = np.full((n, params.max_steps), np.nan), np.full(n, -1)
    for i, k in enumerate(jax.random.split(key, params.max_steps)):
        obs, st, _, term, trunc, info = step(k, obs, st)
        live = end < 0
        errs[live, i] = np.asarray(info["est_error"])[live]
        end[live & np.asarray(term | trunc)] = i
    want = np.full((n, len(evaluation.LOC_STEPS)), np.nan)
    for j, t in enumerate(evaluation.LOC_STEPS):
        if t <= params.max_steps:
            want[:, j] = [errs[r, min(t, end[r] + 1) - 1] for r in range(n)]
    np.testing.assert_allclose(np.asarray(out["est_error_at"]), want, atol=1e-6)
    assert np.nanmax(want[:, 2]) > 1.0 and np.nanmin(want[:, 0]) < 0.6, want  # the kidnapping shows
    res = evaluation.summarize(out, np.full(n, np.nan))
    assert set(res["localization"]) == {"10", "25", "50"}
    assert res["localization"]["10"]["below_1m"] == np.mean(want[:, 0] < 1.0)


# --------------------------------------------------------------------------------------------
# Full-size support: pose samplers, the particle estimate, tempering, the readings-driven kidnap
# term, Q of a continuous pose (benchmarks/localization.py --full-size)
# --------------------------------------------------------------------------------------------
def _np_overlap_area(free, lo, hi, res=1.0):
    """Overlap area [H, W] of each free cell with the box [lo, hi] (float64, cell by cell)."""
    h, w = free.shape
    out = np.zeros((h, w))
    for r in range(h):
        for c in range(w):
            ox = min(hi[0], (c + 1) * res) - max(lo[0], c * res)
            oy = min(hi[1], (r + 1) * res) - max(lo[1], r * res)
            out[r, c] = max(ox, 0.0) * max(oy, 0.0) * bool(free[r, c])
    return out


def test_uniform_and_box_pose_samplers_against_numpy():
    """``uniform_poses``: every pose in a free cell, cell counts uniform over the free cells;
    ``box_poses`` (the bounded prior): every pose inside the box, on a free cell, its heading within
    the band (one that wraps across ±π), cell counts ∝ the cell's overlap area with the box (a NumPy
    count, cell by cell); a box with no free area falls back to all free cells."""
    loc = Localizer(EnvParams(max_range=6.0), LocalizationConfig(n_headings=36))
    free = jnp.asarray(ASYM == 0)
    n = 40_000
    draw = jax.jit(lambda k, lo, hi, t, b: (loc.uniform_poses(k, free, n), loc.box_poses(k, free, lo, hi, t, b, n)))
    lo, hi, tc, band = np.array([1.3, 0.7]), np.array([6.2, 4.9]), 3.0, 0.5
    (upos, uth), (bpos, bth) = jax.tree.map(np.asarray, draw(jax.random.PRNGKey(3), lo, hi, tc, band))
    fr = np.asarray(free)

    def cell_counts(pos):
        r, c = np.floor(pos[:, 1]).astype(int), np.floor(pos[:, 0]).astype(int)
        assert np.all(fr[r, c]), "a pose on an occupied cell"
        return np.bincount(r * fr.shape[1] + c, minlength=fr.size).reshape(fr.shape)

    cnt = cell_counts(upos)
    expect = n / fr.sum()
    assert np.all(cnt[~fr] == 0) and np.all(np.abs(cnt[fr] - expect) < 5 * np.sqrt(expect)), cnt
    assert np.all((uth >= -np.pi) & (uth < np.pi))
    assert np.all((bpos >= lo - 1e-5) & (bpos <= hi + 1e-5))
    assert np.all(np.abs((bth - tc + np.pi) % (2 * np.pi) - np.pi) <= band + 1e-5)
    assert np.mean(bth < 0) > 0.2  # the band [2.5, 3.5] wraps: part of it reads as negative angles
    area = _np_overlap_area(fr, lo, hi)
    cnt = cell_counts(bpos)
    expect = n * area / area.sum()
    assert np.all(cnt[area == 0] == 0) and np.all(np.abs(cnt - expect) < 5 * np.sqrt(expect) + 2), (cnt, expect)
    # A box on occupied cells only (ASYM[2:4, 2:5]): the fallback, uniform over the free cells.
    (_, _), (bpos, _) = jax.tree.map(np.asarray, draw(jax.random.PRNGKey(4), np.array([2.2, 2.2]),
                                                      np.array([4.8, 3.8]), 0.0, 0.1))
    cnt = cell_counts(bpos)
    assert np.all(np.abs(cnt[fr] - n / fr.sum()) < 5 * np.sqrt(n / fr.sum()))


def test_particle_estimate_spread_and_resampling_to_another_count():
    """``particle_estimate`` equals a NumPy densest-3x3-window mode (weighted mean and circular mean
    within 1.5 m of the densest window's centre) of hand-given particles: a tight cluster outweighs
    a heavier but spread-out one (the weighted mean of all would sit between them);
    ``particle_spread`` equals the weighted RMS distance to the mean; ``systematic_resample`` to
    another count keeps every count within 1 of n·w."""
    from jaxnav.localization import Particles, particle_estimate, particle_spread

    pos = np.array([[2.2, 3.4], [2.6, 3.1], [2.4, 3.8], [3.1, 3.2],  # a cluster across cells (2, 3) and (3, 2)
                    [7.2, 1.1], [9.7, 1.4], [5.1, 1.6], [8.4, 0.3], [6.9, 2.9],  # heavier, spread over 5 m
                    [0.2, 7.9]], np.float32)
    theta = np.array([3.0, -3.1, 3.1, 2.9, 0.0, 1.0, -1.0, 0.5, 0.2, 1.5], np.float32)
    w = np.array([0.12, 0.12, 0.1, 0.08, 0.1, 0.1, 0.1, 0.1, 0.1, 0.08], np.float32)
    w = w / w.sum()
    p = Particles(pos=jnp.asarray(pos), theta=jnp.asarray(theta), weight=jnp.asarray(w))
    ww = np.random.default_rng(1).dirichlet(np.ones(40)).astype(np.float32)
    ww = jnp.asarray(ww / ww.sum())
    (got_pos, got_theta), got_spread, idx7, idx100 = jax.jit(lambda p, ww: (
        particle_estimate(p, (8, 10), 1.0), particle_spread(p), systematic_resample(jax.random.PRNGKey(2), ww, 7),
        systematic_resample(jax.random.PRNGKey(2), ww, 100)))(p, ww)
    # NumPy reference
    hist = np.zeros((8, 10))
    np.add.at(hist, (np.floor(pos[:, 1]).astype(int), np.floor(pos[:, 0]).astype(int)), w)
    pad = np.pad(hist, 1)
    win = np.array([[pad[r:r + 3, c:c + 3].sum() for c in range(10)] for r in range(8)])
    r, c = np.unravel_index(np.argmax(win), win.shape)
    centre = np.array([c + 0.5, r + 0.5])
    near = np.linalg.norm(pos - centre, axis=1) <= 1.5
    wn = w * near / np.sum(w * near)
    want_pos = (wn[:, None] * pos).sum(0)
    want_theta = np.arctan2((wn * np.sin(theta)).sum(), (wn * np.cos(theta)).sum())
    assert near[:4].all() and not near[4:].any()  # the tight cluster, not the heavier spread one
    np.testing.assert_allclose(np.asarray(got_pos), want_pos, atol=1e-5)
    assert abs((float(got_theta) - want_theta + np.pi) % (2 * np.pi) - np.pi) < 1e-5
    mean = (w[:, None] * pos).sum(0)
    want_spread = np.sqrt((w * ((pos - mean) ** 2).sum(1)).sum())
    np.testing.assert_allclose(float(got_spread), want_spread, rtol=1e-5)
    for n, idx in ((7, idx7), (100, idx100)):
        idx = np.asarray(idx)
        assert idx.shape == (n,)
        assert np.all(np.abs(np.bincount(idx, minlength=40) - np.asarray(ww) * n) < 1.0 + 1e-4)


def test_tempered_and_injection_weights_against_numpy():
    """``tempered_weights``: β = 1 when the plain update keeps the ESS; otherwise the ESS at β is
    >= the target and at β·2^(12/4096) (the bisection's resolution) below it, in a float64 NumPy
    evaluation. ``injection_weights`` equals the float64 mixture (1 - p) w_i Z_i^β : p mean(Z^β)/k."""
    from jaxnav.localization import injection_weights, tempered_weights

    rng = np.random.default_rng(0)
    w0 = rng.dirichlet(np.ones(300))
    ll = rng.normal(0.0, 25.0, 300)

    def ess(beta):
        lw = np.log(w0) + beta * ll
        x = np.exp(lw - lw.max())
        x /= x.sum()
        return 1.0 / np.sum(x ** 2), x

    temper = jax.jit(tempered_weights)
    for target in (30.0, 1.0):
        w, beta = temper(jnp.asarray(w0, jnp.float32), jnp.asarray(ll, jnp.float32), target)
        beta = float(beta)
        e, x = ess(beta)
        assert e >= target * (1 - 1e-3), (target, beta, e)
        if target == 1.0:
            assert beta == 1.0
        else:
            assert beta < 1.0 and ess(beta * 2 ** (12 / 4096))[0] < target * (1 + 1e-3), (beta, e)
        np.testing.assert_allclose(np.asarray(w), x, atol=1e-6)
    llp = rng.normal(-5.0, 10.0, 50)
    inject = jax.jit(injection_weights, static_argnums=4)
    for beta in (1.0, 0.3):
        w, pool_w = inject(jnp.asarray(w0, jnp.float32), jnp.asarray(ll, jnp.float32),
                           jnp.asarray(llp, jnp.float32), 0.05, 8, beta)
        top = max((beta * ll).max(), (beta * llp).max())
        cloud = 0.95 * w0 * np.exp(beta * ll - top)
        inj = 0.05 * np.mean(np.exp(beta * llp - top)) / 8
        want = np.concatenate([cloud, np.full(8, inj)])
        np.testing.assert_allclose(np.asarray(w), want / want.sum(), rtol=2e-4, atol=1e-9)
        q = np.exp(beta * llp - (beta * llp).max())
        np.testing.assert_allclose(np.asarray(pool_w), q / q.sum(), rtol=2e-4, atol=1e-9)


def test_readings_driven_kidnap_term_recovers_a_lost_cloud():
    """``inject_pool``: every particle sits at a wrong pose (the other side of ASYM's walls) and the
    robot drives on; the kidnap term drawn by the readings brings most of the weight to within 1 m
    of the true pose in three steps (a uniform redraw of 5% of 2,000 particles would land within
    (0.5 m, 5°) of it about once in 60 steps). Exact rays: on a 10 × 8 m map every point is within
    3 m of a wall, and the likelihood field (σ 0.3 m) scores the wrong pose only e^3.7 below the true
    one, so the injected share stays near p there."""
    from jaxnav.localization import Particles

    params = EnvParams(max_range=6.0)
    loc = Localizer(params, LocalizationConfig(n_headings=36, sensor_model="rays", sigma_min=0.5, p_kidnap=0.05,
                                               inject_pool=2048, inject_count=128))
    m = map_from_grid(ASYM, (0.5, 0.5), (9.5, 7.5), max_boxes=8)
    model = jax.jit(lambda mm: loc.model(mm, histogram=False))(m)  # rays: cast per particle, no table
    n = 1000
    wrong = Particles(pos=jnp.tile(jnp.array([[1.5, 6.5]], jnp.float32), (n, 1)), theta=jnp.full((n,), 1.5),
                      weight=jnp.full((n,), 1.0 / n, jnp.float32))
    sense = lambda p, t: _sense(jax.random.PRNGKey(0), p, t, m, params)
    step = jax.jit(loc.pf_step)
    pos, theta = jnp.array([6.5, 1.5]), jnp.float32(0.0)
    parts = wrong
    for i, a in enumerate((0, 0, 7)):
        pos, theta = _motion(jax.random.PRNGKey(0), pos, theta, jnp.int32(a), params)
        parts = step(jax.random.PRNGKey(20 + i), model, parts, jnp.int32(a), sense(pos, theta))
    near = float(jnp.sum(parts.weight * (jnp.linalg.norm(parts.pos - pos, axis=-1) < 1.0)))
    assert near > 0.5, near


def test_distrust_sets_the_unlocalized_kidnap_term():
    """``pf_step(..., distrust)``: on a localized cloud (every particle at one pose) a step with
    distrust true equals, key for key, the step of a filter without ``p_kidnap_localized`` (the kidnap
    probability p_kidnap throughout); distrust false equals the plain step (p_kidnap_localized), and
    the two differ (the likelihood field with σ = 3 m scores the wrong cloud only a little below the
    readings' poses: with p_kidnap_localized ~ 0 the cloud stays whole, with p_kidnap a share of
    its particles is replaced)."""
    from jaxnav.localization import Particles

    params = EnvParams(max_range=6.0)
    kw = dict(n_headings=36, sensor_model="field", sigma_min=3.0, p_kidnap=0.3, inject_pool=256, inject_count=64)
    loc = Localizer(params, LocalizationConfig(p_kidnap_localized=1e-12, **kw))
    flat = Localizer(params, LocalizationConfig(**kw))
    m = map_from_grid(ASYM, (0.5, 0.5), (9.5, 7.5), max_boxes=8)
    model = jax.jit(lambda mm: loc.model(mm, histogram=False))(m)
    n = 200
    cloud = Particles(pos=jnp.tile(jnp.array([[1.5, 6.5]], jnp.float32), (n, 1)), theta=jnp.full((n,), 1.5),
                      weight=jnp.full((n,), 1.0 / n, jnp.float32))
    pos, theta = _motion(jax.random.PRNGKey(0), jnp.array([6.5, 1.5]), jnp.float32(0.0), jnp.int32(0), params)  # the cloud is wrong
    z = _sense(jax.random.PRNGKey(0), pos, theta, m, params)
    key, a = jax.random.PRNGKey(3), jnp.int32(0)
    step = lambda lz, d: jax.jit(lz.pf_step)(key, model, cloud, a, z, d)
    got_t, ref_t = step(loc, jnp.bool_(True)), step(flat, None)
    got_f, ref_f = step(loc, jnp.bool_(False)), step(loc, None)
    for got, ref in ((got_t, ref_t), (got_f, ref_f)):
        np.testing.assert_allclose(np.asarray(got.pos), np.asarray(ref.pos), atol=1e-6)
    moved = cloud.pos[0] + jnp.array([jnp.cos(cloud.theta[0]), jnp.sin(cloud.theta[0])]) * params.step_length
    off = lambda p: int(jnp.sum(jnp.linalg.norm(p.pos - moved, axis=-1) > 1.0))  # injected poses, not the cloud
    assert off(got_f) == 0 and off(got_t) > n // 10, (off(got_f), off(got_t))


def test_pose_q_equals_q_table_and_particle_action():
    """``qmdp.pose_q`` of a state's representative pose (robot grown by the same slack) equals
    ``q_table``'s entry; ``particle_action`` (rule "mode") of a cloud at one pose equals
    argmin(pose_q + its shields: the readings' walls one and two steps ahead, B last), and the rule
    explores while only half the weight is near the estimate; ``wall_clearance`` sees the wall
    between two rays that ``world.step_clearance``'s points miss (B toward a flat wall behind)."""
    from jaxnav.grid import planning_grid
    from jaxnav.localization import Particles
    from jaxnav.planners.dp import value_iteration
    from jaxnav.planners.qmdp import explore_action, particle_action, pose_q, wall_clearance

    params = EnvParams(max_range=6.0, d_win=1.0)
    loc = Localizer(params, LocalizationConfig(n_headings=8))
    grid = np.zeros((12, 12), np.int8)
    grid[4:8, 3:7] = 1
    grid[8:10, 8] = 2
    m = map_from_grid(grid, (2.5, 2.5), (10.5, 9.5), max_boxes=8)
    cfg = QMDPConfig()
    slack = 0.5 * math.sqrt(2.0)
    states = jnp.array([[2, 2, 2], [5, 9, 3], [0, 7, 8], [6, 3, 7]])  # (heading bin, row, col)

    @jax.jit
    def run(m):
        model = loc.model(m, histogram=False)
        free, tc, _ = planning_grid(m, params.resolution, params.robot_radius)
        v = value_iteration(free, tc)[0]
        q = q_table(loc, model, v, cfg)
        grown = dataclasses_replace(cfg, slack)
        pq = jax.vmap(lambda s: pose_q(params, m, v, jnp.stack([s[2] + 0.5, s[1] + 0.5]).astype(jnp.float32),
                                       loc.headings[s[0]], grown))(states)
        pos, th = jnp.array([2.5, 2.5]), jnp.float32(0.3)
        z = sensors.sense(jax.random.PRNGKey(0), pos, th, m, _no_discs(), params)[0]
        one = Particles(pos=jnp.tile(pos[None], (64, 1)), theta=jnp.full((64,), th), weight=jnp.full((64,), 1 / 64))
        spread = one.replace(pos=one.pos.at[:32].set(jnp.array([9.5, 9.5])))
        thr = params.d_col + cfg.clearance_margin * params.step_length
        shield = (cfg.shield_penalty * (wall_clearance(z, params) <= thr)
                  + cfg.lookahead_penalty * (wall_clearance(z, params, 2.0) <= thr))
        want = jnp.argmin(pose_q(params, m, v, pos, th, cfg) + shield + 0.5 * cfg.shield_penalty * (jnp.arange(8) == 7))
        acts = [particle_action(params, m, v, pp, z, dataclasses_replace(cfg, None, rule), 16, True)
                for rule, pp in (("mode", one), ("qmdp", spread))]
        return (q[:, states[:, 0], states[:, 1], states[:, 2]].T, pq, want, jnp.stack(acts),
                explore_action(z, params, cfg, walls=True))

    # A flat wall 1.47 m behind the centre (x = -1.47 in the robot frame): rays at ±160° hit it at
    # 1.47 / cos 20° - r from the rim; the rest see nothing. B (1 m back) leaves 0.47 - r = -0.03 m.
    zb = np.full(9, 6.0, np.float32)
    zb[4] = zb[5] = 1.47 / np.cos(np.radians(20.0)) - params.robot_radius
    wc, sc = wall_clearance(jnp.asarray(zb), params), world.step_clearance(jnp.asarray(zb), params)
    assert float(sc[7]) > 0.15 and float(wc[7]) < 0.0, (sc, wc)
    q, pq, want, acts, explore = run(m)
    np.testing.assert_allclose(np.asarray(pq), np.asarray(q), rtol=1e-5, atol=1e-4)
    assert int(acts[0]) == int(want) and int(acts[1]) == int(explore), (acts, want, explore)


def dataclasses_replace(cfg, slack, rule=None):
    import dataclasses as _dc
    return _dc.replace(cfg, pose_slack=slack if slack is not None else cfg.pose_slack, rule=rule or cfg.rule)


def test_free_space_score_of_readings_at_r_by_hand():
    """The likelihood field's free-space score (``free_space_step``), worked by hand on a 24 x 12 room with
    a 3 m thick wall at x in [8, 11): ray 0 from (4.5, 5.5) heading 0 reads R although the wall is 3 m
    ahead: its samples at x = 6.0 ... 10.75 m lie inside the wall from 8.8 m on (distance 0), so it costs exactly log ε,
    ε = p_dropout + p_outlier; from (13.5, 5.5) the ray runs clear (>= 3.25 m from everything): 0. Rays that
    hit score as without the term. And the histogram's table of the score (``log_likelihood``, every
    state) equals the particles' at the states' poses: two code paths, one model."""
    grid = np.zeros((12, 24), np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 1
    grid[3:9, 8:11] = 1
    m = map_from_grid(grid, (2.5, 2.5), (20.5, 2.5), max_boxes=8)
    params = EnvParams(max_range=6.0)
    on = Localizer(params, LocalizationConfig(n_headings=8, sensor_model="field", sigma_min=1.0, free_space_step=1.0))
    off = Localizer(params, LocalizationConfig(n_headings=8, sensor_model="field", sigma_min=1.0))
    np.testing.assert_allclose(on.free_space_offsets(), 0.5 + 5.75 * np.arange(1, 7) / 6)  # rim to R - 0.25 m margin
    model = jax.jit(lambda mm: on.model(mm, histogram=False))(m)
    pos = jnp.array([[4.5, 5.5], [13.5, 5.5]], jnp.float32)
    theta = jnp.zeros((2,), jnp.float32)
    pll = jax.jit(lambda lo, p, t, z: lo.particle_log_likelihood(model, p, t, z), static_argnums=0)
    eps = 0.02  # p_dropout 0 + p_outlier 0.02
    dirs = sensors.ray_directions(jnp.float32(0.0), params.num_rays, params.ray_fov_deg)  # [9, 2]
    for i, want in ((0, math.log(eps)), (1, 0.0)):
        e = np.asarray(off.expected_readings(m, pos[i], theta[i]))
        z = jnp.asarray(e).at[0].set(params.max_range)
        term = np.where(np.asarray(z) >= params.max_range,
                        np.asarray(on.free_space_log_likelihood(model, jnp.broadcast_to(pos[i], (9, 2)), dirs)), 0.0)
        np.testing.assert_allclose(term[0], want, atol=1e-5)
        hit = e < params.max_range
        hit[0] = False
        assert np.all(term[hit] == 0.0)  # a ray that hit is scored by its end point only
        diff = pll(on, pos[i:i + 1], theta[i:i + 1], z) - pll(off, pos[i:i + 1], theta[i:i + 1], z)
        np.testing.assert_allclose(np.asarray(diff), [term.sum()], atol=1e-5)  # the score adds to the field's
    # every state: the histogram's field branch against the particle branch at the state's pose
    z = jnp.asarray(off.expected_readings(m, pos[0], theta[0])).at[jnp.array([0, 4])].set(params.max_range)
    table = np.asarray(jax.jit(lambda zz: on.log_likelihood(model, zz))(z))  # [8, 12, 24]
    x, y = on.centres(grid.shape)
    k, r, c = np.meshgrid(np.arange(8), np.arange(12), np.arange(24), indexing="ij")
    pts = jnp.stack([jnp.asarray(x)[r.ravel(), c.ravel()], jnp.asarray(y)[r.ravel(), c.ravel()]], -1)
    ref = np.asarray(pll(on, pts, on.headings[k.ravel()], z)).reshape(table.shape)
    free = grid == 0
    np.testing.assert_allclose(table[:, free], ref[:, free], rtol=1e-5, atol=1e-4)
    assert np.any(table[:, free] < np.asarray(jax.jit(lambda zz: off.log_likelihood(model, zz))(z))[:, free] - 1.0)


def test_injected_poses_come_from_a_given_pool():
    """``pf_step(..., pool=(pos, theta))``: the kidnap term's candidates are the given poses, not
    uniform ones. The cloud sits at a wrong pose, the pool holds only the true pose: after one step
    every particle is either the moved cloud or exactly that pose, and the true pose (its readings
    far more likely) holds most of the weight."""
    from jaxnav.localization import Particles

    params = EnvParams(max_range=6.0)
    loc = Localizer(params, LocalizationConfig(n_headings=36, sensor_model="field", sigma_min=0.5, p_kidnap=0.3,
                                               inject_pool=256, inject_count=64))
    m = map_from_grid(ASYM, (0.5, 0.5), (9.5, 7.5), max_boxes=8)
    model = jax.jit(lambda mm: loc.model(mm, histogram=False))(m)
    n = 200
    cloud = Particles(pos=jnp.tile(jnp.array([[1.5, 6.5]], jnp.float32), (n, 1)), theta=jnp.full((n,), 1.5),
                      weight=jnp.full((n,), 1.0 / n, jnp.float32))
    pos, theta = _motion(jax.random.PRNGKey(0), jnp.array([6.5, 1.5]), jnp.float32(0.0), jnp.int32(0), params)
    z = _sense(jax.random.PRNGKey(0), pos, theta, m, params)
    pool = (jnp.tile(pos[None].astype(jnp.float32), (32, 1)), jnp.full((32,), theta, jnp.float32))
    got = jax.jit(loc.pf_step)(jax.random.PRNGKey(3), model, cloud, jnp.int32(0), z, jnp.bool_(True), pool)
    moved = cloud.pos[0] + jnp.array([jnp.cos(cloud.theta[0]), jnp.sin(cloud.theta[0])]) * params.step_length
    at_pool = np.linalg.norm(np.asarray(got.pos) - np.asarray(pos), axis=-1) < 1e-5
    at_cloud = np.linalg.norm(np.asarray(got.pos) - np.asarray(moved), axis=-1) < 0.5  # the filter's motion noise is 0
    assert np.all(at_pool | at_cloud)
    assert np.sum(np.asarray(got.weight)[at_pool]) > 0.5
