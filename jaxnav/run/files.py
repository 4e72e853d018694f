"""Run folders: atomic JSON writes and the append-only metrics file."""
from __future__ import annotations

import json
import os
from pathlib import Path


def write_json(path, obj) -> None:
    """Write JSON atomically (a temporary file, then rename): no half-written file on a crash."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=float))
    os.replace(tmp, path)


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
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)


def append_metrics(path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row, default=float) + "\n")
        f.flush()
