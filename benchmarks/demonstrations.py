"""How much does a demonstration buy? (issue 18): held-out greedy success and SPL against the number
of demonstrated episodes, for behaviour cloning (``--algo bc``) and demonstration-seeded NNQL
(``--nnql.demos``), with the optimal ``vi`` and the non-optimal ``vi_noisy`` (ε = 0.3) demonstrator.

Every row trains one learner from the same seed for the same budget on the same env; 0 episodes
is NNQL from scratch (BC has nothing to clone). Demonstrations come from ``jaxnav.demos`` (maps of
their own key stream), evaluation from ``evaluation.heldout_keys`` (maps neither saw). SPL is
against L8 (the 8-connected grid optimum; the exact L* is skipped to keep the run short).

    python -m benchmarks.demonstrations                       # small profile, CPU, a few minutes
    python -m benchmarks.demonstrations --env thesis-250 --n-envs 1024 --nnql-updates 2500 --episodes 0 10 50 200 1000

``--obs guided`` trains the guided learners (NNQL from the generalist preset, ``nnql.GENERALIST``:
23-value observation toward the belief route's waypoint (with its relative bearing), the shield, 4 SGD steps per env step; BC
on the same observation) and takes the ``belief_planner`` demonstrator, whose actions follow from
what the robot sensed (``vi`` sees the whole map); ``--score-demonstrator`` adds the
demonstrator's own held-out row:

    python -m benchmarks.demonstrations --obs guided --demonstrators belief_planner --env rooms \
        --episodes 0 50 200 --n-maps 100 --score-demonstrator --name demonstrations_guided_rooms
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from benchmarks import common
from jaxnav import demos as dm
from jaxnav import evaluation
from jaxnav.learners import bc
from jaxnav.learners.nnql import reactive_defaults, train_py_defaults
from jaxnav.run.build import make_learner


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.demonstrations", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="small")
    p.add_argument("--episodes", type=int, nargs="+", default=[0, 10, 50, 200])
    p.add_argument("--obs", default="reactive", choices=["reactive", "guided"],
                   help="observation layout: 'reactive' (20 values, the reactive preset) or 'guided' (23 with the bearing, the generalist preset)")
    p.add_argument("--demonstrators", nargs="+", default=None, choices=["vi", "vi_noisy", "thermal", "belief_planner"],
                   help="default: vi vi_noisy (reactive), belief_planner (guided)")
    p.add_argument("--updates-per-step", type=int, default=None, help="NNQL SGD steps per env step (default: the preset's)")
    p.add_argument("--score-demonstrator", action="store_true", help="also evaluate the demonstrator on the held-out maps")
    p.add_argument("--epsilon", type=float, default=0.3, help="vi_noisy's random-action probability")
    p.add_argument("--n-envs", type=int, default=32, help="NNQL robots (BC: monitor robots)")
    p.add_argument("--nnql-updates", type=int, default=400)
    p.add_argument("--bc-updates", type=int, default=1000)
    p.add_argument("--demo-ratio", type=float, default=0.25)
    p.add_argument("--demo-margin", type=float, default=0.0)
    p.add_argument("--n-maps", type=int, default=200, help="held-out maps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default="demonstrations")
    p.add_argument("--no-save", action="store_true")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.demonstrators is None:
        args.demonstrators = ["belief_planner"] if args.obs == "guided" else ["vi", "vi_noisy"]
    t_start = time.time()
    preset = train_py_defaults if args.obs == "guided" else reactive_defaults
    extra = {} if args.updates_per_step is None else {"updates_per_step": args.updates_per_step}
    nnql_cfg = preset(env=args.env, n_envs=args.n_envs, num_updates=args.nnql_updates, batch_size=256,
                      replay_capacity=50_000, learning_starts=256, maps_refresh_every=0, **extra)
    bc_cfg = bc.BCConfig(env=args.env, obs=args.obs, bearing=nnql_cfg.bearing, n_envs=8, num_updates=args.bc_updates, reward=nnql_cfg.reward,
                         progress_weight=nnql_cfg.progress_weight, hidden=nnql_cfg.hidden)
    # One learner of each kind evaluates every row (the policy does not depend on the demonstrations),
    # so the evaluation compiles once per kind.
    evaluators = {"nnql": make_learner("nnql", nnql_cfg), "bc": make_learner("bc", bc_cfg)}
    env, params = evaluators["nnql"].env, evaluators["nnql"].env_params
    keys = evaluation.heldout_keys(args.seed, args.n_maps)

    def episodes_l8(k, policy_of, stochastic=False):
        """Held-out outcomes and the L8 optimum of each map (SPL is against L8)."""
        out, st = common.heldout_episodes(env, params, k, policy_of, stochastic)
        return out, jax.vmap(lambda m: evaluation.l8_length(m, params.resolution, params.robot_radius))(st.map)

    def summary(out, l8):
        out, l8 = jax.tree.map(np.asarray, (out, l8))
        return evaluation.summarize(out, np.full(l8.shape, np.nan), l8)

    def make_eval(lrn):
        return jax.jit(lambda p, k: episodes_l8(k, lambda o, s: lrn.policy(p)))

    evals = {kind: make_eval(lrn) for kind, lrn in evaluators.items()}

    def score(kind, p):
        s = summary(*evals[kind](p, keys))
        return s["success"]["rate"], s["success"]["ci95"], s["spl_l8"]["mean"]

    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="jaxnav_demos_"))
    most = max(args.episodes)

    def add(method, demonstrator, n_ep, n_trans, lrn_kind, cfg, expert_success=None):
        t0 = time.time()
        lrn = make_learner(lrn_kind, cfg)
        rs, _ = jax.jit(lambda k: _train(lrn, k))(jax.random.PRNGKey(args.seed))
        jax.block_until_ready(rs)
        wall = time.time() - t0
        succ, ci, spl = score(lrn_kind, rs.params)
        row = {"method": method, "demonstrator": demonstrator, "demo_episodes": n_ep, "demo_transitions": n_trans,
               "expert_success": expert_success, "updates": cfg.num_updates,
               "env_steps": cfg.num_updates * cfg.n_envs if lrn_kind == "nnql" else 0,
               "heldout_success": succ, "success_ci95": ci, "spl_l8": spl, "train_wall_s_incl_compile": round(wall, 1)}
        rows.append(row)
        print(row, flush=True)

    def score_demonstrator(demo, dcfg):
        t0 = time.time()
        prepare = dm.make_demonstrator(dcfg, env, params)
        s = summary(*jax.jit(lambda k: episodes_l8(k, prepare, stochastic=True))(keys))
        row = {"method": f"{demo} itself", "demonstrator": demo, "demo_episodes": 0, "demo_transitions": 0,
               "expert_success": None, "updates": 0, "env_steps": 0, "heldout_success": s["success"]["rate"],
               "success_ci95": s["success"]["ci95"], "spl_l8": s["spl_l8"]["mean"],
               "train_wall_s_incl_compile": round(time.time() - t0, 1)}
        rows.append(row)
        print(row, flush=True)

    if 0 in args.episodes:
        add("nnql (scratch)", "-", 0, 0, "nnql", nnql_cfg)
    for demo in args.demonstrators:
        dcfg = dm.DemoConfig(profile=args.env, demonstrator=demo, episodes=most, seed=args.seed, epsilon=args.epsilon,
                             obs=args.obs, bearing=nnql_cfg.bearing, reward=nnql_cfg.reward,
                             progress_weight=nnql_cfg.progress_weight)
        if args.score_demonstrator:
            score_demonstrator(demo, dcfg)
        t0 = time.time()
        rec = dm.collect(dcfg, env, params)
        print(f"recorded: {dm.summary(rec)} in {time.time() - t0:.1f} s", flush=True)
        for n_ep in sorted(e for e in args.episodes if e > 0):
            d = rec.first(n_ep)
            path = dm.save(tmp / f"{demo}_{n_ep}.npz", d)
            n_tr = int(np.sum(d.prop != 0))
            es = float(d.success.mean())
            add("bc", demo, n_ep, n_tr, "bc", dataclasses.replace(bc_cfg, demos=str(path)), es)
            add("nnql + demos", demo, n_ep, n_tr, "nnql",
                dataclasses.replace(nnql_cfg, demos=str(path), demo_ratio=args.demo_ratio,
                                    demo_margin=args.demo_margin), es)

    lines = [f"Held-out greedy success on {args.n_maps} `{args.env}` maps (95% Wilson interval) and SPL vs L8; "
             f"observation `{args.obs}` ({'generalist' if args.obs == 'guided' else 'reactive'} preset); "
             f"NNQL: {args.n_envs} robots x {args.nnql_updates} updates, {nnql_cfg.updates_per_step} SGD step(s) per "
             f"update (demo ratio {args.demo_ratio}, margin {args.demo_margin}); BC: {args.bc_updates} SGD steps. "
             f"Demonstrations: non-safe transitions used.", "",
             "| method | demonstrator | demo episodes | demo transitions | expert success | env steps | held-out success "
             "| SPL (L8) | train wall s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        es = "-" if r["expert_success"] is None else f"{100 * r['expert_success']:.0f}%"
        lines.append(f"| {r['method']} | {r['demonstrator']} | {r['demo_episodes']} | {r['demo_transitions']} | {es} | "
                     f"{r['env_steps']} | {100 * r['heldout_success']:.1f}% [{100 * r['success_ci95'][0]:.1f}, "
                     f"{100 * r['success_ci95'][1]:.1f}] | {r['spl_l8']:.3f} | {r['train_wall_s_incl_compile']} |")
    table = "\n".join(lines)
    paths = []
    if not args.no_save:
        meta = {"command": common.command("demonstrations", argv), "args": vars(args),
                "total_wall_s": round(time.time() - t_start, 1),
                "notes": [f"Total wall time {time.time() - t_start:.0f} s (compile included)."]}
        paths = common.save_results(args.name, rows, meta, table)
    common.print_table(table, paths)


def _train(lrn, key):
    from jaxnav.learners.common import run_chunks

    return run_chunks(lrn, lrn.init(key), lrn.config.num_updates)


if __name__ == "__main__":
    main()
