"""Value iteration throughput: thesis-250 maps solved to convergence per second (``jaxnav.planners.dp``).

For each batch size B in ``--batch-sizes``, one timed call is ``jax.jit(jax.vmap(value_iteration))``
on B different thesis-250 maps (250 × 250 cells, drawn by ``jaxnav.make("thesis-250")`` resets;
the planning grid of each map = obstacles grown by the robot radius, start and goal free), run
until every map has converged (``tol = 0``: the exact float32 fixpoint) — the work
``evaluation.l8_length`` (L8) does. B = 1 calls the unbatched function. Reported per row:
maps/s (best and median of ``--repeats`` timed calls), the first call (compile + run) and, timed
apart on a fresh copy, ``lower`` and XLA ``compile``; sweeps per map (mean and max) and the
fraction converged. For reference the same batches run through ``grid.fast_distance``
(Gauss–Seidel raster sweeps, exact too); one row of value iteration with slip (``--slip``) and
one of policy iteration (``--pi-batch`` maps) follow. Every VI row is checked against
``fast_distance`` (L* at the start cell, |diff| < 1e-3 m). Last, the VI planner
(``vi_planner.VIPlanner``, the oracle) drives the robot on ``--planner-maps`` held-out maps (one way and
round trip, ``evaluation.rollout``): its success rate and SPL go into the notes of the result.

Needs only jax, flax and numpy (and jaxnav); runs unchanged on a GPU.

    python -m benchmarks.dp_throughput                     # CPU defaults, saves results
    python -m benchmarks.dp_throughput --batch-sizes 1 8 32 128 512 1024   # e.g. on a GPU
    python -m benchmarks.dp_throughput --quick             # smoke test, no files
"""
from __future__ import annotations

import argparse
import statistics
import time

from benchmarks import common


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.dp_throughput", description="Value / policy iteration maps/s on thesis-250 maps.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--profile", default="thesis-250", help="env profile whose maps are solved")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 8, 32, 128], help="maps per call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per row (best and median reported)")
    p.add_argument("--sweeps-per-check", type=int, default=8, help="DPConfig.sweeps_per_check")
    p.add_argument("--slip", type=float, default=0.1, help="slip probability of the slip row (0 = no slip row)")
    p.add_argument("--slip-tol", type=float, default=1e-4, help="tolerance (m) of the slip row")
    p.add_argument("--slip-batch", type=int, default=8, help="maps in the slip row")
    p.add_argument("--pi-batch", type=int, default=1, help="maps in the policy-iteration row (0 = none)")
    p.add_argument("--pi-repeats", type=int, default=1, help="timed calls of the policy-iteration row")
    p.add_argument("--no-fast", action="store_true", help="skip the fast_distance reference rows")
    p.add_argument("--planner-maps", type=int, default=200,
                   help="held-out maps the VI planner drives on (one way and round trip; 0 = skip)")
    p.add_argument("--seed", type=int, default=0, help="seed of the maps")
    common.add_output_args(p, "dp_throughput", "smoke test: batches 1 8, 1 repeat, no PI, no files")
    args = p.parse_args(argv)
    if args.quick:
        args.batch_sizes = [b for b in args.batch_sizes if b <= 8] or [1, 8]
        args.repeats, args.pi_batch, args.slip_batch, args.planner_maps = 1, 0, min(args.slip_batch, 8), 0
    for name in ("repeats", "pi_repeats", "sweeps_per_check"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}={getattr(args, name)}: allowed values are integers >= 1")
    if min(args.batch_sizes) < 1 or args.slip_batch < 1 or args.pi_batch < 0 or args.planner_maps < 0:
        p.error("batch sizes must be >= 1 (--pi-batch, --planner-maps >= 0)")
    if not 0.0 <= args.slip < 1.0:
        p.error(f"--slip={args.slip}: allowed values are in [0, 1)")
    return args


def draw_grids(profile: str, n: int, seed: int):
    """Planning grids (free [n, H, W], goal cell [n, 2], start cell [n, 2]) of n maps from resets."""
    import jax

    import jaxnav
    from jaxnav import evaluation
    from jaxnav.grid import planning_grid

    env, params = jaxnav.make(profile)
    keys = evaluation.heldout_keys(seed, n)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    grid = jax.jit(jax.vmap(lambda m: planning_grid(m, params.resolution, params.robot_radius)))
    free, goal, start = [], [], []
    chunk = 256
    for i in range(0, n, chunk):
        _, st = reset(keys[i:i + chunk], params)
        f, g, s = grid(st.map)
        free.append(f), goal.append(g), start.append(s)
    cat = lambda xs: jax.numpy.concatenate(xs)[:n]
    return jax.block_until_ready((cat(free), cat(goal), cat(start))), params


def planner_eval(profile: str, n: int, seed: int, round_trip: bool) -> dict:
    """Success / collision / SPL of the VI planner on n held-out maps (``evaluation.summarize``)."""
    import jax
    import numpy as np

    import jaxnav
    from jaxnav import evaluation
    from jaxnav.planners.vi_planner import VIPlanner

    env, params = jaxnav.make(profile)
    if round_trip:
        params = params.replace(round_trip=True, max_steps=2 * params.max_steps)
    planner = VIPlanner(env, params)

    @jax.jit
    def run(keys):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        v = planner.plan(state.map)
        out, _ = evaluation.rollout(env, params, planner.policy(v), obs, state, jax.random.fold_in(keys[0], 1),
                                    params.max_steps)
        l8 = jax.vmap(lambda m: evaluation.l8_length(m, params.resolution, params.robot_radius))(state.map)
        return out, l8 * (2.0 if round_trip else 1.0), state.map

    t0 = time.perf_counter()
    out, l8, maps = jax.block_until_ready(run(evaluation.heldout_keys(seed, n)))
    res = evaluation.summarize(jax.tree.map(np.asarray, out), evaluation.optimal_lengths(maps, params), np.asarray(l8))
    res["wall_time_s"] = time.perf_counter() - t0
    res["round_trip"] = round_trip
    return res


def timed(fn, args, repeats: int) -> tuple[dict, object]:
    """AOT lower/compile of a fresh jit (apart), first call of the jitted fn, then ``repeats`` calls."""
    import jax

    t_a = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t_b = time.perf_counter()
    lowered.compile()
    t_c = time.perf_counter()
    del lowered
    f = jax.jit(fn)
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return {"lower_s": t_b - t_a, "compile_s": t_c - t_b, "first_call_s": first, "best_s": min(times),
            "median_s": statistics.median(times), "repeats": repeats}, out


def main(argv=None):
    args = parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxnav.grid import fast_distance
    from jaxnav.planners import dp

    load_start = common.loadavg()
    backend = jax.default_backend()
    dev_kind = getattr(jax.devices()[0], "device_kind", "cpu")
    n_max = max(args.batch_sizes + [args.slip_batch if args.slip > 0 else 0, args.pi_batch])
    print(f"backend={backend} device={dev_kind}  profile={args.profile} batches={args.batch_sizes} "
          f"repeats={args.repeats}", flush=True)
    t0 = time.perf_counter()
    (free, goal, start), params = draw_grids(args.profile, n_max, args.seed)
    draw_s = time.perf_counter() - t0
    h, w = free.shape[1:]
    print(f"drew {n_max} maps ({h}x{w}) in {draw_s:.1f} s (incl. compile)", flush=True)
    res = params.resolution
    det = dp.DPConfig(sweeps_per_check=args.sweeps_per_check)
    rows = []
    l_ref = {}

    def vi_fn(cfg, b):
        if b == 1:
            return lambda f, g: jax.tree.map(lambda x: x[None], dp.value_iteration(f[0], g[0], cfg, res))
        return jax.vmap(lambda f, g: dp.value_iteration(f, g, cfg, res))

    def fd_fn(b):
        one = lambda f, g: fast_distance(f, g) * jnp.float32(res)
        return (lambda f, g: one(f[0], g[0])[None]) if b == 1 else jax.vmap(one)

    def at_start(v, b):
        v = np.asarray(v)
        s = np.asarray(start[:b])
        return v[np.arange(b), s[:, 0], s[:, 1]]

    def add(row, stats, b):
        row.update(stats)
        row["maps_per_s_best"] = b / stats["best_s"]
        row["maps_per_s_median"] = b / stats["median_s"]
        rows.append(row)
        extra = f"  sweeps mean {row['sweeps_mean']:.0f} max {row['sweeps_max']}" if "sweeps_mean" in row else ""
        print(f"  {row['algo']:<22s} B={b:>5d}  {row['maps_per_s_best']:>9.1f} maps/s best "
              f"({row['maps_per_s_median']:.1f} median)  first call {stats['first_call_s']:.2f} s  "
              f"compile {stats['compile_s']:.2f} s{extra}", flush=True)

    planner = {}

    def report(final: bool):
        table = markdown_table(rows)
        plines = [f"- VI planner ({'round trip' if k == 'round_trip' else 'one way'}, {r['n_episodes']} held-out "
                  f"maps, seed {args.seed}): success {100 * r['success']['rate']:.1f}% "
                  f"[{100 * r['success']['ci95'][0]:.1f}, {100 * r['success']['ci95'][1]:.1f}], collision "
                  f"{100 * r['collision']['rate']:.1f}%, SPL {r['spl']['mean']:.3f} "
                  f"[{r['spl']['ci95'][0]:.3f}, {r['spl']['ci95'][1]:.3f}] ({r['wall_time_s']:.0f} s incl. compile)"
                  for k, r in planner.items()]
        if not common.wants_files(args):
            return table, None
        meta = {
            "command": common.command("dp_throughput", argv),
            "complete": final, "args": dict(vars(args)), "machine": common.describe(), "loadavg_at_start": load_start,
            "maps": {"profile": args.profile, "n": n_max, "shape": [h, w], "draw_s": draw_s},
            "notes": [
                "maps/s = B / wall time of one jitted call that solves B maps to convergence (best and median "
                "of the repeats); 'first call' = compile + run; 'lower'/'compile' = `jit(...).lower(...)` and "
                "`.compile()` of a fresh copy, timed apart. Sweeps = Bellman backups of the whole grid per map "
                "(value iteration: Jacobi sweeps of eq. 4.29; policy iteration: evaluation sweeps of eq. 4.26). "
                "fast_distance = `grid.fast_distance` (Gauss–Seidel raster sweeps + exact in-row "
                "transforms, same graph and costs), for reference. Maps: thesis-250 resets "
                f"(`evaluation.heldout_keys({args.seed}, n)`), B uses the first B. Load average at the start: "
                f"{load_start} (other work on a small CPU lowers every number; compare rows of one run).",
                "" if final else "**Incomplete run**: only the rows above were measured.",
                *plines,
            ],
            "planner": planner,
        }
        return table, common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)

    for b in sorted(set(args.batch_sizes)):
        fb, gb = free[:b], goal[:b]
        stats, (v, iters, conv) = timed(vi_fn(det, b), (fb, gb), args.repeats)
        l_vi = at_start(v, b)
        row = {"algo": "value_iteration", "batch": b, "slip": 0.0, "sweeps_mean": float(np.mean(iters)),
               "sweeps_max": int(np.max(iters)), "converged": float(np.mean(conv))}
        if not args.no_fast:
            fstats, d = timed(fd_fn(b), (fb, gb), args.repeats)
            l_ref[b] = at_start(d, b)
            both_inf = np.isinf(l_vi) & np.isinf(l_ref[b]) & (np.sign(l_vi) == np.sign(l_ref[b]))
            # a start cut off on the planning grid (its inflation can close a gap the world leaves open, as on
            # scenes/tiny.txt) is +inf in both: equal, not inf - inf = nan
            with np.errstate(invalid="ignore"):  # inf - inf where both_inf: masked out
                diff = np.where(both_inf, 0.0, np.abs(l_vi - l_ref[b]))
            row["lstar_max_abs_diff_vs_fast_distance"] = float(np.max(diff))
            row["starts_unreachable_on_grid"] = int(np.sum(both_inf))
            if not row["lstar_max_abs_diff_vs_fast_distance"] < 1e-3:
                raise AssertionError(f"value iteration's L* differs from fast_distance: {row}")
        add(row, stats, b)
        if not args.no_fast:
            add({"algo": "fast_distance (ref.)", "batch": b, "slip": 0.0}, fstats, b)
        report(False)

    if args.slip > 0:
        b = args.slip_batch
        cfg = dp.DPConfig(slip=args.slip, tol=args.slip_tol, sweeps_per_check=args.sweeps_per_check)
        stats, (v, iters, conv) = timed(vi_fn(cfg, b), (free[:b], goal[:b]), args.repeats)
        add({"algo": f"value_iteration slip={args.slip:g}", "batch": b, "slip": args.slip, "tol": args.slip_tol,
             "sweeps_mean": float(np.mean(iters)), "sweeps_max": int(np.max(iters)),
             "converged": float(np.mean(conv))}, stats, b)
        report(False)

    if args.pi_batch > 0:
        b = args.pi_batch
        one = lambda f, g: dp.policy_iteration(f, g, det, res)
        fn = (lambda f, g: jax.tree.map(lambda x: x[None], one(f[0], g[0]))) if b == 1 else jax.vmap(one)
        stats, (v, pol, rounds, sweeps, conv) = timed(fn, (free[:b], goal[:b]), args.pi_repeats)
        l_pi = at_start(v, b)
        row = {"algo": "policy_iteration", "batch": b, "slip": 0.0, "sweeps_mean": float(np.mean(sweeps)),
               "sweeps_max": int(np.max(sweeps)), "rounds_mean": float(np.mean(rounds)),
               "converged": float(np.mean(conv))}
        vi_v = jax.jit(vi_fn(det, b))(free[:b], goal[:b])[0]
        row["lstar_max_abs_diff_vs_value_iteration"] = float(np.max(np.abs(l_pi - at_start(vi_v, b))))
        add(row, stats, b)

    if args.planner_maps > 0:
        for rt in (False, True):
            r = planner_eval(args.profile, args.planner_maps, args.seed, rt)
            planner["round_trip" if rt else "one_way"] = r
            print(f"  VI planner {'round trip' if rt else 'one way'}: success {r['success']['rate']:.3f}, "
                  f"collision {r['collision']['rate']:.3f}, SPL {r['spl']['mean']:.3f} ({r['wall_time_s']:.0f} s)",
                  flush=True)
            report(False)

    table, paths = report(True)
    common.print_table(table, paths)
    return rows


def markdown_table(rows: list[dict]) -> str:
    head = ("| algorithm | maps (B) | maps/s (best) | maps/s (median) | first call s (compile+run) | lower s "
            "| compile s | sweeps/map mean (max) | converged |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        sweeps = f"{r['sweeps_mean']:.0f} ({r['sweeps_max']})" if "sweeps_mean" in r else "—"
        if "rounds_mean" in r:
            sweeps += f", {r['rounds_mean']:.0f} improvement rounds"
        conv = f"{100 * r['converged']:.0f}%" if "converged" in r else "—"
        lines.append(f"| {r['algo']} | {r['batch']} | {r['maps_per_s_best']:,.1f} | {r['maps_per_s_median']:,.1f} "
                     f"| {r['first_call_s']:.2f} | {r['lower_s']:.2f} | {r['compile_s']:.2f} | {sweeps} | {conv} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
