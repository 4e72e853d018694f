"""Large fixed scenes: load + evaluate time against the number of cells (issue 20, finding 9).

For each size N a scene file of N x N cells (1 m) is generated (sparse random walls and objects,
start and goal in opposite corners, ``max_steps`` 200), loaded with ``jaxnav.make("scene:PATH")``
and evaluated with ``evaluation.evaluate_policy`` (reset + one episode of
``planners.reactive.make_policy`` on each of ``--maps`` held-out maps, all in one jitted batch,
compile included: the way ``eval.py`` runs). Two ways of handing the map to the jitted function:

- ``constant``: the map closed over as a constant (what ``FixedScene`` did before issue 20). XLA
  then constant-folds everything computed from the grid (the planning grid's ``reduce-window``
  over [maps, N, N]) in its slow evaluator at compile time;
- ``opaque``: ``FixedScene`` now, the map behind ``lax.optimization_barrier``: it is data to XLA,
  computed on at run time like any argument.

Columns: ``make`` (parse, box decomposition, ``check_scene``), ``evaluate`` (wall time of
``evaluate_policy``), ``compile`` (XLA backend compile time inside it, from ``jax.monitoring``),
``evaluate - compile`` and that per million cells.

    python -m benchmarks.large_scene                          # sizes 500 1000 2000, both modes (~6 min, 2-core CPU)
    python -m benchmarks.large_scene --quick                  # smoke test: size 32, no files
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from jaxnav import evaluation
from jaxnav.env import NavEnv
from jaxnav.generators.scene_file import FixedScene
from jaxnav.planners import reactive
import jaxnav

MODES = ("constant", "opaque")


class ConstantScene(FixedScene):
    """``FixedScene`` as it was before issue 20: the map returned as constants of the trace."""

    def __call__(self, key):
        del key
        return jax.tree.map(jnp.asarray, self._map)


def write_scene(path: str, n: int, seed: int, max_steps: int) -> None:
    """An n x n scene: ~n/50 rectangles of walls / objects (2.5-10% of n a side), start and goal
    in cleared corners (text row 0 is the top of the map)."""
    rng = np.random.default_rng(seed)
    g = np.full((n, n), ".", dtype="<U1")
    for _ in range(max(4, n // 50)):
        w, h = rng.integers(max(1, n // 40), max(2, n // 10) + 1, 2)
        x, y = rng.integers(0, n - w), rng.integers(0, n - h)
        g[y:y + h, x:x + w] = "o" if rng.random() < 0.5 else "#"
    c = max(3, n // 50)
    g[:2 * c, :2 * c] = "."
    g[-2 * c:, -2 * c:] = "."
    g[n - 1 - c, c] = "S"
    g[c, n - 1 - c] = "G"
    with open(path, "w") as f:
        f.write(f"# large_scene benchmark: {n} x {n} cells, seed {seed}\n"
                f"jaxnav-scene: 1\nresolution: 1.0\nmax_steps: {max_steps}\nmap:\n")
        f.write("\n".join("".join(row) for row in g) + "\n")


def compile_seconds():
    """A list that collects XLA backend compile durations (s) while it is registered."""
    out: list[float] = []

    def listener(event, duration, **kw):
        if event.endswith("backend_compile_duration"):
            out.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listener)
    return out


def bench(n: int, mode: str, args, tmp: str, compiles: list[float]) -> dict:
    path = os.path.join(tmp, f"scene_{n}.txt")
    if not os.path.exists(path):
        write_scene(path, n, args.seed, args.max_steps)
    t0 = time.perf_counter()
    env, params = jaxnav.make(f"scene:{path}")
    if mode == "constant":
        env = NavEnv(ConstantScene(env.generator.scene), params, name=env.name)
    make_s = time.perf_counter() - t0
    policy = reactive.make_policy(params)
    keys = evaluation.heldout_keys(0, args.maps)
    del compiles[:]
    t0 = time.perf_counter()
    res, _ = evaluation.evaluate_policy(env, params, policy, keys, batch=args.maps)
    eval_s = time.perf_counter() - t0
    comp = float(sum(compiles))
    row = {"size": n, "cells": n * n, "mode": mode, "maps": args.maps, "boxes": env.generator.max_boxes,
           "make_s": round(make_s, 2), "evaluate_s": round(eval_s, 2), "compile_s": round(comp, 2),
           "evaluate_minus_compile_s": round(eval_s - comp, 2),
           "per_mcell_s": round((eval_s - comp) / (n * n / 1e6), 2),
           "success_rate": res["success"]["rate"], "timeout_rate": res["timeout"]["rate"]}
    print(f"N={n:5d} {mode:8s} make {make_s:6.2f} s  evaluate {eval_s:7.2f} s  (compile {comp:6.2f} s)", flush=True)
    return row


def table(rows) -> str:
    lines = ["| N × N | cells | map passed | make (s) | evaluate (s) | compile (s) | evaluate − compile (s) | "
             "per M cells (s) |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['size']} × {r['size']} | {r['cells'] / 1e6:.2f} M | {r['mode']} | {r['make_s']:.2f} | "
                     f"{r['evaluate_s']:.1f} | {r['compile_s']:.1f} | {r['evaluate_minus_compile_s']:.1f} | "
                     f"{r['per_mcell_s']:.2f} |")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.large_scene", description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000], help="scene sizes N (N x N cells)")
    p.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    p.add_argument("--maps", type=int, default=4, help="held-out maps (episodes) per evaluation")
    p.add_argument("--max-steps", type=int, default=200, help="episode length written into the scene")
    p.add_argument("--seed", type=int, default=0, help="seed of the generated scenes")
    common.add_output_args(p, "large_scene", "smoke test: size 32, 2 maps, no result files unless --save")
    args = p.parse_args(argv)
    for name in ("maps", "max_steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}={getattr(args, name)}: must be >= 1")
    if any(n < 16 for n in args.sizes):
        p.error(f"--sizes {args.sizes}: every size must be >= 16 cells")
    if args.quick:
        args.sizes, args.maps = [32], 2
    return args


def main(argv=None):
    args = parse_args(argv)
    meta = {"command": common.command("large_scene", argv), "args": vars(args)}
    compiles = compile_seconds()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            for mode in args.modes:
                rows.append(bench(n, mode, args, tmp, compiles))
    md = table(rows)
    paths = None
    if common.wants_files(args):
        notes = [f"Each row: a fresh `jaxnav.make` and one `evaluation.evaluate_policy` call ({args.maps} maps in one "
                 "jitted batch: reset, a rollout of `max_steps` steps of the reactive policy, L8 on the device, "
                 "the exact L* on the host); wall times, compile included. `constant`: the map closed over as a "
                 "constant (FixedScene before issue 20); `opaque`: FixedScene now (`lax.optimization_barrier`).",
                 "`evaluate − compile` grows with the cells (grid work at run time: planning grid, L8, the map in "
                 "the state); the compile time of `opaque` does not depend on the size, that of `constant` does "
                 "(XLA constant-folds the [maps, N, N] grid computations).",
                 "Other jobs on the CPU inflate every time (see the load average above), the `constant` compile "
                 "times most; compare the two modes of one size."]
        paths = common.save_results(args.name, rows, dict(meta, notes=notes), md, args.results_dir)
    common.print_table(md, paths)
    return rows


if __name__ == "__main__":
    main()
