"""Map-family statistics behind the profiles' max_steps (docs/DESIGN.md "Map families"): per
profile, fallback rate, L8 mean / 99.9th percentile and generation time, as JSON lines.

``python -m benchmarks.family_stats --maps 1000 [--profiles rooms traps ...] [--no-l8]``
(a driver, so the generators import no registry: ARCHITECTURE.md's arrows run one way).

``--planner belief``: instead, the belief planner's episodes on ``--maps`` maps of each profile
(``evaluation.heldout_keys(1)``: not the generalization benchmark's seed-0 maps) with up to
``--cap x`` the profile's max_steps: success, collisions, timeouts and the steps of successful
episodes (mean, p99, p99.9, max); ``bound`` = 1.5 x p99.9 rounded up to 50, what issue 16 asks
max_steps to cover.
"""
from __future__ import annotations

import argparse
import json


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.family_stats", description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=1000)
    p.add_argument("--profiles", nargs="+", default=None, help="default: every rooms/traps/serpentine/clutter profile")
    p.add_argument("--no-l8", action="store_true", help="skip the shortest paths (generation time and fallback only)")
    p.add_argument("--planner", choices=("none", "belief"), default="none",
                   help="belief: the belief planner's path lengths instead of L8")
    p.add_argument("--cap", type=float, default=3.0, help="--planner belief: episodes of up to cap x max_steps")
    p.add_argument("--batch", type=int, default=1000, help="--planner belief: maps per jitted batch")
    p.add_argument("--quick", action="store_true", help="smoke test: 4 maps of traps (or of --profiles)")
    p.add_argument("--save", action="store_true", help="--planner belief: write benchmarks/results/<name>_<device>.md/.json")
    p.add_argument("--name", default="belief_path_stats")
    args = p.parse_args(argv)
    if args.planner == "belief":
        return belief_paths(args)
    from jaxnav.generators.families import measure
    from jaxnav.registry import PROFILES

    if args.quick:
        args.maps, args.profiles = 4, args.profiles or ["traps"]
    names = args.profiles or [k for k in PROFILES if k.split("-")[0] in ("rooms", "traps", "serpentine", "clutter")]
    rows = []
    for name in names:
        gen, params, _ = PROFILES[name]()
        stats = measure(gen, args.maps, with_l8=not args.no_l8)
        if not args.no_l8:
            stats["bound"] = round(stats["l8_p999"] * 1.5 * 1.1, 1)
        row = dict(profile=name, max_steps=params.max_steps, **stats)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print("| profile | max_steps | maps | fallback | L8 mean (m) | L8 p99.9 (m) | 1.65 x p99.9 |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['profile']} | {r['max_steps']} | {r['n']} | {r['fallback']:.3f} | {r.get('l8_mean', float('nan')):.1f} "
              f"| {r.get('l8_p999', float('nan')):.1f} | {r.get('bound', float('nan'))} |")
    return rows


def belief_paths(args):
    """The belief planner's path statistics per profile (see the module docstring)."""
    import math
    import time

    import jax
    import numpy as np

    import jaxnav
    from jaxnav import belief, evaluation
    from jaxnav.planners import belief_planner
    if args.quick:
        args.maps, args.profiles, args.cap = 4, args.profiles or ["traps"], 1.0
    from benchmarks.generalization import FAMILIES

    names = args.profiles or list(FAMILIES)  # every family the generalization benchmark evaluates
    rows = []
    for name in names:
        env, params = jaxnav.make(name)
        cap = int(math.ceil(args.cap * params.max_steps))
        p2 = params.replace(max_steps=cap)
        benv = belief.BeliefEnv(env, params=p2)
        pol = belief_planner.make_policy(benv, p2)

        def run(k):
            obs, st = jax.vmap(benv.reset, in_axes=(0, None))(k, p2)
            out, _ = evaluation.rollout(benv, p2, pol, obs, st, jax.random.fold_in(k[0], 1), cap)
            return out

        fn = jax.jit(run)
        keys = evaluation.heldout_keys(1, args.maps)
        t0 = time.time()
        outs = [jax.tree.map(np.asarray, fn(keys[i:i + args.batch])) for i in range(0, args.maps, args.batch)]
        out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
        steps = out["steps"][out["success"]].astype(np.float64)
        q = (lambda x: float(np.quantile(steps, x))) if steps.size else (lambda x: float("nan"))
        p999 = q(0.999)
        row = dict(profile=name, max_steps=int(params.max_steps), cap=cap, maps=args.maps,
                   success=float(out["success"].mean()), collision=float(out["collision"].mean()),
                   timeout=float(1.0 - out["success"].mean() - out["collision"].mean()),
                   steps_mean=float(steps.mean()) if steps.size else float("nan"), steps_p99=q(0.99),
                   steps_p999=p999, steps_max=q(1.0),
                   bound=int(50 * math.ceil(1.5 * p999 / 50)) if steps.size else None, wall_s=round(time.time() - t0, 1))
        rows.append(row)
        print(json.dumps(row), flush=True)
    lines = ["| profile | max_steps | cap | maps | success | collision | timeout | steps mean | p99 | p99.9 | max | 1.5 x p99.9 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['profile']} | {r['max_steps']} | {r['cap']} | {r['maps']} | {100 * r['success']:.1f}% | "
                     f"{100 * r['collision']:.1f}% | {100 * r['timeout']:.1f}% | {r['steps_mean']:.0f} | {r['steps_p99']:.0f} | "
                     f"{r['steps_p999']:.0f} | {r['steps_max']:.0f} | {r['bound']} |")
    table = "\n".join(lines)
    print(table)
    if args.save:
        from benchmarks import common
        meta = {"command": common.command("family_stats", None), "machine": common.describe(),
                "notes": ["The belief planner (benchmarks.family_stats --planner belief) on maps of "
                          "evaluation.heldout_keys(1); steps of successful episodes; bound = 1.5 x p99.9 rounded up to 50."]}
        print(common.save_results(args.name, rows, meta, table))
    return rows


if __name__ == "__main__":
    main()
