"""The jaxnav environment: gymnax-style ``reset``/``step`` with auto-reset (SPEC §1 "API").

``step(key, state, action, params) -> (obs, state, reward, terminated, truncated, info)``.
When an episode ends, the env restarts the robot on the *same* map (a new episode: the map's
start position and the start heading drawn with the map, the discs back at their start
positions) and puts the pre-reset observation in ``info["final_observation"]`` (and the pose
before the reset in ``info["final_pos"]``, ``info["final_theta"]``). Because that
restart is the same every time, its observation is cached in the state (``reset_obs``), so a
step casts its rays once; with sensor noise on it is recomputed with a fresh key. A new map only comes from
``reset``: drawing a map every step would cost more than the step itself (SPEC §5), so the
training drivers redraw maps in batches between scan chunks.

Observation (thesis eq. 5.13, 20 values, SPEC §1): ``[D_t (9 readings / R), V_t / 8
(sector 0..8 of the sensor heading nearest the goal bearing), I_t (goal in range and in line
of sight), U_t (9 flags: 1 = the ray hit a wall)]``. The thesis's "16" does not add up
(9 + 1 + 1 + 9 = 20), so 20 is the default (SPEC §1). With another ray layout
(``EnvParams.num_rays``, ``ray_fov_deg``; e.g. a 200-beam lidar for benchmarks) the readings and
flags have ``num_rays`` entries each (``obs_size(params)`` = 2·num_rays + 2), while V_t stays the
9-sector thesis bearing; the learners assume the 20-value layout of 9 rays.

Actions are the integers 0..7 (``types.ACTION_NAMES``). ``step`` / ``step_env`` refuse anything
else with a ``ValueError`` "action=...: allowed values are integers 0..7": a concrete action
(called outside ``jit``) is checked on the host; a traced one with a non-integer dtype is refused
when traced (shapes and dtypes are static, so this costs nothing at run time). The value of a
traced integer action is only known on the device, so the plain jitted step does not check it
(no extra work in the hot loop: 8 and -1 index the action tables as JAX indexing does). The
checked mode does: ``checked(fn)`` (``jax.experimental.checkify``) runs ``fn`` with the range
check of every ``env.step`` it calls switched on and returns ``(err, out)``; ``err.throw()``
raises the first invalid action (a ``ValueError``). ``env.checked_step`` is ``checked(env.step)``::

    err, out = jax.jit(env.checked_step)(key, state, action, params)
    err.throw()  # ValueError: action=8: allowed values are integers 0..7 (`check` failed)
"""
from __future__ import annotations

import contextvars
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify

from jaxnav import geometry, sensors, world
from jaxnav.spaces import Box, Discrete
from jaxnav.types import (FS, NUM_ACTIONS, NUM_RAYS, RAY_SPACING_DEG, SS, WALL, WS, Discs,
                          EnvParams, EnvState, Map, tree_select)

OBS_SIZE = 2 * NUM_RAYS + 2  # 20 (the thesis's 9 rays)


def obs_size(params: EnvParams) -> int:
    """Observation length for ``params``' ray layout: 2·num_rays + 2 (20 for 9 rays)."""
    return 2 * params.num_rays + 2


ALLOWED_ACTIONS = f"allowed values are integers 0..{NUM_ACTIONS - 1}"
# True while ``checked`` traces its function: ``env.step`` then adds a checkify range check.
_CHECK_ACTIONS = contextvars.ContextVar("jaxnav_check_actions", default=False)


def check_action(action) -> None:
    """Refuse an action that is not one integer in 0..7 (``ValueError`` naming it).

    Concrete actions are checked on the host. For a traced action only its dtype and shape can be
    checked at trace time; its value is checked inside ``checked(fn)`` (a checkify check) and not
    at all in a plain jitted step (see the module docstring).
    """
    if isinstance(action, jax.core.Tracer):
        if not jnp.issubdtype(action.dtype, jnp.integer) or action.shape != ():
            raise ValueError(f"action={action.aval.str_short()}: {ALLOWED_ACTIONS} "
                             "(one int scalar per env; vmap env.step over a batch)")
        if _CHECK_ACTIONS.get():
            checkify.check((action >= 0) & (action < NUM_ACTIONS), f"action={{a}}: {ALLOWED_ACTIONS}", a=action)
        return
    arr = np.asarray(action)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer) or arr.shape != ():
        shown = arr.item() if arr.size == 1 else arr.tolist() if arr.size <= 8 else f"array of shape {arr.shape}"
        raise ValueError(f"action={shown!r} (dtype {arr.dtype}, shape {arr.shape}): {ALLOWED_ACTIONS} "
                         "(one int scalar per env; vmap env.step over a batch)")
    if not 0 <= int(arr) < NUM_ACTIONS:
        raise ValueError(f"action={int(arr)}: {ALLOWED_ACTIONS}")


def checked(fn: Callable) -> Callable:
    """``fn`` with the action range check of every ``env.step`` / ``step_env`` it calls switched on,
    functionalized by ``jax.experimental.checkify``: ``checked(fn)(*args) -> (err, out)``; jit,
    vmap and scan it freely, then ``err.throw()`` (a ``ValueError`` naming the first invalid
    action) or ``err.get()`` (its message, ``None`` if every action was valid).

    The checks are added when ``fn`` is traced, so ``fn`` must call ``env.step`` itself (or through
    functions traced inside it), not through a function jitted and traced earlier without checks.
    """
    @functools.wraps(fn)
    def with_checks(*args, **kwargs):
        token = _CHECK_ACTIONS.set(True)
        try:
            return fn(*args, **kwargs)
        finally:
            _CHECK_ACTIONS.reset(token)

    return checkify.checkify(with_checks, errors=checkify.user_checks)


def target_sector(pos: jax.Array, theta: jax.Array, target: jax.Array) -> jax.Array:
    """V_t: index 0..8 of the sensor heading (40°·i) nearest the goal bearing.

    The nearest heading is the one with the largest cosine to the goal direction: nine dot
    products instead of an arctan2 and a modulo.
    """
    delta = target - pos
    dirs = sensors.ray_directions(theta)  # [9, 2], shared with the rays by XLA's CSE
    return jnp.argmax(dirs @ delta).astype(jnp.int32)


class EnvWrapper:
    """The base of the wrappers that hold an env as ``self.env`` (``belief.BeliefEnv``,
    ``localization.LocalizedEnv``, ``learners.irl.IRLRewardEnv``): every attribute a wrapper does not
    define is the wrapped env's (spaces, num_actions, generator, ...), its default params too."""

    def __getattr__(self, name):
        if name == "env":  # not set yet (e.g. while unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def default_params(self) -> EnvParams:
        return self.env.default_params


class NavEnv:
    """Robot navigation on a batch-friendly map; the map generator is fixed per env.

    Args:
      generator: ``Generator(key) -> Map`` (see ``jaxnav.generators``).
      params: default ``EnvParams`` of this profile.
      n_discs: number of dynamic discs (static shape; 0 = none).
      raycast: ``"boxes"`` (analytic, default) or ``"grid"`` (DDA over the grid cells); both exact.
      name: the profile name.
    """

    def __init__(self, generator: Callable[[jax.Array], Map], params: EnvParams, n_discs: int = 0,
                 raycast: str = "boxes", name: str = "custom"):
        if raycast not in ("boxes", "grid"):
            raise ValueError(f"raycast={raycast!r}: allowed values are 'boxes', 'grid'")
        self.generator = generator
        self._default_params = params
        self.n_discs = int(n_discs)
        self.raycast = raycast
        # DDA trip count, fixed from the profile's range (static: it sets the loop length).
        self.dda_cells = geometry.dda_trip_count(params.max_range + params.robot_radius, params.resolution) \
            if raycast == "grid" else 0
        self.name = name

    # -- gymnax-style properties ------------------------------------------------------------
    @property
    def default_params(self) -> EnvParams:
        return self._default_params

    @property
    def num_actions(self) -> int:
        return NUM_ACTIONS

    def action_space(self, params: EnvParams | None = None) -> Discrete:
        return Discrete(NUM_ACTIONS)

    def observation_space(self, params: EnvParams | None = None) -> Box:
        return Box(0.0, 1.0, (obs_size(self.default_params if params is None else params),))

    # -- map and episode resets -------------------------------------------------------------
    def new_map(self, key: jax.Array, params: EnvParams) -> tuple[Map, Discs]:
        """Draw a map and its dynamic discs."""
        k_map, k_disc = jax.random.split(key)
        m = self.generator(k_map)
        return m, self._init_discs(k_disc, m, params)

    def _init_discs(self, key: jax.Array, m: Map, params: EnvParams) -> Discs:
        """Discs at random free places away from start and goal, moving in random directions.

        8 candidate places per disc; a disc with no valid candidate stays inactive (bounded).
        """
        n = self.n_discs
        if n == 0:
            z = jnp.zeros((0,), jnp.float32)
            return Discs(pos=jnp.zeros((0, 2)), vel=jnp.zeros((0, 2)), radius=z, active=jnp.zeros((0,), bool))
        k_pos, k_dir = jax.random.split(key)
        size = m.size(params.resolution)
        r = params.disc_radius
        cand = jax.random.uniform(k_pos, (n, 8, 2), minval=r, maxval=size - r)
        dummy = Discs(pos=jnp.zeros((0, 2)), vel=jnp.zeros((0, 2)), radius=jnp.zeros((0,)), active=jnp.zeros((0,), bool))
        free = jax.vmap(jax.vmap(lambda p: world.clearance(p, m, dummy, params.replace(robot_radius=0.0))))(cand) > r
        margin = r + params.robot_radius + params.max_range
        far = (jnp.linalg.norm(cand - m.start, axis=-1) > margin) & (jnp.linalg.norm(cand - m.goal, axis=-1) > margin)
        ok = free & far
        idx = jnp.argmax(ok, axis=1)
        pos = jnp.take_along_axis(cand, idx[:, None, None], axis=1)[:, 0]
        ang = jax.random.uniform(k_dir, (n,), minval=-jnp.pi, maxval=jnp.pi)
        vel = params.disc_speed * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
        return Discs(pos=pos, vel=vel, radius=jnp.full((n,), r, jnp.float32), active=jnp.any(ok, axis=1))

    def reset_episode(self, key: jax.Array, m: Map, discs: Discs, theta: jax.Array,
                      params: EnvParams) -> tuple[jax.Array, EnvState]:
        """A new episode on map ``m``: the robot at the map's start with heading ``theta``."""
        pos = m.start.astype(jnp.float32)
        theta = jnp.asarray(theta, jnp.float32)
        d_ro = world.clearance(pos, m, discs, params)
        prop = world.state_property(d_ro, jnp.linalg.norm(m.goal - pos), params)
        state = EnvState(map=m, discs=discs, pos=pos, theta=theta, leg=jnp.int32(0), time=jnp.int32(0),
                         prop=prop, clearance=d_ro, start_prop=prop, start_clearance=d_ro, path_length=jnp.float32(0.0), turning=jnp.float32(0.0),
                         disc_init=discs, start_theta=theta, reset_obs=jnp.zeros((obs_size(params),), jnp.float32))
        obs = self.observation(key, state, params)
        return obs, state.replace(reset_obs=obs)

    def reset(self, key: jax.Array, params: EnvParams | None = None) -> tuple[jax.Array, EnvState]:
        """Draw a new map and start an episode on it (gymnax ``reset``)."""
        params = self.default_params if params is None else params
        k_map, k_theta, k_ep = jax.random.split(key, 3)
        m, discs = self.new_map(k_map, params)
        theta = jax.random.uniform(k_theta, (), minval=-jnp.pi, maxval=jnp.pi)
        return self.reset_episode(k_ep, m, discs, theta, params)

    def reset_batch(self, key: jax.Array, n: int, params: EnvParams | None = None):
        """``n`` robots on ``n`` new maps: ``(obs [n, ...], EnvState [n])``.

        ``vmap(reset)`` over ``n`` keys split from ``key``, unless the generator draws batches
        itself (``generators.mixed.Mixed.batch``: a static split by family, each part its own
        ``vmap``); then the maps come from one ``batch`` call and every robot its own episode."""
        params = self.default_params if params is None else params
        batch = getattr(self.generator, "batch", None)
        if batch is None:
            return jax.vmap(self.reset, in_axes=(0, None))(jax.random.split(key, n), params)
        k_map, k_disc, k_theta, k_ep = jax.random.split(key, 4)
        maps = batch(k_map, n)
        discs = jax.vmap(self._init_discs, in_axes=(0, 0, None))(jax.random.split(k_disc, n), maps, params)
        theta = jax.random.uniform(k_theta, (n,), minval=-jnp.pi, maxval=jnp.pi)
        return jax.vmap(self.reset_episode, in_axes=(0, 0, 0, 0, None))(jax.random.split(k_ep, n), maps, discs,
                                                                        theta, params)

    # -- observation ------------------------------------------------------------------------
    def sense(self, key: jax.Array, state: EnvState, target: jax.Array, params: EnvParams):
        """The range readings (m from the rim; ``params.num_rays``, 9 by default), their labels
        and I_t (goal in range and in sight). The MJX backend overrides this with MuJoCo
        rangefinders (``jaxnav.backends.mjx``)."""
        return sensors.sense_all(key, state.pos, state.theta, target, state.map, state.discs, params,
                                 grid_dda=self.dda_cells)

    def observation(self, key: jax.Array, state: EnvState, params: EnvParams) -> jax.Array:
        """The 20-value state vector of eq. 5.13 (see the module docstring)."""
        target = state.target
        dist, lab, i = self.sense(key, state, target, params)
        v = target_sector(state.pos, state.theta, target)
        return jnp.concatenate([
            dist / params.max_range,
            (v.astype(jnp.float32) / (NUM_RAYS - 1))[None],
            i.astype(jnp.float32)[None],
            (lab == WALL).astype(jnp.float32),
        ])

    # -- dynamics ---------------------------------------------------------------------------
    def move(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """The motion of one step (eq. 5.12) and of the discs: ``(pos, theta, |turn| rad,
        metres moved, discs)``. The raycast world moves kinematically; the MJX backend overrides
        this with physics (``jaxnav.backends.mjx``)."""
        pos, theta, turn, moved = world.motion(key, state.pos, state.theta, action, params)
        discs = world.move_discs(state.discs, state.map, params) if self.n_discs else state.discs
        return pos, theta, turn, moved, discs

    def step_env(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One step without auto-reset. Returns (obs, state, reward, terminated, truncated, info).
        ``action``: an int in 0..7, refused otherwise (``check_action``)."""
        check_action(action)
        return self._step_env(key, state, action, params)

    def _step_env(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        k_move, k_obs = jax.random.split(key)
        pos, theta, turn, moved, discs = self.move(k_move, state, action, params)
        d_ro = world.clearance(pos, state.map, discs, params)
        d_rt = jnp.linalg.norm(state.target - pos)
        prop = world.state_property(d_ro, d_rt, params)
        if params.swept_collision:  # a collision on the way counts, not only at the end point
            prop = jnp.where(world.swept_collision(state.pos, pos, state.map, params), FS, prop)
        if params.reward == "thesis":
            reward = world.reward_table(state.prop, prop, state.clearance, d_ro, params)
        else:
            reward = world.sparse_reward(prop)
        d_rt_prev = jnp.linalg.norm(state.target - state.pos)
        reward = reward + params.progress_weight * (d_rt_prev - d_rt) / params.step_length
        reached = prop == WS
        if params.round_trip:
            success = reached & (state.leg == 1)
            leg = jnp.where(reached, 1, state.leg)
            # After the turn-around the property is measured against the new target (the start).
            prop = jnp.where(reached & ~success, world.state_property(d_ro, jnp.linalg.norm(state.map.start - pos), params), prop)
        else:
            success = reached
            leg = state.leg
        collision = prop == FS
        terminated = success | collision
        time = state.time + 1
        truncated = (time >= params.max_steps) & ~terminated
        new = state.replace(discs=discs, pos=pos, theta=theta, leg=leg, time=time, prop=prop, clearance=d_ro,
                            path_length=state.path_length + moved, turning=state.turning + turn)
        obs = self.observation(k_obs, new, params)
        info = {
            "success": success,
            "collision": collision,
            "timeout": truncated,
            "legs_done": leg + success.astype(jnp.int32),
            "path_length": new.path_length,
            "energy": new.path_length + params.robot_radius * new.turning,
            "steps": time,
            "prop": prop,
        }
        return obs, new, reward, terminated, truncated, info

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams | None = None):
        """gymnax ``step`` with auto-reset on the same map; ``info["final_observation"]`` holds the
        observation before the reset (and ``info`` the finished episode's statistics).
        ``action``: an int in 0..7, refused otherwise (``check_action``; under jit see
        ``checked_step``)."""
        check_action(action)
        params = self.default_params if params is None else params
        k_step, k_reset = jax.random.split(key)
        obs, state_st, reward, terminated, truncated, info = self._step_env(k_step, state, action, params)
        done = terminated | truncated
        state_re = self._restart(state)
        if params.sensor_noise > 0.0 or params.sensor_dropout > 0.0 or params.ir_robotino:
            obs_re = self.observation(k_reset, state_re, params)
        else:
            obs_re = state.reset_obs
        # Select only what an episode changes: the map and the episode-start caches are the same
        # in both branches, and selecting the grid would move 62 KB per env per step.
        keep = ("discs", "pos", "theta", "leg", "time", "prop", "clearance", "path_length", "turning")
        picked = tree_select(done, {k: getattr(state_re, k) for k in keep}, {k: getattr(state_st, k) for k in keep})
        state = state_st.replace(**picked)
        info["final_observation"] = obs
        info["final_pos"], info["final_theta"] = state_st.pos, state_st.theta  # the pose before the reset
        obs = jax.lax.select(jnp.broadcast_to(done, obs.shape), obs_re, obs)
        return obs, state, reward, terminated, truncated, info

    @functools.cached_property
    def checked_step(self) -> Callable:
        """``checked(self.step)``: ``(key, state, action, params) -> (err, step outputs)`` with the
        action range check on; jit/vmap it, then ``err.throw()``."""
        return checked(self.step)

    def _restart(self, state: EnvState) -> EnvState:
        """The episode-start state on the same map (what ``reset_episode`` built), cheaply."""
        return state.replace(discs=state.disc_init, pos=state.map.start.astype(jnp.float32),
                             theta=state.start_theta, leg=jnp.int32(0), time=jnp.int32(0),
                             prop=state.start_prop, clearance=state.start_clearance,
                             path_length=jnp.float32(0.0), turning=jnp.float32(0.0))

    # -- the safe-state rule ----------------------------------------------------------------
    def safe_action(self, state: EnvState) -> jax.Array:
        """Thesis §5.3.6: the goal-seeking action (turn nearest the goal, step forward)."""
        return world.goal_seeking_action(state.pos, state.theta, state.target, self.default_params.drive)

    def is_safe(self, state: EnvState, params: EnvParams | None = None) -> jax.Array:
        """True where the safe-state rule drives (SS and the rule switched on)."""
        params = self.default_params if params is None else params
        return (state.prop == SS) & params.safe_rule

    def apply_safe_rule(self, state: EnvState, action: jax.Array, params: EnvParams | None = None,
                        obs: jax.Array | None = None) -> jax.Array:
        """The executed action: the goal-seeking rule in SS, ``action`` (the policy's) elsewhere.
        ``obs`` (the observation the action was chosen on) is unused here; wrappers whose rule
        reads the sensors take it (``jaxnav.guided.GuidedEnv``'s shield)."""
        return jnp.where(self.is_safe(state, params), self.safe_action(state), action)
