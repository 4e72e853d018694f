"""Machine description and result files shared by the benchmark scripts.

``describe()`` records what a number was measured on (CPU model, cores, memory, JAX and its
devices, the date); it never records the host name. ``save_results(name, rows, meta, table)``
writes ``benchmarks/results/{name}_{tag}.json`` and ``.md``, where ``tag`` is ``cpu`` or
``gpu-<model>`` (e.g. ``env_throughput_gpu-h100.md``), atomically (temp file, then
``os.replace``), so an interrupted run never leaves a half-written result.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform as _platform
import re
import sys
import tempfile
from typing import Any

RESULTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")

def add_output_args(p, name: str, quick_help: str) -> None:
    """The output flags the throughput benchmarks share: ``--quick`` (a smoke test, no files unless
    ``--save``), ``--save``, ``--no-save``, ``--results-dir``, ``--name``. See ``wants_files``."""
    p.add_argument("--quick", action="store_true", help=quick_help)
    p.add_argument("--save", action="store_true", help="write result files even with --quick")
    p.add_argument("--no-save", action="store_true", help="do not write result files")
    p.add_argument("--results-dir", default=None, help="where to write results (default benchmarks/results)")
    p.add_argument("--name", default=name, help="result file stem")


def wants_files(args) -> bool:
    """Whether a run parsed with ``add_output_args`` writes result files."""
    return (not args.quick or args.save) and not args.no_save


_VENDOR_WORDS = {"nvidia", "tesla", "geforce", "quadro", "amd", "radeon", "instinct", "intel"}


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, val = line.partition(":")
                if key.strip() in ("model name", "Model", "cpu model", "Hardware"):
                    return val.strip()
    except OSError:
        pass
    return _platform.processor() or _platform.machine()


def _mem_total_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _affinity() -> int | None:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def _loadavg() -> list[float] | None:
    """1/5/15-minute load averages: other work on the machine skews CPU timings."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _devices() -> dict[str, Any]:
    import jax

    devs = jax.devices()
    d0 = devs[0]
    out: dict[str, Any] = {
        "backend": jax.default_backend(),
        "platform": d0.platform,
        "device_kind": getattr(d0, "device_kind", "unknown"),
        "count": len(devs),
    }
    try:
        stats = d0.memory_stats() or {}
        if "bytes_limit" in stats:
            out["memory_bytes_limit"] = int(stats["bytes_limit"])
    except Exception:  # memory_stats is not implemented on every backend
        pass
    return out


def describe() -> dict[str, Any]:
    """What the benchmark ran on (no host name)."""
    import jax
    import jaxlib

    mem = _mem_total_bytes()
    info: dict[str, Any] = {
        "date_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": _affinity(),
        "mem_total_bytes": mem,
        "mem_total_gib": round(mem / 2**30, 1) if mem else None,
        "loadavg_1_5_15": _loadavg(),
        "platform": _platform.platform(),
        "machine": _platform.machine(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "devices": _devices(),
    }
    return info


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "unknown"


def device_tag() -> str:
    """``cpu``, or ``<backend>-<model>`` for an accelerator (``gpu-h100``, ``gpu-h200``, ``tpu-v5-lite``)."""
    import jax

    backend = jax.default_backend()
    if backend == "cpu":
        return "cpu"
    kind = getattr(jax.devices()[0], "device_kind", "") or ""
    words = [w for w in re.split(r"[\s_]+", kind) if w and w.lower() not in _VENDOR_WORDS]
    model = words[0] if words else kind
    return f"{backend}-{_slug(model)}"


def _atomic_write(path: str, text: str) -> None:
    d = os.path.dirname(path)
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        os.chmod(tmp, 0o644)
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_results(name: str, rows: list[dict], meta: dict, markdown_table: str,
                 results_dir: str | None = None) -> tuple[str, str]:
    """Write ``{name}_{tag}.json`` (meta + rows) and ``{name}_{tag}.md`` (machine + table).

    ``meta`` should hold ``describe()`` under ``"machine"`` (added when missing) and the run's
    arguments. Returns the two paths.
    """
    results_dir = results_dir or RESULTS_DIR
    meta = dict(meta)
    meta.setdefault("machine", describe())
    tag = device_tag()
    base = os.path.join(results_dir, f"{name}_{tag}")
    payload = {"benchmark": name, "device_tag": tag, **meta, "rows": rows}
    _atomic_write(base + ".json", json.dumps(payload, indent=2, sort_keys=False, default=str) + "\n")

    m = meta["machine"]
    dev = m.get("devices", {})
    lines = [
        f"# {name} ({tag})",
        "",
        f"- date (UTC): {m.get('date_utc')}",
        f"- device: {dev.get('device_kind')} ×{dev.get('count')} ({dev.get('platform')})",
        f"- CPU: {m.get('cpu_model')}; {m.get('cpu_count')} logical cores "
        f"({m.get('cpu_affinity')} usable); {m.get('mem_total_gib')} GiB RAM; "
        f"load average {m.get('loadavg_1_5_15')} (at the end of the run)",
        f"- software: Python {m.get('python')}, jax {m.get('jax')}, jaxlib {m.get('jaxlib')}; {m.get('platform')}",
    ]
    cmd = meta.get("command")
    if cmd:
        lines.append(f"- command: `{cmd}`")
    lines += ["", markdown_table.rstrip(), ""]
    notes = meta.get("notes")
    if notes:
        lines += [*(notes if isinstance(notes, list) else [notes]), ""]
    _atomic_write(base + ".md", "\n".join(lines))
    return base + ".json", base + ".md"
