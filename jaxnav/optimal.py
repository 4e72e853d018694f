"""The exact optimum behind SPL: the shortest collision-free path of the disc robot at any heading
(SPEC §3 "SPL"; issue 11), from its true start to the success disc around the goal.

The robot collides when its rim comes within ``d_col`` of a box, so its centre must keep
``rho = robot_radius + d_col`` from every box: the free space is the map minus the boxes grown by
a disc of radius rho (rounded boxes), shrunk by rho from the border. Success fires when the
centre is within ``d_win`` of the goal, so a path ends on that disc. The shortest path to a
convex target bends only at obstacle corners and ends with a straight, radial segment toward
the goal; it is found on a visibility graph:

- **Nodes**: the start and the convex corners of the grown boxes that lie inside no other grown
  box and inside the border (a corner inside another obstacle is never on a shortest path).
- **Edges**: corner pairs whose segment misses the interior of every grown box (exact slab
  tests, ``geometry.slab``, in two coordinate frames), weighted by length.
- **Goal term**: from each node, ``max(|p - g| - d_win, 0)`` if the radial segment to the disc is
  free.
- **Search**: a dense Dijkstra (N pops of the nearest unsettled node, fixed shapes, jitted and
  vmapped over maps).

Rounded boxes have arcs; two polygon models bracket them (``MODELS``):

- ``"upper"``: square-grown boxes (they contain the rounded ones) → an upper bound, up to about
  (2 − π/2)·rho ≈ 0.23 m long per 90° corner the path turns around;
- ``"lower"``: octagons, the corners chamfered on the arc's chord (inside the rounded boxes) → a
  lower bound, at most ρ(π/2 − √2) ≈ 0.04 m short per 90° corner.

So L_lower ≤ (true optimum) ≤ L_upper. ``L*`` for SPL is the lower bound: no path the robot can
drive in the env (its collisions are swept along each step, ``world.swept_collision``) is shorter.
The implementation error (the ``EPS`` shrink that lets paths graze corners, 1e-4 m per contact,
and float32) is tested apart from this model error against a brute-force NumPy reference
(tests/test_optimal.py). The 8-connected grid length ``grid.shortest_path_length`` stays
available as ``L8``, value iteration's own metric.

Sizes: every box gives 4 (upper) or 8 (lower) candidate corners; ``lengths`` prunes them per map,
compacts the survivors to a node count shared by the batch (rounded up to a multiple of 16,
so few shapes compile) and runs the graph in batches of ``batch`` maps, always on the CPU: it is
evaluation-time host work (cached), and XLA:GPU spends minutes compiling its reductions.
"""
from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import geometry

MODELS = ("lower", "upper")
_WORK = 1 << 27  # segment-box tests per jitted call (bounds the memory of one call to ~1-2 GB)
EPS = 1e-4  # m: obstacles shrink by this for the interior tests, so paths may graze corners and edges
_INF = float("inf")


def _corners(boxes: jax.Array, rho: float, model: str) -> jax.Array:
    """Candidate corners [K, C, 2] of each grown box (C = 4 square corners or 8 octagon vertices)."""
    x0, y0, x1, y1 = boxes[0], boxes[1], boxes[2], boxes[3]
    if model == "upper":
        pts = [(x0 - rho, y0 - rho), (x1 + rho, y0 - rho), (x1 + rho, y1 + rho), (x0 - rho, y1 + rho)]
    else:
        pts = [(x0 - rho, y0), (x0, y0 - rho), (x1, y0 - rho), (x1 + rho, y0),
               (x1 + rho, y1), (x1, y1 + rho), (x0, y1 + rho), (x0 - rho, y1)]
    return jnp.stack([jnp.stack([px, py], -1) for px, py in pts], axis=1)


def _frames(boxes: jax.Array, rho: float, model: str, shrink: float):
    """The grown boxes as slab bounds in the (x, y) frame and, for octagons, the (u, v) = (x + y,
    y − x) frame, each shrunk by ``shrink`` (in its own frame's units). Returns [(lo_a, lo_b,
    hi_a, hi_b)] per frame, each [K]."""
    x0, y0, x1, y1 = boxes[0], boxes[1], boxes[2], boxes[3]
    g = rho - shrink
    out = [(x0 - g, y0 - g, x1 + g, y1 + g)]
    if model == "lower":
        s = rho - shrink * np.sqrt(2.0)  # the chamfer lines sit rho from the box in u and v
        out.append((x0 + y0 - s, y0 - x1 - s, x1 + y1 + s, y1 - x0 + s))
    return out


def _to_frame(p: jax.Array, frame: int) -> jax.Array:
    return p if frame == 0 else jnp.stack([p[..., 0] + p[..., 1], p[..., 1] - p[..., 0]], -1)


def segment_free(a: jax.Array, b: jax.Array, frames, valid: jax.Array) -> jax.Array:
    """Whether segment a→b [2] misses the interior of every grown box (convex: the intersection
    of the frames' slab intervals is empty or a point)."""
    t_lo, t_hi = jnp.float32(0.0), jnp.float32(1.0)
    lo_t = jnp.full(valid.shape, 0.0, jnp.float32)
    hi_t = jnp.full(valid.shape, 1.0, jnp.float32)
    for f, (la, lb, ha, hb) in enumerate(frames):
        pa, pb = _to_frame(a, f), _to_frame(b, f)
        inv = geometry._safe_inv(pb - pa)
        t_in, t_out = geometry.slab(pa, inv[0], inv[1], la, lb, ha, hb)
        lo_t, hi_t = jnp.maximum(lo_t, t_in), jnp.minimum(hi_t, t_out)
    del t_lo, t_hi
    return ~jnp.any(valid & (lo_t < hi_t))


def _inside_any(p: jax.Array, frames, valid: jax.Array) -> jax.Array:
    """Whether point p [2] lies in the interior of some grown box."""
    ins = valid
    for f, (la, lb, ha, hb) in enumerate(frames):
        q = _to_frame(p, f)
        ins = ins & (q[0] > la) & (q[0] < ha) & (q[1] > lb) & (q[1] < hb)
    return jnp.any(ins)


def _nodes(m, rho: float, size: jax.Array, model: str):
    """All candidate nodes [1 + K·C, 2] (the start first) and which survive pruning [1 + K·C]."""
    frames = _frames(m.boxes, rho, model, EPS)
    c = _corners(m.boxes, rho, model)  # [K, C, 2]
    k, nc = c.shape[0], c.shape[1]
    pts = c.reshape(k * nc, 2)
    own_valid = jnp.repeat(m.box_valid, nc)
    inside = jax.vmap(lambda p: _inside_any(p, frames, m.box_valid))(pts)
    in_map = jnp.all((pts >= rho - EPS) & (pts <= size - rho + EPS), axis=-1)
    keep = own_valid & ~inside & in_map
    start = m.start.astype(jnp.float32)
    return jnp.concatenate([start[None], pts]), jnp.concatenate([jnp.ones((1,), bool), keep])


def _graph(pts: jax.Array, keep: jax.Array, m, goal: jax.Array, rho: float, d_win: float, model: str):
    """Dijkstra on the visibility graph of the nodes ``pts`` [N, 2] (node 0 the start): (distance
    from the start [N], predecessor [N], goal term [N], end point on the disc [N, 2])."""
    frames = _frames(m.boxes, rho, model, EPS)
    n = pts.shape[0]
    # [N, N], in rows of ~_WORK segment-box tests (one clutter-250 map: N ~ 3,600 nodes, K ~ 900 boxes)
    row = lambda a: jax.vmap(lambda b: segment_free(a, b, frames, m.box_valid))(pts)
    rows = max(1, _WORK // max(n * int(m.boxes.shape[-1]), 1))
    free = jax.vmap(row)(pts) if rows >= n else jax.lax.map(row, pts, batch_size=rows)
    dist_pp = jnp.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    w = jnp.where(free & keep[:, None] & keep[None, :], dist_pp, _INF)
    to_g = goal[None, :] - pts
    dg = jnp.linalg.norm(to_g, axis=-1)
    end = pts + to_g * (jnp.maximum(dg - d_win, 0.0) / jnp.maximum(dg, 1e-12))[:, None]  # nearest disc point
    end_free = jax.vmap(lambda a, b: segment_free(a, b, frames, m.box_valid))(pts, end)
    tail = jnp.where(keep & end_free, jnp.maximum(dg - d_win, 0.0), _INF)

    def pop(_, c):
        dist, pred, done = c
        u = jnp.argmin(jnp.where(done, _INF, dist))
        done = done.at[u].set(True)
        cand = dist[u] + w[u]
        better = cand < dist
        return jnp.where(better, cand, dist), jnp.where(better, u, pred), done

    dist0 = jnp.full((n,), _INF, jnp.float32).at[0].set(0.0)
    dist, pred, _ = jax.lax.fori_loop(0, n, pop, (dist0, jnp.zeros((n,), jnp.int32), ~keep))
    return dist, pred, tail, end


def _graph_length(pts, keep, m, goal, rho: float, d_win: float, model: str):
    dist, _, tail, _ = _graph(pts, keep, m, goal, rho, d_win, model)
    return jnp.min(dist + tail)


@functools.partial(jax.jit, static_argnames=("rho", "resolution", "model"))
def _prune(maps, rho: float, resolution: float, model: str):
    size = maps.size(resolution)
    return jax.vmap(lambda m: _nodes(m, rho, size, model))(maps)


@functools.partial(jax.jit, static_argnames=("n_nodes", "rho", "d_win", "model"))
def _solve(maps, pts, keep, targets, n_nodes: int, rho: float, d_win: float, model: str):
    def one(m, p, k, t):
        order = jnp.argsort(~k, stable=True)[:n_nodes]  # the start (index 0, kept) stays first
        return _graph_length(p[order], k[order], m, t, rho, d_win, model)

    return jax.vmap(one)(maps, pts, keep, targets)


def lengths(maps, params, model: str = "lower", target=None, batch: int = 64) -> np.ndarray:
    """Exact-model shortest path lengths [B] (m) for batched maps (``state.map`` of B robots):
    from each start to the disc of radius ``d_win`` around ``target`` (default: the goals),
    ``inf`` if none exists. ``model``: ``"lower"`` (chamfered, the L* of SPL) or ``"upper"``."""
    if model not in MODELS:
        raise ValueError(f"model={model!r}: allowed values are {', '.join(map(repr, MODELS))}")
    rho = float(params.robot_radius + params.d_col)
    d_win = float(params.d_win)
    targets = maps.goal if target is None else target
    b = maps.grid.shape[0]
    cpu = jax.devices("cpu")[0]
    maps, targets = jax.device_put((maps, targets), cpu)
    out = []
    with jax.default_device(cpu):  # host work: XLA:GPU takes minutes to compile the graph's reductions
        for i in range(0, b, batch):
            sl = jax.tree.map(lambda x: x[i:i + batch], maps)
            t = targets[i:i + batch]
            pts, keep = _prune(sl, rho, float(params.resolution), model)
            need = int(np.max(np.sum(np.asarray(keep), axis=1)))
            n_nodes = min(pts.shape[1], -(-need // 16) * 16)
            # The segment tests hold [maps, N, N, K] values: cap them near _WORK values per call
            # (clutter maps have ~150 boxes and ~1000 corners: 64 of them at once needed 30 GB).
            k = int(sl.boxes.shape[-1])
            sub = max(1, min(pts.shape[0], _WORK // max(n_nodes * n_nodes * k, 1)))
            sub = 1 << (sub.bit_length() - 1)  # a power of two: few shapes compile
            for j in range(0, pts.shape[0], sub):
                cut = lambda x: x[j:j + sub]
                out.append(np.asarray(_solve(jax.tree.map(cut, sl), cut(pts), cut(keep), cut(t), n_nodes, rho, d_win,
                                             model)))
    return np.concatenate(out) if out else np.zeros((0,), np.float32)


def cache_key(maps, params, model: str) -> str:
    """Content hash of the maps (grid, boxes, start, goal) and the parameters L* depends on."""
    h = hashlib.sha256()
    for x in (maps.grid, maps.boxes, maps.box_valid, maps.start, maps.goal):
        a = np.ascontiguousarray(np.asarray(x))
        h.update(str(a.shape).encode() + a.dtype.str.encode() + a.tobytes())
    h.update(repr((model, float(params.resolution), float(params.robot_radius), float(params.d_col),
                   float(params.d_win), bool(params.round_trip))).encode())
    return h.hexdigest()[:24]


def cached_lengths(maps, params, model: str = "lower", cache_dir=None) -> np.ndarray:
    """``lengths``, read from / written to ``cache_dir`` (default
    ``~/.cache/jaxnav/optimal``) under the content hash of the maps, so a second evaluation of the
    same held-out set reuses it. For a round trip the return leg adds L(goal → start's disc) − d_win:
    a return from any point p of the goal's disc is at least that long, as g → p is a straight move
    inside the goal's disc (free space around every goal: the generators clear it)."""
    d = Path(cache_dir) if cache_dir is not None else Path.home() / ".cache" / "jaxnav" / "optimal"
    path = d / f"{cache_key(maps, params, model)}.npy"
    if path.exists():
        try:
            return np.load(path)
        except (OSError, ValueError):
            path.unlink(missing_ok=True)  # a corrupt cache entry is recomputed
    out = lengths(maps, params, model)
    if params.round_trip:  # and back: from the goal's disc to the start's disc
        back = lengths(maps.replace(start=maps.goal), params, model, target=maps.start)
        out = out + np.maximum(back - params.d_win, 0.0)
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")  # one per process: parallel writers do not collide
        np.save(tmp, out)
        tmp.replace(path)
    except OSError:
        pass  # an unwritable cache only costs the recomputation
    return out


def path(m, params, model: str = "lower") -> np.ndarray:
    """The optimal polyline [n, 2] (start, corners, the point on the goal's success disc) of one
    unbatched map ``m``, for figures (``viewer``); empty [0, 2] if the goal cannot be reached."""
    if model not in MODELS:
        raise ValueError(f"model={model!r}: allowed values are {', '.join(map(repr, MODELS))}")
    rho, d_win = float(params.robot_radius + params.d_col), float(params.d_win)
    cpu = jax.devices("cpu")[0]
    m = jax.device_put(m, cpu)
    with jax.default_device(cpu):
        maps = jax.tree.map(lambda x: x[None], m)
        pts, keep = _prune(maps, rho, float(params.resolution), model)
        dist, pred, tail, end = jax.jit(_graph, static_argnames=("rho", "d_win", "model"))(
            pts[0], keep[0], m, m.goal, rho=rho, d_win=d_win, model=model)
    dist, pred, tail, end, pts = map(np.asarray, (dist, pred, tail, end, pts[0]))
    total = dist + tail
    last = int(np.argmin(total))
    if not np.isfinite(total[last]):
        return np.zeros((0, 2), np.float32)
    chain = [last]
    while chain[-1] != 0 and len(chain) <= len(pts):
        chain.append(int(pred[chain[-1]]))
    return np.concatenate([pts[chain[::-1]], end[last][None]]).astype(np.float32)
