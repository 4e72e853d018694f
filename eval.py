"""Evaluate a trained run: ``python eval.py runs/<run-name>`` (or ``--checkpoint DIR --step K``).

Runs the greedy policy (thesis Alg. 5.5, with the safe-state rule) on a seeded held-out set of
maps drawn apart from the training maps, and on the thesis scenario (start (10, 10), goal
(240, 240), round trip). Reports success/collision/timeout rates with 95% confidence intervals,
path length, SPL against the exact grid shortest path, steps and energy; writes report.md,
eval.json and a Fig. 5.2-style picture of paths on four maps into ``<run>/eval/``.
A missing, partial, corrupt (array checksums are verified) or incompatible checkpoint exits with
status 2 and one line saying which and why; ``--fallback`` evaluates the latest earlier step that
verifies instead. eval.json is strict JSON: a statistic without a value is null, with a note why.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import tyro


@dataclass(frozen=True)
class Args:
    """Evaluate a jaxnav checkpoint on held-out maps (thesis Alg. 5.5)."""

    run: Optional[Path] = None
    """run folder written by train.py (positional)"""
    checkpoint: Optional[Path] = None
    """checkpoint folder (default RUN/checkpoints); the run config is read from its parent"""
    step: Optional[int] = None
    """checkpoint step to load (default: the latest complete one)"""
    n_maps: int = 1000
    """held-out maps"""
    seed: int = 0
    """seed of the held-out map set"""
    round_trip: bool = True
    """also evaluate the thesis scenario as a round trip (goal, then back to the start)"""
    batch: int = 1000
    """maps evaluated per jitted call"""
    out: Optional[Path] = None
    """output folder (default RUN/eval)"""
    fallback: bool = False
    """if the checkpoint fails verification (corrupt data), evaluate the latest earlier step that passes"""


def fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def explain(res: dict) -> dict:
    """Add the reason beside each statistic that has no value (strict JSON writes null + the note)."""
    reasons = {}
    if res["success"]["count"] == 0:
        for k in ("path_length_successful", "steps_successful", "energy_successful"):
            reasons[k] = "no successful episode"
    if res["spl"].get("maps_with_optimum", 1) == 0:
        reasons["spl"] = reasons["optimal_length"] = "no map with a finite optimal path (goal unreachable)"
    for k, why in reasons.items():
        stat = res.get(k)
        if isinstance(stat, dict):
            if not _finite(stat.get("mean")):
                stat.setdefault("mean_note", why)
            if not all(_finite(v) for v in stat.get("ci95", [])):
                stat.setdefault("ci95_note", why)
    return res


def _num(x, fmt=".3f") -> str:
    return format(x, fmt) if _finite(x) else "n/a"


def main(argv=None) -> int:
    """The CLI: every error is one line ``error: ...`` on stderr with exit status 2 (an unexpected
    exception too; ``JAXNAV_TRACEBACK=1`` shows its traceback instead)."""
    try:
        return _main(argv)
    except Exception as e:
        if os.environ.get("JAXNAV_TRACEBACK"):
            raise
        first = (str(e).strip().splitlines() or [""])[0][:300]
        return fail(f"{type(e).__name__}: {first} (JAXNAV_TRACEBACK=1 shows the traceback)")


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        argv = ["--run", argv[0]] + argv[1:]
    args = tyro.cli(Args, args=argv)
    if args.run is None and args.checkpoint is None:
        return fail("give a run folder (python eval.py runs/NAME) or --checkpoint DIR")
    if args.n_maps < 1 or args.batch < 1:
        return fail(f"--n-maps={args.n_maps}, --batch={args.batch}: allowed values are integers >= 1")

    import jax

    from jaxnav import evaluation, viewer
    from jaxnav.run import checkpoint, files, trainer

    checkpoint.quiet()
    ckpt_dir = args.checkpoint or args.run / "checkpoints"
    run_dir = args.run or Path(ckpt_dir).parent
    cfg_file = run_dir / "config.json"
    if not Path(ckpt_dir).exists():
        return fail(f"missing checkpoint: no folder {ckpt_dir}")
    try:
        try:
            step, meta = checkpoint.read_meta(ckpt_dir, args.step)
        except checkpoint.CheckpointError:
            if not args.fallback:
                raise
            step, meta = args.step, {}  # this step's metadata is the corrupt part: the config comes from the run
        algo_name = meta.get("algo")
        config = meta.get("config")
        if (config is None or algo_name is None) and cfg_file.exists():
            saved = files.read_json(cfg_file, "run config")
            algo_name, config = algo_name or saved.get("algo"), config or saved.get("config")
        if algo_name is None or config is None:
            return fail(f"checkpoint {ckpt_dir} names no algorithm or config and there is no {cfg_file}")
        algo = trainer.make_algo(algo_name, config)
        rs, meta = checkpoint.restore(ckpt_dir, trainer.abstract_state(algo), step, fallback=args.fallback)
        step = int(meta["step"])
    except (checkpoint.CheckpointError, ValueError, TypeError, OSError) as e:
        return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    out_dir = args.out or run_dir / "eval"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return fail(f"--out={out_dir}: cannot create the output folder ({e.strerror or e})")
    env, params = algo.env, algo.env_params
    policy = algo.policy(rs.params)
    print(f"loaded {algo_name} checkpoint step {step} ({meta.get('env_steps', '?')} env steps) from {ckpt_dir}")

    report = {"algo": algo_name, "checkpoint": str(ckpt_dir), "step": step, "env_steps": meta.get("env_steps"),
              "env": algo.config.env, "heldout_seed": args.seed, "n_maps": args.n_maps, "device": str(jax.devices()[0])}
    scenarios = [("heldout", params)]
    if args.round_trip:
        scenarios.append(("thesis_round_trip", params.replace(round_trip=True, max_steps=2 * params.max_steps)))
    figure_maps = None
    for name, p in scenarios:
        t0 = time.time()
        keys = evaluation.heldout_keys(args.seed, args.n_maps)
        res, first = evaluation.evaluate_policy(env, p, policy, keys, args.batch, record=4)
        if name == "heldout":
            figure_maps = first
        res["wall_time_s"] = time.time() - t0
        report[name] = explain(res)
        print(f"{name}: success {res['success']['rate']:.3f} {res['success']['ci95']}, collision "
              f"{res['collision']['rate']:.3f}, timeout {res['timeout']['rate']:.3f}, SPL {_num(res['spl']['mean'])} "
              f"({res['wall_time_s']:.1f} s)")
    try:
        files.write_json(out_dir / "eval.json", report)
        maps, traj, o4 = figure_maps
        panels = []
        for i in range(min(4, args.n_maps, len(o4["steps"]))):
            m = jax.tree.map(lambda x: x[i], maps)
            n = int(o4["steps"][i]) + 1
            status = "success" if o4["success"][i] else ("collision" if o4["collision"][i] else "timeout")
            panels.append({"m": m, "paths": [(traj[i, :n], "tab:blue", f"{algo_name} ({status})")],
                           "title": f"held-out map {i}"})
        viewer.render_grid_png(out_dir / "fig5_2_paths.png", panels, params.resolution,
                               title=f"Fig. 5.2: greedy {algo_name} paths on {len(panels)} held-out maps")
        write_report(out_dir / "report.md", report)
    except OSError as e:
        return fail(f"cannot write the evaluation into {out_dir}: {e.strerror or e}")
    print(f"wrote {out_dir / 'report.md'}, {out_dir / 'eval.json'}, {out_dir / 'fig5_2_paths.png'}")
    return 0


def write_report(path, r: dict) -> None:
    def pct(x):
        lo, hi = x["ci95"]
        return f"{100 * x['rate']:.1f}% [{_num(100 * lo, '.1f')}, {_num(100 * hi, '.1f')}]"

    def mean(x):
        if not _finite(x.get("mean")):
            return f"n/a ({x.get('mean_note', 'no value')})"
        return f"{x['mean']:.3f} [{_num(x['ci95'][0])}, {_num(x['ci95'][1])}]"

    lines = [f"# Evaluation of {r['algo']} ({r['env']}), checkpoint step {r['step']}", "",
             f"Checkpoint: `{r['checkpoint']}` ({r['env_steps']} env steps). Held-out seed {r['heldout_seed']}, "
             f"{r['n_maps']} maps drawn apart from the training maps. Device: {r['device']}.", "",
             "| scenario | success | collision | timeout | SPL | path length (m) | optimal (m) | steps | energy |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in ("heldout", "thesis_round_trip"):
        if name in r:
            s = r[name]
            lines.append(f"| {name} | {pct(s['success'])} | {pct(s['collision'])} | {pct(s['timeout'])} | "
                         f"{mean(s['spl'])} | {mean(s['path_length_successful'])} | {mean(s['optimal_length'])} | "
                         f"{mean(s['steps_successful'])} | {mean(s['energy_successful'])} |")
    lines += ["", "Rates: 95% Wilson intervals; means: 95% normal intervals. Path length, steps and energy are over "
              "successful episodes; SPL = success × L* / max(L, L*) with L* value iteration's optimal 8-connected "
              "path on the grid grown by the robot radius (doubled for the round trip).", "",
              "![paths](fig5_2_paths.png)", ""]
    Path(path).write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
