"""The 9-ray infrared range sensor model (thesis §4.5, eq. 5.13; SPEC §1 "Sensors").

Ray i points at heading ``theta + 40°·i``. Other layouts (e.g. a 200-beam lidar over 360°) come
from the static ``EnvParams.num_rays`` / ``ray_fov_deg`` (see ``ray_offsets_deg``). Each ray returns the exact distance from the
robot's rim to the first wall, object or disc, capped at ``R`` (``max_range``), and the label
of what it hit (0 when nothing is within range). Noise, dropout and the Robotino IR response
are optional and static in ``EnvParams``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import geometry
from jaxnav.types import NUM_RAYS, OBJECT, RAY_SPACING_DEG, WALL, Discs, EnvParams, Map

RAY_OFFSETS = jnp.deg2rad(jnp.arange(NUM_RAYS, dtype=jnp.float32) * RAY_SPACING_DEG)  # [9]
_OFF_COS, _OFF_SIN = jnp.cos(RAY_OFFSETS), jnp.sin(RAY_OFFSETS)


def ray_offsets_deg(num_rays: int = NUM_RAYS, fov_deg: float = 360.0) -> np.ndarray:
    """Ray offsets from the heading (degrees, counter-clockwise), a static layout.

    ``fov_deg == 360``: ``num_rays`` rays evenly around, ray 0 straight ahead, ``360/num_rays``
    apart (9 rays: the thesis's 40°). ``fov_deg < 360``: ``num_rays`` rays evenly from
    ``-fov/2`` to ``+fov/2``, both ends included (one ray: straight ahead).
    """
    if num_rays < 1 or not 0.0 < fov_deg <= 360.0:
        raise ValueError(f"num_rays={num_rays}, ray_fov_deg={fov_deg}: need num_rays >= 1 and 0 < ray_fov_deg <= 360")
    i = np.arange(num_rays, dtype=np.float64)
    if fov_deg >= 360.0:
        return i * (360.0 / num_rays)
    if num_rays == 1:
        return np.zeros(1)
    return -fov_deg / 2.0 + i * (fov_deg / (num_rays - 1))


def ray_directions(theta: jax.Array, num_rays: int = NUM_RAYS, fov_deg: float = 360.0) -> jax.Array:
    """Unit directions [num_rays, 2] of the rays: one sin/cos, then rotations of the fixed offsets.

    The thesis layout (9 rays, 360°) uses the module constants; other layouts are constants
    built at trace time from ``ray_offsets_deg``.
    """
    if num_rays == NUM_RAYS and fov_deg == 360.0:
        oc, os_ = _OFF_COS, _OFF_SIN
    else:
        off = np.deg2rad(ray_offsets_deg(num_rays, fov_deg))
        oc, os_ = jnp.asarray(np.cos(off), jnp.float32), jnp.asarray(np.sin(off), jnp.float32)
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * oc - s * os_, s * oc + c * os_], axis=-1)

# Robotino IR (Sharp GP2D120-like) response: volts = A / (d + B), reliable 0.04-0.30 m.
IR_A, IR_B = 0.4, 0.02  # in robotino mode ``sensor_noise`` is the std in volts


def cast(o: jax.Array, d: jax.Array, m: Map, discs: Discs, params: EnvParams, grid_dda: int = 0):
    """Exact centre-to-hit distance [n] and hit label [n] of rays from ``o`` along ``d`` [n, 2].

    ``grid_dda > 0`` traverses the grid cell by cell (Amanatides–Woo, that many cells per ray)
    instead of the analytic box test; both are exact and agree (tests/test_geometry.py).
    """
    size = m.size(params.resolution)
    t_border = geometry.ray_border(o, d, size)
    if grid_dda:
        t_map, l_map = jax.vmap(lambda di: geometry.ray_grid(m.grid, params.resolution, o, di, grid_dda))(d)
        t_map = jnp.minimum(t_map, t_border)
        l_map = jnp.where(t_map >= t_border, WALL, l_map)
    else:
        # The border is merged after the reduction: appending it as a 33rd "box" would break
        # the K = 32 vector width of the slab test.
        t_box, l_box = geometry.first_hit(geometry.ray_boxes(o, d, m.boxes, m.box_valid), m.box_label)
        t_map = jnp.minimum(t_box, t_border)
        l_map = jnp.where(t_border <= t_box, WALL, l_box)
    if discs.pos.shape[0] > 0:
        t_disc = jnp.min(geometry.ray_discs(o, d, discs.pos, discs.radius, discs.active), axis=-1)
        l_map = jnp.where(t_disc < t_map, OBJECT, l_map)
        t_map = jnp.minimum(t_map, t_disc)
    return t_map, l_map


def sense(key: jax.Array, pos: jax.Array, theta: jax.Array, m: Map, discs: Discs, params: EnvParams,
          grid_dda: int = 0) -> tuple[jax.Array, jax.Array]:
    """The 9 readings (metres from the rim, in [min_range, R]) and hit labels (0 = nothing in range)."""
    dist, lab, _ = sense_all(key, pos, theta, None, m, discs, params, grid_dda)
    return dist, lab


def sense_all(key: jax.Array, pos: jax.Array, theta: jax.Array, target, m: Map, discs: Discs,
              params: EnvParams, grid_dda: int = 0):
    """The 9 readings and labels, plus I_t (goal in range and in sight) when ``target`` is given.

    The line-of-sight ray to the goal is cast in the same batch as the 9 sensor rays
    (``params.num_rays`` rays in the layout of ``ray_offsets_deg``).
    """
    n = params.num_rays
    d = ray_directions(theta, n, params.ray_fov_deg)
    if target is not None:
        delta = target - pos
        goal_dist = jnp.linalg.norm(delta)
        d = jnp.concatenate([d, (delta / jnp.maximum(goal_dist, 1e-9))[None, :]], axis=0)
    t, lab = cast(pos, d, m, discs, params, grid_dda)
    visible = None
    if target is not None:
        visible = (goal_dist - params.robot_radius <= params.max_range) & (t[n] >= goal_dist)
        t, lab = t[:n], lab[:n]
    dist, lab = finish_readings(key, t - params.robot_radius, lab, params)
    return dist, lab, visible


def finish_readings(key: jax.Array, rim: jax.Array, lab: jax.Array, params: EnvParams):
    """Readings [n] and labels [n] from rim-to-hit distances ``rim`` [n] (``INF``-like when nothing
    is hit) and hit labels: cap at R, label 0 beyond R, then the optional noise, dropout and
    Robotino response, and the ``min_range`` fold. Shared by both backends (the MJX world's
    rangefinders measure from the rim directly).
    """
    dist = jnp.clip(rim, 0.0, params.max_range)
    in_range = rim < params.max_range
    lab = jnp.where(in_range, lab, 0)
    if params.sensor_noise > 0.0 or params.sensor_dropout > 0.0 or params.ir_robotino:
        k_noise, k_drop = jax.random.split(key)
        if params.ir_robotino:
            volts = IR_A / (dist + IR_B)
            volts = volts + params.sensor_noise * jax.random.normal(k_noise, dist.shape)  # noise in volts
            dist = IR_A / jnp.maximum(volts, 1e-6) - IR_B
        elif params.sensor_noise > 0.0:
            dist = dist + params.sensor_noise * params.max_range * jax.random.normal(k_noise, dist.shape)
        if params.sensor_dropout > 0.0:
            drop = jax.random.bernoulli(k_drop, params.sensor_dropout, dist.shape)
            dist = jnp.where(drop, params.max_range, dist)
            lab = jnp.where(drop, 0, lab)
        dist = jnp.clip(dist, 0.0, params.max_range)
    dist = jnp.maximum(dist, params.min_range)
    return dist, lab


def require_thesis_rays(params: EnvParams, who: str) -> None:
    """The one ray-layout guard: code that reads rays by index or assumes a fixed observation
    size (the control laws, the tabular/linear features, NNQL's 20 inputs) needs the thesis
    layout, 9 rays 40° apart over 360°."""
    n, fov = getattr(params, "num_rays", NUM_RAYS), getattr(params, "ray_fov_deg", 360.0)
    if n != NUM_RAYS or fov != 360.0:
        raise ValueError(f"{who} needs the thesis ray layout: EnvParams.num_rays={n!r} (allowed: {NUM_RAYS}), "
                         f"ray_fov_deg={fov!r} (allowed: 360.0)")
