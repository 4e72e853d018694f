"""Exploration policies shared by the learners (thesis §5.3.4, eq. 5.15/5.16; Table 5.3)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def boltzmann(key: jax.Array, q: jax.Array, temperature: jax.Array) -> jax.Array:
    """Eq. 5.15: sample a ~ softmax(Q(s, ·) / T). q [..., A] -> actions [...]."""
    return jax.random.categorical(key, q / jnp.maximum(temperature, 1e-6), axis=-1).astype(jnp.int32)


def greedy(q: jax.Array) -> jax.Array:
    """Eq. 5.16: the action of the largest Q-value (T -> 0)."""
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def epsilon_greedy(key: jax.Array, q: jax.Array, epsilon: jax.Array) -> jax.Array:
    """With probability epsilon a uniform action, else the greedy one."""
    k_explore, k_action = jax.random.split(key)
    shape = q.shape[:-1]
    explore = jax.random.uniform(k_explore, shape) < epsilon
    random_a = jax.random.randint(k_action, shape, 0, q.shape[-1])
    return jnp.where(explore, random_a, greedy(q)).astype(jnp.int32)


def decayed(start: float, decay: float, floor: float, rounds: jax.Array) -> jax.Array:
    """Table 5.3 schedule: ``max(floor, start * decay ** rounds)``.

    A *round* is one episode per robot on average (completed episodes / number of robots): with
    one robot it is the thesis's per-episode decay; with N robots in parallel it keeps the
    schedule's meaning instead of decaying N times per wave of episodes.
    """
    return jnp.maximum(floor, start * decay ** rounds)
