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
metrics per step)``, ``refresh_maps(state)``, ``policy(state.params)`` and ``env``/``env_params``.
"""
from __future__ import annotations

import dataclasses
import json
import signal
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.learners.common import chunk_plan
from jaxnav.run import checkpoint, files, sharding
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


def _chunk_row(m, update, env_steps, wall, n_envs, dt):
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
        "steps_per_s": float(n_envs * len(m["loss"]) / dt) if dt > 0 else None,
    }
    return row


def train(run_dir, algo_name: str, config: dict, seed: int, chunk: int = 250, checkpoint_every: int = 4,
          resume: bool = False, progress: bool = True, stop_after: int | None = None, plots: bool = True,
          devices="all"):
    """Train into ``run_dir``; returns the final runner state.

    ``devices``: ``"all"`` or a count; with more than one the robot batch is sharded over a mesh
    of them (``jaxnav/run/sharding.py``); only process 0 writes config, metrics and plots.

    ``stop_after`` (update steps) ends the run early as an interruption would (for tests).
    """
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    metrics_path = run_dir / "metrics.jsonl"
    if resume:
        cfg_file = run_dir / "config.json"
        if not cfg_file.exists():
            raise checkpoint.CheckpointError(f"cannot resume {run_dir}: no config.json there")
        saved = json.loads(cfg_file.read_text())
        algo_name, config, seed = saved["algo"], saved["config"], saved["seed"]
        chunk = saved.get("chunk", chunk)
    algo = make_algo(algo_name, config)
    cfg = algo.config
    layout = Layout(algo, devices)
    primary = sharding.is_primary()
    run_dir.mkdir(parents=True, exist_ok=True)
    if not resume and primary:
        files.write_json(run_dir / "config.json", {"algo": algo_name, "config": dataclasses.asdict(cfg), "seed": seed,
                                                    "chunk": chunk, "format_version": checkpoint.FORMAT_VERSION})
    mngr = checkpoint.manager(ckpt_dir)
    meta_base = {"algo": algo_name, "config": dataclasses.asdict(cfg), "seed": seed, "n_devices": layout.n}
    run_fn, refresh_fn = layout.run, layout.refresh
    if resume:
        rs, meta = checkpoint.restore(ckpt_dir, layout.abstract)
        start = int(meta["update"])
        wall0 = float(meta.get("wall_time", 0.0))
        if primary:
            files.truncate_metrics(metrics_path, start)
    else:
        rs = layout.init(jax.random.PRNGKey(seed))
        start, wall0 = 0, 0.0
        if metrics_path.exists() and primary:
            metrics_path.unlink()
    end = cfg.num_updates if stop_after is None else min(cfg.num_updates, stop_after)
    plan = chunk_plan(cfg, start, end - start, chunk)
    bar = None
    if progress and primary:
        from tqdm import tqdm
        bar = tqdm(total=cfg.num_updates, initial=start, unit="upd", dynamic_ncols=True,
                   desc=f"{algo_name} {cfg.env}")
    t_start = time.time()
    update = start
    n_chunks = 0

    def save():
        checkpoint.save(mngr, update, rs, dict(meta_base, update=update, env_steps=update * cfg.n_envs,
                                               wall_time=wall0 + time.time() - t_start))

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
                rs, update = new_rs, update + length
                n_chunks += 1
                dt = time.time() - t0
                row = _chunk_row(m, update, update * cfg.n_envs, wall0 + time.time() - t_start, cfg.n_envs, dt)
                if primary:
                    files.append_metrics(metrics_path, row)
                if bar is not None:
                    bar.update(length)
                    bar.set_postfix(sps=f"{row['steps_per_s']:,.0f}", succ=f"{row['success_rate'] or 0:.2f}",
                                    explore=f"{row['explore']:.4f}")
                if sigint.set:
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
            mngr.close()
            raise Interrupted(run_dir, update)
    if bar is not None:
        bar.close()
    mngr.close()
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
    cfg = json.loads((run_dir / "config.json").read_text())["config"]
    name = "temperature T" if cfg.get("exploration", "boltzmann") == "boltzmann" else "epsilon"
    out = [
        viewer.plot_curves_png(run_dir / "fig5_3_successes_per_50_episodes.png", episodes,
                               {"successful episodes per 50": per50}, "episodes (all robots)",
                               "successful episodes per 50", title="Fig. 5.3: effective learning episodes"),
        viewer.plot_curves_png(run_dir / "fig5_4_reward_and_exploration.png", episodes,
                               {"mean episode return": ret}, "episodes (all robots)", "return",
                               title="Fig. 5.4: reward and exploration per episode", twin={name: explore},
                               twin_label=name),
    ]
    return [Path(p) for p in out]
