"""Path following in the env (thesis §6.2's controller for a planned path, e.g. PSO's).

``follower_policy(waypoints, params)`` returns an env policy ``(obs [N, 20], env_state [N]) ->
actions [N]`` that steers along each robot's plan with the 8 discrete actions. It is stateless
(pure pursuit on the pose): the robot's nearest point on its path (projection on every
segment, arc length ``s*``) is found from the pose each step, the "carrot" is the path point at
arc length ``s* + lookahead`` (the goal once that passes the end), and the action is the forward
action whose turn points the heading nearest the carrot (``world.goal_seeking_action``). On the
round trip's return leg (``env_state.leg == 1``) the reversed path is followed. Because the
nearest point is searched over the whole path, a path that passes close to itself may let the
robot skip ahead; PSO paths minimise length and rarely do. Safety (``FollowerConfig.safety``):
``"none"`` (default) follows the plan blindly, so a disc the plan did not know about is hit
when it crosses the path; ``"swerve"`` replaces an action whose next ``safety_steps`` steps
(straight on) would pass closer than ``safety_distance`` to a point the rays sense
(``world.step_clearance``) by the clear forward action whose turn is nearest the planned
one (B if none is clear): a reflex, off by default so that the comparison measures the plan.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

import jax
import jax.numpy as jnp

from jaxnav import world
from jaxnav.checks import checker
from jaxnav.sensors import require_thesis_rays
from jaxnav.types import ACTION_B, FORWARD_ACTIONS, NUM_RAYS, EnvParams


@dataclass(frozen=True)
class FollowerConfig:
    """How the robot follows a planned path in the env (see the module docstring)."""

    lookahead: float = 1.5
    """carrot distance along the path beyond the nearest path point (m)"""
    safety: Literal["none", "swerve"] = "none"
    """'none': follow the plan blindly; 'swerve': avoid a heading whose ray reads < safety_distance"""
    safety_distance: float = 0.3
    """(swerve) clearance (m, rim) a step must keep from every sensed point, else it is replaced"""
    safety_steps: float = 2.0
    """(swerve) look-ahead of that check, in step lengths (the swept segment continues straight)"""

    def validate(self) -> "FollowerConfig":
        need = checker(self, "FollowerConfig.")
        need(self.lookahead > 0, "lookahead", "> 0")
        need(self.safety in ("none", "swerve"), "safety", "'none', 'swerve'")
        need(self.safety_distance >= 0, "safety_distance", ">= 0")
        need(self.safety_steps > 0, "safety_steps", "> 0")
        return self


def carrot(path: jax.Array, pos: jax.Array, lookahead) -> jax.Array:
    """Pure-pursuit target on the polyline ``path`` [n, 2]: the point ``lookahead`` metres along the
    path beyond the point of the path nearest ``pos`` (the path's end once that passes it)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    seg_len = jnp.linalg.norm(ab, axis=-1)
    t = jnp.clip(jnp.sum((pos - a) * ab, axis=-1) / jnp.maximum(seg_len**2, 1e-12), 0.0, 1.0)
    d = jnp.linalg.norm(a + t[:, None] * ab - pos, axis=-1)
    j = jnp.argmin(d)
    cum = jnp.concatenate([jnp.zeros((1,)), jnp.cumsum(seg_len)])  # arc length at each point [n]
    s = jnp.minimum(cum[j] + t[j] * seg_len[j] + lookahead, cum[-1])
    i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, a.shape[0] - 1)
    u = jnp.clip((s - cum[i]) / jnp.maximum(seg_len[i], 1e-12), 0.0, 1.0)
    return a[i] + u * ab[i]


def follow_action(path: jax.Array, obs: jax.Array, env_state, params: EnvParams, cfg: FollowerConfig) -> jax.Array:
    """One robot's action: steer at the carrot of its path (reversed on the return leg)."""
    path = jnp.where(env_state.leg == 1, path[::-1], path)
    target = carrot(path, env_state.pos, cfg.lookahead)
    a = world.goal_seeking_action(env_state.pos, env_state.theta, target)
    if cfg.safety == "swerve":
        # The step of each action vs the points the rays sense (world.step_clearance); keep the
        # planned turn if its step is clear, else the clear forward action with the nearest turn, else B.
        room = world.step_clearance(obs[:NUM_RAYS] * params.max_range, params, cfg.safety_steps)  # [8]
        ok = room >= cfg.safety_distance
        planned = world.TURNS[a]
        fwd = FORWARD_ACTIONS
        err = jnp.where(ok[:fwd], jnp.abs(world.wrap_angle(world.TURNS[:fwd] - planned)), jnp.inf)
        alt = jnp.where(jnp.any(ok[:fwd]), jnp.argmin(err), ACTION_B)
        a = jnp.where(ok[a], a, alt)
    return a.astype(jnp.int32)


def follower_policy(waypoints: jax.Array, params: EnvParams, cfg: FollowerConfig = FollowerConfig()) -> Callable:
    """Env policy ``(obs [N, 20], env_state [N]) -> actions [N]`` following ``waypoints`` [N, K+2, 2]
    (one plan per robot, e.g. from ``plan_batch`` on ``env_state.map``)."""
    cfg = cfg.validate()
    if cfg.safety == "swerve":
        require_thesis_rays(params, "follower_policy(safety='swerve')")

    def policy(obs, env_state):
        return jax.vmap(lambda p, o, s: follow_action(p, o, s, params, cfg))(waypoints, obs, env_state)

    return policy
