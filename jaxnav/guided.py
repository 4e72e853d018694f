"""The ``guided`` observation layout (issue 16, item 4): the learners see the belief's route.

``GuidedEnv(env)`` is a ``belief.BeliefEnv`` with a route belief (``PlanConfig``) whose
observation, progress reward and safe-state rule refer to the guidance waypoint (the farthest
point of the belief path within ``lookahead`` in line of sight on the belief, with hysteresis;
``jaxnav/belief.py``) instead of the straight line to the goal:

- **Observation** (``GUIDED_OBS_SIZE`` = 21 values): eq. 5.13's 20 values, with V_t the sector
  (0..8, / 8) of the sensor heading nearest the *waypoint* bearing and I_t whether the waypoint
  is within range and in line of sight (an exact ray cast on the true map, as I_t for the goal),
  then the remaining route length on the belief, ``|w - p| + V(w)`` (V the coarse distance
  field at the waypoint's cell; 0 at the goal), divided by ``ROUTE_SCALE`` and clipped to 1.
  The first 20 values keep eq. 5.13's layout, so the tabular and linear learners' features read
  them unchanged; NNQL takes all 21. With ``bearing=True`` (``LearnerConfig.bearing``; the
  generalist's default) two more: (1 + sin, 1 + cos) / 2 of the waypoint's bearing relative to the
  heading (23 values): V_t gives it only to a 40 deg sector, and the network zig-zagged inside it.
- **Progress reward** (``EnvParams.progress_weight`` per step length): potential-based on the
  route belief *before* this step's update, ``Phi_t(s_t) - Phi_t(s_{t+1})`` with
  ``Phi_t(s) = |s - w_t| + C_t`` (the route through the current waypoint ``w_t``; ``C_t``, its
  cost-to-go, is the same on both sides and cancels), clipped to +-1 step length: discovering a
  wall moves the waypoint and the route but never costs reward. The straight-line progress of
  the plain env is switched off. The sparse / Table 5.1 rewards stay.
- **Safe-state rule** (thesis §5.3.6): in SS (nothing within range) the goal-seeking action
  aims at the waypoint.
- **Shield** (``shield=SteerConfig()``, on by default; ``None`` for the ablation): an action
  whose swept step is unsafe by what the robot sensed (``sensed_safe``: this step's rays and the
  belief's occupied cells, never the true map) is replaced by the safe action nearest the
  waypoint (``steer``, the belief planner's rule). Nine rays 40 deg apart cannot see a wall's end
  face between them; the belief remembers it. An action that undoes the last step (back to where
  the robot was one step ago, ``PlanState.last_pos``) is refused too while another is safe: a
  greedy policy otherwise can swing between two poses until the episode times out. Learners store the executed action, so Q-learning
  learns from the shielded transitions.
- ``aim="goal"`` (the ablation, ``LearnerConfig.guide_to``): V_t and I_t of the raw goal instead of
  the waypoint (the rest unchanged): a policy that uses the waypoint loses its way.

The terminal observation of an episode (``info["final_observation"]``, what NNQL bootstraps a
timeout from) is guided with the waypoint of the step before, at the pose before the reset.
Evaluation, checkpoints and ``eval.py --env`` use this env whenever a learner config says
``obs="guided"`` (``jaxnav.run.build.make_env``).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav import belief as bl
from jaxnav import geometry, sensors, world
from jaxnav.checks import checker
from jaxnav.env import OBS_SIZE, NavEnv, target_sector
from jaxnav.spaces import Box
from jaxnav.types import NUM_RAYS, EnvParams, EnvState

@dataclass(frozen=True)
class SteerConfig:
    """Steering at the waypoint by what the robot sensed: the belief planner's rule and the guided
    env's shield (see ``sensed_safe`` and ``steer``)."""

    safety_distance: float = 0.25
    """clearance (m, rim) a step keeps from every point this step's rays hit"""
    safety_steps: float = 1.5
    """look-ahead of that check, in step lengths"""
    belief_margin: float = 0.1
    """clearance (m, rim) the swept step keeps from the belief's occupied cells"""
    turn_tiebreak: float = 0.05
    """metres of score per radian of turn (prefers straight moves on ties)"""
    object_lead: float = 2.0
    """steps of a moving disc's motion (``EnvParams.disc_speed`` m each) by which its readings count
    nearer in the safety test (0: as read; no effect where discs stand still)"""
    no_return: bool = True
    """refuse an action whose predicted pose is within half a step of where the robot was one step
    ago (the undo of the last step: a forward step after a backward one, or the reverse), unless no
    other action is safe. Without it a greedy policy can swing between two poses for the rest of an
    episode (all 17 timeouts of the generalist on 100 rooms-250 maps were such limit cycles, 16 of
    period 2)"""

    def validate(self) -> "SteerConfig":
        need = checker(self, "SteerConfig.")
        need(self.safety_distance >= 0, "safety_distance", ">= 0")
        need(self.safety_steps > 0, "safety_steps", "> 0")
        need(self.belief_margin >= 0, "belief_margin", ">= 0")
        need(self.turn_tiebreak >= 0, "turn_tiebreak", ">= 0")
        need(self.object_lead >= 0, "object_lead", ">= 0 (steps)")
        return self


_NEAR = jnp.array([(a, b) for a in range(-2, 3) for b in range(-2, 3)], jnp.int32)  # [25, 2]
_NEAR7 = jnp.array([(a, b) for a in range(-3, 4) for b in range(-3, 4)], jnp.int32)  # [49, 2]


def belief_blocked(benv: bl.BeliefEnv, state, a: jax.Array, b: jax.Array, radius: float) -> jax.Array:
    """Whether the disc of ``radius`` swept along a -> b (a step of at most one cell) touches a cell the
    belief holds occupied, or a never-observed cell beside one (a wall's unseen end: nine rays 40 deg
    apart pass beside a wall's end face, and walls go on): the exact swept-disc test
    (``geometry.swept_disc_boxes``) against the 5 x 5 cells around the step's midpoint."""
    lay = benv.layout(state.env.map.shape)
    res = benv.geo.resolution
    mid = 0.5 * (a + b)
    c7 = jnp.floor(mid[::-1] / res).astype(jnp.int32)[None, :] + _NEAR7  # [49, 2] (row, col)
    l7 = bl.logodds_at(state.belief, c7, state.env.time, lay, benv.cfg, benv.ev).reshape(7, 7)
    o7 = l7 > 0
    nb = o7[:-2, :-2] | o7[:-2, 1:-1] | o7[:-2, 2:] | o7[1:-1, :-2] | o7[1:-1, 2:] | o7[2:, :-2] | o7[2:, 1:-1] | o7[2:, 2:]
    occ = (o7[1:-1, 1:-1] | ((l7[1:-1, 1:-1] == benv.ev.prior) & nb)).reshape(-1)
    c = c7.reshape(7, 7, 2)[1:-1, 1:-1].reshape(-1, 2)
    lo = c[:, ::-1].astype(jnp.float32) * res
    boxes = jnp.concatenate([lo, lo + res], axis=1).T  # [4, 25]
    hit, _ = geometry.swept_disc_boxes(a, b, boxes, occ, radius)
    return jnp.any(hit)


def sensed_safe(benv: bl.BeliefEnv, obs: jax.Array, state, params: EnvParams, cfg: SteerConfig):
    """Which of the 8 actions are safe by what the robot sensed: ``(safe [8], room [8], next poses [8, 2])``.

    Safe: the swept step keeps ``safety_distance`` (m, rim) from every point this step's rays hit
    (``world.step_clearance`` over ``safety_steps`` step lengths) and ``belief_margin`` from every
    cell the belief holds occupied (the memory of earlier rays: what lies between this step's
    rays, e.g. a wall's end face). A reading labelled an object (not a wall, U_t) counts
    ``object_lead`` x ``EnvParams.disc_speed`` nearer: a moving disc may close in while the robot
    steps (the bound on the discs' speed is a design parameter the robot knows, as its own step
    length). The map's true clearance and grid are never read."""
    pos, theta = state.env.pos, state.env.theta
    heading = world.wrap_angle(theta + world.TURNS)
    nxt = pos[None, :] + (world.STEP_SIGN * params.step_length)[:, None] * geometry.unit(heading)  # [8, 2]
    d = obs[:NUM_RAYS] * params.max_range
    if cfg.object_lead > 0:  # a moving disc may come this much closer: its readings count nearer
        wall = obs[NUM_RAYS + 2:2 * NUM_RAYS + 2] > 0.5  # U_t: the hit is a wall (eq. 5.13)
        lead = jnp.where(wall | (d >= params.max_range * (1.0 - 1e-4)), 0.0, params.disc_speed * cfg.object_lead)
        d = jnp.maximum(d - lead, 0.0)
    room = world.step_clearance(d, params, cfg.safety_steps)  # [8]
    mem = jax.vmap(lambda q: belief_blocked(benv, state, pos, q, params.robot_radius + cfg.belief_margin))(nxt)
    return (room >= cfg.safety_distance) & ~mem, room, nxt


def steer_and_safe(benv: bl.BeliefEnv, obs: jax.Array, state, params: EnvParams, cfg: SteerConfig):
    """``(steer's action, allowed [8])`` of one robot: ``sensed_safe``'s safe actions less, with
    ``cfg.no_return``, those that undo the last step (when another safe action is left)."""
    safe, room, nxt = sensed_safe(benv, obs, state, params, cfg)
    if cfg.no_return:
        back = jnp.linalg.norm(nxt - state.plan.last_pos[None, :], axis=-1) < 0.5 * params.step_length
        fresh = safe & ~back
        safe = jnp.where(jnp.any(fresh), fresh, safe)
    score = jnp.linalg.norm(nxt - state.plan.waypoint[None, :], axis=-1) + cfg.turn_tiebreak * jnp.abs(world.TURNS)
    a = jnp.argmin(jnp.where(safe, score, jnp.inf))
    return jnp.where(jnp.any(safe), a, jnp.argmax(room)).astype(jnp.int32), safe


def steer(benv: bl.BeliefEnv, obs: jax.Array, state, params: EnvParams, cfg: SteerConfig) -> jax.Array:
    """The belief planner's action (one robot): among the actions ``sensed_safe`` allows (less the
    undo of the last step, ``SteerConfig.no_return``), the one whose predicted pose (the noise-free
    motion of eq. 5.12) is nearest the waypoint, plus ``turn_tiebreak`` x |turn| (rad); if none is
    safe, the one with the most room by the rays."""
    return steer_and_safe(benv, obs, state, params, cfg)[0]


GUIDED_OBS_SIZE = OBS_SIZE + 1  # 21
ROUTE_SCALE = 200.0
"""metres of remaining belief route that read as 1.0 (longer routes are clipped)"""


def route_remaining(plan: bl.PlanState, pos: jax.Array, target: jax.Array, lay: bl.Layout, res: float) -> jax.Array:
    """Remaining route (m) on the belief through the waypoint: ``|w - pos| + V(cell(w))`` (0 past the goal)."""
    wp = plan.waypoint
    c = bl.coarse_cell(wp, lay, res)
    v = bl.field_metres(plan.field[c[0], c[1]], lay, res)
    return jnp.linalg.norm(wp - pos) + jnp.where(jnp.all(wp == target), 0.0, v)


class GuidedEnv(bl.BeliefEnv):
    """A ``BeliefEnv`` whose observation, progress reward and safe rule follow the waypoint (see the
    module docstring). ``GuidedEnv(env, cfg=BeliefConfig(), plan=PlanConfig(), params=None)``."""

    def __init__(self, env: NavEnv, cfg: bl.BeliefConfig = bl.BeliefConfig(), plan: bl.PlanConfig = bl.PlanConfig(),
                 params: EnvParams | None = None, shield: SteerConfig | None = SteerConfig(), aim: str = "waypoint",
                 bearing: bool = False):
        if aim not in ("waypoint", "goal"):
            raise ValueError(f"GuidedEnv aim={aim!r}: allowed values are 'waypoint', 'goal'")
        self.shield = shield.validate() if shield is not None else None
        self.aim = aim
        self.bearing = bool(bearing)
        if plan is None:
            raise ValueError("GuidedEnv needs a route belief: plan=PlanConfig() (allowed values: a PlanConfig)")
        super().__init__(env, cfg, plan, params)
        sensors.require_thesis_rays(self.default_params, "the guided observation")
        self.name = getattr(env, "name", "custom") + "+guided"

    def observation_space(self, params: EnvParams | None = None) -> Box:
        return Box(0.0, 1.0, (GUIDED_OBS_SIZE + 2 * self.bearing,))

    # -- the observation ----------------------------------------------------------------------
    def guide(self, obs: jax.Array, pos, theta, es: EnvState, plan: bl.PlanState, target, params: EnvParams):
        """The 21-value guided observation of pose (``pos``, ``theta``) on ``es``'s map, from the
        plain observation ``obs`` (its readings and wall flags) and the route belief ``plan``."""
        wp = plan.waypoint if self.aim == "waypoint" else target  # "goal": the ablation's raw goal
        delta = wp - pos
        d = jnp.linalg.norm(delta)
        direction = (delta / jnp.maximum(d, 1e-9))[None, :]
        t, _ = sensors.cast(pos, direction, es.map, es.discs, params, getattr(self.env, "dda_cells", 0))
        visible = (d - params.robot_radius <= params.max_range) & (t[0] >= d)
        v = target_sector(pos, theta, wp)
        lay = self.layout(es.map.shape)
        route = route_remaining(plan, pos, target, lay, self.geo.resolution)
        parts = [
            obs[:NUM_RAYS],
            (v.astype(jnp.float32) / (NUM_RAYS - 1))[None],
            visible.astype(jnp.float32)[None],
            obs[NUM_RAYS + 2:OBS_SIZE],
            jnp.minimum(route / ROUTE_SCALE, 1.0)[None],
        ]
        if self.bearing:  # the relative bearing, mapped from [-1, 1] into the Box's [0, 1]
            rel = jnp.arctan2(delta[1], delta[0]) - theta
            parts.append(0.5 * (1.0 + jnp.stack([jnp.sin(rel), jnp.cos(rel)])))
        return jnp.concatenate(parts)

    def _guided_start(self, obs, es: EnvState, params: EnvParams):
        obs, state = self._start(obs, es)
        return self.guide(obs, es.pos, es.theta, es, state.plan, es.target, params), state

    # -- resets ---------------------------------------------------------------------------------
    def reset(self, key: jax.Array, params: EnvParams | None = None):
        params = self.default_params if params is None else params
        obs, es = self.env.reset(key, params)
        return self._guided_start(obs, es, params)

    def reset_episode(self, key, m, discs, theta, params: EnvParams):
        obs, es = self.env.reset_episode(key, m, discs, theta, params)
        return self._guided_start(obs, es, params)

    def reset_batch(self, key: jax.Array, n: int, params: EnvParams | None = None):
        params = self.default_params if params is None else params
        obs, es = self.env.reset_batch(key, n, params)
        return jax.vmap(self._guided_start, in_axes=(0, 0, None))(obs, es, params)

    # -- the step ---------------------------------------------------------------------------------
    def step(self, key: jax.Array, state: bl.BeliefState, action: jax.Array, params: EnvParams | None = None):
        params = self.default_params if params is None else params
        plain = params.replace(progress_weight=0.0)  # the straight-line progress is replaced below
        obs, es, reward, terminated, truncated, info = self.env.step(key, state.env, action, plain)
        wp0 = state.plan.waypoint
        before = jnp.linalg.norm(wp0 - state.env.pos)
        after = jnp.linalg.norm(wp0 - info["final_pos"])
        step = params.step_length
        reward = reward + params.progress_weight * jnp.clip(before - after, -step, step) / step
        final = self.guide(info["final_observation"], info["final_pos"], info["final_theta"], es, state.plan,
                           state.env.target, params)
        new = self._after_step(state, es, obs, terminated | truncated)
        info = dict(info, final_observation=final)
        obs = self.guide(obs, es.pos, es.theta, es, new.plan, es.target, params)
        return obs, new, reward, terminated, truncated, info

    # -- the safe-state rule, aimed at the waypoint -------------------------------------------------
    def safe_action(self, state: bl.BeliefState) -> jax.Array:
        return world.goal_seeking_action(state.env.pos, state.env.theta, state.plan.waypoint, self.default_params.drive)

    def apply_safe_rule(self, state: bl.BeliefState, action, params=None, obs=None):
        """The executed action: the waypoint-seeking rule in SS, else ``action``; then the shield
        (when on and ``obs``, the observation the action was chosen on, is given): an action
        ``sensed_safe`` refuses, or that undoes the last step (``SteerConfig.no_return``), becomes
        ``steer``'s (the belief planner's) choice; so does every action of a recovery (``PlanState.recover``
        > 0: the robot stalled, ``PlanConfig.stall_steps``)."""
        params = self.default_params if params is None else params
        a = jnp.where(self.env.is_safe(state.env, params), self.safe_action(state), action)
        if self.shield is None or obs is None:
            return a
        best, safe = steer_and_safe(self, obs, state, params, self.shield)
        return jnp.where(safe[a] & (state.plan.recover <= 0), a, best).astype(jnp.int32)
