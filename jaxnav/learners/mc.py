"""First-visit Monte Carlo control (thesis §4.4.2; Sutton & Barto 2018 §5.3-5.4) for N parallel robots.

Q(s, a) is learned from complete episodes: "by aggregating sample returns ... one can determine
the state-action quantity for a particular state-action pairing by aggregating all of the values
obtained whenever one begins at that point" (§4.4.2). The state is the tabular learners'
discretization (``tabular.discretize``: 6 ray sectors × V × I), the table [S, 8] lives on the
device, acting is ε-greedy with the tabular learners' schedule and the safe-state rule (§5.3.6).

Every robot keeps a fixed-length episode buffer [T] (T = the env's ``max_steps``, the longest an
episode can be) inside the jitted ``lax.scan`` training loop. Each update step writes, at the
robot's episode time t, the table entry e_t = s_t · 8 + a_t (−1 for a safe-state step, which the
rule drove and which is not trained on, as in the TD learners), the reward r_t and the first-visit
flag f_t = [e_t ∉ {e_0, …, e_{t−1}}] (``record``). When episodes end, the finished robots'
buffers get their returns by a reverse scan (``discounted_returns``),

    G_t = r_t + δ G_{t+1},   G_L = 0   (L = the episode length),

and every first visit moves its entry toward its return, all robots at once with the tabular
learners' deterministic mean over robots on the same entry (``tabular.apply_mean_td``):

    Q[e] ← Q[e] + β · mean_{(i, t): e_{i,t} = e, f_{i,t}} (G_{i,t} − Q[e]),

β decaying linearly from ``beta`` to ``beta_end`` (a constant-α MC: the sample average of
Returns(s, a) is the special case β = 1/n, which never forgets the first, random-policy returns).

Decisions (the thesis gives none of them):
- Safe-state steps add their rewards to the returns of the steps before them but are not
  trained on and do not count as visits.
- A truncated episode (``max_steps``) is returned as it stands: no bootstrap (Monte Carlo uses
  no Q estimate of the state where the episode was cut).
- At most ``episode_slots`` finished episodes are learned from per update step (the first robots
  in index order); the others are dropped and counted in ``MCState.dropped``. 0 = every robot
  (exact, but the mean update then sorts N·T items at every step where an episode ends).
- A map refresh (``maps_refresh_every``) cuts the episodes in flight: they are never learned from.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.types import NUM_ACTIONS, EnvState
from jaxnav.checks import require_option as need
from jaxnav.learners.common import ParallelEnvs, train_fn
from jaxnav.learners.tabular import QLearning, TabularConfig, apply_mean_td, qlearning_defaults


@dataclass(frozen=True)
class MCConfig(TabularConfig):
    """First-visit MC control: the tabular fields (discretization, β schedule, ε-greedy) plus the episode slots."""

    episode_slots: int = 64
    """finished episodes learned from per update step (0 = all robots); more are dropped and counted"""

    def validate(self):
        super().validate()
        need(self, self.episode_slots >= 0, "episode_slots", "integers >= 0 (0 = every robot)")
        return self


@struct.dataclass
class EpisodeBuffer:
    """One episode per robot, written at the robot's episode time t (entries beyond t are stale)."""

    entry: jax.Array  # int32 [N, T]: s_t · A + a_t, −1 = not trained on (safe state)
    reward: jax.Array  # float32 [N, T]: r_t
    first: jax.Array  # bool [N, T]: f_t, the first visit of e_t in the episode


def empty_buffer(n: int, length: int) -> EpisodeBuffer:
    return EpisodeBuffer(entry=jnp.full((n, length), -1, jnp.int32), reward=jnp.zeros((n, length), jnp.float32),
                         first=jnp.zeros((n, length), bool))


def record(buf: EpisodeBuffer, t: jax.Array, entry: jax.Array, reward: jax.Array) -> EpisodeBuffer:
    """Write step t [N] of every robot: its entry [N] (−1: not trained), reward [N] and first-visit flag,
    f_t = entry ≥ 0 and entry ∉ buf.entry[:t] (the earlier steps of this episode)."""
    n, length = buf.entry.shape
    earlier = jnp.arange(length)[None, :] < t[:, None]
    seen = jnp.any(earlier & (buf.entry == entry[:, None]), axis=1)
    first = (entry >= 0) & ~seen
    rows, col = jnp.arange(n), jnp.minimum(t, length - 1)
    return EpisodeBuffer(entry=buf.entry.at[rows, col].set(entry), reward=buf.reward.at[rows, col].set(reward),
                         first=buf.first.at[rows, col].set(first))


def discounted_returns(reward: jax.Array, length: jax.Array, gamma) -> jax.Array:
    """G_t = r_t + δ G_{t+1} for t < length (G_length = 0), 0 beyond: a reverse ``lax.scan`` over time.

    reward [..., T], length [...] -> G [..., T].
    """
    live = jnp.arange(reward.shape[-1]) < length[..., None]
    r = jnp.moveaxis(jnp.where(live, reward, 0.0), -1, 0)

    def back(g, r_t):
        g = r_t + gamma * g
        return g, g

    _, g = jax.lax.scan(back, jnp.zeros(r.shape[1:], r.dtype), r, reverse=True, unroll=8)
    return jnp.where(live, jnp.moveaxis(g, 0, -1), 0.0)


def first_visit_update(table: jax.Array, buf: EpisodeBuffer, length: jax.Array, gamma, beta):
    """The MC update from the episodes in ``buf`` (rows with ``length`` > 0; length 0 = no episode).

    Returns (table, G [K, T], mask [K, T] of the first visits that trained, sum of (G − Q)² over them).
    """
    n_a = table.shape[1]
    g = discounted_returns(buf.reward, length, gamma)
    mask = buf.first & (jnp.arange(buf.entry.shape[1])[None, :] < length[:, None])
    e = jnp.where(mask, buf.entry, 0).reshape(-1)
    err = g.reshape(-1) - table.reshape(-1)[e]
    m = mask.reshape(-1)
    table = apply_mean_td(table, e // n_a, e % n_a, err, m, beta)
    return table, g, mask, jnp.sum(jnp.where(m, err ** 2, 0.0))


@struct.dataclass
class MCState:
    params: jax.Array  # the table [S, A]
    env_state: EnvState  # batched [N]
    obs: jax.Array  # [N, 20]
    buffer: EpisodeBuffer  # [N, T]
    key: jax.Array
    t: jax.Array  # update steps done
    episodes: jax.Array  # completed episodes, all robots
    ep_return: jax.Array  # [N] running return of each robot's episode
    dropped: jax.Array  # finished episodes not learned from (more than episode_slots at one step)


class MonteCarlo(QLearning):
    """First-visit MC control (module docstring); table, discretization and acting are ``QLearning``'s."""

    name = "mc"
    batched_fields = ("env_state", "obs", "ep_return", "buffer")  # per-robot leaves (jaxnav/run/sharding.py)

    def __init__(self, config: MCConfig, env, env_params):
        super().__init__(config, env, env_params)
        self.horizon = int(self.env_params.max_steps)
        n = config.n_envs
        self.slots = n if config.episode_slots == 0 else min(config.episode_slots, n)

    def init(self, key: jax.Array) -> MCState:
        k_par, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = self.reset_envs(k_env)
        n = self.config.n_envs
        return MCState(params=self.init_params(k_par), env_state=env_state, obs=obs,
                       buffer=empty_buffer(n, self.horizon), key=k_run, t=jnp.int32(0), episodes=jnp.int32(0),
                       ep_return=jnp.zeros((n,), jnp.float32), dropped=jnp.int32(0))

    def refresh_maps(self, rs: MCState) -> MCState:
        """New maps (``ParallelEnvs.refresh_maps``, not the TD learners': MC carries no next action).
        Episode times restart at 0, so the buffers' old entries are overwritten before they are read."""
        return ParallelEnvs.refresh_maps(self, rs)

    def learn_episodes(self, table, buf: EpisodeBuffer, done, t_end, beta):
        """The update from the episodes that ended this step (``done`` [N], length ``t_end + 1``),
        at most ``self.slots`` of them. Returns (table, sum of squared errors, items trained, dropped)."""
        n_done = jnp.sum(done)
        idx = jnp.nonzero(done, size=self.slots, fill_value=0)[0]
        ok = jnp.arange(self.slots) < n_done
        part = jax.tree.map(lambda x: x[idx], buf)
        length = jnp.where(ok, t_end[idx] + 1, 0)
        table, _, mask, sq = first_visit_update(table, part, length, self.config.gamma, beta)
        return table, sq, jnp.sum(mask), jnp.maximum(n_done - self.slots, 0)

    def step(self, rs: MCState, _=None):
        """One update step for all robots: act, record, and learn from the episodes that ended."""
        key, k_act, k_env = jax.random.split(rs.key, 3)
        explore = self.exploration_value(rs.episodes)
        safe = self.is_safe(rs.env_state)
        action = self.act(rs.params, rs.obs, rs.env_state, k_act, explore)
        obs, env_state, reward, term, trunc, info = self.step_envs(k_env, rs.env_state, action)
        done = term | trunc
        t_now = rs.env_state.time  # this transition's index in its episode
        entry = jnp.where(safe, -1, self.states(rs.obs) * NUM_ACTIONS + action)
        buf = record(rs.buffer, t_now, entry, reward)
        beta = self.step_size(rs.t)
        no_update = lambda tbl: (tbl, jnp.float32(0.0), jnp.int32(0), jnp.int32(0))
        params, sq, n_items, dropped = jax.lax.cond(
            jnp.any(done), lambda tbl: self.learn_episodes(tbl, buf, done, t_now, beta), no_update, rs.params)
        loss = sq / jnp.maximum(n_items, 1).astype(jnp.float32)  # mean squared (G − Q) of the first visits trained
        metrics, episodes, ep_return = self.episode_metrics(rs, reward, term, trunc, info, loss, explore, safe)
        rs = rs.replace(params=params, env_state=env_state, obs=obs, buffer=buf, key=key, t=rs.t + 1,
                        episodes=episodes, ep_return=ep_return, dropped=rs.dropped + dropped)
        return rs, metrics


def train_py_defaults(**overrides) -> MCConfig:
    """The configuration ``python train.py --algo mc`` starts from: the tabular learners' (``qlearning_defaults``:
    thesis-250, 1024 robots, 3000 updates, ε-greedy 0.1 × 0.8 per round down to 0.01, β 0.2 → 0.02)."""
    base = {f: getattr(qlearning_defaults(), f) for f in TabularConfig.__dataclass_fields__}
    return MCConfig(**{**base, **overrides})


def make_train(config: MCConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (MCState, metrics per update step)`` of first-visit MC control."""
    return train_fn(MonteCarlo(config, env, env_params))
