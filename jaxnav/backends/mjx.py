"""The MuJoCo MJX world behind the jaxnav env interface (SPEC §1 "Second backend (MJX)").

``jaxnav.make(name, backend="mjx")`` returns an ``MjxNavEnv``: the same maps, ``EnvState``,
observation (thesis eq. 5.13, 20 values), actions (eq. 5.12), state property (eq. 5.14),
rewards (Table 5.1), auto-reset, ``info`` keys and safe-state rule (§5.3.6) as the raycast
``NavEnv`` — it *is* a ``NavEnv`` whose two world hooks, ``move`` and ``sense``, run MuJoCo
MJX instead of the analytic 2-D world. Everything else (rewards, properties, auto-reset, the
map generators, evaluation, SPL) is shared code.

**Scene** (``jaxnav.backends.mjcf``): one MJX model per env profile with a fixed structure —
a floor, 4 border walls, K box geoms (K = the profile's padded box count), a sphere robot on
planar slide x / slide y / hinge z joints with 9 rim sites and ``rangefinder`` sensors, and M
mocap disc spheres. Per env and per step, ``model(map, discs, params)`` writes the map's merged
box list into ``geom_pos`` / ``geom_size`` / ``geom_rbound`` (padding boxes parked 1 km below
the floor) and the robot and disc radii into their geoms and sites. Under ``jax.vmap`` these
fields carry the batch axis and the rest of the model stays one shared constant, so thousands
of different maps run under one ``vmap`` without a batched ``mjx.Model`` being stored anywhere.
The boxes themselves are ray-only; the robot collides with ``physics.contact_slots`` (6)
invisible box geoms filled before each action with the boxes nearest to it (exact point–box
distance), so collision and constraint work do not grow with K. That broad phase is exact while
at most that many boxes lie within ``r + step_length`` of the robot (the most found over five
profiles' maps was 4); a robot that reached one more box would overlap it, as the raycast robot
does, and still report FS.

**Motion** (``move``): the action's turn (eq. 5.12, with the optional heading/step noise of
``world.motion``) is applied to the hinge directly — a sphere turning in place changes no
contact geometry — and the step is executed as a planar velocity command: for each of
``physics.substeps`` MuJoCo steps (Euler, ``timestep = step_time / substeps``) ``qvel`` is set to
``(step vector / step_time, 0)`` and ``mjx.step`` runs collision detection and MuJoCo's soft
contact solver. That is an ideal velocity servo (the Robotino's wheel controllers track a
commanded body velocity): in free space the robot ends exactly one step length away, as in the
raycast world, while a wall or a disc in the way stops it within the substep that touches it
(contacts appear once the sphere penetrates, so it stops at most about ``step_length /
substeps`` deep, 0.125 m at the thesis scale). A velocity actuator with finite gain would add a
first-order lag that shortens every step in free space, so the two backends would no longer
share the robot's geometry of motion; ``qvel`` is zeroed between actions (the thesis robot
stops after each step), so the pose ``(pos, theta)`` already in ``EnvState`` is the whole
MuJoCo state (``qpos``) and no ``mjx.Data`` is stored. Discs move as in the raycast world
(``world.move_discs``) and are swept to their new position across the substeps as mocap
bodies (kinematic, infinitely heavy: a disc that runs into the robot pushes it).
Contacts are frictionless by default (``condim`` 1; ``MjxPhysics.friction`` > 0 switches to
``condim`` 3 pyramidal friction; the sphere then also spins against a wall it rubs, which
turns the robot). Wheel slip is the raycast world's heading/step noise on the
command. Gravity is on but the robot has no vertical degree of freedom; the floor does not
collide with it (its friction would only fight the servo).

**Sensing** (``sense``): each reading is a ``mjx.ray`` from a rangefinder site on the rim along
the site's z axis, excluding the robot's own body — the exact call that MJX's ``rangefinder``
sensor makes (``mujoco.mjx._src.sensor.sensor_pos``), which returns only the distance; the
ray also returns the geom id, which gives the wall/object label (border walls and wall boxes
-> WALL; object boxes and discs -> OBJECT). Computing the sensor stage inside every substep
would cast the 9 rays ``substeps`` times per action, so the stepping model has MuJoCo's
sensor stage disabled and the 9 rays are cast once at the final pose (tests/test_mjx.py holds
them equal to the model's rangefinder ``sensordata``). A site pressed inside an obstacle reads
0 (MJX's ray would report the distance to the far face from inside), as in the raycast world.
I_t is an ``mjx.ray`` from the robot's centre toward the goal.

**Collisions** (FS: clearance ≤ ``d_col``) use the exact analytic clearance of the final pose
(``world.clearance``, nearest box/disc/border from the rim), not MJX contacts: ``d_col`` is a
distance threshold (within 5 cm counts as a collision even without touching), MJX contacts
exist only after penetration and their depth depends on the solver's softness, and the same
definition keeps the two backends' FS identical. A robot stopped by a wall has clearance ≤ 0
and reports FS.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from jaxnav import geometry, sensors, world
from jaxnav.backends.mjcf import (FLOOR_GROUP, PARK_Z, ROBOT_BODY, SLOT_GROUP, GeomLayout, MjxPhysics, border_geometry,
                                  border_thickness, box_geometry, scene_xml)
from jaxnav.env import NavEnv
from jaxnav.types import Discs, EnvParams, EnvState, Map

# Rays see geom groups 0 and 1 (boxes, border, discs): the floor (group 2, never hit by a
# horizontal ray) and the invisible contact slots (group 3) are left out at trace time.
_RAY_GROUPS = tuple(int(g not in (FLOOR_GROUP, SLOT_GROUP)) for g in range(mujoco.mjNGROUP))


class MjxNavEnv(NavEnv):
    """A ``NavEnv`` whose motion and sensing run in MuJoCo MJX (see the module docstring).

    Args:
      generator: ``Generator(key) -> Map``; its output shapes fix the MJX model (K boxes).
      params: default ``EnvParams`` of the profile (the XML's robot/disc radii and map size;
        the per-step model follows the params actually passed to ``step``).
      n_discs: dynamic discs (mocap bodies).
      physics: ``MjxPhysics`` (substeps, step time, mass, friction, solver iterations).
      name: the profile name.
    """

    backend = "mjx"

    def __init__(self, generator, params: EnvParams, n_discs: int = 0, physics: MjxPhysics | None = None,
                 name: str = "custom"):
        super().__init__(generator, params, n_discs=n_discs, raycast="boxes", name=name)
        self.physics = (physics or MjxPhysics()).validate()
        shapes = jax.eval_shape(generator, jax.random.key(0))
        self.grid_shape = tuple(shapes.grid.shape[-2:])
        self.n_boxes = int(shapes.boxes.shape[-1])
        self.n_slots = min(self.physics.contact_slots, self.n_boxes + 4)
        self.layout = GeomLayout(self.n_boxes, self.n_discs, self.n_slots)
        self.n_rays = int(params.num_rays)
        self.ray_layout = (self.n_rays, float(params.ray_fov_deg))
        off = np.deg2rad(sensors.ray_offsets_deg(*self.ray_layout))
        self._site_dirs = np.stack([np.cos(off), np.sin(off), np.zeros_like(off)], -1).astype(np.float32)
        h, w = self.grid_shape
        self.xml = scene_xml(map_size=(w * params.resolution, h * params.resolution),
                             robot_radius=params.robot_radius, max_range=params.max_range, n_boxes=self.n_boxes,
                             n_discs=self.n_discs, disc_radius=params.disc_radius, physics=self.physics,
                             contact_slots=self.n_slots, ray_offsets=sensors.ray_offsets_deg(*self.ray_layout),
                             name=f"jaxnav-{name}")
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        assert self.mj_model.ngeom == self.layout.n_geoms and self.mj_model.nsite == self.n_rays
        assert self.mj_model.body_mocapid[ROBOT_BODY] == -1
        # The model the env steps: MuJoCo's sensor stage off (the rays are cast once per action,
        # at the final pose, by ``sense``), everything else as written in the XML.
        stepping = mujoco.MjModel.from_xml_string(self.xml)
        stepping.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_SENSOR
        self.mjx_model = mjx.put_model(stepping)
        self.mjx_model_sensors = mjx.put_model(self.mj_model)  # for checks against ``sensordata``
        self.mjx_data = mjx.make_data(self.mjx_model)
        labels = self.layout.labels()
        self._label_prefix = jnp.asarray(labels[:self.layout.boxes], jnp.int8)  # floor, border
        self._label_suffix = jnp.asarray(labels[self.layout.slots:], jnp.int8)  # slots, robot, discs

    # -- the per-env model and data -----------------------------------------------------------
    def model(self, m: Map, discs: Discs, params: EnvParams, pos: jax.Array | None = None,
              sensors_on: bool = False) -> mjx.Model:
        """The MJX model of map ``m``: its boxes, the border, the robot's and discs' radii, and
        (``pos`` given) the contact slots filled with the boxes nearest to ``pos``."""
        lay = self.layout
        mx = self.mjx_model_sensors if sensors_on else self.mjx_model
        r = jnp.asarray(params.robot_radius, jnp.float32)
        height = 2.0 * r
        size = m.size(params.resolution)
        bpos, bsize = box_geometry(m.boxes, m.box_valid, height, xp=jnp)
        wpos, wsize = border_geometry(size[0], size[1], border_thickness(r, xp=jnp), height, xp=jnp)
        gpos = jnp.concatenate([wpos, bpos]).astype(jnp.float32)  # [4 + K, 3]: border, then boxes
        gsize = jnp.concatenate([wsize, bsize]).astype(jnp.float32)
        geom_pos = mx.geom_pos.at[lay.border:lay.slots].set(gpos)
        geom_size = mx.geom_size.at[lay.border:lay.slots].set(gsize)
        rbound = mx.geom_rbound.at[lay.border:lay.slots].set(jnp.linalg.norm(gsize, axis=-1))
        if self.n_slots and pos is not None:
            valid = jnp.concatenate([jnp.ones((4,), bool), m.box_valid])
            gap = jnp.maximum(jnp.abs(pos[None, :] - gpos[:, :2]) - gsize[:, :2], 0.0)
            dist = jnp.where(valid, jnp.sum(gap * gap, axis=-1), geometry.INF)
            _, idx = jax.lax.top_k(-dist, self.n_slots)
            geom_pos = geom_pos.at[lay.slots:lay.robot].set(gpos[idx])
            geom_size = geom_size.at[lay.slots:lay.robot].set(gsize[idx])
            rbound = rbound.at[lay.slots:lay.robot].set(jnp.linalg.norm(gsize[idx], axis=-1))
        geom_size = geom_size.at[lay.robot, 0].set(r)
        rbound = rbound.at[lay.robot].set(r)
        if self.n_discs:
            geom_size = geom_size.at[lay.discs:, 0].set(discs.radius)
            rbound = rbound.at[lay.discs:].set(discs.radius)
        site_pos = r * jnp.asarray(self._site_dirs)
        body_pos = mx.body_pos.at[ROBOT_BODY, 2].set(r)
        return mx.tree_replace({"geom_pos": geom_pos, "geom_size": geom_size, "geom_rbound": rbound,
                                "site_pos": site_pos, "body_pos": body_pos})

    def _mocap(self, discs: Discs, params: EnvParams) -> jax.Array:
        z = jnp.full(discs.pos.shape[:-1] + (1,), params.robot_radius, jnp.float32)
        p = jnp.concatenate([discs.pos, z], axis=-1)
        return jnp.where(discs.active[:, None], p, jnp.array([0.0, 0.0, PARK_Z], jnp.float32))

    def data(self, pos: jax.Array, theta: jax.Array, discs: Discs, params: EnvParams) -> mjx.Data:
        """MJX data at pose (pos, theta) at rest, discs as mocap bodies."""
        qpos = jnp.stack([pos[0], pos[1], theta]).astype(jnp.float32)
        d = self.mjx_data.replace(qpos=qpos, qvel=jnp.zeros_like(self.mjx_data.qvel))
        if self.n_discs:
            d = d.replace(mocap_pos=self._mocap(discs, params))
        return d

    def labels(self, m: Map) -> jax.Array:
        """Label of every geom id (0 floor/robot, WALL border, the map's box labels, OBJECT discs)."""
        return jnp.concatenate([self._label_prefix, m.box_label.astype(jnp.int8), self._label_suffix])

    # -- the two world hooks of NavEnv --------------------------------------------------------
    def move(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """Turn (kinematic), then the step as a velocity command over ``substeps`` MJX steps."""
        ph = self.physics
        pos_cmd, theta, turn, _ = world.motion(key, state.pos, state.theta, action, params)
        discs = world.move_discs(state.discs, state.map, params) if self.n_discs else state.discs
        mx = self.model(state.map, discs, params, pos=state.pos)
        d = self.data(state.pos, theta, state.discs, params)
        vel = (pos_cmd - state.pos) / ph.step_time
        qvel = jnp.stack([vel[0], vel[1], jnp.float32(0.0)]).astype(jnp.float32)
        if self.n_discs:
            m0, m1 = self._mocap(state.discs, params), self._mocap(discs, params)

        def substep(d, j):
            d = d.replace(qvel=qvel)
            if self.n_discs:
                frac = (j + 1).astype(jnp.float32) / ph.substeps
                d = d.replace(mocap_pos=m0 + frac * (m1 - m0))
            return mjx.step(mx, d), None

        d, _ = jax.lax.scan(substep, d, jnp.arange(ph.substeps))
        pos = d.qpos[:2]
        theta = world.wrap_angle(d.qpos[2])
        moved = jnp.linalg.norm(pos - state.pos)
        return pos, theta, turn, moved, discs

    def _check_layout(self, params: EnvParams) -> None:
        if (params.num_rays, float(params.ray_fov_deg)) != self.ray_layout:
            raise ValueError(f"num_rays={params.num_rays}, ray_fov_deg={params.ray_fov_deg}: this MJX env's "
                             f"rangefinder sites were built for {self.ray_layout}; make the env with that layout")

    def sense(self, key: jax.Array, state: EnvState, target: jax.Array, params: EnvParams):
        """Rangefinder readings (from the rim sites), labels from the hit geoms, and I_t."""
        self._check_layout(params)
        n = self.n_rays
        r = params.robot_radius
        mx = self.model(state.map, state.discs, params)
        d = mjx.kinematics(mx, self.data(state.pos, state.theta, state.discs, params))
        pnts = d.site_xpos  # [n, 3], the rim
        vecs = d.site_xmat[:, :, 2]  # [n, 3], each site's z axis (MJX's rangefinder direction)
        delta = target - state.pos
        goal_dist = jnp.linalg.norm(delta)
        goal_dir = delta / jnp.maximum(goal_dist, 1e-9)
        pnts = jnp.concatenate([pnts, d.xpos[ROBOT_BODY][None]], axis=0)
        vecs = jnp.concatenate([vecs, jnp.concatenate([goal_dir, jnp.zeros((1,))])[None].astype(jnp.float32)])
        dist, gid = jax.vmap(mjx.ray, in_axes=(None, None, 0, 0, None, None, None))(
            mx, d, pnts, vecs, _RAY_GROUPS, True, ROBOT_BODY)
        t = jnp.where(dist < 0.0, geometry.INF, dist)
        lab = jnp.where(gid >= 0, self.labels(state.map)[jnp.maximum(gid, 0)], 0)
        visible = (goal_dist - r <= params.max_range) & (t[n] >= goal_dist)
        rim, lab = t[:n], lab[:n]
        # A site pressed inside an obstacle (after a collision) reads 0, as the raycast world does.
        inside = jax.vmap(lambda p: world.clearance(p, state.map, state.discs, params.replace(robot_radius=0.0)))(
            pnts[:n, :2]) <= 0.0
        rim = jnp.where(inside, 0.0, rim)
        dist, lab = sensors.finish_readings(key, rim, lab, params)
        return dist, lab, visible

    # -- checks -------------------------------------------------------------------------------
    def rangefinders(self, state: EnvState, params: EnvParams | None = None) -> jax.Array:
        """MuJoCo's own ``rangefinder`` sensordata [n] at the state's pose (MJX's position stage:
        ``mjx.kinematics`` then ``mjx.sensor_pos``, on the model with sensors on; -1 = nothing
        within the cutoff R, the XML's ``max_range``). For tests and users; the env computes the
        same rays in ``sense``."""
        params = self.default_params if params is None else params
        mx = self.model(state.map, state.discs, params, sensors_on=True)
        d = mjx.kinematics(mx, self.data(state.pos, state.theta, state.discs, params))
        return mjx.sensor_pos(mx, d).sensordata[:self.n_rays]


__all__ = ["MjxNavEnv", "MjxPhysics"]
