"""Demonstrations: (obs, action, reward, next_obs, done) recorded from a demonstrator (issue 18).

The thesis's abstract and §1.3 claim a robot that "acquires knowledge through expert
presentations" and learns from non-optimal ones; §5.4 extends NN learning "to a database of
available examples"; its review [72] seeds a replay store with 200 expert episodes. jaxnav has
perfect experts on every map, so demonstrations cost one jitted rollout:

- ``record(env, params, demonstrator, n, key)``: ``n`` robots on ``n`` maps (one ``reset_batch``,
  i.e. ``vmap(env.reset)``), each running its first episode under the demonstrator for the env's
  ``max_steps`` in one ``lax.scan`` (``evaluation.rollout`` with ``transitions=True``), then the
  steps after each episode's end are dropped on the host. Maps come from their own key stream
  (``DEMO_STREAM``), apart from the held-out maps (``evaluation.heldout_keys``).
- Demonstrators (``make_demonstrator``): ``vi`` the value-iteration planner (the optimal oracle,
  ``planners/vi_planner.py``: it sees the map), ``vi_noisy`` the same with probability ε a uniformly
  random action instead (the non-optimal expert; ε = ``DemoConfig.epsilon``, default 0.3),
  ``thermal`` the reactive IR wall follower (``planners/reactive.py``, thesis §6.3),
  ``belief_planner`` the belief planner (``planners/belief_planner.py``: it steers at the route
  belief's waypoint by what the robot sensed, never the true map; needs ``obs="guided"``, so it runs
  on the ``guided.GuidedEnv`` the guided learners train on and records their 21-value observation;
  its actions are a function of what the robot sensed, the natural expert for a guided learner),
  ``checkpoint`` the greedy policy of any trained learner (its network restored as eval.py does:
  ``jaxnav.run.demos.load_learner``).
- Safe-state rule (thesis §5.3.6): by default the demonstrator acts through the env's rule, so in
  SS the goal-seeking rule drives, as it does for the learners; the states a demonstration covers
  are then the ones a learner is asked about. ``prop`` (p_t of the state acted in) is stored so a
  learner can keep only its non-safe steps (the only ones it trains on).
- Files: ``save``/``load`` an ``.npz`` with the arrays and the ``DemoConfig`` (plus the env options
  the rewards were computed with, and ``FORMAT_VERSION``) as JSON; a missing, corrupt or
  incompatible file (another observation size) raises ``DemosError`` saying which and why.

CLI: ``python -m jaxnav.demos --profile small --demonstrator vi --episodes 200 --out demos.npz``
(``--demonstrator belief_planner --obs guided``: the guided learners' expert). This package is what the
learners read (``bc``, ``nnql``: it imports nothing of ``jaxnav.run``); building the env of a config and
restoring a checkpoint's learner are drivers' work, in ``jaxnav.run.demos`` (its ``collect(cfg)``), and
the CLI is ``__main__.py``.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Literal, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.checks import checker
from jaxnav.types import NUM_ACTIONS, SS

FORMAT_VERSION = 1
DEMO_STREAM = 0x44454D4F  # "DEMO": the maps of demonstrations, apart from training and held-out keys
DEMONSTRATORS = ("vi", "vi_noisy", "thermal", "belief_planner", "checkpoint")
ARRAYS = ("obs", "action", "reward", "next_obs", "done", "prop", "episode")  # per transition [M, ...]
EPISODE_ARRAYS = ("success", "collision", "timeout", "steps", "path_length")  # per episode [E]


class DemosError(ValueError):
    """A demonstrations file that is missing, corrupt, or does not fit the learner."""


@dataclass(frozen=True)
class DemoConfig:
    """What to record: the env (a learner's env options), the demonstrator, how many episodes."""

    profile: str = "small"
    """env profile (jaxnav.make name or scene:PATH)"""
    demonstrator: Literal["vi", "vi_noisy", "thermal", "belief_planner", "checkpoint"] = "vi"
    """'vi' (optimal planner), 'vi_noisy' (epsilon-random actions), 'thermal' (IR wall follower), 'belief_planner' (the planner on the belief route; obs='guided'), 'checkpoint' (a learner)"""
    episodes: int = 200
    """demonstrated episodes (one per map)"""
    seed: int = 0
    """seed of the demonstrated maps and of the noisy actions"""
    epsilon: float = 0.3
    """vi_noisy: probability of a uniformly random action each step"""
    checkpoint: Optional[str] = None
    """checkpoint: a run folder written by train.py (or its checkpoints/ folder)"""
    step: Optional[int] = None
    """checkpoint: the step to load (default the latest complete one)"""
    safe_rule: bool = True
    """the env's safe-state rule drives in SS (thesis §5.3.6), as for the learners"""
    obs: Literal["reactive", "guided"] = "reactive"
    """observation layout (a learner's 'obs' option)"""
    bearing: bool = False
    """with obs='guided': the waypoint's relative bearing too (a learner's 'bearing' option; 23 values)"""
    reward: Literal["thesis", "sparse"] = "sparse"
    """reward recorded (Table 5.1 'thesis', or 'sparse' +1/-1): a learner that uses the rewards must match"""
    progress_weight: float = 0.1
    """reward per step length of progress toward the goal, added to the reward"""

    def validate(self) -> "DemoConfig":
        need = checker(self, "")
        need(self.demonstrator in DEMONSTRATORS, "demonstrator", ", ".join(map(repr, DEMONSTRATORS)))
        need(self.episodes >= 1, "episodes", "integers >= 1")
        need(0.0 <= self.epsilon <= 1.0, "epsilon", "[0, 1]")
        need(self.obs in ("reactive", "guided"), "obs", "'reactive', 'guided'")
        need(self.demonstrator != "belief_planner" or self.obs == "guided", "obs",
             "'guided' with demonstrator='belief_planner' (it plans on the guided env's route belief)")
        need(self.reward in ("thesis", "sparse"), "reward", "'thesis', 'sparse'")
        need(self.progress_weight >= 0, "progress_weight", ">= 0")
        need((self.checkpoint is not None) == (self.demonstrator == "checkpoint"), "checkpoint",
             "a run folder with demonstrator='checkpoint', None otherwise")
        return self


@dataclass(frozen=True)
class Demos:
    """Recorded transitions [M, ...] (``ARRAYS``), per-episode outcomes [E] and the recording config.

    ``done`` is 1.0 where the next state is terminal (WS/FS): a truncated step bootstraps, as in the
    learners; ``next_obs`` is the pre-reset observation (``info["final_observation"]``).
    """

    obs: np.ndarray  # float32 [M, O]
    action: np.ndarray  # int32 [M]
    reward: np.ndarray  # float32 [M]
    next_obs: np.ndarray  # float32 [M, O]
    done: np.ndarray  # float32 [M]
    prop: np.ndarray  # int8 [M]: p_t of the state acted in (SS..FS)
    episode: np.ndarray  # int32 [M]: which episode (0..E-1)
    success: np.ndarray  # bool [E]
    collision: np.ndarray  # bool [E]
    timeout: np.ndarray  # bool [E]
    steps: np.ndarray  # int32 [E]
    path_length: np.ndarray  # float32 [E]
    config: dict  # DemoConfig fields + env options + format_version

    @property
    def n(self) -> int:
        return int(self.action.shape[0])

    @property
    def obs_size(self) -> int:
        return int(self.obs.shape[1])

    def first(self, episodes: int) -> "Demos":
        """The first ``episodes`` episodes (for "how much does a demonstration buy" sweeps)."""
        keep = self.episode < episodes
        arr = {k: getattr(self, k)[keep] for k in ARRAYS}
        ep = {k: getattr(self, k)[:episodes] for k in EPISODE_ARRAYS}
        return Demos(**arr, **ep, config=dict(self.config, episodes=int(min(episodes, self.success.shape[0]))))

    def trained(self, safe_rule: bool) -> dict:
        """The transitions a learner trains on, as arrays: with the safe-state rule on, only the
        non-safe ones (thesis §5.3.6: SS steps are driven by the rule and never trained on)."""
        keep = (self.prop != SS) if safe_rule else np.ones_like(self.done, bool)
        return {k: getattr(self, k)[keep] for k in ("obs", "action", "reward", "next_obs", "done")}


# -- demonstrators -----------------------------------------------------------------------------
def _nav_state(state):
    """The plain ``EnvState`` of a (possibly belief/guided) env state."""
    return getattr(state, "env", state)


def _through_rule(env, params, act: Callable, use_rule: bool) -> Callable:
    if not use_rule:
        return act
    return lambda obs, state, key: jax.vmap(env.apply_safe_rule, in_axes=(0, 0, None, 0))(
        state, act(obs, state, key), params, obs)


def make_demonstrator(cfg: DemoConfig, env, params, learner=None, learner_params=None) -> Callable:
    """``prepare(obs [N], state [N]) -> policy(obs, state, key) -> actions [N]`` (traceable).

    ``prepare`` sees the reset states (the maps) once: ``vi`` plans V on each map there.
    ``learner``/``learner_params``: the restored learner for ``checkpoint`` (``jaxnav.run.demos.load_learner``).
    """
    from jaxnav.planners import reactive
    from jaxnav.planners.vi_planner import VIPlanner

    use_rule = cfg.safe_rule and bool(params.safe_rule)
    name = cfg.demonstrator
    if name in ("vi", "vi_noisy"):
        planner = VIPlanner(getattr(env, "env", env), params)
        eps = float(cfg.epsilon) if name == "vi_noisy" else 0.0

        def prepare(obs, state):
            act = planner.policy(planner.plan(_nav_state(state).map))

            def policy(obs, state, key):
                a = act(obs, _nav_state(state))
                if eps > 0.0:
                    k_flip, k_rand = jax.random.split(key)
                    flip = jax.random.uniform(k_flip, a.shape) < eps
                    a = jnp.where(flip, jax.random.randint(k_rand, a.shape, 0, NUM_ACTIONS), a)
                return a

            return _through_rule(env, params, policy, use_rule)

        return prepare
    if name == "thermal":
        act = reactive.make_policy(params)
        return lambda obs, state: _through_rule(env, params, lambda o, s, k: act(o, s), use_rule)
    if name == "belief_planner":
        from jaxnav.guided import GuidedEnv
        from jaxnav.planners import belief_planner

        if not isinstance(env, GuidedEnv):
            raise DemosError("demonstrator='belief_planner' records on a guided env (obs='guided': "
                             f"jaxnav.guided.GuidedEnv); got {type(env).__name__}")
        act = belief_planner.make_policy(env, params)
        # Through the rule, the guided env's shield sees the planner's own (safe) choice and keeps it;
        # in SS the waypoint-seeking rule drives, as for the guided learners.
        return lambda obs, state: _through_rule(env, params, lambda o, s, k: act(o, s), use_rule)
    if learner is None:
        raise ValueError("demonstrator='checkpoint' needs the restored learner (jaxnav.run.demos.load_learner)")
    greedy = learner.policy(learner_params)  # the learner applies its own safe-state rule
    return lambda obs, state: (lambda o, s, k: greedy(o, s))


# -- recording ---------------------------------------------------------------------------------
def record(env, params, prepare: Callable, n: int, key: jax.Array, max_steps: int | None = None) -> dict:
    """Record one episode on each of ``n`` maps (jitted; vmap over robots, ``lax.scan`` over steps).

    Returns numpy arrays: the transitions of the first episodes (``ARRAYS``, [M, ...], robot-major:
    episode 0's steps first) and the per-episode outcomes (``EPISODE_ARRAYS``, [n]).
    """
    from jaxnav import evaluation

    steps = int(params.max_steps if max_steps is None else max_steps)
    k_maps, k_roll = jax.random.split(key)

    def run(k_maps, k_roll):
        obs, state = env.reset_batch(k_maps, n, params)
        out, _, tr = evaluation.rollout(env, params, prepare(obs, state), obs, state, k_roll, steps,
                                        stochastic=True, transitions=True)
        return out, tr

    out, tr = jax.tree.map(np.asarray, jax.jit(run)(k_maps, k_roll))
    valid = tr["valid"].T  # [n, T], robot-major
    pick = lambda x: np.moveaxis(x, 0, 1)[valid]
    arrays = dict(obs=pick(tr["obs"]).astype(np.float32), action=pick(tr["action"]).astype(np.int32),
                  reward=pick(tr["reward"]).astype(np.float32), next_obs=pick(tr["next_obs"]).astype(np.float32),
                  done=pick(tr["terminated"]).astype(np.float32), prop=pick(tr["prop"]).astype(np.int8),
                  episode=np.broadcast_to(np.arange(n, dtype=np.int32)[:, None], valid.shape)[valid])
    arrays.update(success=out["success"].astype(bool), collision=out["collision"].astype(bool),
                  timeout=out["timeout"].astype(bool), steps=out["steps"].astype(np.int32),
                  path_length=out["path_length"].astype(np.float32))
    return arrays


def collect(cfg: DemoConfig, env, params, learner=None, learner_params=None, meta: dict | None = None) -> Demos:
    """Record the demonstrations ``cfg`` describes on ``env``/``params`` (``learner``/``learner_params``:
    the restored learner of ``demonstrator='checkpoint'``; ``meta``: extra config entries). A config alone
    (its env built, a checkpoint restored): ``jaxnav.run.demos.collect``."""
    cfg = cfg.validate()
    prepare = make_demonstrator(cfg, env, params, learner, learner_params)
    arrays = record(env, params, prepare, cfg.episodes, jax.random.fold_in(jax.random.PRNGKey(cfg.seed), DEMO_STREAM))
    config = dict(asdict(cfg), **(meta or {}), format_version=FORMAT_VERSION, obs_size=int(arrays["obs"].shape[1]),
                  env_reward=str(params.reward), env_progress_weight=float(params.progress_weight),
                  env_safe_rule=bool(params.safe_rule), max_steps=int(params.max_steps))
    return Demos(**arrays, config=config)


# -- files -------------------------------------------------------------------------------------
def save(path, demos: Demos) -> Path:
    """Write ``demos`` to ``path`` (.npz, compressed): the arrays and the config as JSON."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: getattr(demos, k) for k in ARRAYS + EPISODE_ARRAYS}
    tmp = path.with_name(path.name + ".tmp.npz")
    try:  # a file at ``path`` is whole or absent: written beside it, renamed only when complete
        np.savez_compressed(tmp, **arrays, config=np.array(json.dumps(demos.config)))
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load(path, obs_size: int | None = None) -> Demos:
    """Read a demonstrations file; ``DemosError`` if it is missing, corrupt, of another format
    version, or (``obs_size`` given) holds observations of another size than the learner's."""
    path = Path(path)
    if not path.is_file():
        raise DemosError(f"demos file {path} does not exist (record one with: python -m jaxnav.demos --out {path})")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        config = json.loads(str(data.pop("config")))
        if not isinstance(config, dict):
            raise ValueError(f"its config is a {type(config).__name__}, not a JSON object")
    except Exception as e:  # a damaged zip fails in many ways: BadZipFile, zlib.error, EOFError, TokenError, ...
        raise DemosError(f"demos file {path} is corrupt or not a jaxnav demos file ({type(e).__name__}: "
                         f"{str(e)[:120]})") from None
    missing = [k for k in ARRAYS + EPISODE_ARRAYS if k not in data]
    if missing:
        raise DemosError(f"demos file {path} lacks the arrays {missing}: not a jaxnav demos file")
    if config.get("format_version") != FORMAT_VERSION:
        raise DemosError(f"demos file {path} has format_version {config.get('format_version')!r}; this jaxnav "
                         f"reads {FORMAT_VERSION}: record it again")
    m = data["action"].shape[0]
    if data["obs"].ndim != 2 or any(data[k].shape[0] != m for k in ARRAYS) or data["next_obs"].shape != data["obs"].shape:
        raise DemosError(f"demos file {path} is corrupt: its arrays do not have one row per transition")
    if obs_size is not None and data["obs"].shape[1] != obs_size:
        raise DemosError(f"demos file {path} holds observations of {data['obs'].shape[1]} values (recorded with "
                         f"obs={config.get('obs')!r} on {config.get('profile')!r}); the learner takes {obs_size}: "
                         f"record demonstrations with the learner's observation layout")
    return Demos(**{k: data[k] for k in ARRAYS + EPISODE_ARRAYS}, config=config)


def for_learner(path, env_params, obs_size: int, rewards: bool) -> dict:
    """The transitions a learner on ``env_params`` trains on, from the file ``path`` (``load``, checked
    against ``obs_size``; ``Demos.trained`` with the env's safe-state rule). ``rewards``: the learner
    bootstraps from the stored rewards, so they must come from its own reward settings, else
    ``DemosError`` naming both."""
    d = load(path, obs_size)
    if rewards:
        mine = (str(env_params.reward), round(float(env_params.progress_weight), 6))
        theirs = (d.config.get("env_reward"), round(float(d.config.get("env_progress_weight", -1.0)), 6))
        if mine != theirs:
            raise DemosError(f"demos file {path} was recorded with reward={theirs[0]!r}, progress_weight={theirs[1]}; "
                             f"this learner uses reward={mine[0]!r}, progress_weight={mine[1]}: record them with the "
                             f"learner's reward (python -m jaxnav.demos --reward ... --progress-weight ...)")
    out = d.trained(bool(env_params.safe_rule))
    if out["action"].shape[0] == 0:
        raise DemosError(f"demos file {path} holds no transition the learner trains on (all in the safe state SS)")
    return out


def summary(demos: Demos) -> str:
    c = demos.config
    return (f"{c['demonstrator']} on {c['profile']}: {demos.success.shape[0]} episodes, {demos.n} transitions "
            f"({int(np.sum(demos.prop != SS))} non-safe), success {100 * demos.success.mean():.1f}%, "
            f"collision {100 * demos.collision.mean():.1f}%")
