"""Train a jaxnav learner: ``python train.py`` (the generalist: NNQL with the guided observation on
the mixed map families, issue 16); ``--preset reactive`` is the thesis's reactive agent on thesis-250,
``--preset thesis`` the thesis's own run (one robot, 500 episodes, Table 5.3; issue 19).

``--algo NAME`` picks the learner (every entry of ``jaxnav.run.trainer.ALGOS``); its options are
``--NAME.FIELD`` (``python train.py --help`` lists them all with meanings and defaults).
``--backend mjx`` swaps the world backend for any learner.
Writes ``runs/<run-name>/``: config.json, metrics.jsonl, Orbax checkpoints, Fig. 5.3/5.4 plots;
``--log tensorboard`` / ``--log wandb`` also send metrics.jsonl's scalars there (optional extras).
``--resume runs/<run-name>`` continues from the latest checkpoint; Ctrl-C saves one first.
An existing ``--run-name`` is refused unless ``--resume`` or ``--overwrite`` is given; a run
folder is locked while a process trains in it. Errors are one line ``error: ...``, exit status 2.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import tyro

from jaxnav.run import trainer


@dataclass(frozen=True)
class Common:
    """Train a jaxnav learner on N parallel robots and maps (see README.md)."""

    algo: str = "nnql"
    """learner to train"""
    preset: Literal["generalist", "reactive", "thesis"] = "generalist"
    """nnql starting point: 'generalist' (guided observation on the belief route, mixed map families; issue 16),
    'reactive' (the thesis's reactive agent on thesis-250) or 'thesis' (the thesis's own run: one robot,
    500 episodes, a new map each episode, Table 5.3; issue 19). --nnql.FIELD options override any of them"""
    backend: Optional[str] = None
    """world backend for the learner ('raycast' or 'mjx'; default: the learner config's, 'raycast')"""
    seed: int = 0
    """PRNG seed of the run (maps, initial parameters, exploration)"""
    run_name: Optional[str] = None
    """folder name under --runs-dir (default {env}__{algo}__{seed}__{time})"""
    runs_dir: Path = Path("runs")
    """where run folders go"""
    resume: Optional[Path] = None
    """continue the run in this folder from its latest checkpoint (other options are taken from it)"""
    overwrite: bool = False
    """replace an existing run folder of the same --run-name (its old files are removed first)"""
    fallback: bool = False
    """with --resume: if the latest checkpoint fails verification, continue from the latest earlier one that passes"""
    chunk: Optional[int] = None
    """update steps per jitted chunk (progress, metrics and checkpoint granularity; default 250, 5000 with
    --preset thesis, whose one robot makes a step cheap, and 10 with --algo pso_tune, whose update step is a
    whole swarm iteration)"""
    checkpoint_every: int = 4
    """chunks between checkpoints (the last chunk is always saved)"""
    progress: bool = True
    """show the progress bar"""
    devices: str = "all"
    """devices to shard the robot batch over: 'all' or a count N (1 = the single-device path)"""
    distributed: Literal["off", "env", "auto"] = "off"
    """multi-host start: 'off', 'env' (--coordinator/--num-processes/--process-id or JAX_COORDINATOR_ADDRESS,
    JAX_NUM_PROCESSES, JAX_PROCESS_ID) or 'auto' (JAX's cluster detection: SLURM, MPI, TPU)"""
    coordinator: Optional[str] = None
    """multi-host: address host:port of process 0 (with --distributed env)"""
    num_processes: Optional[int] = None
    """multi-host: number of processes (with --distributed env)"""
    process_id: Optional[int] = None
    """multi-host: this process's id 0..num_processes-1 (with --distributed env)"""
    log: Literal["none", "tensorboard", "wandb"] = "none"
    """training curves beside metrics.jsonl (the same scalars): 'tensorboard' (RUN/tensorboard/; pip install -e
    ".[log]") or 'wandb' (offline into RUN/wandb/ unless WANDB_MODE is set; pip install -e ".[wandb]")"""


def _args_class():
    """``Common`` plus one nested config per learner, with ``--algo`` restricted to the registered names."""
    names = tuple(trainer.ALGOS)
    fields = [("algo", Literal[names], dataclasses.field(default="nnql", metadata={})),
              ("backend", Optional[Literal[tuple(__import__("jaxnav").BACKENDS)]], dataclasses.field(default=None))]
    for name, (_, cfg_cls, defaults) in trainer.ALGOS.items():
        fields.append((name, cfg_cls, dataclasses.field(default_factory=defaults)))
    cls = dataclasses.make_dataclass("Args", fields, bases=(Common,), frozen=True)
    cls.__doc__ = Common.__doc__
    return cls


def fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _writable_dir(path: Path) -> str | None:
    """Why ``path`` cannot hold run folders, or None (it is created if missing)."""
    import tempfile

    if path.exists() and not path.is_dir():
        return "it is a file, not a folder"
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        return f"cannot write there ({e.strerror or e.__class__.__name__})"
    return None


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


def _with_preset(cfg, preset: str):
    """``cfg`` with the preset's values wherever it still holds the generalist default (a field
    given on the command line keeps its value)."""
    from jaxnav.learners import nnql

    base = nnql.train_py_defaults()
    target = nnql.NNQLConfig(**nnql.PRESETS[preset])  # the preset over the config's own defaults
    keep = {f.name: getattr(target, f.name) for f in dataclasses.fields(cfg)
            if getattr(cfg, f.name) == getattr(base, f.name)}
    return dataclasses.replace(cfg, **keep)


def _registry() -> tyro.constructors.ConstructorRegistry:
    """tyro rules for config types that its defaults parse too narrowly: ``NNQLConfig.hidden``
    (``nnql.HiddenLayers``) takes ``8``, ``8 8`` or ``8,8`` (``nnql.parse_hidden``)."""
    from jaxnav.learners import nnql

    registry = tyro.constructors.ConstructorRegistry()

    @registry.primitive_rule
    def _hidden(info: tyro.constructors.PrimitiveTypeInfo):
        if info.type != nnql.HiddenLayers:
            return None
        return tyro.constructors.PrimitiveConstructorSpec(
            nargs="+", metavar="INT[,INT...]", instance_from_str=nnql.parse_hidden,
            is_instance=lambda x: isinstance(x, int) or (isinstance(x, tuple) and all(isinstance(i, int) for i in x)),
            str_from_instance=lambda x: [str(x)] if isinstance(x, int) else [",".join(map(str, x))])

    return registry


def _main(argv=None) -> int:
    args = tyro.cli(_args_class(), args=argv, registry=_registry())
    from jaxnav.run import checkpoint, files

    checkpoint.quiet()
    if args.chunk is None:
        chunk = 5000 if args.algo == "nnql" and args.preset == "thesis" else 10 if args.algo == "pso_tune" else 250
        args = dataclasses.replace(args, chunk=chunk)
    if args.chunk < 1:
        return fail(f"--chunk={args.chunk}: allowed values are integers >= 1")
    if args.checkpoint_every < 1:
        return fail(f"--checkpoint-every={args.checkpoint_every}: allowed values are integers >= 1")
    if args.resume is not None and args.overwrite:
        return fail("--overwrite replaces a run and --resume continues one: give one of them")
    if args.fallback and args.resume is None:
        return fail("--fallback applies to --resume (a fresh run has no checkpoint to fall back from)")
    if args.run_name is not None and (args.run_name in ("", ".", "..") or Path(args.run_name).name != args.run_name):
        return fail(f"--run-name={args.run_name!r}: allowed values are folder names without '/' (not '.' or '..')")
    from jaxnav.run import loggers, sharding

    try:
        loggers.check(args.log)
    except loggers.LoggerUnavailable as e:
        return fail(str(e))
    try:
        sharding.initialize(args.distributed, args.coordinator, args.num_processes, args.process_id)
        n_dev = len(sharding.select_devices(args.devices))
    except ValueError as e:
        return fail(str(e))
    cfg = getattr(args, args.algo)
    if args.algo == "nnql" and args.preset != "generalist":
        cfg = _with_preset(cfg, args.preset)
    if args.backend is not None:
        cfg = dataclasses.replace(cfg, backend=args.backend)
    try:
        cfg.validate()
    except ValueError as e:
        return fail(str(e).replace("--", f"--{args.algo}."))
    if args.resume is None and cfg.n_envs % n_dev:
        return fail(f"--{args.algo}.n-envs={cfg.n_envs} does not divide by the {n_dev} devices: allowed values "
                    f"are multiples of {n_dev} (or pass --devices with a divisor of {cfg.n_envs})")
    if args.resume is not None:
        run_dir = args.resume
        if not run_dir.is_dir():
            return fail(f"--resume {run_dir}: no run folder there")
    else:
        why = _writable_dir(args.runs_dir)
        if why is not None:
            return fail(f"--runs-dir={args.runs_dir}: {why}; allowed values are writable folders")
        name = args.run_name or f"{cfg.env.replace(':', '_').replace('/', '_')}__{args.algo}__{args.seed}__{int(time.time())}"
        run_dir = args.runs_dir / name
    try:
        t0 = time.time()
        trainer.train(run_dir, args.algo, dataclasses.asdict(cfg), args.seed, chunk=args.chunk,
                      checkpoint_every=args.checkpoint_every, resume=args.resume is not None, progress=args.progress,
                      devices=args.devices, overwrite=args.overwrite, fallback=args.fallback, log=args.log)
    except trainer.RunExists:
        return fail(f"run folder {run_dir} already exists: use --resume {run_dir} to continue it or --overwrite "
                    f"to replace it")
    except trainer.AlreadyComplete as e:
        print(f"{e}\nevaluate with: python eval.py {run_dir}")
        return 0
    except KeyboardInterrupt:
        print(f"resume with: python train.py --resume {run_dir}", file=sys.stderr)
        return 130
    except trainer.TrainingDiverged as e:
        return fail(f"{e}; the run folder is {run_dir}")
    except (checkpoint.CheckpointError, files.RunLocked, ValueError, OSError) as e:
        msg = str(e)
        if isinstance(e, OSError) and not isinstance(e, trainer.RunFolderError):
            msg = f"{e.strerror or e}" + (f": {e.filename}" if getattr(e, "filename", None) else "")
        return fail(msg.splitlines()[0] if msg else type(e).__name__)
    print(f"trained in {time.time() - t0:.1f} s -> {run_dir}\nevaluate with: python eval.py {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
