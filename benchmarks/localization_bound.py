"""How much of the unknown-start localization gap is the filter's and how much the readings' (issue 17).

The ``pf_mode`` navigator (``eval.py --planner pf_mode --localize uniform``: Monte Carlo localization
with 16,384 particles, acting on its estimate, exploring along the walls until localized) drives each
robot of held-out maps of a family from an unknown start. Beside its particle filter, the **exact
histogram filter** (eq. 4.20 on the full state grid: every free cell × 36 headings, the same
likelihood-field Z with σ = 1 m and free-space score, the same filter-side motion noise, no kidnap term) is fed the same
actions and readings. Both estimates' errors from the true position are reported after t steps
(median, 90th percentile, share within 1 m; a robot whose episode ended before t counts with its
error at the end, as ``evaluation.rollout`` does), and the histogram's posterior mass within 1 m of
the true position.

Where the histogram's mode is also far off, the readings along that path do not tell the place
apart (halls whose halls look alike): no filter can do better on that path, and only the acting rule
(where it drives while unlocalized) can. Where the histogram is right and the particles are not,
the particle filter is what to improve.

    python -m benchmarks.localization_bound --families halls rooms --maps 16 --steps 200
    python -m benchmarks.localization_bound --quick          # smoke test (tiny scene, 2 robots)

The histogram costs ~2 MB of belief per robot on a 120 m map and dominates the run's time on a CPU.
"""
from __future__ import annotations

import argparse
import time

from benchmarks import common

STEPS_AT = (10, 25, 50, 100, 200, 400)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.localization_bound", description=__doc__.split("\n\n")[0])
    p.add_argument("--families", nargs="+", default=["halls", "rooms"], help="jaxnav.make profiles (or scene:PATH)")
    p.add_argument("--maps", type=int, default=16, help="held-out maps per family (one robot each)")
    p.add_argument("--batch", type=int, default=8, help="robots per jitted batch")
    p.add_argument("--steps", type=int, default=200, help="steps driven (the episode may end before)")
    p.add_argument("--particles", type=int, default=16384, help="the navigator's particles per robot")
    p.add_argument("--hist-headings", type=int, default=36, help="the histogram's heading bins")
    p.add_argument("--cell-factor", type=int, default=1,
                   help="the histogram's state cells per map cell and axis (2: 0.5 m states on 1 m maps; 4x the work)")
    p.add_argument("--proposal", default=None, help="the navigator's kidnap-term proposal (planners.localized."
                   "PROPOSALS; default its PROPOSAL, 'histogram')")
    p.add_argument("--seed", type=int, default=0, help="held-out seed (evaluation.heldout_keys)")
    common.add_output_args(p, "localization_bound", "smoke test: scene:scenes/tiny.txt, 2 maps, 12 steps")
    return p.parse_args(argv)


def make_runner(env, params, particles: int, steps: int, headings: int = 36, cell_factor: int = 1,
                proposal: str | None = None):
    """``run(keys) -> dict of [steps, N] arrays``: the pf_mode navigator's rollout with the exact
    histogram filter beside it (module docstring); ``pf_err`` / ``hist_err`` (m), ``hist_mass1``
    (posterior mass within 1 m of the true position) and ``live`` (the first episode still running
    before that step)."""
    import jax
    import jax.numpy as jnp

    from jaxnav.localization import Localizer
    from jaxnav.planners import localized, navigators

    opts = {} if proposal is None else {"proposal": proposal}
    penv, policy = navigators.make("pf_mode", env, params, particles=particles, prior="uniform", **opts)
    # The histogram: the navigator filter's Z (likelihood field, σ = 1 m) and filter-side motion noise,
    # no kidnap term (nothing is lost on the full grid, so it needs none).
    loc = Localizer(penv.loc.params, localized.histogram_config(headings, penv.loc.cfg.free_space_step,
                                                                cell_factor=cell_factor))
    n_rays, r_max = params.num_rays, params.max_range

    def hist_stats(f, pos):
        mode = loc.mode(f)[0]
        x, y = loc.centres(f.shape[1:])
        near = (jnp.hypot(x - pos[0], y - pos[1]) <= 1.0).astype(f.dtype)
        return jnp.linalg.norm(mode - pos), jnp.sum(f * near[None])

    @jax.jit
    def run(keys):
        n = keys.shape[0]
        obs, st = jax.vmap(penv.reset, in_axes=(0, None))(keys, params)
        models = jax.vmap(lambda m: loc.model(m, histogram=False))(st.env.map)
        f = jax.vmap(loc.correct)(models, jax.vmap(loc.uniform_prior)(models), obs[:, :n_rays] * r_max)

        def body(carry, k):
            obs, st, f = carry
            live = ~st.finished
            a = policy(obs, st)
            obs2, st2, _, _, _, info = jax.vmap(penv.step, in_axes=(0, 0, 0, None))(jax.random.split(k, n), st, a, params)
            f2 = jax.vmap(loc.update)(models, f, a, obs2[:, :n_rays] * r_max)
            f2 = jnp.where(live[:, None, None, None], f2, f)  # frozen with the robot once its episode ended
            he, hm = jax.vmap(hist_stats)(f2, st2.env.pos)
            return (obs2, st2, f2), {"pf_err": info["est_error"], "hist_err": he, "hist_mass1": hm, "live": live}

        k_steps = jax.random.fold_in(keys[0], 1)
        _, out = jax.lax.scan(body, (obs, st, f), jax.random.split(k_steps, steps))
        return out

    return run


def at_steps(out, steps_at):
    """Per t: the value after t steps of each robot's first episode (its last value if it ended before)."""
    import numpy as np

    live = out["live"]  # [T, N]: the episode was running before step i
    last = np.maximum(np.cumsum(live, axis=0) - 1, 0)  # index of the last live step up to i
    rows = {}
    for t in steps_at:
        if t > live.shape[0]:
            break
        i = last[t - 1]
        rows[t] = {k: out[k][i, np.arange(live.shape[1])] for k in ("pf_err", "hist_err", "hist_mass1")}
    return rows


def summary(rows):
    import numpy as np

    def q(e):
        return {"median_m": float(np.median(e)), "p90_m": float(np.quantile(e, 0.9)), "below_1m": float(np.mean(e < 1.0))}

    return {t: {"pf": q(r["pf_err"]), "hist": q(r["hist_err"]), "hist_mass1_mean": float(np.mean(r["hist_mass1"]))}
            for t, r in rows.items()}


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        args.families, args.maps, args.batch, args.steps, args.particles = ["scene:scenes/tiny.txt"], 2, 2, 12, 256
    import jax
    import numpy as np

    import jaxnav
    from jaxnav import evaluation
    from jaxnav.planners import localized

    results = []
    for fam in args.families:
        env, params = jaxnav.make(fam)
        run = make_runner(env, params, args.particles, args.steps, args.hist_headings, args.cell_factor, args.proposal)
        keys = evaluation.heldout_keys(args.seed, args.maps)
        t0 = time.perf_counter()
        outs = []
        for i in range(0, args.maps, args.batch):
            k = keys[i:i + args.batch]
            take = k.shape[0]
            if take < args.batch:
                k = jax.numpy.concatenate([k, keys[:args.batch - take]])
            outs.append({n: np.asarray(v)[:, :take] for n, v in run(k).items()})
            print(f"{fam}: {i + take}/{args.maps} maps, {time.perf_counter() - t0:.0f} s", flush=True)
        out = {n: np.concatenate([o[n] for o in outs], axis=1) for n in outs[0]}
        s = summary(at_steps(out, [t for t in STEPS_AT if t <= args.steps]))
        results.append({"family": fam, "maps": args.maps, "steps": args.steps, "particles": args.particles,
                        "proposal": args.proposal or localized.PROPOSAL,
                        "hist_headings": args.hist_headings, "hist_cell_m": float(params.resolution) / args.cell_factor,
                        "wall_s": time.perf_counter() - t0, "at": s})
        print({t: (v["pf"]["below_1m"], v["hist"]["below_1m"]) for t, v in s.items()}, flush=True)

    ts = sorted({t for r in results for t in r["at"]})
    head = "| family | filter | " + " | ".join(f"t = {t}" for t in ts) + " |"
    lines = ["Error of the position estimate (m) after t steps of the pf_mode navigator's episode from an unknown "
             "start, median / 90th percentile / share within 1 m; the histogram row's last figure in brackets: its "
             "mean posterior mass within 1 m of the true position.", "", head, "|---|---|" + "---|" * len(ts)]
    for r in results:
        for name, key in ((f"particles ({r['particles']:,}, the navigator's; proposal {r['proposal']})", "pf"), (f"histogram ({r['hist_headings']} headings, {r['hist_cell_m']:g} m cells)", "hist")):
            cells = []
            for t in ts:
                v = r["at"].get(t)
                if v is None:
                    cells.append("–")
                    continue
                e = v[key]
                extra = f" [{100 * v['hist_mass1_mean']:.0f}%]" if key == "hist" else ""
                cells.append(f"{e['median_m']:.2f} / {e['p90_m']:.1f} / {100 * e['below_1m']:.0f}%{extra}")
            lines.append(f"| {r['family']} ({r['maps']} maps) | {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Held-out seed {args.seed}; the same actions and readings feed both filters. Wall: "
              + ", ".join(f"{r['family']} {r['wall_s']:.0f} s" for r in results) + "."]
    table = "\n".join(lines)
    paths = None
    if common.wants_files(args):
        paths = common.save_results(args.name, results, {"command": common.command("localization_bound", argv)}, table)
    common.print_table(table, paths)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
