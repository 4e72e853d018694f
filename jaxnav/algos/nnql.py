"""Neural-network Q-learning, the thesis's learner (§5.3; Alg. 5.4 training, Alg. 5.5 navigation).

N robots on N different maps act in parallel and share one 20→8→8 sigmoid Q-network (eq. 5.9,
5.10, 5.17). Each update step: every robot acts (the safe-state rule in SS, the Boltzmann or
ε-greedy policy elsewhere), the transitions from non-safe states get the eq. 5.18 target scaled
to [0, 1] and go into the on-device replay store, and one (or more) SGD steps fit the network
on a batch drawn from everything stored ("gathering earlier values for combined training").
Everything is one jitted ``lax.scan``; ``jax.vmap(train)`` over keys gives independent runs.

Decisions the thesis leaves open (docs/DESIGN.md):
- Q scaling: the network's sigmoid output q ∈ (0, 1) stands for Q = 2q − 1 ∈ (−1, 1), the range
  of Table 5.1's rewards; targets are clipped to [−1, 1] and mapped back to [0, 1].
- Exploration decays per *round* (completed episodes / N robots), see ``exploration.decayed``.
- Truncated episodes bootstrap from ``info["final_observation"]``; WS/FS are terminal.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

import jaxnav
from jaxnav import exploration, replay


@dataclass(frozen=True)
class NNQLConfig:
    """NNQL hyper-parameters (defaults: thesis Table 5.3 where it gives one)."""

    env: str = "thesis-250"
    """env profile (jaxnav.make name or scene:PATH)"""
    backend: str = "raycast"
    """world backend: 'raycast' (exact 2-D, default) or 'mjx' (MuJoCo MJX physics)"""
    n_envs: int = 1024
    """robots (and maps) trained in parallel"""
    num_updates: int = 2000
    """update steps; each is one env step of every robot plus `updates_per_step` SGD steps"""
    hidden: int = 8
    """hidden width of the Q-network (thesis: 8)"""
    activation: Literal["sigmoid", "relu"] = "sigmoid"
    """hidden activation (thesis eq. 5.10: sigmoid)"""
    gamma: float = 0.99
    """discount δ of eq. 5.18 (Table 5.3)"""
    beta: float = 1.0
    """step β of the eq. 5.18 target update"""
    optimizer: Literal["sgd", "adam"] = "adam"
    """optax optimizer for the network fit"""
    lr: float = 1e-3
    """learning rate (Table 5.3), at the start"""
    lr_end: float = 1e-4
    """learning rate at the last update (linear decay from `lr`; = lr for a constant rate)"""
    batch_size: int = 512
    """transitions per SGD step, drawn from the replay store"""
    updates_per_step: int = 1
    """SGD steps per env step"""
    replay_capacity: int = 200_000
    """size of the on-device store (0 = online: train on the current step's transitions only)"""
    replay_targets: Literal["stored", "recomputed"] = "recomputed"
    """'stored': targets frozen at collection (Alg. 5.4 line 14); 'recomputed': from the current net"""
    exploration: Literal["boltzmann", "epsilon"] = "boltzmann"
    """action selection while training (eq. 5.15 or ε-greedy)"""
    temperature: float = 0.05
    """initial Boltzmann temperature T (Q scaled to [0, 1])"""
    temperature_decay: float = 0.85
    """T multiplier per round (completed episodes / n_envs)"""
    temperature_min: float = 0.02
    """floor of T (a floor too low lets the greedy policy drift late in training)"""
    epsilon: float = 1.0
    """initial ε (Table 5.3)"""
    epsilon_decay: float = 0.995
    """ε multiplier per round (Table 5.3)"""
    epsilon_min: float = 0.01
    """floor of ε (Table 5.3)"""
    safe_rule: bool = True
    """thesis §5.3.6: the goal-seeking rule drives in SS and those steps are not trained on"""
    target_network: bool = False
    """bootstrap from a periodically copied target network (DQN variant, ablation)"""
    target_update_every: int = 200
    """update steps between target-network copies"""
    double_q: bool = False
    """double Q-learning: online net picks a', target net values it (DQN variant)"""
    learning_starts: int = 2048
    """stored transitions before SGD starts"""
    maps_refresh_every: int = 0
    """update steps between redraws of all training maps (0 = keep the first maps)"""
    reward: Literal["thesis", "sparse"] = "thesis"
    """Table 5.1 ('thesis') or +1 goal / -1 collision ('sparse')"""
    progress_weight: float = 0.0
    """reward per step length of progress toward the goal, added to either reward"""

    def validate(self) -> "NNQLConfig":
        def need(ok, field, allowed):
            if not ok:
                raise ValueError(f"--{field.replace('_', '-')}={getattr(self, field)!r}: allowed values are {allowed}")
        need(self.activation in ("sigmoid", "relu"), "activation", "'sigmoid', 'relu'")
        need(self.optimizer in ("sgd", "adam"), "optimizer", "'sgd', 'adam'")
        need(self.replay_targets in ("stored", "recomputed"), "replay_targets", "'stored', 'recomputed'")
        need(self.exploration in ("boltzmann", "epsilon"), "exploration", "'boltzmann', 'epsilon'")
        need(self.reward in ("thesis", "sparse"), "reward", "'thesis', 'sparse'")
        need(self.progress_weight >= 0, "progress_weight", ">= 0")
        need(self.backend in jaxnav.BACKENDS, "backend", ", ".join(map(repr, jaxnav.BACKENDS)))
        need(self.n_envs >= 1, "n_envs", "integers >= 1")
        need(self.num_updates >= 1, "num_updates", "integers >= 1")
        need(self.hidden >= 1, "hidden", "integers >= 1")
        need(0.0 <= self.gamma < 1.0, "gamma", "[0, 1)")
        need(0.0 < self.beta <= 1.0, "beta", "(0, 1]")
        need(self.lr > 0, "lr", "> 0")
        need(self.lr_end > 0, "lr_end", "> 0")
        need(self.batch_size >= 1, "batch_size", "integers >= 1")
        need(self.updates_per_step >= 1, "updates_per_step", "integers >= 1")
        need(self.replay_capacity >= 0, "replay_capacity", "integers >= 0")
        need(self.target_update_every >= 1, "target_update_every", "integers >= 1")
        need(self.maps_refresh_every >= 0, "maps_refresh_every", "integers >= 0")
        return self


def train_py_defaults(**overrides) -> NNQLConfig:
    """The configuration ``python train.py`` runs with no arguments (benchmarks/nnql_learning.py
    measures it): sparse reward + progress (docs/DESIGN.md), larger batches and a map refresh,
    which kept the greedy policy steadier between checkpoints than the library defaults."""
    base = dict(env="thesis-250", n_envs=1024, num_updates=2500, batch_size=2048, maps_refresh_every=1000,
                reward="sparse", progress_weight=0.1)
    return NNQLConfig(**{**base, **overrides})


class QNetwork(nn.Module):
    """Eq. 5.9/5.10/5.17: 20 → hidden → 8, sigmoid output (Q scaled to [0, 1])."""

    hidden: int = 8
    activation: str = "sigmoid"

    @nn.compact
    def __call__(self, x):
        act = nn.sigmoid if self.activation == "sigmoid" else nn.relu
        x = act(nn.Dense(self.hidden)(x))
        return nn.sigmoid(nn.Dense(jaxnav.NUM_ACTIONS)(x))


def scale_q(q_true: jax.Array) -> jax.Array:
    """Q ∈ [−1, 1] -> network units [0, 1] (Alg. 5.4 line 13)."""
    return (jnp.clip(q_true, -1.0, 1.0) + 1.0) / 2.0


def unscale_q(q_net: jax.Array) -> jax.Array:
    """Network units [0, 1] -> Q ∈ [−1, 1]."""
    return 2.0 * q_net - 1.0


def q_target(q_sa: jax.Array, r_t: jax.Array, discount_t: jax.Array, q_next: jax.Array, beta: float) -> jax.Array:
    """Eq. 5.18 on one transition, in network units.

    Q̂(s, a) = Q(s, a) + β (r + δ max_a' Q(s', a') − Q(s, a)), with ``discount_t`` = δ·(1 − terminal),
    computed on unscaled Q and scaled back to [0, 1]. Args: q_sa [], r_t [], discount_t [], q_next [A].
    """
    q_sa_true = unscale_q(q_sa)
    y = r_t + discount_t * unscale_q(jnp.max(q_next, axis=-1))
    return scale_q(q_sa_true + beta * (y - q_sa_true))


@struct.dataclass
class RunnerState:
    params: Any
    target_params: Any
    opt_state: Any
    env_state: jaxnav.EnvState  # batched [N]
    obs: jax.Array  # [N, 20]
    buffer: replay.Replay
    key: jax.Array
    t: jax.Array  # update steps done
    episodes: jax.Array  # completed episodes, all robots
    ep_return: jax.Array  # [N] running return of each robot's episode


class NNQL:
    """The NNQL learner: ``init(key)``, ``run(state, n)`` (n update steps), ``refresh_maps``."""

    name = "nnql"

    def __init__(self, config: NNQLConfig, env_overrides: dict | None = None):
        self.config = config.validate()
        overrides = dict(reward=config.reward, progress_weight=config.progress_weight, **(env_overrides or {}))
        self.env, self.env_params = jaxnav.make(config.env, backend=config.backend, **overrides)
        if not config.safe_rule:
            self.env_params = self.env_params.replace(safe_rule=False)
        self.net = QNetwork(config.hidden, config.activation)
        # Linear decay from lr to lr_end over the run (per SGD step): the greedy policy of a
        # constant-rate run keeps flipping between checkpoints; a decaying rate lets it settle.
        lr = optax.linear_schedule(config.lr, config.lr_end, config.num_updates * config.updates_per_step)
        self.tx = optax.adam(lr) if config.optimizer == "adam" else optax.sgd(lr)

    # -- pieces -----------------------------------------------------------------------------
    def q_values(self, params, obs):
        return self.net.apply(params, obs)

    def act(self, params, obs, env_state, key=None, explore=None):
        """Alg. 5.4 line 10 (``key`` given: explore) or Alg. 5.5 line 11 (greedy), then the safe rule."""
        q = self.q_values(params, obs)
        if key is None:
            a = exploration.greedy(q)
        elif self.config.exploration == "boltzmann":
            a = exploration.boltzmann(key, q, explore)
        else:
            a = exploration.epsilon_greedy(key, q, explore)
        return jax.vmap(self.env.apply_safe_rule, in_axes=(0, 0, None))(env_state, a, self.env_params)

    def exploration_value(self, episodes):
        c = self.config
        rounds = episodes.astype(jnp.float32) / c.n_envs
        if c.exploration == "boltzmann":
            return exploration.decayed(c.temperature, c.temperature_decay, c.temperature_min, rounds)
        return exploration.decayed(c.epsilon, c.epsilon_decay, c.epsilon_min, rounds)

    def reset_envs(self, key):
        keys = jax.random.split(key, self.config.n_envs)
        return jax.vmap(self.env.reset, in_axes=(0, None))(keys, self.env_params)

    def init(self, key: jax.Array) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        params = self.net.init(k_net, jnp.zeros((1, jaxnav.OBS_SIZE)))
        obs, env_state = self.reset_envs(k_env)
        cap = max(self.config.replay_capacity, 1)
        return RunnerState(params=params, target_params=params, opt_state=self.tx.init(params), env_state=env_state,
                           obs=obs, buffer=replay.init(cap, jaxnav.OBS_SIZE), key=k_run, t=jnp.int32(0),
                           episodes=jnp.int32(0), ep_return=jnp.zeros((self.config.n_envs,), jnp.float32))

    def refresh_maps(self, rs: RunnerState) -> RunnerState:
        """New maps for every robot (episodes in flight are cut; no transition spans the cut)."""
        key, k_env = jax.random.split(rs.key)
        obs, env_state = self.reset_envs(k_env)
        return rs.replace(env_state=env_state, obs=obs, key=key, ep_return=jnp.zeros_like(rs.ep_return))

    def _targets(self, params, target_params, reward, done, next_obs, q_sa):
        c = self.config
        boot = target_params if c.target_network else params
        q_next = self.q_values(boot, next_obs)
        if c.double_q:
            a_star = jnp.argmax(self.q_values(params, next_obs), axis=-1)
            q_next = jnp.take_along_axis(q_next, a_star[:, None], axis=-1)
        return jax.vmap(q_target, in_axes=(0, 0, 0, 0, None))(q_sa, reward, c.gamma * (1.0 - done), q_next, c.beta)

    def _loss(self, params, target_params, batch):
        q = self.q_values(params, batch.obs)
        q_sa = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
        if self.config.replay_targets == "stored":
            y = batch.target
        else:
            y = self._targets(params, target_params, batch.reward, batch.done, batch.next_obs, q_sa)
        y = jax.lax.stop_gradient(y)
        return jnp.mean((q_sa - y) ** 2)

    def step(self, rs: RunnerState, _=None):
        """One update step of Alg. 5.4 for all robots. Returns (state, per-step metrics)."""
        c = self.config
        key, k_act, k_env, k_sgd = jax.random.split(rs.key, 4)
        explore = self.exploration_value(rs.episodes)
        safe = jax.vmap(self.env.is_safe, in_axes=(0, None))(rs.env_state, self.env_params)
        action = self.act(rs.params, rs.obs, rs.env_state, k_act, explore)
        keys = jax.random.split(k_env, c.n_envs)
        obs, env_state, reward, term, trunc, info = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(
            keys, rs.env_state, action, self.env_params)
        next_obs = info["final_observation"]
        q = self.q_values(rs.params, rs.obs)
        q_sa = jnp.take_along_axis(q, action[:, None], axis=-1)[:, 0]
        done_f = term.astype(jnp.float32)
        target = self._targets(rs.params, rs.target_params, reward, done_f, next_obs, q_sa)
        learn = ~safe
        items = dict(obs=rs.obs, action=action, target=target, reward=reward, next_obs=next_obs, done=done_f)
        if c.replay_capacity > 0:
            buf = replay.add(rs.buffer, learn, **items)
            ready = buf.count >= c.learning_starts
        else:  # online single-step updates: fit this step's transitions only
            buf = rs.buffer
            ready = jnp.any(learn)

        def sgd(carry, k):
            params, opt_state = carry
            if c.replay_capacity > 0:
                batch, _ = replay.sample(buf, k, c.batch_size)
                loss_fn = lambda p: self._loss(p, rs.target_params, batch)
            else:
                batch = replay.Replay(**items, ptr=jnp.int32(0), count=jnp.int32(0))
                w = learn.astype(jnp.float32)

                def loss_fn(p):
                    qq = self.q_values(p, batch.obs)
                    qa = jnp.take_along_axis(qq, batch.action[:, None], axis=-1)[:, 0]
                    y = batch.target if c.replay_targets == "stored" else jax.lax.stop_gradient(
                        self._targets(p, rs.target_params, batch.reward, batch.done, batch.next_obs, qa))
                    return jnp.sum(w * (qa - y) ** 2) / jnp.maximum(jnp.sum(w), 1.0)
            loss, grads = jax.value_and_grad(loss_fn)(params)
            updates, new_opt = self.tx.update(grads, opt_state, params)
            new_params = optax.apply_updates(params, updates)
            keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ready, a, b), new, old)
            return (keep(new_params, params), keep(new_opt, opt_state)), loss

        (params, opt_state), losses = jax.lax.scan(sgd, (rs.params, rs.opt_state), jax.random.split(k_sgd, c.updates_per_step))
        t = rs.t + 1
        if c.target_network:
            target_params = jax.tree.map(lambda a, b: jnp.where(t % c.target_update_every == 0, a, b), params, rs.target_params)
        else:
            target_params = rs.target_params
        done = term | trunc
        ep_ret = rs.ep_return + reward
        metrics = {
            "episodes": jnp.sum(done), "successes": jnp.sum(info["success"]), "collisions": jnp.sum(info["collision"]),
            "timeouts": jnp.sum(info["timeout"]), "return_sum": jnp.sum(jnp.where(done, ep_ret, 0.0)),
            "reward": jnp.mean(reward), "loss": jnp.mean(losses) * ready, "explore": explore,
            "safe_fraction": jnp.mean(safe),
        }
        rs = rs.replace(params=params, target_params=target_params, opt_state=opt_state, env_state=env_state, obs=obs,
                        buffer=buf, key=key, t=t, episodes=rs.episodes + jnp.sum(done),
                        ep_return=jnp.where(done, 0.0, ep_ret))
        return rs, metrics

    def run(self, rs: RunnerState, n: int):
        """``n`` update steps in one ``lax.scan`` (the driver jits this per chunk)."""
        return jax.lax.scan(self.step, rs, None, length=n)

    def policy(self, params):
        """Alg. 5.5 greedy navigation policy ``(obs [N,20], env_state [N]) -> actions [N]``."""
        return lambda obs, env_state: self.act(params, obs, env_state)


def make_train(config: NNQLConfig, env_overrides: dict | None = None):
    """PureJaxRL-style ``train(key) -> (RunnerState, metrics per update step)``.

    Map refreshes (``maps_refresh_every``) split the scan into chunks, exactly as ``train.py``
    runs it, so a driver run and ``train(key)`` agree.
    """
    algo = NNQL(config, env_overrides)

    def train(key):
        rs = algo.init(key)
        return run_chunks(algo, rs, config.num_updates)

    return train


def chunk_plan(config: NNQLConfig, start: int, n: int, chunk: int) -> list[tuple[int, bool]]:
    """Chunks ``(length, refresh_before)`` covering update steps [start, start + n).

    Chunks end at every map refresh and every ``chunk`` steps, so the sequence of operations is
    the same however a run is cut into pieces (interrupt + resume = uninterrupted).
    """
    plan, t, end = [], start, start + n
    r = config.maps_refresh_every
    while t < end:
        nxt = min(end, (t // chunk + 1) * chunk)
        if r:
            nxt = min(nxt, (t // r + 1) * r)
        plan.append((nxt - t, bool(r) and t > 0 and t % r == 0))
        t = nxt
    return plan


def run_chunks(algo: NNQL, rs: RunnerState, n: int, chunk: int | None = None):
    """``n`` update steps from ``rs`` (traceable: the chunk plan is static)."""
    chunk = chunk or max(n, 1)
    start = 0  # traced callers start at 0; the driver passes explicit plans
    outs = []
    for length, refresh in chunk_plan(algo.config, start, n, chunk):
        if refresh:
            rs = algo.refresh_maps(rs)
        rs, m = algo.run(rs, length)
        outs.append(m)
    metrics = jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)
    return rs, metrics
