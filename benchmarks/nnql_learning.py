"""NNQL learning benchmark (issue: NNQL end to end): how fast the reactive ``python train.py --preset reactive``
configuration learns, measured on held-out maps.

Reports the wall time (compile included, from the start) and env steps until the greedy policy
(Alg. 5.5) reaches 95% success on the held-out set, the greedy success after 500 episodes in
total (the thesis trained one robot for 500 episodes), the learning curve, and the final
held-out success/collision/SPL. The learning curve evaluates on ``--curve-maps`` held-out maps
after every chunk; the 95% time is confirmed on ``--final-maps`` maps.

    python -m benchmarks.nnql_learning                # CPU, the train.py defaults
    python -m benchmarks.nnql_learning --n-envs 16384 # e.g. on a GPU
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from benchmarks import common
from jaxnav import evaluation
from jaxnav.learners.nnql import NNQLConfig, reactive_defaults
from jaxnav.run.build import make_learner


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.nnql_learning", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="thesis-250")
    p.add_argument("--n-envs", type=int, default=reactive_defaults().n_envs)
    p.add_argument("--num-updates", type=int, default=reactive_defaults().num_updates, help="update steps (train.py --preset reactive's)")
    p.add_argument("--chunk", type=int, default=250, help="update steps between curve points")
    p.add_argument("--curve-maps", type=int, default=256)
    p.add_argument("--final-maps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target", type=float, default=0.95)
    p.add_argument("--name", default="nnql_learning", help="result file prefix")
    p.add_argument("--no-save", action="store_true")
    p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="other NNQLConfig fields, e.g. --set target_network=True lr=3e-4")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    extra = {}
    fields = {f.name: f.type for f in dataclasses.fields(NNQLConfig)}
    for item in args.set:
        k, _, v = item.partition("=")
        if k not in fields:
            raise SystemExit(f"--set {item}: unknown NNQLConfig field {k!r}; allowed: {sorted(fields)}")
        cur = getattr(NNQLConfig(), k)
        extra[k] = (v.lower() in ("1", "true", "yes")) if isinstance(cur, bool) else type(cur)(v)
    cfg = reactive_defaults(env=args.env, n_envs=args.n_envs, num_updates=args.num_updates, **extra)
    algo = make_learner("nnql", cfg)
    env, params = algo.env, algo.env_params

    def episodes(p, keys):
        """Held-out greedy outcomes and the maps they ran on (for L*)."""
        out, st = common.heldout_episodes(env, params, keys, lambda o, s: algo.policy(p))
        return out, st.map

    eval_fn = jax.jit(episodes)
    curve_keys = evaluation.heldout_keys(args.seed, args.curve_maps)
    final_keys = evaluation.heldout_keys(args.seed, args.final_maps)

    t0 = time.time()
    run = jax.jit(algo.run, static_argnums=1)
    refresh = jax.jit(algo.refresh_maps)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(args.seed))
    jax.block_until_ready(rs)
    curve, train_time, eval_time = [], 0.0, 0.0
    after500 = None
    reached = None
    update = 0
    # Fine chunks until 500 episodes have been completed, then --chunk.
    while update < cfg.num_updates:
        length = 10 if int(rs.episodes) < 500 else min(args.chunk, cfg.num_updates - update)
        length = min(length, cfg.num_updates - update)
        r = cfg.maps_refresh_every
        if r:  # redraw the maps exactly where train.py does (chunk_plan)
            length = min(length, (update // r + 1) * r - update)
        ts = time.time()
        if r and update > 0 and update % r == 0:
            rs = refresh(rs)
        rs, _ = run(rs, length)
        jax.block_until_ready(rs)
        train_time += time.time() - ts
        update += length
        if int(rs.episodes) < 500 and length == 10:
            continue
        te = time.time()
        out = jax.tree.map(np.asarray, eval_fn(rs.params, curve_keys)[0])
        eval_time += time.time() - te
        row = {"update": update, "env_steps": update * cfg.n_envs, "episodes": int(rs.episodes),
               "train_wall_s": round(train_time, 2), "wall_s_since_start_excl_eval": round(time.time() - t0 - eval_time, 2),
               "greedy_success": float(out["success"].mean()), "greedy_collision": float(out["collision"].mean())}
        curve.append(row)
        print(row, flush=True)
        if after500 is None:
            after500 = row
        if reached is None and row["greedy_success"] >= args.target:
            full = jax.tree.map(np.asarray, eval_fn(rs.params, final_keys)[0])
            if full["success"].mean() >= args.target:
                reached = dict(row, confirmed_success=float(full["success"].mean()),
                               confirmed_collision=float(full["collision"].mean()))
    total_wall = time.time() - t0 - eval_time
    # Final held-out evaluation with SPL (L* of the maps the episodes reset: no reset op by op).
    out, maps = eval_fn(rs.params, final_keys)
    out = jax.tree.map(np.asarray, out)
    l_opt = common.optimal_lengths(params)(maps)
    final = evaluation.summarize(out, np.asarray(l_opt))
    summary = {
        "config": dataclasses.asdict(cfg),
        "steps_to_target": reached["env_steps"] if reached else None,
        "wall_s_to_target_incl_compile": reached["wall_s_since_start_excl_eval"] if reached else None,
        "target": args.target,
        "after_500_episodes": after500,
        "total_train_wall_s_incl_compile": round(total_wall, 2),
        "train_steps_per_s": cfg.num_updates * cfg.n_envs / max(train_time, 1e-9),
        "final": final,
    }
    lines = ["| metric | value |", "|---|---|",
             f"| env / robots | {cfg.env} / {cfg.n_envs} |",
             f"| env steps to {args.target:.0%} held-out greedy success | "
             f"{summary['steps_to_target'] if reached else 'not reached'} |",
             f"| wall time to {args.target:.0%} (s, from start, compile included, eval excluded) | "
             f"{summary['wall_s_to_target_incl_compile'] if reached else 'not reached'} |",
             (f"| greedy success after {after500['episodes']} episodes in total ({after500['env_steps']} env steps) | "
              f"{after500['greedy_success']:.3f} |" if after500 else
              "| greedy success after 500 episodes | no curve point (the run ended before its first one) |"),
             f"| training throughput (env steps/s incl. learning) | {summary['train_steps_per_s']:,.0f} |",
             f"| final held-out success ({final['n_episodes']} maps) | {final['success']['rate']:.3f} "
             f"[{final['success']['ci95'][0]:.3f}, {final['success']['ci95'][1]:.3f}] |",
             f"| final collision | {final['collision']['rate']:.3f} |",
             f"| final SPL | {final['spl']['mean']:.3f} |",
             "", "Learning curve (greedy success on the curve maps):", "",
             "| update | env steps | episodes | train wall s | success | collision |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['update']} | {r['env_steps']} | {r['episodes']} | {r['train_wall_s']} | {r['greedy_success']:.3f} | "
              f"{r['greedy_collision']:.3f} |" for r in curve]
    table = "\n".join(lines)
    print(table)
    if not args.no_save:
        meta = {"command": common.command("nnql_learning", argv),
                "summary": summary}
        for p in common.save_results(args.name, curve, meta, table):
            print("wrote", p)


if __name__ == "__main__":
    main()
