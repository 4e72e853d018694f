"""The chunked training driver shared by ``train.py`` and the tests.

Training is one jitted ``lax.scan`` per chunk of update steps (``algo.run``); this loop only
runs chunks, shows progress, appends metrics, saves Orbax checkpoints and the figures.
Ctrl-C (SIGINT) sets a flag: the chunk in flight finishes, a checkpoint is saved and
``Interrupted`` is raised (a second Ctrl-C stops at once, saving the last finished chunk).
A flag rather than ``KeyboardInterrupt`` because the exception can land inside Orbax's or
XLA's own threads and event loops, where it was sometimes swallowed. ``resume`` continues from
the latest checkpoint and follows the same chunk plan, so the result equals an uninterrupted run.

The learner protocol (every entry of ``ALGOS``): a class built from its frozen config dataclass
(fields ``env``, ``backend``, ``n_envs``, ``num_updates``, ``maps_refresh_every``,
``exploration`` and a ``validate()``), with ``init(key) -> state``, ``run(state, n) -> (state,
metrics per step)``, ``refresh_maps(state)``, ``policy(state.params)`` and ``env``/``env_params``;
optionally ``env_steps_per_update`` (default ``n_envs``), for the metrics rows' ``env_steps``.
"""
from __future__ import annotations

import collections
import dataclasses
import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.learners.common import METRIC_KEYS, chunk_plan
from jaxnav.run import checkpoint, files, loggers, sharding
from jaxnav.run.build import ALGOS, make_learner


class Interrupted(KeyboardInterrupt):
    """Training stopped by Ctrl-C after saving a checkpoint at ``update``."""

    def __init__(self, run_dir, update: int):
        super().__init__(f"interrupted at update {update}")
        self.run_dir, self.update = run_dir, update


class _SigintFlag:
    """Turns the first SIGINT into a flag checked between chunks; restores the handler on exit."""

    def __init__(self):
        self.set, self._old = False, None

    def _handle(self, signum, frame):
        if self.set:  # second Ctrl-C: stop now
            raise KeyboardInterrupt
        self.set = True
        print("\nCtrl-C: finishing the current chunk, then saving a checkpoint (Ctrl-C again to stop now)",
              flush=True)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


make_algo = make_learner  # the learner of a run's (algo, config dict); see jaxnav.run.build


def abstract_state(algo):
    """Shapes/dtypes of the runner state, for restoring through an abstract tree."""
    return jax.eval_shape(algo.init, jax.random.PRNGKey(0))


class Layout:
    """Where the runner state lives: one device (today's path, no sharding) or a ``batch`` mesh.

    ``devices``: ``"all"`` or a count (``sharding.select_devices``). ``init``, ``run``, ``refresh``
    and ``abstract`` are the learner's functions jitted for that layout.
    """

    def __init__(self, algo, devices="all"):
        self.devices = sharding.select_devices(devices)
        self.n = len(self.devices)
        abstract = abstract_state(algo)
        if self.n == 1:
            self.shardings = None
            self.abstract = abstract
            self.init = jax.jit(algo.init)
            self.run = jax.jit(algo.run, static_argnums=1)
            self.refresh = jax.jit(algo.refresh_maps)
            return
        sharding.check_batch(algo.config.n_envs, self.n)
        self.mesh = sharding.make_mesh(self.devices)
        fields = getattr(algo, "batched_fields", sharding.DEFAULT_BATCHED_FIELDS)
        sh = sharding.state_shardings(abstract, self.mesh, algo.config.n_envs, fields)
        self.shardings = sh
        self.abstract = sharding.with_shardings(abstract, sh)
        self.init = jax.jit(algo.init, out_shardings=sh)
        self.run = jax.jit(algo.run, static_argnums=1, out_shardings=(sh, None))
        self.refresh = jax.jit(algo.refresh_maps, out_shardings=sh)


_COMPILED: collections.OrderedDict = collections.OrderedDict()
_COMPILED_KEEP = 2  # (learner, layout) pairs kept: their executables stay in memory


def learner_and_layout(algo_name: str, config: dict, devices="all"):
    """The learner of ``(algo_name, config)`` and its ``Layout`` on ``devices``, shared with the last
    ``train`` calls of this process that had the same full config (defaults filled in) and devices: a
    resume or a second seed in the same process then runs the executables already compiled (XLA compile
    is most of a short run's wall time on the CPU) instead of tracing and compiling them again. The
    learner is a pure function of its config and the jitted functions take the state as an argument,
    so sharing changes no result."""
    algo = make_algo(algo_name, config)
    key = (algo_name, json.dumps(dataclasses.asdict(algo.config), sort_keys=True, default=repr), repr(devices))
    if key in _COMPILED:
        _COMPILED.move_to_end(key)
        return _COMPILED[key]
    pair = (algo, Layout(algo, devices))
    _COMPILED[key] = pair
    while len(_COMPILED) > _COMPILED_KEEP:
        _COMPILED.popitem(last=False)
    return pair


def _finished(algo, rs) -> bool:
    """The learner's ``max_rounds`` are done (``ParallelEnvs.finished``; learners without it never are)."""
    fn = getattr(algo, "finished", None)
    return bool(fn(rs)) if fn is not None else False


def env_steps_per_update(algo) -> int:
    """Env steps one update step simulates: ``n_envs`` (one step of every robot), or the learner's own
    ``env_steps_per_update`` (``pso_tune``: particles × fitness maps × episode steps per iteration)."""
    return int(getattr(algo, "env_steps_per_update", algo.config.n_envs))


def _chunk_row(m, update, env_steps, wall, steps_per_update, dt):
    """The metrics row of a chunk (strict JSON: a non-finite loss is written as null with a note).

    ``steps_per_update``: env steps per update step (``env_steps_per_update``). A learner's scalar
    metrics beyond ``common.METRIC_KEYS`` (``pso_tune``'s ``best_fitness``, ...) are written with their
    value at the chunk's last update step (null if not finite)."""
    m = jax.tree.map(np.asarray, m)
    ep = int(m["episodes"].sum())
    row = {
        "update": int(update), "env_steps": int(env_steps), "wall_time": round(wall, 3),
        "episodes": ep, "successes": int(m["successes"].sum()), "collisions": int(m["collisions"].sum()),
        "timeouts": int(m["timeouts"].sum()),
        "success_rate": float(m["successes"].sum() / ep) if ep else None,
        "mean_return": float(m["return_sum"].sum() / ep) if ep else None,
        "loss": float(m["loss"].mean()), "explore": float(m["explore"][-1]),
        "safe_fraction": float(m["safe_fraction"].mean()),
        "steps_per_s": float(steps_per_update * len(m["loss"]) / dt) if dt > 0 else None,
    }
    for k in sorted(set(m) - set(METRIC_KEYS)):
        v = float(m[k][-1])
        row[k] = v if np.isfinite(v) else None
    bad = int((~np.isfinite(m["loss"])).sum())
    if bad:
        row["loss_note"] = f"not finite: {bad} of {len(m['loss'])} update steps had a NaN or infinite loss"
    return row


class RunExists(FileExistsError):
    """A fresh training was asked into a run folder that already holds a run."""

    def __init__(self, run_dir):
        super().__init__(f"run folder {run_dir} already exists (resume=True continues it, overwrite=True "
                         f"replaces it)")
        self.run_dir = run_dir


class AlreadyComplete(Exception):
    """``resume`` of a run whose latest checkpoint is its last update: there is nothing to do."""

    def __init__(self, run_dir, update: int):
        super().__init__(f"run {run_dir} is already complete (update {update} of {update}): nothing to resume")
        self.run_dir, self.update = run_dir, update


class TrainingDiverged(RuntimeError):
    """A chunk ended with a NaN or infinite loss; it was not checkpointed."""


class RunFolderError(OSError):
    """The run folder cannot be created or written."""


def _load_run_config(run_dir: Path) -> tuple[str, dict, int, int | None]:
    cfg_file = run_dir / "config.json"
    if not cfg_file.exists():
        raise checkpoint.CheckpointError(f"cannot resume {run_dir}: no config.json there")
    saved = files.read_json(cfg_file, "run config")
    try:
        return saved["algo"], saved["config"], saved["seed"], saved.get("chunk")
    except (KeyError, TypeError):
        raise ValueError(f"run config {cfg_file} lacks one of the keys 'algo', 'config', 'seed'") from None


def _take_run_folder(run_dir: Path, resume: bool, overwrite: bool) -> tuple[files.RunLock, bool]:
    """Create ``run_dir`` if needed and lock it; refuse a non-empty folder for a fresh run unless
    ``overwrite`` (then empty it first, under the lock). Returns (lock, created)."""
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = files.RunLock(run_dir).acquire()
    except files.RunLocked:
        raise
    except OSError as e:
        raise RunFolderError(f"cannot create or write the run folder {run_dir}: "
                             f"{e.strerror or e.__class__.__name__}") from None
    if not resume:
        old = [p for p in run_dir.iterdir() if p.name != files.LOCK_NAME]
        if old and not overwrite:
            lock.release()
            raise RunExists(run_dir)
        if old and not (run_dir / "config.json").is_file():
            lock.release()
            raise RunFolderError(f"--overwrite: {run_dir} holds files but no config.json, so it is not a jaxnav "
                                 f"run folder; refusing to remove it")
        for p in old:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    return lock, created


def _set_aside(ckpt_dir: Path, run_dir: Path, steps: list[int]) -> None:
    """Move checkpoint steps passed over by a fallback restore to ``<run>/checkpoints_corrupt/``."""
    dest = run_dir / "checkpoints_corrupt"
    for s in steps:
        dest.mkdir(exist_ok=True)
        target = dest / str(s)
        n = 1
        while target.exists():
            target, n = dest / f"{s}.{n}", n + 1
        os.replace(ckpt_dir / str(s), target)
        print(f"moved the checkpoint step {s} that failed verification to {target}", file=sys.stderr, flush=True)


def train(run_dir, algo_name: str, config: dict, seed: int, chunk: int = 250, checkpoint_every: int = 4,
          resume: bool = False, progress: bool = True, stop_after: int | None = None, plots: bool = True,
          devices="all", overwrite: bool = False, fallback: bool = False, log: str = "none"):
    """Train into ``run_dir``; returns (final runner state, learner).

    ``log``: ``"none"``, ``"tensorboard"`` or ``"wandb"``: every metrics row also goes to that logger
    (``jaxnav.run.loggers``; checked before anything is written: a missing package raises
    ``loggers.LoggerUnavailable`` naming the extra to install).

    ``devices``: ``"all"`` or a count; with more than one the robot batch is sharded over a mesh
    of them (``jaxnav/run/sharding.py``); only process 0 writes config, metrics and plots.

    Run folders never mix: a fresh run into a folder that holds files raises ``RunExists`` unless
    ``overwrite`` (the old run is removed first); the folder is locked (``files.RunLock``) for the
    whole call, so a second process on it fails at once with ``files.RunLocked``. ``resume`` of a
    finished run raises ``AlreadyComplete``; ``fallback`` lets it restore the latest earlier
    checkpoint that verifies when the latest one is corrupt (the passed-over steps are moved to
    ``checkpoints_corrupt/``). A chunk with a NaN or infinite loss raises ``TrainingDiverged`` and
    is not checkpointed (the last checkpoint stays the last good one).

    ``stop_after`` (update steps) ends the run early as an interruption would (for tests).
    """
    loggers.check(log)
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    metrics_path = run_dir / "metrics.jsonl"
    if resume:
        algo_name, config, seed, saved_chunk = _load_run_config(run_dir)
        chunk = saved_chunk or chunk
    algo, layout = learner_and_layout(algo_name, config, devices)
    cfg = algo.config
    primary = sharding.is_primary()
    lock, created = _take_run_folder(run_dir, resume, overwrite) if primary else (None, False)
    try:
        return _train_locked(run_dir, ckpt_dir, metrics_path, algo_name, algo, cfg, seed, chunk, checkpoint_every,
                             resume, progress, stop_after, plots, layout, fallback, primary, log)
    finally:
        if lock is not None:
            lock.release()
            if created and run_dir.is_dir() and not any(run_dir.iterdir()):
                run_dir.rmdir()  # refused before anything was written: leave no empty folder


def _train_locked(run_dir, ckpt_dir, metrics_path, algo_name, algo, cfg, seed, chunk, checkpoint_every, resume,
                  progress, stop_after, plots, layout, fallback, primary, log="none"):
    meta_base = {"algo": algo_name, "config": dataclasses.asdict(cfg), "seed": seed, "n_devices": layout.n}
    run_fn, refresh_fn = layout.run, layout.refresh
    per_update = env_steps_per_update(algo)
    if resume:
        rs, meta = checkpoint.restore(ckpt_dir, layout.abstract, fallback=fallback)
        start = int(meta["update"])
        if start >= cfg.num_updates or _finished(algo, rs):
            raise AlreadyComplete(run_dir, start)
        wall0 = float(meta.get("wall_time", 0.0))
        later = [s for s in checkpoint.complete_steps(ckpt_dir) if s > int(meta["step"])]
        if primary:
            _set_aside(ckpt_dir, run_dir, later)
            files.truncate_metrics(metrics_path, start)
    else:
        if primary:
            files.write_json(run_dir / "config.json", {"algo": algo_name, "config": dataclasses.asdict(cfg),
                                                        "seed": seed, "chunk": chunk,
                                                        "format_version": checkpoint.FORMAT_VERSION})
        rs = layout.init(jax.random.PRNGKey(seed))
        start, wall0 = 0, 0.0
        if metrics_path.exists() and primary:
            metrics_path.unlink()
    logger = loggers.make(log if primary else "none", run_dir, meta_base, start if resume else None)
    mngr = checkpoint.manager(ckpt_dir)
    end = cfg.num_updates if stop_after is None else min(cfg.num_updates, stop_after)
    plan = chunk_plan(cfg, start, end - start, chunk)
    bar = None
    if progress and primary:
        from tqdm import tqdm
        bar = tqdm(total=cfg.num_updates, initial=start, unit="upd", dynamic_ncols=True,
                   desc=f"{algo_name} {cfg.env}")
    t_start = time.time()
    update = start
    saved = start if resume else None  # the last checkpoint on disk
    n_chunks = 0

    def save():
        nonlocal saved
        checkpoint.save(mngr, update, rs, dict(meta_base, update=update, env_steps=update * per_update,
                                               wall_time=wall0 + time.time() - t_start))
        saved = update

    try:
        with _SigintFlag() as sigint:
            try:
                for length, refresh in plan:
                    t0 = time.time()
                    if refresh:
                        rs_in = refresh_fn(rs)
                    else:
                        rs_in = rs
                    new_rs, m = run_fn(rs_in, length)
                    jax.block_until_ready(new_rs)
                    dt = time.time() - t0
                    row = _chunk_row(m, update + length, (update + length) * per_update,
                                     wall0 + time.time() - t_start, per_update, dt)
                    if primary:
                        files.append_metrics(metrics_path, row)
                        logger.log(row)
                    if "loss_note" in row:  # checked on the host, after the chunk: keep the last good state
                        last = (f"the last good checkpoint is step {saved} in {ckpt_dir}" if saved is not None
                                else "no checkpoint was saved before it")
                        raise TrainingDiverged(
                            f"training diverged: non-finite loss in updates {update + 1}-{update + length} "
                            f"({row['loss_note'].split(': ', 1)[1]}); stopped without saving that chunk, {last} "
                            f"(try a smaller learning rate)")
                    rs, update = new_rs, update + length
                    n_chunks += 1
                    if bar is not None:
                        bar.update(length)
                        bar.set_postfix(sps=f"{row['steps_per_s'] or 0:,.0f}",
                                        succ=f"{row['success_rate'] or 0:.2f}", explore=f"{row['explore']:.4f}")
                    if sigint.set:
                        break
                    if _finished(algo, rs):  # max_rounds reached: the rest of the plan would change nothing
                        save()
                        break
                    if n_chunks % checkpoint_every == 0 or update == end:
                        save()
            except KeyboardInterrupt:  # second Ctrl-C mid-chunk: keep the last finished chunk
                sigint.set = True
            if sigint.set:
                if bar is not None:
                    bar.close()
                print(f"\ninterrupted: saving a checkpoint at update {update} in {ckpt_dir}", flush=True)
                save()
                raise Interrupted(run_dir, update)
    finally:
        if bar is not None:
            bar.close()
        mngr.close()
        logger.close()
    if plots and primary:
        write_training_plots(run_dir)
    return rs, algo


def write_training_plots(run_dir) -> list[Path]:
    """Thesis Fig. 5.3 (successful episodes per 50 episodes) and Fig. 5.4 (return and exploration)."""
    from jaxnav import viewer

    run_dir = Path(run_dir)
    rows = [r for r in files.read_metrics(run_dir / "metrics.jsonl") if r.get("episodes")]
    if not rows:
        return []
    episodes = np.cumsum([r["episodes"] for r in rows])
    per50 = np.array([50.0 * r["successes"] / r["episodes"] for r in rows])
    ret = np.array([r["mean_return"] for r in rows])
    explore = np.array([r["explore"] for r in rows])
    saved = files.read_json(run_dir / "config.json", "run config")
    cfg = saved["config"]
    learner = ALGOS.get(saved.get("algo"), (None,))[0]
    name = getattr(learner, "explore_label", None) or (
        "temperature T" if cfg.get("exploration", "boltzmann") == "boltzmann" else "epsilon")
    # Every figure names the run, its step and the map family.
    label = f"{run_dir.resolve().name}, {saved.get('algo', '?')} update {rows[-1]['update']}, {cfg.get('env', '?')}"
    out = [
        viewer.plot_curves_png(run_dir / "fig5_3_successes_per_50_episodes.png", episodes,
                               {"successful episodes per 50": per50}, "episodes (all robots)",
                               "successful episodes per 50", title=f"Fig. 5.3: effective learning episodes\n{label}"),
        viewer.plot_curves_png(run_dir / "fig5_4_reward_and_exploration.png", episodes,
                               {"mean episode return": ret}, "episodes (all robots)", "return",
                               title=f"Fig. 5.4: reward and exploration per episode\n{label}", twin={name: explore},
                               twin_label=name),
    ]
    return [Path(p) for p in out]
