"""Where the env step's time goes (issue 22): a ladder of ever fuller steps, timed side by side.

Each rung is the same ``jit(scan(vmap(step)))`` rollout as ``benchmarks.env_throughput`` (the
state carried and donated, random actions, a checksum of the outputs so nothing is dead code), with
one more part of the real step switched on than the rung before:

1. ``keys``       the harness alone: per-env key splits, the random action, the state carried
2. ``motion``     + eq. 5.12's motion (``world.motion``; discs if the profile has them)
3. ``collision``  + the clearance d_RO and the swept-disc collision test, the state property
4. ``reward``     + the reward, termination and the state update (``_step_env`` without rays)
5. ``rays``       + the observation: 9 rays + the goal ray against the boxes (= ``_step_env``)
6. ``full``       + gymnax auto-reset: the select of the episode fields (= ``env.step``)

A part's share is its rung's time minus the rung before, over the full step's. Rungs 2-4 switch
parts off by handing the real ``_step_env`` stand-ins (a constant observation, a constant
clearance, no swept test), so every rung runs the project's own code.

Also reported: XLA's own cost analysis of one compiled full step (``bytes accessed``, ``flops``;
per env) and the bandwidth that traffic takes at the measured step time, as a fraction of the
card's peak. (Not 2 x the EnvState: the map, 62 KB of the 63 KB, rides in the carry untouched, and
the step reads only the boxes near the robot; the first version of this report used that bound,
which came out above 100% of the card's peak.)

    python -m benchmarks.step_profile --n-envs 4096 65536 262144     # a GPU; saves results
    python -m benchmarks.step_profile --quick                        # smoke test, no files
"""
from __future__ import annotations

import argparse
import contextlib
from unittest import mock

from benchmarks import common

RUNGS = ("keys", "motion", "collision", "reward", "rays", "full")
PEAK_BW = {"h100": 3.35e12, "h200": 4.8e12}  # bytes/s (SXM cards' HBM3 / HBM3e)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.step_profile",
                                description="The env step's time by part: a ladder of ever fuller steps.")
    p.add_argument("--profile", default="thesis-250")
    p.add_argument("--n-envs", type=int, nargs="+", default=[4096, 65536])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--map-pool", type=int, default=4096)
    common.add_output_args(p, "step_profile", "smoke test: small profile, N=64, 5 steps, no files unless --save")
    return p.parse_args(argv)


def rung_step(env, params, rung: str):
    """``(key, state, action) -> (obs, state, reward, done)`` of ``rung`` (module docstring)."""
    import jax
    import jax.numpy as jnp
    from jaxnav import world

    if rung == "full":
        def full(k, s, a):
            obs, s, r, term, trunc, _ = env.step(k, s, a, params)
            return obs, s, r, term | trunc
        return full
    n_obs = env.observation_space(params).shape[0]
    quiet = {}
    if rung in ("keys", "motion", "collision", "reward"):
        quiet["observation"] = lambda key, state, p: jnp.zeros((n_obs,), jnp.float32) + state.pos[0]
    p = params
    if rung in ("keys", "motion"):
        p = params.replace(swept_collision=False)

    def step(k, s, a):
        if rung == "keys":
            return jnp.zeros((n_obs,), jnp.float32) + k[0].astype(jnp.float32), s, jnp.float32(0), jnp.bool_(False)
        with mock.patch.multiple(env, **quiet) if quiet else contextlib.nullcontext():
            if rung == "motion":
                with mock.patch.object(world, "clearance", lambda pos, m, d, pp: pos[0] * 0 + 1.0):
                    obs, s2, r, term, trunc, _ = env._step_env(k, s, a, p)
            else:
                obs, s2, r, term, trunc, _ = env._step_env(k, s, a, p)
        return obs, s2, r, term | trunc

    return step


class _Rung:
    """A rung's step behind the env interface ``common.make_rollout`` drives (``step`` -> 6 values)."""

    def __init__(self, step):
        self._step = step

    def step(self, key, state, action, params):
        obs, s, r, done = self._step(key, state, action)
        return obs, s, r, done, False, {}


def make_rollout(step, params, n: int, steps: int):
    """``common.make_rollout`` (jitted, state donated) of one rung's step."""
    return common.make_rollout(_Rung(step), params, n, steps)


def notes_line(r: dict) -> str:
    """The reading of one N's full step: XLA's traffic and flops per env and the bandwidth they take."""
    return (f"- N = {r['n_envs']}: EnvState {r['state_bytes_per_env'] / 1024:.1f} KiB/env; XLA cost analysis of one "
            f"step: {r.get('xla_bytes_per_env_step', float('nan')) / 1024:.1f} KiB accessed, "
            f"{r.get('xla_flops_per_env_step', float('nan')):.0f} flops per env; at the measured step time that "
            f"traffic is {r['xla_traffic_bytes_per_s'] / 1e9:.0f} GB/s = {100 * r['xla_traffic_of_peak']:.1f}% of the "
            f"card's peak bandwidth")


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        args.profile, args.n_envs, args.steps, args.repeats, args.map_pool = "small", [64], 5, 1, 64
    import jax
    import jaxnav

    env, params = jaxnav.make(args.profile)
    pool = common.draw_pool(env, params, min(max(args.n_envs), args.map_pool), chunk=1024)
    kind = jax.devices()[0].device_kind.lower()
    peak = next((v for k, v in PEAK_BW.items() if k in kind), None)
    rows = []
    for n in args.n_envs:
        times = {}
        for rung in RUNGS:
            roll = make_rollout(rung_step(env, params, rung), params, n, args.steps)
            state = common.states_for(pool, n, env, params, recompute_obs=False)
            cost = {}
            if rung == "full":
                one = make_rollout(rung_step(env, params, rung), params, n, 1).lower(state, jax.random.PRNGKey(0))
                ca = one.compile().cost_analysis()
                ca = ca[0] if isinstance(ca, (list, tuple)) else ca
                cost = {"xla_bytes_per_env_step": float(ca.get("bytes accessed", float("nan"))) / n,
                        "xla_flops_per_env_step": float(ca.get("flops", float("nan"))) / n}
            first, ts, _ = common.time_calls(roll, state, jax.random.PRNGKey(1), args.repeats)
            times[rung] = min(ts) / args.steps  # s per step of all n envs
            state_bytes = common.tree_bytes(state) / n
            print(f"N={n:8d} {rung:10s} {1e6 * times[rung]:9.1f} us/step  {n / times[rung]:15,.0f} env steps/s"
                  f"  (first call {first:.2f} s)", flush=True)
        full = times["full"]
        prev = 0.0
        for rung in RUNGS:
            rows.append({"profile": args.profile, "n_envs": n, "rung": rung, "us_per_step": 1e6 * times[rung],
                         "env_steps_per_s": n / times[rung], "part_us": 1e6 * (times[rung] - prev),
                         "part_share": (times[rung] - prev) / full})
            prev = times[rung]
        bw = cost.get("xla_bytes_per_env_step", float("nan")) * n / full  # bytes/s of XLA's account
        rows[-1].update({"state_bytes_per_env": state_bytes, "xla_traffic_bytes_per_s": bw,
                         "xla_traffic_of_peak": bw / peak if peak else float("nan"), **cost})
    lines = ["| N | rung (adds) | µs / step (all N) | env steps/s | part µs | share of full |",
             "|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['n_envs']} | {r['rung']} | {r['us_per_step']:.1f} | {common.fmt_rate(r['env_steps_per_s'])} | "
                     f"{r['part_us']:.1f} | {100 * r['part_share']:.0f}% |")
    extra = []
    for r in rows:
        if r["rung"] == "full":
            extra.append(notes_line(r))
    table = "\n".join(lines)
    print(table)
    print("\n".join(extra))
    if common.wants_files(args):
        meta = {"command": common.command("step_profile", argv), "machine": common.describe(),
                "notes": ["Rungs as in the module docstring: each adds one part of the step; 'part µs' = this rung's "
                          "time minus the previous rung's (negative = within noise). Best of the repeats.", *extra]}
        common.print_table(table, common.save_results(args.name, rows, meta, table, results_dir=args.results_dir))
    return rows


if __name__ == "__main__":
    main()
