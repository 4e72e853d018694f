"""The exact optimum L* on held-out maps of each family: its time per 1,000 maps (first call, with
compile, and cached), L*/L8, the lower/upper model gap, and how many successful paths of the
value-iteration oracle and the IR wall follower are shorter than L* (issue 11: none may be).

``python -m benchmarks.optimal_check --maps 200 --profiles thesis-250 maze halls rooms clutter``
"""
from __future__ import annotations

import argparse
import tempfile
import time

from benchmarks import common


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.optimal_check", description=__doc__.split("\n\n")[0])
    p.add_argument("--profiles", nargs="+", default=["thesis-250", "halls", "maze", "rooms", "traps", "clutter"])
    p.add_argument("--maps", type=int, default=200, help="held-out maps per profile")
    p.add_argument("--seed", type=int, default=0)
    common.add_output_args(p, "optimal_check", "smoke test: 4 maps of small, no result files unless --save")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        args.profiles, args.maps = ["small"], 4
    import jax
    import numpy as np

    import jaxnav
    from jaxnav import evaluation, optimal
    from jaxnav.planners import reactive
    from jaxnav.planners.vi_planner import VIPlanner

    rows = []
    for prof in args.profiles:
        env, params = jaxnav.make(prof)
        keys = evaluation.heldout_keys(args.seed, args.maps)
        obs, st = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
        with tempfile.TemporaryDirectory() as d:  # a cold cache: the first call computes
            t0 = time.perf_counter()
            lo = optimal.cached_lengths(st.map, params, "lower", cache_dir=d)
            t_first = time.perf_counter() - t0
            t0 = time.perf_counter()
            optimal.cached_lengths(st.map, params, "lower", cache_dir=d)
            t_cached = time.perf_counter() - t0
        up = optimal.lengths(st.map, params, "upper")
        l8 = np.asarray(jax.jit(jax.vmap(lambda m: evaluation.l8_length(m, params.resolution, params.robot_radius)))(st.map))
        planner = VIPlanner(env, params)
        row = {"profile": prof, "maps": args.maps, "lstar_s_per_1000_first": t_first * 1000 / args.maps,
               "lstar_s_per_1000_cached": t_cached * 1000 / args.maps,
               "lstar_over_l8": float(np.mean(lo / l8)), "upper_minus_lower_m": float(np.mean(up - lo))}
        for name, policy in (("value_iteration", lambda s: planner.policy(planner.plan(s.map))),
                             ("thermal", lambda s: reactive.make_policy(params))):
            out, _ = jax.jit(lambda o, s: evaluation.rollout(env, params, policy(s), o, s, jax.random.PRNGKey(1),
                                                             params.max_steps))(obs, st)
            res = evaluation.summarize(jax.tree.map(np.asarray, out), lo)
            row[f"{name}_success"] = res["success"]["rate"]
            row[f"{name}_spl"] = res["spl"]["mean"]
            row[f"{name}_shorter_than_lstar"] = res["shorter_than_optimum"]
        rows.append(row)
        print(row, flush=True)
    head = ("| profile | maps | L* s/1000 maps (first, compile incl.) | cached | L*/L8 | upper − lower (m) | VI success | VI SPL "
            "| VI paths < L* | thermal success | thermal SPL | thermal paths < L* |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        lines.append(f"| {r['profile']} | {r['maps']} | {r['lstar_s_per_1000_first']:.1f} | {r['lstar_s_per_1000_cached']:.2f} "
                     f"| {r['lstar_over_l8']:.3f} | {r['upper_minus_lower_m']:.3f} | {100 * r['value_iteration_success']:.1f}% "
                     f"| {r['value_iteration_spl']:.3f} | {r['value_iteration_shorter_than_lstar']} "
                     f"| {100 * r['thermal_success']:.1f}% | {r['thermal_spl']:.3f} | {r['thermal_shorter_than_lstar']} |")
    table = "\n".join(lines)
    print(table)
    if common.wants_files(args):
        meta = {"command": common.command("optimal_check", argv), "machine": common.describe(),
                "loadavg_at_end": common.loadavg(),
                "notes": ["L* timings on the CPU device (where `jaxnav.optimal` always runs); the machine was shared "
                          "(load average above), so they are upper bounds. 'paths < L*': successful episodes whose "
                          "driven length is more than 1 mm below L* (must be 0)."]}
        print(common.save_results(args.name, rows, meta, table, results_dir=args.results_dir))
    return rows


if __name__ == "__main__":
    main()
