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


def make_runner(env, params, loc, rule: str, max_steps: int, kidnap_at: int | None = None):
    """``run(keys) -> (outcome dict [N], errors [max_steps + 1, N] (nan once finished))``, jitted.
    ``kidnap_at``: at that step every robot is carried to another random start pose (heading
    uniform), which its filter is not told."""
    import jax
    import jax.numpy as jnp

    from jaxnav import world
    from jaxnav.planners.qmdp import QMDPConfig, q_table, qmdp_action
    from jaxnav.planners.vi_planner import VIPlanner, planner_action
    from jaxnav.types import Discs

    planner = VIPlanner(env, params)
    qcfg = QMDPConfig(rule="mode" if rule == "mode" else "qmdp")
    r_max, n_rays = params.max_range, params.num_rays

    def error(f, pos):
        return jnp.linalg.norm(loc.mode(f)[0] - pos)

    def random_start(key, m):
        """The map with its start moved to a random free cell centre that reaches the goal with a
        clearance >= 0.5 m (the profile's start is the same place on every map of a family)."""
        v = planner.plan_one(m)[0]
        res = params.resolution
        h, w = v.shape
        x = ((jnp.arange(w) + 0.5) * res)[None, :]
        y = ((jnp.arange(h) + 0.5) * res)[:, None]
        pts = jnp.stack(jnp.broadcast_arrays(x, y), -1).reshape(-1, 2)
        clear = jax.vmap(lambda p: world.clearance(p, m, st_discs(), params))(pts)
        ok = jnp.isfinite(v.reshape(-1)) & (clear >= 0.5) & (jnp.linalg.norm(pts - m.goal, axis=-1) > 2 * params.d_win)
        i = jax.random.categorical(key, jnp.where(ok, 0.0, -jnp.inf))
        return m.replace(start=pts[i])

    def st_discs():
        z = jnp.zeros((0,), jnp.float32)
        return Discs(pos=jnp.zeros((0, 2)), vel=jnp.zeros((0, 2)), radius=z, active=jnp.zeros((0,), bool))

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


if __name__ == "__main__":
    main()
