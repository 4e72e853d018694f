"""Behaviour cloning from demonstrations (issue 18; thesis abstract and §1.3: "acquires knowledge
through expert presentations", §5.4: NN learning extended "to a database of available examples").

The network is NNQL's (``nnql.QNetwork``, eq. 5.9/5.10: observation → hidden → 8) with its output
layer read as logits of a softmax policy π(a | s) (``head="logits"``, same parameter tree as the
Q-network), fitted by minimising the cross-entropy −log π(a_E | s) of the demonstrated actions
a_E on minibatches drawn uniformly from the demonstrations (Adam). The greedy policy (argmax of the
logits, with the safe-state rule of §5.3.6 as every learner here) navigates.

Demonstrations: ``BCConfig.demos`` names an ``.npz`` of ``jaxnav.demos`` (its observations must have
the learner's size); without one, the learner records ``demo_episodes`` episodes of
``demonstrator`` itself on its own env (``jaxnav.demos.collect``, seed ``demo_seed``, maps apart
from the training and held-out maps; ``"auto"``: the ``vi`` planner with the reactive observation,
the ``belief_planner`` with ``obs="guided"``, whose actions follow from what the robot sensed). With the safe-state rule on, only the non-safe demonstrated steps are
cloned (the rule drives the others). The dataset is read (or recorded) on the host the first time
``run`` is traced and enters the jitted update as constants, so the runner state (and the
checkpoints, and eval.py) do not depend on it.

The ``n_envs`` robots drive the current greedy policy every update step, as a progress monitor
(their success is Fig. 5.3's curve); they are not trained on, so ``env_steps`` counts monitor steps,
not experience.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from jaxnav import demos as dm
from jaxnav.checks import require_option as need
from jaxnav.learners.common import LearnerConfig, ParallelEnvs, train_fn
from jaxnav.learners.nnql import QNetwork
from jaxnav.sensors import require_thesis_rays
from jaxnav.types import NUM_ACTIONS, EnvState


@dataclass(frozen=True)
class BCConfig(LearnerConfig):
    """Behaviour-cloning hyper-parameters; the shared env fields are ``common.LearnerConfig``'s."""

    demos: Optional[str] = None
    """demonstrations file (.npz of jaxnav.demos); None: record demo_episodes episodes of `demonstrator` on the env"""
    demonstrator: Literal["auto", "vi", "vi_noisy", "thermal", "belief_planner"] = "auto"
    """recorded when no demos file is given; 'auto': 'belief_planner' with obs='guided', else 'vi'"""
    demo_episodes: int = 200
    """episodes recorded when no demos file is given"""
    demo_seed: int = 0
    """seed of the recorded demonstrations (their maps are apart from training and held-out maps)"""
    hidden: int = 64
    """hidden width (the reactive NNQL's; thesis: 8)"""
    activation: Literal["sigmoid", "relu"] = "sigmoid"
    """hidden activation (thesis eq. 5.10: sigmoid)"""
    lr: float = 3e-3
    """Adam learning rate"""
    batch_size: int = 256
    """demonstrated transitions per SGD step"""
    clone_safe_states: bool = False
    """also clone the steps the safe-state rule drove (SS)"""

    def validate(self) -> "BCConfig":
        self.validate_common()
        need(self, self.activation in ("sigmoid", "relu"), "activation", "'sigmoid', 'relu'")
        need(self, self.demo_episodes >= 1, "demo_episodes", "integers >= 1")
        need(self, self.demonstrator in ("auto", "vi", "vi_noisy", "thermal", "belief_planner"), "demonstrator",
             "'auto', 'vi', 'vi_noisy', 'thermal', 'belief_planner'")
        need(self, self.demonstrator != "belief_planner" or self.obs == "guided", "demonstrator",
             "'auto', 'vi', 'vi_noisy', 'thermal' with obs='reactive' ('belief_planner' needs obs='guided')")
        need(self, self.hidden >= 1, "hidden", "integers >= 1")
        need(self, self.lr > 0, "lr", "> 0")
        need(self, self.batch_size >= 1, "batch_size", "integers >= 1")
        need(self, self.demos is None or str(self.demos).endswith(".npz"), "demos", "None or a path to an .npz file")
        return self


def train_py_defaults(**overrides) -> BCConfig:
    """``python train.py --algo bc``: 200 'vi' episodes on thesis-250, the reactive observation and
    reward (sparse + progress), 64 monitor robots."""
    return BCConfig(**{**dict(env="thesis-250", n_envs=64, num_updates=2000, reward="sparse", progress_weight=0.1),
                       **overrides})


def cross_entropy(logits: jax.Array, a: jax.Array) -> jax.Array:
    """−log softmax(logits)[a], per row: logits [B, A], a int [B] -> [B]."""
    return -jnp.take_along_axis(jax.nn.log_softmax(logits, axis=-1), a[:, None], axis=-1)[:, 0]


@struct.dataclass
class RunnerState:
    params: Any
    opt_state: Any
    env_state: EnvState  # batched [N] (monitor robots)
    obs: jax.Array  # [N, obs]
    key: jax.Array
    t: jax.Array  # update steps done
    episodes: jax.Array  # completed monitor episodes
    ep_return: jax.Array  # [N]


class BC(ParallelEnvs):
    """Behaviour cloning: ``init(key)``, ``run(state, n)``, ``refresh_maps``, ``policy``."""

    name = "bc"

    def __init__(self, config: BCConfig, env, env_params):
        self._bind(config, env, env_params)
        require_thesis_rays(env_params, "the bc learner (the NNQL network's inputs)")
        self.net = QNetwork(config.hidden, config.activation, NUM_ACTIONS, head="logits")
        self.tx = optax.adam(config.lr)
        self._data = None

    def q_values(self, params, obs):
        """The policy's logits [.., 8] (argmax = the greedy action)."""
        return self.net.apply(params, obs)

    def demonstrator(self) -> str:
        """The demonstrator recorded when no demos file is given (``BCConfig.demonstrator``, "auto" resolved)."""
        d = self.config.demonstrator
        return ("belief_planner" if self.config.obs == "guided" else "vi") if d == "auto" else d

    def dataset(self) -> dict:
        """The cloned (obs, action) pairs as numpy arrays, read or recorded once (module docstring)."""
        if self._data is None:
            c, p = self.config, self.env_params
            if c.demos is not None:
                d = dm.load(c.demos, int(self.env.observation_space(p).shape[-1]))
            else:
                cfg = dm.DemoConfig(profile=c.env, demonstrator=self.demonstrator(), episodes=c.demo_episodes,
                                    seed=c.demo_seed,
                                    safe_rule=c.safe_rule, obs=c.obs, bearing=c.bearing, reward=c.reward,
                                    progress_weight=c.progress_weight)
                with jax.ensure_compile_time_eval():
                    d = dm.collect(cfg, self.env, p)
            tr = d.trained(bool(p.safe_rule) and not c.clone_safe_states)
            if tr["action"].shape[0] == 0:
                raise dm.DemosError("no demonstrated transition to clone (every step was in the safe state SS)")
            self._data = {"obs": tr["obs"], "action": tr["action"]}
        return self._data

    def init(self, key: jax.Array) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = self.reset_envs(k_env)
        params = self.net.init(k_net, jnp.zeros((1, obs.shape[-1])))
        return RunnerState(params=params, opt_state=self.tx.init(params), env_state=env_state, obs=obs, key=k_run,
                           t=jnp.int32(0), episodes=jnp.int32(0),
                           ep_return=jnp.zeros((self.config.n_envs,), jnp.float32))

    def loss(self, params, obs, action):
        """Mean cross-entropy of the demonstrated actions."""
        return jnp.mean(cross_entropy(self.q_values(params, obs), action))

    def step(self, rs: RunnerState, _=None):
        """One SGD step on a demonstration minibatch; the monitor robots take one greedy step."""
        data = self.dataset()
        key, k_idx, k_env = jax.random.split(rs.key, 3)
        with jax.ensure_compile_time_eval():
            d_obs, d_act = jnp.asarray(data["obs"]), jnp.asarray(data["action"])
        idx = jax.random.randint(k_idx, (self.config.batch_size,), 0, d_act.shape[0])
        loss, grads = jax.value_and_grad(self.loss)(rs.params, d_obs[idx], d_act[idx])
        updates, opt_state = self.tx.update(grads, rs.opt_state, rs.params)
        params = optax.apply_updates(rs.params, updates)
        safe = self.is_safe(rs.env_state)
        action = self.act(rs.params, rs.obs, rs.env_state)
        obs, env_state, reward, term, trunc, info = self.step_envs(k_env, rs.env_state, action)
        metrics, episodes, ep_return = self.episode_metrics(rs, reward, term, trunc, info, loss, jnp.float32(0.0), safe)
        return rs.replace(params=params, opt_state=opt_state, env_state=env_state, obs=obs, key=key, t=rs.t + 1,
                          episodes=episodes, ep_return=ep_return), metrics


def make_train(config: BCConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (RunnerState, metrics per update step)``."""
    return train_fn(BC(config, env, env_params))


def accuracy(learner: BC, params, obs: np.ndarray, action: np.ndarray) -> float:
    """Fraction of ``action`` the greedy policy reproduces on ``obs`` (the network alone, no rule)."""
    return float(np.mean(np.asarray(jnp.argmax(learner.q_values(params, jnp.asarray(obs)), -1)) == action))
