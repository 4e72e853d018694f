"""POMDP beliefs (thesis §4.2.2 eq. 4.19-4.20, §5.5; issue 16 items 2-3): an occupancy belief
of the map built from the robot's own rays (pose known), and the route the robot believes in.

``BeliefEnv(env)`` wraps a ``NavEnv``: its state is ``BeliefState(env=EnvState, belief=Belief,
plan=PlanState | None)`` and every step folds the step's observation into the belief. The plain
env step does not change and pays nothing. ``BeliefState`` forwards ``pos``, ``theta``, ``map``,
``leg``, ``time``, ``target`` ... to the env state, so ``evaluation.rollout`` /
``evaluate_policy`` take a ``BeliefEnv`` like any env.

**Belief (per cell, integer log-odds).** Two int8 channels on the map's own grid: ``static``
(free evidence and WALL hits, clamped to [l_min, l_max]) and ``objects`` (OBJECT hits, >= 0,
clamped to obj_max). A cell's log-odds is ``static + objects`` in units of ``cfg.unit`` nats;
> 0 occupied, < 0 free, 0 unknown (the prior p = 0.5 by default; ``cfg.prior`` sets another).
Bayes' rule in log-odds form (eq. 4.20 per cell): ``l <- l + log LR(z)``, the likelihood ratio
of the inverse sensor model below, rounded once per evidence class to whole units and added by
a deterministic integer scatter-add (the same on every device).

**Inverse sensor model** of one ray with reading ``d`` (m from the rim; hit = ``d < R``):

- cells the ray crossed from the robot's centre up to ``d + r - eta - 2 sigma`` get
  ``logit(p_pass)`` (free); ``sigma = sensor_noise * R`` is the range noise, so a noisy short
  reading never frees the obstacle's own cell (``eta`` = 1% of a cell);
- the hit cell is ``floor(p + (eps + push) d)`` with ``p`` the hit point, ``eps`` = 1% of a
  cell and ``push = min(2 sigma, cell / 2)``: a hit on a +x/+y face lands in the obstacle's cell
  (plain ``floor`` marks the free cell in front, and with the robot-radius inflation of the
  planner closes doors). It gets ``logit(0.5 + (p_hit - 0.5) c)`` with ``c = P(|noise| < cell/2)``
  (1 without noise), in ``static`` for a WALL hit and in ``objects`` for an OBJECT hit (the
  observation's wall flags ``U_t``);
- a max-range reading (nothing within ``R``, or a dropout: a dropped ray reads ``R``) frees the
  cells up to ``R + r - max_range_margin`` with its evidence discounted by the dropout
  probability: ``(1 - sensor_dropout) logit(p_pass)``. With noise, readings within ``3 sigma``
  of ``R`` count as max-range readings (noise pulls "nothing in range" below ``R``; a spurious
  hit there would litter the belief), and they free cells only up to ``R + r - 3 sigma``.

Free evidence lowers both channels. Cells are found exactly (every cell the segment crosses: the
midpoints between its sorted grid-line crossings), so without noise every crossed cell is free
and every hit cell occupied on the true grid (tests/test_belief.py).

**OBJECT evidence decays** so moving discs leave no ghosts: it loses ``obj_decay`` units per step
while in the robot's window, and expires ``obj_ttl`` steps after its tile last got an OBJECT hit
(lazily: read as 0, cleared when the window next covers the tile). Static objects that the rays
keep seeing stay.

**Lazy episode reset, local writes.** The grid is cut into ``tile`` x ``tile`` tiles with an
episode stamp each; a tile whose stamp is not the current episode reads as the prior. A step
reads and writes only a window of whole tiles around the robot (all the step's evidence lands
inside it, with a margin), resetting the stale tiles of that window on the way: no step touches
the whole belief. The arrays carry an apron of ``ceil(r / cell) + 1`` cells (outside the map:
occupied) so the window's inflation and edges never leave them.

**Route belief (``PlanConfig``, optional).** A coarse planning grid of ``f`` x ``f`` fine cells
(``grid.coarse_factor``: 2 m, 125 x 125 for 250 m maps) whose node/edge passability comes from the fine
belief grown by the robot radius (``grid.coarse_passability``: edges, so a door stays open),
unknown = free. It is recomputed only in the step's window; outside it the stored flags stay
(stale tiles read as free). Object-made blockages are stored beside the static ones, with the time their tile was last
written (the window writes whole tiles), and fall back to the static flags ``obj_ttl`` steps after they were last confirmed. An int16
distance-to-goal field (``grid.coarse_relax``: ``sweeps`` Jacobi sweeps per step, run by
``grid.coarse_sweeps``, warm-started from the last step, from the octile field of the empty grid
at an episode start). The
**waypoint**: the farthest point of the belief path (greedy descent of the field, one
representative traversable point per coarse cell) within ``lookahead`` metres that a disc of
the robot's radius + ``los_margin`` sees on the belief (``grid.segment_clear``); the goal itself when it is.
Else the point of a ring around the robot (16 directions x 3 radii) in sight with the shortest
route; the ring's radii share their rays' samples (clear to radius i = no sample before it blocked).
Hysteresis: the waypoint changes only when it is reached (``reach``), blocked, when the new one
is the goal, or when the route through the new one is ``hysteresis`` metres shorter.

**CPU cost under vmap.** Gathers of small per-robot arrays, scatters and reductions over small
axes are slow on XLA:CPU, elementwise work on small windows is fast: the route graph is one
byte of move bits per coarse cell (``grid.coarse_open_bits``), a line-of-sight sample reads a
cell's 3 x 3 block in one gather (``grid.neighbourhood_code``), the path descent is unrolled,
and minima over a few neighbours are explicit trees. XLA fuses a computed array into each
shifted read of it and recomputes it there (the full-map route graph's chain runs 3 times a step:
~1/4 of the plan step, halls, N = 256, 2-core CPU); ``lax.optimization_barrier`` does not stop
that: XLA:CPU removes barriers (``cse_barrier_expander``) before its fusion pass.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav import grid, sensors
from jaxnav.checks import checker
from jaxnav.env import EnvWrapper, NavEnv
from jaxnav.types import FREE, EnvParams, EnvState, EnvStateView, Map

_NEVER = -(2**30)  # tile stamp of "never"


# ---------------------------------------------------------------------------------------------
# Configuration and static layout
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BeliefConfig:
    """The occupancy belief and its inverse sensor model (see the module docstring)."""

    tile: int = 8
    """tile side (cells): the unit of lazy resets and of the update window"""
    unit: float = 0.125
    """nats per integer log-odds unit"""
    prior: float = 0.5
    """prior occupancy probability of every cell"""
    p_hit: float = 0.9
    """inverse model: P(occupied) of the cell a ray ends in (noise-free)"""
    p_pass: float = 0.3
    """inverse model: P(occupied) of a cell a ray crossed"""
    l_min: int = -40
    """clamp of the static channel (units)"""
    l_max: int = 80
    obj_max: int = 80
    """clamp of the object channel (units, >= 0)"""
    obj_decay: int = 1
    """object evidence lost per step inside the robot's window (units)"""
    obj_ttl: int = 100
    """steps after its tile's last OBJECT hit that object evidence expires"""
    max_range_margin: float = 0.5
    """a max-range reading frees cells up to R + r - margin (m)"""

    def validate(self) -> "BeliefConfig":
        need = checker(self, "BeliefConfig.")
        need(self.tile >= 2 and self.tile & (self.tile - 1) == 0, "tile", "a power of two >= 2")
        need(self.unit > 0, "unit", "> 0")
        need(0 < self.prior < 1, "prior", "(0, 1)")
        need(0.5 < self.p_hit < 1, "p_hit", "(0.5, 1)")
        need(0 < self.p_pass < 0.5, "p_pass", "(0, 0.5)")
        need(-128 <= self.l_min < 0, "l_min", "[-128, 0)")
        need(0 < self.l_max <= 127, "l_max", "(0, 127]")
        need(0 < self.obj_max <= 127, "obj_max", "(0, 127]")
        need(self.obj_decay >= 0, "obj_decay", ">= 0")
        need(self.obj_ttl >= 1, "obj_ttl", ">= 1")
        need(self.max_range_margin >= 0, "max_range_margin", ">= 0")
        return self


@dataclass(frozen=True)
class PlanConfig:
    """The coarse planning grid, its distance field and the guidance waypoint."""

    cell: float = 2.0
    """largest coarse cell side (m): the coarse cell is the largest power-of-two block of fine cells
    (at most a tile) that fits. 2 m on the 1 m grids; with 4 m cells a wall corner's grown band can
    split a coarse cell into parts that its node would join (a leak the robot cannot drive)"""
    sweeps: int = 8
    """Jacobi sweeps of the distance field per step"""
    lookahead: float = 6.0
    """waypoint look-ahead (m, centre to waypoint)"""
    los_margin: float = 0.05
    """a waypoint is in sight if a disc of the robot's radius plus this margin (m) fits along the
    segment to it on the belief (a gap the robot cannot pass is no line of sight)"""
    reach: float = 1.5
    """the waypoint is reached within this distance (m): a new one is taken"""
    hysteresis: float = 3.0
    """a new route must be this much shorter (m) to replace the current waypoint"""
    stall_radius: float = 3.0
    """stall detector: a robot that stays within this distance (m) of where it last left such a
    disc for ``stall_steps`` steps is stalled (a limit cycle: the greedy learners' timeouts on
    rooms-250 all end in one, of period 2 or 6)"""
    stall_steps: int = 40
    """steps within ``stall_radius`` that make a stall"""
    recover_steps: int = 40
    """steps a stall hands to the belief planner's steering in the guided env (``GuidedEnv``, with
    its shield on); 0: no recovery"""
    known_map: bool = False
    """ablation (issue 16 item 5, "known map"): the route graph and the distance field are the true
    map's, exact from the episode's first step (``truth_route``), so only control is left to the
    policy, not exploration; the line of sight and the shield still read what the robot sensed.
    Set once per ``reset``; auto-reset episodes keep them (same map and target; a round trip's
    second leg warm-starts from the octile field as usual)"""

    def validate(self) -> "PlanConfig":
        need = checker(self, "PlanConfig.")
        need(self.cell > 0, "cell", "> 0 (m)")
        need(self.sweeps >= 1, "sweeps", ">= 1")
        need(self.lookahead > 0, "lookahead", "> 0")
        need(self.los_margin >= 0, "los_margin", ">= 0")
        need(self.reach > 0, "reach", "> 0")
        need(self.hysteresis >= 0, "hysteresis", ">= 0")
        need(self.stall_radius > 0, "stall_radius", "> 0 (m)")
        need(self.stall_steps >= 1, "stall_steps", ">= 1")
        need(self.recover_steps >= 0, "recover_steps", ">= 0 (0: no recovery)")
        return self


@dataclass(frozen=True)
class Geometry:
    """The static sensor/robot geometry the belief is laid out for (from the profile's params)."""

    resolution: float
    robot_radius: float
    max_range: float
    step_length: float
    sensor_noise: float
    sensor_dropout: float
    ir_robotino: bool
    num_rays: int
    ray_fov_deg: float

    @classmethod
    def of(cls, p: EnvParams) -> "Geometry":
        return cls(float(p.resolution), float(p.robot_radius), float(p.max_range), float(p.step_length),
                   float(p.sensor_noise), float(p.sensor_dropout), bool(p.ir_robotino), int(p.num_rays),
                   float(p.ray_fov_deg))

    @property
    def sigma(self) -> float:
        """Range noise std (m). The Robotino IR response is noisy in volts: a tenth of R stands in."""
        if self.ir_robotino:
            return 0.1 * self.max_range
        return self.sensor_noise * self.max_range


@dataclass(frozen=True)
class Layout:
    """Static shapes of one map's belief (all in cells unless named otherwise)."""

    h: int
    w: int
    tile: int
    ht: int  # tiles per column / row of the (tile-padded) grid
    wt: int
    wy: int  # window size in tiles
    wx: int
    apron: int  # cells of apron around the arrays (outside the map)
    reach: int  # cells from the robot's cell that the window keeps on every side
    inflate: int  # robot radius in whole cells (grid.planning_grid's)
    f: int  # coarse factor (0: no planning grid)
    n_cells: int  # cells per ray (crossing intervals)

    @property
    def hc(self) -> int:
        return self.ht * self.tile // max(self.f, 1)

    @property
    def wc(self) -> int:
        return self.wt * self.tile // max(self.f, 1)


@functools.lru_cache(maxsize=None)
def make_layout(shape: tuple[int, int], geo: Geometry, cfg: BeliefConfig, pcfg: PlanConfig | None) -> Layout:
    """The layout of a belief of a map of ``shape`` cells (static; cached)."""
    h, w = shape
    t = cfg.tile
    res = geo.resolution
    inflate = int(math.ceil(geo.robot_radius / res - 1e-9))
    f = grid.coarse_factor(geo.resolution, pcfg.cell, t) if pcfg is not None else 0
    # Evidence lands within R + r + push + eps of the centre: rho cells from the robot's cell.
    rho = int(math.ceil((geo.max_range + geo.robot_radius) / res + 0.52)) + 1
    if pcfg is not None:
        rho = max(rho, int(math.ceil(pcfg.lookahead / res)) + 2)
    margin = f + inflate + 1 if f else 0  # window cells beyond the evidence that the coarse update needs
    reach = rho + margin
    ht, wt = -(-h // t), -(-w // t)
    n = (2 * reach) // t + 2
    n_cells = 2 * (int(math.floor((geo.max_range + geo.robot_radius) / res)) + 2) + 1
    return Layout(h=h, w=w, tile=t, ht=ht, wt=wt, wy=min(n, ht), wx=min(n, wt), apron=inflate + 1, reach=reach,
                  inflate=inflate, f=f, n_cells=n_cells)


@dataclass(frozen=True)
class Evidence:
    """Integer log-odds increments of the inverse sensor model (units) and its distances (m)."""

    occ: int  # a hit cell
    free: int  # a crossed cell (negative)
    free_max: int  # a crossed cell of a max-range reading (dropout-discounted)
    push: float  # hit point pushed into the obstacle by eps + push (m)
    gap: float  # crossed cells stop this far before the hit point (m)
    prior: int  # prior log-odds (units)
    max_band: float  # readings within this of R count as max-range readings (m)


def evidence(geo: Geometry, cfg: BeliefConfig) -> Evidence:
    """The inverse sensor model's increments for ``geo``'s noise and dropout (module docstring)."""
    res, sig = geo.resolution, geo.sigma
    logit = lambda p: math.log(p / (1.0 - p))
    c = 1.0 if sig <= 0 else math.erf(res / (2.0 * math.sqrt(2.0) * sig))
    p_hit = 0.5 + (cfg.p_hit - 0.5) * c
    q = lambda x: int(round(x / cfg.unit))
    return Evidence(occ=max(q(logit(p_hit)), 1), free=min(q(logit(cfg.p_pass)), -1),
                    free_max=q((1.0 - geo.sensor_dropout) * logit(cfg.p_pass)),
                    push=0.01 * res + min(2.0 * sig, 0.5 * res), gap=0.01 * res + 2.0 * sig,
                    prior=q(logit(cfg.prior)), max_band=max(1e-4 * geo.max_range, 3.0 * sig))


# ---------------------------------------------------------------------------------------------
# State
# ---------------------------------------------------------------------------------------------
@struct.dataclass
class Belief:
    """Occupancy belief of one robot (shapes from ``Layout``: Hb = ht·tile + 2·apron)."""

    static: jax.Array  # int8 [Hb, Wb]: static log-odds (units); apron cells unused
    objects: jax.Array  # int8 [Hb, Wb]: object evidence (units, >= 0)
    tile_ep: jax.Array  # int32 [ht + 2, wt + 2]: episode stamp per tile (ring: never)
    tile_obj: jax.Array  # int16 [ht + 2, wt + 2]: step of the tile's last OBJECT hit
    episode: jax.Array  # int32 []: episode counter (bumped on every auto-reset)


@struct.dataclass
class PlanState:
    """Route belief of one robot: coarse flags, distance field, waypoint."""

    flags: jax.Array  # uint8 [hc, wc]: bits node/east/north (static) and node/east/north (with objects)
    tile_t: jax.Array  # int16 [ht, wt]: step the window last wrote the tile's flags (the object flags' age)
    field: jax.Array  # int16 [hc, wc]: distance to the target (COARSE_STRAIGHT per coarse cell)
    target: jax.Array  # float32 [2]: target the field is for
    waypoint: jax.Array  # float32 [2]
    last_pos: jax.Array = None  # float32 [2]: the robot's position one step ago (inf at an episode's start)
    anchor: jax.Array = None  # float32 [2]: where the robot last left a disc of PlanConfig.stall_radius
    stall: jax.Array = None  # int32 []: steps since then
    recover: jax.Array = None  # int32 []: recovery steps left (GuidedEnv: the belief planner steers)


@struct.dataclass
class BeliefState(EnvStateView):
    """``BeliefEnv`` state: the env state, the belief and (optionally) the route belief (the env
    state's fields read through: ``types.EnvStateView``)."""

    env: EnvState
    belief: Belief
    plan: Any  # PlanState or None


def init_belief(lay: Layout, cfg: BeliefConfig) -> Belief:
    """An empty belief (every tile stale: reads as the prior)."""
    hb, wb = lay.ht * lay.tile + 2 * lay.apron, lay.wt * lay.tile + 2 * lay.apron
    return Belief(static=jnp.zeros((hb, wb), jnp.int8), objects=jnp.zeros((hb, wb), jnp.int8),
                  tile_ep=jnp.full((lay.ht + 2, lay.wt + 2), _NEVER, jnp.int32),
                  tile_obj=jnp.full((lay.ht + 2, lay.wt + 2), -(2**15), jnp.int16), episode=jnp.int32(0))


def init_plan(lay: Layout, target: jax.Array) -> PlanState:
    z = jnp.zeros((lay.hc, lay.wc), jnp.int16)
    return PlanState(flags=jnp.zeros((lay.hc, lay.wc), jnp.uint8),
                     tile_t=jnp.full((lay.ht, lay.wt), -(2**15), jnp.int16), field=z,
                     target=jnp.full((2,), jnp.inf, jnp.float32), waypoint=jnp.asarray(target, jnp.float32),
                     last_pos=jnp.full((2,), jnp.inf, jnp.float32), anchor=jnp.full((2,), jnp.inf, jnp.float32),
                     stall=jnp.int32(0), recover=jnp.int32(0))


def memory_bytes(tree) -> int:
    """Bytes of the arrays of a pytree (one env's belief / state)."""
    return int(sum(np.dtype(x.dtype).itemsize * int(np.prod(x.shape)) for x in jax.tree.leaves(tree)))


# ---------------------------------------------------------------------------------------------
# Reading the belief
# ---------------------------------------------------------------------------------------------
def _tile_of(cells: jax.Array, lay: Layout) -> jax.Array:
    """Index into the ring-padded tile arrays of global cells [..., 2] (row, col)."""
    return jnp.floor_divide(cells, lay.tile) + 1


def logodds_at(b: Belief, cells: jax.Array, time, lay: Layout, cfg: BeliefConfig, ev: Evidence) -> jax.Array:
    """Log-odds (int32 units, lazy resets and expiry applied) of global cells [..., 2] (row, col);
    cells outside the map read ``l_max`` (the outside is wall)."""
    a = lay.apron
    r, c = cells[..., 0], cells[..., 1]
    inside = (r >= 0) & (r < lay.h) & (c >= 0) & (c < lay.w)
    rr = jnp.clip(r, -a, lay.ht * lay.tile + a - 1) + a
    cc = jnp.clip(c, -a, lay.wt * lay.tile + a - 1) + a
    t = _tile_of(jnp.stack([jnp.clip(r, -1, lay.ht * lay.tile), jnp.clip(c, -1, lay.wt * lay.tile)], -1), lay)
    t = jnp.clip(t, 0, jnp.array([lay.ht + 1, lay.wt + 1]))
    fresh = b.tile_ep[t[..., 0], t[..., 1]] == b.episode
    obj_ok = fresh & (time - b.tile_obj[t[..., 0], t[..., 1]].astype(jnp.int32) < cfg.obj_ttl)
    st = jnp.where(fresh, b.static[rr, cc].astype(jnp.int32), ev.prior)
    ob = jnp.where(obj_ok, b.objects[rr, cc].astype(jnp.int32), 0)
    return jnp.where(inside, st + ob, cfg.l_max)


def logodds_grid(b: Belief, time, lay: Layout, cfg: BeliefConfig, ev: Evidence) -> jax.Array:
    """The whole belief as int32 log-odds [H, W] (for tests, figures and learners; O(H·W))."""
    rows, cols = jnp.meshgrid(jnp.arange(lay.h), jnp.arange(lay.w), indexing="ij")
    return logodds_at(b, jnp.stack([rows, cols], -1), time, lay, cfg, ev)


def to_probability(l: jax.Array, cfg: BeliefConfig) -> jax.Array:
    """Occupancy probability of integer log-odds."""
    return jax.nn.sigmoid(l.astype(jnp.float32) * cfg.unit)


# ---------------------------------------------------------------------------------------------
# The inverse sensor model
# ---------------------------------------------------------------------------------------------
def segment_cells(o: jax.Array, d: jax.Array, t_end: jax.Array, res: float, n: int):
    """Cells (row, col) [n] crossed by the segment o + t d, t in [0, t_end], and a validity mask:
    the cells holding the midpoints between the segment's sorted grid-line crossings (exact;
    intervals shorter than 1e-6 cells are dropped). ``n`` = 2·(crossings per axis) + 1."""
    k = (n - 1) // 2
    c0 = jnp.floor(o / res)
    ks = jnp.arange(k, dtype=jnp.float32)
    b = jnp.where(d[:, None] > 0, c0[:, None] + 1.0 + ks[None, :], c0[:, None] - ks[None, :]) * res  # [2, k]
    ok = jnp.abs(d) > 1e-9
    t = jnp.where(ok[:, None], (b - o[:, None]) / jnp.where(ok, d, 1.0)[:, None], jnp.inf)
    t = jnp.clip(t.reshape(-1), 0.0, t_end)
    ts = jnp.sort(jnp.concatenate([jnp.zeros((1,)), t, jnp.reshape(t_end, (1,))]))
    mid = 0.5 * (ts[1:] + ts[:-1])
    valid = (ts[1:] - ts[:-1]) > 1e-6 * res
    pts = o[None, :] + mid[:, None] * d[None, :]
    cell = jnp.floor(pts[:, ::-1] / res).astype(jnp.int32)
    return cell, valid


def ray_evidence(pos: jax.Array, theta: jax.Array, obs: jax.Array, geo: Geometry, lay: Layout, ev: Evidence,
                 margin: float):
    """The inverse sensor model of one observation: global cells [n_rays, n_cells + 1, 2] (the
    crossed cells, then the hit cell) and their increments [n_rays, n_cells + 1, 3] (int32 units,
    0 where invalid or outside the map): free evidence (<= 0), WALL-hit and OBJECT-hit evidence."""
    n = geo.num_rays
    res, r, big = geo.resolution, geo.robot_radius, geo.max_range
    dist = obs[:n] * big
    wall = obs[n + 2:2 * n + 2] > 0.5
    dirs = sensors.ray_directions(theta, n, geo.ray_fov_deg)
    hit = dist < big - ev.max_band  # noise puts "nothing in range" readings below R: not hits
    is_obj = hit & ~wall
    t_end = jnp.where(hit, dist + r - ev.gap, big + r - max(margin, ev.max_band + 0.01 * res))
    t_end = jnp.maximum(t_end, 0.0)
    cells, valid = jax.vmap(lambda d, te: segment_cells(pos, d, te, res, lay.n_cells))(dirs, t_end)
    free = jnp.where(hit, ev.free, ev.free_max)[:, None]
    hit_pt = pos[None, :] + (dist + r + ev.push)[:, None] * dirs
    hit_cell = jnp.floor(hit_pt[:, ::-1] / res).astype(jnp.int32)  # [n, 2]
    cells = jnp.concatenate([cells, hit_cell[:, None, :]], axis=1)
    inside = (cells[..., 0] >= 0) & (cells[..., 0] < lay.h) & (cells[..., 1] >= 0) & (cells[..., 1] < lay.w)
    zero = jnp.zeros_like(valid, dtype=jnp.int32)
    d_free = jnp.concatenate([jnp.where(valid, free, 0), jnp.zeros((n, 1), jnp.int32)], axis=1)
    d_wall = jnp.concatenate([zero, jnp.where(hit & ~is_obj, ev.occ, 0)[:, None]], axis=1)
    d_obj = jnp.concatenate([zero, jnp.where(is_obj, ev.occ, 0)[:, None]], axis=1)
    return cells, jnp.where(inside[..., None], jnp.stack([d_free, d_wall, d_obj], -1), 0)


# ---------------------------------------------------------------------------------------------
# One update: the window around the robot
# ---------------------------------------------------------------------------------------------
def _window_origin(pos: jax.Array, lay: Layout, res: float) -> jax.Array:
    """Tile (row, col) of the window's first tile: the window keeps ``reach`` cells on every side."""
    c = jnp.floor(pos[::-1] / res).astype(jnp.int32)
    t0 = jnp.floor_divide(c - lay.reach, lay.tile)
    return jnp.clip(t0, 0, jnp.array([lay.ht - lay.wy, lay.wt - lay.wx]))


def _tile_rep(a: jax.Array, lay: Layout, apron: int) -> jax.Array:
    """Per-cell view [wy·T + 2·apron, wx·T + 2·apron] of a tile slice [wy + 2, wx + 2] (static pattern)."""
    t = lay.tile
    if apron <= t:  # repeat and slice (a gather of static indices is slow under vmap on the CPU)
        rep = jnp.repeat(jnp.repeat(a, t, 0), t, 1)
        return rep[t - apron:t - apron + lay.wy * t + 2 * apron, t - apron:t - apron + lay.wx * t + 2 * apron]
    ri = (np.arange(lay.wy * t + 2 * apron) - apron) // t + 1
    ci = (np.arange(lay.wx * t + 2 * apron) - apron) // t + 1
    return a[ri[:, None], ci[None, :]]


def update(b: Belief, pos: jax.Array, theta: jax.Array, obs: jax.Array, time, geo: Geometry, lay: Layout,
           cfg: BeliefConfig, ev: Evidence):
    """Fold one observation (taken at pose ``pos``, ``theta``; step ``time`` of the episode
    ``b.episode``) into the belief. Returns ``(belief, window)``: the window dict holds the updated
    slice with its apron (``static``, ``objects`` as int32, ``origin`` global cell of the slice's
    [0, 0], ``tile0`` the first tile) for the route update."""
    t, a = lay.tile, lay.apron
    time = jnp.asarray(time, jnp.int32)
    t0 = _window_origin(pos, lay, geo.resolution)
    o = t0 * t  # global cell of the window core's [0, 0]
    hs, ws = lay.wy * t + 2 * a, lay.wx * t + 2 * a
    st = jax.lax.dynamic_slice(b.static, (o[0], o[1]), (hs, ws)).astype(jnp.int32)  # apron coords: +a -a
    ob = jax.lax.dynamic_slice(b.objects, (o[0], o[1]), (hs, ws)).astype(jnp.int32)
    ep = jax.lax.dynamic_slice(b.tile_ep, (t0[0], t0[1]), (lay.wy + 2, lay.wx + 2))
    to = jax.lax.dynamic_slice(b.tile_obj, (t0[0], t0[1]), (lay.wy + 2, lay.wx + 2)).astype(jnp.int32)
    fresh_t = ep == b.episode
    objok_t = fresh_t & (time - to < cfg.obj_ttl)
    st = jnp.where(_tile_rep(fresh_t, lay, a), st, ev.prior)
    ob = jnp.where(_tile_rep(objok_t, lay, a), ob, 0)
    # Evidence, scattered into the core (deterministic integer adds).
    cells, inc = ray_evidence(pos, theta, obs, geo, lay, ev, cfg.max_range_margin)
    core = (lay.wy * t, lay.wx * t)
    loc = (cells - o).reshape(-1, 2)
    inc = inc.reshape(-1, 3)
    in_core = (loc[:, 0] >= 0) & (loc[:, 0] < core[0]) & (loc[:, 1] >= 0) & (loc[:, 1] < core[1])
    loc = jnp.where(in_core[:, None], loc, jnp.array(core, jnp.int32))  # dropped (negative indices would wrap)
    add = jnp.zeros(core + (3,), jnp.int32).at[loc[:, 0], loc[:, 1]].add(inc, mode="drop")
    hit_tile = jnp.zeros((lay.wy, lay.wx), bool).at[loc[:, 0] // t, loc[:, 1] // t].max(inc[:, 2] > 0, mode="drop")
    cs = (slice(a, a + core[0]), slice(a, a + core[1]))
    # Bayes in log-odds: the cell's total (static + objects) changes by exactly the evidence. Free
    # evidence first clears object evidence (ghosts of moving discs), the rest lowers the static
    # channel. Old object evidence decays before the new is added.
    o1 = jnp.maximum(ob[cs] - cfg.obj_decay, 0) + add[..., 2]
    absorbed = jnp.minimum(o1, -add[..., 0])
    ob_core = jnp.clip(o1 - absorbed, 0, cfg.obj_max)
    st_core = jnp.clip(st[cs] + add[..., 1] + add[..., 0] + absorbed, cfg.l_min, cfg.l_max)
    st = st.at[cs].set(st_core)
    ob = ob.at[cs].set(ob_core)
    inner = (slice(1, 1 + lay.wy), slice(1, 1 + lay.wx))
    to_core = jnp.where(hit_tile, time, jnp.where(objok_t[inner], to[inner], -(2**15)))
    b = b.replace(
        static=jax.lax.dynamic_update_slice(b.static, st_core.astype(jnp.int8), (o[0] + a, o[1] + a)),
        objects=jax.lax.dynamic_update_slice(b.objects, ob_core.astype(jnp.int8), (o[0] + a, o[1] + a)),
        tile_ep=jax.lax.dynamic_update_slice(b.tile_ep, jnp.full((lay.wy, lay.wx), b.episode, jnp.int32),
                                             (t0[0] + 1, t0[1] + 1)),
        tile_obj=jax.lax.dynamic_update_slice(b.tile_obj, to_core.astype(jnp.int16), (t0[0] + 1, t0[1] + 1)))
    return b, {"static": st, "objects": ob, "origin": o - a, "tile0": t0}


# ---------------------------------------------------------------------------------------------
# The route belief
# ---------------------------------------------------------------------------------------------
_BITS = np.array([1, 2, 4], np.uint8)  # node, east, north (static); << 3 with objects


def _window_occupancy(win: dict, lay: Layout):
    """(occupied static, occupied with objects) of the window slice; the outside is occupied."""
    hs, ws = win["static"].shape
    rows = win["origin"][0] + jnp.arange(hs)[:, None]
    cols = win["origin"][1] + jnp.arange(ws)[None, :]
    outside = (rows < 0) | (rows >= lay.h) | (cols < 0) | (cols >= lay.w)
    return outside | (win["static"] > 0), outside | (win["static"] + win["objects"] > 0)




def _pack(node, east, north):
    return (node.astype(jnp.uint8) * _BITS[0]) | (east.astype(jnp.uint8) * _BITS[1]) | (north.astype(jnp.uint8) * _BITS[2])


def _unpack(bits):
    return (bits & _BITS[0]) > 0, (bits & _BITS[1]) > 0, (bits & _BITS[2]) > 0


@functools.lru_cache(maxsize=None)
def _default_flags(lay: Layout) -> np.ndarray:
    """Flags of unknown space (free inside the map): bits with and without objects alike."""
    f = lay.f
    rows = np.arange(lay.hc) * f < lay.h
    cols = np.arange(lay.wc) * f < lay.w
    node = rows[:, None] & cols[None, :]
    east = node & np.pad(node[:, 1:], ((0, 0), (0, 1)))
    north = node & np.pad(node[1:, :], ((0, 1), (0, 0)))
    bits = node * 1 + east * 2 + north * 4
    return (bits | (bits << 3)).astype(np.uint8)


def _route_nodes(p: PlanState, b: Belief, time, target, lay: Layout, cfg: BeliefConfig, res: float,
                 known: bool = False):
    """(node, east, north, goal cell) of the graph ``route_graph`` describes (``known``: the
    flags as stored, the true map's: ``PlanConfig.known_map``)."""
    if known:
        bits = p.flags & 7
    else:
        rep = lay.tile // lay.f
        fresh = jnp.repeat(jnp.repeat(b.tile_ep[1:-1, 1:-1] == b.episode, rep, 0), rep, 1)
        recent = fresh & jnp.repeat(jnp.repeat(time - p.tile_t.astype(jnp.int32) < cfg.obj_ttl, rep, 0), rep, 1)
        bits = jnp.where(fresh, jnp.where(recent, p.flags >> 3, p.flags & 7), jnp.asarray(_default_flags(lay)) & 7)
    node, east, north = _unpack(bits)
    gc = coarse_cell(target, lay, res)
    node = node | ((jnp.arange(lay.hc)[:, None] == gc[0]) & (jnp.arange(lay.wc)[None, :] == gc[1]))  # no scatter
    return node, east, north, gc


def route_graph(p: PlanState, b: Belief, time, target, lay: Layout, cfg: BeliefConfig, res: float):
    """The coarse graph the field is relaxed on (``grid.coarse_open8`` [8, hc, wc]) and the goal
    cell: stale tiles read as free, object blockages older than ``obj_ttl`` fall back to the
    static flags; the goal's cell is passable. (``plan_update`` uses it packed:
    ``grid.coarse_open_bits``.)"""
    node, east, north, gc = _route_nodes(p, b, time, target, lay, cfg, res)
    return grid.coarse_open8(node, east, north), gc


def truth_route(m: Map, target: jax.Array, lay: Layout, res: float):
    """``(flags, field)`` of the true map (``PlanConfig.known_map``): the coarse flags of its
    occupancy grown by the robot radius (static and with-objects bits alike; the outside is
    occupied), and the exact distance field to ``target`` on that graph (``grid.coarse_distance``:
    the oracle's, at the coarse grid's resolution)."""
    f = lay.f
    occ = jnp.ones((lay.hc * f + 2, lay.wc * f + 2), bool).at[1:1 + lay.h, 1:1 + lay.w].set(m.grid != FREE)
    node, east, north = grid.coarse_passability(~grid.inflate(occ, lay.inflate), f)
    bits = _pack(node, east, north)
    gc = coarse_cell(target, lay, res)
    node = node | ((jnp.arange(lay.hc)[:, None] == gc[0]) & (jnp.arange(lay.wc)[None, :] == gc[1]))
    field = grid.coarse_distance(grid.coarse_open8(node, east, north), gc, lay.hc * lay.wc)
    return bits | (bits << 3), field


def coarse_cell(p: jax.Array, lay: Layout, res: float) -> jax.Array:
    """Coarse cell (row, col) holding point ``p`` (clipped to the grid)."""
    c = jnp.floor(p[::-1] / (res * lay.f)).astype(jnp.int32)
    return jnp.clip(c, 0, jnp.array([lay.hc - 1, lay.wc - 1]))


def field_metres(v: jax.Array, lay: Layout, res: float) -> jax.Array:
    """Field units -> metres."""
    return v.astype(jnp.float32) * (lay.f * res / grid.COARSE_STRAIGHT)


_PROGRESS = 0.25  # m of route a waypoint must save over the robot's own position
_RING_DIRS, _RING_RADII = 16, 3  # waypoint candidates around the robot: 16 directions x 3 radii
_AROUND = ((0, 0),) + grid.COARSE_MOVES  # a coarse cell and its 8 neighbours


def _moves_open(open8: jax.Array, c: jax.Array) -> jax.Array:
    """bool [8]: the moves out of coarse cell ``c`` that ``open8`` allows; ``open8`` is
    ``grid.coarse_open8``'s [8, hc, wc] or ``grid.coarse_open_bits``' packed [hc, wc] (one gather)."""
    if open8.ndim == 3:
        return open8[:, c[0], c[1]]
    return (open8[c[0], c[1]] >> jnp.arange(8, dtype=jnp.uint8)) & 1 > 0


def cost_to_go(v: jax.Array, open8: jax.Array, q: jax.Array, lay: Layout, res: float) -> jax.Array:
    """Route length (m) from point ``q`` on the coarse field ``v``: min over q's coarse cell and the
    neighbours the graph ``open8`` joins it to of V(c) + |q - centre(c)| (through walls nothing
    leaks; unreachable cells and the outside: inf). ``open8``: ``grid.coarse_open8`` [8, hc, wc]
    or ``grid.coarse_open_bits`` [hc, wc]. Written per neighbour (small-axis reductions are slow
    under vmap on the CPU)."""
    f = lay.f
    r0 = jnp.floor(q[1] / (res * f)).astype(jnp.int32)
    c0 = jnp.floor(q[0] / (res * f)).astype(jnp.int32)
    inside0 = (r0 >= 0) & (r0 < lay.hc) & (c0 >= 0) & (c0 < lay.wc)
    r0, c0 = jnp.clip(r0, 0, lay.hc - 1), jnp.clip(c0, 0, lay.wc - 1)
    if open8.ndim == 3:
        joined = lambda k: open8[k, r0, c0]
    else:
        b = open8[r0, c0]
        joined = lambda k: (b & jnp.uint8(1 << k)) != 0
    best = []
    for k, (di, dj) in enumerate(_AROUND):
        r, c = jnp.clip(r0 + di, 0, lay.hc - 1), jnp.clip(c0 + dj, 0, lay.wc - 1)
        val = v[r, c]
        dx = (c.astype(jnp.float32) + 0.5) * (res * f) - q[0]
        dy = (r.astype(jnp.float32) + 0.5) * (res * f) - q[1]
        m = field_metres(val, lay, res) + jnp.sqrt(dx * dx + dy * dy)
        ok = val < grid.COARSE_CAP if k == 0 else joined(k - 1) & (val < grid.COARSE_CAP)
        best.append(jnp.where(ok, m, jnp.inf))
    while len(best) > 1:
        best = [jnp.minimum(best[i], best[i + 1]) if i + 1 < len(best) else best[i] for i in range(0, len(best), 2)]
    return jnp.where(inside0, best[0], jnp.inf)


def _representatives(core: jax.Array, f: int):
    """Per coarse cell of the window core (bool [f·hcw, f·wcw] traversable): the index (in the
    f x f block, row-major) of its traversable fine cell nearest the block centre (the first such
    index on ties), and whether it has one. Dense: f·f selects in a static order."""
    off = (np.arange(f) + 0.5 - f / 2.0) ** 2
    d2 = (off[:, None] + off[None, :]).reshape(-1)
    order = np.argsort(d2, kind="stable")  # nearest first, then the lower index (argmin's tie rule)
    best = jnp.full((core.shape[0] // f, core.shape[1] // f), int(order[-1]), jnp.int32)
    for i in order[::-1]:
        best = jnp.where(core[i // f::f, i % f::f], jnp.int32(i), best)
    return best, core.reshape(core.shape[0] // f, f, core.shape[1] // f, f).any(axis=(1, 3))


def _descend(v: jax.Array, bits: jax.Array, cur: jax.Array, n: int, lay: Layout) -> jax.Array:
    """[n + 1, 2] coarse cells: ``cur`` and ``n`` steps of greedy descent of the field (to the
    neighbour with the least move cost + V; strict descent only, so no cycles; else stay).
    Unrolled, the argmin's picks as one-hot sums (gathers of per-robot arrays are slow under vmap)."""
    moves = jnp.array(grid.COARSE_MOVES, jnp.int32)
    costs = jnp.array(grid.COARSE_COSTS, jnp.int32)
    big = grid.COARSE_CAP + 100
    hi = jnp.array([lay.hc - 1, lay.wc - 1])
    c, path = cur, [cur]
    for _ in range(n):
        nb = jnp.clip(c[None, :] + moves, 0, hi)
        ok = _moves_open(bits, c)
        vn = v[nb[:, 0], nb[:, 1]].astype(jnp.int32)
        nv = jnp.where(ok, vn + costs, big)
        one = jnp.arange(8) == jnp.argmin(nv)
        best = jnp.min(nv)  # < big iff the pick is an allowed move
        v_j = jnp.sum(jnp.where(one, vn, 0))
        nb_j = jnp.sum(jnp.where(one[:, None], nb, 0), axis=0)
        c = jnp.where((best < big) & (v_j < v[c[0], c[1]].astype(jnp.int32)), nb_j, c)
        path.append(c)
    return jnp.stack(path)


def plan_update(p: PlanState, b: Belief, win: dict, pos: jax.Array, time, target: jax.Array, geo: Geometry,
                lay: Layout, cfg: BeliefConfig, pcfg: PlanConfig) -> PlanState:
    """The route belief after the belief update of this step: coarse flags of the window, ``sweeps``
    relaxation sweeps of the (warm) field, and the waypoint with hysteresis."""
    res, f = geo.resolution, lay.f
    time = jnp.asarray(time, jnp.int32)
    # Both channels at once as bit planes (bit 0: static, bit 1: with objects).
    occ_s, occ_a = _window_occupancy(win, lay)
    occ2 = occ_s.astype(jnp.uint8) | (occ_a.astype(jnp.uint8) << 1)
    k = lay.inflate
    cut = (slice(k, -k), slice(k, -k))  # core + one ring, where the inflation is exact
    trav2 = ~grid.dilate(occ2, k)[cut]  # the robot's centre fits (grid.inflate)
    plane = lambda x, i: ((x >> i) & 1) > 0
    node2, east2, north2 = grid.coarse_passability(trav2, f)
    bits_s = _pack(plane(node2, 0), plane(east2, 0), plane(north2, 0))
    bits_a = _pack(plane(node2, 1), plane(east2, 1), plane(north2, 1))
    occ_a, trav_a = plane(occ2, 1), plane(trav2, 1)
    co = win["tile0"] * (lay.tile // f)  # coarse origin of the window
    known = pcfg.known_map  # the ablation: the true map's flags stay, the field is exact from the start
    if not known:
        # The window writes whole tiles, so a tile's write time is the age of every object flag in
        # it that differs from the static one (where the two agree, the age is never read).
        flags = jax.lax.dynamic_update_slice(p.flags, bits_s | (bits_a << 3), (co[0], co[1]))
        tile_t = jax.lax.dynamic_update_slice(p.tile_t, jnp.full((lay.wy, lay.wx), time, jnp.int16),
                                              (win["tile0"][0], win["tile0"][1]))
        p = p.replace(flags=flags, tile_t=tile_t)
    node, east, north, gc = _route_nodes(p, b, time, target, lay, cfg, res, known)
    bits = grid.coarse_open_bits(node, east, north)  # [hc, wc] uint8: the route graph, packed
    restart = jnp.any(p.target != target) if known else (time == 0) | jnp.any(p.target != target)
    v = jnp.where(restart, grid.coarse_octile((lay.hc, lay.wc), gc), p.field)
    v = grid.coarse_sweeps(v, bits, gc, pcfg.sweeps)
    # Representative point of each window coarse cell: its traversable fine cell nearest its centre.
    core_a = trav_a[1:-1, 1:-1]
    hcw, wcw = core_a.shape[0] // f, core_a.shape[1] // f
    rep_i, rep_ok = _representatives(core_a, f)
    wo = win["origin"] + lay.apron  # global cell of core [0, 0]

    def rep_point(cells):
        """Points (m) of coarse cells [n, 2]: the representative point inside the window (where
        the cell has a traversable fine cell), else the cell's centre; and whether it was the former."""
        lc = cells - co
        in_win = (lc[:, 0] >= 0) & (lc[:, 0] < hcw) & (lc[:, 1] >= 0) & (lc[:, 1] < wcw)
        lcc = jnp.clip(lc, 0, jnp.array([hcw - 1, wcw - 1]))
        bi = rep_i[lcc[:, 0], lcc[:, 1]]
        rep_rc = lcc * f + jnp.stack([bi // f, bi % f], -1) + wo  # global fine cell
        ok = in_win & rep_ok[lcc[:, 0], lcc[:, 1]]
        return jnp.where(ok[:, None], (rep_rc[:, ::-1].astype(jnp.float32) + 0.5) * res,
                         (cells[:, ::-1].astype(jnp.float32) + 0.5) * (res * f)), ok

    def traversable(q):
        """Whether point ``q``'s fine cell is traversable on the window's grown belief (outside it: True)."""
        rcq = jnp.floor(q[::-1] / res).astype(jnp.int32) - wo
        inside = (rcq[0] >= 0) & (rcq[0] < core_a.shape[0]) & (rcq[1] >= 0) & (rcq[1] < core_a.shape[1])
        return ~inside | core_a[jnp.clip(rcq[0], 0, core_a.shape[0] - 1), jnp.clip(rcq[1], 0, core_a.shape[1] - 1)]

    n_near = int(math.ceil(4.0 * f * math.sqrt(2.0))) + 2  # samples to a neighbour's point (< 2 f cells away)
    code = grid.neighbourhood_code(occ_a)  # the window's 3 x 3 blocks, once for every segment
    # Belief path: greedy descent of the field from the robot's best neighbouring coarse cell, among
    # those whose representative point the robot can drive to in a straight line on the grown belief:
    # a coarse cell of f > 1 fine cells may hold a wall whose far side alone is traversable, and
    # the robot (its centre within the grown band) is then on the near side of its own cell.
    hc, wc = lay.hc, lay.wc
    rc = coarse_cell(pos, lay, res)
    cand = jnp.clip(rc[None, :] + jnp.array(_AROUND, jnp.int32), 0, jnp.array([hc - 1, wc - 1]))
    rep9, ok9 = rep_point(cand)
    def drivable(q):  # the segment pos -> q stays on traversable cells (beyond the robot's own cell)
        t = jnp.linspace(0.0, 1.0, n_near)[:, None]
        pts_ = pos[None, :] + t * (q - pos)[None, :]
        near = jnp.linalg.norm(pts_ - pos[None, :], axis=-1) < res
        return jnp.all(jax.vmap(traversable)(pts_) | near)

    seen9 = ok9 & jax.vmap(drivable)(rep9)
    val = v[cand[:, 0], cand[:, 1]].astype(jnp.float32) + jnp.linalg.norm(rep9 - pos, axis=-1) * (
        grid.COARSE_STRAIGHT / (f * res))
    mask9 = seen9 | ~jnp.any(seen9)  # the cells the robot can drive to (all 9 if none)
    val = jnp.where(mask9, val, jnp.inf)
    cur = jnp.sum(jnp.where((jnp.arange(9) == jnp.argmin(val))[:, None], cand, 0), axis=0)
    n_path = int(math.ceil(pcfg.lookahead / (f * res))) + 2
    path = _descend(v, bits, cur, n_path, lay)  # [n_path + 1, 2] coarse cells
    pts, _ = rep_point(path)
    # Candidates in sight (on the belief, within the look-ahead, beyond reach): the path points, a
    # ring of points around the robot (when no path point is in sight, e.g. beside an obstacle face
    # whose far side the path crosses in unknown space) and the goal.
    ang = jnp.arange(_RING_DIRS, dtype=jnp.float32) * (2.0 * jnp.pi / _RING_DIRS)
    radii = pcfg.lookahead * jnp.arange(1, _RING_RADII + 1, dtype=jnp.float32) / _RING_RADII
    ring = pos[None, None, :] + radii[None, :, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)[:, None, :]
    cands = jnp.concatenate([pts, ring.reshape(-1, 2), target[None, :]])
    n_c = cands.shape[0]
    is_goal = jnp.arange(n_c) == n_c - 1
    n_los = int(math.ceil(pcfg.lookahead / (0.5 * res))) + 2
    los_r = min(geo.robot_radius + pcfg.los_margin, res)  # segment_clear looks one cell around
    los = lambda q: grid.segment_clear_code(code, win["origin"], res, pos, q, los_r, n_los)
    ctg = lambda q: cost_to_go(v, bits, q, lay, res)
    dist = jnp.linalg.norm(cands - pos[None, :], axis=-1)
    # Line of sight: the ring's radii share their rays (a disc clear to radius i is clear to every
    # sample before it), sampled as densely as the path's segments; the others one segment each.
    m = -(-(n_los - 1) // _RING_RADII)  # samples per radius step
    step = jnp.arange(1, m + 1, dtype=jnp.float32) / m
    ca, sa = jnp.cos(ang)[:, None], jnp.sin(ang)[:, None]
    hit = [grid.points_blocked(code, win["origin"], res, pos[0], pos[1], los_r)]
    for i in range(_RING_RADII):
        t = radii[i] * step if i == 0 else radii[i - 1] + (radii[i] - radii[i - 1]) * step  # [m]
        b = grid.points_blocked(code, win["origin"], res, pos[0] + t[None, :] * ca, pos[1] + t[None, :] * sa, los_r)
        hit.append(hit[-1] | functools.reduce(jnp.bitwise_or, [b[:, j] for j in range(m)]))  # [dirs]
    ring_clear = ~jnp.stack(hit[1:], -1).reshape(-1)  # [dirs * radii], the order of ``ring``
    seg_clear = jax.vmap(los)(jnp.concatenate([pts, target[None, :]]))
    los_c = jnp.concatenate([seg_clear[:-1], ring_clear, seg_clear[-1:]])
    # A candidate in the grown band of a wall is no waypoint (the robot's centre cannot be there),
    # and its coarse cell's value may be that of the wall's far side.
    trav_c = jax.vmap(traversable)(cands)
    ctg_c = jax.vmap(ctg)(cands)
    # Progress: a waypoint's route is shorter than the robot's own (a coarse cell's point the robot
    # has passed, e.g. its own cell's, would pull it back and forth). The robot's route is measured
    # to the cell centres, as ``cost_to_go`` measures the candidates'.
    ctg_r = jnp.min(jnp.where(mask9, field_metres(v[cand[:, 0], cand[:, 1]], lay, res)
                              + jnp.linalg.norm((cand[:, ::-1].astype(jnp.float32) + 0.5) * (res * f) - pos, axis=-1),
                              jnp.inf))
    ahead = ctg_c < ctg_r - _PROGRESS
    ok = los_c & (dist <= pcfg.lookahead) & ((dist >= pcfg.reach) | is_goal) & ((trav_c & ahead) | is_goal)
    cost = jnp.where(is_goal, 0.0, ctg_c) + dist
    n_pts = pts.shape[0]
    on_path = jnp.arange(n_c) < n_pts
    # The farthest path point in sight; else the ring point in sight with the shortest route
    # (preferring far points: 0.1 m of route per metre of distance); the goal when in sight.
    j_path = jnp.argmax(jnp.where(ok & on_path, jnp.arange(n_c), -1))
    j_ring = jnp.argmin(jnp.where(ok & ~on_path, cost - 0.1 * dist, jnp.inf))
    j = jnp.where(ok[-1], n_c - 1, jnp.where(jnp.any(ok & on_path), j_path, j_ring))
    # None in sight: the first path point beyond reach (the rays keep the robot safe on the way,
    # and what they see reroutes the path).
    d_path = dist[:n_pts]
    j0 = jnp.argmax((d_path >= pcfg.reach) & (ahead[:n_pts] | (jnp.arange(n_pts) > 0)) | (jnp.arange(n_pts) == n_pts - 1))
    one0 = jnp.arange(n_pts) == j0
    pt0 = jnp.sum(jnp.where(one0[:, None], pts, 0.0), axis=0)
    found = jnp.any(ok)
    one = jnp.arange(n_c) == j
    new_wp = jnp.where(found, jnp.sum(jnp.where(one[:, None], cands, 0.0), axis=0), pt0)
    cost_new = jnp.where(found, jnp.sum(jnp.where(one, cost, 0.0)),
                         jnp.sum(jnp.where(one0, d_path + ctg_c[:n_pts], 0.0)))
    goal_new = found & ok[-1]
    # Hysteresis against the current waypoint.
    wp = p.waypoint
    d_wp = jnp.linalg.norm(wp - pos)
    at_goal = jnp.all(wp == target)
    cost_cur = d_wp + jnp.where(at_goal, 0.0, ctg(wp))
    blocked = ~los(wp) | (d_wp > pcfg.lookahead + 2.0 * geo.step_length)
    switch = (restart | goal_new | blocked | (d_wp < pcfg.reach) | (cost_new < cost_cur - pcfg.hysteresis))
    return p.replace(field=v, target=target, waypoint=jnp.where(switch, new_wp, wp))


# ---------------------------------------------------------------------------------------------
# The wrapper
# ---------------------------------------------------------------------------------------------
class BeliefEnv(EnvWrapper):
    """A ``NavEnv`` whose state carries the robot's occupancy belief (and route belief).

    ``BeliefEnv(env, cfg=BeliefConfig(), plan=PlanConfig())``; ``plan=None`` keeps only the
    occupancy belief. The belief layout is static and uses the geometry (resolution, radius,
    range, noise, dropout, rays) of ``params`` (default: ``env.default_params``): the params
    passed to ``step`` must agree with it in those fields. Everything else is the wrapped env's:
    observations, rewards, auto-reset (the belief follows it: a new episode starts from the prior,
    lazily).
    """

    def __init__(self, env: NavEnv, cfg: BeliefConfig = BeliefConfig(), plan: PlanConfig | None = PlanConfig(),
                 params: EnvParams | None = None):
        self.env = env
        self.cfg = cfg.validate()
        self.plan_cfg = plan.validate() if plan is not None else None
        self.geo = Geometry.of(env.default_params if params is None else params)
        self.ev = evidence(self.geo, self.cfg)
        self.name = getattr(env, "name", "custom") + "+belief"

    def layout(self, shape) -> Layout:
        return make_layout(tuple(int(s) for s in shape), self.geo, self.cfg, self.plan_cfg)

    def _observe(self, belief: Belief, plan, es: EnvState, obs: jax.Array):
        lay = self.layout(es.map.shape)
        belief, win = update(belief, es.pos, es.theta, obs, es.time, self.geo, lay, self.cfg, self.ev)
        if self.plan_cfg is not None:
            plan = plan_update(plan, belief, win, es.pos, es.time, es.target, self.geo, lay, self.cfg, self.plan_cfg)
        return belief, plan

    def _start(self, obs, es: EnvState):
        lay = self.layout(es.map.shape)
        belief = init_belief(lay, self.cfg)
        plan = init_plan(lay, es.target) if self.plan_cfg is not None else None
        if plan is not None and self.plan_cfg.known_map:
            flags, field = truth_route(es.map, es.target, lay, self.geo.resolution)
            plan = plan.replace(flags=flags, field=field, target=jnp.asarray(es.target, jnp.float32))
        belief, plan = self._observe(belief, plan, es, obs)
        return obs, BeliefState(env=es, belief=belief, plan=plan)

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        obs, es = self.env.reset(key, params)
        return self._start(obs, es)

    def reset_episode(self, key, m: Map, discs, theta, params: EnvParams):
        obs, es = self.env.reset_episode(key, m, discs, theta, params)
        return self._start(obs, es)

    def reset_batch(self, key: jax.Array, n: int, params: EnvParams | None = None):
        """``n`` robots on new maps (``NavEnv.reset_batch``), each with a fresh belief."""
        obs, es = self.env.reset_batch(key, n, params)
        return jax.vmap(self._start)(obs, es)

    def step(self, key: jax.Array, state: BeliefState, action: jax.Array, params: EnvParams | None = None):
        obs, es, reward, terminated, truncated, info = self.env.step(key, state.env, action, params)
        return obs, self._after_step(state, es, obs, terminated | truncated), reward, terminated, truncated, info

    def _after_step(self, state: BeliefState, es: EnvState, obs: jax.Array, done: jax.Array) -> BeliefState:
        """The state after an env step: a finished episode bumps the belief's episode (a lazy reset),
        then the step's observation is folded in."""
        belief = state.belief.replace(episode=state.belief.episode + done.astype(jnp.int32))
        plan = state.plan
        if plan is not None:
            plan = self._track(plan, state.env.pos, es.pos, done)
        belief, plan = self._observe(belief, plan, es, obs)
        return BeliefState(env=es, belief=belief, plan=plan)

    def _track(self, plan: PlanState, before: jax.Array, after: jax.Array, done: jax.Array) -> PlanState:
        """The route belief's memory of the robot's motion: where it was one step ago (the shield's
        no-return rule) and the stall detector (``PlanConfig.stall_radius``, ``stall_steps``,
        ``recover_steps``): a robot that stays within ``stall_radius`` of where it last left such a
        disc for ``stall_steps`` steps is stalled, and ``recover`` counts down ``recover_steps``."""
        pc = self.plan_cfg
        out = done | (jnp.linalg.norm(after - plan.anchor) > pc.stall_radius)
        stall = jnp.where(out, 0, plan.stall + 1)
        trigger = (stall >= pc.stall_steps) & (pc.recover_steps > 0)
        recover = jnp.where(done, 0, jnp.where(trigger, pc.recover_steps, jnp.maximum(plan.recover - 1, 0)))
        return plan.replace(last_pos=jnp.where(done, jnp.inf, before).astype(jnp.float32),
                            anchor=jnp.where(out, after, plan.anchor).astype(jnp.float32),
                            stall=jnp.where(trigger, 0, stall).astype(jnp.int32), recover=recover.astype(jnp.int32))

    # The belief as arrays (tests, figures).
    def logodds(self, state: BeliefState) -> jax.Array:
        """int32 log-odds [H, W] of one (unbatched) state's belief."""
        lay = self.layout(state.env.map.shape)
        return logodds_grid(state.belief, state.env.time, lay, self.cfg, self.ev)

    def safe_action(self, state: BeliefState):
        return self.env.safe_action(state.env)

    def is_safe(self, state: BeliefState, params=None):
        return self.env.is_safe(state.env, params)

    def apply_safe_rule(self, state: BeliefState, action, params=None, obs=None):
        return self.env.apply_safe_rule(state.env, action, params, obs)
