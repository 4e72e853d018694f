"""Localization on a known map (issue 17): the robot starts at an unknown pose (uniform prior over
free space × headings) and has only its 9 rays and its actions. Reports the localization error of
the histogram filter's most likely state over time (median, 90th percentile, share under 1 m, over
the robots still driving), the success/collision/timeout of acting on the belief (QMDP, most likely
state) next to the same value-iteration planner with the true pose, and the filters' throughput
(histogram robot-steps/s, particle-updates/s of Monte Carlo localization with exact rays and with
the likelihood field).

``python -m benchmarks.localization --env maze-small --maps 64``; ``--quick`` is a smoke test.
Profiles: ``small`` (``jaxnav.make("small")``: 32 m, random obstacles, 4 m rays) and ``maze-small``
(a 4 × 4 maze of 6 m rooms, 24 m, 6 m rays; built here, not registered).
"""
from __future__ import annotations

import argparse
import functools
import time

from benchmarks import common

RULES = ("known", "qmdp", "mode")
FILTERS = ("histogram", "rays", "field")
ERROR_STEPS = (0, 5, 10, 20, 50, 100, 150)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.localization", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="maze-small", choices=("maze-small", "small"))
    p.add_argument("--maps", type=int, default=64, help="held-out maps (one robot each)")
    p.add_argument("--batch", type=int, default=16, help="robots per jitted batch")
    p.add_argument("--rules", nargs="*", default=list(RULES), choices=RULES,
                   help="known: VI planner on the true pose; qmdp / mode: on the belief from an unknown start")
    p.add_argument("--n-headings", type=int, default=36)
    p.add_argument("--max-steps", type=int, default=None, help="episode cap (default: the profile's)")
    p.add_argument("--noise", action="store_true", help="sensor noise 0.02 R, turn noise 0.05 rad, step noise 5%%")
    p.add_argument("--filters", nargs="*", default=list(FILTERS), choices=FILTERS,
                   help="filters whose throughput is measured (none: skip)")
    p.add_argument("--particles", type=int, default=1024, help="particles per robot (throughput)")
    p.add_argument("--throughput-robots", type=int, default=64)
    p.add_argument("--kidnap-at", type=int, default=None, metavar="T",
                   help="carry every robot to a random free pose and heading at step T, unknown to the filter "
                        "(the kidnapped robot); the error curve then also counts steps from T")
    p.add_argument("--p-kidnap", type=float, default=0.0,
                   help="LocalizationConfig.p_kidnap: the filter's share of uniform jumps per step (0: the plain T)")
    p.add_argument("--seed", type=int, default=0)
    g = p.add_argument_group("full-size structured families (--full-size)")
    g.add_argument("--full-size", action="store_true",
                   help="the particle filter on jaxnav.make(family) maps at their full sizes: the error curve "
                        "(VI planner on the true pose drives) and navigation on the estimate; writes "
                        "localization_fullsize_* unless --name")
    g.add_argument("--families", nargs="+", default=list(FULL_FAMILIES), choices=FULL_FAMILIES)
    g.add_argument("--pf-particles", type=int, nargs="+", default=[16384],
                   help="particles per robot: one value, or one per --families entry")
    g.add_argument("--priors", nargs="*", default=list(PRIORS), choices=PRIORS)
    g.add_argument("--nav-rules", nargs="*", default=list(DEFAULT_NAV_RULES), choices=NAV_RULES,
                   help="known: VI planner on the true pose; pf-mode: the VI planner on the estimate, exploring until "
                        "localized; pf-greedy: the same from the first step (no exploring); pf-qmdp: QMDP over "
                        "--qmdp-samples particles, exploring until localized")
    g.add_argument("--curve-steps", type=int, default=200)
    g.add_argument("--box-size", type=float, default=10.0, help="side (m) of the bounded prior's box")
    g.add_argument("--box-heading-deg", type=float, default=30.0, help="half-width (deg) of its heading band")
    g.add_argument("--pf-heading-noise", type=float, default=0.02, help="the filter's turn noise (rad)")
    g.add_argument("--pf-step-noise", type=float, default=0.05, help="the filter's step noise (fraction)")
    g.add_argument("--pf-sigma", type=float, default=1.0,
                   help="LocalizationConfig.sigma_min (m): the likelihood field's σ (noise-free sensors: σ = sigma_min)")
    g.add_argument("--pf-p-kidnap", type=float, default=0.05, help="LocalizationConfig.p_kidnap of the filter")
    g.add_argument("--pf-free-space-step", type=float, default=0.0,
                   help="LocalizationConfig.free_space_step (m): score readings at R by the free space along the ray "
                        "(0: off, as the committed full-size tables; the eval.py navigators use 1.0)")
    g.add_argument("--pf-min-ess", type=float, default=0.1,
                   help="LocalizationConfig.min_ess: adaptive tempering of the likelihood (0: off)")
    g.add_argument("--pf-inject-pool", type=int, default=4096,
                   help="LocalizationConfig.inject_pool: the kidnap term's poses drawn by the readings from this "
                        "many uniform poses a step (needs --pf-p-kidnap > 0; 0: uniform redraw)")
    g.add_argument("--pf-pool", type=int, default=64,
                   help="uniform prior: draw pool x particles poses, keep particles by their first-reading weight "
                        "(Localizer.global_particles)")
    g.add_argument("--box-particles", type=int, default=4096,
                   help="particles per robot of the bounded prior's curve (default: --pf-particles)")
    g.add_argument("--switch-at", type=int, default=150,
                   help="navigation: after this many steps the filter is resampled to --track-particles (0: never)")
    g.add_argument("--track-particles", type=int, default=2048)
    g.add_argument("--track-inject-pool", type=int, default=512, help="--pf-inject-pool after the switch")
    g.add_argument("--pf-p-kidnap-localized", type=float, default=0.005,
                   help="LocalizationConfig.p_kidnap_localized: the kidnap term's p once localized (0: --pf-p-kidnap)")
    g.add_argument("--localized-mass", type=float, default=0.5,
                   help="QMDPConfig.localized_mass: explore until this share of the weight is within 2 m of the estimate")
    g.add_argument("--qmdp-samples", type=int, default=256, help="particles QMDP averages over (pf-qmdp)")
    common.add_output_args(p, "localization", "smoke test: 4 maps, 40 steps, no result files unless --save")
    return p.parse_args(argv)


def make_env(name: str, max_steps, noise: bool):
    import jaxnav
    from jaxnav.env import NavEnv
    from jaxnav.generators.lattice import Lattice

    if name == "small":
        env, params = jaxnav.make("small")
    else:
        _, params = jaxnav.make("maze")
        params = params.replace(max_steps=250)
        env = NavEnv(Lattice(mode="maze", nx=4, ny=4, cell=6, wall=2), params, name="maze-small")
    if max_steps:
        params = params.replace(max_steps=int(max_steps))
    if noise:
        params = params.replace(sensor_noise=0.02, heading_noise=0.05, step_noise=0.05)
    return env, params


def random_start_map(planner, params, key, m):
    """The map with its start moved to a random free cell centre that reaches the goal with a
    clearance >= 0.5 m (the profile's start is the same place on every map of a family)."""
    import jax
    import jax.numpy as jnp

    from jaxnav import world
    from jaxnav.localization import _no_discs

    v = planner.plan_one(m)[0]
    res = params.resolution
    h, w = v.shape
    x = ((jnp.arange(w) + 0.5) * res)[None, :]
    y = ((jnp.arange(h) + 0.5) * res)[:, None]
    pts = jnp.stack(jnp.broadcast_arrays(x, y), -1).reshape(-1, 2)
    clear = jax.vmap(lambda p: world.clearance(p, m, _no_discs(), params))(pts)
    ok = jnp.isfinite(v.reshape(-1)) & (clear >= 0.5) & (jnp.linalg.norm(pts - m.goal, axis=-1) > 2 * params.d_win)
    i = jax.random.categorical(key, jnp.where(ok, 0.0, -jnp.inf))
    return m.replace(start=pts[i])


def make_runner(env, params, loc, rule: str, max_steps: int, kidnap_at: int | None = None):
    """``run(keys) -> (outcome dict [N], errors [max_steps + 1, N] (nan once finished))``, jitted.
    ``kidnap_at``: at that step every robot is carried to another random start pose (heading
    uniform), which its filter is not told."""
    import jax
    import jax.numpy as jnp

    from jaxnav.planners.qmdp import QMDPConfig, q_table, qmdp_action
    from jaxnav.planners.vi_planner import VIPlanner, planner_action

    planner = VIPlanner(env, params)
    qcfg = QMDPConfig(rule="mode" if rule == "mode" else "qmdp")
    r_max, n_rays = params.max_range, params.num_rays

    def error(f, pos):
        return jnp.linalg.norm(loc.mode(f)[0] - pos)

    def random_start(key, m):
        return random_start_map(planner, params, key, m)

    @jax.jit
    def run(keys):
        n = keys.shape[0]
        k_map, k_start, k_theta, k_ep, k_kid = (jax.vmap(lambda k, i=i: jax.random.fold_in(k, i))(keys)
                                                for i in (0, 1, 2, 3, 5))
        maps, discs = jax.vmap(env.new_map, in_axes=(0, None))(k_map, params)
        maps = jax.vmap(random_start)(k_start, maps)
        kid_pos = jax.vmap(random_start)(k_kid, maps).start  # where a kidnapping carries the robot
        kid_theta = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, 1), (), minval=-jnp.pi,
                                                          maxval=jnp.pi))(k_kid)
        theta = jax.vmap(lambda k: jax.random.uniform(k, (), minval=-jnp.pi, maxval=jnp.pi))(k_theta)
        obs, st = jax.vmap(env.reset_episode, in_axes=(0, 0, 0, 0, None))(k_ep, maps, discs, theta, params)
        v = jax.vmap(planner.plan_one)(st.map)  # [N, 1, H, W]
        if rule == "known":
            models = f = q = None
            err0 = jnp.full((n,), jnp.nan)
        else:
            models = jax.vmap(loc.model)(st.map)
            q = jax.vmap(lambda mo, vv: q_table(loc, mo, vv[0], qcfg))(models, v)
            f = jax.vmap(loc.correct)(models, jax.vmap(loc.uniform_prior)(models), obs[:, :n_rays] * r_max)
            err0 = jax.vmap(error)(f, st.pos)

        def body(carry, xs):
            k, t = xs
            obs, st, f, fin, out = carry
            if kidnap_at is not None:  # the robot is carried off; the readings it acts on stay those before
                kid = t == kidnap_at
                st = st.replace(pos=jnp.where(kid, kid_pos, st.pos), theta=jnp.where(kid, kid_theta, st.theta))
            z = obs[:, :n_rays] * r_max
            if rule == "known":
                a = jax.vmap(lambda vv, s: planner_action(vv, s, params))(v, st)
            else:
                a = jax.vmap(lambda qq, ff, zz: qmdp_action(loc, qq, ff, zz, qcfg))(q, f, z)
            obs2, st2, _, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, n), st, a, params)
            done = (term | trunc) & ~fin
            out = {name: jnp.where(done, info[name], out[name]) for name in out}
            if rule == "known":
                err = jnp.full((n,), jnp.nan)
            else:  # the filter sees the pre-reset observation; only the first episode is scored
                z2 = info["final_observation"][:, :n_rays] * r_max
                f = jax.vmap(loc.update)(models, f, a, z2)
                err = jnp.where(fin, jnp.nan, jax.vmap(error)(f, info["final_pos"]))
            return (obs2, st2, f, fin | done, out), err

        zb, zi = jnp.zeros((n,), bool), jnp.zeros((n,), jnp.int32)
        out0 = {"success": zb, "collision": zb, "timeout": zb, "steps": zi}
        k_steps = jax.random.fold_in(keys[0], 4)  # keys[0] itself only ever feeds fold_in
        (_, _, _, fin, out), errs = jax.lax.scan(body, (obs, st, f, zb, out0),
                                                 (jax.random.split(k_steps, max_steps), jnp.arange(max_steps)))
        out["finished"] = fin
        return out, jnp.concatenate([err0[None], errs], axis=0)

    return run


def throughput(env, params, loc, robots: int, particles: int, steps: int, seed: int, filters=FILTERS):
    """Rates of the filters on ``robots`` maps of the profile: {"histogram": robot-steps/s,
    "rays" / "field": particle-updates/s of Monte Carlo localization with that sensor model}."""
    import jax
    import jax.numpy as jnp

    from jaxnav.localization import LocalizationConfig, Localizer

    k_reset, k_parts = jax.random.split(jax.random.PRNGKey(seed + 1))
    obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(k_reset, robots), params)
    keys = jax.random.split(k_parts, robots)
    z = obs[:, :params.num_rays] * params.max_range
    actions = jax.random.randint(jax.random.PRNGKey(seed + 2), (steps, robots), 0, 8)

    def timed(fn, *args):
        jax.block_until_ready(fn(*args))  # compile
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        return time.perf_counter() - t0

    rates = {}
    if "histogram" in filters:
        models = jax.jit(jax.vmap(loc.model))(st.map)
        f0 = jax.vmap(loc.uniform_prior)(models)

        @jax.jit
        def hist(f):
            return jax.lax.scan(lambda f, a: (jax.vmap(loc.update)(models, f, a, z), None), f, actions)[0]

        rates["histogram"] = robots * steps / timed(hist, f0)
    for sm in [f for f in ("rays", "field") if f in filters]:
        lp = Localizer(params, LocalizationConfig(n_headings=loc.n_headings, sensor_model=sm))
        pmodels = jax.jit(jax.vmap(lambda m: lp.model(m, histogram=False)))(st.map)
        parts = jax.jit(jax.vmap(lambda k, mo: lp.sample_particles(k, lp.uniform_prior(mo), particles)))(keys, pmodels)

        @jax.jit
        def pf(parts, key):
            def body(p, x):
                a, k = x
                return jax.vmap(lp.pf_step)(jax.random.split(k, robots), pmodels, p, a, z), None
            return jax.lax.scan(body, parts, (actions, jax.random.split(key, steps)))[0]

        rates[sm] = robots * particles * steps / timed(pf, parts, jax.random.PRNGKey(seed + 3))
    return rates


def quantiles(errs, fin_steps, steps=ERROR_STEPS):
    """Per error step t: (running robots, median, p90, share < 1 m) over the robots still driving."""
    import numpy as np

    rows = []
    for t in steps:
        if t >= errs.shape[0]:
            break
        e = errs[t]
        e = e[np.isfinite(e)]
        if e.size == 0:
            rows.append((t, 0, float("nan"), float("nan"), float("nan")))
            continue
        rows.append((t, int(e.size), float(np.median(e)), float(np.quantile(e, 0.9)), float(np.mean(e < 1.0))))
    return rows


def main(argv=None):
    args = parse_args(argv)
    if args.full_size:
        if args.name == "localization":
            args.name = "localization_fullsize_" + "_".join(args.families)
        if args.quick:
            args.maps, args.curve_steps, args.pf_particles, args.max_steps = 2, 10, [256], 30
        return main_fullsize(args, argv)
    if args.quick:
        args.maps, args.batch, args.max_steps, args.n_headings = 2, 2, 12, 12
        args.rules = [r for r in args.rules if r != "mode"]
        args.throughput_robots, args.particles = 2, 64
    import jax
    import numpy as np

    from jaxnav import evaluation
    from jaxnav.localization import LocalizationConfig, Localizer

    env, params = make_env(args.env, args.max_steps, args.noise)
    loc = Localizer(params, LocalizationConfig(n_headings=args.n_headings, p_kidnap=args.p_kidnap))
    kid = args.kidnap_at
    if kid is not None and not 0 <= kid < params.max_steps:
        raise SystemExit(f"--kidnap-at={kid}: allowed values are 0 .. max_steps - 1 = {params.max_steps - 1}")
    keys = evaluation.heldout_keys(args.seed, args.maps)
    batch = min(args.batch, args.maps)
    rows, curves = [], {}
    for rule in args.rules:
        run = make_runner(env, params, loc, rule, params.max_steps, kid)
        t0 = time.perf_counter()
        outs, errs = [], []
        for i in range(0, args.maps, batch):
            k = keys[i:i + batch]
            if k.shape[0] < batch:
                k = jax.numpy.concatenate([k, keys[:batch - k.shape[0]]])
            out, err = jax.tree.map(np.asarray, run(k))
            take = min(batch, args.maps - i)
            outs.append({n: v[:take] for n, v in out.items()})
            errs.append(err[:, :take])
        out = {n: np.concatenate([o[n] for o in outs]) for n in outs[0]}
        err = np.concatenate(errs, axis=1)
        wall = time.perf_counter() - t0
        row = {"rule": rule, "maps": args.maps, "success": float(out["success"].mean()),
               "collision": float(out["collision"].mean()), "timeout": float(out["timeout"].mean()),
               "mean_steps_success": float(out["steps"][out["success"]].mean()) if out["success"].any() else float("nan"),
               "wall_s": wall}
        if rule != "known":
            curves[rule] = quantiles(err, out["steps"])
            row["error_curve"] = curves[rule]
            if kid is not None:  # steps after the kidnapping (the error just after it is the jump's size)
                after = quantiles(err, out["steps"], [kid + 1 + d for d in (0, 5, 10, 20, 50, 100)])
                row["error_after_kidnap"] = [(r[0] - kid - 1,) + tuple(r[1:]) for r in after]
        rows.append(row)
        print({k: v for k, v in row.items() if k != "error_curve"}, flush=True)
    rates = throughput(env, params, loc, args.throughput_robots, args.particles, 2 if args.quick else 10, args.seed,
                       args.filters)
    print(rates, flush=True)

    kid_txt = (f"; kidnapped at step {kid}, filter p_kidnap {args.p_kidnap}" if kid is not None else
               (f"; filter p_kidnap {args.p_kidnap}" if args.p_kidnap else ""))
    lines = [f"Unknown start on `{args.env}` ({args.maps} held-out maps, {args.n_headings} headings, "
             f"{'noisy' if args.noise else 'noise-free'} sensors and motion, max {params.max_steps} steps{kid_txt})", "",
             "| rule | pose | success | collision | timeout | mean steps (successes) |", "|---|---|---|---|---|---|"]
    for r in rows:
        pose = "true pose" if r["rule"] == "known" else "belief, unknown start"
        lines.append(f"| {r['rule']} | {pose} | {100 * r['success']:.1f}% | {100 * r['collision']:.1f}% "
                     f"| {100 * r['timeout']:.1f}% | {r['mean_steps_success']:.1f} |")
    for rule, curve in curves.items():
        lines += ["", f"Localization error of the most likely state, rule `{rule}` (robots still driving)", "",
                  "| step | robots | median (m) | p90 (m) | < 1 m |", "|---|---|---|---|---|"]
        for t, n, med, p90, share in curve:
            lines.append(f"| {t} | {n} | {med:.2f} | {p90:.2f} | {100 * share:.0f}% |")
        after = next((r.get("error_after_kidnap") for r in rows if r["rule"] == rule), None)
        if after:
            lines += ["", f"The same after the kidnapping (steps since it; rule `{rule}`)", "",
                      "| steps after | robots | median (m) | p90 (m) | < 1 m |", "|---|---|---|---|---|"]
            for t, n, med, p90, share in after:
                lines.append(f"| {t} | {n} | {med:.2f} | {p90:.2f} | {100 * share:.0f}% |")
    if rates:
        lines += ["", f"Filter throughput ({args.throughput_robots} robots, {args.particles} particles each, "
                  f"{jax.default_backend()})", "", "| filter | rate |", "|---|---|"]
        names = {"histogram": f"histogram ({args.n_headings} headings, exact-ray table)",
                 "rays": "particles, exact rays", "field": "particles, likelihood field"}
        for k, v in rates.items():
            unit = "robot-steps/s" if k == "histogram" else "particle-updates/s"
            lines.append(f"| {names[k]} | {common.fmt_rate(v)} {unit} |")
    table = "\n".join(lines)
    paths = None
    if common.wants_files(args):
        meta = {"command": common.command("localization", argv), "machine": common.describe(), "args": vars(args),
                "throughput": rates}
        paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
    common.print_table(table, paths)
    return rows


# ---------------------------------------------------------------------------------------------
# Full-size structured families (--full-size): the particle filter, unknown start
# ---------------------------------------------------------------------------------------------
FULL_FAMILIES = ("rooms", "halls", "maze", "thesis-250")
CURVE_STEPS = (0, 1, 5, 10, 20, 50, 100, 200)
NAV_RULES = ("known", "pf-mode", "pf-greedy", "pf-qmdp")
DEFAULT_NAV_RULES = ("known", "pf-mode", "pf-greedy")
PRIORS = ("uniform", "box")


def fullsize_localizer(params, args, inject_pool=None):
    """The particle filter's Localizer: the likelihood field, and a filter-side motion noise
    (``--pf-heading-noise`` rad, ``--pf-step-noise``: the env's motion is noise-free, but particles
    moved without noise never spread again after a resampling)."""
    from jaxnav.localization import LocalizationConfig, Localizer

    fp = params.replace(heading_noise=float(args.pf_heading_noise), step_noise=float(args.pf_step_noise))
    cfg = LocalizationConfig(n_headings=args.n_headings, sensor_model="field", sigma_min=args.pf_sigma,
                             p_kidnap=args.pf_p_kidnap, min_ess=args.pf_min_ess,
                             inject_pool=args.pf_inject_pool if inject_pool is None else inject_pool,
                             p_kidnap_localized=args.pf_p_kidnap_localized or None, localized_mass=args.localized_mass,
                             free_space_step=args.pf_free_space_step)
    return Localizer(fp, cfg)


def _init_particles(lp, key, model, pos, theta, n, prior, box_half, band):
    """Particles of the prior: uniform over free cells × headings, or a ``box``: a 2·box_half m square
    and a ±band heading interval whose centres are drawn uniformly within box_half / band of the true
    start pose (the true pose is uniform inside the box, not at its centre)."""
    import jax
    import jax.numpy as jnp

    from jaxnav.localization import Particles

    k_p, k_c, k_t = jax.random.split(key, 3)
    if prior == "uniform":
        ppos, pth = lp.uniform_poses(k_p, model.free, n)
    else:
        c = pos + jax.random.uniform(k_c, (2,), minval=-box_half, maxval=box_half)
        tc = theta + jax.random.uniform(k_t, (), minval=-band, maxval=band)
        ppos, pth = lp.box_poses(k_p, model.free, c - box_half, c + box_half, tc, band, n)
    return Particles(pos=ppos, theta=pth, weight=jnp.full((n,), 1.0 / n, jnp.float32))


def _errors(parts, pos, theta, shape, cell):
    import jax.numpy as jnp

    from jaxnav import world
    from jaxnav.localization import particle_estimate

    ep, et = particle_estimate(parts, shape, cell)
    return jnp.linalg.norm(ep - pos), jnp.abs(world.wrap_angle(et - theta))


def make_fullsize_setup(env, params, lp, n_particles: int, box_half: float, band: float, pool: int = 1):
    """Jitted pieces shared by the runs of one family (the generator is compiled once; the maps,
    random starts, value functions and filter models are built once and passed to every run):

    - ``maps(keys) -> (maps, discs, theta)``: the held-out maps with the start moved to a random
      free cell (``random_start_map``) and a random heading;
    - ``prepare(maps, discs, theta, keys, round_trip) -> (obs, state, V, models)``: the episode start,
      V [N, legs, H, W] of the VI planner (legs 2 with ``round_trip``: goal and back) and the
      filters' per-map models (likelihood field);
    - ``prior(keys, models, pos, theta, obs, kind)``: the particles of prior ``kind`` after the
      first reading."""
    import jax
    import jax.numpy as jnp

    from jaxnav.planners.vi_planner import VIPlanner

    planner = VIPlanner(env, params)
    prt = params.replace(round_trip=True, max_steps=10 ** 6)
    planner_rt = VIPlanner(env, prt)
    r_max, n_rays = params.max_range, params.num_rays

    @jax.jit
    def maps(keys):
        k_map, k_start, k_theta = (jax.vmap(lambda k, i=i: jax.random.fold_in(k, i))(keys) for i in (0, 1, 2))
        m, discs = jax.vmap(env.new_map, in_axes=(0, None))(k_map, params)
        m = jax.vmap(lambda k, mm: random_start_map(planner, params, k, mm))(k_start, m)
        theta = jax.vmap(lambda k: jax.random.uniform(k, (), minval=-jnp.pi, maxval=jnp.pi))(k_theta)
        return m, discs, theta

    @functools.partial(jax.jit, static_argnames="round_trip")
    def prepare(m, discs, theta, keys, round_trip: bool):
        p, pl = (prt, planner_rt) if round_trip else (params, planner)
        k_ep = jax.vmap(lambda k: jax.random.fold_in(k, 3))(keys)
        obs, st = jax.vmap(env.reset_episode, in_axes=(0, 0, 0, 0, None))(k_ep, m, discs, theta, p)
        v = jax.vmap(pl.plan_one)(st.map)
        models = jax.vmap(lambda mm: lp.model(mm, histogram=False))(st.map)
        return obs, st, v, models

    @functools.partial(jax.jit, static_argnames=("kind", "n_particles"))
    def prior(keys, models, pos, theta, obs, kind: str, n_particles: int = n_particles):
        k_prior, k_c = (jax.vmap(lambda k, i=i: jax.random.fold_in(k, i))(keys) for i in (6, 7))
        z = obs[:, :n_rays] * r_max
        if kind == "uniform" and pool > 1:  # one robot at a time: the pool's scores are pool × P floats
            return jax.lax.map(lambda a: lp.global_particles(a[0], a[1], a[2], n_particles, pool), (k_prior, models, z))
        parts = jax.vmap(lambda k, mo, pp, t: _init_particles(lp, k, mo, pp, t, n_particles, kind, box_half, band))(
            k_prior, models, pos, theta)
        return jax.vmap(lp.pf_correct)(k_c, models, parts, z)

    return maps, prepare, prior, prt


def make_fullsize_curve(env, prt, lp, steps: int):
    """``run(st, v, models, parts, keys) -> (pos errors [steps + 1, N], heading errors [steps + 1, N])``
    (nan after a collision): the VI planner drives the true pose between the random start and the
    goal and back (``prt``: round-trip params; the round trip repeated, so every robot drives all
    ``steps``), the particle filter runs beside it from ``parts`` (any prior); the estimate is
    ``localization.particle_estimate``."""
    import jax
    import jax.numpy as jnp

    from jaxnav.planners.vi_planner import planner_action

    r_max, n_rays, cell = prt.max_range, prt.num_rays, float(prt.resolution)

    def run(st, v, models, parts, keys):
        n = keys.shape[0]
        shape = st.map.grid.shape[1:]
        e0 = jax.vmap(lambda pp, p, t: _errors(pp, p, t, shape, cell))(parts, st.pos, st.theta)

        def body(carry, k):
            st, parts, crashed = carry
            a = jax.vmap(lambda vv, s: planner_action(vv, s, prt))(v, st)
            k_env, k_pf = jax.random.split(k)
            obs, st2, _, _, _, info = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, n), st, a, prt)
            st2 = st2.replace(leg=jnp.where(info["success"], 0, st2.leg))  # back at the start: again to the goal
            crashed = crashed | info["collision"]
            parts = jax.vmap(lp.pf_step)(jax.random.split(k_pf, n), models, parts, a, obs[:, :n_rays] * r_max)
            ep, et = jax.vmap(lambda pp, p, t: _errors(pp, p, t, shape, cell))(parts, st2.pos, st2.theta)
            nan = jnp.float32(jnp.nan)
            return (st2, parts, crashed), (jnp.where(crashed, nan, ep), jnp.where(crashed, nan, et))

        k_steps = jax.random.fold_in(keys[0], 4)
        _, (ep, et) = jax.lax.scan(body, (st, parts, jnp.zeros((n,), bool)), jax.random.split(k_steps, steps))
        return jnp.concatenate([e0[0][None], ep]), jnp.concatenate([e0[1][None], et])

    return run


def make_fullsize_nav(env, params, lp, rule: str, qcfg, samples: int, lp_track=None, switch_at: int = 0,
                      track_particles: int = 0):
    """``run(obs, st, v, models, parts, keys) -> (outcome dict [N], pos errors [max_steps + 1, N])``:
    the family's own episode (its max_steps, no auto-reset) from the random start; ``known``: the
    VI planner on the true pose (``models``/``parts`` unused); ``pf-mode`` / ``pf-qmdp``:
    ``qmdp.particle_action`` on the particle filter's belief (the estimate's pose with the VI
    cost-to-go, or QMDP over ``samples`` particles), exploring while the particles' spread is above
    2 m. ``lax.while_loop``s that stop when every robot is done. With ``lp_track`` and
    ``switch_at`` > 0, the filter keeps ``parts``' count (and ``lp``) for the first ``switch_at``
    steps and is then resampled to ``track_particles`` particles filtered by ``lp_track`` (the
    global search needs many particles, tracking a localized pose few: KLD-sampling's idea with one
    fixed switch; the episode's remaining ~1,000 steps then cost a fraction)."""
    import jax
    import jax.numpy as jnp

    from jaxnav.localization import Particles, systematic_resample
    from jaxnav.planners.qmdp import particle_action
    from jaxnav.planners.vi_planner import planner_action

    r_max, n_rays, cell, t_max = params.max_range, params.num_rays, float(params.resolution), int(params.max_steps)

    def loop(c, loc, t_end, k_steps, v, models):
        n = c[4].shape[0]
        shape = c[2].map.grid.shape[1:]

        def cond(c):
            return (c[0] < t_end) & ~jnp.all(c[4])

        def body(c):
            t, obs, st, parts, fin, out, errs = c
            k_env, k_pf = jax.random.split(jax.random.fold_in(k_steps, t))
            z = obs[:, :n_rays] * r_max
            if rule == "known":
                a = jax.vmap(lambda vv, s: planner_action(vv, s, params))(v, st)
            else:
                a = jax.vmap(lambda vv, s, pp, zz: particle_action(params, s.map, vv[0], pp, zz, qcfg, samples))(
                    v, st, parts, z)
            obs2, st2, _, term, trunc, info = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, n), st, a, params)
            done = (term | trunc) & ~fin
            out = {name: jnp.where(done, info[name], out[name]) for name in out}
            if rule != "known":
                z2 = obs2[:, :n_rays] * r_max
                parts = jax.vmap(loc.pf_step)(jax.random.split(k_pf, n), models, parts, a, z2)
                err = jax.vmap(lambda pp, p, th: _errors(pp, p, th, shape, cell)[0])(parts, st2.pos, st2.theta)
                errs = errs.at[t + 1].set(jnp.where(fin, jnp.nan, err))
            keep = lambda a, b: jnp.where(fin.reshape(fin.shape + (1,) * (a.ndim - 1)), a, b)
            st2 = jax.tree.map(keep, st, st2)  # a finished robot stays where it ended
            obs2 = keep(obs, obs2)
            return t + 1, obs2, st2, parts, fin | done, out, errs

        return jax.lax.while_loop(cond, body, c)

    def run(obs, st, v, models, parts, keys):
        n = keys.shape[0]
        shape = st.map.grid.shape[1:]
        errs = jnp.full((t_max + 1, n), jnp.nan, jnp.float32)
        if rule != "known":
            errs = errs.at[0].set(jax.vmap(lambda pp, p, t: _errors(pp, p, t, shape, cell)[0])(parts, st.pos, st.theta))
        zb, zi = jnp.zeros((n,), bool), jnp.zeros((n,), jnp.int32)
        out0 = {"success": zb, "collision": zb, "timeout": zb, "steps": zi}
        k_steps = jax.random.fold_in(keys[0], 4)
        two = rule != "known" and lp_track is not None and 0 < switch_at < t_max
        c = (jnp.int32(0), obs, st, parts, zb, out0, errs)
        c = loop(c, lp, switch_at if two else t_max, k_steps, v, models)
        if two:
            t, obs, st, parts, fin, out, errs = c
            ks = jax.random.split(jax.random.fold_in(keys[0], 8), n)
            idx = jax.vmap(lambda k, w: systematic_resample(k, w, track_particles))(ks, parts.weight)
            take = lambda a: jnp.take_along_axis(a, idx.reshape(idx.shape + (1,) * (a.ndim - 2)), axis=1)
            small = Particles(pos=take(parts.pos), theta=take(parts.theta),
                              weight=jnp.full((n, track_particles), 1.0 / track_particles, jnp.float32))
            c = loop((t, obs, st, small, fin, out, errs), lp_track, t_max, k_steps, v, models)
        t, _, _, _, fin, out, errs = c
        out["finished"] = fin
        out["loop_steps"] = t
        return out, errs

    return run


def _timed_aot(fn, *args):
    """(result, compile seconds, run seconds) of jit(fn)(*args), compiled ahead of time."""
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, t1 - t0, time.perf_counter() - t1


def _curve_rows(ep, et, steps=CURVE_STEPS):
    """Per step t: (robots, median m, p90 m, share < 1 m, median heading error deg, p90 deg, share
    < 1 m and < 10 deg)."""
    import numpy as np

    rows = []
    for t in steps:
        if t >= ep.shape[0]:
            break
        ok = np.isfinite(ep[t])
        e, h = ep[t][ok], np.degrees(et[t][ok])
        if e.size == 0:
            rows.append((t, 0) + (float("nan"),) * 6)
            continue
        rows.append((t, int(e.size), float(np.median(e)), float(np.quantile(e, 0.9)), float(np.mean(e < 1.0)),
                     float(np.median(h)), float(np.quantile(h, 0.9)), float(np.mean((e < 1.0) & (h < 10.0)))))
    return rows


def main_fullsize(args, argv):
    import jax
    import numpy as np

    import jaxnav
    from jaxnav import evaluation
    from jaxnav.planners.qmdp import QMDPConfig

    fams = args.families
    parts_of = dict(zip(fams, args.pf_particles if len(args.pf_particles) == len(fams)
                        else [args.pf_particles[0]] * len(fams)))
    if len(args.pf_particles) not in (1, len(fams)):
        raise SystemExit(f"--pf-particles: one value or one per family ({len(fams)}), got {len(args.pf_particles)}")
    keys = evaluation.heldout_keys(args.seed, args.maps)
    curve_steps = tuple(t for t in CURVE_STEPS if t <= args.curve_steps)
    band = float(np.radians(args.box_heading_deg))
    rows, lines = [], []
    for fam in fams:
        env, params = jaxnav.make(fam)
        if args.max_steps:
            params = params.replace(max_steps=int(args.max_steps))
        lp = fullsize_localizer(params, args)
        n_p = int(parts_of[fam])
        fam_t0 = time.perf_counter()
        maps_fn, prepare, prior_fn, prt = make_fullsize_setup(env, params, lp, n_p, args.box_size / 2.0, band, args.pf_pool)
        t0 = time.perf_counter()
        m, discs, theta = jax.block_until_ready(maps_fn(keys))
        print(f"{fam}: maps {time.perf_counter() - t0:.1f} s (compile included)", flush=True)
        if args.priors:
            obs, st, v, models = prepare(m, discs, theta, keys, True)
            curve = make_fullsize_curve(env, prt, lp, args.curve_steps)
            compiled = {}
            for prior in args.priors:
                n_c = n_p if prior == "uniform" or not args.box_particles else int(args.box_particles)
                parts = jax.block_until_ready(prior_fn(keys, models, st.pos, st.theta, obs, prior, n_c))
                t_c = 0.0
                if n_c not in compiled:
                    t0 = time.perf_counter()
                    compiled[n_c] = jax.jit(curve).lower(st, v, models, parts, keys).compile()
                    t_c = time.perf_counter() - t0
                t0 = time.perf_counter()
                ep, et = jax.tree.map(np.asarray, jax.block_until_ready(compiled[n_c](st, v, models, parts, keys)))
                t_r = time.perf_counter() - t0
                row = {"family": fam, "kind": "curve", "prior": prior, "maps": args.maps, "particles": n_c,
                       "steps": args.curve_steps, "curve": _curve_rows(ep, et, curve_steps),
                       "collisions": int(np.sum(~np.isfinite(ep[-1]))), "compile_s": t_c, "run_s": t_r,
                       "particle_updates_per_s": args.maps * n_c * args.curve_steps / t_r}
                rows.append(row)
                print({k: v for k, v in row.items() if k != "curve"}, flush=True)
                for r in row["curve"]:
                    print("   ", r, flush=True)
        if args.nav_rules:
            obs, st, v, models = prepare(m, discs, theta, keys, False)
            parts = None
            if any(r != "known" for r in args.nav_rules):
                parts = jax.block_until_ready(prior_fn(keys, models, st.pos, st.theta, obs, "uniform"))
        lp_track = fullsize_localizer(params, args, inject_pool=args.track_inject_pool) if args.switch_at else None
        for rule in args.nav_rules:
            qcfg = QMDPConfig(rule="qmdp" if rule == "pf-qmdp" else "mode", localized_mass=args.localized_mass,
                              explore_spread=1e9 if rule == "pf-greedy" else 2.0)
            run = make_fullsize_nav(env, params, lp, rule, qcfg, args.qmdp_samples, lp_track, args.switch_at,
                                    args.track_particles)
            (out, errs), t_c, t_r = _timed_aot(run, obs, st, v, models, parts, keys)
            out, errs = jax.tree.map(np.asarray, out), np.asarray(errs)
            loop = int(out["loop_steps"])
            two = rule != "known" and args.switch_at and 0 < args.switch_at < loop
            updates = args.maps * (n_p * min(loop, args.switch_at) + args.track_particles * (loop - args.switch_at)
                                   if two else n_p * loop)
            row = {"family": fam, "kind": "nav", "rule": rule, "maps": args.maps, "max_steps": int(params.max_steps),
                   "particles": 0 if rule == "known" else n_p,
                   "success": float(out["success"].mean()), "collision": float(out["collision"].mean()),
                   "timeout": float(out["timeout"].mean()),
                   "mean_steps_success": float(out["steps"][out["success"]].mean()) if out["success"].any() else float("nan"),
                   "loop_steps": loop, "compile_s": t_c, "run_s": t_r}
            if rule != "known":
                row["particle_updates_per_s"] = updates / t_r
                row["particle_updates"] = updates
                if args.switch_at:
                    row["track_particles"], row["switch_at"] = args.track_particles, args.switch_at
                row["error_curve"] = quantiles(errs, out["steps"], curve_steps)
            rows.append(row)
            print({k: v for k, v in row.items() if k != "error_curve"}, flush=True)
        print(f"{fam}: {time.perf_counter() - fam_t0:.0f} s", flush=True)

    lines += [f"Unknown start on full-size structured families ({args.maps} held-out maps a family, seed {args.seed}; "
              f"random start cell (clearance >= 0.5 m) and heading; noise-free sensors and motion; {jax.default_backend()})."
              f" Particle filter: likelihood field, sigma {args.pf_sigma:g} m, filter motion noise "
              f"{args.pf_heading_noise:g} rad / {args.pf_step_noise:.0%} of the step; uniform prior drawn from a pool of "
              f"{args.pf_pool} x the particles scored on the first reading; kidnap term p = {args.pf_p_kidnap:g} carried "
              f"by poses drawn by the readings from {args.pf_inject_pool} uniform poses a step; tempering to an ESS >= "
              f"{args.pf_min_ess:g} x particles. Estimate: the weighted mean of the particles within 1.5 m of the "
              f"densest 3 x 3-cell window.", ""]
    for prior in args.priors:
        what = ("uniform over all free cells x headings" if prior == "uniform" else
                f"a {args.box_size:g} m x {args.box_size:g} m box and a +-{args.box_heading_deg:g} deg heading band "
                f"(the true start pose uniform inside them)")
        lines += [f"Localization error of the estimate, prior {what}; the VI planner drives the true pose "
                  f"(start -> goal -> start ..., {args.curve_steps} steps)", "",
                  "| family | particles | step | robots | median (m) | p90 (m) | < 1 m | heading median (deg) "
                  "| heading p90 (deg) | < 1 m and < 10 deg |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if r["kind"] == "curve" and r["prior"] == prior:
                for t, n, med, p90, share, hmed, hp90, both in r["curve"]:
                    lines.append(f"| {r['family']} | {r['particles']:,} | {t} | {n} | {med:.2f} | {p90:.2f} | "
                                 f"{100 * share:.0f}% | {hmed:.1f} | {hp90:.1f} | {100 * both:.0f}% |")
        lines.append("")
    nav_rows = [r for r in rows if r["kind"] == "nav"]
    lines += [] if not nav_rows else [f"Navigation from an unknown start (uniform prior), the family's max_steps; the filter drops to "
              f"{args.track_particles:,} particles (injection pool {args.track_inject_pool}) after step {args.switch_at}"
              if args.switch_at else "Navigation from an unknown start (uniform prior), the family's max_steps", "",
              "| family | rule | pose | particles | success | collision | timeout | mean steps (successes) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["kind"] == "nav":
            pose = {"known": "true pose", "pf-mode": "estimate, VI cost-to-go; explore until localized",
                    "pf-greedy": "estimate, VI cost-to-go from the first step",
                    "pf-qmdp": f"QMDP over {args.qmdp_samples} particles; explore until localized"}[r["rule"]]
            lines.append(f"| {r['family']} | {r['rule']} | {pose} | {r['particles']:,} | {100 * r['success']:.1f}% | "
                         f"{100 * r['collision']:.1f}% | {100 * r['timeout']:.1f}% | {r['mean_steps_success']:.1f} |")
    lines += ["", "Wall time and filter throughput (run = the jitted run after an ahead-of-time compile; the rate "
              "counts every robot's particles every step of the loop, planner and env included)", "",
              "| family | run | particles | compile (s) | run (s) | particle-updates/s |", "|---|---|---|---|---|---|"]
    for r in rows:
        what = f"curve, {r['prior']} prior" if r["kind"] == "curve" else f"nav, {r['rule']}"
        rate = common.fmt_rate(r["particle_updates_per_s"]) if "particle_updates_per_s" in r else "-"
        lines.append(f"| {r['family']} | {what} | {r['particles']:,} | {r['compile_s']:.1f} | {r['run_s']:.1f} | {rate} |")
    table = "\n".join(lines)
    paths = None
    if common.wants_files(args):
        meta = {"command": common.command("localization", argv), "machine": common.describe(), "args": vars(args)}
        paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
    common.print_table(table, paths)
    return rows


if __name__ == "__main__":
    main()
