"""What every model-free learner shares: N robots on N maps acting in lock-step (SPEC §2).

``LearnerConfig`` holds the fields the trainer's learner protocol reads (``jaxnav/run/trainer.py``)
and the ones every learner here has (discount, exploration schedule, safe-state rule, reward).
``ParallelEnvs`` is the mixin that builds the env from such a config and does the parts of an
update step that do not depend on how Q is represented: the exploring or greedy action with the
safe-state rule (thesis §5.3.6), one ``env.step`` of every robot, episode bookkeeping and the
per-step metrics every learner reports. A learner adds ``q_values(params, obs)`` and its
``init``/``step``; ``run`` scans ``step``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp

from jaxnav.types import BACKENDS
from jaxnav import exploration
from jaxnav.checks import require_option as need

NEW_MAP_SLOTS = 64  # robots given a new map per update step at most, with new_map_each_episode

METRIC_KEYS = ("episodes", "successes", "collisions", "timeouts", "return_sum", "reward", "loss", "explore",
               "safe_fraction")


@dataclass(frozen=True)
class LearnerConfig:
    """Fields shared by the model-free learners (defaults: thesis Table 5.3 where it gives one)."""

    env: str = "thesis-250"
    """env profile (jaxnav.make name or scene:PATH)"""
    backend: str = "raycast"
    """world backend: 'raycast' (exact 2-D, default) or 'mjx' (MuJoCo MJX physics)"""
    n_envs: int = 1024
    """robots (and maps) trained in parallel"""
    num_updates: int = 2000
    """update steps; each is one env step of every robot plus the learner's update"""
    gamma: float = 0.99
    """discount δ (Table 5.3)"""
    exploration: Literal["boltzmann", "epsilon"] = "boltzmann"
    """action selection while training (eq. 5.15 or ε-greedy)"""
    temperature: float = 0.05
    """initial Boltzmann temperature T"""
    temperature_decay: float = 0.85
    """T multiplier per round (completed episodes / n_envs)"""
    temperature_min: float = 0.02
    """floor of T"""
    epsilon: float = 1.0
    """initial ε (Table 5.3)"""
    epsilon_decay: float = 0.995
    """ε multiplier per round (Table 5.3)"""
    epsilon_min: float = 0.01
    """floor of ε (Table 5.3)"""
    safe_rule: bool = True
    """thesis §5.3.6: the goal-seeking rule drives in SS and those steps are not trained on"""
    drive: Literal["diff", "omni"] = "diff"
    """motion model (``EnvParams.drive``): 'diff' turns by the action's angle then steps (eq. 5.12);
    'omni' is Robotino's holonomic drive: the 8 actions as body-frame moves, the heading kept"""
    maps_refresh_every: int = 0
    """update steps between redraws of all training maps (0 = keep the first maps)"""
    reward: Literal["thesis", "sparse"] = "thesis"
    """Table 5.1 ('thesis') or +1 goal / -1 collision ('sparse')"""
    progress_weight: float = 0.0
    """reward per step length of progress toward the goal (with obs='guided': along the belief route), added to either reward"""
    irl_reward: str = ""
    """a ``train.py --algo maxent_irl`` run folder: train on its learned reward r_w(s, a) (scaled, plus the
    sparse goal / collision terms; ``learners.irl.IRLRewardEnv``) instead of ``reward`` and ``progress_weight``"""
    obs: Literal["reactive", "guided"] = "reactive"
    """observation: 'reactive' (eq. 5.13: V/I toward the goal) or 'guided' (V/I toward the belief
    route's waypoint, plus the remaining route; jaxnav.guided)"""
    guide_to: Literal["waypoint", "goal"] = "waypoint"
    """with obs='guided': what V/I point at; 'goal' is the ablation that hides the waypoint from the policy"""
    bearing: bool = False
    """with obs='guided': also the sine and cosine of the waypoint's bearing relative to the heading
    (23 values; V_t alone gives it to a 40 deg sector, and a policy zig-zags inside the sector)"""
    known_map: bool = False
    """with obs='guided': the ablation "known map" (``belief.PlanConfig.known_map``): the route and
    its distance field are the true map's from the first step (exploration's cost taken away)"""
    shield: bool = True
    """with obs='guided': replace actions that the robot's rays and belief show unsafe by the safe
    action nearest the waypoint (jaxnav.guided, the belief planner's rule); False for the ablation"""
    localize: Literal["none", "known", "uniform"] = "none"
    """train (and evaluate) on a pose belief (issue 17 (c); ``localization.LocalizedEnv``): V/I and the
    safe-state rule come from a particle filter's estimate, not the true pose. 'known': the filter starts
    at the true start pose (tracking); 'uniform': an unknown start (particles over all free space);
    'none': the true pose. Needs obs='reactive' on the raycast backend"""
    localize_particles: int = 128
    """with localize: particles per robot (exact-ray sensor model, 36 headings)"""
    new_map_each_episode: bool = False
    """draw a new map for a robot whenever its episode ends (thesis Alg. 5.4 line 3; False: the env's
    auto-reset restarts it on the same map, and maps change only at `maps_refresh_every`)"""
    max_rounds: int = 0
    """stop after this many rounds (completed episodes / n_envs; with one robot, episodes): later update
    steps change nothing and train.py stops at the end of that chunk (0 = run all num_updates)"""

    def validate_common(self) -> None:
        # Every float setting (a learner's own fields too) must be a finite float32: inf or nan
        # would train to a NaN loss or be written to config.json as a non-JSON token.
        import dataclasses
        import math

        float32_max = 3.4028234663852886e38
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, (tuple, list)) else (v,)
            floats = [x for x in vals if isinstance(x, float)]
            need(self, all(math.isfinite(x) and abs(x) <= float32_max for x in floats), f.name,
                 "finite numbers (|x| <= 3.4e38, float32)")
        need(self, self.exploration in ("boltzmann", "epsilon"), "exploration", "'boltzmann', 'epsilon'")
        need(self, self.reward in ("thesis", "sparse"), "reward", "'thesis', 'sparse'")
        need(self, self.obs in ("reactive", "guided"), "obs", "'reactive', 'guided'")
        need(self, self.drive in ("diff", "omni"), "drive", "'diff', 'omni'")
        need(self, self.localize in ("none", "known", "uniform"), "localize", "'none', 'known', 'uniform'")
        need(self, self.localize_particles >= 2, "localize_particles", "integers >= 2")
        need(self, self.localize == "none" or (self.obs == "reactive" and self.backend == "raycast"), "localize",
             "'none' unless obs='reactive' and backend='raycast' (the filter reads eq. 5.13's 20 values and exact rays)")
        need(self, self.guide_to in ("waypoint", "goal"), "guide_to", "'waypoint', 'goal'")
        need(self, self.progress_weight >= 0, "progress_weight", ">= 0")
        need(self, self.backend in BACKENDS, "backend", ", ".join(map(repr, BACKENDS)))
        need(self, self.n_envs >= 1, "n_envs", "integers >= 1")
        need(self, self.num_updates >= 1, "num_updates", "integers >= 1")
        need(self, 0.0 <= self.gamma < 1.0, "gamma", "[0, 1)")
        need(self, self.maps_refresh_every >= 0, "maps_refresh_every", "integers >= 0")
        need(self, self.max_rounds >= 0, "max_rounds", "integers >= 0 (0 = no limit)")
        for name in ("temperature", "temperature_min", "epsilon_min"):
            need(self, getattr(self, name) >= 0, name, ">= 0")
        need(self, 0.0 <= self.epsilon <= 1.0, "epsilon", "[0, 1]")
        for name in ("temperature_decay", "epsilon_decay"):
            need(self, 0.0 < getattr(self, name) <= 1.0, name, "(0, 1]")

    def validate(self):
        self.validate_common()
        return self


class ParallelEnvs:
    """Mixin for a learner with ``self.config`` (a ``LearnerConfig``) and ``q_values(params, obs)``.

    The runner state it works on has fields ``env_state`` [N], ``obs`` [N, 20], ``key``,
    ``episodes`` (completed, all robots) and ``ep_return`` [N].
    """

    def _bind(self, config: LearnerConfig, env, env_params) -> None:
        """Keep the validated config and the env the driver built for it (``jaxnav.run.build``)."""
        self.config = config.validate()
        self.env, self.env_params = env, env_params

    # -- acting -----------------------------------------------------------------------------
    def exploration_value(self, episodes):
        """T or ε after ``episodes`` completed episodes: decays per round (``exploration.decayed``)."""
        c = self.config
        rounds = episodes.astype(jnp.float32) / c.n_envs
        if c.exploration == "boltzmann":
            return exploration.decayed(c.temperature, c.temperature_decay, c.temperature_min, rounds)
        return exploration.decayed(c.epsilon, c.epsilon_decay, c.epsilon_min, rounds)

    def choose(self, q, key=None, explore=None):
        """Greedy (``key`` None, eq. 5.16) or exploring (eq. 5.15 / ε-greedy) actions from Q [N, A]."""
        if key is None:
            return exploration.greedy(q)
        if self.config.exploration == "boltzmann":
            return exploration.boltzmann(key, q, explore)
        return exploration.epsilon_greedy(key, q, explore)

    def safe_rule(self, env_state, action, obs):
        """The executed actions: the goal-seeking rule in SS, ``action`` elsewhere (thesis §5.3.6).
        A guided env with its shield on (``jaxnav.guided``) also replaces actions that what the
        robot sensed (``obs``' rays, its belief) shows unsafe."""
        return jax.vmap(self.env.apply_safe_rule, in_axes=(0, 0, None, 0))(env_state, action, self.env_params, obs)

    def is_safe(self, env_state):
        return jax.vmap(self.env.is_safe, in_axes=(0, None))(env_state, self.env_params)

    def act(self, params, obs, env_state, key=None, explore=None):
        """Alg. 5.4 line 10 / Alg. 5.1 line 5 (``key`` given: explore) or Alg. 5.5 line 11 (greedy),
        then the safe-state rule."""
        return self.safe_rule(env_state, self.choose(self.q_values(params, obs), key, explore), obs)

    def policy(self, params):
        """Greedy navigation policy ``(obs [N,20], env_state [N]) -> actions [N]`` (Alg. 5.5)."""
        return lambda obs, env_state: self.act(params, obs, env_state)

    def sampling_policy(self, params, explore):
        """Exploring policy ``(obs, env_state, key) -> actions`` at temperature / ε ``explore``
        (eq. 5.15), with the safe-state rule: the thesis's "several runs" of Fig. 5.2."""
        return lambda obs, env_state, key: self.act(params, obs, env_state, key, jnp.float32(explore))

    # -- the envs ---------------------------------------------------------------------------
    def reset_envs(self, key, chunk: int = 4096):
        """(obs [N], env_state [N]): a new map and episode per robot, robot i from
        ``jax.random.split(key, N)[i]``, as one ``vmap(env.reset)`` over all N would give.

        A generator that draws batches itself (``generators.mixed.Mixed``: a static split by
        family) draws them in one ``env.reset_batch``. Otherwise, beyond ``chunk`` robots the maps
        are drawn at most ``chunk`` at a time (a ``fori_loop``), so the generator's temporaries
        (its candidate maps: ``tries`` x grid-sized float32 covers per robot, ~46 GiB at N = 65,536
        on thesis-250) scale with the chunk, not with N. Each robot's numbers are the same as in
        one vmap (bit-identical). Chunk j of m holds the robots j, j + m, j + 2m, ...: written in
        place into a [c, m] layout that is robot order as it stands (no copy), and whose chunks are
        spread over every device of a batch-sharded layout (each device draws its own robots).
        """
        n = self.config.n_envs
        if n <= chunk or getattr(getattr(self.env, "generator", None), "batch", None) is not None:
            return self.env.reset_batch(key, n, self.env_params)
        keys = jax.random.split(key, n)
        reset = jax.vmap(self.env.reset, in_axes=(0, None))
        m0 = -(-n // chunk)  # chunks; a divisor of n if one is near, else the last chunk is padded
        m = next((k for k in range(m0, min(n, 2 * m0) + 1) if n % k == 0), m0)
        c = -(-n // m)
        if c * m > n:
            keys = jnp.concatenate([keys, keys[:c * m - n]])
        keys = keys.reshape((c, m) + keys.shape[1:])  # robot i * m + j at [i, j]
        out = jax.eval_shape(reset, keys[:, 0], self.env_params)
        out = jax.tree.map(lambda s: jnp.zeros((s.shape[0], m) + s.shape[1:], s.dtype), out)

        def body(j, acc):
            part = reset(jax.lax.dynamic_index_in_dim(keys, j, axis=1, keepdims=False), self.env_params)
            return jax.tree.map(lambda a, p: jax.lax.dynamic_update_index_in_dim(a, p, j, axis=1), acc, part)

        out = jax.lax.fori_loop(0, m, body, out)
        out = jax.tree.map(lambda a: a.reshape((c * m,) + a.shape[2:]), out)
        return out if c * m == n else jax.tree.map(lambda a: a[:n], out)

    def refresh_maps(self, rs):
        """New maps for every robot (episodes in flight are cut; no transition spans the cut)."""
        key, k_env = jax.random.split(rs.key)
        obs, env_state = self.reset_envs(k_env)
        return rs.replace(env_state=env_state, obs=obs, key=key, ep_return=jnp.zeros_like(rs.ep_return))

    def step_envs(self, key, env_state, action):
        """One ``env.step`` of every robot: (obs, env_state, reward, terminated, truncated, info).

        With ``new_map_each_episode`` the robots whose episode ended restart on a new map
        (``redraw_maps``); ``info["final_observation"]`` is still the last one on the old map."""
        new_maps = getattr(self.config, "new_map_each_episode", False)
        if new_maps:
            key, k_map = jax.random.split(key)
        keys = jax.random.split(key, action.shape[0])
        out = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(keys, env_state, action, self.env_params)
        if not new_maps:
            return out
        obs, env_state, reward, term, trunc, info = out
        obs, env_state = self.redraw_maps(k_map, term | trunc, obs, env_state)
        return obs, env_state, reward, term, trunc, info

    def redraw_maps(self, key, done, obs, env_state):
        """Alg. 5.4 line 3 for the robots where ``done`` [N]: a new map and episode (``env.reset``).

        Only when some episode ended (``lax.cond``), and for at most ``NEW_MAP_SLOTS`` robots per step
        (N up to that): the first ones in robot order; any beyond restart on their old map (the env's
        auto-reset), so the map draws of a step cost as much as ``NEW_MAP_SLOTS`` resets, not N."""
        n = done.shape[0]
        k = min(n, NEW_MAP_SLOTS)

        def redraw(args):
            obs, st = args
            idx = jnp.nonzero(done, size=k, fill_value=n)[0]  # n: out of bounds, dropped by the scatter
            o_new, s_new = jax.vmap(self.env.reset, in_axes=(0, None))(jax.random.split(key, k), self.env_params)
            put = lambda a, b: a.at[idx].set(b, mode="drop")
            return put(obs, o_new), jax.tree.map(put, st, s_new)

        return jax.lax.cond(jnp.any(done), redraw, lambda args: args, (obs, env_state))

    @staticmethod
    def episode_metrics(rs, reward, term, trunc, info, loss, explore, safe):
        """Per-step metrics (``METRIC_KEYS``) and the updated (episodes, ep_return) bookkeeping."""
        done = term | trunc
        ep_ret = rs.ep_return + reward
        metrics = {
            "episodes": jnp.sum(done), "successes": jnp.sum(info["success"]), "collisions": jnp.sum(info["collision"]),
            "timeouts": jnp.sum(info["timeout"]), "return_sum": jnp.sum(jnp.where(done, ep_ret, 0.0)),
            "reward": jnp.mean(reward), "loss": loss, "explore": explore, "safe_fraction": jnp.mean(safe),
        }
        return metrics, rs.episodes + jnp.sum(done), jnp.where(done, 0.0, ep_ret)

    def run(self, rs, n: int):
        """``n`` update steps in one ``lax.scan`` (the driver jits this per chunk). With ``max_rounds``,
        the steps after that many rounds return the state unchanged (and zero metrics)."""
        limit = getattr(self.config, "max_rounds", 0) * self.config.n_envs
        if not limit:
            return jax.lax.scan(self.step, rs, None, length=n)

        def idle(rs):
            _, m = jax.eval_shape(self.step, rs)
            zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), m)
            return rs, dict(zeros, explore=self.exploration_value(rs.episodes).astype(m["explore"].dtype))

        return jax.lax.scan(lambda rs, _: jax.lax.cond(rs.episodes < limit, self.step, idle, rs), rs, None, length=n)

    def finished(self, rs) -> bool:
        """Whether ``max_rounds`` (if set) are done: the driver stops there (host-side check)."""
        limit = getattr(self.config, "max_rounds", 0) * self.config.n_envs
        return bool(limit) and int(rs.episodes) >= limit


def chunk_plan(config: LearnerConfig, start: int, n: int, chunk: int) -> list[tuple[int, bool]]:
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


def run_chunks(algo, rs, n: int, chunk: int | None = None):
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



def train_fn(algo):
    """PureJaxRL-style ``train(key) -> (runner state, metrics per update step)`` of a learner, map
    refreshes included, exactly as ``train.py`` runs it (``jax.jit(jax.vmap(train))`` over keys)."""

    def train(key):
        return run_chunks(algo, algo.init(key), algo.config.num_updates)

    return train
