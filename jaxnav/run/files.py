"""Run folders: strict JSON, atomic JSON writes, the append-only metrics file and the run lock.

Strict JSON: ``NaN``/``Infinity`` are not JSON, so every file written here holds ``null`` where a
value is not finite, with a sibling ``"<key>_note"`` giving the reason (``strict``); a caller can
set its own reason by putting the note in first. ``json.dumps(..., allow_nan=False)`` guards it.
"""
from __future__ import annotations

import errno
import json
import math
import os
from pathlib import Path

import numpy as np


def _plain(x):
    """NumPy scalars and 0-d arrays as Python numbers; everything else unchanged."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if hasattr(x, "__array__") and not isinstance(x, (str, bytes, list, tuple, dict)):  # jax arrays
        return np.asarray(x).tolist()
    return x


def _bad(x) -> str | None:
    """'nan', 'inf' or '-inf' for a non-finite float, else None."""
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return None


def strict(obj):
    """A copy of ``obj`` that ``json.dumps(allow_nan=False)`` accepts: each non-finite float becomes
    ``None`` and its dict gets ``"<key>_note": "not finite (nan)"`` (kept if already set); a list
    holding one is noted on the key of the list."""
    obj = _plain(obj)
    if isinstance(obj, dict):
        out, notes = {}, {}
        for k, v in obj.items():
            v = _plain(v)
            bad = _bad(v)
            if bad is None and isinstance(v, (list, tuple)):
                kinds = [b for b in (_bad(_plain(e)) for e in v) if b]
                bad = kinds[0] if kinds else None
            if bad is not None:
                notes[f"{k}_note"] = f"not finite ({bad})"
            out[k] = strict(v)
        for k, note in notes.items():
            out.setdefault(k, note)
        return out
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if _bad(obj) is not None:
        return None
    return obj


def dumps(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (``strict``; no NaN/Infinity tokens)."""
    return json.dumps(strict(obj), allow_nan=False, **kw)


def write_json(path, obj) -> None:
    """Write strict JSON atomically (a temporary file, then rename): no half-written file on a crash."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(dumps(obj, indent=2))
    os.replace(tmp, path)


def read_json(path, what: str = "JSON file") -> dict:
    """Parse a JSON file; ``ValueError`` naming the file and the position on bad JSON (a UTF-8 BOM is accepted)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"{what} {path} is not UTF-8 text: {e}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{what} {path} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None


def read_metrics(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a line cut by a crash: ignore it
                pass
    return rows


def truncate_metrics(path, max_update: int) -> None:
    """Keep the metric rows up to ``max_update`` (a resume replays what came after the checkpoint)."""
    rows = [r for r in read_metrics(path) if r.get("update", 0) <= max_update]
    tmp = Path(str(path) + ".tmp")
    tmp.write_text("".join(dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)


def append_metrics(path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(dumps(row) + "\n")
        f.flush()


# ------------------------------------------------------------------------------------------
# The run lock
# ------------------------------------------------------------------------------------------
LOCK_NAME = ".lock"


class RunLocked(RuntimeError):
    """Another live process holds the run folder's lock."""


class RunLock:
    """An exclusive ``fcntl.flock`` on ``<run>/.lock``, which holds the owner's pid.

    The kernel drops a flock when its process dies (``kill -9`` included), so a lock file left
    by a dead process is simply taken over. ``acquire`` fails at once (``RunLocked``, naming the
    folder and the holder's pid) while a live process holds it. ``release`` removes the file
    while still holding the lock; an ``acquire`` that raced with it sees the file replaced and
    retries, so two processes never both hold the folder.
    """

    def __init__(self, run_dir):
        self.path = Path(run_dir) / LOCK_NAME
        self.fd: int | None = None

    def acquire(self) -> "RunLock":
        import fcntl

        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                os.close(fd)
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                try:
                    pid = self.path.read_text().strip() or "?"
                except OSError:
                    pid = "?"
                raise RunLocked(f"run folder {self.path.parent} is in use by another process (pid {pid}, "
                                f"lock file {self.path}); wait for it to finish or use another --run-name") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # released (and removed) between our open and flock: try the new file
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self.fd = fd
            return self
        raise RunLocked(f"could not take the lock {self.path}")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink()
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False
