"""Orbax checkpoints of a runner state, with a JSON metadata item (Brax checkpoint style).

Layout: ``<run>/checkpoints/<update>/{state,meta}``. ``meta`` holds ``format_version``, the
algorithm, its config and the update count. Restores go through an abstract tree
(``jax.eval_shape`` of a fresh init), so shapes and dtypes are checked against the config.
Orbax writes each step to a temporary folder and renames it when complete: a crash mid-save
leaves a ``*.orbax-checkpoint-tmp*`` folder, which is never taken as a checkpoint and is
removed at the next save.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import jax
import orbax.checkpoint as ocp

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A missing, partial or incompatible checkpoint (the message says which and why)."""


def _abs(path) -> Path:
    return Path(path).expanduser().resolve()


def clean_partial(directory) -> list[Path]:
    """Remove half-written checkpoint folders left by a crash mid-save; returns what was removed."""
    d = _abs(directory)
    removed = [p for p in d.glob("*orbax-checkpoint-tmp*")] if d.exists() else []
    for p in removed:
        shutil.rmtree(p, ignore_errors=True)
    return removed


def manager(directory, max_to_keep: int = 3) -> ocp.CheckpointManager:
    d = _abs(directory)
    clean_partial(d)
    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    return ocp.CheckpointManager(d, options=opts, item_names=("state", "meta"))


def _to_items(tree: Any) -> dict:
    """Leaves by flatten index, zero-size leaves left out (Orbax refuses them; they are
    rebuilt from the abstract tree on restore)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:05d}": x for i, x in enumerate(leaves) if x.size > 0}


def save(mngr: ocp.CheckpointManager, step: int, state: Any, meta: dict) -> None:
    """Save ``state`` and ``meta`` at ``step`` and wait until it is on disk."""
    meta = dict(meta, format_version=FORMAT_VERSION, step=int(step))
    mngr.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(_to_items(state)),
                                                 meta=ocp.args.JsonSave(meta)), force=True)
    mngr.wait_until_finished()


def complete_steps(directory) -> list[int]:
    """Steps with a finished checkpoint (temporary folders excluded)."""
    d = _abs(directory)
    if not d.is_dir():
        return []
    steps = []
    for p in d.iterdir():
        if p.is_dir() and p.name.isdigit() and (p / "meta").exists() and (p / "state").exists():
            steps.append(int(p.name))
    return sorted(steps)


def read_meta(directory, step: int | None = None) -> tuple[int, dict]:
    """(step, meta) of the given or latest complete checkpoint; CheckpointError if none is usable."""
    d = _abs(directory)
    if not d.exists():
        raise CheckpointError(f"no checkpoint directory at {d}")
    steps = complete_steps(d)
    partial = sorted(p.name for p in d.glob("*orbax-checkpoint-tmp*"))
    if not steps:
        extra = f" (only partial, half-written checkpoints: {', '.join(partial)})" if partial else ""
        raise CheckpointError(f"no complete checkpoint in {d}{extra}")
    if step is None:
        step = steps[-1]
    elif step not in steps:
        raise CheckpointError(f"no complete checkpoint for step {step} in {d}; available steps: {steps}")
    mngr = ocp.CheckpointManager(d, item_names=("state", "meta"))
    try:
        meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as e:  # corrupt JSON or missing files
        raise CheckpointError(f"checkpoint {d / str(step)} has unreadable metadata: {e}") from e
    finally:
        mngr.close()
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {d / str(step)} has format_version={version!r}; this jaxnav reads "
                              f"format_version={FORMAT_VERSION}")
    return step, meta


def restore(directory, abstract_state: Any, step: int | None = None) -> tuple[Any, dict]:
    """Restore (state, meta) through the abstract tree ``abstract_state`` (shapes/dtypes checked)."""
    step, meta = read_meta(directory, step)
    d = _abs(directory)
    mngr = ocp.CheckpointManager(d, item_names=("state", "meta"))
    leaves, treedef = jax.tree.flatten(abstract_state)
    # Leaves without a sharding restore onto the first local device, whatever layout saved them
    # (a checkpoint written on a 4-device mesh restores on one device and vice versa).
    one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    target = _to_items([jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None) or one)
                        for x in leaves])
    try:
        items = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]
        full = [items[f"{i:05d}"] if x.size > 0 else jax.numpy.zeros(x.shape, x.dtype) for i, x in enumerate(leaves)]
        state = jax.tree.unflatten(treedef, full)
    except Exception as e:
        raise CheckpointError(f"checkpoint {d / str(step)} does not match this config's state "
                              f"(incompatible or corrupt): {str(e).splitlines()[0][:300]}") from e
    finally:
        mngr.close()
    return state, meta
