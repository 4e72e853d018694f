"""Training curves where RL users look (issue 21): ``train.py --log tensorboard`` or ``--log wandb``.

A logger receives every metrics row that ``metrics.jsonl`` receives (``trainer._chunk_row``) and
writes its numeric values as scalars named as in metrics.jsonl (``success_rate``, ``loss``,
``explore``, ``env_steps``, ...) at step ``update``; a value without a number (``null``: no
episode ended in the chunk) is left out, as a plot would. metrics.jsonl stays the record; the
loggers are optional extras:

- ``tensorboard``: ``tensorboardX`` (``pip install -e ".[log]"``), event files in ``RUN/tensorboard/``
  (``tensorboard --logdir runs``). A resumed run purges the events after its checkpoint, as
  metrics.jsonl is truncated there.
- ``wandb``: Weights & Biases (``pip install -e ".[wandb]"``), offline by default (files in
  ``RUN/wandb/``; ``wandb sync`` uploads them) unless ``WANDB_MODE`` is set; a resumed run continues
  the same wandb run (its id is kept in ``RUN/wandb/jaxnav_run_id``).
"""
from __future__ import annotations

import importlib.util
import math
import os
import uuid
from pathlib import Path

LOG_KINDS = ("none", "tensorboard", "wandb")
# kind -> (module it needs, the pyproject extra that installs it, pip requirement)
NEEDS = {"tensorboard": ("tensorboardX", "log", "tensorboardX>=2.6"), "wandb": ("wandb", "wandb", "wandb>=0.17")}


class LoggerUnavailable(ValueError):
    """``--log KIND`` names a logger whose package is not installed (or no logger at all)."""


def check(kind: str) -> None:
    """Refuse an unknown ``kind`` or one whose package is missing, with the flag and what to install."""
    if kind not in LOG_KINDS:
        raise LoggerUnavailable(f"--log={kind!r}: allowed values are {', '.join(map(repr, LOG_KINDS))}")
    if kind == "none":
        return
    module, extra, req = NEEDS[kind]
    if importlib.util.find_spec(module) is None:
        raise LoggerUnavailable(f"--log {kind} needs the package {module}, which is not installed: "
                                f"pip install -e \".[{extra}]\" (or pip install \"{req}\")")


def scalars(row: dict) -> dict:
    """The finite numbers of a metrics row, by name, without its step (``update``)."""
    return {k: float(v) for k, v in row.items()
            if k != "update" and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)}


class NullLogger:
    """``--log none``: metrics.jsonl only."""

    def log(self, row: dict) -> None:
        pass

    def close(self) -> None:
        pass


class TensorBoardLogger:
    """Scalars into ``RUN/tensorboard/`` (tensorboardX event files)."""

    def __init__(self, run_dir: Path, resume_from: int | None = None):
        from tensorboardX import SummaryWriter

        # purge_step: a resumed run drops the events logged after its checkpoint (replayed now).
        self.writer = SummaryWriter(logdir=str(Path(run_dir) / "tensorboard"),
                                    purge_step=None if resume_from is None else resume_from + 1)

    def log(self, row: dict) -> None:
        for name, value in scalars(row).items():
            self.writer.add_scalar(name, value, global_step=int(row["update"]))
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class WandbLogger:
    """Scalars into a Weights & Biases run (offline unless ``WANDB_MODE`` says otherwise)."""

    def __init__(self, run_dir: Path, config: dict, resume: bool):
        import wandb

        run_dir = Path(run_dir)
        id_file = run_dir / "wandb" / "jaxnav_run_id"
        id_file.parent.mkdir(parents=True, exist_ok=True)
        run_id = id_file.read_text().strip() if resume and id_file.exists() else uuid.uuid4().hex[:12]
        id_file.write_text(run_id)
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "jaxnav"), name=run_dir.name, id=run_id,
                              dir=str(run_dir), config=config, resume="allow",
                              mode=os.environ.get("WANDB_MODE", "offline"))

    def log(self, row: dict) -> None:
        self.run.log(scalars(row), step=int(row["update"]))

    def close(self) -> None:
        self.run.finish()


def make(kind: str, run_dir, config: dict | None = None, resume_from: int | None = None):
    """The logger of ``--log kind`` for ``run_dir`` (``resume_from``: the update a resumed run restarts
    from). Raises ``LoggerUnavailable`` (``check``) first."""
    check(kind)
    if kind == "tensorboard":
        return TensorBoardLogger(run_dir, resume_from)
    if kind == "wandb":
        return WandbLogger(run_dir, config or {}, resume_from is not None)
    return NullLogger()
