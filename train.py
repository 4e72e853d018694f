"""Train a jaxnav learner: ``python train.py`` (NNQL on the thesis profile, CPU, ~1 minute).

Writes ``runs/<run-name>/``: config.json, metrics.jsonl, Orbax checkpoints, Fig. 5.3/5.4 plots.
``--resume runs/<run-name>`` continues from the latest checkpoint; Ctrl-C saves one first.
Every option: ``python train.py --help``.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import tyro

from jaxnav.algos.nnql import NNQLConfig, train_py_defaults


@dataclass(frozen=True)
class Args:
    """Train NNQL (thesis Alg. 5.4) on N parallel robots and maps; see README.md."""

    nnql: NNQLConfig = field(default_factory=train_py_defaults)
    """the learner's hyper-parameters"""
    algo: Literal["nnql"] = "nnql"
    """learner to train"""
    seed: int = 0
    """PRNG seed of the run (maps, network init, exploration)"""
    run_name: Optional[str] = None
    """folder name under --runs-dir (default {env}__{algo}__{seed}__{time})"""
    runs_dir: Path = Path("runs")
    """where run folders go"""
    resume: Optional[Path] = None
    """continue the run in this folder from its latest checkpoint (other options are taken from it)"""
    chunk: int = 250
    """update steps per jitted chunk (progress, metrics and checkpoint granularity)"""
    checkpoint_every: int = 4
    """chunks between checkpoints (the last chunk is always saved)"""
    progress: bool = True
    """show the progress bar"""


def main(argv=None) -> int:
    args = tyro.cli(Args, args=argv)
    from jaxnav.run import checkpoint, trainer

    if args.chunk < 1:
        print(f"error: --chunk={args.chunk}: allowed values are integers >= 1", file=sys.stderr)
        return 2
    if args.checkpoint_every < 1:
        print(f"error: --checkpoint-every={args.checkpoint_every}: allowed values are integers >= 1", file=sys.stderr)
        return 2
    try:
        args.nnql.validate()
    except ValueError as e:
        print(f"error: {e}".replace("--", "--nnql."), file=sys.stderr)
        return 2
    if args.resume is not None:
        run_dir = args.resume
    else:
        name = args.run_name or f"{args.nnql.env.replace(':', '_').replace('/', '_')}__{args.algo}__{args.seed}__{int(time.time())}"
        run_dir = args.runs_dir / name
    try:
        t0 = time.time()
        trainer.train(run_dir, args.algo, dataclasses.asdict(args.nnql), args.seed, chunk=args.chunk,
                      checkpoint_every=args.checkpoint_every, resume=args.resume is not None, progress=args.progress)
    except checkpoint.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"resume with: python train.py --resume {run_dir}", file=sys.stderr)
        return 130
    print(f"trained in {time.time() - t0:.1f} s -> {run_dir}\nevaluate with: python eval.py {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
