"""What each design choice of NNQL is worth (issue 6): every variant trained with several seeds,
the seeds vmapped in one jitted call, all evaluated greedily on the same held-out maps.

Each variant changes one thing of the ``python train.py --preset reactive`` configuration (``reactive_defaults``,
budget scaled by ``--n-envs``/``--num-updates``). Per variant, per seed: greedy success and SPL on
``--maps`` held-out maps (``evaluation.heldout_keys``; SPL against the exact optimum L*,
``evaluation.optimal_lengths``), and the area under the training learning curve (success rate of
the training episodes that ended in each of 20 equal windows of the run, averaged: 1 = every
episode a success from the start). Across seeds: mean and a 95% t-interval (t_{0.975, n-1}).
Wall time: the vmapped training call of all seeds, compile excluded (reported apart).

    python -m benchmarks.ablations --quick          # reduced grid and budget
    python -m benchmarks.ablations                  # the whole grid (a GPU is best)
    python -m benchmarks.ablations --only baseline thesis_reward hidden8
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

from benchmarks import common

# name -> (what changes, NNQLConfig overrides, env overrides)
VARIANTS = {
    "baseline": ("train.py defaults: Boltzmann, replay, safe rule, sparse+progress reward, 20 inputs, 8 actions, "
                 "64 sigmoid hidden units, no target net", {}, {}),
    "epsilon_greedy": ("ε-greedy (1.0 → 0.01, ×0.5 per round) instead of Boltzmann",
                       {"exploration": "epsilon", "epsilon_decay": 0.5}, {}),
    "online_updates": ("online single-step updates (no replay store)", {"replay_capacity": 0}, {}),
    "no_safe_rule": ("safe-state rule off (the network acts and learns in SS too)", {"safe_rule": False}, {}),
    "thesis_reward": ("thesis Table 5.1 reward instead of sparse + progress", {"reward": "thesis", "progress_weight": 0.0},
                      {}),
    "obs16": ("the thesis's stated 16 inputs (wall flags of the 5 front rays only)", {"obs_layout": "thesis16"}, {}),
    "actions5": ("5 actions (F, L30, L60, R30, R60) as eq. 5.17's five outputs", {"action_set": "five"}, {}),
    "hidden8": ("the thesis's 8 hidden units instead of 64", {"hidden": 8}, {}),
    "hidden8x8": ("eq. 5.8's two hidden layers of 8 (20 → 8 → 8 → 8; issue 19)", {"hidden": (8, 8)}, {}),
    "b_instinct": ("B as an instinct (thesis L1027): not learned, taken only when no forward step is safe",
                   {"b_instinct": True}, {}),
    "relu": ("ReLU hidden layer instead of sigmoid", {"activation": "relu"}, {}),
    "target_network": ("bootstrap from a target network copied every 200 updates", {"target_network": True}, {}),
    "double_q": ("double Q-learning (online net picks, target net values)",
                 {"target_network": True, "double_q": True}, {}),
    "noise": ("sensor noise 2% of R, 5% dropout, wheel slip (0.05 rad, 5% step)", {},
              {"sensor_noise": 0.02, "sensor_dropout": 0.05, "heading_noise": 0.05, "step_noise": 0.05}),
}
QUICK = ("baseline", "epsilon_greedy", "online_updates", "no_safe_rule", "thesis_reward")
T_975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def t_interval(x):
    import numpy as np

    x = np.asarray(x, np.float64)
    m = float(x.mean())
    if x.size < 2:
        return m, m, m
    h = T_975.get(x.size - 1, 1.96) * float(x.std(ddof=1)) / math.sqrt(x.size)
    return m, m - h, m + h


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablations", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="thesis-250")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--n-envs", type=int, default=None, help="robots per seed (default: train.py's 1024; quick 256)")
    p.add_argument("--num-updates", type=int, default=None, help="updates per seed (default: train.py's; quick 1000)")
    p.add_argument("--maps", type=int, default=None, help="held-out maps per seed (default 1000; quick 200)")
    p.add_argument("--only", nargs="+", default=None, choices=sorted(VARIANTS), help="variants to run")
    p.add_argument("--quick", action="store_true", help=f"reduced grid {QUICK} and budget")
    p.add_argument("--name", default=None, help="result file stem (default ablations or ablations_quick)")
    p.add_argument("--no-save", action="store_true")
    p.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                   help="no training: join result files of runs over disjoint --only sets (same budget) into one "
                        "table under --name, e.g. parts run side by side on one GPU")
    a = p.parse_args(argv)
    a.n_envs = a.n_envs or (256 if a.quick else 1024)
    a.num_updates = a.num_updates or (1000 if a.quick else 2500)
    a.maps = a.maps or (200 if a.quick else 1000)
    a.variants = a.only or (list(QUICK) if a.quick else list(VARIANTS))
    a.name = a.name or ("ablations_quick" if a.quick else "ablations")
    return a


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.merge:
        return merge(args, argv)
    import jax
    import numpy as np

    from jaxnav import evaluation
    from jaxnav.learners.common import run_chunks
    from jaxnav.learners.nnql import reactive_defaults
    from jaxnav.run.build import make_learner

    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    rows, curves = [], {}
    l_opt = None
    t_all = time.time()
    for name in args.variants:
        what, over, env_over = VARIANTS[name]
        refresh = max(1, args.num_updates * 2 // 5)  # two map redraws, as train.py's 1000 of 2500
        cfg = reactive_defaults(env=args.env, n_envs=args.n_envs, num_updates=args.num_updates,
                                maps_refresh_every=refresh, **over)
        algo = make_learner("nnql", cfg, env_over)
        env, params = algo.env, algo.env_params

        def train(key, algo=algo, cfg=cfg):
            return run_chunks(algo, algo.init(key), cfg.num_updates)

        fn = jax.jit(jax.vmap(train))
        t0 = time.time()
        compiled = fn.lower(keys).compile()
        compile_s = time.time() - t0
        t0 = time.time()
        rs, m = compiled(keys)
        jax.block_until_ready(rs)
        train_s = time.time() - t0

        # Greedy evaluation of every seed on the same held-out maps (noise as trained).
        hk = evaluation.heldout_keys(0, args.maps)

        def evaluate(p, algo=algo, env=env, params=params):
            obs, st = jax.vmap(env.reset, in_axes=(0, None))(hk, params)
            out, _ = evaluation.rollout(env, params, algo.policy(p), obs, st, jax.random.PRNGKey(7), params.max_steps)
            return out, st.map

        t0 = time.time()
        outs, maps = jax.jit(jax.vmap(evaluate))(rs.params)
        outs = jax.tree.map(np.asarray, outs)
        if l_opt is None:
            m0 = jax.tree.map(lambda x: x[0], maps)
            l_opt = np.asarray(common.optimal_lengths(params)(m0))
        eval_s = time.time() - t0
        succ, spl, coll = [], [], []
        for s in range(args.seeds):
            res = evaluation.summarize({k: v[s] for k, v in outs.items()}, l_opt)
            succ.append(res["success"]["rate"])
            coll.append(res["collision"]["rate"])
            spl.append(res["spl"]["mean"])
        # Learning curve: training-episode success rate in 20 windows, per seed.
        ep = np.stack([w.sum(-1) for w in np.array_split(np.asarray(m["episodes"], np.float64), 20, axis=1)], 1)
        sc = np.stack([w.sum(-1) for w in np.array_split(np.asarray(m["successes"], np.float64), 20, axis=1)], 1)
        curve = np.where(ep > 0, sc / np.maximum(ep, 1), 0.0)
        auc = curve.mean(axis=1)
        curves[name] = curve.mean(axis=0)
        row = {"variant": name, "what": what, "overrides": over, "env_overrides": env_over,
               "success": t_interval(succ), "collision": t_interval(coll), "spl": t_interval(spl),
               "auc": t_interval(auc), "per_seed": {"success": succ, "collision": coll, "spl": spl,
                                                    "auc": auc.tolist()},
               "train_wall_s": round(train_s, 2), "compile_s": round(compile_s, 2), "eval_s": round(eval_s, 2),
               "env_steps_per_seed": args.n_envs * args.num_updates, "curve": curves[name].tolist()}
        rows.append(row)
        print(f"{name:>16}: success {row['success'][0]:.3f} [{row['success'][1]:.3f}, {row['success'][2]:.3f}]  "
              f"SPL {row['spl'][0]:.3f}  AUC {row['auc'][0]:.3f}  train {train_s:.1f} s (+{compile_s:.1f} compile)",
              flush=True)
        del rs, m, outs, maps, compiled
        report(args, rows, argv, time.time() - t_all, final=name == args.variants[-1])
    return 0


def report(args, rows, argv, wall_s: float, final: bool = True, notes: str = "") -> None:
    """Print the table of ``rows``; unless ``--no-save``, (re)write the result files and curves, so a
    run cut short keeps every variant it finished."""
    import numpy as np

    from jaxnav import viewer

    def ci(v):
        return f"{v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}]"

    lines = [f"{args.seeds} seeds per variant (vmapped in one jitted call), {args.n_envs} robots × "
             f"{args.num_updates} updates each ({args.n_envs * args.num_updates:,} env steps per seed), {args.env}; "
             f"greedy evaluation on the same {args.maps} held-out maps. Intervals: 95% t across seeds.", "",
             "| variant | what changes | success | collision | SPL | learning-curve AUC | train wall (s) | compile (s) |",
             "|---|---|---|---|---|---|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['what']} | {ci(r['success'])} | {ci(r['collision'])} | {ci(r['spl'])} | "
                     f"{ci(r['auc'])} | {r['train_wall_s']} | {r['compile_s']} |")
    if not final:
        lines += ["", f"(partial: {len(rows)} of {len(args.variants)} variants so far)"]
    md = "\n".join(lines) + (f"\n\n{notes}" if notes else "")
    if final:
        print(md)
        print(f"total {wall_s:.0f} s")
    if args.no_save:
        return
    x = np.linspace(0.05, 1.0, 20) * args.n_envs * args.num_updates
    fig = os.path.join(common.RESULTS_DIR, f"{args.name}_{common.device_tag()}_curves.png")
    viewer.plot_curves_png(fig, x, {r["variant"]: np.asarray(r["curve"]) for r in rows}, "env steps per seed",
                           "training-episode success rate",
                           title=f"NNQL ablations: learning curves (mean of {args.seeds} seeds)")
    meta = {"command": common.command("ablations", argv),
            "seeds": args.seeds, "n_envs": args.n_envs, "num_updates": args.num_updates, "maps": args.maps,
            "env": args.env, "total_wall_s": round(wall_s, 1), "complete": final,
            "notes": f"Learning curves: {os.path.basename(fig)}" + (f". {notes}" if notes else "")}
    paths = common.save_results(args.name, rows, meta, md + f"\n\n![curves]({os.path.basename(fig)})\n")
    if final:
        print(paths)


def merge(args, argv) -> int:
    """``--merge``: one table from several result files of the same budget (see the flag's help)."""
    import json

    parts = []
    for path in args.merge:
        try:
            with open(path) as f:
                parts.append(json.load(f))
        except (OSError, ValueError) as e:
            raise SystemExit(f"--merge {path}: not a readable ablations result file ({e})")
    budget = [(p.get("seeds"), p.get("n_envs"), p.get("num_updates"), p.get("maps"), p.get("env")) for p in parts]
    if len(set(budget)) != 1:
        raise SystemExit(f"--merge: the files differ in (seeds, n_envs, num_updates, maps, env): {budget}")
    names = [r["variant"] for p in parts for r in p["rows"]]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SystemExit(f"--merge: variants {twice} stand in more than one file; merge runs over disjoint --only sets")
    by_name = {r["variant"]: r for p in parts for r in p["rows"]}
    rows = [by_name[v] for v in VARIANTS if v in by_name]
    args.seeds, args.n_envs, args.num_updates, args.maps, args.env = budget[0]
    args.variants = [r["variant"] for r in rows]
    args.name = args.name or "ablations"
    notes = (f"Merged from {len(parts)} runs ({', '.join(os.path.basename(p) for p in args.merge)}) that ran side by "
             "side on this machine, so wall and compile times are those of a shared device.")
    report(args, rows, argv, max(p.get("total_wall_s", 0.0) for p in parts), final=True, notes=notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
