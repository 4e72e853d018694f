"""Shared test helpers: an env checker (Jumanji ``env_not_smoke`` style), hand-built maps and
cached jitted functions so that each test module compiles a function once.

JAX compile time dominates the suite on a 2-core CI box, so everything jitted here is cached
per (env, shape) with ``functools.lru_cache`` and shared by every module that imports it.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.generators.scene_file import grid_to_boxes
from jaxnav.types import Discs, Map

# Hand-built maps for env tests share the "small" profile's shapes (32 x 32 cells, K = 8 boxes)
# so the small env's jitted step/reset_episode are compiled once and reused for all of them.
SMALL_SHAPE = (32, 32)
SMALL_K = 8


# --------------------------------------------------------------------------------------------
# Hand-built maps
# --------------------------------------------------------------------------------------------
def map_from_grid(grid, start, goal, resolution: float = 1.0, max_boxes: int | None = None) -> Map:
    """A ``Map`` from a small int grid (row 0 = bottom, column = x), boxes from ``grid_to_boxes``.

    ``grid_to_boxes`` returns [K, 4]; ``Map.boxes`` is structure-of-arrays [4, K]. The box list
    is padded with invalid zero boxes to ``max_boxes`` (fixed shapes = one compile).
    """
    grid = np.asarray(grid, np.int8)
    boxes, labels = grid_to_boxes(grid, resolution)
    k = len(labels)
    kk = k if max_boxes is None else max_boxes
    assert k <= kk, f"grid decomposes into {k} boxes > max_boxes={kk}"
    b = np.zeros((kk, 4), np.float32)
    b[:k] = boxes
    lab = np.zeros(kk, np.int8)
    lab[:k] = labels
    valid = np.zeros(kk, bool)
    valid[:k] = True
    return Map(grid=jnp.asarray(grid), boxes=jnp.asarray(b.T), box_label=jnp.asarray(lab),
               box_valid=jnp.asarray(valid), start=jnp.asarray(start, jnp.float32),
               goal=jnp.asarray(goal, jnp.float32))


def no_discs() -> Discs:
    z = jnp.zeros((0,), jnp.float32)
    return Discs(pos=jnp.zeros((0, 2), jnp.float32), vel=jnp.zeros((0, 2), jnp.float32), radius=z,
                 active=jnp.zeros((0,), bool))


def small_map(grid=None, start=(16.0, 16.0), goal=(28.0, 28.0)) -> Map:
    """A 32 x 32 map (1 m cells, K = 8) with the small profile's shapes; empty by default."""
    if grid is None:
        grid = np.zeros(SMALL_SHAPE, np.int8)
    assert grid.shape == SMALL_SHAPE
    return map_from_grid(grid, start, goal, 1.0, SMALL_K)


# --------------------------------------------------------------------------------------------
# Cached envs and jitted functions
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def make_env(name: str):
    """``jaxnav.make(name)`` cached so jitted functions keyed on the env object are shared."""
    return jaxnav.make(name)


@functools.lru_cache(maxsize=None)
def jitted(env, method: str):
    """``jax.jit(getattr(env, method))``, one per (env, method)."""
    return jax.jit(getattr(env, method))


def small():
    """(env, params, jit reset_episode, jit step) of the small profile."""
    env, params = make_env("small")
    return env, params, jitted(env, "reset_episode"), jitted(env, "step")


SMALL_B = 4  # batch size of every "small" batch in the suite (one compile of the batched reset)


def small_batch(seed: int = 0):
    """(obs [4], states [4]) from the small profile's reset; the maps are RandomObstacles maps."""
    env, params = make_env("small")
    return reset_many(env, jax.random.split(jax.random.key(seed), SMALL_B), params)


def place(env, m: Map, theta: float, params, discs: Discs | None = None, key=None):
    """Start an episode on the hand-built map ``m`` (robot at ``m.start`` with heading ``theta``)."""
    key = jax.random.key(0) if key is None else key
    discs = no_discs() if discs is None else discs
    return jitted(env, "reset_episode")(key, m, discs, jnp.float32(theta), params)


# --------------------------------------------------------------------------------------------
# Env checker
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def reset_batch(env):
    """``jit(vmap(env.reset))`` over keys [B] (only the vmap test needs it: it compiles ~1.6x slower)."""
    return jax.jit(jax.vmap(env.reset, in_axes=(0, None)))


def stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def reset_many(env, keys, params):
    """(obs [B], states [B]) from B calls of the single jitted ``env.reset``.

    The map generators dominate compile time and a vmapped generator compiles ~1.6x slower than
    a single one, so the suite compiles each profile's single ``reset`` once and shares it
    (test_env's checker, test_generators' maps, test_geometry's random maps).
    """
    reset = jitted(env, "reset")
    return stack([reset(k, params) for k in keys])


@functools.lru_cache(maxsize=None)
def step_batch(env):
    """``jit(vmap(env.step))`` over keys, states and actions [B]."""
    return jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))


def rollout_one(env, n_steps: int):
    """Random-action rollout of one env: ``f(state, key, params) -> dict`` of [n_steps, ...] arrays."""
    def one(state0, key, params):
        def body(state, k):
            k_act, k_step = jax.random.split(k)
            action = jax.random.randint(k_act, (), 0, env.num_actions)
            obs, state, reward, term, trunc, info = env.step(k_step, state, action, params)
            out = dict(obs=obs, reward=reward, terminated=term, truncated=trunc, action=action,
                       final_observation=info["final_observation"], pos=state.pos, theta=state.theta,
                       time=state.time, prop=state.prop, disc_pos=state.discs.pos)
            return state, out

        state_t, traj = jax.lax.scan(body, state0, jax.random.split(key, n_steps))
        return dict(state_t=state_t, **traj)

    return one


def rollout(env, n_steps: int):
    """``rollout_one`` vmapped over a batch of states and keys: [B, n_steps, ...] arrays."""
    return jax.vmap(rollout_one(env, n_steps), in_axes=(0, 0, None))


@functools.lru_cache(maxsize=None)
def rollout_fn(env, n_steps: int):
    """``jax.jit(rollout(env, n_steps))``, one per (env, n_steps)."""
    return jax.jit(rollout(env, n_steps))


def check_env(env, params, n_envs: int = 4, n_steps: int = 60, key=None, start=None) -> dict:
    """Reset ``n_envs`` maps, run a random-action rollout and assert the env's contracts.

    Every observation (reset, per-step and ``final_observation``) is inside
    ``env.observation_space(params)`` (``.contains`` asserted per observation), finite and in
    [0, 1]; rewards are finite and in [-1, 1]; ``terminated & truncated`` is never true.
    Returns the trajectory as NumPy arrays (plus ``obs0``/``state0``, the reset outputs).
    ``start=(obs0, state0)`` (batched) skips the reset.
    """
    key = jax.random.key(0) if key is None else key
    k_reset, k_run = jax.random.split(key)
    if start is None:
        obs0, state0 = reset_many(env, jax.random.split(k_reset, n_envs), params)
    else:
        obs0, state0 = start
    traj = rollout_fn(env, n_steps)(state0, jax.random.split(k_run, n_envs), params)
    traj = jax.device_get(dict(obs0=obs0, state0=state0, **traj))
    space = env.observation_space(params)
    n = space.shape[0]
    obs_all = np.concatenate([traj["obs0"].reshape(-1, n), traj["obs"].reshape(-1, n),
                              traj["final_observation"].reshape(-1, n)])
    cam = getattr(env, "camera", None)  # thermal.ThermalEnv appends the camera's pixels
    assert n == jaxnav.OBS_SIZE + (cam.pixels if cam is not None else 0) and traj["obs"].shape == (n_envs, n_steps, n)
    inside = np.asarray(jax.vmap(space.contains)(jnp.asarray(obs_all)))
    assert inside.all(), f"{(~inside).sum()} observations outside {space}: {obs_all[~inside][:3]}"
    assert np.isfinite(obs_all).all()
    assert (obs_all >= 0.0).all() and (obs_all <= 1.0).all()
    r = traj["reward"]
    assert r.shape == (n_envs, n_steps)
    assert np.isfinite(r).all() and (r >= -1.0).all() and (r <= 1.0).all()
    assert traj["terminated"].dtype == bool and traj["truncated"].dtype == bool
    assert not (traj["terminated"] & traj["truncated"]).any(), "terminated and truncated both true"
    assert bool(env.action_space(params).contains(jnp.asarray(traj["action"])))
    # auto-reset contract: final_observation is the step's own observation where the episode
    # goes on; where it ended the env restarted on the same map (time 0, at the map's start).
    done = traj["terminated"] | traj["truncated"]
    np.testing.assert_array_equal(traj["final_observation"][~done], traj["obs"][~done])
    assert (traj["time"][done] == 0).all() and (traj["time"][~done] > 0).all()
    start = np.broadcast_to(traj["state0"].map.start[:, None], traj["pos"].shape)
    np.testing.assert_array_equal(traj["pos"][done], start[done])
    noisy = params.sensor_noise > 0 or params.sensor_dropout > 0 or params.ir_robotino
    if not noisy:  # the restart observation is the cached reset observation
        obs0 = np.broadcast_to(traj["obs0"][:, None], traj["obs"].shape)
        np.testing.assert_array_equal(traj["obs"][done], obs0[done])
    return traj


def tree_equal(a, b) -> bool:
    """Bitwise equality of two pytrees (same structure, shapes, dtypes and bytes)."""
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    if ta != tb:
        return False
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape or x.dtype != y.dtype or x.tobytes() != y.tobytes():
            return False
    return True


def assert_trees_close(a, b, rtol=1e-6, atol=1e-6):
    """Leaf-by-leaf: floats allclose, everything else exactly equal."""
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape and x.dtype == y.dtype
        if np.issubdtype(x.dtype, np.floating):
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol)
        else:
            np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------------------------
# The drivers in process
# --------------------------------------------------------------------------------------------
def _script_module(monkeypatch, name: str, file: str):
    """A script of the repository root (train.py, eval.py) as module ``name``, for its main(argv) in
    process (no JAX start-up per run); registered in sys.modules: its dataclasses look their module up."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / file)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, mod)
    spec.loader.exec_module(mod)
    return mod


def eval_module(monkeypatch):
    """eval.py (repository root) as a module, for its main(argv) in process."""
    return _script_module(monkeypatch, "eval_script", "eval.py")


def train_module(monkeypatch):
    """train.py (repository root) as a module, for its main(argv) in process."""
    return _script_module(monkeypatch, "train_script", "train.py")
