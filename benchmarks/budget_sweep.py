"""Env steps to a held-out success target, learner against learner (issue 19 item 2: the PSO-tuned
controllers of ``--algo pso_tune`` against the gradient learners they tune the weights of).

Every learner trains from the same seed for the same budget of **env steps** (the steps its scan
simulates: robots × updates for NNQL and linear SARSA; particles × fitness maps × episode steps
per iteration for ``pso_tune``, ``trainer.env_steps_per_update``), each budget a run of its own
(the schedules span the run), and its greedy policy is scored on the same held-out maps
(``evaluation.heldout_keys``, SPL against L8). The table ends with the smallest budget whose
success reaches ``--target`` per learner ("> N" where none does).

    python -m benchmarks.budget_sweep --env small --budgets 100000 300000 1000000 3000000 10000000 --n-maps 200

A learner is ``NAME[:field=value,...]`` (``nnql`` is the reactive preset, ``train.py --preset
reactive``; the others their ``train.py --algo NAME`` defaults, ``n_envs`` and ``env`` from the flags):

    --learners nnql linear_sarsa pso_tune pso_tune:controller=linear_sarsa
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time

import jax
import numpy as np

from benchmarks import common

DEFAULT_LEARNERS = ("nnql", "linear_sarsa", "pso_tune", "pso_tune:controller=linear_sarsa")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.budget_sweep", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="small")
    p.add_argument("--learners", nargs="+", default=list(DEFAULT_LEARNERS), metavar="NAME[:field=value,...]")
    p.add_argument("--budgets", type=float, nargs="+", default=[1e5, 3e5, 1e6, 3e6],
                   help="env steps per run (each learner's updates = ceil(budget / its env steps per update))")
    p.add_argument("--n-envs", type=int, default=64, help="robots of the gradient learners")
    p.add_argument("--pso-envs", type=int, default=16, help="fitness maps of pso_tune (its n_envs)")
    p.add_argument("--pso-particles", type=int, default=32)
    p.add_argument("--target", type=float, default=0.95)
    p.add_argument("--n-maps", type=int, default=200, help="held-out maps")
    p.add_argument("--seed", type=int, default=0)
    common.add_output_args(p, "budget_sweep", "toy size: one budget of 4,000 env steps, 4 maps, nothing written")
    args = p.parse_args(argv)
    if not 0.0 < args.target <= 1.0:
        p.error(f"--target={args.target}: allowed values are numbers in (0, 1]")
    if any(b < 1 for b in args.budgets):
        p.error(f"--budgets={args.budgets}: allowed values are numbers >= 1")
    return args


def parse_learner(spec: str) -> tuple[str, dict]:
    """``"pso_tune:controller=linear_sarsa,n_particles=8"`` -> ("pso_tune", {...}) (ints and floats parsed)."""
    name, _, rest = spec.partition(":")
    fields = {}
    for item in filter(None, rest.split(",")):
        k, eq, v = item.partition("=")
        if not eq:
            raise ValueError(f"--learners {spec!r}: expected NAME[:field=value,...]")
        for cast in (int, float):
            try:
                v = cast(v)
                break
            except ValueError:
                pass
        fields[k.replace("-", "_")] = v
    return name, fields


def base_config(name: str, fields: dict, args) -> dict:
    """The learner's config dict before its budget: the reactive preset for nnql, the algo's
    defaults otherwise; the env and robot counts from the flags, then ``fields``."""
    from jaxnav.learners.nnql import reactive_defaults
    from jaxnav.run.build import ALGOS

    if name not in ALGOS:
        raise ValueError(f"--learners {name!r}: allowed values are {', '.join(map(repr, ALGOS))}")
    cfg = dataclasses.asdict(reactive_defaults() if name == "nnql" else ALGOS[name][2]())
    cfg["env"] = args.env
    if name == "pso_tune":
        cfg.update(n_envs=args.pso_envs, n_particles=args.pso_particles)
    else:
        cfg["n_envs"] = args.n_envs
    cfg.update(fields)
    return cfg


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        args.budgets, args.n_maps = [4e3], 4
        args.n_envs, args.pso_envs, args.pso_particles = 8, 2, 4
    from jaxnav import evaluation
    from jaxnav.learners.common import run_chunks
    from jaxnav.run import trainer
    from jaxnav.run.build import make_learner

    t_start = time.time()
    keys = evaluation.heldout_keys(args.seed, args.n_maps)
    rows = []
    for spec in args.learners:
        name, fields = parse_learner(spec)
        cfg0 = base_config(name, fields, args)
        probe = make_learner(name, dict(cfg0, num_updates=1))
        per_update = trainer.env_steps_per_update(probe)
        env, params = probe.env, probe.env_params

        @jax.jit
        def score(p, lrn=probe):
            out, st = common.heldout_episodes(env, params, keys, lambda o, s: lrn.policy(p))
            return out, jax.vmap(lambda m: evaluation.l8_length(m, params.resolution, params.robot_radius))(st.map)

        for budget in sorted(args.budgets):
            updates = max(1, math.ceil(budget / per_update))
            t0 = time.time()
            lrn = make_learner(name, dict(cfg0, num_updates=updates))
            rs, _ = jax.jit(lambda k: run_chunks(lrn, lrn.init(k), updates))(jax.random.PRNGKey(args.seed))
            jax.block_until_ready(rs)
            wall = time.time() - t0
            out, l8 = jax.tree.map(np.asarray, score(rs.params))
            s = evaluation.summarize(out, np.full(l8.shape, np.nan), l8)
            row = {"learner": spec, "updates": updates, "env_steps": updates * per_update,
                   "env_steps_per_update": per_update, "heldout_success": s["success"]["rate"],
                   "success_ci95": s["success"]["ci95"], "collision": s["collision"]["rate"],
                   "spl_l8": s["spl_l8"]["mean"], "train_wall_s_incl_compile": round(wall, 1)}
            rows.append(row)
            print(row, flush=True)
    table = make_table(rows, args)
    print(table)
    if common.wants_files(args):
        meta = {"machine": common.describe(), "args": vars(args), "command": common.command("budget_sweep", argv),
                "total_wall_s": round(time.time() - t_start, 1)}
        paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
        print("wrote " + ", ".join(paths))
    return rows


def to_target(rows: list[dict], target: float) -> dict:
    """Per learner: the smallest budget (env steps) whose held-out success is >= ``target``, or None."""
    out = {}
    for r in sorted(rows, key=lambda r: r["env_steps"]):
        out.setdefault(r["learner"], None)
        if out[r["learner"]] is None and r["heldout_success"] >= target:
            out[r["learner"]] = r["env_steps"]
    return out


def make_table(rows: list[dict], args) -> str:
    pct = f"{100 * args.target:.0f}%"
    lines = ["| learner | env steps | updates | held-out success | collisions | SPL (L8) | train s (with compile) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_ci95"]
        lines.append(f"| {r['learner']} | {r['env_steps']:,} | {r['updates']:,} | {100 * r['heldout_success']:.1f}% "
                     f"[{100 * lo:.1f}, {100 * hi:.1f}] | {100 * r['collision']:.1f}% | {r['spl_l8']:.3f} "
                     f"| {r['train_wall_s_incl_compile']} |")
    lines += ["", f"Env steps to {pct} held-out success ({args.n_maps} `{args.env}` maps, one seed; the smallest swept "
              f"budget reaching it):", "", f"| learner | env steps to {pct} |", "|---|---|"]
    largest = {r["learner"]: r["env_steps"] for r in rows}  # rows are in increasing budgets per learner
    for name, steps in to_target(rows, args.target).items():
        lines.append(f"| {name} | {'> ' + format(largest[name], ',') if steps is None else format(steps, ',')} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
