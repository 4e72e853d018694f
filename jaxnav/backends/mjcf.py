"""MJCF (MuJoCo XML) scenes from jaxnav maps, for the MJX backend (SPEC §1 "Second backend").

One scene = a ground plane, four border walls just outside the map (outside the grid is wall,
as in the raycast world), one box geom per entry of the map's merged, cell-aligned box list
(``Map.boxes [4, K]``, ``Map.box_valid``: the generators already merge neighbouring cells into
rectangles, so the scene has K + 4 boxes, not one per cell), the robot and the dynamic discs:

- **Robot**: a sphere of radius ``r`` centred at height ``r`` on a body with three planar joints
  (slide x, slide y, hinge z, in that order: ``qpos = (x, y, θ)``), so a horizontal slice
  through its centre is the raycast world's disc. A sphere because MJX has no cylinder–box
  collider and its ray skips cylinders. The floor does not collide with it (``contype`` /
  ``conaffinity`` 0 on the plane): the planar joints carry it, so floor contacts could only add
  friction against the velocity commands.
- **Sensors**: 9 sites on the robot's rim at headings 40°·i (thesis §4.5; other layouts:
  ``EnvParams.num_rays`` / ``ray_fov_deg``), each with its z-axis pointing outward along the
  ray, and one ``rangefinder`` per site (``cutoff`` = R).
  A rangefinder measures from its site, so the readings are rim distances, as jaxnav's.
- **Obstacles**: boxes are ``2r`` tall (floor to the robot's top), so every contact and every
  horizontal ray at the robot's centre height is the 2-D problem of the raycast world.
  Materials ``wall`` / ``object`` carry the label; MJX's ray needs at least one material in the
  model (it indexes ``mat_rgba`` by ``geom_matid``).
- **Discs**: mocap bodies with a sphere of the disc radius at the robot's centre height: the
  horizontal slice is exactly the raycast world's disc, for rays and for the sphere–sphere
  contact (MJX's ray skips cylinders, which rules out the literal disc shape).
- **Contact slots** (``contact_slots`` = S > 0, the env's template): the K + 4 boxes are then
  ray-only (``contype`` 0) and S extra invisible boxes (no material, alpha 0: MJX's ray skips
  them; group 3: hidden in the viewer) are the only geoms the robot collides with; the env
  copies the S boxes nearest to the robot into them before each action (an exact broad phase
  while at most S boxes lie within a step of the robot; see ``jaxnav.backends.mjx``). With
  ``contact_slots`` = 0 (scene files) the boxes collide themselves.

``scene_xml`` writes the boxes of one map (a file the MuJoCo viewer opens: ``python -m
mujoco.viewer --mjcf scenes/tiny.xml``); the env builds a *template* with all K boxes parked
below the floor and sets ``geom_pos`` / ``geom_size`` per env from ``state.map`` (a fixed model
structure: different maps under one ``vmap``). Geom order is fixed and recorded in
``GeomLayout``. Host-side NumPy (the geometry helpers also take ``xp=jax.numpy``, for the env).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxnav.checks import checker
from jaxnav.sensors import ray_offsets_deg
from jaxnav.types import NUM_RAYS, OBJECT, RAY_SPACING_DEG, WALL

PARK_Z = -1000.0  # invalid (padding) boxes, unused contact slots and inactive discs sit this far below the floor
PARK_SIZE = 0.01  # half-size of a parked box (m)
SLOT_GROUP = 3  # geom group of the contact slots (hidden in the MuJoCo viewer by default)
FLOOR_GROUP = 2


@dataclass(frozen=True)
class MjxPhysics:
    """Physics of the MJX world (docs/DESIGN.md "MJX backend"); static (hashable) settings.

    One action lasts ``step_time`` seconds of simulated time, split into ``substeps`` MuJoCo
    steps of ``step_time / substeps`` s (Euler integrator). The planar velocity that carries the
    robot one step length in that time is written into ``qvel`` before every substep (an ideal
    velocity servo, see ``jaxnav.backends.mjx``), and contacts act through MuJoCo's soft
    constraint solver within the substep.
    """

    substeps: int = 8
    """MuJoCo steps per action; a wall contact can penetrate at most about step_length / substeps"""
    step_time: float = 1.0
    """simulated seconds per action (the robot moves at step_length / step_time m/s)"""
    robot_mass: float = 20.0
    """robot mass (kg; Festo Robotino: about 20 kg); the sphere's inertia follows from it"""
    friction: float = 0.0
    """sliding friction coefficient of robot contacts; 0 = frictionless (condim 1, cheapest)"""
    solver_iterations: int = 2
    """Newton iterations of the constraint solver (3 DOF: converges in 1-2)"""
    ls_iterations: int = 4
    """line-search iterations of the constraint solver"""
    contact_slots: int = 6
    """boxes (nearest first) the robot can collide with in one action; 0 = every box and border wall"""

    def validate(self) -> "MjxPhysics":
        need = checker(self, "physics.")
        need(isinstance(self.substeps, int) and self.substeps >= 1, "substeps", "integers >= 1")
        need(self.step_time > 0, "step_time", "> 0")
        need(self.robot_mass > 0, "robot_mass", "> 0")
        need(self.friction >= 0, "friction", ">= 0")
        need(isinstance(self.solver_iterations, int) and self.solver_iterations >= 1, "solver_iterations", "integers >= 1")
        need(isinstance(self.ls_iterations, int) and self.ls_iterations >= 1, "ls_iterations", "integers >= 1")
        need(isinstance(self.contact_slots, int) and self.contact_slots >= 0, "contact_slots", "integers >= 0")
        return self

    @property
    def timestep(self) -> float:
        return self.step_time / self.substeps


@dataclass(frozen=True)
class GeomLayout:
    """Geom ids of a generated scene, in the order ``scene_xml`` writes them: floor, 4 border
    walls, K map boxes, S contact slots, the robot, M discs."""

    n_boxes: int  # K
    n_discs: int = 0  # M
    n_slots: int = 0  # S

    floor: int = 0
    border: int = 1  # 4 border walls: ids 1..4
    n_border: int = 4

    @property
    def boxes(self) -> int:  # first of the K map boxes
        return self.border + self.n_border

    @property
    def slots(self) -> int:  # first of the S contact slots
        return self.boxes + self.n_boxes

    @property
    def robot(self) -> int:
        return self.slots + self.n_slots

    @property
    def discs(self) -> int:  # first of the M disc spheres
        return self.robot + 1

    @property
    def n_geoms(self) -> int:
        return self.discs + self.n_discs

    def labels(self, box_label: np.ndarray | None = None) -> np.ndarray:
        """Label (0 / WALL / OBJECT) of every geom id; ``box_label`` [K] fills the map boxes."""
        lab = np.zeros(self.n_geoms, np.int8)
        lab[self.border:self.border + self.n_border] = WALL
        if box_label is not None:
            lab[self.boxes:self.slots] = box_label
        lab[self.discs:] = OBJECT
        return lab


ROBOT_BODY = 1  # body id of the robot (0 is the world); discs are bodies 2..M+1


def box_geometry(boxes, valid, height, xp=np):
    """Centres [K, 3] and half-sizes [K, 3] of box geoms from ``Map.boxes`` [4, K] (x0, y0, x1, y1).

    Invalid boxes are parked ``PARK_Z`` below the floor with half-size ``PARK_SIZE``.
    ``xp`` is ``numpy`` (scene files) or ``jax.numpy`` (the env, per step).
    """
    x0, y0, x1, y1 = boxes[0], boxes[1], boxes[2], boxes[3]
    hz = 0.5 * height * xp.ones_like(x0)
    pos = xp.stack([0.5 * (x0 + x1), 0.5 * (y0 + y1), hz], axis=-1)
    size = xp.stack([0.5 * (x1 - x0), 0.5 * (y1 - y0), hz], axis=-1)
    v = valid[:, None]
    pos = xp.where(v, pos, xp.asarray([0.0, 0.0, PARK_Z], dtype=pos.dtype))
    size = xp.where(v, size, PARK_SIZE * xp.ones_like(size))
    return pos, size


def border_thickness(robot_radius, xp=np):
    """Border walls are max(2r, 1 m) thick: one substep cannot carry the robot through them."""
    return xp.maximum(2.0 * robot_radius, 1.0)


def border_geometry(width, height_m, thickness, height, xp=np):
    """Centres [4, 3] and half-sizes [4, 3] of the walls around [0, W] x [0, H] (left, right,
    bottom, top), each ``thickness`` thick and overlapping at the corners."""
    w, h, t = xp.asarray(width), xp.asarray(height_m), xp.asarray(thickness)
    z = 0.5 * height + 0.0 * w
    pos = xp.stack([xp.stack([-0.5 * t, 0.5 * h, z]),
                    xp.stack([w + 0.5 * t, 0.5 * h, z]),
                    xp.stack([0.5 * w, -0.5 * t, z]),
                    xp.stack([0.5 * w, h + 0.5 * t, z])])
    side = xp.stack([0.5 * t, 0.5 * h + t, z])
    cap = xp.stack([0.5 * w + t, 0.5 * t, z])
    size = xp.stack([side, side, cap, cap])
    return pos, size


def _f(x: float) -> str:
    return f"{float(x):.9g}"


def _vec(v) -> str:
    return " ".join(_f(x) for x in v)


def scene_xml(*, map_size: tuple[float, float], robot_radius: float, max_range: float, n_boxes: int,
              n_discs: int = 0, disc_radius: float = 1.0, boxes: np.ndarray | None = None,
              box_valid: np.ndarray | None = None, box_label: np.ndarray | None = None,
              start: tuple[float, float] | None = None, theta: float = 0.0,
              physics: MjxPhysics = MjxPhysics(), contact_slots: int = 0, ray_offsets=None,
              name: str = "jaxnav") -> str:
    """The MJCF text of one scene (see the module docstring).

    Args:
      map_size: (W, H) in metres.
      robot_radius, max_range: ``EnvParams.robot_radius`` and ``max_range`` (rangefinder cutoff).
      n_boxes: K box geoms; ``boxes`` [4, K] / ``box_valid`` [K] / ``box_label`` [K] fill them
        (``None``: all parked, a template whose boxes are set per env).
      n_discs: M mocap disc bodies of radius ``disc_radius`` (parked below the floor).
      start, theta: initial robot pose, written as the robot body's frame (the joints start at
        0). The env's template keeps the default (origin, heading 0): there ``qpos`` = (x, y, θ).
      physics: timestep, friction, solver settings.
      contact_slots: S > 0 makes the boxes ray-only and adds S invisible collision boxes.
      ray_offsets: headings (degrees) of the rangefinder sites relative to the robot (default: the
        thesis's 9 at 40°·i; ``jaxnav.sensors.ray_offsets_deg`` for other layouts).
    """
    physics.validate()
    r = float(robot_radius)
    w, h = float(map_size[0]), float(map_size[1])
    height = 2.0 * r
    thickness = float(border_thickness(r))
    if boxes is None:
        boxes = np.zeros((4, n_boxes), np.float32)
        box_valid = np.zeros(n_boxes, bool)
        box_label = np.full(n_boxes, WALL, np.int8)
    boxes = np.asarray(boxes, np.float64)
    box_valid = np.asarray(box_valid, bool)
    box_label = np.asarray(box_label, np.int8)
    if boxes.shape != (4, n_boxes) or box_valid.shape != (n_boxes,) or box_label.shape != (n_boxes,):
        raise ValueError(f"boxes {boxes.shape}, box_valid {box_valid.shape}, box_label {box_label.shape}: "
                         f"expected (4, {n_boxes}), ({n_boxes},), ({n_boxes},)")
    bpos, bsize = box_geometry(boxes, box_valid, height)
    wpos, wsize = border_geometry(w, h, thickness, height)
    condim = 3 if physics.friction > 0 else 1
    mass = physics.robot_mass
    inertia = 0.4 * mass * r * r  # solid sphere
    static_col = ' contype="0" conaffinity="0"' if contact_slots else ""
    lines = [
        f'<mujoco model="{name}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_f(physics.timestep)}" integrator="Euler" solver="Newton" cone="pyramidal" '
        f'iterations="{physics.solver_iterations}" ls_iterations="{physics.ls_iterations}"/>',
        '  <asset>',
        '    <material name="floor" rgba="0.85 0.85 0.8 1"/>',
        '    <material name="wall" rgba="0.25 0.25 0.3 1"/>',
        '    <material name="object" rgba="0.85 0.45 0.1 1"/>',
        '    <material name="robot" rgba="0.1 0.4 0.85 1"/>',
        '  </asset>',
        '  <default>',
        f'    <geom contype="1" conaffinity="1" condim="{condim}" friction="{_f(physics.friction)} 0 0"/>',
        '  </default>',
        '  <worldbody>',
        f'    <light pos="{_vec((w / 2, h / 2, max(w, h)))}" dir="0 0 -1" directional="true"/>',
        f'    <geom name="floor" type="plane" pos="{_vec((w / 2, h / 2, 0))}" '
        f'size="{_vec((w / 2 + thickness, h / 2 + thickness, 0.1))}" material="floor" group="{FLOOR_GROUP}" '
        'contype="0" conaffinity="0"/>',
    ]
    for i in range(4):
        lines.append(f'    <geom name="border{i}" type="box" pos="{_vec(wpos[i])}" size="{_vec(wsize[i])}" '
                     f'material="wall"{static_col}/>')
    for k in range(n_boxes):
        mat = "object" if box_label[k] == OBJECT else "wall"
        lines.append(f'    <geom name="box{k}" type="box" pos="{_vec(bpos[k])}" size="{_vec(bsize[k])}" '
                     f'material="{mat}"{static_col}/>')
    for k in range(contact_slots):
        lines.append(f'    <geom name="slot{k}" type="box" pos="{_vec((0, 0, PARK_Z))}" size="{_vec((PARK_SIZE,) * 3)}" '
                     f'rgba="0 0 0 0" group="{SLOT_GROUP}"/>')
    x0, y0 = (0.0, 0.0) if start is None else (float(start[0]), float(start[1]))
    quat = (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))
    lines += [
        f'    <body name="robot" pos="{_vec((x0, y0, r))}" quat="{_vec(quat)}">',
        '      <joint name="x" type="slide" axis="1 0 0"/>',
        '      <joint name="y" type="slide" axis="0 1 0"/>',
        '      <joint name="yaw" type="hinge" axis="0 0 1"/>',
        f'      <inertial pos="0 0 0" mass="{_f(mass)}" diaginertia="{_vec((inertia,) * 3)}"/>',
        f'      <geom name="robot" type="sphere" size="{_f(r)}" material="robot"/>',
    ]
    offsets = [RAY_SPACING_DEG * i for i in range(NUM_RAYS)] if ray_offsets is None else list(ray_offsets)
    for i, off in enumerate(offsets):
        a = math.radians(float(off))
        c, s = math.cos(a), math.sin(a)
        lines.append(f'      <site name="ir{i}" pos="{_vec((r * c, r * s, 0))}" zaxis="{_vec((c, s, 0))}" '
                     f'size="{_f(0.05 * r)}"/>')
    lines.append('    </body>')
    for j in range(n_discs):
        lines += [f'    <body name="disc{j}" mocap="true" pos="{_vec((0, 0, PARK_Z))}">',
                  f'      <geom name="disc{j}" type="sphere" size="{_f(disc_radius)}" material="object"/>',
                  '    </body>']
    lines += ['  </worldbody>', '  <sensor>']
    for i in range(len(offsets)):
        lines.append(f'    <rangefinder name="ir{i}" site="ir{i}" cutoff="{_f(max_range)}"/>')
    lines += ['  </sensor>', '</mujoco>', '']
    return "\n".join(lines)


def map_scene_xml(m, params, n_discs: int = 0, physics: MjxPhysics = MjxPhysics(), name: str = "jaxnav",
                  theta: float = 0.0) -> str:
    """``scene_xml`` of one (unbatched) ``jaxnav.types.Map`` under ``EnvParams`` ``params``: its
    valid boxes colliding directly, the robot at the map's start with heading ``theta``."""
    boxes = np.asarray(m.boxes)
    h, w = np.asarray(m.grid).shape[-2:]
    res = float(params.resolution)
    return scene_xml(map_size=(w * res, h * res), robot_radius=float(params.robot_radius),
                     max_range=float(params.max_range), n_boxes=boxes.shape[-1], n_discs=n_discs,
                     disc_radius=float(params.disc_radius), boxes=boxes, box_valid=np.asarray(m.box_valid),
                     box_label=np.asarray(m.box_label), start=tuple(np.asarray(m.start, np.float64)),
                     theta=theta, physics=physics, contact_slots=0, name=name,
                     ray_offsets=ray_offsets_deg(params.num_rays, params.ray_fov_deg))


def scene_file_xml(path: str, theta: float = 0.0) -> str:
    """The MJCF text of a jaxnav scene file (``scenes/*.txt``) with the registry's parameters
    (``jaxnav.make("scene:PATH")``: ``EnvParams()`` plus the file's keys), headed by a comment saying how it was made."""
    from jaxnav.generators.scene_file import load_scene, scene_env_params, scene_map
    from jaxnav.types import EnvParams

    scene = load_scene(path)
    params = scene_env_params(scene, EnvParams())
    xml = map_scene_xml(scene_map(scene), params, name=scene.name, theta=theta)
    return (f"<!-- Generated from {path} by `python scenes/to_mjcf.py {path}"
            f"{f' --theta {theta:g}' if theta else ''}`; do not edit. -->\n" + xml)


__all__ = ["MjxPhysics", "GeomLayout", "ROBOT_BODY", "PARK_Z", "PARK_SIZE", "scene_xml", "map_scene_xml",
           "box_geometry", "border_geometry", "border_thickness", "scene_file_xml"]
