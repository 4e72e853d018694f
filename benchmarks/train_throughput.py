"""NNQL training throughput: env steps/s *including learning*, compile apart (issue 3 target:
>= 2e7 on one H100).

For each N (robots = maps) and variant, the learner's jitted chunk ``NNQL.run(state, --steps)``
is compiled once (time reported apart), then timed ``--repeats`` times (state donated, so one
copy lives on the device). One update step = one env step of every robot + ``updates_per_step``
SGD steps; env steps/s = N x steps / wall. Next to it, the same N and maps stepped with random
actions and no learning (``env-only``), so the table shows what learning costs on top of the
world. Variants are ``name:FIELD=VALUE,FIELD=VALUE`` overrides of ``train_py_defaults()``.

    python -m benchmarks.train_throughput --n-envs 1024 4096
    python -m benchmarks.train_throughput --n-envs 16384 65536 --variant big:batch_size=8192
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_throughput", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--n-envs", type=int, nargs="+", default=[256, 1024, 4096])
    p.add_argument("--steps", type=int, default=100, help="update steps per timed chunk")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--variant", action="append", default=None,
                   help="name:FIELD=VALUE,... over train_py_defaults (default: the defaults only)")
    p.add_argument("--no-env-only", action="store_true", help="skip the random-action env-only rows")
    p.add_argument("--devices", type=int, nargs="+", default=[1],
                   help="device counts to shard the robot batch over (jaxnav.run.sharding; 1 = unsharded)")
    p.add_argument("--cpu-devices", type=int, default=0,
                   help="split the CPU into this many fake XLA devices first (shows the sharded code path)")
    p.add_argument("--name", default="train_throughput")
    p.add_argument("--no-save", action="store_true")
    args = p.parse_args(argv)
    if args.cpu_devices:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.cpu_devices}")
        os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import jax
    import jax.numpy as jnp

    from jaxnav.learners.nnql import train_py_defaults
    from jaxnav.run.build import make_learner
    from jaxnav.run.trainer import Layout

    variants = [parse_variant(v) for v in (args.variant or ["default:"])]
    rows = []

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

    for n in args.n_envs:
        for (vname, over), n_dev in [(v, d) for v in variants for d in args.devices]:
            cfg = train_py_defaults(n_envs=n, num_updates=10 ** 6, **over)
            algo = make_learner("nnql", cfg)
            layout = Layout(algo, n_dev)
            rs = layout.init(jax.random.PRNGKey(0))
            if n_dev == 1:
                run = jax.jit(algo.run, static_argnums=1, donate_argnums=0)
            else:
                run = jax.jit(algo.run, static_argnums=1, donate_argnums=0, out_shardings=(layout.shardings, None))
            t0 = time.perf_counter()
            compiled = run.lower(rs, args.steps).compile()
            compile_s = time.perf_counter() - t0
            first, times, m = timed(lambda s: compiled(s), rs)
            best = min(times)
            rows.append({"n_envs": n, "variant": vname, "devices": n_dev, "overrides": over,
                         "compile_s": round(compile_s, 2),
                         "first_call_s": round(first, 3), "best_s": best, "median_s": statistics.median(times),
                         "ms_per_update": 1e3 * best / args.steps,
                         "steps_per_s": n * args.steps / best, "loss_last": float(m["loss"][-1])})
            print(f"N={n:>7} {vname:>12} x{n_dev} dev: {rows[-1]['steps_per_s']:>14,.0f} env steps/s (with learning), "
                  f"{rows[-1]['ms_per_update']:.3f} ms/update, compile {compile_s:.1f} s", flush=True)
            del rs, compiled
        if not args.no_env_only:
            env, params = algo.env, algo.env_params
            rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
            st = rs.env_state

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
            first, times, _ = timed(lambda c: compiled(c), (st, jnp.zeros((n,))))
            best = min(times)
            rows.append({"n_envs": n, "variant": "env-only", "devices": 1, "overrides": {},
                         "compile_s": round(compile_s, 2),
                         "first_call_s": round(first, 3), "best_s": best, "median_s": statistics.median(times),
                         "ms_per_update": 1e3 * best / args.steps, "steps_per_s": n * args.steps / best,
                         "loss_last": None})
            print(f"N={n:>7} {'env-only':>12}: {rows[-1]['steps_per_s']:>14,.0f} env steps/s (random actions), "
                  f"{rows[-1]['ms_per_update']:.3f} ms/step", flush=True)
            del rs, st, compiled

    table = ["| N | variant | devices | env steps/s | ms per update | compile (s) |", "|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        table.append(f"| {r['n_envs']} | {r['variant']} {r['overrides'] or ''} | {r['devices']} | {r['steps_per_s']:,.0f} | "
                     f"{r['ms_per_update']:.3f} | {r['compile_s']} |")
    md = "\n".join(table)
    print(md)
    if not args.no_save:
        meta = {"command": common.command("train_throughput", argv),
                "notes": "One update = one env step of all N robots + SGD on a replay batch (train.py defaults "
                         "unless overridden). 'env-only' = the same maps with random actions and no learning. "
                         f"Best of {args.repeats} timed chunks of {args.steps} updates, compile excluded."}
        print(common.save_results(args.name, rows, meta, md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
