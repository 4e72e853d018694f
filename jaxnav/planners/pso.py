"""Particle-swarm path planning (thesis §6.2, eq. 6.1/6.2) and a path follower for the env.

The planner
-----------
A particle is a path: ``K`` interior waypoints between the map's start and goal, flattened to
a position vector ``y`` of dimension ``D = 2K`` (x, y in metres). Velocities and positions
follow the thesis's eq. 6.1/6.2 with an inertia weight ``w`` (Shi & Eberhart), so per
dimension ``d``::

    v_i^d <- w v_i^d + c1 r1^d (pbest_i^d - y_i^d) + c2 r2^d (gbest^d - y_i^d)     (6.1)
    y_i^d <- y_i^d + v_i^d                                                        (6.2)

with ``r1, r2 ~ U[0, 1]`` drawn per particle and dimension, ``w`` falling linearly from
``w_start`` to ``w_end`` over the iterations (``w_end = w_start`` keeps it constant), each
velocity component clamped to ``±v_max`` (``v_clamp`` × the larger map side), and positions
clipped to the map shrunk by the planning radius (so waypoints never leave the map; the map is
convex, so no segment between two such points leaves it either). ``pbest`` / ``gbest`` are the
personal and global best positions by fitness (gbest topology). Everything is one
``lax.scan`` over the iterations; ``jax.vmap`` runs one swarm per map.

Fitness of a path with points ``p_0 = start, p_1..p_K, p_{K+1} = goal`` (minimised)::

    f = w_length · L + w_energy · r · Σ|Δθ_j| + w_time · T + w_collision · C

- ``L``: path length (m); ``Δθ_j``: the turn at interior point j (angle between consecutive
  segments), so ``L + r · Σ|Δθ|`` is exactly the env's energy metric (distance + robot radius ×
  |turning|, docs/DESIGN.md) and ``w_energy`` prices its turning part (an energy-constrained
  PSO);
- ``T``: time in env steps: ``L / step_length`` plus the extra steps sharp turns cost, since
  one action turns at most 60° (``Σ max(0, |Δθ_j| / 60° − 1)``) (a time-constrained PSO);
- ``C``: collisions, ``Σ_{segments, boxes} hit · (1 + inside length)``: ``hit`` is the exact
  test below, and the length of the segment inside the box grown by the planning radius (a
  square) grades how deep a colliding path runs through it, so the swarm is pulled out of
  obstacles instead of seeing a flat penalty.

Exact collision check. The map's box list covers exactly its occupied cells (every box edge
on a cell edge, ``types.Map``), so testing a segment against every box is testing it against
every cell it passes through, with no sampling. The robot is a disc of radius ``r`` swept along
the segment, plus a planning margin ``margin`` for the follower's tracking error: a segment
collides with a box iff its distance to the box is ≤ ``ρ = r + margin``, i.e. iff it meets
the box's Minkowski sum with a disc of radius ρ (a rounded box). That is tested exactly as: the
segment meets the box grown by ρ in x only, or the box grown by ρ in y only (slab clips, the
cross-shaped core of the rounded box), or passes within ρ of one of the 4 corners
(``geometry.swept_disc_boxes``). Outside the grid is wall; waypoints are clipped to ``[ρ, size − ρ]``
and the start/goal are the map's own (the env guarantees their clearance), so the border is
never crossed. Dynamic discs are *not* in the map the planner sees; the env still simulates
them (rays, clearance, collisions) while the robot follows the plan (``follower_policy``), so
a plan that leads into a moving disc ends in a counted collision (SPEC §2, issue 5).

Initialisation: particle 0 is the straight line (waypoints evenly spaced on it);
``init_random`` of the swarm have uniformly random waypoints in the map, sorted by their
projection on the start→goal line (monotone paths); the rest are arcs ``line + A sin(π t) n``
bent to a random side by a random amplitude ``|A| ≤ init_arc`` × the start–goal distance, plus
Gaussian noise ``init_noise`` × that distance / (K + 1). Initial velocities are zero.

The follower that tracks a plan in the env is ``planners/follower.py``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, Literal

import jax
import jax.numpy as jnp

from jaxnav import world
from jaxnav import geometry
from jaxnav.planners.follower import FollowerConfig, follower_policy
from jaxnav.checks import checker
from jaxnav.types import NUM_RAYS, EnvParams, Map

MAX_TURN = math.radians(60.0)  # the largest turn one action makes (thesis eq. 5.12)


@dataclass(frozen=True)
class PSOConfig:
    """PSO planner settings (defaults tuned on thesis-250 held-out maps, docs/DESIGN.md)."""

    n_particles: int = 64
    """swarm size"""
    n_iters: int = 100
    """PSO iterations (one ``lax.scan`` step each)"""
    n_waypoints: int = 6
    """K: interior waypoints of a path (a particle has 2K coordinates)"""
    c1: float = 1.5
    """cognitive acceleration coefficient of eq. 6.1 (pull to the personal best)"""
    c2: float = 1.5
    """social acceleration coefficient of eq. 6.1 (pull to the global best)"""
    w_start: float = 0.9
    """inertia weight at the first iteration"""
    w_end: float = 0.4
    """inertia weight at the last iteration (linear decrease; = w_start for a constant weight)"""
    v_clamp: float = 0.1
    """velocity clamp per coordinate, as a fraction of the larger map side"""
    margin: float = 0.5
    """planning clearance beyond the robot radius (m): a segment closer than r + margin to an occupied cell collides"""
    w_length: float = 1.0
    """fitness weight of the path length (per metre)"""
    w_collision: float = 100.0
    """fitness weight of the collision term (per colliding segment-box pair, plus per metre inside)"""
    w_energy: float = 1.0
    """fitness weight of the turning energy r · Σ|Δθ| (metres of wheel travel; 1 = the env's energy metric)"""
    w_time: float = 0.1
    """fitness weight of the time term (env steps: L / step_length + extra steps of turns over 60°)"""
    init_random: float = 0.25
    """fraction of the swarm initialised with uniformly random (sorted) waypoints"""
    init_arc: float = 0.5
    """largest arc amplitude of the other initial paths, as a fraction of the start-goal distance"""
    init_noise: float = 0.05
    """std of the noise on the initial arc paths, as a fraction of the start-goal distance / (K + 1)"""

    def validate(self) -> "PSOConfig":
        need = checker(self, "PSOConfig.")
        need(isinstance(self.n_particles, int) and self.n_particles >= 2, "n_particles", "integers >= 2")
        need(isinstance(self.n_iters, int) and self.n_iters >= 1, "n_iters", "integers >= 1")
        need(isinstance(self.n_waypoints, int) and self.n_waypoints >= 1, "n_waypoints", "integers >= 1")
        need(self.c1 >= 0, "c1", ">= 0")
        need(self.c2 >= 0, "c2", ">= 0")
        need(0 <= self.w_start <= 1.2, "w_start", "[0, 1.2]")
        need(0 <= self.w_end <= 1.2, "w_end", "[0, 1.2]")
        need(0 < self.v_clamp <= 1, "v_clamp", "(0, 1]")
        need(self.margin >= 0, "margin", ">= 0")
        need(self.w_length >= 0, "w_length", ">= 0")
        need(self.w_collision > 0, "w_collision", "> 0")
        need(self.w_energy >= 0, "w_energy", ">= 0")
        need(self.w_time >= 0, "w_time", ">= 0")
        need(0 <= self.init_random <= 1, "init_random", "[0, 1]")
        need(self.init_arc >= 0, "init_arc", ">= 0")
        need(self.init_noise >= 0, "init_noise", ">= 0")
        return self


def path_collisions(points: jax.Array, m: Map, radius) -> tuple[jax.Array, jax.Array]:
    """Per segment of the polyline ``points`` [n, 2]: (colliding boxes [n-1] int, inside length [n-1] m)."""
    hit, inside = jax.vmap(lambda a, b: geometry.swept_disc_boxes(a, b, m.boxes, m.box_valid, radius))(points[:-1], points[1:])
    return jnp.sum(hit, axis=-1), jnp.sum(inside, axis=-1)


def path_terms(points: jax.Array, m: Map, params: EnvParams, cfg: PSOConfig) -> dict:
    """The fitness terms of one path ``points`` [K+2, 2] (start, waypoints, goal)."""
    seg = points[1:] - points[:-1]
    seg_len = jnp.linalg.norm(seg, axis=-1)
    length = jnp.sum(seg_len)
    u, w = seg[:-1], seg[1:]
    cross = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    dot = jnp.sum(u * w, axis=-1)
    turns = jnp.abs(jnp.arctan2(cross, dot))  # 0 where a segment has zero length
    n_hits, inside = path_collisions(points, m, params.robot_radius + cfg.margin)
    return {
        "length": length,
        "turning": jnp.sum(turns),
        "time": length / params.step_length + jnp.sum(jnp.maximum(turns / MAX_TURN - 1.0, 0.0)),
        "hits": jnp.sum(n_hits),
        "collision": jnp.sum(n_hits + inside),
    }


def fitness(points: jax.Array, m: Map, params: EnvParams, cfg: PSOConfig) -> tuple[jax.Array, jax.Array]:
    """(fitness, number of colliding segment-box pairs) of a path [K+2, 2]; see the module docstring."""
    t = path_terms(points, m, params, cfg)
    f = (cfg.w_length * t["length"] + cfg.w_energy * params.robot_radius * t["turning"]
         + cfg.w_time * t["time"] + cfg.w_collision * t["collision"])
    return f, t["hits"]


def _with_ends(y: jax.Array, m: Map) -> jax.Array:
    """Particle [2K] -> path [K+2, 2]."""
    return jnp.concatenate([m.start[None].astype(jnp.float32), y.reshape(-1, 2), m.goal[None].astype(jnp.float32)])


def init_swarm(key: jax.Array, m: Map, lo: jax.Array, hi: jax.Array, cfg: PSOConfig) -> jax.Array:
    """Initial positions [P, 2K]: the straight line, random sorted paths, noisy arcs (module docstring)."""
    p, k = cfg.n_particles, cfg.n_waypoints
    k_rand, k_amp, k_noise = jax.random.split(key, 3)
    s, g = m.start.astype(jnp.float32), m.goal.astype(jnp.float32)
    dg = g - s
    dist = jnp.linalg.norm(dg)
    along = dg / jnp.maximum(dist, 1e-9)
    normal = jnp.array([-along[1], along[0]])
    t = jnp.arange(1, k + 1, dtype=jnp.float32) / (k + 1)  # [K]
    line = s + t[:, None] * dg  # [K, 2]
    amp = jax.random.uniform(k_amp, (p, 1, 1), minval=-cfg.init_arc, maxval=cfg.init_arc) * dist
    noise = jax.random.normal(k_noise, (p, k, 2)) * cfg.init_noise * dist / (k + 1)
    arcs = line[None] + amp * jnp.sin(jnp.pi * t)[None, :, None] * normal + noise  # [P, K, 2]
    rand = jax.random.uniform(k_rand, (p, k, 2), minval=lo, maxval=hi)
    order = jnp.argsort((rand - s) @ along, axis=-1)  # monotone along start -> goal
    rand = jnp.take_along_axis(rand, order[..., None], axis=1)
    n_rand = int(round(cfg.init_random * p))
    idx = jnp.arange(p)
    pos = jnp.where(((idx >= 1) & (idx < 1 + n_rand))[:, None, None], rand, arcs)
    pos = pos.at[0].set(line)
    return jnp.clip(pos, lo, hi).reshape(p, 2 * k)


def inertia_weight(it, n_iters: int, w_start, w_end):
    """The inertia weight w of iteration ``it`` (0-based) of ``n_iters``: linear from ``w_start`` to ``w_end``."""
    return w_start + (w_end - w_start) * it / max(n_iters - 1, 1)


def swarm_step(key: jax.Array, x: jax.Array, v: jax.Array, pb_x: jax.Array, gb_x: jax.Array, w, c1, c2, v_max,
               lo, hi) -> tuple[jax.Array, jax.Array]:
    """One move of the swarm, eq. 6.1/6.2 with the inertia weight ``w`` (module docstring); shared by the
    planner and the controller tuner (``learners/pso_tune.py``).

    x, v, pb_x [P, D] (positions, velocities, personal bests), gb_x [D] (the global best);
    ``r1, r2 ~ U[0, 1]`` [P, D] drawn from ``key``; each velocity component is clamped to ``±v_max``
    and the positions are clipped to ``[lo, hi]`` (broadcast against [P, D]). Returns (x, v).
    """
    r1, r2 = jax.random.uniform(key, (2,) + x.shape)
    v = w * v + c1 * r1 * (pb_x - x) + c2 * r2 * (gb_x[None] - x)  # eq. 6.1 (inertia weight)
    v = jnp.clip(v, -v_max, v_max)
    return jnp.clip(x + v, lo, hi), v  # eq. 6.2


def update_bests(x, f: jax.Array, pb_x, pb_f: jax.Array):
    """Personal and global bests after the swarm at ``x`` scored ``f`` [P] (lower is better; a personal
    best moves only on a strict improvement, the global best is the first of the lowest).

    ``x``, ``pb_x``: the positions [P, D], or a pytree of [P, ...] leaves (positions and what is kept
    with them). Returns (pb_x, pb_f [P], gb_x (the leaves of the best particle), gb_f [])."""
    better = f < pb_f
    pb_x = jax.tree.map(lambda a, b: jnp.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), x, pb_x)
    pb_f = jnp.where(better, f, pb_f)
    i = jnp.argmin(pb_f)
    return pb_x, pb_f, jax.tree.map(lambda a: a[i], pb_x), pb_f[i]


def _plan(key: jax.Array, m: Map, params: EnvParams, cfg: PSOConfig):
    """PSO on one map; returns (best path [K+2, 2], its fitness, collision free, gbest fitness per iteration)."""
    rho = params.robot_radius + cfg.margin
    size = m.size(params.resolution)
    lo = jnp.minimum(rho, size / 2)
    hi = jnp.maximum(size - rho, size / 2)
    lo2, hi2 = jnp.tile(lo, cfg.n_waypoints), jnp.tile(hi, cfg.n_waypoints)
    v_max = cfg.v_clamp * jnp.max(size)
    k_init, k_run = jax.random.split(key)
    x = init_swarm(k_init, m, lo, hi, cfg)
    eval_all = jax.vmap(lambda y: fitness(_with_ends(y, m), m, params, cfg))
    f, _ = eval_all(x)
    best = jnp.argmin(f)

    def body(carry, inp):
        x, v, pb_x, pb_f, gb_x, gb_f = carry
        it, k = inp
        w = inertia_weight(it, cfg.n_iters, cfg.w_start, cfg.w_end)
        x, v = swarm_step(k, x, v, pb_x, gb_x, w, cfg.c1, cfg.c2, v_max, lo2, hi2)  # kept inside the map
        f, _ = eval_all(x)
        pb_x, pb_f, gb_x, gb_f = update_bests(x, f, pb_x, pb_f)
        return (x, v, pb_x, pb_f, gb_x, gb_f), gb_f

    carry = (x, jnp.zeros_like(x), x, f, x[best], f[best])
    iters = jnp.arange(cfg.n_iters, dtype=jnp.float32)
    (_, _, _, _, gb_x, gb_f), history = jax.lax.scan(body, carry, (iters, jax.random.split(k_run, cfg.n_iters)))
    path = _with_ends(gb_x, m)
    _, hits = fitness(path, m, params, cfg)
    return path, gb_f, hits == 0, history


@functools.partial(jax.jit, static_argnames=("cfg",))
def _plan_jit(key, m, params, cfg):
    return _plan(key, m, params, cfg)


def plan(key: jax.Array, m: Map, params: EnvParams, cfg: PSOConfig = PSOConfig()):
    """Plan a path on one map with PSO (jitted; ``jax.vmap`` it over keys and maps, or use ``plan_batch``).

    Args:
      key: PRNG key of this map's swarm.
      m: the map (its static obstacles: the box list; dynamic discs are not seen).
      params: env parameters (robot radius, resolution, step length).
      cfg: ``PSOConfig`` (static).
    Returns:
      ``(waypoints [K+2, 2], cost, collision_free)``: the global best path including the start
      and the goal (m), its fitness, and whether no segment comes within r + margin of an
      occupied cell (exact test).
    """
    path, cost, free, _ = _plan_jit(key, m, params, cfg.validate())
    return path, cost, free


def plan_history(key: jax.Array, m: Map, params: EnvParams, cfg: PSOConfig = PSOConfig()) -> jax.Array:
    """The global best fitness after each iteration [n_iters] (non-increasing)."""
    return _plan_jit(key, m, params, cfg.validate())[3]


def plan_batch(keys: jax.Array, maps: Map, params: EnvParams, cfg: PSOConfig = PSOConfig()):
    """``plan`` vmapped over keys [B] and maps [B]: (waypoints [B, K+2, 2], cost [B], collision_free [B])."""
    cfg = cfg.validate()
    return jax.vmap(lambda k, m: plan(k, m, params, cfg))(keys, maps)


def make_policy(keys: jax.Array, env_state, params: EnvParams, cfg: PSOConfig = PSOConfig(),
                follower: FollowerConfig = FollowerConfig()):
    """Plan on each robot's map (``env_state.map``, batched [N]) and return ``(policy, (waypoints, cost, free))``."""
    plans = plan_batch(keys, env_state.map, params, cfg)
    return follower_policy(plans[0], params, follower), plans

