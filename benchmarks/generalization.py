"""Generalization to map families a policy was not trained on (issue 12): every method on the
same held-out maps of every family — success, collisions, timeouts, SPL against the exact
optimum L* and path length over L* — for a trained checkpoint (``--run``, e.g. the default
``python train.py``), the belief planner (a map built from its own rays), the IR wall follower
and the value-iteration oracle (which sees the whole map).

``python -m benchmarks.generalization --run runs/<name> [runs/<other> ...] --maps 100``
(``--variant '' shield=false`` adds evaluation-time ablations of each run).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks import common

FAMILIES = ("thesis-250", "thesis-250-dynamic", "halls", "maze", "rooms", "traps", "serpentine", "clutter",
            "rooms-250", "traps-250", "serpentine-250", "clutter-250")


def parse_variant(text: str) -> dict:
    """'shield=false,obs=reactive' -> {'shield': False, 'obs': 'reactive'} (bools, ints, floats, strings)."""
    out = {}
    for item in filter(None, text.split(",")):
        if "=" not in item:
            raise ValueError(f"--variant {text!r}: items are KEY=VALUE")
        k, v = item.split("=", 1)
        low = v.lower()
        if low in ("true", "false"):
            out[k] = low == "true"
        else:
            try:
                out[k] = int(v)
            except ValueError:
                try:
                    out[k] = float(v)
                except ValueError:
                    out[k] = v
    return out


def learner_result(meta: dict, net, family: str, keys, spl: bool = True, variant: str = "") -> dict:
    """``evaluation.evaluate_policy``'s summary of a trained network (``checkpoint.restore_params``)
    on ``family``'s held-out maps ``keys``, one batch, with the run's config and ``variant``."""
    from jaxnav import evaluation
    from jaxnav.run.build import make_learner

    algo = make_learner(meta["algo"], dict(meta["config"], env=family, **parse_variant(variant)))
    return evaluation.evaluate_policy(algo.env, algo.env_params, algo.policy(net), keys, keys.shape[0], spl=spl)[0]


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.generalization", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, nargs="*", default=[],
                   help="train.py run folders whose latest checkpoints are evaluated (method 'learner')")
    p.add_argument("--step", type=int, default=None,
                   help="checkpoint step of every --run (default: the latest complete one)")
    p.add_argument("--variant", nargs="*", default=[""],
                   help="evaluation-time config overrides of each run, one row each: '' (as trained), "
                        "'shield=false', 'obs=reactive,shield=false', ... (the ablations)")
    p.add_argument("--families", nargs="+", default=list(FAMILIES))
    p.add_argument("--methods", nargs="+", default=["learner", "belief_planner", "thermal", "value_iteration"])
    p.add_argument("--maps", type=int, default=100, help="held-out maps per family")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-spl", nargs="*", default=["clutter-250"],
                   help="families whose exact optimum L* is skipped (SPL column empty; SPL against L8 kept): "
                        "clutter-250's visibility graph takes ~80 s a map on the host")
    common.add_output_args(p, "generalization", "smoke test: small profile, 2 maps, no files unless --save")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        args.families, args.maps = ["small"], 2

    import jaxnav
    from jaxnav import evaluation
    from jaxnav.planners import navigators
    from jaxnav.run import checkpoint, trainer
    from jaxnav.run.build import make_learner

    trained = []
    for run in args.run if "learner" in args.methods else []:
        step, meta = checkpoint.read_meta(run / "checkpoints", args.step)
        algo0 = make_learner(meta["algo"], meta["config"])
        net, _ = checkpoint.restore_params(run / "checkpoints", trainer.abstract_state(algo0), step)
        trained.append((meta, net))
    learners = [(meta, net, v) for meta, net in trained for v in args.variant]
    rows = []
    for fam in args.families:
        env, params = jaxnav.make(fam)
        keys = evaluation.heldout_keys(args.seed, args.maps)
        spl = fam not in args.no_spl
        todo = [(m, None) for m in args.methods if m != "learner"]
        if "learner" in args.methods:
            todo = [("learner", lv) for lv in learners] + todo
        for method, lv in todo:
            t0 = time.time()
            if method == "learner":
                meta, net, variant = lv
                res = learner_result(meta, net, fam, keys, spl, variant)
                obs = meta["config"].get("obs", "reactive")
                name = (f"{meta['algo']} {obs} (trained on {meta['config']['env']}"
                        + (f", step {meta['step']}" if args.step is not None else "") + ")"
                        + (f" [{variant}]" if variant else ""))
            elif method in navigators.NAVIGATORS:
                nav_env, pol = navigators.make(method, env, params)
                res, _ = evaluation.evaluate_policy(nav_env, params, pol, keys, args.maps, spl=spl)
                name = "value_iteration (sees the map)" if method == "value_iteration" else method
            else:
                raise ValueError(f"--methods {method!r}: allowed values are learner, "
                                 + ", ".join(navigators.NAVIGATORS))
            ratio = (res["path_length_successful"]["mean"] / res["optimal_length"]["mean"]
                     if res["success"]["count"] and spl else float("nan"))
            row = {"family": fam, "method": name, "maps": args.maps, "max_steps": int(params.max_steps),
                   "success": res["success"]["rate"], "success_ci95": res["success"]["ci95"],
                   "collision": res["collision"]["rate"], "timeout": res["timeout"]["rate"],
                   "spl": res["spl"]["mean"] if spl else float("nan"), "spl_l8": res["spl_l8"]["mean"],
                   "path_over_optimum": ratio, "shorter_than_optimum": res["shorter_than_optimum"],
                   "wall_s": round(time.time() - t0, 1)}
            rows.append(row)
            print(f"{fam:12s} {name:40s} success {100 * row['success']:5.1f}%  collision {100 * row['collision']:5.1f}%  "
                  f"SPL {row['spl']:.3f}  ({row['wall_s']} s)", flush=True)
        if common.wants_files(args) and fam != args.families[-1]:
            _save(args, argv, rows, quiet=True)  # after every family: a run cut short keeps what it measured
    return _save(args, argv, rows)


def _save(args, argv, rows, quiet: bool = False):
    lines = ["| family | max_steps | method | success | collision | timeout | SPL | SPL (L8) | path / L* | paths < L* |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_ci95"]
        lines.append(f"| {r['family']} | {r['max_steps']} | {r['method']} | {100 * r['success']:.1f}% [{100 * lo:.1f}, "
                     f"{100 * hi:.1f}] | {100 * r['collision']:.1f}% | {100 * r['timeout']:.1f}% | {r['spl']:.3f} | {r['spl_l8']:.3f} | "
                     f"{r['path_over_optimum']:.2f} | {r['shorter_than_optimum']} |")
    table = "\n".join(lines)
    if not quiet:
        print(table)
    if common.wants_files(args):
        meta = {"command": common.command("generalization", argv), "machine": common.describe(),
                "loadavg_at_end": common.loadavg(),
                "notes": [f"{args.maps} held-out maps per family (`evaluation.heldout_keys({args.seed})`), one episode "
                          "each; each family's own max_steps; SPL against the exact optimum L*; path / L* over "
                          "successful episodes (mean path / mean L*)."]}
        saved = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
        if not quiet:
            print(saved)
    return rows


if __name__ == "__main__":
    main()
