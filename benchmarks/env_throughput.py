"""Raw env throughput: steps/s of ``jax.jit(lax.scan(jax.vmap(env.step)))`` with random actions.

For each number of envs N, one timed call runs ``--steps`` steps of N envs inside one jitted
``lax.scan`` (``common.make_rollout``). Each scan step splits its key into N per-env keys
(``jax.random.split(k, N)``, as a real rollout does); every env splits its key into an action
key (uniform random action of the 8) and the ``env.step`` key. The observations and rewards are
folded into a per-env checksum carried by the scan, so XLA cannot drop the ray casts as dead code
(a real rollout feeds the observation to a policy). The env state is donated, so only one copy
of it lives on the device.

Reported per (profile, raycast, N): best and median steps/s over ``--repeats`` timed calls;
the first call of the jitted function (compile + run) and, apart, ``lower`` and ``compile`` of
the AOT path; and the bytes of one env's ``EnvState`` (sum of leaf ``nbytes`` / N; target
< 256 KB for thesis-250).

Maps: a pool of ``min(max N, --map-pool)`` distinct maps is drawn once with ``env.reset``
(in chunks of ``--reset-chunk``); each N uses the first N of them, and N beyond the pool reuses
them (real copies in memory: the step is branch-free, so its cost does not depend on which map
an env holds). The two ray casters share the maps; each gets its own cached reset observation.

Targets (the issue): thesis-250 at N=4096 >= 1e6 steps/s on the project's 2-core CPU;
>= 2e8 steps/s at the best N on one H100.

    python -m benchmarks.env_throughput                  # full grid, saves results
    python -m benchmarks.env_throughput --quick          # smoke test, no files
"""
from __future__ import annotations

import argparse
import os
import time

from benchmarks import common

CPU_TARGET = 1_000_000  # steps/s, thesis-250 at N=4096, 2-core CPU
CPU_TARGET_N = 4096
GPU_TARGET = 200_000_000  # steps/s, best N, one H100
GPU_EXTRA_N = (65536, 131072, 262144)


WRAPS = ("none", "belief", "plan", "guided")


def wrapped(env, params, wrap: str):
    """``env`` as is or inside the belief wrappers (``--wrap``)."""
    from jaxnav import belief, guided

    if wrap == "none":
        return env
    if wrap == "belief":
        return belief.BeliefEnv(env, plan=None, params=params)
    if wrap == "plan":
        return belief.BeliefEnv(env, params=params)
    return guided.GuidedEnv(env, params=params)


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.env_throughput",
        description="Raw env steps/s of jit(scan(vmap(env.step))) with random per-env actions.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--profile", default="thesis-250", help="env profile (jaxnav.PROFILES) or scene:PATH")
    p.add_argument("--raycast", choices=("boxes", "grid", "both"), default="both", help="ray caster(s) to time")
    p.add_argument("--n-envs", type=int, nargs="+", default=None,
                   help="numbers of parallel envs (default 1 64 1024 4096 16384; on a GPU also "
                        f"{' '.join(map(str, GPU_EXTRA_N))} where memory allows)")
    p.add_argument("--collision", choices=("swept", "endpoint", "both"), default="swept",
                   help="collision test of the step (EnvParams.swept_collision): the swept disc, the end point, or both side by side")
    p.add_argument("--wrap", nargs="+", choices=WRAPS, default=["none"],
                   help="time the env as is ('none') and/or wrapped: 'belief' (occupancy belief, jaxnav.belief), "
                        "'plan' (+ route belief and waypoint), 'guided' (+ the guided observation, reward and shield)")
    p.add_argument("--steps", type=int, default=200, help="scan length (env steps per env) of one timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per point (best and median reported)")
    p.add_argument("--map-pool", type=int, default=16384, help="distinct maps drawn; larger N reuse them")
    p.add_argument("--reset-chunk", type=int, default=4096, help="envs per jitted reset call when drawing maps")
    p.add_argument("--mem-fraction", type=float, default=0.9,
                   help="skip N whose estimated footprint (2 x state) exceeds this fraction of device memory")
    common.add_output_args(p, "env_throughput", "smoke test: N 1 64 1024, 20 steps, 1 repeat, no result files (unless --save)")
    p.add_argument("--cpu-devices", type=int, default=1,
                   help="split the CPU into this many XLA devices and shard the env batch over them "
                        "(XLA runs one program per device on its own thread: the way to use every core)")
    args = p.parse_args(argv)
    if args.quick:
        if args.n_envs is None:
            args.n_envs = [1, 64, 1024]
        args.steps, args.repeats = min(args.steps, 20), 1
    args.explicit_n = args.n_envs is not None
    return args


def device_memory_limit():
    import jax

    try:
        return int((jax.devices()[0].memory_stats() or {}).get("bytes_limit", 0)) or None
    except Exception:
        return None


def measure(env, params, pool, n: int, steps: int, repeats: int, recompute_obs: bool) -> dict:
    import jax

    state = common.states_for(pool, n, env, params, recompute_obs)
    sharding = common.batch_sharding(n)
    if sharding is not None:
        state = jax.device_put(state, sharding)
    state_bytes = common.tree_bytes(state)
    roll = common.make_rollout(env, params, n, steps)
    key = jax.random.PRNGKey(1)

    # AOT path on a fresh (uncached) copy of the same rollout: lowering and XLA compile apart.
    t_a = time.perf_counter()
    lowered = common.make_rollout(env, params, n, steps).lower(state, key)
    t_b = time.perf_counter()
    lowered.compile()
    t_c = time.perf_counter()
    del lowered

    first, times, total_done = common.time_calls(roll, state, key, repeats)
    return {**common.rate_row(n, steps, repeats, times, first, t_b - t_a, t_c - t_b),
            "state_bytes_per_env": state_bytes / n, "episodes_ended": total_done}


def markdown_table(rows: list[dict]) -> str:
    head = ("| profile | wrap | raycast | collision | devices | N | steps/s (best) | steps/s (median) | first call s (compile+run) "
            "| lower s | compile s | state KB/env |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        w = r.get("wrap", "none")
        if r["status"] != "ok":
            lines.append(f"| {r['profile']} | {w} | {r['raycast']} | {r.get('collision', 'swept')} | {r.get('devices', 1)} | {r['n_envs']} | {r['status']} | | | | | "
                         f"{r.get('state_bytes_per_env', 0) / 1000:.1f} |")
            continue
        lines.append(
            f"| {r['profile']} | {w} | {r['raycast']} | {r.get('collision', 'swept')} | {r.get('devices', 1)} | {r['n_envs']} "
            f"| {common.fmt_rate(r['steps_per_s_best'])} | {common.fmt_rate(r['steps_per_s_median'])} "
            f"| {r['first_call_s']:.2f} | {r['lower_s']:.2f} "
            f"| {r['compile_s']:.2f} | {r['state_bytes_per_env'] / 1000:.1f} |")
    return "\n".join(lines)


def target_lines(rows: list[dict], profile: str, backend: str, device_kind: str, cpu_count: int | None) -> list[str]:
    ok = [r for r in rows if r["status"] == "ok" and r.get("wrap", "none") == "none"]
    out = []
    if profile != "thesis-250":
        return [f"targets: defined for thesis-250 only (this run: {profile})"]
    kb = max((r["state_bytes_per_env"] for r in rows if r.get("wrap", "none") == "none"), default=0) / 1000
    out.append(f"memory target (EnvState < 256 KB per env): {kb:.1f} KB -> {'MET' if kb < 256 else 'NOT MET'}")
    if backend == "cpu":
        note = "" if cpu_count == 2 else f" (target set for the 2-core CPU; this machine has {cpu_count} cores)"
        for rc in sorted({r["raycast"] for r in ok}):
            at = [r for r in ok if r["raycast"] == rc and r["n_envs"] == CPU_TARGET_N]
            if not at:
                out.append(f"CPU target ({rc}): N={CPU_TARGET_N} not measured")
                continue
            v = at[0]["steps_per_s_best"]
            out.append(f"CPU target ({rc}, N={CPU_TARGET_N}, >= {common.fmt_rate(CPU_TARGET)} steps/s): "
                       f"{common.fmt_rate(v)} -> {'MET' if v >= CPU_TARGET else 'NOT MET'}{note}")
    else:
        note = "" if "H100" in device_kind else f" (target set for one H100; this device is {device_kind})"
        for rc in sorted({r["raycast"] for r in ok}):
            rr = [r for r in ok if r["raycast"] == rc]
            b = max(rr, key=lambda r: r["steps_per_s_best"])
            v = b["steps_per_s_best"]
            out.append(f"GPU target ({rc}, best N={b['n_envs']}, >= {common.fmt_rate(GPU_TARGET)} steps/s): "
                       f"{common.fmt_rate(v)} -> {'MET' if v >= GPU_TARGET else 'NOT MET'} "
                       f"({v / GPU_TARGET:.1%} of target){note}")
    return out


def main(argv=None):
    args = parse_args(argv)
    if args.cpu_devices > 1:  # must be set before JAX creates its CPU backend
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.cpu_devices}").strip()
    import jax

    import jaxnav

    backend = jax.default_backend()
    dev_kind = getattr(jax.devices()[0], "device_kind", "cpu")
    n_list = list(args.n_envs) if args.n_envs else [1, 64, 1024, 4096, 16384]
    if backend != "cpu" and not args.explicit_n:
        n_list += list(GPU_EXTRA_N)
    n_list = sorted(set(n_list))
    raycasts = ["boxes", "grid"] if args.raycast == "both" else [args.raycast]
    print(f"backend={backend} device={dev_kind} x{len(jax.devices())}  profile={args.profile} "
          f"raycast={raycasts} N={n_list} steps={args.steps} repeats={args.repeats}", flush=True)

    env0, params = jaxnav.make(args.profile, raycast=raycasts[0])
    pool_n = min(max(n_list), args.map_pool)
    t0 = time.perf_counter()
    pool = common.draw_pool(env0, params, pool_n, args.reset_chunk)
    reset_s = time.perf_counter() - t0
    per_env = common.tree_bytes(pool) / pool_n
    print(f"drew {pool_n} maps in {reset_s:.1f} s (reset, incl. compile); EnvState {per_env / 1000:.1f} KB/env",
          flush=True)
    mem_limit = device_memory_limit()

    save = common.wants_files(args)
    load_start = common.loadavg()
    command = common.command("env_throughput", argv)

    def report(rows, final: bool):
        """Table + target lines; written after every point, so a run cut short keeps its rows."""
        table = markdown_table(rows)
        machine = common.describe()
        targets = target_lines(rows, args.profile, backend, dev_kind,
                               machine.get("cpu_affinity") or machine.get("cpu_count"))
        paths = None
        if save:
            meta = {
                "command": command,
                "complete": final,
                "args": dict(vars(args)),
                "machine": machine,
                "loadavg_at_start": load_start,
                "map_pool": pool_n,
                "reset_pool_s": reset_s,
                "targets": targets,
                "notes": [
                    "steps/s = N x steps per call / wall time of one call (best and median of the repeats). "
                    "'first call' = compile + run of the jitted rollout; 'lower'/'compile' = `jit(...).lower(...)` "
                    "and `.compile()` of a fresh copy of the same rollout, timed apart (before the first call). "
                    f"Maps: {pool_n} distinct maps (drawn in {reset_s:.1f} s); larger N reuse them. "
                    f"EnvState bytes = sum of leaf nbytes / N. Load average at start: {load_start}.",
                    "" if final else "**Incomplete run** (cut short): only the rows above were measured.",
                    *[f"- {t}" for t in targets],
                ],
            }
            paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
        return table, targets, paths

    rows = []
    collisions = ["swept", "endpoint"] if args.collision == "both" else [args.collision]
    pools = {"none": pool}
    for wrap, rc, col in [(w, rc, col) for w in args.wrap for rc in raycasts for col in collisions]:
        env = env0 if rc == raycasts[0] else jaxnav.make(args.profile, raycast=rc)[0]
        env = wrapped(env, params, wrap)
        if wrap not in pools:  # the wrapped states of the same maps' keys (the belief rides in the state)
            pools[wrap] = common.draw_pool(env, params, pool_n, args.reset_chunk)
        pool = pools[wrap]
        per_env = common.tree_bytes(pool) / pool_n
        params_c = params.replace(swept_collision=col == "swept")
        for n in n_list:
            devices = len(jax.devices()) if common.batch_sharding(n) else 1
            base = {"profile": args.profile, "wrap": wrap, "raycast": rc, "collision": col, "devices": devices}
            need = 2 * per_env * n
            if mem_limit and need > args.mem_fraction * mem_limit:
                row = {**base, "status": "skipped (memory)", "n_envs": n, "state_bytes_per_env": per_env}
                print(f"  {rc:5s} N={n:>8d}  skipped: ~{need / 2**30:.1f} GiB needed, limit {mem_limit / 2**30:.1f} GiB",
                      flush=True)
            else:
                try:
                    row = {**base, **measure(env, params_c, pool, n, args.steps, args.repeats,
                                             rc != raycasts[0] and wrap == "none")}
                    print(f"  {wrap:6s} {rc:5s} N={n:>8d}  {common.fmt_rate(row['steps_per_s_best']):>15s} steps/s best "
                          f"({common.fmt_rate(row['steps_per_s_median'])} median)  "
                          f"first call {row['first_call_s']:.2f} s  lower {row['lower_s']:.2f} s  "
                          f"compile {row['compile_s']:.2f} s", flush=True)
                except Exception as e:  # out of memory and the like: record and go on
                    status, msg = common.error_status(e)
                    row = {**base, "status": status, "n_envs": n, "state_bytes_per_env": per_env, "error": msg}
                    print(f"  {rc:5s} N={n:>8d}  {status}: {msg}", flush=True)
            rows.append(row)
            report(rows, final=False)

    table, targets, paths = report(rows, final=True)
    print()
    print(table)
    print()
    for line in targets:
        print(line)
    if paths:
        print("\nwrote " + ", ".join(paths))
    return rows


if __name__ == "__main__":
    main()
