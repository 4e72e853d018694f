"""One-step TD control for N parallel robots: the loop of Alg. 5.1 (Q-learning), 5.2 (SARSA) and
5.3 (linear SARSA), with the representation of Q left to a subclass.

Every update step, all N robots (on N maps) act at once, then every non-safe transition gives
the TD error of its algorithm, computed with the Q of the step's start (one Jacobi sweep over
the batch),

    φ_i = r_i + δ (1 − terminal_i) Q(s'_i, a'_i) − Q(s_i, a_i),
    a'_i = argmax_b Q(s'_i, b)                       (Q-learning, eq. 5.1)
    a'_i = the behaviour policy's action at s'_i      (SARSA, eq. 5.2 / 5.6; carried to the next step),

and the subclass applies the errors of all robots in one update (``update``): the tabular learners
average the errors that land on the same table entry (``tabular.apply_mean_td``), linear SARSA
averages the eq. 5.6 gradient steps. The step size β decays linearly from ``beta`` to
``beta_end`` over the run.

Decisions (docs/DESIGN.md "Classical learners"):
- Safe-state rule as NNQL: in SS the goal-seeking rule acts and the transition is not trained on.
  SARSA's a' is the action the robot will *execute* at s' (the rule's action where s' is SS), so
  the bootstrap follows the behaviour policy actually run.
- Truncation bootstraps from ``info["final_observation"]`` (WS/FS are terminal). The robot's
  pre-reset state is gone after auto-reset, so SARSA's a' at a truncated s' is the exploring
  policy's action without the safe-state rule.
- Exploration decays per round (completed episodes / N), as NNQL's (``exploration.decayed``).
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.sensors import require_thesis_rays
from jaxnav.types import EnvState
from jaxnav.checks import require_option as need
from jaxnav.learners.common import LearnerConfig, ParallelEnvs


@dataclass(frozen=True)
class TDConfig(LearnerConfig):
    """Fields of the one-step TD learners on top of ``LearnerConfig``."""

    beta: float = 0.1
    """step size β of eq. 5.1/5.2/5.6 at the start (α in Sutton & Barto)"""
    beta_end: float = 0.1
    """step size at the last update (linear decay from `beta`; = beta for a constant step)"""

    def validate(self):
        self.validate_common()
        need(self, self.beta > 0, "beta", "> 0")
        need(self, self.beta_end > 0, "beta_end", "> 0")
        return self


def qlearning_td(q_sa, reward, discount, q_next):
    """Eq. 5.1 TD error r + δ max_b Q(s', b) − Q(s, a); ``discount`` = δ (1 − terminal). q_next [..., A]."""
    return reward + discount * jnp.max(q_next, axis=-1) - q_sa


def sarsa_td(q_sa, reward, discount, q_next, a_next):
    """Eq. 5.2/5.6 TD error r + δ Q(s', a') − Q(s, a); ``discount`` = δ (1 − terminal). q_next [..., A]."""
    return reward + discount * jnp.take_along_axis(q_next, a_next[..., None], axis=-1)[..., 0] - q_sa


@struct.dataclass
class TDState:
    params: jax.Array  # the table [S, A] or the weights [F]
    env_state: EnvState  # batched [N]
    obs: jax.Array  # [N, 20]
    action: jax.Array  # int32 [N]: the action each robot executes next (SARSA's carried a'; Q-learning ignores it)
    key: jax.Array
    t: jax.Array  # update steps done
    episodes: jax.Array  # completed episodes, all robots
    ep_return: jax.Array  # [N] running return of each robot's episode


class TDLearner(ParallelEnvs):
    """Batched one-step TD control. Subclasses set ``on_policy`` and define ``init_params(key)``,
    ``q_values(params, obs [N, 20]) -> [N, A]`` and ``update(params, obs, action, td, learn, beta)``."""

    name = "td"
    on_policy = False  # True: bootstrap from the behaviour policy's a' (SARSA)
    batched_fields = ("env_state", "obs", "action", "ep_return")  # per-robot leaves (jaxnav/run/sharding.py)

    def __init__(self, config: TDConfig, env, env_params):
        self._bind(config, env, env_params)
        require_thesis_rays(self.env_params, f"the {self.name} learner (its state features)")

    def step_size(self, t):
        """β at update ``t``: linear from ``beta`` to ``beta_end`` over ``num_updates``."""
        c = self.config
        frac = jnp.minimum(t.astype(jnp.float32) / max(c.num_updates - 1, 1), 1.0)
        return c.beta + (c.beta_end - c.beta) * frac

    def init(self, key: jax.Array) -> TDState:
        k_par, k_env, k_act, k_run = jax.random.split(key, 4)
        params = self.init_params(k_par)
        obs, env_state = self.reset_envs(k_env)
        action = self.act(params, obs, env_state, k_act, self.exploration_value(jnp.int32(0)))
        return TDState(params=params, env_state=env_state, obs=obs, action=action, key=k_run, t=jnp.int32(0),
                       episodes=jnp.int32(0), ep_return=jnp.zeros((self.config.n_envs,), jnp.float32))

    def refresh_maps(self, rs: TDState) -> TDState:
        """New maps for every robot, and a new first action on them (SARSA's carried a')."""
        rs = super().refresh_maps(rs)
        key, k_act = jax.random.split(rs.key)
        action = self.act(rs.params, rs.obs, rs.env_state, k_act, self.exploration_value(rs.episodes))
        return rs.replace(key=key, action=action)

    def td_errors(self, params, obs, action, reward, term, trunc, next_obs, obs_after, env_after, key, explore_next):
        """Eq. 5.1/5.2 TD errors [N] and the action each robot executes next [N].

        ``next_obs`` is s' (``info["final_observation"]``); ``obs_after``/``env_after`` are the
        observation and state after auto-reset (= s' unless the episode ended).
        """
        c = self.config
        q_sa = jnp.take_along_axis(self.q_values(params, obs), action[:, None], axis=-1)[:, 0]
        q_next = self.q_values(params, next_obs)
        discount = c.gamma * (1.0 - term.astype(jnp.float32))
        if self.on_policy:
            done = term | trunc
            k_fin, k_new = jax.random.split(key)
            a_fin = self.choose(q_next, k_fin, explore_next)  # the behaviour policy's choice at s'
            a_new = self.choose(self.q_values(params, obs_after), k_new, explore_next)  # at a restart
            next_action = self.safe_rule(env_after, jnp.where(done, a_new, a_fin), obs_after)
            td = sarsa_td(q_sa, reward, discount, q_next, jnp.where(done, a_fin, next_action))
        else:  # Q-learning picks its next action at the next step, with the updated Q
            next_action = action
            td = qlearning_td(q_sa, reward, discount, q_next)
        return td, next_action

    def step(self, rs: TDState, _=None):
        """One update step for all robots. Returns (state, per-step metrics)."""
        key, k_act, k_env, k_next = jax.random.split(rs.key, 4)
        explore = self.exploration_value(rs.episodes)
        safe = self.is_safe(rs.env_state)
        if self.on_policy:  # Alg. 5.2/5.3: a was chosen at the previous step (line 7) and is executed now
            action = rs.action
        else:  # Alg. 5.1 line 5: a from s with the current Q
            action = self.act(rs.params, rs.obs, rs.env_state, k_act, explore)
        obs, env_state, reward, term, trunc, info = self.step_envs(k_env, rs.env_state, action)
        done = term | trunc
        explore_next = self.exploration_value(rs.episodes + jnp.sum(done))
        td, next_action = self.td_errors(rs.params, rs.obs, action, reward, term, trunc, info["final_observation"],
                                         obs, env_state, k_next, explore_next)
        learn = ~safe
        params = self.update(rs.params, rs.obs, action, td, learn, self.step_size(rs.t))
        w = learn.astype(jnp.float32)
        loss = jnp.sum(w * td ** 2) / jnp.maximum(jnp.sum(w), 1.0)  # mean squared TD error of the trained robots
        metrics, episodes, ep_return = self.episode_metrics(rs, reward, term, trunc, info, loss, explore, safe)
        rs = rs.replace(params=params, env_state=env_state, obs=obs, action=next_action, key=key, t=rs.t + 1,
                        episodes=episodes, ep_return=ep_return)
        return rs, metrics

