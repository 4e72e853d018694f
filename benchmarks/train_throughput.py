"""NNQL training throughput: env steps/s *including learning*, compile apart (issue 3 target:
>= 2e7 on one H100).

For each N (robots = maps) and variant, the learner's jitted chunk ``NNQL.run(state, --steps)``
is compiled once (time reported apart), then timed ``--repeats`` times (state donated, so one
copy lives on the device). One update step = one env step of every robot + ``updates_per_step``
SGD steps; env steps/s = N x steps / wall. Next to it, the same N and maps stepped with random
actions and no learning (``env-only``), so the table shows what learning costs on top of the
world. Variants are ``name:FIELD=VALUE,FIELD=VALUE`` overrides of ``reactive_defaults()``.

Memory (issue 22): XLA's own account of each compiled program (``compiled.memory_analysis()``,
CPU and GPU alike): for the initial state (``init``: maps drawn, replay store allocated) and the
timed chunk (``run``, state donated), the bytes one call allocates (arguments + outputs - donated
aliases + temporaries), per robot, next to the env state per robot. ``--memory-only`` compiles and reports without running (how far N
can grow); an N whose peak exceeds the device's memory is not run.

    python -m benchmarks.train_throughput --n-envs 1024 4096
    python -m benchmarks.train_throughput --n-envs 16384 65536 --variant big:batch_size=8192
    python -m benchmarks.train_throughput --n-envs 65536 262144 --memory-only --no-env-only
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from benchmarks import common


def parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def parse_variant(spec: str) -> tuple[str, dict]:
    name, _, body = spec.partition(":")
    overrides = {}
    for item in filter(None, body.split(",")):
        k, _, v = item.partition("=")
        overrides[k.strip()] = parse_value(v.strip())
    return name, overrides


def memory(compiled) -> dict:
    """XLA's memory account of a compiled program (bytes): arguments, outputs, donated aliases,
    temporaries and the peak one call allocates."""
    try:
        ma = compiled.memory_analysis()
    except Exception:  # a backend without the analysis
        return {}
    if ma is None:
        return {}
    out = {"argument": int(ma.argument_size_in_bytes), "output": int(ma.output_size_in_bytes),
           "alias": int(ma.alias_size_in_bytes), "temp": int(ma.temp_size_in_bytes)}
    # What the runtime allocates for one call: the live arguments, the outputs not aliased to a
    # donated argument, and one arena of temporaries. (XLA's own ``peak_memory_in_bytes`` leaves
    # the temporaries out on the CPU; it is kept as ``xla_peak``.)
    out["peak"] = out["argument"] + out["output"] - out["alias"] + out["temp"]
    out["xla_peak"] = int(getattr(ma, "peak_memory_in_bytes", 0) or 0)
    return out


def device_memory_limit():
    import jax

    try:
        return int((jax.devices()[0].memory_stats() or {}).get("bytes_limit", 0)) or None
    except Exception:
        return None


def nbytes(tree) -> int:
    """Bytes of the arrays (or shape structs) of ``tree``."""
    import jax
    import numpy as np

    return sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree))


def kb(x) -> str:
    return "" if x is None else f"{x / 1000:,.1f}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_throughput", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--n-envs", type=int, nargs="+", default=[256, 1024, 4096])
    p.add_argument("--steps", type=int, default=100, help="update steps per timed chunk")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--variant", action="append", default=None,
                   help="name:FIELD=VALUE,... over reactive_defaults (default: the defaults only)")
    p.add_argument("--no-env-only", action="store_true", help="skip the random-action env-only rows")
    p.add_argument("--memory-only", action="store_true",
                   help="compile init and the chunk and report XLA's memory account; run nothing")
    p.add_argument("--devices", type=int, nargs="+", default=[1],
                   help="device counts to shard the robot batch over (jaxnav.run.sharding; 1 = unsharded)")
    p.add_argument("--cpu-devices", type=int, default=0,
                   help="split the CPU into this many fake XLA devices first (shows the sharded code path)")
    p.add_argument("--name", default="train_throughput")
    p.add_argument("--no-save", action="store_true")
    p.add_argument("--results-dir", default=None, help="where to write results (default benchmarks/results)")
    args = p.parse_args(argv)
    if args.cpu_devices:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.cpu_devices}")
        os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import jax
    import jax.numpy as jnp

    from jaxnav.learners.nnql import reactive_defaults
    from jaxnav.run.build import make_learner
    from jaxnav.run.trainer import Layout

    variants = [parse_variant(v) for v in (args.variant or ["default:"])]
    rows = []
    limit = device_memory_limit()

    def timed(fn, state):
        t0 = time.perf_counter()
        state, out = fn(state)
        jax.block_until_ready(state)
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            state, out = fn(state)
            jax.block_until_ready(state)
            times.append(time.perf_counter() - t0)
        return first, times, out

    def one_row(n, vname, over, n_dev):
        """Compile init and the chunk, read their memory, then (unless it cannot fit) time it."""
        row = {"n_envs": n, "variant": vname, "devices": n_dev, "overrides": over, "status": "ok"}
        cfg = reactive_defaults(n_envs=n, num_updates=10 ** 6, **over)
        algo = make_learner("nnql", cfg)
        layout = Layout(algo, n_dev)
        key = jax.random.PRNGKey(0)
        t0 = time.perf_counter()
        init_c = layout.init.lower(key).compile()
        row["init_compile_s"] = round(time.perf_counter() - t0, 2)
        abstract = layout.abstract
        row["state_bytes_per_robot"] = nbytes(abstract.env_state) / n
        row["runner_bytes"] = nbytes(abstract)
        if n_dev == 1:
            run = jax.jit(algo.run, static_argnums=1, donate_argnums=0)
        else:
            run = jax.jit(algo.run, static_argnums=1, donate_argnums=0, out_shardings=(layout.shardings, None))
        t0 = time.perf_counter()
        compiled = run.lower(layout.abstract, args.steps).compile()
        row["compile_s"] = round(time.perf_counter() - t0, 2)
        row["mem_init"], row["mem_run"] = memory(init_c), memory(compiled)
        peaks = [m["peak"] for m in (row["mem_init"], row["mem_run"]) if m]
        row["peak_bytes"] = max(peaks) if peaks else None
        row["peak_bytes_per_robot"] = row["peak_bytes"] / n if peaks else None
        per_dev = row["peak_bytes"] / n_dev if peaks else None  # the batch (and most of the peak) is split
        if args.memory_only:
            row["status"] = "memory only"
        elif limit and per_dev and per_dev > 0.95 * limit:
            row["status"] = f"skipped (memory: {per_dev / 2**30:.1f} GiB > {limit / 2**30:.1f} GiB)"
        if row["status"] != "ok":
            return row, None
        t0 = time.perf_counter()
        rs = jax.block_until_ready(init_c(key))
        row["init_s"] = round(time.perf_counter() - t0, 2)
        first, times, m = timed(lambda s: compiled(s), rs)
        best = min(times)
        row.update({"first_call_s": round(first, 3), "best_s": best, "median_s": statistics.median(times),
                    "ms_per_update": 1e3 * best / args.steps,
                    "steps_per_s": n * args.steps / best, "loss_last": float(m["loss"][-1])})
        return row, (algo, init_c)

    def fmt_mem(r):
        mi, mr = r.get("mem_init") or {}, r.get("mem_run") or {}
        return (f"peak/robot init {kb(mi['peak'] / r['n_envs']) if mi else '?'} KB, "
                f"run {kb(mr['peak'] / r['n_envs']) if mr else '?'} KB (env state {kb(r['state_bytes_per_robot'])} KB)")

    def report(rows, final: bool):
        """The table, and the result files after every row (a run cut short keeps its rows)."""
        table = ["| N | variant | devices | env steps/s | ms per update | compile (s) | peak KB/robot: init | run "
                 "| env state KB/robot |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            mi, mr = r.get("mem_init") or {}, r.get("mem_run") or {}
            pk_i = kb(mi["peak"] / r["n_envs"]) if mi else ""
            pk_r = kb(mr["peak"] / r["n_envs"]) if mr else ""
            speed = (f"{r['steps_per_s']:,.0f} | {r['ms_per_update']:.3f}" if r["status"] == "ok" else f"{r['status']} | ")
            table.append(f"| {r['n_envs']} | {r['variant']} {r['overrides'] or ''} | {r['devices']} | {speed} | "
                         f"{r.get('compile_s', '')} | {pk_i} | {pk_r} | {kb(r.get('state_bytes_per_robot'))} |")
        md = "\n".join(table)
        if final:
            print(md)
        if not args.no_save:
            meta = {"command": common.command("train_throughput", argv), "complete": final,
                    "machine": common.describe(), "device_memory_limit": limit,
                    "notes": "One update = one env step of all N robots + SGD on a replay batch (train.py defaults "
                             "unless overridden). 'env-only' = the same maps with random actions and no learning. "
                             f"Best of {args.repeats} timed chunks of {args.steps} updates, compile excluded. "
                             "Peak KB/robot: XLA's memory analysis of the compiled init (maps drawn) and chunk "
                             "(state donated): arguments + outputs - donated aliases + temporaries, / N (all "
                             "devices together)." + ("" if final else " Incomplete run: only these rows.")}
            paths = common.save_results(args.name, rows, meta, md, results_dir=args.results_dir)
            if final:
                print(paths)

    for n in args.n_envs:
        made = None
        for (vname, over), n_dev in [(v, d) for v in variants for d in args.devices]:
            try:
                row, got = one_row(n, vname, over, n_dev)
                made = made or got
            except Exception as e:  # out of memory and the like: record and go on
                status, msg = common.error_status(e)
                row = {"n_envs": n, "variant": vname, "devices": n_dev, "overrides": over, "status": status, "error": msg}
            rows.append(row)
            if row["status"] == "ok":
                print(f"N={n:>7} {vname:>12} x{n_dev} dev: {row['steps_per_s']:>14,.0f} env steps/s (with learning), "
                      f"{row['ms_per_update']:.3f} ms/update, compile {row['compile_s']:.1f} s, {fmt_mem(row)}", flush=True)
            elif "mem_init" in row:
                print(f"N={n:>7} {vname:>12} x{n_dev} dev: {row['status']}, {fmt_mem(row)}", flush=True)
            else:
                print(f"N={n:>7} {vname:>12} x{n_dev} dev: {row['status']}: {row.get('error', '')}", flush=True)
            report(rows, final=False)
        if not args.no_env_only and not args.memory_only and made is not None:
            algo, init_c = made
            env, params = algo.env, algo.env_params
            try:
                st = init_c(jax.random.PRNGKey(0)).env_state

                def env_scan(carry, steps=args.steps):
                    def body(c, k):
                        s, acc = c
                        ka, ks = jax.random.split(k)
                        a = jax.random.randint(ka, (n,), 0, 8)
                        o, s, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                            jax.random.split(ks, n), s, a, params)
                        return (s, acc + o.sum(-1) + r), None
                    (s, acc), _ = jax.lax.scan(body, carry, jax.random.split(jax.random.PRNGKey(1), steps))
                    return (s, acc), acc.sum()

                fn = jax.jit(env_scan, donate_argnums=0)
                t0 = time.perf_counter()
                compiled = fn.lower((st, jnp.zeros((n,)))).compile()
                compile_s = time.perf_counter() - t0
                mem = memory(compiled)
                first, times, _ = timed(lambda c: compiled(c), (st, jnp.zeros((n,))))
                best = min(times)
                rows.append({"n_envs": n, "variant": "env-only", "devices": 1, "overrides": {}, "status": "ok",
                             "compile_s": round(compile_s, 2), "mem_run": mem,
                             "peak_bytes_per_robot": mem["peak"] / n if mem else None,
                             "first_call_s": round(first, 3), "best_s": best, "median_s": statistics.median(times),
                             "ms_per_update": 1e3 * best / args.steps, "steps_per_s": n * args.steps / best,
                             "loss_last": None})
                print(f"N={n:>7} {'env-only':>12}: {rows[-1]['steps_per_s']:>14,.0f} env steps/s (random actions), "
                      f"{rows[-1]['ms_per_update']:.3f} ms/step", flush=True)
                del st, compiled
            except Exception as e:
                status, msg = common.error_status(e)
                rows.append({"n_envs": n, "variant": "env-only", "devices": 1, "overrides": {}, "status": status,
                             "error": msg})
                print(f"N={n:>7} {'env-only':>12}: {status}: {msg}", flush=True)
            report(rows, final=False)
        del made

    report(rows, final=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
