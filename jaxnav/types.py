"""Data types of the jaxnav world: the map, the env parameters and the env state.

Everything is a ``flax.struct`` dataclass so that a batch of maps/robots is one pytree and a
single ``jax.vmap`` covers thousands of different maps (SPEC §1 "API"; Jumanji keeps the map
in the state the same way). Shapes are given in the comments: ``H, W`` grid cells, ``K`` boxes,
``M`` dynamic discs.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

# Cell labels of the occupancy grid (SPEC §1 "Map").
FREE, WALL, OBJECT = 0, 1, 2

# State properties p_t (thesis eq. 5.14), in the order the SPEC ranks them.
SS, CS, DS, WS, FS = 0, 1, 2, 3, 4
PROPERTY_NAMES = ("SS", "CS", "DS", "WS", "FS")

# Actions (thesis eq. 5.12): turn (degrees, + = left/counter-clockwise), then step.
ACTION_NAMES = ("F", "L30", "L45", "L60", "R30", "R45", "R60", "B")
ACTION_TURNS_DEG = (0.0, 30.0, 45.0, 60.0, -30.0, -45.0, -60.0, 0.0)
ACTION_STEP_SIGN = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0)
NUM_ACTIONS = 8
ACTION_B = ACTION_NAMES.index("B")  # 7: the only backward step
FORWARD_ACTIONS = ACTION_B  # actions 0..6 move forward

NUM_RAYS = 9
RAY_SPACING_DEG = 40.0
RAY_OFFSETS_DEG = tuple(i * RAY_SPACING_DEG for i in range(NUM_RAYS))  # ray i: 40°·i counter-clockwise of the heading
BACKENDS = ("raycast", "mjx")  # world backends of ``jaxnav.make``


@struct.dataclass
class Map:
    """One navigation map: an occupancy grid plus the same obstacles as a box list.

    ``boxes`` are axis-aligned rectangles in metres whose union is exactly the set of occupied
    grid cells (every box edge lies on a cell edge), so ray tests against the boxes are exact
    grid traversals (SPEC §5: analytic tests against a compact rectangle list). The area outside
    the grid counts as wall.
    """

    grid: jax.Array  # int8 [H, W]: FREE / WALL / OBJECT, row = y index, column = x index
    boxes: jax.Array  # float32 [4, K]: rows x_min, y_min, x_max, y_max (m); structure-of-arrays
    box_label: jax.Array  # int8 [K]: WALL or OBJECT
    box_valid: jax.Array  # bool [K]: padding boxes are False
    start: jax.Array  # float32 [2]: start position (m)
    goal: jax.Array  # float32 [2]: goal position (m)

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape[-2], self.grid.shape[-1]

    def size(self, resolution) -> jax.Array:
        """Map extent [2] = (W, H) in metres (``resolution`` m per cell)."""
        h, w = self.shape
        return jnp.array([w, h], jnp.float32) * resolution


@struct.dataclass
class Discs:
    """Dynamic obstacles: moving discs (label OBJECT) that bounce off walls (SPEC §1)."""

    pos: jax.Array  # float32 [M, 2]
    vel: jax.Array  # float32 [M, 2] (m per step)
    radius: jax.Array  # float32 [M]
    active: jax.Array  # bool [M]


@struct.dataclass
class EnvParams:
    """Parameters of the world; every threshold of thesis eq. 5.14 / Table 5.1 is a field.

    Flags and noise levels are static (``pytree_node=False``): they choose code paths at trace
    time, so the noiseless fast path computes no noise. Distances are in metres and measured from the robot's rim (clearance), except ``d_win``
    which is the distance from the robot's centre to the goal.
    """

    resolution: float = 1.0  # metres per grid cell
    robot_radius: float = 0.5  # r
    step_length: float = 1.0  # one forward/backward step (m)
    max_range: float = 6.0  # R: sensor range, also d_bou (SS/CS border)
    min_range: float = 0.0  # readings below this fold to it (robotino IR: 0.04 m)
    d_col: float = 0.05  # FS: clearance <= d_col
    d_cozy: float = 2.0  # DS: clearance < d_cozy
    d_warn: float = 1.0  # warning distance of Table 5.1 (m; compared in step lengths)
    d_win: float = 2.0  # WS: centre-to-goal distance <= d_win
    max_steps: int = 1000  # truncation
    round_trip: bool = struct.field(pytree_node=False, default=False)  # thesis §5.4: goal, then back to the start
    reward: str = struct.field(pytree_node=False, default="thesis")  # "thesis" (Table 5.1) or "sparse" (+1 WS, -1 FS)
    progress_weight: float = 0.0  # extra reward per step length of progress toward the goal (0 = none)
    safe_rule: bool = struct.field(pytree_node=False, default=True)  # thesis §5.3.6: the goal-seeking rule acts in SS
    # Sensor model.
    sensor_noise: float = struct.field(pytree_node=False, default=0.0)  # std of additive range noise, as a fraction of R
    sensor_dropout: float = struct.field(pytree_node=False, default=0.0)  # probability that a ray returns nothing (reads R)
    ir_robotino: bool = struct.field(pytree_node=False, default=False)  # non-linear IR response (voltage ~ 1/d) with noise in volts
    # Ray layout (static: it sets the observation's shape). The default is the thesis's 9 rays 40° apart;
    # the observation has 2·num_rays + 2 values (20 for 9 rays: the learners assume 9).
    num_rays: int = struct.field(pytree_node=False, default=NUM_RAYS)  # rays of the range sensor
    ray_fov_deg: float = struct.field(pytree_node=False, default=360.0)  # 360: evenly around, ray 0 ahead, 360/num_rays apart counter-clockwise; < 360: num_rays evenly from -fov/2 to +fov/2, both ends included
    # Motion model (wheel slip, thesis §4.5.1). drive="diff": eq. 5.12, turn by the action's angle,
    # then step along the new heading; "omni": Robotino's holonomic drive (thesis §3: three omni
    # wheels, (vx, vy, omega) commands): the same 8 actions as body-frame moves, one step along the
    # action's direction relative to the heading while the heading stays (omega = 0). The moved
    # point is the same as "diff"'s, so every safety test of a step holds for both; the heading
    # (and with it where the rays point) differs.
    drive: str = struct.field(pytree_node=False, default="diff")
    heading_noise: float = struct.field(pytree_node=False, default=0.0)  # std of the executed turn error (rad)
    step_noise: float = struct.field(pytree_node=False, default=0.0)  # std of the executed step, as a fraction of step_length
    # Collisions: True = the disc swept along each step is tested against the boxes (exact; a 1 m
    # step cannot pass a corner closer than d_col), False = the step's end point only (the
    # thesis's discrete check, kept for comparisons; world.swept_collision).
    swept_collision: bool = struct.field(pytree_node=False, default=True)
    # Dynamic obstacles.
    disc_speed: float = 0.0  # |v| of each disc (m per step); 0 = static discs
    disc_radius: float = 1.0


@struct.dataclass
class EnvState:
    """Env state of one robot on one map. The map is part of the state (Jumanji style)."""

    map: Map
    discs: Discs
    pos: jax.Array  # float32 [2]
    theta: jax.Array  # float32 []: heading (rad)
    leg: jax.Array  # int32 []: 0 outbound, 1 return leg (round trip)
    time: jax.Array  # int32 []: steps in this episode
    prop: jax.Array  # int32 []: state property p_t (SS..FS)
    clearance: jax.Array  # float32 []: d_ro at time t (m, from the rim)
    path_length: jax.Array  # float32 []: metres travelled this episode
    turning: jax.Array  # float32 []: |radians| turned this episode
    disc_init: Discs  # discs at the episode start (restored on auto-reset)
    start_theta: jax.Array  # float32 []: heading at the episode start (drawn with the map)
    start_prop: jax.Array  # int32 []: p_t at the episode start
    start_clearance: jax.Array  # float32 []: d_ro at the episode start
    reset_obs: jax.Array  # float32 [2·num_rays + 2] (20 for 9 rays): observation at the episode start (auto-reset cache)

    @property
    def target(self) -> jax.Array:
        """Goal of the current leg: the map goal, or the start on the return leg."""
        return jnp.where(self.leg[..., None] == 0, self.map.goal, self.map.start)


BOX_MULTIPLE = 8  # box lists are padded to a multiple of the CPU's SIMD width (8 float32 lanes)


def pad_boxes(m: Map, multiple: int = BOX_MULTIPLE) -> Map:
    """``m`` with its box list padded by invalid boxes to a multiple of ``multiple`` (vectorizes
    the ray tests: K = 30 runs ~25% slower than K = 32 on the CPU)."""
    k = m.boxes.shape[-1]
    pad = (-k) % multiple
    if pad == 0:
        return m
    lead = m.boxes.shape[:-2]
    return m.replace(
        boxes=jnp.concatenate([m.boxes, jnp.zeros(lead + (4, pad), m.boxes.dtype)], axis=-1),
        box_label=jnp.concatenate([m.box_label, jnp.zeros(lead + (pad,), m.box_label.dtype)], axis=-1),
        box_valid=jnp.concatenate([m.box_valid, jnp.zeros(lead + (pad,), bool)], axis=-1))


class EnvStateView:
    """The fields of a wrapped ``EnvState`` (``self.env``) read through, so that ``evaluation.rollout``
    and the policies read a wrapper's state (``belief.BeliefState``, ``localization.PoseBeliefState``)
    as an ``EnvState``."""

    pos = property(lambda s: s.env.pos)
    theta = property(lambda s: s.env.theta)
    map = property(lambda s: s.env.map)
    leg = property(lambda s: s.env.leg)
    time = property(lambda s: s.env.time)
    prop = property(lambda s: s.env.prop)
    clearance = property(lambda s: s.env.clearance)
    discs = property(lambda s: s.env.discs)
    target = property(lambda s: s.env.target)
    start_theta = property(lambda s: s.env.start_theta)

def tree_select(pred: Any, on_true: Any, on_false: Any) -> Any:
    """``lax.select`` over two pytrees of equal structure (gymnax auto-reset idiom)."""
    return jax.tree.map(lambda a, b: jax.lax.select(jnp.broadcast_to(pred, a.shape), a, b), on_true, on_false)
