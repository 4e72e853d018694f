"""A reactive infrared navigator in the spirit of thesis §6.3 ("thermal navigation").

§6.3 describes navigation by infrared sensing of edges and walls, the robot keeping its
distance to a building wall or road edge, with GPS for the goal. jaxnav's version steers by the
observation alone (eq. 5.13): the 9 range readings ``D_t`` (rays at 40°·i), the goal sector
``V_t`` (which ray points nearest the goal: the "GPS" part) and the goal-visible flag ``I_t``.
No learning, no map, no memory: the policy is a pure function of the current observation
(stateless), so it runs through ``evaluation.rollout`` like any policy.

Notation: ``d_i`` the reading of ray i (metres from the rim, ``R`` = nothing within range),
``r`` the robot radius, ``v`` the goal sector. Rays 1, 2, 3 (40°, 80°, 120°) look left, rays
8, 7, 6 (−40°, −80°, −120°) right. Each step, in this order:

1. **Goal seeking** when the way to the goal is clear: ``I_t = 1`` or ``d_v ≥ clear_distance``
   (default ``R``: nothing along the goal ray within range) with the neighbouring rays
   ``d_{v±1} ≥ side_clear`` (room for the body), or when no obstacle is near at all (every
   ray but the two rear ones reads more than ``wall_range``). The action is the turn that
   points the heading at ray v (v = 0: F; 1: L45; 2–4: L60; 5–7: R60; 8: R45).
2. **Wall following** otherwise, on the side of the nearest obstacle (smallest of the three
   side readings; left on a tie), at the set distance ``d_set`` from the rim. For a wall on
   the left (the right side mirrors rays i ↔ 9 − i and turns):

   - the wall line is estimated from the hit points ``p_i = (d_i + r) u(40°·i)`` of rays 1 and
     2 (robot frame): its direction ``φ`` (0 = parallel to the heading) and the distance
     ``D`` of the robot's centre from it; with only ray 2 on the wall, ``φ = 0`` and
     ``D = (d_2 + r) sin 80°``; with only ray 1, ``φ = 0`` and ``D = (d_1 + r) sin 40°``.
     A ray counts as on the wall when its perpendicular distance is within ``wall_range``;
   - control law (P on the distance error, feed-forward on the wall direction): desired turn
     ``Δ = φ + clip(k_dist · (D − (r + d_set)), ±max_correction)``, executed as the action whose
     turn is nearest ``Δ`` (0, ±30°, ±45°, ±60°);
   - inner corner / wall ahead: ``d_0 < front_distance`` turns away from the wall by 60°;
   - outer corner (the wall ends: a sudden range increase on the followed side): rays 1 and 2
     read off the wall while ray 3 (behind on that side) still sees it, so the robot has just
     passed the end: it turns toward the wall side by ``corner_turn`` and so goes round it;
     with nothing on that side at all it turns the same way to find the wall again.
   The robot leaves the wall as soon as rule 1 holds again (the goal ray is clear).
3. **Guard**: if the chosen action's heading is closer than ``stop_distance`` to an obstacle
   (the smaller reading of the two rays bracketing the new heading), the forward action with
   the largest such reading replaces it, and B (one step back) if the rear rays are freer still.

Endless circling: a stateless bug rule has no memory of where the following began, so it can
circle a concave obstacle whose goal side it keeps leaving too early. The leave test needs the
goal ray clear over the whole sensor range (``clear_distance = R``), which rules out leaving
into a pocket shallower than R; timeouts in the measured comparison are where this still
fails (docs/DESIGN.md gives the figures).

The defaults are for the thesis scale (r = 0.5 m, 1 m steps, R = 6 m); scale the metre fields
for other robots.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp

from jaxnav.checks import checker
from jaxnav import world
from jaxnav.sensors import require_thesis_rays
from jaxnav.types import ACTION_B, FORWARD_ACTIONS, NUM_RAYS, EnvParams

_TURNS = world.TURNS[:FORWARD_ACTIONS]  # turns (rad) of the forward actions F, L30, L45, L60, R30, R45, R60
# Turn toward the goal per goal sector v: ±30° for the sectors beside the heading (the goal is
# then within ±20° of it at the next step, no zig-zag), the largest turn (±60°) otherwise.
GOAL_TURN = jnp.deg2rad(jnp.array([0.0, 30.0, 60.0, 60.0, 60.0, -60.0, -60.0, -60.0, -30.0], jnp.float32))
# The two rays bracketing each forward action's new heading (for the guard).
MIRROR = jnp.array([(NUM_RAYS - i) % NUM_RAYS for i in range(NUM_RAYS)], jnp.int32)  # ray i <-> 9 - i


@dataclass(frozen=True)
class ThermalConfig:
    """Parameters of the reactive IR navigator (metres from the robot's rim; thesis scale)."""

    d_set: float = 1.0
    """set distance kept to the followed wall (rim to wall, m)"""
    wall_range: float = 2.5
    """perpendicular distance (rim, m) within which a side ray counts as seeing the wall; also
    the distance at which an obstacle makes the robot start following"""
    k_dist: float = 0.6
    """P gain of the wall-distance error (rad of turn per m)"""
    max_correction_deg: float = 45.0
    """largest distance-correction turn (deg) added to the wall direction"""
    front_distance: float = 2.0
    """front reading (m) below which the robot turns away from the wall (inner corner)"""
    corner_turn_deg: float = 60.0
    """turn (deg) toward the wall side at an outer corner (the followed wall ended)"""
    clear_distance: float | None = None
    """goal-ray reading (m) that counts as a clear way to the goal (None: the sensor range R)"""
    side_clear: float = 0.5
    """readings (m) the rays beside the goal ray need for the goal step"""
    stop_distance: float = 0.3
    """guard: an action whose step passes closer than this (m, rim) to a sensed point is replaced"""

    def validate(self) -> "ThermalConfig":
        need = checker(self, "ThermalConfig.")
        need(self.d_set > 0, "d_set", "> 0")
        need(self.wall_range > self.d_set, "wall_range", f"> d_set = {self.d_set}")
        need(self.k_dist >= 0, "k_dist", ">= 0")
        need(0 <= self.max_correction_deg <= 90, "max_correction_deg", "[0, 90]")
        need(self.front_distance > 0, "front_distance", "> 0")
        need(0 < self.corner_turn_deg <= 60, "corner_turn_deg", "(0, 60]")
        need(self.clear_distance is None or self.clear_distance > 0, "clear_distance", "None or > 0")
        need(self.side_clear >= 0, "side_clear", ">= 0")
        need(self.stop_distance >= 0, "stop_distance", ">= 0")
        return self


def follow_left(d: jax.Array, r: float, cfg: ThermalConfig) -> tuple[jax.Array, dict]:
    """Desired turn (rad) for following a wall on the LEFT from readings ``d`` [9] (m, rim).

    Returns (turn, diagnostics: wall distance D from the centre, direction φ, corner/front flags).
    """
    ang1, ang2 = math.radians(40.0), math.radians(80.0)
    perp1 = (d[1] + r) * math.sin(ang1)
    perp2 = (d[2] + r) * math.sin(ang2)
    lim = cfg.wall_range + r
    on1, on2 = perp1 <= lim, perp2 <= lim
    p1 = (d[1] + r) * jnp.array([math.cos(ang1), math.sin(ang1)])
    p2 = (d[2] + r) * jnp.array([math.cos(ang2), math.sin(ang2)])
    e = p1 - p2
    n = jnp.maximum(jnp.linalg.norm(e), 1e-6)
    phi_line = jnp.arctan2(e[1], e[0])
    d_line = jnp.abs(p1[0] * p2[1] - p1[1] * p2[0]) / n
    phi = jnp.where(on1 & on2, phi_line, 0.0)
    dist = jnp.where(on1 & on2, d_line, jnp.where(on2, perp2, perp1))
    corr = jnp.clip(cfg.k_dist * (dist - (r + cfg.d_set)), -math.radians(cfg.max_correction_deg),
                    math.radians(cfg.max_correction_deg))
    turn = phi + corr
    no_wall = ~on1 & ~on2
    front = d[0] < cfg.front_distance
    turn = jnp.where(no_wall, math.radians(cfg.corner_turn_deg), turn)
    # Something ahead: never turn toward the wall side (the blind wedge between rays 0 and 1).
    turn = jnp.where(d[0] < cfg.wall_range, jnp.minimum(turn, 0.0), turn)
    turn = jnp.where(front, -math.radians(60.0), turn)
    perp3 = (d[3] + r) * math.sin(math.radians(120.0))
    corner = no_wall & (perp3 <= lim)
    return turn, {"dist": dist, "phi": phi, "corner": corner, "front": front, "no_wall": no_wall}


def act(obs: jax.Array, params: EnvParams, cfg: ThermalConfig) -> jax.Array:
    """One robot's action from its observation [20] (module docstring, rules 1-3)."""
    big = params.max_range
    d = obs[:NUM_RAYS] * big
    v = jnp.clip(jnp.round(obs[NUM_RAYS] * (NUM_RAYS - 1)), 0, NUM_RAYS - 1).astype(jnp.int32)
    visible = obs[NUM_RAYS + 1] > 0.5
    r = params.robot_radius
    clear = big * (1.0 - 1e-4) if cfg.clear_distance is None else min(cfg.clear_distance, big * (1.0 - 1e-4))
    neighbours_ok = (d[(v + 1) % NUM_RAYS] >= cfg.side_clear) & (d[(v - 1) % NUM_RAYS] >= cfg.side_clear)
    goal_free = visible | ((d[v] >= clear) & neighbours_ok)
    front_rays = jnp.array([0, 1, 2, 3, 6, 7, 8])
    near = jnp.min(d[front_rays]) < cfg.wall_range
    # Wall following on the side of the nearest obstacle.
    left_near = jnp.min(d[jnp.array([1, 2, 3])])
    right_near = jnp.min(d[jnp.array([8, 7, 6])])
    left = left_near <= right_near
    turn_l, _ = follow_left(d, r, cfg)
    turn_r, _ = follow_left(d[MIRROR], r, cfg)
    turn_wall = jnp.where(left, turn_l, -turn_r)
    turn_goal = GOAL_TURN[v]
    # Goal clear next to a wall: head for the goal unless that turns into the wall (then follow).
    turn_free = jnp.where(left, jnp.minimum(turn_goal, turn_wall), jnp.maximum(turn_goal, turn_wall))
    turn = jnp.where(~near, turn_goal, jnp.where(goal_free, turn_free, turn_wall))
    return choose_action(turn, d, params, cfg)


def choose_action(turn: jax.Array, d: jax.Array, params: EnvParams, cfg: ThermalConfig) -> jax.Array:
    """The forward action whose turn is nearest ``turn`` among those whose step keeps ``stop_distance``
    from every sensed point (rule 3); else B if that is safe; else the forward action with most room."""
    room = world.step_clearance(d, params)  # [8]
    safe = room >= cfg.stop_distance
    err = jnp.where(safe[:FORWARD_ACTIONS], jnp.abs(_TURNS - turn), jnp.inf)
    nearest = jnp.argmin(err).astype(jnp.int32)
    most_room = jnp.argmax(room[:FORWARD_ACTIONS]).astype(jnp.int32)
    fallback = jnp.where(safe[ACTION_B], ACTION_B, most_room)
    return jnp.where(jnp.any(safe[:FORWARD_ACTIONS]), nearest, fallback).astype(jnp.int32)


def make_policy(params: EnvParams, cfg: ThermalConfig = ThermalConfig()) -> Callable:
    """Env policy ``(obs [N, 20], env_state [N]) -> actions [N]``; uses the observation only."""
    cfg = cfg.validate()
    require_thesis_rays(params, "reactive.make_policy")

    def policy(obs, env_state=None):
        return jax.vmap(lambda o: act(o, params, cfg))(obs)

    return policy
