"""What the benchmark scripts share: the machine a number was measured on, the result files, the
command line of a run, and the random-action rollout that several scripts time.

``describe()`` records what a number was measured on (CPU model, cores, memory, JAX and its
devices, the date); it never records the host name. ``save_results(name, rows, meta, table)``
writes ``benchmarks/results/{name}_{tag}.json`` and ``.md``, where ``tag`` is ``cpu`` or
``gpu-<model>`` (e.g. ``env_throughput_gpu-h100.md``), atomically (temp file, then
``os.replace``), so an interrupted run never leaves a half-written result.

``heldout_episodes`` is the held-out evaluation of a learner or demonstrator (one episode a map).
``make_rollout`` is the timed loop of ``env_throughput``, ``mjx_throughput`` and ``peers``:
``jax.jit(lax.scan(jax.vmap(env.step)))`` with uniform random actions, per-env keys split every
step, the observation and reward folded into a per-env checksum (so XLA cannot drop the ray
casts as dead code) and the env state donated. ``draw_pool`` / ``states_for`` give it its maps.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform as _platform
import re
import shlex
import statistics
import sys
import tempfile
import time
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


def command(script: str, argv=None) -> str:
    """The command line that reproduces this run of ``benchmarks.<script>`` (for the result files)."""
    return f"python -m benchmarks.{script} " + shlex.join(sys.argv[1:] if argv is None else argv)


def fmt_rate(x: float) -> str:
    return f"{x:,.0f}"


def error_status(e: Exception) -> tuple[str, str]:
    """(status, message) of a measurement that raised: ``out of memory`` or ``error: <type>``."""
    msg = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
    if "RESOURCE_EXHAUSTED" in str(e) or "out of memory" in str(e).lower():
        return "out of memory", msg
    return f"error: {type(e).__name__}", msg


def print_table(table: str, paths) -> None:
    """The final table of a run, then the result files it wrote (if any)."""
    print()
    print(table)
    if paths:
        print("\nwrote " + ", ".join(paths))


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


def loadavg() -> list[float] | None:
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
        "loadavg_1_5_15": loadavg(),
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


def optimal_lengths(params):
    """L* (m) of each map of a batch, for SPL: ``evaluation.optimal_lengths`` (the exact optimum,
    cached by map content), as a function of the batched maps."""
    from jaxnav import evaluation

    return lambda maps: evaluation.optimal_lengths(maps, params)



def heldout_episodes(env, params, keys, policy_of, stochastic: bool = False):
    """The benchmarks' held-out episode: ``env.reset`` on each map key [n], then ``evaluation.rollout``
    (keyed by ``fold_in(keys[0], 1)``, ``max_steps``) under ``policy_of(obs, state)``, the policy for the
    reset maps (a learner's ``lambda obs, state: algo.policy(p)``, a demonstrator's ``prepare``).
    Returns (per-robot first-episode outcomes, reset states); traceable, the caller jits."""
    import jax
    from jaxnav import evaluation

    obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    out, _ = evaluation.rollout(env, params, policy_of(obs, st), obs, st, jax.random.fold_in(keys[0], 1),
                                params.max_steps, stochastic=stochastic)
    return out, st

def tree_bytes(tree) -> int:
    import jax

    return sum(int(x.nbytes) for x in jax.tree.leaves(tree))


def draw_pool(env, params, n: int, chunk: int, seed: int = 0):
    """``n`` env states from ``env.reset`` (one jit, called per chunk)."""
    import jax
    import jax.numpy as jnp

    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    chunk = min(chunk, n)
    parts = []
    for i in range(0, n, chunk):
        k = keys[i:i + chunk]
        if k.shape[0] < chunk:  # pad the last chunk to the compiled shape
            k = jnp.concatenate([k, keys[:chunk - k.shape[0]]])
        _, st = reset(k, params)
        parts.append(st)
    jax.block_until_ready(parts)
    pool = jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n], *parts) if len(parts) > 1 else parts[0]
    return jax.block_until_ready(pool)


def states_for(pool, n: int, env, params, recompute_obs: bool):
    """A fresh (donatable) batch of ``n`` states: the pool's first ``n``, tiled beyond the pool;
    with ``recompute_obs``, ``env``'s own cached reset observation (another ray caster or backend)."""
    import jax
    import jax.numpy as jnp

    p = jax.tree.leaves(pool)[0].shape[0]
    if n <= p:
        st = jax.tree.map(lambda x: jnp.array(x[:n], copy=True), pool)
    else:
        reps = -(-n // p)
        st = jax.tree.map(lambda x: jnp.tile(x, (reps,) + (1,) * (x.ndim - 1))[:n], pool)
    if recompute_obs:
        obs = jax.jit(jax.vmap(env.observation, in_axes=(0, 0, None)))(
            jax.random.split(jax.random.PRNGKey(7), n), st, params)
        st = st.replace(reset_obs=obs)
    return jax.block_until_ready(st)


def batch_sharding(n: int):
    """NamedSharding of the env batch over all devices (None on one device or if n doesn't divide)."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devs = jax.devices()
    if len(devs) == 1 or n % len(devs):
        return None
    return NamedSharding(Mesh(devs, ("batch",)), PartitionSpec("batch"))


def make_rollout(env, params, n: int, steps: int):
    """``jit(rollout)``, ``rollout(state, key) -> (state, checksum [n], episodes ended [n])``:
    ``steps`` steps of ``n`` envs with uniform random actions, the state donated."""
    import jax
    import jax.numpy as jnp
    from jaxnav.types import NUM_ACTIONS

    sharding = batch_sharding(n)
    shard = (lambda x: jax.lax.with_sharding_constraint(x, sharding)) if sharding is not None else (lambda x: x)

    def env_step(k, s):
        ka, ks = jax.random.split(k)
        a = jax.random.randint(ka, (), 0, NUM_ACTIONS)
        obs, s, r, term, trunc, _ = env.step(ks, s, a, params)
        return s, obs.sum() + r, (term | trunc).astype(jnp.int32)

    vstep = jax.vmap(env_step)

    def rollout(state, key):
        def body(carry, k):
            s, acc, done = carry
            s, c, d = vstep(shard(jax.random.split(k, n)), s)
            return (s, acc + c, done + d), None

        init = (state, jnp.zeros((n,), jnp.float32), jnp.zeros((n,), jnp.int32))
        (state, acc, done), _ = jax.lax.scan(body, init, jax.random.split(key, steps))
        return state, acc, done

    return jax.jit(rollout, donate_argnums=0)


def time_calls(roll, state, key, repeats: int):
    """One first call of ``roll`` (compile, if not yet, + run), then ``repeats`` timed calls, each
    on the state the last one returned (donated). Returns (first call s, [timed call s], episodes
    ended over all calls); raises if the observation checksum went non-finite."""
    import jax
    import jax.numpy as jnp

    t0 = time.perf_counter()
    state, acc, done = roll(state, key)
    jax.block_until_ready((state, acc, done))
    first = time.perf_counter() - t0
    times, total_done = [], int(done.sum())
    for i in range(repeats):
        t0 = time.perf_counter()
        state, acc, done = roll(state, jax.random.PRNGKey(100 + i))
        jax.block_until_ready((state, acc, done))
        times.append(time.perf_counter() - t0)
        total_done += int(done.sum())
    if not bool(jnp.isfinite(acc).all()):
        raise FloatingPointError("non-finite observation checksum")
    return first, times, total_done


def rate_row(n: int, steps: int, repeats: int, times: list[float], first: float, lower_s: float,
             compile_s: float) -> dict:
    """The timing fields of one ``make_rollout`` measurement: best / median steps/s and the rest."""
    best, med = min(times), statistics.median(times)
    return {"status": "ok", "n_envs": n, "steps_per_call": steps, "repeats": repeats,
            "best_s": best, "median_s": med,
            "steps_per_s_best": n * steps / best, "steps_per_s_median": n * steps / med,
            "first_call_s": first, "lower_s": lower_s, "compile_s": compile_s}
