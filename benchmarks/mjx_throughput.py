"""MJX backend vs raycast backend: env steps/s at equal N (SPEC §1 "Second backend (MJX)").

For each number of envs N and each backend, one timed call runs ``--steps`` steps of N envs in
one jitted ``lax.scan`` over ``jax.vmap(env.step)`` with uniform random actions — the same
rollout as ``env_throughput`` (``common.make_rollout``: per-env keys split every step, observations and rewards folded
into a checksum so XLA cannot drop the sensing, state donated). Both backends run on the *same*
maps (drawn once with the raycast env's ``reset``; each backend caches its own reset
observation). Compile time is measured apart: ``lower`` and ``compile`` of the AOT path, then
every timed call runs the compiled executable (so the MJX program, which takes a long time to
compile on a CPU, is compiled once per N).

Reported per (backend, N): best and median steps/s over ``--repeats`` calls, the first call
of the compiled program, lower/compile seconds, and the raycast/MJX steps/s ratio at that N.

Needs only jax, numpy, mujoco and mujoco-mjx beyond jaxnav itself (whose env types use flax),
so it runs unchanged on a GPU machine (default N grid grows there).

    python -m benchmarks.mjx_throughput                   # CPU: N 16 64 256, saves results
    python -m benchmarks.mjx_throughput --quick           # smoke test, no files
    python -m benchmarks.mjx_throughput --profile thesis-250 --n-envs 1024 4096
"""
from __future__ import annotations

import argparse
import time

from benchmarks import common

CPU_N = (16, 64, 256)
GPU_N = (256, 1024, 4096, 16384)


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.mjx_throughput",
        description="Steps/s of the MJX backend vs the raycast backend at equal N.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--profile", default="small", help="env profile (jaxnav.PROFILES) or scene:PATH")
    p.add_argument("--n-envs", type=int, nargs="+", default=None,
                   help=f"numbers of parallel envs (default {' '.join(map(str, CPU_N))} on a CPU, "
                        f"{' '.join(map(str, GPU_N))} on a GPU)")
    p.add_argument("--steps", type=int, default=20, help="scan length (env steps per env) of one timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per point (best and median reported)")
    p.add_argument("--backends", nargs="+", default=["raycast", "mjx"], choices=("raycast", "mjx"))
    p.add_argument("--substeps", type=int, default=None, help="MJX physics substeps per action (default: MjxPhysics's)")
    p.add_argument("--contact-slots", type=int, default=None,
                   help="MJX contact slots (0 = every box collides; default: MjxPhysics's)")
    common.add_output_args(p, "mjx_throughput", "smoke test: N 4 16, 5 steps, 1 repeat, no files (unless --save)")
    args = p.parse_args(argv)
    if args.quick:
        args.n_envs = args.n_envs or [4, 16]
        args.steps, args.repeats = min(args.steps, 5), 1
    return args


def measure(env, params, pool, n: int, steps: int, repeats: int) -> dict:
    import jax

    state = common.states_for(pool, n, env, params, recompute_obs=True)  # this backend's reset observation
    key = jax.random.PRNGKey(1)
    t_a = time.perf_counter()
    lowered = common.make_rollout(env, params, n, steps).lower(state, key)
    t_b = time.perf_counter()
    roll = lowered.compile()
    t_c = time.perf_counter()
    first, times, total_done = common.time_calls(roll, state, key, repeats)
    return {**common.rate_row(n, steps, repeats, times, first, t_b - t_a, t_c - t_b), "episodes_ended": total_done}


def markdown_table(rows: list[dict]) -> str:
    lines = ["| profile | backend | N | steps/s (best) | steps/s (median) | raycast / backend (best) | first call s "
             "| lower s | compile s |", "|" + "---|" * 9]
    base = {r["n_envs"]: r["steps_per_s_best"] for r in rows if r["status"] == "ok" and r["backend"] == "raycast"}
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['profile']} | {r['backend']} | {r['n_envs']} | {r['status']} | | | | | |")
            continue
        ratio = f"{base[r['n_envs']] / r['steps_per_s_best']:.1f}x" if r["n_envs"] in base else "n/a"
        lines.append(f"| {r['profile']} | {r['backend']} | {r['n_envs']} | {common.fmt_rate(r['steps_per_s_best'])} "
                     f"| {common.fmt_rate(r['steps_per_s_median'])} | {ratio} | {r['first_call_s']:.2f} "
                     f"| {r['lower_s']:.2f} | {r['compile_s']:.2f} |")
    return "\n".join(lines)


def main(argv=None):
    args = parse_args(argv)
    import dataclasses

    import jax
    import mujoco

    import jaxnav
    from jaxnav.backends.mjcf import MjxPhysics

    backend = jax.default_backend()
    n_list = sorted(set(args.n_envs or (CPU_N if backend == "cpu" else GPU_N)))
    physics = MjxPhysics()
    if args.substeps is not None:
        physics = dataclasses.replace(physics, substeps=args.substeps)
    if args.contact_slots is not None:
        physics = dataclasses.replace(physics, contact_slots=args.contact_slots)
    physics.validate()
    print(f"jax backend={backend} device={getattr(jax.devices()[0], 'device_kind', '?')}  profile={args.profile} "
          f"N={n_list} steps={args.steps} repeats={args.repeats} mujoco={mujoco.__version__} physics={physics}",
          flush=True)
    envs = {}
    for b in args.backends:
        envs[b] = jaxnav.make(args.profile, backend=b, **({"physics": physics} if b == "mjx" else {}))
    ref_env, params = jaxnav.make(args.profile)
    t0 = time.perf_counter()
    pool = common.draw_pool(ref_env, params, max(n_list), chunk=max(n_list))
    reset_s = time.perf_counter() - t0
    print(f"drew {max(n_list)} maps in {reset_s:.1f} s (raycast reset, incl. compile)", flush=True)

    save = common.wants_files(args)
    load_start = common.loadavg()
    command = common.command("mjx_throughput", argv)

    def report(rows, final: bool):
        table = markdown_table(rows)
        paths = None
        if save:
            meta = {
                "command": command, "complete": final, "args": dict(vars(args)), "machine": common.describe(),
                "loadavg_at_start": load_start, "mujoco": mujoco.__version__,
                "physics": dataclasses.asdict(physics), "reset_pool_s": reset_s,
                "notes": [
                    "steps/s = N x steps per call / wall time of one call of the AOT-compiled rollout (best and "
                    "median of the repeats); 'first call' = the first run of the compiled program; 'lower' / "
                    "'compile' = `jit(...).lower(...)` and `.compile()`. Both backends step the same maps "
                    "(random obstacles of the profile) with uniform random actions and auto-reset. "
                    "'raycast / backend' = the raycast backend's best steps/s over this row's at the same N. "
                    f"Load average at start: {load_start} (a shared machine: compare ratios, not absolute numbers).",
                    "" if final else "**Incomplete run** (cut short): only the rows above were measured.",
                ],
            }
            paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
        return table, paths

    rows = []
    for n in n_list:
        for b in args.backends:
            env, _ = envs[b]
            base = {"profile": args.profile, "backend": b}
            try:
                row = {**base, **measure(env, params, pool, n, args.steps, args.repeats)}
                print(f"  {b:7s} N={n:>7d}  {common.fmt_rate(row['steps_per_s_best']):>12s} steps/s best "
                      f"({common.fmt_rate(row['steps_per_s_median'])} median)  lower {row['lower_s']:.1f} s  "
                      f"compile {row['compile_s']:.1f} s", flush=True)
            except Exception as e:  # out of memory and the like: record and go on
                status, msg = common.error_status(e)
                row = {**base, "status": status, "n_envs": n, "error": msg}
                print(f"  {b:7s} N={n:>7d}  {status}: {msg}", flush=True)
            rows.append(row)
            report(rows, final=False)
    table, paths = report(rows, final=True)
    common.print_table(table, paths)
    return rows


if __name__ == "__main__":
    main()
