"""Orbax checkpoints of a runner state, with a JSON metadata item (Brax checkpoint style).

Layout: ``<run>/checkpoints/<update>/{state,meta}``. ``meta`` holds ``format_version``, the
algorithm, its config, the update count and ``checksums``: for every saved array leaf its tree
path, dtype, shape and a CRC-32 of (dtype, shape, bytes). Restores go through an abstract tree
(``jax.eval_shape`` of a fresh init), so shapes and dtypes are checked against the config, and
every array read back is checked against its checksum: a flipped byte in the array files is a
``CheckpointError`` naming the step and the array, never a silently different policy.
``restore(..., fallback=True)`` (the ``--fallback`` flag) goes back to the latest earlier step
that verifies, saying so; without it a corrupt step is an error.
Orbax writes each step to a temporary folder and renames it when complete: a crash mid-save
leaves a ``*.orbax-checkpoint-tmp*`` folder, which is never taken as a checkpoint and is
removed at the next save.
Errors are one line: Orbax's own error logs and the "Event loop is closed" tracebacks its
reader threads print after a failed read are kept off the terminal (``quiet``).
"""
from __future__ import annotations

import contextlib
import logging
import re
import shutil
import sys
import zlib
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
import orbax.checkpoint as ocp

FORMAT_VERSION = 2  # 2: meta holds per-array checksums
READABLE_VERSIONS = (1, 2)  # 1: written before checksums; restored unverified, with a warning


class CheckpointError(RuntimeError):
    """A missing, partial, corrupt or incompatible checkpoint (the message says which and why)."""


def _abs(path) -> Path:
    return Path(path).expanduser().resolve()


def _one_line(e: BaseException, limit: int = 240) -> str:
    """The first line of an exception's message, without TensorStore's spec dump, at most ``limit`` chars."""
    s = (str(e).strip().splitlines() or [type(e).__name__])[0]
    s = s.split(" See full TensorStore details")[0]
    return s if len(s) <= limit else s[:limit] + " ..."


# ------------------------------------------------------------------------------------------
# Noise
# ------------------------------------------------------------------------------------------
def _drop_closed_loop(default):
    def hook(u):
        if isinstance(u.exc_value, RuntimeError) and "Event loop is closed" in str(u.exc_value):
            return  # a TensorStore read finishing after Orbax gave up on a failed restore
        default(u)

    return hook


def quiet() -> None:
    """Keep Orbax/absl noise off the terminal (the CLIs call this once): absl logs only fatal
    messages, and the "Event loop is closed" tracebacks and unretrieved-future logs of TensorStore
    reads that finish after a failed restore are dropped (other unraisable exceptions are still
    printed)."""
    try:
        from absl import logging as absl_logging

        absl_logging.set_verbosity(absl_logging.FATAL)
    except ImportError:  # pragma: no cover
        pass
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    # TensorStore reads still in flight when a corrupt restore fails end as futures whose error
    # nobody retrieves; asyncio logs each ("Future exception was never retrieved") when it is
    # collected. The restore error itself is reported.
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    if not getattr(sys.unraisablehook, "_jaxnav_quiet", False):
        sys.unraisablehook = _drop_closed_loop(sys.unraisablehook)
        sys.unraisablehook._jaxnav_quiet = True


@contextlib.contextmanager
def _muted():
    """Orbax logs a traceback (through absl) before raising; the raised error is reported instead."""
    log = logging.getLogger("absl")
    old = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(old)


# ------------------------------------------------------------------------------------------
# Checksums
# ------------------------------------------------------------------------------------------
def leaf_paths(tree: Any) -> list[str]:
    """Readable tree paths of the leaves (``.params['params']['Dense_0']['kernel']``), flatten order."""
    return [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def _host(x) -> np.ndarray:
    if jax.dtypes.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.ascontiguousarray(np.asarray(x))


def crc32(x) -> str:
    """CRC-32 (hex) of an array's dtype, shape and bytes."""
    a = _host(x)
    c = zlib.crc32(f"{a.dtype.str}{a.shape}".encode())
    return f"{zlib.crc32(memoryview(a).cast('B'), c):08x}"


def checksums(tree: Any) -> dict:
    """``{item key: {path, dtype, shape, crc32}}`` of the saved (non-empty) leaves. A leaf spread
    over several hosts (not fully addressable here) gets ``crc32: None`` and is not verified."""
    out = {}
    for i, (path, x) in enumerate(zip(leaf_paths(tree), jax.tree.leaves(tree))):
        if x.size == 0:
            continue
        whole = getattr(x, "is_fully_addressable", True)
        out[f"{i:05d}"] = {"path": path, "dtype": str(x.dtype), "shape": list(x.shape),
                           "crc32": crc32(x) if whole else None}
    return out


# ------------------------------------------------------------------------------------------
# Saving
# ------------------------------------------------------------------------------------------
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
    """Save ``state`` and ``meta`` (plus the arrays' checksums) at ``step`` and wait until it is on disk."""
    meta = dict(meta, format_version=FORMAT_VERSION, step=int(step), checksums=checksums(state))
    try:
        with _muted():
            mngr.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(_to_items(state)),
                                                         meta=ocp.args.JsonSave(meta)), force=True)
            mngr.wait_until_finished()
    except Exception as e:  # full disk, unwritable folder, ...
        raise CheckpointError(f"could not save checkpoint step {step} in {mngr.directory}: {_one_line(e)}") from None


# ------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------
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


def _steps(d: Path, step: int | None) -> tuple[list[int], int]:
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
    return steps, step


def read_meta(directory, step: int | None = None) -> tuple[int, dict]:
    """(step, meta) of the given or latest complete checkpoint; CheckpointError if none is usable."""
    d = _abs(directory)
    _, step = _steps(d, step)
    mngr = ocp.CheckpointManager(d, item_names=("state", "meta"))
    try:
        with _muted():
            meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    except Exception as e:  # corrupt JSON or missing files
        raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) has unreadable metadata: "
                              f"{_one_line(e)}") from None
    finally:
        mngr.close()
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version not in READABLE_VERSIONS:
        raise CheckpointError(f"checkpoint {d / str(step)} has format_version={version!r}; this jaxnav reads "
                              f"format_version {', '.join(map(str, READABLE_VERSIONS))}")
    if version >= 2 and not isinstance(meta.get("checksums"), dict):
        raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) has no array checksums in its metadata")
    return step, meta


def _item_path(key: str, meta: dict, paths: list[str]) -> str:
    stored = (meta.get("checksums") or {}).get(key, {})
    return stored.get("path") or (paths[int(key)] if int(key) < len(paths) else f"item {key}")


def _read_items(d: Path, step: int, meta: dict, target: dict, paths: list[str]) -> dict:
    """The arrays ``target`` (item key -> ShapeDtypeStruct) of step ``step``, each verified against
    its stored checksum (when the checkpoint has them)."""
    sums = meta.get("checksums")
    mngr = ocp.CheckpointManager(d, item_names=("state", "meta"))
    try:
        with _muted():
            items = mngr.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(target)))["state"]
    except Exception as e:
        chain, x = [], e
        while x is not None and len(chain) < 20:
            chain.append(x)
            x = x.__cause__ or x.__context__
        m = re.search(r"""["'](\d{5})/""", " ".join(str(c) for c in chain))
        where = f": cannot read array {_item_path(m.group(1), meta, paths)}" if m else ""
        reason = re.sub(r' in OCDBT database at local file "[^"]*"', "", _one_line(chain[-1]))
        what = "is corrupt" if isinstance(sums, dict) else "is corrupt or does not match this config's state"
        raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) {what}{where} ({reason})") from None
    finally:
        mngr.close()
    if isinstance(sums, dict):
        for key, want in sums.items():
            if want.get("crc32") is None or not getattr(items[key], "is_fully_addressable", True):
                continue
            got = crc32(items[key])
            if got != want["crc32"]:
                raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) is corrupt: array "
                                      f"{want.get('path')} fails its checksum (stored crc32 {want['crc32']}, "
                                      f"read {got})")
    return items


def _one_device():
    return jax.sharding.SingleDeviceSharding(jax.local_devices()[0])


def _restore_step(d: Path, abstract_state: Any, step: int, warn: Callable[[str], None]) -> tuple[Any, dict]:
    step, meta = read_meta(d, step)
    leaves, treedef = jax.tree.flatten(abstract_state)
    paths = leaf_paths(abstract_state)
    # Leaves without a sharding restore onto the first local device, whatever layout saved them
    # (a checkpoint written on a 4-device mesh restores on one device and vice versa).
    one = _one_device()
    target = _to_items([jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None) or one)
                        for x in leaves])
    sums = meta.get("checksums")
    if isinstance(sums, dict):
        for key, want in sums.items():  # the saved tree must be this config's tree
            if key not in target or int(key) >= len(paths) or want.get("path") != paths[int(key)]:
                raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) does not match this config's "
                                      f"state: array {want.get('path')} (item {key}) has no place in it")
            t = target[key]
            if list(want.get("shape", [])) != list(t.shape) or want.get("dtype") != str(t.dtype):
                raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) does not match this config's "
                                      f"state: array {want['path']} is {want.get('dtype')}{list(want.get('shape', []))}"
                                      f" there, {t.dtype}{list(t.shape)} in this config")
    items = _read_items(d, step, meta, target, paths)
    if not isinstance(sums, dict):
        warn(f"checkpoint step {step} was written before checksums (format_version "
             f"{meta.get('format_version')}): its arrays are not verified")
    full = [items[f"{i:05d}"] if x.size > 0 else jax.numpy.zeros(x.shape, x.dtype) for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, full), meta


def _restore_params_step(d: Path, abstract_state: Any, step: int, warn: Callable[[str], None]) -> tuple[Any, dict]:
    """The ``params`` subtree of step ``step``, read through the layout the checkpoint stores (its
    checksums name every array's path, shape and dtype), so a checkpoint whose env state or replay
    differs from this jaxnav's (a field added to the belief state, say) still gives its network."""
    step, meta = read_meta(d, step)
    sums = meta.get("checksums")
    if not isinstance(sums, dict):  # written before checksums: only the whole state can be read
        state, meta = _restore_step(d, abstract_state, step, warn)
        return state.params, meta
    abstract = abstract_state.params
    leaves, treedef = jax.tree.flatten(abstract)
    want_paths = [".params" + p for p in leaf_paths(abstract)]
    stored = {want.get("path"): key for key, want in sums.items()}
    one = _one_device()
    full_target = {key: jax.ShapeDtypeStruct(tuple(w["shape"]), np.dtype(w["dtype"]), sharding=one)
                   for key, w in sums.items()}
    target = {key: t for key, t in full_target.items() if str(sums[key].get("path", "")).startswith(".params")}
    for path, x in zip(want_paths, leaves):
        if x.size == 0:
            continue
        key = stored.get(path)
        if key is None:
            raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) does not match this config's "
                                  f"network: it holds no array {path}")
        t = target[key]
        if list(t.shape) != list(x.shape) or str(t.dtype) != str(x.dtype):
            raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) does not match this config's "
                                  f"network: array {path} is {t.dtype}{list(t.shape)} there, {x.dtype}{list(x.shape)} "
                                  f"in this config")
    if len(target) != sum(1 for x in leaves if x.size > 0):
        extra = sorted(set(sums[k]["path"] for k in target) - set(want_paths))
        raise CheckpointError(f"checkpoint step {step} ({d / str(step)}) does not match this config's network: "
                              f"arrays {extra[:3]} have no place in it")
    items = _read_items(d, step, meta, full_target, [w.get("path", "") for w in sums.values()])
    full = [items[stored[p]] if x.size > 0 else jax.numpy.zeros(x.shape, x.dtype) for p, x in zip(want_paths, leaves)]
    return jax.tree.unflatten(treedef, full), meta


def _stderr(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr, flush=True)


def restore(directory, abstract_state: Any, step: int | None = None, fallback: bool = False,
            warn: Callable[[str], None] = _stderr, _read=_restore_step) -> tuple[Any, dict]:
    """Restore (state, meta) through the abstract tree ``abstract_state``; shapes, dtypes and every
    array's checksum are checked (``CheckpointError`` naming the step and the array).

    ``fallback``: if the given (default: latest) step fails, try the earlier complete steps, newest
    first, and return the first that verifies; each step passed over is reported through ``warn``.
    ``meta["step"]`` is the step restored.
    """
    d = _abs(directory)
    steps, step = _steps(d, step)
    candidates = [s for s in reversed(steps) if s <= step] if fallback else [step]
    first = None
    for s in candidates:
        try:
            state, meta = _read(d, abstract_state, s, warn)
        except CheckpointError as e:
            first = first or e
            if fallback:
                warn(f"{e}; trying an earlier step")
            continue
        if s != step:
            warn(f"restored the earlier verified checkpoint step {s} instead of step {step} (--fallback)")
        return state, meta
    earlier = [s for s in steps if s < step]
    if fallback:
        raise CheckpointError(f"{first} (and no earlier step verified: {earlier or 'none saved'})")
    if earlier:
        raise CheckpointError(f"{first} (--fallback restores the latest earlier step that verifies, of {earlier})")
    raise first


def restore_params(directory, abstract_state: Any, step: int | None = None, fallback: bool = False,
                   warn: Callable[[str], None] = _stderr) -> tuple[Any, dict]:
    """``(params, meta)``: the network alone, for evaluation (``eval.py``, the benchmarks).

    Unlike ``restore`` it reads the checkpoint through the layout the checkpoint itself records, so
    only the network (``abstract_state.params``: its paths, shapes, dtypes) must match this config;
    a checkpoint of an older jaxnav whose env state differs (training resumes need ``restore``)
    still evaluates. Every array read is verified against its checksum; ``fallback`` as ``restore``.
    """
    return restore(directory, abstract_state, step, fallback, warn, _read=_restore_params_step)
