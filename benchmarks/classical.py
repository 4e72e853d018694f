"""Classical learners against NNQL on the same held-out maps (issue: the classical family).

Trains each learner with its ``python train.py --algo NAME`` defaults (``jaxnav.run.build.ALGOS``;
``--scale`` multiplies every budget) through the shared trainer — the same jitted chunks,
map refreshes and Orbax checkpoints as ``train.py`` — then evaluates the greedy policy (with the
safe-state rule) on the same seeded held-out maps (``evaluation.heldout_keys``, 1000 by
default) with ``evaluation.evaluate_policy``, the function ``eval.py`` uses. One markdown table:
success / collision / timeout with 95% Wilson intervals, SPL (against the exact optimum L*, ``evaluation.optimal_lengths``),
path length of the successful episodes, train wall time (compile and checkpoints included) and
env steps.

    python -m benchmarks.classical                       # all five (mc: first-visit Monte Carlo), train.py defaults
    python -m benchmarks.classical --scale 0.1 --n-maps 100 --no-save   # smoke test
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time

import jax
import numpy as np

from benchmarks import common
from jaxnav import evaluation
from jaxnav.run import trainer
from jaxnav.run.build import ALGOS

DEFAULT_ALGOS = ("qlearning", "sarsa", "mc", "linear_sarsa", "nnql")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.classical", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", nargs="+", default=list(DEFAULT_ALGOS), choices=sorted(ALGOS))
    p.add_argument("--env", default=None, help="env profile for every learner (default: each one's train.py default)")
    p.add_argument("--scale", type=float, default=1.0, help="multiplies num_updates and maps_refresh_every")
    p.add_argument("--n-maps", type=int, default=1000, help="held-out maps")
    p.add_argument("--heldout-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--batch", type=int, default=1000, help="held-out maps per jitted evaluation call")
    p.add_argument("--chunk", type=int, default=250, help="update steps per jitted chunk (train.py's default)")
    p.add_argument("--name", default="classical", help="result file prefix")
    p.add_argument("--no-save", action="store_true")
    return p.parse_args(argv)


def config_for(name: str, scale: float, env: str | None):
    _, _, defaults = ALGOS[name]
    cfg = defaults()
    over = {"num_updates": max(1, round(cfg.num_updates * scale))}
    if cfg.maps_refresh_every:
        over["maps_refresh_every"] = max(1, round(cfg.maps_refresh_every * scale))
    if env is not None:
        over["env"] = env
    return dataclasses.replace(cfg, **over)


def n_params(params) -> int:
    return int(sum(np.size(x) for x in jax.tree.leaves(params)))


def bench_one(name: str, args) -> dict:
    cfg = config_for(name, args.scale, args.env)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.time()
        rs, algo = trainer.train(os.path.join(tmp, name), name, dataclasses.asdict(cfg), args.seed, chunk=args.chunk,
                                 progress=False, plots=False)
        jax.block_until_ready(rs)
        train_s = time.time() - t0
    keys = evaluation.heldout_keys(args.heldout_seed, args.n_maps)
    t0 = time.time()
    res, _ = evaluation.evaluate_policy(algo.env, algo.env_params, algo.policy(rs.params), keys, args.batch)
    eval_s = time.time() - t0
    row = {"algo": name, "env": cfg.env, "n_envs": cfg.n_envs, "num_updates": cfg.num_updates,
           "env_steps": cfg.n_envs * cfg.num_updates, "train_wall_s": round(train_s, 1), "eval_wall_s": round(eval_s, 1),
           "params": n_params(rs.params), "config": dataclasses.asdict(cfg), **res}
    print(f"{name}: success {res['success']['rate']:.3f}, collision {res['collision']['rate']:.3f}, "
          f"timeout {res['timeout']['rate']:.3f}, SPL {res['spl']['mean']:.3f}, train {train_s:.0f} s", flush=True)
    return row


def table(rows) -> str:
    def pct(x):
        return f"{100 * x['rate']:.1f}% [{100 * x['ci95'][0]:.1f}, {100 * x['ci95'][1]:.1f}]"

    def mean(x, d=3):
        return f"{x['mean']:.{d}f} [{x['ci95'][0]:.{d}f}, {x['ci95'][1]:.{d}f}]"

    lines = ["| learner | success | collision | timeout | SPL | path length (m) | train wall (s) | env steps | "
             "parameters |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['algo']} | {pct(r['success'])} | {pct(r['collision'])} | {pct(r['timeout'])} | "
                     f"{mean(r['spl'])} | {mean(r['path_length_successful'], 1)} | {r['train_wall_s']:.0f} | "
                     f"{r['env_steps']:,} | {r['params']:,} |")
    return "\n".join(lines)


def main(argv=None):
    args = parse_args(argv)
    rows = []
    meta = {"command": common.command("classical", argv), "args": vars(args)}
    for name in args.algos:
        rows.append(bench_one(name, args))
        md = table(rows)
        if not args.no_save:
            notes = [f"Held-out: {args.n_maps} maps of `evaluation.heldout_keys({args.heldout_seed})`, one episode "
                     "each, greedy policy with the safe-state rule. Rates: 95% Wilson intervals; means: 95% normal "
                     "intervals; path length over successful episodes; SPL against the exact optimum L* (`evaluation.optimal_lengths`, swept collisions in the env).",
                     "Train wall time: `trainer.train` from the start (compile, map refreshes and Orbax checkpoints "
                     "included), each learner with its `python train.py --algo NAME` defaults"
                     + (f" × {args.scale} budget" if args.scale != 1.0 else "") + ". `parameters`: table entries "
                     "(tabular, mc), weights (linear) or network parameters (NNQL).",
                     "The CPU was shared with other jobs while this ran (load average above): wall times are "
                     "inflated several-fold and the load changed between rows, so they compare only roughly."]
            common.save_results(args.name, rows, dict(meta, complete=len(rows) == len(args.algos), notes=notes), md)
    print(table(rows))
    return rows


if __name__ == "__main__":
    main()
