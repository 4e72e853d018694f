"""PSO controller tuning (issue 19 item 2; thesis §6.4.1 and Table 6.1: PSO "is generally applied for
tasks related to ANN training", optimisation by swarm intelligence against RL's learning by feedback).

A particle swarm searches the weights of a fixed controller directly, with no gradient and no value
target: a particle is the flat weight vector ``y`` [D] of

- ``controller="nnql"``: the NNQL Q-network (``nnql.QNetwork``, eq. 5.9/5.10: observation → ``hidden``
  → 8 or 5, with NNQL's ``obs_layout`` / ``action_set``; hidden 8 gives D = 240 for the 20-value
  observation), acting greedily (argmax Q, eq. 5.16) — exactly NNQL's greedy policy;
- ``controller="linear_sarsa"``: linear SARSA's weight vector (eq. 5.5 over its 15 state–action
  features, D = 15), greedy on Q_W(s, a) = W · f(s, a),

both with the safe-state rule of §5.3.6 (the rule drives in SS, as every learner here).

**Swarm** (the planner's maths, ``planners/pso.py``: ``swarm_step``, ``update_bests``,
``inertia_weight``; eq. 6.1/6.2 with an inertia weight)::

    v_i ← w v_i + c1 r1 (pbest_i − y_i) + c2 r2 (gbest − y_i),   y_i ← y_i + v_i,

``r1, r2 ~ U[0, 1]`` per particle and weight (fresh keys split every iteration), ``w`` linear from
``w_start`` to ``w_end`` over ``num_updates`` iterations, each velocity component clamped to
``±v_clamp · x_bound`` and the weights clipped to ``[−x_bound, x_bound]``; gbest topology.

**Fitness** of a particle: the mean over the ``n_envs`` = K fitness maps of its episode's undiscounted
return (``fitness="return"``; with the reward the config names) or success (``"success"``), one episode
per map from the map's start (``evaluation.rollout``: the first episode, at most ``max_steps`` steps).
All P particles × K maps run in one jitted ``vmap`` (particles) of the batched rollout (maps), a
``lax.scan`` over the steps; an iteration is one step of the training ``lax.scan``, and train.py runs
iterations in chunks as it runs any learner's update steps.

Decisions (the thesis gives none of them):
- The K maps are **fixed**, drawn from the run's training key stream (``reset_envs``, apart from the
  held-out maps of ``evaluation.heldout_keys``), and so is the rollout key of their episodes (the fitness
  function's data, like eval.py's held-out keys: every particle and every iteration is scored on the same
  K episodes, so fitnesses compare and the best fitness never decreases). ``maps_refresh_every`` > 0
  redraws the maps and the rollout key every that many iterations (``refresh_maps``) and re-scores the
  personal bests on the new maps, so the bests compare on the same maps again.
- Initial weights: uniform in ``[−init_scale, init_scale]`` for every particle and weight (NNQL's
  initializer leaves the biases 0 in every particle, which a swarm would never move: pbest − y and
  gbest − y start at 0 there); initial velocities 0. ``init`` scores the initial swarm (one iteration's
  episodes, not counted in ``env_steps``).
- ``state.params`` is the global best's weights in the controller's own layout, so ``policy(params)``,
  checkpoints and eval.py treat a pso_tune run as they treat the controller's learner.
- Metrics per iteration: ``episodes``/``successes``/``collisions``/``timeouts``/``return_sum`` over the
  P × K episodes of the moved swarm (train.py's success rate is the swarm's), ``loss`` = −(best fitness),
  ``explore`` = the inertia weight w, ``safe_fraction`` 0 (not measured by the fitness rollouts), plus
  ``best_fitness``, ``best_success`` (the global best's success on the K maps) and ``mean_fitness``.
- ``env_steps_per_update`` = P × K × ``max_steps``: the steps the scan simulates per iteration (episodes
  that end earlier are padded to the horizon: ``rollout`` freezes them), the honest compute count.
- The exploration fields of ``LearnerConfig`` and ``gamma`` are unused (a greedy controller, undiscounted
  returns); ``max_rounds`` and ``new_map_each_episode`` are refused.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
from flax import struct
from jax.flatten_util import ravel_pytree

from jaxnav import evaluation
from jaxnav.checks import require_option as need
from jaxnav.learners.common import LearnerConfig, ParallelEnvs, train_fn
from jaxnav.learners.linear_sarsa import LinearSarsa, LinearSarsaConfig
from jaxnav.learners.nnql import NNQL, NNQLConfig
from jaxnav.planners.pso import inertia_weight, swarm_step, update_bests
from jaxnav.types import EnvState

CONTROLLERS = ("nnql", "linear_sarsa")
FITNESS = ("return", "success")


@dataclass(frozen=True)
class PSOTuneConfig(LearnerConfig):
    """PSO tuning of a controller's weights: ``n_envs`` fitness maps, ``num_updates`` swarm iterations;
    the shared env fields are ``common.LearnerConfig``'s, the swarm's defaults the PSO planner's."""

    controller: Literal["nnql", "linear_sarsa"] = "nnql"
    """whose weights the swarm searches: the NNQL Q-network or the linear-SARSA weight vector (greedy policies)"""
    fitness: Literal["return", "success"] = "return"
    """a particle's fitness: mean over the fitness maps of its episode return, or of its success"""
    n_particles: int = 32
    """swarm size P"""
    c1: float = 1.5
    """cognitive acceleration coefficient of eq. 6.1 (pull to the personal best)"""
    c2: float = 1.5
    """social acceleration coefficient of eq. 6.1 (pull to the global best)"""
    w_start: float = 0.9
    """inertia weight at the first iteration"""
    w_end: float = 0.4
    """inertia weight at the last iteration (linear; = w_start for a constant weight)"""
    x_bound: float = 5.0
    """weights are clipped to [-x_bound, x_bound]"""
    v_clamp: float = 0.2
    """velocity clamp per weight, as a fraction of x_bound"""
    init_scale: float = 1.0
    """initial weights uniform in [-init_scale, init_scale]"""
    hidden: int = 8
    """controller 'nnql': hidden width of the Q-network (thesis: 8; D = 240 weights with 20 inputs)"""
    activation: Literal["sigmoid", "relu"] = "sigmoid"
    """controller 'nnql': hidden activation (thesis eq. 5.10: sigmoid)"""
    obs_layout: Literal["thesis20", "thesis16"] = "thesis20"
    """controller 'nnql': network inputs (NNQL's obs_layout)"""
    action_set: Literal["all8", "five"] = "all8"
    """controller 'nnql': network outputs (NNQL's action_set)"""

    def validate(self) -> "PSOTuneConfig":
        self.validate_common()
        need(self, self.controller in CONTROLLERS, "controller", ", ".join(map(repr, CONTROLLERS)))
        need(self, self.fitness in FITNESS, "fitness", ", ".join(map(repr, FITNESS)))
        need(self, self.n_particles >= 2, "n_particles", "integers >= 2")
        need(self, self.c1 >= 0, "c1", ">= 0")
        need(self, self.c2 >= 0, "c2", ">= 0")
        need(self, 0 <= self.w_start <= 1.2, "w_start", "[0, 1.2]")
        need(self, 0 <= self.w_end <= 1.2, "w_end", "[0, 1.2]")
        need(self, self.x_bound > 0, "x_bound", "> 0")
        need(self, 0 < self.v_clamp <= 1, "v_clamp", "(0, 1]")
        need(self, 0 < self.init_scale <= self.x_bound, "init_scale", f"(0, x_bound] = (0, {self.x_bound}]")
        need(self, self.hidden >= 1, "hidden", "integers >= 1")
        need(self, self.activation in ("sigmoid", "relu"), "activation", "'sigmoid', 'relu'")
        need(self, self.obs_layout in ("thesis20", "thesis16"), "obs_layout", "'thesis20', 'thesis16'")
        need(self, self.action_set in ("all8", "five"), "action_set", "'all8', 'five'")
        need(self, self.max_rounds == 0, "max_rounds", "0 (pso_tune runs num_updates swarm iterations)")
        need(self, not self.new_map_each_episode, "new_map_each_episode",
             "False (pso_tune keeps fixed fitness maps; maps_refresh_every redraws them)")
        return self


def train_py_defaults(**overrides) -> PSOTuneConfig:
    """``python train.py --algo pso_tune``: the NNQL 20 → 8 → 8 network on thesis-250, 32 particles ×
    16 fitness maps, 100 iterations, the reactive preset's reward (sparse + progress 0.1)."""
    base = dict(env="thesis-250", n_envs=16, num_updates=100, reward="sparse", progress_weight=0.1)
    return PSOTuneConfig(**{**base, **overrides})


@struct.dataclass
class PSOTuneState:
    params: Any  # the global best's weights in the controller's layout (the policy eval.py loads)
    x: jax.Array  # [P, D] positions (flat weights)
    v: jax.Array  # [P, D] velocities
    pb_x: jax.Array  # [P, D] personal bests
    pb_cost: jax.Array  # [P] −fitness of the personal bests (PSO minimises, as the planner)
    pb_success: jax.Array  # [P] success rate of the personal bests on the fitness maps
    env_state: EnvState  # [K] the fitness maps' start states
    obs: jax.Array  # [K, obs]
    eval_key: jax.Array  # rollout key of the fitness episodes (fixed between map refreshes)
    key: jax.Array
    t: jax.Array  # iterations done
    episodes: jax.Array  # fitness episodes run (P × K per iteration, init's included)


class PSOTune(ParallelEnvs):
    """PSO over a controller's weights: ``init(key)``, ``run(state, n)`` (n iterations), ``refresh_maps``,
    ``policy(params)`` (the controller's greedy policy)."""

    name = "pso_tune"
    batched_fields = ("env_state", "obs")  # the K fitness maps (jaxnav/run/sharding.py)
    explore_label = "inertia weight w"  # what the metrics' ``explore`` is (Fig. 5.4's twin axis)

    def __init__(self, config: PSOTuneConfig, env, env_params):
        self._bind(config, env, env_params)
        c = self.config
        shared = {f.name: getattr(c, f.name) for f in dataclasses.fields(LearnerConfig)}
        if c.controller == "nnql":
            self.controller = NNQL(NNQLConfig(**shared, hidden=c.hidden, activation=c.activation,
                                              obs_layout=c.obs_layout, action_set=c.action_set), env, env_params)
            n_obs = int(env.observation_space(env_params).shape[-1])
            init = lambda k: self.controller.init_params(k, n_obs)
        else:
            self.controller = LinearSarsa(LinearSarsaConfig(**shared), env, env_params)
            init = self.controller.init_params
        shapes = jax.eval_shape(init, jax.random.PRNGKey(0))
        flat, self.unravel = ravel_pytree(jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes))
        self.dim = int(flat.shape[0])
        self.horizon = int(env_params.max_steps)
        self.env_steps_per_update = c.n_particles * c.n_envs * self.horizon

    # -- the controller ----------------------------------------------------------------------
    def q_values(self, params, obs):
        return self.controller.q_values(params, obs)

    def act(self, params, obs, env_state, key=None, explore=None):
        return self.controller.act(params, obs, env_state, key, explore)

    # -- fitness -----------------------------------------------------------------------------
    def evaluate(self, xs: jax.Array, obs, env_state, key):
        """(fitness [P], first-episode outcomes {name: [P, K]}) of the particles ``xs`` [P, D]: each
        particle's greedy episode on each of the K maps (``obs``/``env_state`` [K]), all in one vmap."""
        def one(x):
            out, _ = evaluation.rollout(self.env, self.env_params, self.policy(self.unravel(x)), obs, env_state, key,
                                        self.horizon)
            return out

        out = jax.vmap(one)(xs)
        score = out["success"].astype(jnp.float32) if self.config.fitness == "success" else out["return"]
        return jnp.mean(score, axis=1), out

    # -- the swarm ---------------------------------------------------------------------------
    def init(self, key: jax.Array) -> PSOTuneState:
        c = self.config
        k_x, k_env, k_eval, k_run = jax.random.split(key, 4)
        obs, env_state = self.reset_envs(k_env)
        x = jax.random.uniform(k_x, (c.n_particles, self.dim), minval=-c.init_scale, maxval=c.init_scale)
        fit, out = self.evaluate(x, obs, env_state, k_eval)
        success = jnp.mean(out["success"].astype(jnp.float32), axis=1)
        best = jnp.argmax(fit)
        return PSOTuneState(params=self.unravel(x[best]), x=x, v=jnp.zeros_like(x), pb_x=x, pb_cost=-fit,
                            pb_success=success, env_state=env_state, obs=obs, eval_key=k_eval, key=k_run,
                            t=jnp.int32(0), episodes=jnp.int32(c.n_particles * c.n_envs))

    def step(self, rs: PSOTuneState, _=None):
        """One swarm iteration: move (eq. 6.1/6.2), score every particle on the K maps, update the bests."""
        c = self.config
        key, k_move = jax.random.split(rs.key)
        w = inertia_weight(rs.t.astype(jnp.float32), c.num_updates, c.w_start, c.w_end)
        gb_x = rs.pb_x[jnp.argmin(rs.pb_cost)]
        x, v = swarm_step(k_move, rs.x, rs.v, rs.pb_x, gb_x, w, c.c1, c.c2, c.v_clamp * c.x_bound, -c.x_bound,
                          c.x_bound)
        fit, out = self.evaluate(x, rs.obs, rs.env_state, rs.eval_key)
        success = jnp.mean(out["success"].astype(jnp.float32), axis=1)
        (pb_x, pb_success), pb_cost, (gb_x, gb_success), gb_cost = update_bests(
            (x, success), -fit, (rs.pb_x, rs.pb_success), rs.pb_cost)
        n_ep = c.n_particles * c.n_envs
        ret = jnp.sum(out["return"])
        metrics = {
            "episodes": jnp.int32(n_ep), "successes": jnp.sum(out["success"]), "collisions": jnp.sum(out["collision"]),
            "timeouts": jnp.sum(out["timeout"]), "return_sum": ret,
            "reward": ret / jnp.maximum(jnp.sum(out["steps"]), 1).astype(jnp.float32), "loss": gb_cost,
            "explore": jnp.asarray(w, jnp.float32), "safe_fraction": jnp.float32(0.0),
            "best_fitness": -gb_cost, "best_success": gb_success, "mean_fitness": jnp.mean(fit),
        }
        rs = rs.replace(params=self.unravel(gb_x), x=x, v=v, pb_x=pb_x, pb_cost=pb_cost, pb_success=pb_success,
                        key=key, t=rs.t + 1, episodes=rs.episodes + n_ep)
        return rs, metrics

    def refresh_maps(self, rs: PSOTuneState) -> PSOTuneState:
        """New fitness maps and rollout key; the personal bests are re-scored on them (module docstring)."""
        key, k_env, k_eval = jax.random.split(rs.key, 3)
        obs, env_state = self.reset_envs(k_env)
        fit, out = self.evaluate(rs.pb_x, obs, env_state, k_eval)
        success = jnp.mean(out["success"].astype(jnp.float32), axis=1)
        best = jnp.argmax(fit)
        return rs.replace(params=self.unravel(rs.pb_x[best]), pb_cost=-fit, pb_success=success, env_state=env_state,
                          obs=obs, eval_key=k_eval, key=key,
                          episodes=rs.episodes + self.config.n_particles * self.config.n_envs)


def make_train(config: PSOTuneConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (PSOTuneState, metrics per iteration)``."""
    return train_fn(PSOTune(config, env, env_params))
