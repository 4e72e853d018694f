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
  them unchanged; NNQL takes all 21.
- **Progress reward** (``EnvParams.progress_weight`` per step length): potential-based on the
  route belief *before* this step's update, ``Phi_t(s_t) - Phi_t(s_{t+1})`` with
  ``Phi_t(s) = |s - w_t| + C_t`` (the route through the current waypoint ``w_t``; ``C_t``, its
  cost-to-go, is the same on both sides and cancels), clipped to +-1 step length: discovering a
  wall moves the waypoint and the route but never costs reward. The straight-line progress of
  the plain env is switched off. The sparse / Table 5.1 rewards stay.
- **Safe-state rule** (thesis §5.3.6): in SS (nothing within range) the goal-seeking action
  aims at the waypoint.

The terminal observation of an episode (``info["final_observation"]``, what NNQL bootstraps a
timeout from) is guided with the waypoint of the step before, at the pose before the reset.
Evaluation, checkpoints and ``eval.py --env`` use this env whenever a learner config says
``obs="guided"`` (``jaxnav.run.build.make_env``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav import belief as bl
from jaxnav import sensors, world
from jaxnav.env import OBS_SIZE, NavEnv, target_sector
from jaxnav.spaces import Box
from jaxnav.types import NUM_RAYS, EnvParams, EnvState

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
                 params: EnvParams | None = None):
        if plan is None:
            raise ValueError("GuidedEnv needs a route belief: plan=PlanConfig() (allowed values: a PlanConfig)")
        super().__init__(env, cfg, plan, params)
        sensors.require_thesis_rays(self.default_params, "the guided observation")
        self.name = getattr(env, "name", "custom") + "+guided"

    def observation_space(self, params: EnvParams | None = None) -> Box:
        return Box(0.0, 1.0, (GUIDED_OBS_SIZE,))

    # -- the observation ----------------------------------------------------------------------
    def guide(self, obs: jax.Array, pos, theta, es: EnvState, plan: bl.PlanState, target, params: EnvParams):
        """The 21-value guided observation of pose (``pos``, ``theta``) on ``es``'s map, from the
        plain observation ``obs`` (its readings and wall flags) and the route belief ``plan``."""
        wp = plan.waypoint
        delta = wp - pos
        d = jnp.linalg.norm(delta)
        direction = (delta / jnp.maximum(d, 1e-9))[None, :]
        t, _ = sensors.cast(pos, direction, es.map, es.discs, params, getattr(self.env, "dda_cells", 0))
        visible = (d - params.robot_radius <= params.max_range) & (t[0] >= d)
        v = target_sector(pos, theta, wp)
        lay = self.layout(es.map.shape)
        route = route_remaining(plan, pos, target, lay, self.geo.resolution)
        return jnp.concatenate([
            obs[:NUM_RAYS],
            (v.astype(jnp.float32) / (NUM_RAYS - 1))[None],
            visible.astype(jnp.float32)[None],
            obs[NUM_RAYS + 2:OBS_SIZE],
            jnp.minimum(route / ROUTE_SCALE, 1.0)[None],
        ])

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
        done = terminated | truncated
        wp0 = state.plan.waypoint
        before = jnp.linalg.norm(wp0 - state.env.pos)
        after = jnp.linalg.norm(wp0 - info["final_pos"])
        step = params.step_length
        reward = reward + params.progress_weight * jnp.clip(before - after, -step, step) / step
        final = self.guide(info["final_observation"], info["final_pos"], info["final_theta"], es, state.plan,
                           state.env.target, params)
        belief = state.belief.replace(episode=state.belief.episode + done.astype(jnp.int32))
        belief, plan = self._observe(belief, state.plan, es, obs)
        info = dict(info, final_observation=final)
        obs = self.guide(obs, es.pos, es.theta, es, plan, es.target, params)
        return obs, bl.BeliefState(env=es, belief=belief, plan=plan), reward, terminated, truncated, info

    # -- the safe-state rule, aimed at the waypoint -------------------------------------------------
    def safe_action(self, state: bl.BeliefState) -> jax.Array:
        return world.goal_seeking_action(state.env.pos, state.env.theta, state.plan.waypoint)

    def apply_safe_rule(self, state: bl.BeliefState, action, params=None):
        return jnp.where(self.env.is_safe(state.env, params), self.safe_action(state), action)
