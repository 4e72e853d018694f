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

Budget sweep (the issue's "env steps to reach 95%"): several ``--nnql-updates`` train every NNQL row
(from scratch and seeded) once per budget, each a run of its own (the learning-rate and temperature
schedules span the run, so a short run is not the prefix of a long one), all scored on the same
held-out maps; the table then ends with "env steps to 95% held-out success" per method (the smallest
budget whose success is >= 95%, or "> the largest budget") and the ratio seeded / scratch (a bound
where scratch never gets there), and a figure of success against env steps is written beside the table
(``<name>_<tag>.png``; ``--from-json`` draws it for merged runs). Env steps are the learner's own (robots x updates); the recorded
demonstration transitions are listed beside them, not added. BC does not depend on the budget
(trained once per episode count; ``--no-bc`` skips it):

    python -m benchmarks.demonstrations --obs guided --demonstrators belief_planner --env rooms --episodes 0 200 \
        --n-maps 100 --nnql-updates 125 250 500 1000 2000 --n-envs 32 --demo-margin 0.05 --no-bc \
        --name demonstrations_guided_rooms_budget

``--no-safe-rule`` measures the learned network alone: every trained learner (NNQL, seeded or not, and
BC) runs without the safe-state rule (thesis §5.3.6) and, with ``--obs guided``, without the shield, in
training, in the held-out evaluation (the evaluating learners are built from the same configs) and
in the demonstrators' recording (so every demonstrated transition is trained on):

    python -m benchmarks.demonstrations --env thesis-250 --episodes 0 200 --n-maps 100 --no-bc --no-safe-rule \
        --nnql-updates 1000 2000 4000 8000 16000 32000 --n-envs 64 --name demonstrations_nosafe_thesis250_budget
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
    p.add_argument("--nnql-updates", type=int, nargs="+", default=[400],
                   help="NNQL update steps; several values: a budget sweep (every NNQL row trained at each)")
    p.add_argument("--target", type=float, default=0.95,
                   help="held-out success the sweep's 'env steps to target' summary asks for")
    p.add_argument("--no-bc", action="store_true", help="skip the behaviour-cloning rows")
    p.add_argument("--no-safe-rule", action="store_true",
                   help="train and evaluate every learner (and record the demonstrations) without the safe-state "
                        "rule and, with --obs guided, without the shield: the network alone is measured")
    p.add_argument("--from-json", nargs="+", default=None, metavar="JSON",
                   help="train nothing: merge the rows of these result files (e.g. two budget sweeps of one "
                        "setting) and write their table and summary under --name")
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
    if args.from_json:
        return merge_results(args, argv)
    if args.demonstrators is None:
        args.demonstrators = ["belief_planner"] if args.obs == "guided" else ["vi", "vi_noisy"]
    t_start = time.time()
    budgets = sorted(set(args.nnql_updates))
    nnql_cfg, bc_cfg = learner_configs(args)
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
        for b in budgets:
            add("nnql (scratch)", "-", 0, 0, "nnql", dataclasses.replace(nnql_cfg, num_updates=b))
    for demo in args.demonstrators if most > 0 else []:  # --episodes 0 alone: scratch only
        dcfg = dm.DemoConfig(profile=args.env, demonstrator=demo, episodes=most, seed=args.seed, epsilon=args.epsilon,
                             obs=args.obs, bearing=nnql_cfg.bearing, reward=nnql_cfg.reward,
                             progress_weight=nnql_cfg.progress_weight, safe_rule=nnql_cfg.safe_rule)
        if args.score_demonstrator:
            score_demonstrator(demo, dcfg)
        t0 = time.time()
        rec = dm.collect(dcfg, env, params)
        print(f"recorded: {dm.summary(rec)} in {time.time() - t0:.1f} s", flush=True)
        for n_ep in sorted(e for e in args.episodes if e > 0):
            d = rec.first(n_ep)
            path = dm.save(tmp / f"{demo}_{n_ep}.npz", d)
            n_tr = int(d.trained(nnql_cfg.safe_rule)["action"].shape[0])  # the transitions a learner trains on
            es = float(d.success.mean())
            if not args.no_bc:
                add("bc", demo, n_ep, n_tr, "bc", dataclasses.replace(bc_cfg, demos=str(path)), es)
            for b in budgets:
                add("nnql + demos", demo, n_ep, n_tr, "nnql",
                    dataclasses.replace(nnql_cfg, num_updates=b, demos=str(path), demo_ratio=args.demo_ratio,
                                        demo_margin=args.demo_margin), es)

    table, steps = render(rows, args, budgets, nnql_cfg.updates_per_step)
    paths = []
    if not args.no_save:
        meta = {"command": common.command("demonstrations", argv), "args": vars(args),
                "total_wall_s": round(time.time() - t_start, 1),
                "notes": [f"Total wall time {time.time() - t_start:.0f} s (compile included)."]}
        if steps is not None:
            meta["steps_to_target"] = steps
        paths = list(common.save_results(args.name, rows, meta, table))
        paths += budget_figure(rows, args, paths[-1])
    common.print_table(table, paths)


def learner_configs(args):
    """(NNQL config, BC config) of a run (NNQL at the sweep's smallest budget). With ``--no-safe-rule``
    both have the safe-state rule and the shield off; the evaluating learners are built from them too."""
    preset = train_py_defaults if args.obs == "guided" else reactive_defaults
    extra = {} if args.updates_per_step is None else {"updates_per_step": args.updates_per_step}
    rule = {"safe_rule": False, "shield": False} if args.no_safe_rule else {}
    nnql_cfg = preset(env=args.env, n_envs=args.n_envs, num_updates=min(args.nnql_updates), batch_size=256,
                      replay_capacity=50_000, learning_starts=256, maps_refresh_every=0, **extra, **rule)
    bc_cfg = bc.BCConfig(env=args.env, obs=args.obs, bearing=nnql_cfg.bearing, n_envs=8, num_updates=args.bc_updates,
                         reward=nnql_cfg.reward, progress_weight=nnql_cfg.progress_weight, hidden=nnql_cfg.hidden, **rule)
    return nnql_cfg, bc_cfg


def render(rows: list[dict], args, budgets: list[int], updates_per_step: int):
    """The markdown table of a run (and, for a budget sweep, its "env steps to target" summary)."""
    lines = [f"Held-out greedy success on {args.n_maps} `{args.env}` maps (95% Wilson interval) and SPL vs L8; "
             f"observation `{args.obs}` ({'generalist' if args.obs == 'guided' else 'reactive'} preset); "
             f"NNQL: {args.n_envs} robots x {' / '.join(map(str, budgets))} updates, {updates_per_step} SGD step(s) per "
             f"update (demo ratio {args.demo_ratio}, margin {args.demo_margin}); "
             + (f"BC: {args.bc_updates} SGD steps. " if any(r["method"] == "bc" for r in rows) else "no BC rows. ")
             + ("**No safe-state rule, no shield** (--no-safe-rule: the network alone, in training and evaluation); "
                "demonstrations: all transitions used." if getattr(args, "no_safe_rule", False)
                else "Demonstrations: non-safe transitions used."), "",
             "| method | demonstrator | demo episodes | demo transitions | expert success | env steps | held-out success "
             "| SPL (L8) | train wall s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        es = "-" if r["expert_success"] is None else f"{100 * r['expert_success']:.0f}%"
        lines.append(f"| {r['method']} | {r['demonstrator']} | {r['demo_episodes']} | {r['demo_transitions']} | {es} | "
                     f"{r['env_steps']} | {100 * r['heldout_success']:.1f}% [{100 * r['success_ci95'][0]:.1f}, "
                     f"{100 * r['success_ci95'][1]:.1f}] | {r['spl_l8']:.3f} | {r['train_wall_s_incl_compile']} |")
    steps = None
    if len(budgets) > 1:
        steps = steps_to_target(rows, args.target)
        lines += ["", *steps_table(steps, args.target, args.n_maps, args.env)]
    return "\n".join(lines), steps


def merge_results(args, argv=None):
    """``--from-json``: the rows of several result files of one setting (same env, observation, robots,
    held-out maps and seed), ordered by method then budget, as one table with the sweep's summary."""
    import json

    runs = [json.loads(Path(f).read_text()) for f in args.from_json]
    keys = ("env", "obs", "n_envs", "n_maps", "seed", "demo_ratio", "demo_margin", "updates_per_step")
    first = runs[0]["args"]
    for f, r in zip(args.from_json[1:], runs[1:]):
        diff = [k for k in keys if r["args"].get(k) != first.get(k)]
        if bool(r["args"].get("no_safe_rule")) != bool(first.get("no_safe_rule")):  # absent in older files: off
            diff.append("no_safe_rule")
        if diff:
            raise SystemExit(f"{f}: not the setting of {args.from_json[0]} ({', '.join(diff)} differ)")
    for k in (*keys, "bc_updates"):  # the runs' setting; --target and --name are this command's
        setattr(args, k, first.get(k, getattr(args, k)))
    args.no_safe_rule = bool(first.get("no_safe_rule"))
    seen, rows = set(), []
    order = {"nnql (scratch)": 0, "bc": 1, "nnql + demos": 2}
    for r in sorted((r for run in runs for r in run["rows"]),
                    key=lambda r: (r["demonstrator"], r["demo_episodes"], order.get(r["method"], 3), r["env_steps"])):
        k = (r["method"], r["demonstrator"], r["demo_episodes"], r["env_steps"])
        if k not in seen:  # a budget in two files: the first file's row
            seen.add(k)
            rows.append(r)
    budgets = sorted({r["updates"] for r in rows if r["env_steps"] > 0})
    preset = train_py_defaults if args.obs == "guided" else reactive_defaults
    ups = args.updates_per_step or preset().updates_per_step
    table, steps = render(rows, args, budgets, ups)
    walls = [run.get("total_wall_s", 0.0) for run in runs]
    paths = []
    if not args.no_save:
        meta = {"command": common.command("demonstrations", argv), "args": vars(args),
                "sources": [{"file": f, "command": r.get("command"), "total_wall_s": r.get("total_wall_s")}
                            for f, r in zip(args.from_json, runs)],
                "total_wall_s": round(sum(walls), 1),
                "notes": [f"Rows merged from {len(runs)} runs: " + "; ".join(f"`{r.get('command')}` ({w:.0f} s)"
                                                                           for r, w in zip(runs, walls))
                          + f"; {sum(walls):.0f} s of wall time in all (compile included). The machine line "
                            "describes the merge's time, the runs' own are in their files."]}
        if steps is not None:
            meta["steps_to_target"] = steps
        paths = list(common.save_results(args.name, rows, meta, table))
        paths += budget_figure(rows, args, paths[-1])
    common.print_table(table, paths)


def budget_figure(rows: list[dict], args, md_path: str) -> list[str]:
    """The sweep's figure beside its table (``<name>_<tag>.png``): held-out success against the
    learner's env steps (log scale), one line per NNQL method (scratch; seeded per demonstrator and
    episode count). Nothing for a single budget (the table says it all)."""
    from jaxnav import viewer

    budgets = sorted({r["env_steps"] for r in rows if r["env_steps"] > 0})
    if len(budgets) < 2:
        return []
    series: dict[str, list] = {}
    for r in rows:
        if r["env_steps"] > 0:
            name = r["method"] if r["demo_episodes"] == 0 else f"{r['method']}: {r['demo_episodes']} {r['demonstrator']} episodes"
            series.setdefault(name, [np.nan] * len(budgets))[budgets.index(r["env_steps"])] = 100 * r["heldout_success"]
    rule = ", no safe-state rule" if getattr(args, "no_safe_rule", False) else ""
    path = str(Path(md_path).with_suffix(".png"))
    viewer.plot_curves_png(path, np.log10(budgets), series, "env steps (log10; the learner's own)",
                           "held-out success (%)",
                           title=f"demonstrations or not: {args.env}, {args.obs}{rule}, {args.n_maps} maps")
    return [path]


def steps_to_target(rows: list[dict], target: float = 0.95) -> list[dict]:
    """Per NNQL method (scratch; seeded per demonstrator and episode count) of a budget sweep, two
    readings of "env steps to ``target`` held-out success": ``first`` (the smallest budget whose success
    is >= target) and ``stays`` (the smallest budget from which every larger swept budget is >= target;
    success need not rise with the budget), None where no budget qualifies; and for each the ratio to
    scratch's (``*_ratio``, with ``*_bound`` '=' or '<': '<' where scratch never qualified, so the given
    ratio, against scratch's largest budget, bounds the true one from above; None where unknown)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["env_steps"] > 0:
            groups.setdefault((r["method"], r["demonstrator"], r["demo_episodes"]), []).append(r)
    out = []
    for (method, demo, n_ep), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["env_steps"])
        ok = [r["heldout_success"] >= target for r in rs]
        first = next((i for i, o in enumerate(ok) if o), None)
        stays = next((i for i in range(len(rs)) if all(ok[i:])), None)
        out.append({"method": method, "demonstrator": demo, "demo_episodes": n_ep,
                    "demo_transitions": rs[0]["demo_transitions"],
                    "budgets_env_steps": [r["env_steps"] for r in rs],
                    "success": [r["heldout_success"] for r in rs],
                    "first": None if first is None else rs[first]["env_steps"],
                    "stays": None if stays is None else rs[stays]["env_steps"],
                    "largest_env_steps": rs[-1]["env_steps"]})
    scratch = next((s for s in out if s["demo_episodes"] == 0), None)
    for s in out:
        for k in ("first", "stays"):
            s[f"{k}_ratio"], s[f"{k}_bound"] = None, None
            if scratch is None or s is scratch or s[k] is None:
                continue
            if scratch[k] is not None:
                s[f"{k}_ratio"], s[f"{k}_bound"] = s[k] / scratch[k], "="
            else:  # scratch needs more than its largest budget
                s[f"{k}_ratio"], s[f"{k}_bound"] = s[k] / scratch["largest_env_steps"], "<"
    return out


def steps_table(steps: list[dict], target: float, n_maps: int, env: str) -> list[str]:
    """The markdown lines of ``steps_to_target``'s summary."""
    pct = f"{100 * target:.0f}%"
    lines = [f"Env steps to {pct} held-out success ({n_maps} `{env}` maps; each budget a run of its own; the learner's "
             f"own env steps, demonstrations not counted). 'first': the smallest budget reaching {pct}; 'stays': the "
             f"smallest from which every larger swept budget reaches it; '> N': none of them (N the largest budget):", "",
             f"| method | demonstrator | demo episodes | demo transitions | success per budget (env steps) "
             f"| first >= {pct} | stays >= {pct} | ratio to scratch (first) | ratio to scratch (stays) |",
             "|---|---|---|---|---|---|---|---|---|"]

    def steps_of(s, k):
        return f"> {s['largest_env_steps']:,}" if s[k] is None else f"{s[k]:,}"

    def ratio_of(s, k):
        if s[f"{k}_bound"] is None:
            return "-"
        return ("" if s[f"{k}_bound"] == "=" else "< ") + f"{s[f'{k}_ratio']:.3f}"

    for s in steps:
        per = ", ".join(f"{100 * x:.0f}% ({e:,})" for e, x in zip(s["budgets_env_steps"], s["success"]))
        lines.append(f"| {s['method']} | {s['demonstrator']} | {s['demo_episodes']} | {s['demo_transitions']} | {per} "
                     f"| {steps_of(s, 'first')} | {steps_of(s, 'stays')} | {ratio_of(s, 'first')} "
                     f"| {ratio_of(s, 'stays')} |")
    return lines


def _train(lrn, key):
    from jaxnav.learners.common import run_chunks

    return run_chunks(lrn, lrn.init(key), lrn.config.num_updates)


if __name__ == "__main__":
    main()
