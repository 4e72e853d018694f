"""SARSA with linear function approximation (thesis Alg. 5.3, eq. 5.5/5.6).

Q_W(s, a) = W · f(s, a) = W_0 + W_1 f_1(s, a) + … + W_n f_n(s, a)  (eq. 5.5), one weight vector
shared by all actions over state–action features built from the 20-value observation (eq. 5.13).
Each action a turns by h_a (0, ±30°, ±45°, ±60°; B steps backward, h = 180°) and moves one step,
so the features describe what lies in the direction it moves (``features``, F = 15):

| index | feature | meaning |
|---|---|---|
| 0 | 1 | the bias W_0 of eq. 5.5 |
| 1–7 | [a = k], k = L30 … B | action preferences (F is the reference) |
| 8 | cos(h_a − g) | heads toward the goal; g = 40°·V, the sensor sector that holds the goal |
| 9 | I · cos(h_a − g) | the same when the goal is in range and in sight |
| 10 | c_a | reading (distance / R) along h_a, linearly interpolated between the two rays around it |
| 11 | [m_a · R < step] | the step would reach an obstacle around h_a (m_a = min of the rays within 40° of h_a) |
| 12 | [m_a · R < 2 · step] | an obstacle within two steps around h_a |
| 13 | cos(h_a − g) · (1 − f_11) | heads toward the goal along a free direction |
| 14 | min_i d_i | the nearest reading (state only: values, not choices) |

Features 11–12 are binary as the thesis suggests ("usually binary"); all lie in [−1, 1].
Update (eq. 5.6, Alg. 5.3 lines 8–10) with φ = r + δ Q(s', a') − Q(s, a):
W ← W + β · mean_{i trained} φ_i f(s_i, a_i), the semi-gradient step averaged over the robots
that trained this step (non-safe states), so β means the same for any number of robots.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.learners.common import train_fn
from jaxnav.learners.td import TDConfig, TDLearner
from jaxnav.types import ACTION_STEP_SIGN, ACTION_TURNS_DEG, NUM_ACTIONS, NUM_RAYS, RAY_SPACING_DEG

N_FEATURES = 15


@dataclass(frozen=True)
class LinearSarsaConfig(TDConfig):
    """Linear SARSA (Alg. 5.3): the TD fields; the features are fixed (module docstring)."""


def action_headings_deg() -> np.ndarray:
    """h_a: the direction each action moves, relative to the heading before it (degrees)."""
    return np.array([t if s > 0 else 180.0 + t for t, s in zip(ACTION_TURNS_DEG, ACTION_STEP_SIGN)])


def _bracketing_rays():
    """For each action, the two rays around h_a and the interpolation weight of the second."""
    h = np.mod(action_headings_deg(), 360.0)
    i0 = np.floor(h / RAY_SPACING_DEG).astype(int) % NUM_RAYS
    i1 = (i0 + 1) % NUM_RAYS
    t = (h - RAY_SPACING_DEG * i0) / RAY_SPACING_DEG
    return i0, i1, t.astype(np.float32)


def _rays_near_headings() -> np.ndarray:
    """[8, 9] mask: the rays within 40° (one ray spacing) of each action's heading h_a."""
    diff = np.abs((np.arange(NUM_RAYS)[None, :] * RAY_SPACING_DEG - action_headings_deg()[:, None] + 180.0)
                  % 360.0 - 180.0)
    return diff <= RAY_SPACING_DEG + 1e-6


def features(obs: jax.Array, step_over_range: float) -> jax.Array:
    """f(s, a) for every action: obs [..., 20] -> [..., 8, 15] (table in the module docstring)."""
    i0, i1, t = _bracketing_rays()
    d = obs[..., :NUM_RAYS]
    v = jnp.round(obs[..., NUM_RAYS] * (NUM_RAYS - 1))
    seen = obs[..., NUM_RAYS + 1]
    goal = jnp.deg2rad(v * RAY_SPACING_DEG)[..., None]  # [..., 1]
    align = jnp.cos(jnp.deg2rad(jnp.asarray(action_headings_deg(), jnp.float32)) - goal)  # [..., 8]
    clear = (1.0 - t) * d[..., i0] + t * d[..., i1]
    near = jnp.min(jnp.where(jnp.asarray(_rays_near_headings()), d[..., None, :], jnp.inf), axis=-1)
    block1 = (near < step_over_range).astype(jnp.float32)
    block2 = (near < 2.0 * step_over_range).astype(jnp.float32)
    shape = align.shape
    one_hot = jnp.broadcast_to(jnp.eye(NUM_ACTIONS, dtype=jnp.float32)[1:].T, shape + (NUM_ACTIONS - 1,))
    cols = [jnp.ones(shape), align, seen[..., None] * align, clear, block1, block2, align * (1.0 - block1),
            jnp.broadcast_to(jnp.min(d, axis=-1, keepdims=True), shape)]
    f = jnp.stack(cols, axis=-1)
    return jnp.concatenate([f[..., :1], one_hot, f[..., 1:]], axis=-1)


def linear_sarsa_update(w, f_sa, td, learn, beta):
    """Eq. 5.6 averaged over the trained robots: w [F], f_sa [N, F], td [N], learn [N] -> w [F]."""
    m = learn.astype(w.dtype)
    grad = jnp.sum((m * td)[:, None] * f_sa, axis=0) / jnp.maximum(jnp.sum(m), 1.0)
    return w + beta * grad


class LinearSarsa(TDLearner):
    """Linear SARSA (Alg. 5.3) for N parallel robots; the weights [15] are ``state.params``."""

    name = "linear_sarsa"
    on_policy = True

    def __init__(self, config: LinearSarsaConfig, env, env_params):
        super().__init__(config, env, env_params)
        self.step_over_range = float(self.env_params.step_length / self.env_params.max_range)

    def init_params(self, key):
        return jnp.zeros((N_FEATURES,), jnp.float32)  # Alg. 5.3 line 1

    def features(self, obs):
        return features(obs, self.step_over_range)

    def q_values(self, params, obs):
        return self.features(obs) @ params

    def update(self, params, obs, action, td, learn, beta):
        f_sa = jnp.take_along_axis(self.features(obs), action[:, None, None], axis=-2)[:, 0]
        return linear_sarsa_update(params, f_sa, td, learn, beta)


def train_py_defaults(**overrides) -> LinearSarsaConfig:
    """The configuration ``python train.py --algo linear_sarsa`` starts from (docs/DESIGN.md)."""
    base = dict(env="thesis-250", n_envs=1024, num_updates=3000, maps_refresh_every=1000, reward="sparse",
                progress_weight=0.1, gamma=0.9, exploration="epsilon", epsilon=0.2, epsilon_decay=0.9,
                epsilon_min=0.02, beta=0.05, beta_end=0.005)
    return LinearSarsaConfig(**{**base, **overrides})


def make_train(config: LinearSarsaConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (TDState, metrics per update step)`` of linear SARSA."""
    return train_fn(LinearSarsa(config, env, env_params))
