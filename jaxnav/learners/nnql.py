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

Thesis options (issue 19): ``hidden=(8, 8)`` (``--nnql.hidden 8,8``) is eq. 5.8's two hidden layers;
``b_instinct`` makes B the instinct of L1027, not learned, firing only when no forward step is safe.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Literal, Optional, Tuple, Union

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxnav.sensors import require_thesis_rays
from jaxnav.types import ACTION_B, ACTION_NAMES, FORWARD_ACTIONS, NUM_ACTIONS, NUM_RAYS, EnvState
from jaxnav import replay, world
from jaxnav.checks import require_option as need
from jaxnav.learners.common import LearnerConfig, ParallelEnvs, train_fn


def hidden_layers(hidden) -> tuple:
    """The hidden-layer widths of ``NNQLConfig.hidden`` as a tuple: an int h is one layer ``(h,)``."""
    return (hidden,) if isinstance(hidden, int) else tuple(hidden)


def _hidden_ok(hidden) -> bool:
    ints = hidden_layers(hidden) if isinstance(hidden, (int, tuple, list)) else ()
    return (not isinstance(hidden, bool) and len(ints) >= 1
            and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in ints))


def parse_hidden(tokens: list) -> Union[int, Tuple[int, ...]]:
    """``--nnql.hidden`` tokens -> an int (one value) or a tuple (several): ``8``, ``8 8`` and ``8,8``
    all parse (commas and spaces both separate); an empty value gives ``()``, refused by ``validate``."""
    vals = tuple(int(p) for t in tokens for p in re.split(r"[,\s]+", str(t).strip()) if p)
    return vals[0] if len(vals) == 1 else vals


# The type of ``NNQLConfig.hidden``: one width or one per hidden layer. On the command line
# (``train.py``'s tyro registry, which uses ``parse_hidden``) ``8``, ``8 8`` and ``8,8`` all parse.
HiddenLayers = Union[int, Tuple[int, ...]]


@dataclass(frozen=True)
class NNQLConfig(LearnerConfig):
    """NNQL hyper-parameters (defaults: thesis Table 5.3 where it gives one); the shared fields
    (env, robots, discount, exploration schedule, safe rule, reward) are ``common.LearnerConfig``'s."""

    temperature: float = 0.05
    """initial Boltzmann temperature T (Q scaled to [0, 1])"""
    temperature_min: float = 0.02
    """floor of T (a floor too low lets the greedy policy drift late in training)"""
    hidden: HiddenLayers = 8
    """hidden layer width(s) of the Q-network: an int for one hidden layer (thesis eq. 5.9/5.17: 8), or one
    width per hidden layer (eq. 5.8 has two: ``--nnql.hidden 8,8`` or ``--nnql.hidden 8 8``; in Python
    ``hidden=(8, 8)``); every width an integer >= 1. A list (config.json) is read as a tuple"""
    obs_layout: Literal["thesis20", "thesis16"] = "thesis20"
    """network inputs: all 20 values of eq. 5.13, or the thesis's stated 16 (wall flags of the 5 front rays only)"""
    action_set: Literal["all8", "five"] = "all8"
    """network outputs: the 8 actions of eq. 5.12, or eq. 5.17's five (F, L30, L60, R30, R60)"""
    activation: Literal["sigmoid", "relu"] = "sigmoid"
    """hidden activation (thesis eq. 5.10: sigmoid)"""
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
    target_network: bool = False
    """bootstrap from a periodically copied target network (DQN variant, ablation)"""
    target_update_every: int = 200
    """update steps between target-network copies"""
    double_q: bool = False
    """double Q-learning: online net picks a', target net values it (DQN variant)"""
    learning_starts: int = 2048
    """stored transitions before SGD starts"""
    demos: Optional[str] = None
    """demonstrations (.npz of jaxnav.demos) pre-filling the replay store (None: learn from scratch)"""
    demo_ratio: float = 0.25
    """with demos: fraction of every SGD batch drawn from the demonstrations (the rest from own data)"""
    demo_margin: float = 0.0
    """with demos: DQfD large-margin l on expert actions, in network units (0 = no margin term)"""
    demo_margin_weight: float = 1.0
    """with demos: weight of the large-margin loss"""
    b_instinct: bool = False
    """B as an "instinct" (thesis L1027, §5.3.2: reversing "is only carried out when a robot has no alternate
    route ... this activity has not been taken seriously in the autonomous learning processes"): the policy
    (greedy and exploring) chooses among the network's forward actions only (B's Q-value is ignored), and B
    replaces its choice when none of those forward actions is safe by the robot's own rays (``step_safe``);
    B steps are not trained on. Then the safe-state rule as always"""

    def __post_init__(self):
        if isinstance(self.hidden, list):  # config.json stores a tuple as a list
            object.__setattr__(self, "hidden", tuple(self.hidden))

    def validate(self) -> "NNQLConfig":
        self.validate_common()
        need(self, self.obs_layout in ("thesis20", "thesis16"), "obs_layout", "'thesis20', 'thesis16'")
        need(self, self.action_set in ("all8", "five"), "action_set", "'all8', 'five'")
        need(self, self.activation in ("sigmoid", "relu"), "activation", "'sigmoid', 'relu'")
        need(self, self.optimizer in ("sgd", "adam"), "optimizer", "'sgd', 'adam'")
        need(self, self.replay_targets in ("stored", "recomputed"), "replay_targets", "'stored', 'recomputed'")
        need(self, _hidden_ok(self.hidden), "hidden",
             "an integer >= 1 or a non-empty tuple of integers >= 1 (one hidden layer each, e.g. 8,8)")
        need(self, 0.0 < self.beta <= 1.0, "beta", "(0, 1]")
        need(self, self.lr > 0, "lr", "> 0")
        need(self, self.lr_end > 0, "lr_end", "> 0")
        need(self, self.batch_size >= 1, "batch_size", "integers >= 1")
        need(self, self.updates_per_step >= 1, "updates_per_step", "integers >= 1")
        need(self, self.replay_capacity >= 0, "replay_capacity", "integers >= 0")
        need(self, self.target_update_every >= 1, "target_update_every", "integers >= 1")
        need(self, 0.0 <= self.demo_ratio <= 1.0, "demo_ratio", "[0, 1]")
        need(self, self.demo_margin >= 0.0, "demo_margin", ">= 0")
        need(self, self.demo_margin_weight >= 0.0, "demo_margin_weight", ">= 0")
        if self.demos is not None:
            need(self, str(self.demos).endswith(".npz"), "demos", "None or a path to an .npz file")
            need(self, self.replay_capacity > 0, "replay_capacity", "integers >= 1 with --demos (a replay store)")
            need(self, self.action_set == "all8", "action_set", "'all8' with --demos (demonstrators use all 8)")
        else:
            need(self, self.demo_margin == 0.0, "demo_margin", "0 without --demos")
        return self


# The thesis's reactive navigator as ``python train.py --preset reactive`` runs it (the ablations,
# benchmarks/nnql_learning.py and the baselines measure it): sparse reward + progress
# (docs/DESIGN.md), larger batches and a map refresh, which kept the greedy policy steadier between
# checkpoints than the library defaults, and 64 hidden units: with the thesis's 8, 2 of 5 seeds
# ended below 80% held-out success, with 64 all 5 reached 94.7-99.3%
# (benchmarks/results/ablations_hidden8base_gpu-h100.md). ``--nnql.hidden 8`` is the thesis net.
REACTIVE = dict(env="thesis-250", obs="reactive", n_envs=1024, num_updates=2500, batch_size=2048,
                maps_refresh_every=1000, reward="sparse", progress_weight=0.1, hidden=64)
# The generalist (issue 16), ``python train.py`` with no flags: the reactive settings with the guided
# observation (V/I toward the belief route's waypoint, plus the waypoint's exact relative bearing, the
# shield), trained on ``halls``: 512 robots x 1,000 update steps, maps redrawn once (at 500).
# Why halls, not the ``mixed`` families: in the train x test matrix (benchmarks/train_matrix.py, equal
# budget, benchmarks/results/train_matrix_issue16_cpu.md) the halls-trained guided learner had the best
# SPL on every test family (e.g. maze 0.80 vs 0.72, clutter 0.83 vs 0.75 for mixed), and it trains in
# under 5 minutes on 2 cores (the mixed run of the last round: 1,024 x 2,500, 641-688 s). Why halls
# teaches more per env step is not measured (one seed each; a second halls seed: docs/DESIGN.md).
# ``--nnql.env mixed`` trains on the mix.
# Four SGD steps per env step (a replay ratio of 8 samples per transition): the belief step costs far
# more than an SGD step of the small network, so the extra fitting is nearly free.
GENERALIST = dict(REACTIVE, env="halls", obs="guided", shield=True, bearing=True, updates_per_step=4, n_envs=512,
                  num_updates=1000, maps_refresh_every=500)
# The thesis's own run (issue 19), ``python train.py --preset thesis``: one robot for 500 episodes, a new
# random map each episode (Alg. 5.4 line 3), ε-greedy 1.0 × 0.995 per episode down to 0.01, γ 0.99 and
# SGD at a constant 0.001 (Table 5.3), the 16 → 8 → 5 network (eq. 5.9-5.17), Table 5.1's reward.
# Alg. 5.4 lines 14-15 train on stored (input, goal) pairs: replay_targets='stored'; the batch size is
# not given, 32 is Keras's default (Table 5.2 lists Keras); one SGD step per env step (line 15).
# num_updates only bounds the run (500 episodes of at most max_steps = 1000 steps); max_rounds ends it.
THESIS = dict(env="thesis-250", obs="reactive", n_envs=1, num_updates=500_000, max_rounds=500,
              new_map_each_episode=True, maps_refresh_every=0, exploration="epsilon", epsilon=1.0,
              epsilon_decay=0.995, epsilon_min=0.01, gamma=0.99, optimizer="sgd", lr=1e-3, lr_end=1e-3,
              hidden=8, obs_layout="thesis16", action_set="five", reward="thesis", progress_weight=0.0,
              replay_targets="stored", batch_size=32, learning_starts=32, updates_per_step=1)
PRESETS = {"generalist": GENERALIST, "reactive": REACTIVE, "thesis": THESIS}


def reactive_defaults(**overrides) -> NNQLConfig:
    """The thesis's reactive navigator of ``python train.py --preset reactive`` (``REACTIVE``)."""
    return NNQLConfig(**{**REACTIVE, **overrides})


def thesis_defaults(**overrides) -> NNQLConfig:
    """The thesis's own run of ``python train.py --preset thesis`` (``THESIS``)."""
    return NNQLConfig(**{**THESIS, **overrides})


def train_py_defaults(**overrides) -> NNQLConfig:
    """The configuration ``python train.py`` runs with no arguments: the generalist (``GENERALIST``)."""
    return NNQLConfig(**{**GENERALIST, **overrides})


# Inputs of the thesis's stated 16-value state: D (9), V, I and the wall flags U of the five front
# rays (0°, ±40°, ±80°: rays 0, 1, 2, 8, 7); eq. 5.13's 4 sets of attributes cannot add up to 16
# otherwise without dropping distances (SPEC §1 keeps 20 as the default).
OBS16 = tuple(range(11)) + tuple(11 + i for i in (0, 1, 2, 7, 8))
# Eq. 5.17's five outputs: forward and the ±30°/±60° turns (no ±45°, no emergency backward step).
FIVE_ACTIONS = (ACTION_NAMES.index("F"), ACTION_NAMES.index("L30"), ACTION_NAMES.index("L60"),
                ACTION_NAMES.index("R30"), ACTION_NAMES.index("R60"))


class QNetwork(nn.Module):
    """Eq. 5.9/5.10/5.17: 20 (or 16) → hidden → 8 (or 5), sigmoid output (Q scaled to [0, 1]).

    ``hidden``: an int (one hidden layer) or a tuple of widths, one hidden layer each (eq. 5.8: two,
    20 → 8 → 8 → 8). An int h builds the same layers (and parameter names) as ``(h,)``."""

    hidden: Union[int, Tuple[int, ...]] = 8
    activation: str = "sigmoid"
    n_actions: int = NUM_ACTIONS
    head: str = "sigmoid"  # "logits": the raw output layer (behaviour cloning's softmax head, learners/bc.py)

    @nn.compact
    def __call__(self, x):
        act = nn.sigmoid if self.activation == "sigmoid" else nn.relu
        for width in hidden_layers(self.hidden):
            x = act(nn.Dense(width)(x))
        x = nn.Dense(self.n_actions)(x)
        return x if self.head == "logits" else nn.sigmoid(x)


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
    env_state: EnvState  # batched [N]
    obs: jax.Array  # [N, 20]
    buffer: replay.Replay
    key: jax.Array
    t: jax.Array  # update steps done
    episodes: jax.Array  # completed episodes, all robots
    ep_return: jax.Array  # [N] running return of each robot's episode


class NNQL(ParallelEnvs):
    """The NNQL learner: ``init(key)``, ``run(state, n)`` (n update steps), ``refresh_maps``, ``policy``."""

    name = "nnql"

    def __init__(self, config: NNQLConfig, env, env_params):
        self._bind(config, env, env_params)
        require_thesis_rays(env_params, "the nnql learner (its 20 network inputs)")
        self.five = config.action_set == "five"
        self.net = QNetwork(config.hidden, config.activation, len(FIVE_ACTIONS) if self.five else NUM_ACTIONS)
        # Linear decay from lr to lr_end over the run (per SGD step): the greedy policy of a
        # constant-rate run keeps flipping between checkpoints; a decaying rate lets it settle.
        lr = optax.linear_schedule(config.lr, config.lr_end, config.num_updates * config.updates_per_step)
        self.tx = optax.adam(lr) if config.optimizer == "adam" else optax.sgd(lr)
        self._demo = None

    def q_values(self, params, obs):
        """Q over the network's actions [.., 8 or 5] from the 20-value observation."""
        if self.config.obs_layout == "thesis16":
            obs = obs[..., jnp.array(OBS16)]
        return self.net.apply(params, obs)

    def env_action(self, a):
        """Network output index -> env action (identity for all 8)."""
        return jnp.array(FIVE_ACTIONS, jnp.int32)[a] if self.five else a

    def net_action(self, action):
        """Env action -> network output index (actions outside the five, which only the safe rule
        takes and which are never trained on, map to 0)."""
        if not self.five:
            return action
        inv = jnp.zeros((NUM_ACTIONS,), jnp.int32).at[jnp.array(FIVE_ACTIONS)].set(
            jnp.arange(len(FIVE_ACTIONS), dtype=jnp.int32))
        return inv[action]

    def act(self, params, obs, env_state, key=None, explore=None):
        """Alg. 5.4 line 10 (``key`` given: explore) or Alg. 5.5 line 11 (greedy), then the safe rule.
        With ``b_instinct`` the policy's action comes from ``instinct_action``."""
        q = self.q_values(params, obs)
        if self.config.b_instinct:
            return self.safe_rule(env_state, self.instinct_action(q, self.step_safe(obs), key, explore), obs)
        a = self.choose(q, key, explore)
        return self.safe_rule(env_state, self.env_action(a), obs)

    def step_safe(self, obs):
        """Which of the 8 env actions' steps are safe by the robot's own rays: bool [.., 8].

        Safe: the swept one-step path (``world.step_clearance`` on the readings D_t of ``obs``, the
        same predicate the reactive controller and the path follower use) keeps more than ``d_col``
        (the FS threshold of eq. 5.14) from every point the rays hit. The true map is not read."""
        d = obs[..., :NUM_RAYS] * self.env_params.max_range
        room = jnp.vectorize(lambda x: world.step_clearance(x, self.env_params), signature="(r)->(a)")(d)
        return room > self.env_params.d_col

    def instinct_action(self, q, step_safe, key=None, explore=None):
        """``b_instinct`` (thesis L1027): env actions [N] from Q [N, 8 or 5] and ``step_safe`` [N, 8].

        The greedy (``key`` None) or exploring choice is made over the network's forward actions only
        (the 7 of eq. 5.12 without B, or the ``five``); B is taken instead where none of those forward
        actions is safe (whether B's own step is safe or not: it is the emergency manoeuvre)."""
        fwd = jnp.array(FIVE_ACTIONS if self.five else tuple(range(FORWARD_ACTIONS)), jnp.int32)
        a = self.choose(q if self.five else q[..., :FORWARD_ACTIONS], key, explore)
        a = self.env_action(a)  # forward choices index the env actions directly with all8
        return jnp.where(jnp.any(step_safe[..., fwd], axis=-1), a, ACTION_B).astype(jnp.int32)

    def init_params(self, key: jax.Array, n_obs: int):
        """Initial network parameters for observations of ``n_obs`` values (20, eq. 5.13; more for the
        guided layouts); the ``thesis16`` layout reads 16 of them."""
        return self.net.init(key, jnp.zeros((1, len(OBS16) if self.config.obs_layout == "thesis16" else n_obs)))

    def init(self, key: jax.Array) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = self.reset_envs(k_env)
        n_obs = obs.shape[-1]  # 20 (eq. 5.13) or 21 (the guided layout)
        params = self.init_params(k_net, n_obs)
        cap = max(self.config.replay_capacity, 1)
        return RunnerState(params=params, target_params=params, opt_state=self.tx.init(params), env_state=env_state,
                           obs=obs, buffer=replay.init(cap, n_obs), key=k_run, t=jnp.int32(0),
                           episodes=jnp.int32(0), ep_return=jnp.zeros((self.config.n_envs,), jnp.float32))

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

    def _online_loss(self, params, target_params, batch, w):
        """Mean squared TD error of this step's transitions only, weighted by ``w`` (the trained robots)."""
        qq = self.q_values(params, batch.obs)
        qa = jnp.take_along_axis(qq, batch.action[:, None], axis=-1)[:, 0]
        y = batch.target if self.config.replay_targets == "stored" else jax.lax.stop_gradient(
            self._targets(params, target_params, batch.reward, batch.done, batch.next_obs, qa))
        return jnp.sum(w * (qa - y) ** 2) / jnp.maximum(jnp.sum(w), 1.0)

    def _sgd_step(self, rs: RunnerState, buf, items, learn, ready, carry, k):
        """One Adam/SGD step on a replay batch (or this step's transitions); kept only once ``ready``."""
        params, opt_state = carry
        if self.config.demos is not None:
            loss_fn = self._demo_loss_fn(rs, buf, k)
        elif self.config.replay_capacity > 0:
            batch, _ = replay.sample(buf, k, self.config.batch_size)
            loss_fn = lambda p: self._loss(p, rs.target_params, batch)
        else:  # online single-step updates
            batch = replay.Replay(**items, ptr=jnp.int32(0), count=jnp.int32(0))
            loss_fn = lambda p: self._online_loss(p, rs.target_params, batch, learn.astype(jnp.float32))
        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, new_opt = self.tx.update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(ready, a, b), new, old)
        return (keep(new_params, params), keep(new_opt, opt_state)), loss

    # -- demonstration-seeded NNQL (issue 18; the thesis's review [72], DQfD) ---------------------
    def demo_arrays(self) -> dict:
        """The demonstrated transitions the learner trains on (``jaxnav.demos.for_learner``: non-safe
        steps, this learner's observation size and rewards), as device constants, read once."""
        if self._demo is None:
            from jaxnav import demos

            n_obs = int(self.env.observation_space(self.env_params).shape[-1])
            d = demos.for_learner(self.config.demos, self.env_params, n_obs, rewards=True)
            self._demo = d
        with jax.ensure_compile_time_eval():
            return {k: jnp.asarray(v) for k, v in self._demo.items()}

    def _demo_loss_fn(self, rs: RunnerState, buf, k):
        """Loss of a batch mixing ``demo_ratio`` demonstrated rows with own replay rows.

        Both parts get the eq. 5.18 TD loss (demonstrated rows always with targets from the current
        net: they have no stored ones); own rows count only once the own store holds any. With
        ``demo_margin`` l > 0 the DQfD large-margin term λ·mean(max_a [Q(s, a) + l·(a ≠ a_E)] − Q(s, a_E))
        (Hester et al. 2018, eq. 2; Q in network units) is added on the demonstrated rows.
        """
        c = self.config
        d = self.demo_arrays()
        n_d = int(round(c.demo_ratio * c.batch_size))
        n_o = c.batch_size - n_d
        k_own, k_demo = jax.random.split(k)
        idx = jax.random.randint(k_demo, (max(n_d, 1),), 0, d["action"].shape[0])
        demo = replay.Replay(obs=d["obs"][idx], action=d["action"][idx], target=jnp.zeros_like(d["reward"][idx]),
                             reward=d["reward"][idx], next_obs=d["next_obs"][idx], done=d["done"][idx],
                             ptr=jnp.int32(0), count=jnp.int32(0))
        own, _ = replay.sample(buf, k_own, max(n_o, 1))
        w_own = (buf.count > 0).astype(jnp.float32) * (n_o > 0)
        w_demo = jnp.float32(n_d > 0)

        def sq(p, batch, stored):
            q = self.q_values(p, batch.obs)
            q_sa = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
            y = batch.target if stored else self._targets(p, rs.target_params, batch.reward, batch.done,
                                                          batch.next_obs, q_sa)
            return (q_sa - jax.lax.stop_gradient(y)) ** 2, q, q_sa

        def loss(p):
            sq_o, _, _ = sq(p, own, c.replay_targets == "stored")
            sq_d, q_d, q_e = sq(p, demo, False)
            td = (w_own * jnp.sum(sq_o) + w_demo * jnp.sum(sq_d)) / jnp.maximum(w_own * n_o + w_demo * n_d, 1.0)
            if c.demo_margin > 0.0:
                l = jnp.where(jnp.arange(q_d.shape[-1])[None, :] == demo.action[:, None], 0.0, c.demo_margin)
                td = td + w_demo * c.demo_margin_weight * jnp.mean(jnp.max(q_d + l, axis=-1) - q_e)
            return td

        return loss

    def _collect(self, rs: RunnerState, k_act, k_env, explore, safe):
        """Alg. 5.4 lines 10-14: act, step every robot, form the transitions and their targets."""
        action = self.act(rs.params, rs.obs, rs.env_state, k_act, explore)
        obs, env_state, reward, term, trunc, info = self.step_envs(k_env, rs.env_state, action)
        next_obs = info["final_observation"]
        q = self.q_values(rs.params, rs.obs)
        a_net = self.net_action(action)
        q_sa = jnp.take_along_axis(q, a_net[:, None], axis=-1)[:, 0]
        done_f = term.astype(jnp.float32)
        target = self._targets(rs.params, rs.target_params, reward, done_f, next_obs, q_sa)
        items = dict(obs=rs.obs, action=a_net, target=target, reward=reward, next_obs=next_obs, done=done_f)
        return items, action, (obs, env_state, reward, term, trunc, info)

    def step(self, rs: RunnerState, _=None):
        """One update step of Alg. 5.4 for all robots. Returns (state, per-step metrics).

        Safe-state steps (driven by the rule) are not trained on (``learn = ~safe``), nor, with
        ``b_instinct``, B steps (the instinct is not learned)."""
        c = self.config
        key, k_act, k_env, k_sgd = jax.random.split(rs.key, 4)
        explore = self.exploration_value(rs.episodes)
        safe = self.is_safe(rs.env_state)
        items, action, (obs, env_state, reward, term, trunc, info) = self._collect(rs, k_act, k_env, explore, safe)
        learn = ~safe
        if c.b_instinct:
            learn = learn & (action != ACTION_B)
        if c.replay_capacity > 0:
            buf = replay.add(rs.buffer, learn, **items)
            ready = buf.count >= c.learning_starts
            if c.demos is not None:  # the store counts as pre-filled with the demonstrations
                ready = buf.count + self.demo_arrays()["action"].shape[0] >= c.learning_starts
        else:
            buf = rs.buffer
            ready = jnp.any(learn)
        sgd = lambda carry, k: self._sgd_step(rs, buf, items, learn, ready, carry, k)
        (params, opt_state), losses = jax.lax.scan(sgd, (rs.params, rs.opt_state), jax.random.split(k_sgd, c.updates_per_step))
        t = rs.t + 1
        if c.target_network:
            target_params = jax.tree.map(lambda a, b: jnp.where(t % c.target_update_every == 0, a, b), params, rs.target_params)
        else:
            target_params = rs.target_params
        metrics, episodes, ep_return = self.episode_metrics(rs, reward, term, trunc, info, jnp.mean(losses) * ready,
                                                            explore, safe)
        rs = rs.replace(params=params, target_params=target_params, opt_state=opt_state, env_state=env_state, obs=obs,
                        buffer=buf, key=key, t=t, episodes=episodes, ep_return=ep_return)
        return rs, metrics


def make_train(config: NNQLConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (RunnerState, metrics per update step)``.

    Map refreshes (``maps_refresh_every``) split the scan into chunks, exactly as ``train.py``
    runs it, so a driver run and ``train(key)`` agree.
    """
    return train_fn(NNQL(config, env, env_params))
