"""Data parallelism over every device of one host or many, with JAX's own machinery (issue 8).

The runner state of every learner is laid out on a 1-D ``jax.sharding.Mesh`` named ``"batch"``:
the per-robot parts (the env states with their maps, the observations, running returns: the
learner's ``batched_fields``) are split along their leading axis with
``NamedSharding(mesh, P("batch"))``; everything else (network parameters, optimizer state,
Q-table, replay store, keys, counters) is replicated. The jitted chunk is then compiled once for
the whole mesh and XLA's SPMD partitioner inserts the collectives: the sums behind the metrics,
the gather of the step's transitions into the replicated replay store and the gradient means
are reduced by the compiler, not by hand-written ``psum``s. Random numbers do not depend on the
layout (``jax_threefry_partitionable``), so a sharded run computes the same numbers as a
one-device run up to the order of floating-point reductions.

Multi-host: ``initialize`` calls ``jax.distributed.initialize`` with the coordinator address,
process count and process id from the CLI or the standard ``JAX_COORDINATOR_ADDRESS``,
``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID`` variables (or lets JAX detect a SLURM/TPU/MPI cluster
when ``--distributed auto``). The initial state is built by ``jax.jit(init, out_shardings=...)``,
so each process computes only the maps of its own devices. Orbax saves a sharded state once (all
processes take part, the primary one writes the metadata), and restores it onto whatever mesh
the restoring run has, so a checkpoint moves between device counts.
"""
from __future__ import annotations

import os
from typing import Any, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXIS = "batch"
DEFAULT_BATCHED_FIELDS = ("env_state", "obs", "ep_return")


def initialize(mode: str = "off", coordinator: str | None = None, num_processes: int | None = None,
               process_id: int | None = None) -> bool:
    """Start multi-host JAX. ``mode``: ``off`` (one process), ``env`` (the three values from the CLI
    or the ``JAX_*`` variables, all required), ``auto`` (JAX's cluster auto-detection).
    Returns whether ``jax.distributed`` was initialized."""
    if mode not in ("off", "env", "auto"):
        raise ValueError(f"--distributed={mode!r}: allowed values are 'off', 'env', 'auto'")
    if mode == "off":
        return False
    if mode == "auto":
        jax.distributed.initialize()
        return True
    coordinator = coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    num_processes = num_processes if num_processes is not None else _env_int("JAX_NUM_PROCESSES")
    process_id = process_id if process_id is not None else _env_int("JAX_PROCESS_ID")
    missing = [n for n, v in (("--coordinator / JAX_COORDINATOR_ADDRESS", coordinator),
                              ("--num-processes / JAX_NUM_PROCESSES", num_processes),
                              ("--process-id / JAX_PROCESS_ID", process_id)) if v is None]
    if missing:
        raise ValueError(f"--distributed=env needs {', '.join(missing)}")
    if not 0 <= process_id < num_processes:
        raise ValueError(f"--process-id={process_id}: allowed values are 0..{num_processes - 1}")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    return True


def _env_int(name: str) -> int | None:
    v = os.environ.get(name)
    if v is None:
        return None
    try:
        return int(v)
    except ValueError:
        raise ValueError(f"{name}={v!r}: allowed values are integers") from None


def select_devices(devices: str | int = "all") -> list:
    """``"all"`` (every device of every process) or the first ``N`` of them."""
    everything = jax.devices()
    if devices == "all":
        return everything
    try:
        n = int(devices)
    except (TypeError, ValueError):
        raise ValueError(f"--devices={devices!r}: allowed values are 'all' or an integer 1..{len(everything)}") from None
    if not 1 <= n <= len(everything):
        raise ValueError(f"--devices={n}: allowed values are 'all' or an integer 1..{len(everything)} "
                         f"(this run sees {len(everything)} {everything[0].platform} devices)")
    return everything[:n]


def make_mesh(devices: Sequence) -> Mesh:
    return Mesh(np.asarray(devices), (AXIS,))


def check_batch(n_envs: int, n_devices: int) -> None:
    if n_envs % n_devices:
        raise ValueError(f"--n-envs={n_envs} does not divide by the {n_devices} devices of the mesh: allowed "
                         f"values are multiples of {n_devices} (or pass --devices with a divisor of {n_envs})")


def state_shardings(abstract_state: Any, mesh: Mesh, n_envs: int,
                    batched_fields: Sequence[str] = DEFAULT_BATCHED_FIELDS) -> Any:
    """A ``NamedSharding`` for every leaf of the runner state: ``P("batch")`` for the leaves of
    ``batched_fields`` whose leading axis is the robot axis, replicated otherwise."""
    batch = NamedSharding(mesh, P(AXIS))
    repl = NamedSharding(mesh, P())

    def top_name(path) -> str | None:
        k = path[0] if path else None
        return getattr(k, "name", getattr(k, "key", None))

    def pick(path, leaf):
        if top_name(path) in batched_fields and leaf.ndim >= 1 and leaf.shape[0] == n_envs:
            return batch
        return repl

    return jax.tree_util.tree_map_with_path(pick, abstract_state)


def with_shardings(abstract_state: Any, shardings: Any) -> Any:
    """``ShapeDtypeStruct``s carrying the target shardings (for restoring onto a mesh)."""
    return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), abstract_state, shardings)


def is_primary() -> bool:
    """Whether this process writes the run's plain files (config, metrics, plots)."""
    return jax.process_index() == 0
