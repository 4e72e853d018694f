"""Issue 22: the rays cast against the boxes in reach only (``sensors.NEAR_BOXES`` slots, batch
fallback to every box on overflow) read exactly what the full cast reads: readings, labels and
I_t bit for bit, on random poses of the thesis-250, maze and halls profiles (uniform over the map
and crowded around box corners, where most boxes are in reach), under nested vmap and unbatched.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import make_env, no_discs, reset_many
from jaxnav import geometry, sensors, world

N_MAPS, N_POSES = 3, 384


def poses(m, params, key):
    """Positions [B, P, 2] (half uniform over the map, half within ~2 m of a box corner), headings
    [B, P] and targets [B, P, 2] (within 9 m, so the goal ray often matters)."""
    b = m.boxes.shape[0]
    size = np.array(m.grid.shape[-2:][::-1], np.float32) * params.resolution
    k = jax.random.split(key, 6)
    uni = jax.random.uniform(k[0], (b, N_POSES // 2, 2)) * size
    # a random valid box per pose (padding boxes have zero weight), one of its corners, jittered
    logits = jnp.where(m.box_valid, 0.0, -jnp.inf)[:, None, :]
    which = jax.random.categorical(k[1], logits, shape=(b, N_POSES // 2))
    box = jnp.take_along_axis(m.boxes[:, :, None, :], which[:, None, :, None], axis=-1)[..., 0]  # [B, 4, P/2]
    cx = jnp.where(jax.random.bernoulli(k[2], 0.5, which.shape), box[:, 0], box[:, 2])
    cy = jnp.where(jax.random.bernoulli(k[3], 0.5, which.shape), box[:, 1], box[:, 3])
    near = jnp.stack([cx, cy], -1) + 1.5 * jax.random.normal(k[4], which.shape + (2,))
    pos = jnp.clip(jnp.concatenate([uni, near], axis=1), 0.01, size - 0.01)
    kt, kg = jax.random.split(k[5])
    theta = jax.random.uniform(kt, pos.shape[:2], minval=-jnp.pi, maxval=jnp.pi)
    target = pos + jax.random.uniform(kg, pos.shape, minval=-9.0, maxval=9.0)
    return pos, theta, target


def sense_fn(params, near: int, batched: bool = True):
    """jit of ``sensors.sense_all`` (over maps [B] x poses [P], or one pose), traced with
    ``NEAR_BOXES = near`` on any box count (0: the full cast, as before issue 22)."""
    def one(m, o, th, tgt):
        return sensors.sense_all(jax.random.key(0), o, th, tgt, m, no_discs(), params)

    f = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0, 0))) if batched else one
    jf = jax.jit(f)

    def call(*args):
        old = sensors.NEAR_BOXES, sensors.NEAR_MIN_BOXES
        sensors.NEAR_BOXES, sensors.NEAR_MIN_BOXES = near, 0
        try:
            return jax.tree.map(np.asarray, jf(*args))
        finally:
            sensors.NEAR_BOXES, sensors.NEAR_MIN_BOXES = old
    return call


def in_reach(m, pos, params, slots):
    """Boxes in reach per pose [B, P] and whether any pose overflows ``slots``."""
    reach = jnp.float32(params.max_range + params.robot_radius)
    sel = jax.vmap(jax.vmap(lambda o, b, v: sensors._near_select(o, b, v, reach, slots), in_axes=(0, None, None)))
    idx, over = jax.jit(sel)(pos, m.boxes, m.box_valid)
    return np.asarray(idx < m.boxes.shape[-1]).sum(-1), bool(np.asarray(over).any())


def assert_same(a, b, what):
    for name, x, y in zip(("readings", "labels", "I_t"), a, b):
        np.testing.assert_array_equal(x, y, err_msg=f"{what}: {name}")


@pytest.mark.parametrize("profile", ["thesis-250", "maze", "halls"])
def test_near_cast_equals_full_cast(profile):
    env, params = make_env(profile)
    _, st = reset_many(env, jax.random.split(jax.random.key(22), N_MAPS), params)
    m = st.map
    pos, theta, target = poses(m, params, jax.random.key(1))
    full = sense_fn(params, 0)(m, pos, theta, target)
    assert (full[1] > 0).any() and (full[2]).any()  # the poses see boxes and goals

    count, over8 = in_reach(m, pos, params, 8)
    assert count.max() >= 2 and not over8  # the 8-slot cast runs, on poses with boxes in reach
    assert_same(sense_fn(params, 8)(m, pos, theta, target), full, f"{profile} 8 slots")

    _, over1 = in_reach(m, pos, params, 1)
    assert over1  # 1 slot overflows somewhere: the batch falls back to every box
    assert_same(sense_fn(params, 1)(m, pos, theta, target), full, f"{profile} 1 slot (fallback)")

    if profile != "maze":
        return
    # Unbatched: the fallback is per pose, both branches on these poses.
    one = sense_fn(params, 1, batched=False)
    firsts = [0, int(np.argmax(count[0] == 1)), int(np.argmax(count[0] >= 2)), N_POSES - 1]
    for i in firsts:
        mi = jax.tree.map(lambda x: x[0], m)
        got = one(mi, pos[0, i], theta[0, i], target[0, i])
        assert_same(got, tuple(x[0, i] for x in full), f"{profile} unbatched pose {i}")


def test_point_box_distance2_is_what_clearance_reduces():
    env, params = make_env("maze")
    _, st = reset_many(env, jax.random.split(jax.random.key(22), N_MAPS), params)
    m = jax.tree.map(lambda x: x[0], st.map)
    p = jnp.array([9.3, 17.1])
    d2 = geometry.point_box_distance2(p, m.boxes, m.box_valid)
    d = jnp.minimum(jnp.sqrt(jnp.min(d2)), jnp.min(jnp.minimum(p, m.size(params.resolution) - p)))
    assert float(world.clearance(p, m, no_discs(), params)) == float(d - params.robot_radius)


def test_chunked_reset_envs_is_bit_identical():
    """Issue 22 (memory): ``ParallelEnvs.reset_envs`` draws the maps in chunks (here of 8, with a
    divisor of N and with a padded last chunk) and gives what one vmap over all N robots gives."""
    from jaxnav.learners.common import ParallelEnvs

    env, params = make_env("small")
    for n in (24, 22):
        envs = ParallelEnvs()
        envs.config, envs.env, envs.env_params = type("C", (), {"n_envs": n})(), env, params
        key = jax.random.key(5)
        want = jax.jit(lambda k: jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k, n), params))(key)
        got = jax.jit(lambda k: envs.reset_envs(k, chunk=8))(key)
        jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)), got, want)
