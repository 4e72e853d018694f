"""How well MaxEnt IRL recovers the expert (issue 18's target: the policy optimal for the learned
reward agrees with the expert's action on >= 95% of visited states of held-out maps).

For each setting (maps demonstrated x gradient steps, with and without the reward's move feature
``move_length``; ``--move-feature`` keeps one), ``train.py --algo maxent_irl``'s learner is trained
from the same key; then on its own maps and on ``--heldout`` other maps of the profile (drawn from
another key, expert paths from every free cell) it reports two agreements (``MaxEntIRL.agreement``):

- **expert ties**: the learned reward's optimal move is one of the expert's optimal moves (the
  shortest-path expert is indifferent among them; octile paths tie often);
- **exact move**: the expert's own tie-broken move is among the learned reward's best.

    python -m benchmarks.irl_agreement                 # the table in benchmarks/results/
    python -m benchmarks.irl_agreement --quick         # smoke test, no files
    python -m benchmarks.irl_agreement --quick --move-feature yes   # the same, one row (with the move feature)
"""
from __future__ import annotations

import argparse
import time

from benchmarks import common

SETTINGS = ((8, 100), (32, 300), (8, 1000))  # (maps demonstrated, gradient steps)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.irl_agreement", description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="small")
    p.add_argument("--heldout", type=int, default=32, help="held-out maps the agreement is also measured on")
    p.add_argument("--settings", nargs="+", default=None, metavar="MAPSxSTEPS",
                   help="e.g. 8x100 32x300 (default: " + " ".join(f"{a}x{b}" for a, b in SETTINGS) + ")")
    p.add_argument("--move-feature", choices=("both", "yes", "no"), default="both",
                   help="train with the move feature, without it, or both (one row each)")
    common.add_output_args(p, "irl_agreement", "two maps, 5 steps, one setting")
    a = p.parse_args(argv)
    a.settings = [tuple(int(x) for x in s.split("x")) for s in a.settings] if a.settings else list(SETTINGS)
    if a.quick:
        a.settings, a.heldout = [(2, 5)], 2
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    from jaxnav.learners.common import run_chunks
    from jaxnav.run.build import make_learner

    rows = []
    for n_maps, steps in args.settings:
        for move in {"both": (True, False), "yes": (True,), "no": (False,)}[args.move_feature]:
            algo = make_learner("maxent_irl", dict(env=args.env, n_envs=n_maps, num_updates=steps, move_feature=move))
            # Jitted, not op by op: an eager call compiles each of its operations (hundreds) on its own.
            agreements = jax.jit(lambda w, m, algo=algo: (algo.agreement(w, m), algo.agreement(w, m, "exact")))
            t0 = time.time()
            rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
            rs, _ = jax.jit(lambda r, algo=algo, steps=steps: run_chunks(algo, r, steps))(rs)
            w = jax.block_until_ready(rs.params)
            wall = time.time() - t0
            other = jax.jit(algo.mdps)(jax.random.PRNGKey(123))
            (train_ties, train_exact), (heldout_ties, heldout_exact) = agreements(w, rs.mdps), agreements(w, other)
            row = {"env": args.env, "maps": n_maps, "steps": steps, "move_feature": move,
                   "train_ties": float(train_ties), "train_exact": float(train_exact),
                   "heldout_ties": float(heldout_ties), "heldout_exact": float(heldout_exact),
                   "w": [round(float(x), 3) for x in w], "train_wall_s": round(wall, 1)}
            rows.append(row)
            print(f"{n_maps:3d} maps x {steps:5d} steps  move feature {str(move):5s}  agreement (expert ties / exact): "
                  f"train {row['train_ties']:.3f} / {row['train_exact']:.3f}  held-out {row['heldout_ties']:.3f} / "
                  f"{row['heldout_exact']:.3f}  ({wall:.1f} s)", flush=True)
    lines = ["| maps demonstrated | gradient steps | move feature | agreement, own maps: expert ties / exact move | "
             f"agreement, {args.heldout} held-out maps: expert ties / exact move | learned w | train s (compile incl.) |",
             "|---:|---:|---|---|---|---|---:|"]
    for r in rows:
        lines.append(f"| {r['maps']} | {r['steps']} | {'yes' if r['move_feature'] else 'no'} | "
                     f"{100 * r['train_ties']:.1f}% / {100 * r['train_exact']:.1f}% | "
                     f"{100 * r['heldout_ties']:.1f}% / {100 * r['heldout_exact']:.1f}% | {r['w']} | {r['train_wall_s']} |")
    table = "\n".join(lines)
    paths = None
    if common.wants_files(args):
        meta = {"command": common.command("irl_agreement", argv), "machine": common.describe(),
                "notes": [f"Profile {args.env}; expert: the grid MDP's shortest paths from every free cell; w = (step, "
                          "near_wall, in_range, progress, goal[, move_length]). 'expert ties': the learned reward's "
                          "optimal move is one of the expert's optimal moves; 'exact move': the expert's own "
                          "tie-broken move is among the learned reward's best. Target (issue 18): >= 95% on held-out maps."]}
        paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
    common.print_table(table, paths)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
