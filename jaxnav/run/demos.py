"""Demonstrations from a config alone (the drivers' half of ``jaxnav.demos``): the env its options
name (``run.build.make_env``), the restored learner of ``demonstrator='checkpoint'``, and the CLI
``python -m jaxnav.demos`` (``jaxnav/demos/__main__.py`` calls ``main``)."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from jaxnav import demos as dm
from jaxnav.env import obs_size
from jaxnav.learners.common import LearnerConfig
from jaxnav.run import checkpoint, files, trainer
from jaxnav.run.build import make_env


def env_for(cfg: dm.DemoConfig, backend: str = "raycast"):
    """(env, params) of a recording config: the learner env its options describe (``run.build.make_env``)."""
    lc = LearnerConfig(env=cfg.profile, backend=backend, reward=cfg.reward, progress_weight=cfg.progress_weight,
                       obs=cfg.obs, bearing=cfg.bearing, safe_rule=cfg.safe_rule)
    return make_env(lc)


def load_learner(run, step: int | None = None, profile: str | None = None):
    """(learner, params, step) of a trained run folder (or its ``checkpoints/``), its network restored as
    eval.py does (``trainer.make_algo`` + ``checkpoint.restore_params`` through the abstract state: only
    the network must match, not the env-state fields of the jaxnav that wrote it); with
    ``profile`` the learner is rebuilt on that env (same ray layout, else ``DemosError``)."""
    run = Path(run)
    ckpt = run if run.name == "checkpoints" else run / "checkpoints"
    if not ckpt.is_dir():
        raise dm.DemosError(f"checkpoint={str(run)!r}: no checkpoint folder {ckpt}")
    step, meta = checkpoint.read_meta(ckpt, step)
    algo_name, config = meta.get("algo"), meta.get("config")
    if algo_name is None or config is None:
        saved = files.read_json(ckpt.parent / "config.json", "run config")
        algo_name, config = saved["algo"], saved["config"]
    algo = trainer.make_algo(algo_name, config)
    net, meta = checkpoint.restore_params(ckpt, trainer.abstract_state(algo), step)
    if profile is not None and profile != algo.config.env:
        other = trainer.make_algo(algo_name, dict(config, env=profile))
        if obs_size(other.env_params) != obs_size(algo.env_params):
            raise dm.DemosError(f"profile={profile!r}: its observation size differs from the one the checkpoint's "
                                f"policy was trained on ({algo.config.env!r})")
        algo = other
    return algo, net, int(meta["step"])


def collect(cfg: dm.DemoConfig) -> dm.Demos:
    """Record the demonstrations ``cfg`` describes on ``env_for(cfg)`` (``checkpoint``: on the restored
    learner's env, its step recorded as ``checkpoint_step``)."""
    cfg = cfg.validate()
    if cfg.demonstrator == "checkpoint":
        learner, lp, step = load_learner(cfg.checkpoint, cfg.step, cfg.profile)
        return dm.collect(cfg, learner.env, learner.env_params, learner, lp, meta={"checkpoint_step": step})
    env, params = env_for(cfg)
    return dm.collect(cfg, env, params)


@dataclass(frozen=True)
class _Cli:
    """Record demonstrations into an .npz file (jaxnav.demos)."""

    out: Path = Path("demos.npz")
    """file to write"""
    demo: dm.DemoConfig = dm.DemoConfig()


def main(argv=None) -> int:
    import tyro

    args = tyro.cli(_Cli, args=argv, config=(tyro.conf.OmitArgPrefixes,), prog="python -m jaxnav.demos")
    try:
        t0 = time.time()
        d = collect(args.demo)
        path = dm.save(args.out, d)
    except (dm.DemosError, ValueError, OSError) as e:
        print(f"error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
    print(f"{dm.summary(d)}; recorded in {time.time() - t0:.1f} s -> {path}")
    return 0
