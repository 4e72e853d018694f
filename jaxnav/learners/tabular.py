"""Tabular Q-learning (thesis Alg. 5.1, eq. 5.1) and SARSA (Alg. 5.2, eq. 5.2) on a discretized state.

**Discretization** (``discretize``): the 20-value observation (eq. 5.13) becomes one integer

    s = ((((b_front · B + b_front_left) · B + b_front_right) · B + b_left) · B + b_right) · B + b_rear
    index = (s · 9 + V) · 2 + I,

- the 9 rays are grouped into 6 sectors: front (ray 0, 0°), front-left (ray 1, +40°), front-right
  (ray 8, −40°), left (ray 2, +80°), right (ray 7, −80°) and rear (rays 3–6, 120°–240°, their
  minimum). Every action but B heads within ±60° of the front, so the front five rays are kept
  apart; B only needs to know whether the space behind is free.
- each sector's distance falls into B = len(bin_edges) + 1 bins; the edges are in step lengths
  (default 1, 2 and 4: "the next step would hit", "within d_cozy" (2 m on thesis-250), "a few
  steps away", "far or nothing in range"), converted to normalized readings with the env's step
  length and range R;
- the target region V (9 values) and the goal-visible flag I (2 values) are kept as they are;
- the 9 wall/object flags U_t are dropped: whether an obstacle is a wall or an object does not
  change which step collides, and keeping them would multiply the table by up to 2^6.

With the default 4 bins that is 4^6 · 9 · 2 = 73,728 states × 8 actions = 589,824 entries
(2.4 MB of float32, on the device). Most combinations never occur (an obstacle rarely sits near
in every sector at once): a 3000-update thesis-250 run visits about 3,500 rows, the common ones
thousands of times, so the table learns in a few minutes of CPU training while telling a blocked
front from a free one in each direction an action can take. With 3 bins (edges 1 and 2.5:
13,122 states) the greedy policy fell into forward/backward loops where "2.5 to 6 m" aliased open
space with a nearby wall (docs/DESIGN.md). ``num_states`` gives the count for other edges.

**Simultaneous updates** (``apply_mean_td``): all N robots update the table in one step. The TD
errors φ_i of the trained robots (non-safe states) that land on the same entry e = (s, a) are
averaged, and the entry moves by β times that mean:

    Q[e] ← Q[e] + β · (1/|R_e|) Σ_{i ∈ R_e} φ_i,     R_e = {i : (s_i, a_i) = e, robot i trains},

all φ_i computed with the table of the step's start (a Jacobi sweep). With one robot this is
eq. 5.1/5.2 exactly; with k robots on one entry it is one step toward the mean of their targets
rather than k compounding steps. The sum is taken in a fixed order (robots sorted by entry with a
stable sort, then a segmented ``lax.associative_scan``) and each entry is written once, so the
result is bitwise the same on every run and every backend (a float scatter-add may sum in any
order on a GPU).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxnav.types import NUM_ACTIONS, NUM_RAYS
from jaxnav.checks import require_option as need
from jaxnav.learners.common import train_fn
from jaxnav.learners.td import TDConfig, TDLearner

RAY_GROUPS = ((0,), (1,), (8,), (2,), (7,), (3, 4, 5, 6))
GROUP_NAMES = ("front", "front-left", "front-right", "left", "right", "rear")
N_SECTORS = NUM_RAYS  # V takes 9 values


@dataclass(frozen=True)
class TabularConfig(TDConfig):
    """Tabular Q-learning / SARSA: the TD fields plus the discretization."""

    bin_edges: tuple[float, ...] = (1.0, 2.0, 4.0)
    """distance bin edges of every ray sector, in step lengths (B = len + 1 bins per sector)"""
    q_init_noise: float = 0.0
    """Q(s, a) starts uniform in [0, q_init_noise) (Alg. 5.1 line 1 'randomly'; 0 = all zero)"""

    def __post_init__(self):  # JSON round trips give a list
        object.__setattr__(self, "bin_edges", tuple(float(x) for x in self.bin_edges))

    def validate(self):
        super().validate()
        e = self.bin_edges
        need(self, len(e) >= 1 and all(x > 0 for x in e) and all(a < b for a, b in zip(e, e[1:])), "bin_edges",
             "one or more increasing values > 0 (step lengths)")
        need(self, self.q_init_noise >= 0, "q_init_noise", ">= 0")
        return self


def num_states(n_bins: int) -> int:
    """Table rows for ``n_bins`` distance bins per sector: n_bins^6 · 9 · 2."""
    return n_bins ** len(RAY_GROUPS) * N_SECTORS * 2


def normalized_edges(bin_edges, step_length: float, max_range: float) -> tuple[float, ...]:
    """Bin edges in step lengths -> in normalized readings (distance / R)."""
    return tuple(float(e) * step_length / max_range for e in bin_edges)


def discretize(obs: jax.Array, edges: tuple[float, ...]) -> jax.Array:
    """State index of each observation (module docstring). obs [..., 20] -> int32 [...]."""
    d = obs[..., :NUM_RAYS]
    sectors = jnp.stack([jnp.min(d[..., list(g)], axis=-1) for g in RAY_GROUPS], axis=-1)  # [..., 6]
    bins = jnp.sum(sectors[..., None] >= jnp.asarray(edges, d.dtype), axis=-1).astype(jnp.int32)  # 0..B-1
    n_bins = len(edges) + 1
    s = jnp.zeros(bins.shape[:-1], jnp.int32)
    for k in range(len(RAY_GROUPS)):
        s = s * n_bins + bins[..., k]
    v = jnp.clip(jnp.round(obs[..., NUM_RAYS] * (N_SECTORS - 1)), 0, N_SECTORS - 1).astype(jnp.int32)
    i = (obs[..., NUM_RAYS + 1] > 0.5).astype(jnp.int32)
    return (s * N_SECTORS + v) * 2 + i


def entry_means(entry: jax.Array, values: jax.Array, mask: jax.Array, size: int):
    """Mean of ``values`` over the masked items of each entry, in a fixed summation order.

    Returns (entries [N], means [N], valid [N]): item k of the outputs is one distinct masked
    entry where ``valid[k]``; entries that no masked item hits do not appear.
    """
    n = entry.shape[0]
    key = jnp.where(mask, entry, size)  # unmasked items sort last, into a dropped segment
    order = jnp.argsort(key, stable=True)
    k = key[order]
    v = jnp.where(mask, values, 0.0)[order]
    w = mask[order].astype(values.dtype)
    start = jnp.concatenate([jnp.ones((1,), bool), k[1:] != k[:-1]])

    def combine(a, b):  # segmented sum: a segment start drops what came before it
        fa, va, wa = a
        fb, vb, wb = b
        return fa | fb, jnp.where(fb, vb, va + vb), jnp.where(fb, wb, wa + wb)

    _, sv, sw = jax.lax.associative_scan(combine, (start, v, w))
    last = jnp.concatenate([start[1:], jnp.ones((1,), bool)]) if n > 1 else jnp.ones((1,), bool)
    valid = last & (k < size)
    return k, sv / jnp.maximum(sw, 1.0), valid


def apply_mean_td(table: jax.Array, state: jax.Array, action: jax.Array, td: jax.Array, learn: jax.Array,
                  beta) -> jax.Array:
    """Q[e] += β · mean TD error of the learning robots on entry e (module docstring).

    table [S, A], state [N] int, action [N] int, td [N], learn [N] bool -> table [S, A].
    """
    n_s, n_a = table.shape
    flat = table.reshape(-1)
    entries, means, valid = entry_means(state * n_a + action, td, learn, n_s * n_a)
    target = jnp.where(valid, entries, n_s * n_a)  # out of bounds: dropped
    safe_idx = jnp.minimum(entries, n_s * n_a - 1)
    flat = flat.at[target].set(flat[safe_idx] + beta * means, mode="drop")
    return flat.reshape(n_s, n_a)


class QLearning(TDLearner):
    """Tabular Q-learning (Alg. 5.1) for N parallel robots; the table [S, 8] is ``state.params``."""

    name = "qlearning"
    on_policy = False

    def __init__(self, config: TabularConfig, env, env_params):
        super().__init__(config, env, env_params)
        p = self.env_params
        self.edges = normalized_edges(config.bin_edges, p.step_length, p.max_range)
        self.n_states = num_states(len(config.bin_edges) + 1)

    def init_params(self, key):
        shape = (self.n_states, NUM_ACTIONS)
        return jax.random.uniform(key, shape, jnp.float32, 0.0, 1.0) * self.config.q_init_noise

    def states(self, obs):
        return discretize(obs, self.edges)

    def q_values(self, params, obs):
        return params[self.states(obs)]

    def update(self, params, obs, action, td, learn, beta):
        return apply_mean_td(params, self.states(obs), action, td, learn, beta)


class Sarsa(QLearning):
    """Tabular SARSA (Alg. 5.2): bootstraps from the behaviour policy's next action a'."""

    name = "sarsa"
    on_policy = True


def qlearning_defaults(**overrides) -> TabularConfig:
    """The configuration ``python train.py --algo qlearning`` starts from (docs/DESIGN.md)."""
    base = dict(env="thesis-250", n_envs=1024, num_updates=3000, maps_refresh_every=1000, reward="sparse",
                progress_weight=0.1, gamma=0.9, exploration="epsilon", epsilon=0.1,
                epsilon_decay=0.8, epsilon_min=0.01, beta=0.2, beta_end=0.02)
    return TabularConfig(**{**base, **overrides})


def sarsa_defaults(**overrides) -> TabularConfig:
    """The configuration ``python train.py --algo sarsa`` starts from (docs/DESIGN.md)."""
    return qlearning_defaults(**overrides)


def make_train(config: TabularConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (TDState, metrics per update step)`` of tabular Q-learning."""
    return train_fn(QLearning(config, env, env_params))


def make_train_sarsa(config: TabularConfig, env, env_params):
    """``train(key) -> (TDState, metrics per update step)`` of tabular SARSA."""
    return train_fn(Sarsa(config, env, env_params))
