"""Model-based dynamic programming on the grid MDP of a map (SPEC §2 ``value_iteration``,
``policy_iteration``; thesis §4.3, Alg. 4.1 and 4.2), and the planner policy built on it.

The MDP (known transitions, the thesis's ``M = {S, A, T, r, gamma}``):

- **States**: the free cells of the planning grid, i.e. the occupancy grid with every occupied
  cell grown by the robot radius rounded up to whole cells (``grid.inflate``; the outside
  of the grid is wall) — the same grid ``evaluation.optimal_length`` measures L* on. Cells are
  (row, col) = (y index, x index).
- **Actions**: the 8 king moves ``MOVES`` (index k = direction 45°·k counter-clockwise from +x:
  E, NE, N, NW, W, SW, S, SE). A move is *allowed* from a cell when its target cell is free and,
  for a diagonal, both side cells are free too (no corner cutting) — exactly the graph of
  ``grid.bfs_distance`` / ``fast_distance``. Only allowed moves may be chosen.
- **Costs** (the thesis's r, as a cost to minimise): the length of the move made,
  ``resolution × 1`` (straight) or ``resolution × √2`` (diagonal). The goal cell is absorbing
  with cost 0 (V = 0 there).
- **Slip** (optional, ``DPConfig.slip = p``): the chosen move is made with probability 1 − p;
  with probability p/2 each the robot makes the neighbouring move (direction ±45°) instead. A
  slipped move that is not allowed (into an obstacle, across a corner) leaves the robot where it
  is and costs the length of the chosen move (the robot spent the step). ``p = 0`` is the
  deterministic shortest-path MDP.
- **gamma** (``DPConfig.gamma``) discounts the cost-to-go of the next state (eq. 4.26/4.29);
  gamma = 1 (default) makes V the expected path length in metres.

Bellman backup (eq. 4.29, costs minimised instead of rewards maximised)::

    V_{k+1}(s) = min_a  sum_{s'} T(s, a, s') [c(s, a, s') + gamma V_k(s')]

Value iteration (Alg. 4.2) runs synchronous (Jacobi) sweeps of this backup over the whole grid
at once — each sweep is a handful of shifted-array operations, no per-cell gathers — several
sweeps per ``lax.while_loop`` trip (``DPConfig.sweeps_per_check``), and stops when the largest
change of the last sweep of a trip is at most ``DPConfig.tol`` or after ``DPConfig.max_iters``
sweeps (bounded). Alg. 4.2 starts from an arbitrary V_0; here V_0 = +inf except 0 on the goal
(see ``_vi_core``): the sweeps then only lower V, every finite value is the cost of a real path,
and cells that cannot reach the goal stay +inf without a separate reachability pass. (Starting
from the obstacle-blind octile distance, a lower bound, saved only ~10% of the sweeps on the
thesis-250 maps — corrections from obstacles near the goal still have to travel the whole path —
and needs a flood fill first, which cost more than it saved.) With slip, the deterministic
values are the start of a second stage of slip sweeps.

With ``tol = 0`` (default) the loop stops at a sweep that changes nothing: the float32 fixpoint
of the backup. Without slip that fixpoint is unique (costs >= 1 cell), so V equals
``grid.bfs_distance × resolution`` bit for bit (``fast_distance``, whose in-row jumps
add whole run lengths at once, can differ from it in the last bit). With slip the values converge
geometrically in principle; on the thesis-250 maps (slip 0.1) they reach the float32 fixpoint
too, ~270 sweeps after the deterministic stage, and ``tol > 0`` stops earlier. Sweeps with
products (slip, gamma < 1) run as the body of a ``fori_loop``, so that every sweep is the same
compiled kernel: XLA may contract ``a*b + c`` into an FMA in one unrolled copy and not in
another, and sweeps that round differently never settle (observed: no convergence in 4096
sweeps, unrolled, vs 270 in a loop body).

Policy iteration (Alg. 4.1): policy evaluation by the same sweeps of eq. 4.26 for the fixed
policy (warm-started from the previous V, as the thesis suggests, at most ``eval_iters`` sweeps
per evaluation), then greedy improvement (eq. 4.27; the current action is kept unless another
is strictly better, so ties cannot cycle), until the policy is stable and its evaluation
converged, or ``max_policy_iters`` improvements. Alg. 4.1 starts from a random policy; with
gamma = 1 a random policy loops forever (infinite cost), so π_0 is the greedy policy of
V_0 = the obstacle-blind octile distance to the goal (0 for gamma < 1) on the cells that can
reach the goal (a bit-packed flood fill finds them; the others get +inf and are never swept, so
they cannot keep an evaluation from converging). Improper parts of a policy (cycles) raise their
values every evaluation sweep until improvement leaves them. On a thesis-250 map PI needs ~180
rounds and ~2900 sweeps against ~250 sweeps of VI (benchmarks/dp_throughput.py).

Stochastic policies (eq. 4.7, 4.9): ``policy_evaluation(pi, ...)`` evaluates π(a|s) given as
probabilities [8, H, W] over the moves (V(s) = sum_a π(a|s) Q(s, a), the same sweep loop as policy
iteration's evaluation; a one-hot π is that deterministic evaluation), and ``advantage(v, ...)`` is
A(s, a) = Q(s, a) − V(s) from one backup of V (costs: negative = better than π on average).

Speed: the unbatched functions work on [H, W] arrays. Under ``jax.vmap``, ``value_iteration``
lays the maps out batch-last ([H, W, B]: every shifted read is a contiguous SIMD vector of maps)
through ``grid.batch_last_vmap``; on the CPU the batch goes in chunks of ``_CPU_CHUNK`` = 8 maps
(one AVX vector of float32; a chunk stops with its slowest map), elsewhere all at once. A
vmapped call returns exactly what a loop over maps returns: with slip or tol > 0 a map that
converged is frozen while the rest of its chunk runs; without, it is at its fixpoint and further
sweeps leave it as it is. Jacobi VI needs about as many sweeps as the longest optimal path has
moves, where ``grid.fast_distance``'s Gauss–Seidel raster sweeps settle in a few rounds, so L*
uses the latter (timings: benchmarks/results/dp_throughput_*.md).

The planner that drives the env's robot on V is ``planners/vi_planner.py``; the planning grid
and the relaxation are ``jaxnav.grid``'s.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from jaxnav.checks import checker
from jaxnav import grid
from jaxnav.grid import flood_fill_bits, pack_bits

SQRT2 = math.sqrt(2.0)
# (d_row, d_col) = (dy, dx) of move k: direction 45°·k counter-clockwise from +x.
MOVES = tuple((round(math.sin(k * math.pi / 4)), round(math.cos(k * math.pi / 4))) for k in range(8))
MOVE_NAMES = ("E", "NE", "N", "NW", "W", "SW", "S", "SE")
MOVE_CELLS = tuple(SQRT2 if dy and dx else 1.0 for dy, dx in MOVES)  # move lengths in cells
NUM_MOVES = 8
_INF = float("inf")


@dataclasses.dataclass(frozen=True)
class DPConfig:
    """Value / policy iteration settings (static: hashable, chooses code paths at trace time).

    tol: stop when the largest change of a checked sweep is <= tol (metres); 0 = the exact
      float32 fixpoint (reached with slip too on the thesis-250 maps; > 0 stops earlier).
    max_iters: sweep cap of value iteration, per stage (deterministic, then slip), checked after
      each trip of ``sweeps_per_check`` sweeps (so up to ``sweeps_per_check - 1`` more may run).
    sweeps_per_check: Jacobi sweeps per ``while_loop`` trip; the convergence test looks at the
      last one only.
    slip: probability that a move turns into one of its two neighbouring moves (±45°), in [0, 1).
    gamma: discount of the next state's cost-to-go, in (0, 1]; 1 = shortest-path cost.
    eval_iters: policy iteration: sweep cap of one policy evaluation.
    max_policy_iters: policy iteration: cap on evaluation + improvement rounds.
    """

    tol: float = 0.0
    max_iters: int = 4096
    sweeps_per_check: int = 8
    slip: float = 0.0
    gamma: float = 1.0
    eval_iters: int = 256
    max_policy_iters: int = 512

    def validate(self) -> "DPConfig":
        need = checker(self)
        need(isinstance(self.tol, (int, float)) and self.tol >= 0, "tol", "floats >= 0")
        for name in ("max_iters", "sweeps_per_check", "eval_iters", "max_policy_iters"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, name, "integers >= 1")
        need(isinstance(self.slip, (int, float)) and 0.0 <= self.slip < 1.0, "slip", "floats in [0, 1)")
        need(isinstance(self.gamma, (int, float)) and 0.0 < self.gamma <= 1.0, "gamma", "floats in (0, 1]")
        return self


_pad, _nb, _min = grid.pad, grid.neighbour, grid.select_min  # shifted-array building blocks ([H, W, *batch])


def _allowed(fp: jax.Array) -> list:
    """Per move k, bool [H, W, *b]: move k is allowed from the cell (cell, target and, for a
    diagonal, both side cells free)."""
    out = []
    for dy, dx in MOVES:
        ok = _nb(fp, 0, 0) & _nb(fp, dy, dx)
        if dy and dx:
            ok = ok & _nb(fp, dy, 0) & _nb(fp, 0, dx)
        out.append(ok)
    return out


def _q_cells(v: jax.Array, fp: jax.Array, slip: float, gamma: float) -> list:
    """Q(s, a) in cells for the 8 moves: a list of [H, W, *b] arrays (+inf where a is not allowed).

    ``v`` [H, W, *b] must be +inf on blocked cells.
    """
    vp = _pad(v, _INF)
    allowed = _allowed(fp)
    g = (lambda x: x) if gamma == 1.0 else (lambda x: jnp.float32(gamma) * x)
    x = [jnp.float32(MOVE_CELLS[k]) + g(_nb(vp, dy, dx)) for k, (dy, dx) in enumerate(MOVES)]
    if slip == 0.0:
        return [jnp.where(allowed[k], x[k], _INF) for k in range(NUM_MOVES)]
    stay = {c: jnp.float32(c) + g(v) for c in set(MOVE_CELLS)}
    p_main, p_side = jnp.float32(1.0 - slip), jnp.float32(slip / 2.0)
    q = []
    for k in range(NUM_MOVES):
        c = MOVE_CELLS[k]
        side = [jnp.where(allowed[m], x[m], stay[c]) for m in ((k + 1) % 8, (k - 1) % 8)]
        q.append(jnp.where(allowed[k], p_main * x[k] + p_side * (side[0] + side[1]), _INF))
    return q


def _backup(v: jax.Array, fp: jax.Array, cfg: DPConfig, centre=None) -> jax.Array:
    """min_a Q(s, a) (cells) on every cell, or only on ``centre`` cells (the others keep ``v``)."""
    if cfg.slip == 0.0:
        return grid.relax8(v, fp, cfg.gamma, centre)
    q = _q_cells(v, fp, cfg.slip, cfg.gamma)
    best = q[0]
    for k in range(1, NUM_MOVES):
        best = _min(best, q[k])
    return best if centre is None else jnp.where(centre, best, v)


def _unpack_bits(packed: jax.Array, w: int) -> jax.Array:
    h, nw = packed.shape
    bits = (packed[:, :, None] >> jnp.arange(32, dtype=jnp.uint32)) & jnp.uint32(1)
    return bits.reshape(h, nw * 32)[:, :w] == 1


def reachable(free: jax.Array, goal_cell: jax.Array) -> jax.Array:
    """Cells [H, W] joined to ``goal_cell`` through free cells by allowed moves. A diagonal move
    needs both side cells free, so this is plain 4-connectivity (bit-packed flood fill, at most
    H·W dilations)."""
    h, w = free.shape
    seed = jnp.zeros((h, w), bool).at[goal_cell[0], goal_cell[1]].set(True)
    return _unpack_bits(flood_fill_bits(pack_bits(free), pack_bits(seed), max_iters=h * w), w)


def _pi_init(free: jax.Array, goal_cell: jax.Array, gamma: float):
    """(V_0 in cells, active mask): V_0 = octile distance to the goal (gamma = 1) or 0 on the
    cells that can reach the goal, 0 on the goal, +inf elsewhere; active = swept cells."""
    h, w = free.shape
    reach = reachable(free, goal_cell)
    goal = jnp.zeros((h, w), bool).at[goal_cell[0], goal_cell[1]].set(True) & reach
    active = reach & ~goal
    if gamma == 1.0:
        dy = jnp.abs(jnp.arange(h, dtype=jnp.int32)[:, None] - goal_cell[0]).astype(jnp.float32)
        dx = jnp.abs(jnp.arange(w, dtype=jnp.int32)[None, :] - goal_cell[1]).astype(jnp.float32)
        lo, hi = jnp.minimum(dy, dx), jnp.maximum(dy, dx)
        v0 = (hi - lo) + jnp.float32(SQRT2) * lo
    else:
        v0 = jnp.zeros((h, w), jnp.float32)
    v0 = jnp.where(active, v0, jnp.where(goal, 0.0, _INF)).astype(jnp.float32)
    return v0, active


def _goal_mask(shape, goal_cell):
    return jnp.zeros(shape, bool).at[goal_cell[0], goal_cell[1]].set(True)


def _vi_loop(v0: jax.Array, fp: jax.Array, active: jax.Array, cfg: DPConfig, tol_cells: float):
    """Jacobi sweeps of [H, W, *b] maps until each map converged or hit the cap; converged maps
    are frozen. Returns (V, iters [*b], converged [*b])."""
    k = cfg.sweeps_per_check
    bshape = v0.shape[2:]
    tol = jnp.float32(tol_cells)

    def change(new, v):  # largest |change| per map; inf -> inf is none, inf -> finite an infinite one
        return jnp.max(jnp.where(new == v, 0.0, jnp.abs(new - v)), axis=(0, 1))

    if cfg.slip == 0.0 and cfg.gamma == 1.0:
        def trip(v):  # k sweeps unrolled; only additions and min, so every copy rounds alike
            for i in range(k):
                new = _backup(v, fp, cfg, active)
                if i < k - 1:
                    v = jax.lax.optimization_barrier(new)  # keep XLA from fusing (and recomputing) sweeps
            return new, change(new, v)
    else:
        def trip(v):
            # Products: XLA may contract a*b + c into an FMA in one compiled copy of the sweep and
            # not in another, and sweeps that round differently never settle. One loop body = one
            # kernel for every sweep (its change is reduced every sweep, in the same kernel).
            def one(_, c):
                new = _backup(c[0], fp, cfg, active)
                return new, change(new, c[0])
            return jax.lax.fori_loop(0, k, one, (v, jnp.zeros(bshape, jnp.float32)))

    def body(c):
        v, done, conv, iters = c
        new, delta = trip(v)
        now = delta <= tol
        iters = jnp.where(done, iters, iters + k)
        conv = jnp.where(done, conv, now)
        if bshape and (cfg.slip > 0.0 or tol_cells > 0.0):
            # freeze maps that are done (a converged deterministic map is at its fixpoint with
            # tol = 0: further sweeps leave it as it is, so that select is skipped)
            v = jnp.where(done, v, new)
        else:
            v = new
        done = done | now | (iters >= cfg.max_iters)
        return v, done, conv, iters

    init = (v0, jnp.zeros(bshape, bool), jnp.zeros(bshape, bool), jnp.zeros(bshape, jnp.int32))
    v, _, conv, iters = jax.lax.while_loop(lambda c: jnp.any(~c[1]), body, init)
    return v, iters, conv


def _vi_core(free: jax.Array, goal: jax.Array, cfg: DPConfig, resolution: float):
    """Value iteration of [H, W, *b] maps (``goal``: bool mask of the goal cell, free there).

    Stage 1 (no slip): V_0 = +inf except 0 on the goal; the sweeps only lower V, every finite
    value is the cost of a real path, unreachable cells stay +inf (no reachability pass needed),
    and the float32 fixpoint is reached after about as many sweeps as the longest optimal path
    has moves. Stage 2 (slip > 0): sweeps of the slip backup starting from stage 1's V, a lower
    bound of the slip values with V_0 <= T V_0 (a slipped walk is still a walk of allowed moves,
    and a bump only adds cost), so they rise monotonically to V* and +inf stays +inf.
    """
    fp = _pad(free, False)
    active = free & ~goal
    v0 = jnp.where(goal, jnp.float32(0.0), _INF)
    tol = cfg.tol / resolution
    det = dataclasses.replace(cfg, slip=0.0)
    v, iters, conv = _vi_loop(v0, fp, active, det, tol if cfg.slip == 0.0 else 0.0)
    if cfg.slip > 0.0:
        v, it2, conv2 = _vi_loop(v, fp, active, cfg, tol)
        iters, conv = iters + it2, conv & conv2
    return _to_metres(v, resolution), iters, conv


def _vi_single(free, goal_cell, cfg: DPConfig, resolution: float):
    return _vi_core(free, _goal_mask(free.shape, goal_cell) & free, cfg, resolution)


def _vi_batch(free, goal_cell, cfg: DPConfig, resolution: float):
    """[B, H, W] maps laid out batch-last ([H, W, B])."""
    goal = jax.vmap(lambda f, g: _goal_mask(f.shape, g) & f)(free, goal_cell)
    t = lambda a: jnp.moveaxis(a, 0, -1)
    v, iters, conv = _vi_core(t(free), t(goal), cfg, resolution)
    return jnp.moveaxis(v, -1, 0), iters, conv


_CPU_CHUNK = 8  # maps per batch-last chunk on CPU: one AVX vector of float32 per grid cell


def _to_metres(v, resolution: float):
    return v if resolution == 1.0 else v * jnp.float32(resolution)


@functools.lru_cache(maxsize=None)
def _vi_cv(cfg: DPConfig, resolution: float):
    return grid.batch_last_vmap(functools.partial(_vi_single, cfg=cfg, resolution=resolution),
                                functools.partial(_vi_batch, cfg=cfg, resolution=resolution), _CPU_CHUNK,
                                balanced=False, one_map_unbatched=True, n_out=3)


def value_iteration(free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(), resolution: float = 1.0):
    """Thesis Alg. 4.2 on the grid MDP of ``free`` (see the module docstring).

    Args:
      free: bool [H, W], True = free cell of the planning grid (obstacles already inflated).
      goal_cell: int [2], (row, col) of the absorbing goal (must be free, else all V = +inf).
      cfg: ``DPConfig`` (static).
      resolution: metres per cell (static); costs are resolution × (1 or √2).
    Returns:
      V float32 [H, W]: optimal cost-to-go in metres (+inf on blocked and unreachable cells),
      iters int32 []: sweeps run, converged bool []: the last checked sweep changed V by <= tol.
    jit- and vmap-able (batched maps run batch-last, see the module docstring).
    """
    cfg.validate()
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    return _vi_cv(cfg, float(resolution))(jnp.asarray(free, bool), goal_cell)


def bellman_backup(v: jax.Array, free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(),
                   resolution: float = 1.0) -> jax.Array:
    """One synchronous backup of eq. 4.29 on every cell: V' [H, W] (metres) from V [H, W].

    The goal gets 0, blocked cells +inf; every other free cell min_a of its expected move cost
    plus gamma × V of where the move lands (unreachable cells too: no reachability mask here).
    """
    cfg.validate()
    free = jnp.asarray(free, bool)
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    vc = jnp.where(free, jnp.asarray(v, jnp.float32) / jnp.float32(resolution), _INF)
    new = _backup(vc, _pad(free, False), cfg)
    new = new.at[goal_cell[0], goal_cell[1]].set(jnp.where(free[goal_cell[0], goal_cell[1]], 0.0, _INF))
    return _to_metres(new, float(resolution))


def q_values(v: jax.Array, free: jax.Array, cfg: DPConfig = DPConfig(), resolution: float = 1.0) -> jax.Array:
    """Q(s, a) [8, H, W] in metres for the moves ``MOVES`` (+inf where a move is not allowed)."""
    cfg.validate()
    free = jnp.asarray(free, bool)
    vc = jnp.where(free, jnp.asarray(v, jnp.float32) / jnp.float32(resolution), _INF)
    return _to_metres(jnp.stack(_q_cells(vc, _pad(free, False), cfg.slip, cfg.gamma)), float(resolution))


def _greedy(q: jax.Array, active: jax.Array, current=None) -> jax.Array:
    best = jnp.argmin(q, axis=0).astype(jnp.int32)
    if current is not None:  # keep the current action unless another is strictly better
        q_cur = jnp.take_along_axis(q, jnp.maximum(current, 0)[None], axis=0)[0]
        q_best = jnp.min(q, axis=0)
        best = jnp.where((current >= 0) & (q_cur <= q_best), current, best)
    return jnp.where(active & jnp.isfinite(jnp.min(q, axis=0)), best, -1)


def greedy_policy(v: jax.Array, free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(),
                  resolution: float = 1.0) -> jax.Array:
    """π(s) = argmin_a Q(s, a) (Alg. 4.2 step 7; ties: the lowest move index), int32 [H, W]
    indices into ``MOVES``; -1 on the goal, blocked cells and cells with no finite Q."""
    free = jnp.asarray(free, bool)
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    active = free.at[goal_cell[0], goal_cell[1]].set(False)
    return _greedy(q_values(v, free, cfg, resolution), active)


def _policy_backup(v: jax.Array, fp: jax.Array, pi: jax.Array, cfg: DPConfig) -> jax.Array:
    """Eq. 4.26: V'(s) = Q(s, π(s)) (cells), for [H, W] arrays."""
    q = _q_cells(v, fp, cfg.slip, cfg.gamma)
    out = q[0]
    for k in range(1, NUM_MOVES):
        out = jnp.where(pi == k, q[k], out)
    return out


def _stochastic_backup(v: jax.Array, fp: jax.Array, pi: jax.Array, cfg: DPConfig) -> jax.Array:
    """Eq. 4.7: V'(s) = sum_a π(a|s) Q(s, a) (cells), for [H, W] arrays and π [8, H, W]. Moves of
    probability 0 add nothing (even where their Q is +inf: not allowed)."""
    q = _q_cells(v, fp, cfg.slip, cfg.gamma)
    out = jnp.where(pi[0] > 0, pi[0] * q[0], 0.0)
    for k in range(1, NUM_MOVES):
        out = out + jnp.where(pi[k] > 0, pi[k] * q[k], 0.0)
    return out


def _evaluate(v: jax.Array, backup, active: jax.Array, tol: jax.Array, k: int, max_sweeps: int):
    """Policy evaluation sweeps ``v <- backup(v)`` on the ``active`` cells (the others keep ``v``),
    ``k`` per ``while_loop`` trip, until the largest change of a trip's last sweep is <= ``tol`` or
    ``max_sweeps`` sweeps ran. Returns (V, converged bool [], sweeps int32 [])."""

    def one(_, c):  # one loop body = one compiled sweep (see _vi_loop)
        new = jnp.where(active, backup(c[0]), c[0])
        return new, jnp.max(jnp.where(active, jnp.abs(new - c[0]), 0.0))

    def trip(c):
        v, _, n = c
        new, delta = jax.lax.fori_loop(0, k, one, (v, jnp.float32(0.0)))
        return new, delta <= tol, n + k

    return jax.lax.while_loop(lambda c: ~c[1] & (c[2] < max_sweeps), trip, (v, jnp.bool_(False), jnp.int32(0)))


def allowed_moves(free: jax.Array) -> jax.Array:
    """bool [8, H, W]: move k (``MOVES``) is allowed from the cell (see the module docstring); the
    support a stochastic policy of ``policy_evaluation`` may use."""
    return jnp.stack(_allowed(_pad(jnp.asarray(free, bool), False)))


def policy_evaluation(pi: jax.Array, free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(),
                      resolution: float = 1.0):
    """Eq. 4.7: V^π of a stochastic policy π(a|s) on the grid MDP of ``free`` (module docstring),
    as a cost-to-go: V(s) = sum_a π(a|s) sum_s' T(s, a, s') [c(s, a, s') + gamma V(s')].

    The thesis's r (a reward) is the move cost c here, as everywhere in this module, so V is the
    expected discounted cost (metres with gamma = 1). Jacobi sweeps of that backup (the same sweep
    loop as ``policy_iteration``'s deterministic evaluation, eq. 4.26, which is the one-hot case),
    from policy iteration's V_0 (``_pi_init``), until the largest change of a checked sweep is <=
    ``cfg.tol`` or after ``cfg.max_iters`` sweeps. The goal is absorbing (V = 0); blocked cells and
    cells that cannot reach the goal at all are +inf, as in ``value_iteration``; with gamma = 1 a
    policy that reaches the goal with probability < 1 from a cell has V = +inf there in principle,
    and its sweeps rise until ``max_iters``.

    Args:
      pi: float [8, H, W], π(a|s) over ``MOVES`` per cell (each free non-goal cell's column sums to 1);
        mass on a move that is not allowed (``allowed_moves``) makes V = +inf there. Ignored on the
        goal and on blocked cells.
      free, goal_cell, cfg, resolution: as ``value_iteration`` (``cfg`` and ``resolution`` static).
    Returns:
      (V float32 [H, W] metres, sweeps int32 [], converged bool []). jit- and vmap-able.
    """
    cfg.validate()
    free = jnp.asarray(free, bool)
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    pi = jnp.asarray(pi, jnp.float32)
    fp = _pad(free, False)
    v0, active = _pi_init(free, goal_cell, cfg.gamma)
    tol = jnp.float32(cfg.tol / resolution)
    v, conv, sweeps = _evaluate(v0, lambda x: _stochastic_backup(x, fp, pi, cfg), active, tol, cfg.sweeps_per_check,
                                cfg.max_iters)
    return _to_metres(v, float(resolution)), sweeps, conv


def advantage(v: jax.Array, free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(),
              resolution: float = 1.0) -> jax.Array:
    """Eq. 4.9: A(s, a) = Q(s, a) − V(s), float32 [8, H, W] metres, with Q from ``q_values`` (one
    backup of ``v``).

    With ``v`` = V^π (``policy_evaluation``), A^π: sum_a π(a|s) A(s, a) = 0 on every cell that π
    evaluates. Costs, not rewards: a negative advantage is a move better than π's average; with
    ``v`` = V* (``value_iteration``) A >= 0 and 0 at the optimal moves. The goal is absorbing (every
    move stays at cost 0): A = 0 there. +inf where the move is not allowed or V or Q is not finite.
    """
    free = jnp.asarray(free, bool)
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    v = jnp.asarray(v, jnp.float32)
    q = q_values(v, free, cfg, resolution)
    a = jnp.where(jnp.isfinite(q) & jnp.isfinite(v)[None], q - v[None], _INF)
    goal = _goal_mask(free.shape, goal_cell) & free
    return jnp.where(goal[None], 0.0, a)


def policy_iteration(free: jax.Array, goal_cell: jax.Array, cfg: DPConfig = DPConfig(), resolution: float = 1.0):
    """Thesis Alg. 4.1 on the grid MDP of ``free`` (see the module docstring).

    Returns (V float32 [H, W] metres, policy int32 [H, W] (``MOVES`` index, -1 on the goal and
    blocked/unreachable cells), rounds int32 [] (evaluation + improvement rounds), sweeps
    int32 [] (evaluation sweeps in all), converged bool [] (policy stable and its last evaluation
    converged)). jit- and vmap-able (plain ``jax.vmap``).
    """
    cfg.validate()
    free = jnp.asarray(free, bool)
    goal_cell = jnp.asarray(goal_cell, jnp.int32)
    fp = _pad(free, False)
    v0, active = _pi_init(free, goal_cell, cfg.gamma)
    tol = jnp.float32(cfg.tol / resolution)
    k = cfg.sweeps_per_check

    def body(c):
        v, pi, _, rounds, sweeps = c
        v, ev_conv, n = _evaluate(v, lambda x: _policy_backup(x, fp, pi, cfg), active, tol, k, cfg.eval_iters)
        q = jnp.stack(_q_cells(v, fp, cfg.slip, cfg.gamma))
        new_pi = _greedy(q, active, pi)
        stable = jnp.all(new_pi == pi)
        return v, new_pi, stable & ev_conv, rounds + 1, sweeps + n

    pi0 = _greedy(jnp.stack(_q_cells(v0, fp, cfg.slip, cfg.gamma)), active)
    init = (v0, pi0, jnp.bool_(False), jnp.int32(0), jnp.int32(0))
    v, pi, conv, rounds, sweeps = jax.lax.while_loop(lambda c: ~c[2] & (c[3] < cfg.max_policy_iters), body, init)
    return _to_metres(v, float(resolution)), pi, rounds, sweeps, conv
