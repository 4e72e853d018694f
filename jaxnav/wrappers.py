"""jaxnav as a gymnax ``Environment`` (issue 14, "the gymnax face").

``GymnaxEnv(env)`` lets gymnax-ecosystem trainers (rejax, PureJaxRL, Stoix) train on a jaxnav
env without an adapter::

    env, params = jaxnav.make("small")
    genv = GymnaxEnv(env, params, map_pool=16)
    obs, state = genv.reset(key, genv.default_params)
    obs, state, reward, done, info = genv.step(key, state, action, genv.default_params)

What it changes against ``NavEnv`` and why:

- Spaces are gymnax's ``Discrete``/``Box`` when gymnax is installed (rejax tells discrete from
  continuous actions by ``isinstance``), jaxnav's own otherwise.
- ``GymnaxParams`` wraps ``EnvParams`` and has ``max_steps_in_episode`` (= ``max_steps``).
- ``step`` returns gymnax's 5-tuple with ``done = terminated | truncated``; ``info`` keeps the
  env's entries and adds ``terminated``, ``truncated`` and ``discount`` (0.0 on termination,
  1.0 on a timeout or a continuing step), so a trainer can bootstrap through timeouts.
- ``step``/``reset`` are its own: gymnax's base ``step`` calls ``reset_env`` every step, which
  here would draw a map every step (a map draw costs far more than a step). Auto-reset is
  ``NavEnv.step``'s: the same map, the same start.
- ``map_pool=P``: ``reset`` draws P maps (with their episode starts) once and keeps them in the
  state; each episode end moves to the next map of the pool (cyclically), so a trainer that calls
  ``reset`` once sees ``num_envs × P`` maps instead of ``num_envs``. The cost is P maps of memory
  per env and one select of the map per step (no map is drawn after ``reset``).
- ``safe_rule=True``: the executed action is ``env.apply_safe_rule`` of the policy's (thesis
  §5.3.6, the goal-seeking rule in SS); ``info["action"]`` is the executed action.

With ``map_pool=None`` and ``safe_rule=False`` the observations, rewards and states are
``NavEnv.step``'s for the same keys, bit for bit.
"""
from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.env import NavEnv, obs_size
from jaxnav.types import EnvParams, EnvState, tree_select

try:  # gymnax's classes when it is installed (rejax checks isinstance(space, gymnax Discrete))
    from gymnax.environments.environment import Environment as _Base
    from gymnax.environments.spaces import Box, Discrete
    HAVE_GYMNAX = True
except ImportError:  # pragma: no cover - exercised only without gymnax
    from jaxnav.spaces import Box, Discrete
    _Base = object
    HAVE_GYMNAX = False


@struct.dataclass
class GymnaxParams:
    """gymnax-style params: the env's ``EnvParams`` plus gymnax's ``max_steps_in_episode``."""

    env: EnvParams

    @property
    def max_steps_in_episode(self) -> int:
        return self.env.max_steps


@struct.dataclass
class GymnaxState:
    """The env state, plus the map pool (``None`` without one) and the pool entry in use."""

    env_state: EnvState
    pool: Any = None  # EnvState with a leading [P] axis: P episode starts on P maps
    pool_index: jax.Array = struct.field(default_factory=lambda: jnp.int32(0))

    @property
    def time(self) -> jax.Array:  # gymnax's EnvState has ``time``
        return self.env_state.time


class GymnaxEnv(_Base):
    """A ``NavEnv`` as a gymnax ``Environment`` (see the module docstring).

    Args:
      env: the jaxnav env (``jaxnav.make(...)[0]``).
      params: its ``EnvParams`` (``env.default_params`` if omitted).
      map_pool: ``None`` (or 1) = every episode on the map drawn at ``reset``; ``P`` >= 2 =
        P maps drawn at ``reset``, the next one at each episode end.
      safe_rule: apply the env's safe-state rule to the policy's action.
    """

    def __init__(self, env: NavEnv, params: EnvParams | None = None, map_pool: int | None = None,
                 safe_rule: bool = False):
        if map_pool is not None and int(map_pool) < 1:
            raise ValueError(f"map_pool={map_pool!r}: allowed values are None or an int >= 1")
        self.env = env
        self._params = GymnaxParams(env=env.default_params if params is None else params)
        self.map_pool = None if map_pool is None or int(map_pool) == 1 else int(map_pool)
        self.safe_rule = bool(safe_rule)

    # -- gymnax properties ------------------------------------------------------------------
    @property
    def default_params(self) -> GymnaxParams:
        return self._params

    @property
    def name(self) -> str:
        return f"jaxnav-{self.env.name}"

    @property
    def num_actions(self) -> int:
        return self.env.num_actions

    def action_space(self, params: GymnaxParams | None = None) -> Discrete:
        return Discrete(self.env.num_actions)

    def observation_space(self, params: GymnaxParams | None = None) -> Box:
        p = self.default_params if params is None else params
        return Box(0.0, 1.0, (obs_size(p.env),), jnp.float32)

    # -- reset / step -----------------------------------------------------------------------
    @partial(jax.jit, static_argnames=("self",))
    def reset(self, key: jax.Array, params: GymnaxParams | None = None) -> tuple[jax.Array, GymnaxState]:
        """``NavEnv.reset``; with a pool, P resets (maps) of which the first is played."""
        p = (self.default_params if params is None else params).env
        if self.map_pool is None:
            obs, s = self.env.reset(key, p)
            return obs, GymnaxState(env_state=s)
        obs, pool = jax.vmap(self.env.reset, in_axes=(0, None))(jax.random.split(key, self.map_pool), p)
        first = jax.tree.map(lambda x: x[0], pool)
        return obs[0], GymnaxState(env_state=first, pool=pool, pool_index=jnp.int32(0))

    def reset_env(self, key: jax.Array, params: GymnaxParams) -> tuple[jax.Array, GymnaxState]:
        return self.reset(key, params)

    def executed_action(self, state: GymnaxState, action: jax.Array, params: GymnaxParams | None = None) -> jax.Array:
        """The action the robot executes: the safe-state rule's in SS with ``safe_rule``."""
        action = jnp.asarray(action, jnp.int32)
        if not self.safe_rule:
            return action
        p = (self.default_params if params is None else params).env
        return self.env.apply_safe_rule(state.env_state, action, p.replace(safe_rule=True))

    @partial(jax.jit, static_argnames=("self",))
    def step(self, key: jax.Array, state: GymnaxState, action: jax.Array, params: GymnaxParams | None = None):
        """gymnax step ``(obs, state, reward, done, info)`` with auto-reset (see the module docstring)."""
        params = self.default_params if params is None else params
        p = params.env
        action = self.executed_action(state, action, params)
        obs, s, reward, terminated, truncated, info = self.env.step(key, state.env_state, action, p)
        done = terminated | truncated
        if self.map_pool is not None:
            nxt_i = (state.pool_index + 1) % self.map_pool
            nxt = jax.tree.map(lambda x: x[nxt_i], state.pool)
            if p.sensor_noise > 0.0 or p.sensor_dropout > 0.0 or p.ir_robotino:
                obs_nxt = self.env.observation(jax.random.fold_in(key, 1), nxt, p)
            else:
                obs_nxt = nxt.reset_obs
            s = tree_select(done, nxt, s)
            obs = jax.lax.select(jnp.broadcast_to(done, obs.shape), obs_nxt, obs)
            state = state.replace(env_state=s, pool_index=jnp.where(done, nxt_i, state.pool_index))
        else:
            state = state.replace(env_state=s)
        info = dict(info, terminated=terminated, truncated=truncated, action=action,
                    discount=jnp.where(terminated, 0.0, 1.0).astype(jnp.float32))
        return obs, state, reward.astype(jnp.float32), done, info

    def step_env(self, key: jax.Array, state: GymnaxState, action: jax.Array, params: GymnaxParams):
        """One step without auto-reset, as a gymnax 5-tuple (gymnax's ``step_env``)."""
        action = self.executed_action(state, action, params)
        obs, s, reward, terminated, truncated, info = self.env.step_env(key, state.env_state, action, params.env)
        info = dict(info, terminated=terminated, truncated=truncated, action=action,
                    discount=jnp.where(terminated, 0.0, 1.0).astype(jnp.float32))
        return obs, state.replace(env_state=s), reward.astype(jnp.float32), terminated | truncated, info
