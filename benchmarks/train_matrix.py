"""Train family x test family (issue 16 item 6): NNQL with the reactive observation (the thesis's
navigator, ``--preset reactive``) and with the guided one (the generalist's settings), each trained
on one family (or ``mixed``) and evaluated on held-out maps of every test family.

Every cell: success rate, collision rate and SPL against the exact optimum L* on the same held-out
maps (``evaluation.heldout_keys``), one episode per map, each family's own max_steps. A table and a
heat map of success (and SPL) are saved. Training runs go to ``--runs-dir`` and are reused when
their last checkpoint is there (``--retrain`` trains again).

    python -m benchmarks.train_matrix                       # defaults below (CPU: ~1 h)
    python -m benchmarks.train_matrix --quick               # smoke test: small, one update step, no files
    python -m benchmarks.train_matrix --quick --train scene:scenes/tiny.txt --test scene:scenes/tiny.txt  # fixed scene

The training budget is one knob for all cells (``--n-envs`` x ``--num-updates``): the matrix compares
what each observation learns from a family at equal cost, not each learner at its best.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks import common

TRAIN = ("thesis-250", "halls", "rooms", "traps", "mixed")
TEST = ("thesis-250", "thesis-250-dynamic", "halls", "maze", "rooms", "traps", "serpentine", "clutter")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.train_matrix",
                                description="NNQL trained on one family, evaluated on every family.")
    p.add_argument("--obs", nargs="+", default=["reactive", "guided"], choices=["reactive", "guided"])
    p.add_argument("--train", nargs="+", default=None,
                   help=f"training families (profiles; default {' '.join(TRAIN)}; --quick: small)")
    p.add_argument("--test", nargs="+", default=None,
                   help=f"test families (profiles; default {' '.join(TEST)}; --quick: small)")
    p.add_argument("--maps", type=int, default=50, help="held-out maps per test family")
    p.add_argument("--n-envs", type=int, default=512)
    p.add_argument("--num-updates", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs-dir", type=Path, default=Path("runs/train_matrix"))
    p.add_argument("--retrain", action="store_true", help="train again even where a finished run exists")
    common.add_output_args(p, "train_matrix", "smoke test: small profile (unless --train / --test), 2 maps, toy "
                                              "training (16 robots, one update step), no files unless --save")
    return p.parse_args(argv)


def config_for(obs: str, family: str, n_envs: int, num_updates: int) -> dict:
    """The NNQL config of one matrix row: the reactive preset or the generalist's, on ``family``."""
    from jaxnav.learners import nnql

    base = nnql.GENERALIST if obs == "guided" else nnql.REACTIVE
    return dict(base, env=family, n_envs=n_envs, num_updates=num_updates,
                maps_refresh_every=min(base["maps_refresh_every"], max(num_updates // 2, 1)))


def trained(run_dir: Path, obs: str, family: str, args):
    """(meta, network) of the run in ``run_dir``, trained first unless its last checkpoint exists."""
    from jaxnav.run import checkpoint, trainer
    from jaxnav.run.build import make_learner

    cfg = config_for(obs, family, args.n_envs, args.num_updates)
    done = False
    if not args.retrain and (run_dir / "checkpoints").is_dir():
        try:
            step, meta = checkpoint.read_meta(run_dir / "checkpoints", None)
            done = step == args.num_updates and meta["config"] == {**meta["config"], **cfg}
        except (OSError, ValueError, KeyError):
            done = False
    t0 = time.time()
    if not done:
        trainer.train(run_dir, "nnql", cfg, args.seed, chunk=min(250, args.num_updates), progress=False, plots=False,
                      overwrite=True)
    step, meta = checkpoint.read_meta(run_dir / "checkpoints", None)
    net, _ = checkpoint.restore_params(run_dir / "checkpoints", trainer.abstract_state(make_learner("nnql", meta["config"])),
                                       step)
    return meta, net, (time.time() - t0 if not done else float("nan"))


def heat_map(rows, obs_list, train, test, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(obs_list), figsize=(1.0 + 1.1 * len(test) * len(obs_list), 1.2 + 0.55 * len(train)),
                             squeeze=False)
    for ax, obs in zip(axes[0], obs_list):
        z = np.full((len(train), len(test)), np.nan)
        spl = np.full_like(z, np.nan)
        for r in rows:
            if r["obs"] == obs:
                z[train.index(r["train"]), test.index(r["test"])] = 100 * r["success"]
                spl[train.index(r["train"]), test.index(r["test"])] = r["spl"]
        ax.imshow(z, vmin=0, vmax=100, cmap="viridis", aspect="auto")
        for i in range(len(train)):
            for j in range(len(test)):
                if np.isfinite(z[i, j]):
                    ax.text(j, i, f"{z[i, j]:.0f}%\n{spl[i, j]:.2f}", ha="center", va="center", fontsize=7,
                            color="white" if z[i, j] < 60 else "black")
        ax.set_xticks(range(len(test)), test, rotation=40, ha="right", fontsize=8)
        ax.set_yticks(range(len(train)), train, fontsize=8)
        ax.set_xlabel("test family")
        ax.set_ylabel("trained on")
        ax.set_title(f"NNQL, {obs} observation: success (SPL)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    args = parse_args(argv)
    if args.quick:
        # One update step: one chunk and no map refresh, so the toy training compiles the least.
        args.train, args.test = args.train or ["small"], args.test or ["small"]
        args.maps, args.n_envs, args.num_updates = 2, 16, 1
    args.train, args.test = args.train or list(TRAIN), args.test or list(TEST)
    from jaxnav import evaluation
    from benchmarks.generalization import learner_result

    rows = []
    for obs in args.obs:
        for fam in args.train:
            meta, net, train_s = trained(args.runs_dir / f"{obs}_{fam}", obs, fam, args)
            for test in args.test:
                t0 = time.time()
                spl = test != "clutter-250"
                res = learner_result(meta, net, test, evaluation.heldout_keys(args.seed, args.maps), spl)
                rows.append({"obs": obs, "train": fam, "test": test, "maps": args.maps,
                             "success": res["success"]["rate"], "success_ci95": res["success"]["ci95"],
                             "collision": res["collision"]["rate"], "timeout": res["timeout"]["rate"],
                             "spl": res["spl"]["mean"] if spl else float("nan"), "train_s": train_s,
                             "eval_s": round(time.time() - t0, 1)})
                print(f"{obs:8s} trained on {fam:12s} -> {test:18s} success {100 * rows[-1]['success']:5.1f}%  "
                      f"collision {100 * rows[-1]['collision']:5.1f}%  SPL {rows[-1]['spl']:.3f}", flush=True)
    lines = ["| observation | trained on | " + " | ".join(args.test) + " |", "|---|---|" + "---:|" * len(args.test)]
    for obs in args.obs:
        for fam in args.train:
            cells = {r["test"]: r for r in rows if r["obs"] == obs and r["train"] == fam}
            lines.append(f"| {obs} | {fam} | " + " | ".join(
                f"{100 * cells[t]['success']:.0f}% ({100 * cells[t]['collision']:.0f}%) {cells[t]['spl']:.2f}"
                for t in args.test) + " |")
    table = "\n".join(lines)
    print(table)
    if common.wants_files(args):
        meta = {"command": common.command("train_matrix", argv), "machine": common.describe(),
                "notes": [f"Cells: success (collisions) SPL on {args.maps} held-out maps of the test family "
                          f"(`evaluation.heldout_keys({args.seed})`). Every row trained with NNQL, {args.n_envs} robots x "
                          f"{args.num_updates} update steps, seed {args.seed}: 'reactive' = `--preset reactive`'s settings "
                          "(eq. 5.13's 20 values toward the goal), 'guided' = `python train.py`'s (the belief route's "
                          "waypoint, its bearing, the shield), each on the row's family."]}
        paths = common.save_results(args.name, rows, meta, table, results_dir=args.results_dir)
        png = Path(paths[1]).with_suffix(".png")
        heat_map(rows, args.obs, args.train, args.test, png)
        print("wrote", *paths, png)
    return rows


if __name__ == "__main__":
    main()
