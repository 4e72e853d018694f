"""The thesis's own run (issue 19): ``python train.py --preset thesis`` over several seeds, next to its claim.

One robot, 500 episodes, a new random map each episode (Alg. 5.4 line 3), ε-greedy 1.0 × 0.995 per
episode down to 0.01, SGD at 0.001 (Table 5.3), the 16 → 8 → 5 network, Table 5.1's reward, on
thesis-250 (``nnql.THESIS``). Reports Fig. 5.3's curve, successful training episodes per 50
episodes, as the mean over seeds with 95% intervals (normal approximation over the seeds), the
last 50 episodes pooled (Wilson interval), and the greedy policy (Alg. 5.5) after training on
held-out maps (``evaluation.heldout_keys``), next to the thesis's claim (≈100% success after 500
episodes; §5.4: "more than 70 of the final 50 episodes" reached the goal). ``--n-envs 1 1024``
adds the same preset with 1,024 robots: the same 500 rounds (episodes per robot, the unit of the
ε schedule), so 512,000 episodes in all; its curve is per 50 rounds.

    python -m benchmarks.thesis_run                        # 10 seeds, N = 1 (CPU: about 5 minutes)
    python -m benchmarks.thesis_run --n-envs 1 1024        # + N = 1,024 (an accelerator)
    python -m benchmarks.thesis_run --seeds 2 --rounds 50 --no-save   # smoke test

``--env`` runs the same preset on another map profile instead of thesis-250 (a smoke test on a small
scene, e.g. ``--env scene:scenes/tiny.txt``, compiles no map generator); the table then names it.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from benchmarks import common
from jaxnav import evaluation
from jaxnav.learners import nnql
from jaxnav.run.build import make_learner

THESIS_CLAIM = "≈100% success after 500 episodes (issue 19's reading of Fig. 5.3; §5.4 text: >70 of the last 50)"


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.thesis_run", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n-envs", type=int, nargs="+", default=[1], help="robots per run (the thesis: 1)")
    p.add_argument("--env", default=nnql.THESIS["env"], help="map profile (default: the thesis's, %(default)s)")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--seeds-large", type=int, default=None, help="seeds for N > 1 (default: --seeds)")
    p.add_argument("--rounds", type=int, default=nnql.THESIS["max_rounds"], help="episodes per robot")
    p.add_argument("--bin", type=int, default=50, help="episodes (rounds for N > 1) per curve point (Fig. 5.3)")
    p.add_argument("--chunk", type=int, default=5000, help="update steps per jitted call")
    p.add_argument("--heldout-maps", type=int, default=200)
    p.add_argument("--name", default="thesis_run", help="result file prefix")
    p.add_argument("--no-save", action="store_true")
    return p.parse_args(argv)


def episode_outcomes(m: dict, n_episodes: int) -> np.ndarray:
    """Success (1/0) of the first ``n_episodes`` training episodes in completion order (within one update
    step, robots in index order is unknown: the step's successes are spread evenly over its episodes)."""
    ep, su = np.asarray(m["episodes"]), np.asarray(m["successes"])
    some = ep > 0
    return np.repeat(su[some] / ep[some], ep[some])[:n_episodes]


def ci_row(x) -> dict:
    m, lo, hi = evaluation.mean_ci(x)
    return {"mean": m, "ci95": [lo, hi], "per_seed": [float(v) for v in x]}


def bench(n_envs: int, seeds: int, args) -> dict:
    cfg = nnql.thesis_defaults(n_envs=n_envs, max_rounds=args.rounds, env=args.env)
    algo = make_learner("nnql", cfg)
    env, params = algo.env, algo.env_params
    init, run = jax.jit(algo.init), jax.jit(algo.run, static_argnums=1)

    greedy = jax.jit(lambda p, keys: common.heldout_episodes(env, params, keys, lambda o, s: algo.policy(p))[0])
    keys = evaluation.heldout_keys(0, args.heldout_maps)
    n_ep = args.rounds * n_envs
    per_bin, last, held, walls, steps = [], [], [], [], []
    for seed in range(seeds):
        t0 = time.time()
        rs = init(jax.random.PRNGKey(seed))
        ms, t = [], 0
        while not algo.finished(rs) and t < cfg.num_updates:
            rs, m = run(rs, args.chunk)
            ms.append(jax.tree.map(np.asarray, m))
            t += args.chunk
        jax.block_until_ready(rs)
        walls.append(time.time() - t0)
        m = {k: np.concatenate([x[k] for x in ms]) for k in ("episodes", "successes")}
        done_steps = int(np.searchsorted(np.cumsum(m["episodes"]), n_ep) + 1)
        steps.append(done_steps)
        wins = episode_outcomes(m, n_ep)
        b = args.bin * n_envs
        per_bin.append([float(wins[i:i + b].mean()) for i in range(0, len(wins), b)])
        last.append(float(wins[-b:].sum()))
        out = jax.tree.map(np.asarray, greedy(rs.params, keys))
        held.append(float(out["success"].mean()))
        print(f"N={n_envs} seed {seed}: {len(wins)} episodes in {done_steps} steps, {walls[-1]:.0f} s; last "
              f"{args.bin} {'rounds' if n_envs > 1 else 'episodes'}: {100 * last[-1] / b:.0f}% success; greedy "
              f"held-out {100 * held[-1]:.1f}%", flush=True)
    bins = np.array(per_bin)
    k_last, n_last = int(round(sum(last))), seeds * args.bin * n_envs
    return {"n_envs": n_envs, "seeds": seeds, "rounds": args.rounds, "episodes_per_seed": n_ep,
            "curve_per_bin": [ci_row(bins[:, j]) for j in range(bins.shape[1])],
            "last_bin_success": {"rate": k_last / n_last, "ci95": list(evaluation.wilson(k_last, n_last)),
                                 "count": k_last, "n": n_last},
            "last_bin_over_seeds": ci_row(bins[:, -1]), "greedy_heldout_success": ci_row(held),
            "heldout_maps": args.heldout_maps, "update_steps": ci_row(steps), "wall_s": ci_row(walls),
            "config": dataclasses.asdict(cfg)}


def table(rows, args) -> str:
    def ci(x, pct=True):
        f = 100 if pct else 1
        return f"{f * x['mean']:.1f} [{f * x['ci95'][0]:.1f}, {f * x['ci95'][1]:.1f}]"

    out = ["| run | seeds | episodes | success per 50 (Fig. 5.3), % | last 50, % | greedy held-out, % | update steps | "
           "wall per seed (s) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        curve = " → ".join(f"{100 * c['mean']:.0f}" for c in r["curve_per_bin"])
        lb = r["last_bin_success"]
        env = "" if r["config"]["env"] == nnql.THESIS["env"] else f" on {r['config']['env']}"
        out.append(f"| `--preset thesis`{env}, N = {r['n_envs']:,} | {r['seeds']} | {r['episodes_per_seed']:,} | {curve} | "
                   f"{100 * lb['rate']:.1f} [{100 * lb['ci95'][0]:.1f}, {100 * lb['ci95'][1]:.1f}] | "
                   f"{ci(r['greedy_heldout_success'])} | {ci(r['update_steps'], False)} | {ci(r['wall_s'], False)} |")
    out.append(f"| thesis (§5.4, Fig. 5.3) | 1 | 500 | <50 of the first 100 … | {THESIS_CLAIM} | – | – | – |")
    return "\n".join(out)


def main(argv=None):
    args = parse_args(argv)
    meta = {"command": common.command("thesis_run", argv), "args": vars(args)}
    rows = []
    for n in args.n_envs:
        seeds = args.seeds if n == 1 or args.seeds_large is None else args.seeds_large
        rows.append(bench(n, seeds, args))
        md = table(rows, args)
        notes = [f"Curve: successful training episodes (ε-greedy, safe-state rule on) per {args.bin} episodes "
                 f"(N > 1: per {args.bin} rounds, {args.bin} × N episodes), mean over seeds [95% normal interval]; "
                 f"'last 50': the last bin pooled over seeds, 95% Wilson interval. Greedy held-out: Alg. 5.5 on "
                 f"{args.heldout_maps} maps of `evaluation.heldout_keys(0)`, mean over seeds [95% interval].",
                 "Configuration: `nnql.THESIS` (`python train.py --preset thesis`); N > 1 keeps every field but "
                 "n_envs (ε decays per round: completed episodes / N)."]
        if not args.no_save:
            common.save_results(args.name, rows, dict(meta, complete=len(rows) == len(args.n_envs), notes=notes), md)
    print(table(rows, args))
    return rows


if __name__ == "__main__":
    main()
