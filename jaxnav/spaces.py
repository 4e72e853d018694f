"""Minimal gymnax-style spaces with a real ``contains`` (STYLE.md: actually assert it)."""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class Discrete:
    n: int

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.randint(key, (), 0, self.n)

    def contains(self, x) -> jax.Array:
        """True where every entry of ``x`` is an integer in 0..n-1. Only integer dtypes count (a
        float 3.0 or a bool is not an action: ``env.step`` refuses them the same way)."""
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.integer):
            return jnp.bool_(False)
        return jnp.all((x >= 0) & (x < self.n))


@dataclass(frozen=True)
class Box:
    low: float
    high: float
    shape: tuple[int, ...]
    dtype: object = jnp.float32

    def sample(self, key: jax.Array) -> jax.Array:
        return jax.random.uniform(key, self.shape, self.dtype, self.low, self.high)

    def contains(self, x) -> jax.Array:
        x = jnp.asarray(x)
        return (x.shape[-len(self.shape):] == self.shape) & jnp.all(jnp.isfinite(x) & (x >= self.low) & (x <= self.high))
