"""The on-device store of collected transitions (thesis §5.3.6: "gathering earlier values for
combined training"). A fixed-capacity ring buffer; insertion takes a mask so only the
transitions the learner trains on (non-safe states) are stored, with no host round trip.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Replay:
    obs: jax.Array  # float32 [C, 20]
    action: jax.Array  # int32 [C]
    target: jax.Array  # float32 [C]: scaled Q target at collection time (Alg. 5.4 line 14)
    reward: jax.Array  # float32 [C]
    next_obs: jax.Array  # float32 [C, 20]
    done: jax.Array  # float32 [C]: 1 where the next state is terminal (WS/FS)
    ptr: jax.Array  # int32 []: next write position
    count: jax.Array  # int32 []: transitions stored so far (saturates at C)


def init(capacity: int, obs_size: int) -> Replay:
    z = jnp.zeros((capacity,), jnp.float32)
    return Replay(obs=jnp.zeros((capacity, obs_size), jnp.float32), action=jnp.zeros((capacity,), jnp.int32),
                  target=z, reward=z, next_obs=jnp.zeros((capacity, obs_size), jnp.float32), done=z,
                  ptr=jnp.int32(0), count=jnp.int32(0))


def add(buf: Replay, mask: jax.Array, **items: jax.Array) -> Replay:
    """Append the rows of ``items`` [B, ...] where ``mask`` [B] is True, in order.

    Positions come from a cumulative sum of the mask, so simultaneous inserts never collide;
    masked-out rows are scattered to an out-of-range index and dropped.
    """
    capacity = buf.action.shape[0]
    mask = mask.astype(jnp.int32)
    offset = jnp.cumsum(mask) - mask
    pos = jnp.where(mask > 0, (buf.ptr + offset) % capacity, capacity)
    new = {k: getattr(buf, k).at[pos].set(v.astype(getattr(buf, k).dtype), mode="drop") for k, v in items.items()}
    n = jnp.sum(mask)
    return buf.replace(**new, ptr=(buf.ptr + n) % capacity, count=jnp.minimum(buf.count + n, capacity))


def sample(buf: Replay, key: jax.Array, batch: int) -> tuple[Replay, jax.Array]:
    """``batch`` rows drawn uniformly from what is stored, and whether any is stored."""
    idx = jax.random.randint(key, (batch,), 0, jnp.maximum(buf.count, 1))
    rows = jax.tree.map(lambda x: x[idx] if x.ndim else x, buf)
    return rows, buf.count > 0
