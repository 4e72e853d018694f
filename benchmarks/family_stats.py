"""Map-family statistics behind the profiles' max_steps (docs/DESIGN.md "Map families"): per
profile, fallback rate, L8 mean / 99.9th percentile and generation time, as JSON lines.

``python -m benchmarks.family_stats --maps 1000 [--profiles rooms traps ...] [--no-l8]``
(a driver, so the generators import no registry: ARCHITECTURE.md's arrows run one way).
"""
from __future__ import annotations

import argparse
import json


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.family_stats", description=__doc__.split("\n\n")[0])
    p.add_argument("--maps", type=int, default=1000)
    p.add_argument("--profiles", nargs="+", default=None, help="default: every rooms/traps/serpentine/clutter profile")
    p.add_argument("--no-l8", action="store_true", help="skip the shortest paths (generation time and fallback only)")
    p.add_argument("--quick", action="store_true", help="smoke test: 4 maps of traps")
    args = p.parse_args(argv)
    from jaxnav.generators.families import measure
    from jaxnav.registry import PROFILES

    if args.quick:
        args.maps, args.profiles = 4, ["traps"]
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


if __name__ == "__main__":
    main()
