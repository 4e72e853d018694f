"""Maximum-entropy inverse RL on each map's grid MDP (issue 18; thesis §1.1.3 names inverse RL,
§1.3 contribution 3: infer the rewards behind demonstrations; Ziebart et al. 2008, 2010).

The MDP is ``planners/dp.py``'s: the free cells of the planning grid (obstacles grown by the robot
radius), the 8 king moves ``dp.MOVES`` (a move is allowed when its target, and for a diagonal
both side cells, are free), deterministic transitions, the goal cell absorbing.

**Reward** r_w(s, a) = wᵀφ(s) + w_ℓ ψ(a) over the documented state features ``FEATURES`` (φ [H, W, F]):

- ``step``: 1 on every cell (its weight is a per-step cost);
- ``near_wall``: an obstacle within d_cozy of the cell (the DS band of eq. 5.14, on the raw grid);
- ``in_range``: an obstacle within the sensor range R (the CS band);
- ``progress``: 1 − L8(s)/max L8, L8(s) the 8-connected path length to the goal (1 at the goal,
  0 far away or where the goal is unreachable): progress toward the goal;
- ``goal``: the cell centre within d_win of the goal (WS).

and one **move feature** ψ(a) (``MOVE_FEATURES``, weight last in w): ``move_length``, the move's length
in cells (1 straight, √2 diagonal), so r_w(s, a) = wᵀφ(s) + w_ℓ ψ(a). State features alone cannot
express the expert's criterion: a per-step cost ranks paths by their number of moves, the expert by
their length (with the state features alone the learned policy took the expert's move on 54-56%
of the visited cells on ``small`` maps, however long it trained).

**Soft value iteration** (discounted, γ = ``irl_gamma``, ``soft_iters`` Jacobi sweeps on the device):
Q(s, a) = r(s) + γ V(s'_a) for allowed a, V(s) = log Σ_a exp Q(s, a), V(goal) = r(goal) (the
episode ends there), π_w(a | s) = exp(Q(s, a) − V(s)).

**Gradient**: with the start cells ρ₀ of the demonstrations, the γ-weighted log-likelihood of the
expert's paths, L(w) = Σ_t γᵗ log π_w(a_t | s_t), telescopes (deterministic moves, V(goal) = r(goal)) to
μ_Eᵀw − Σ ρ₀ V_w, and ∂V_w(s₀)/∂w = E_π[Σ_t γᵗ φ(s_t)] (the soft-max's derivative is π), so

    ∇L = μ_E − μ_π,   μ = Σ_t γᵗ Σ_s D_t(s) φ(s),   D_{t+1}(s') = Σ_{s ≠ goal, a} D_t(s) π(a | s) [s'_a = s'],

the expert's and the soft policy's discounted feature counts (``horizon`` steps of the forward
pass; mass reaching the goal is counted once and leaves). Adam ascends it (``lr``).

**Expert**: the optimal (shortest-path) policy of the grid MDP, ``dp.value_iteration`` +
``dp.greedy_policy`` — the grid form of the ``vi`` demonstrator — from the map's start cell
(``starts='start'``) or from every free cell (``'all'``, uniform ρ₀: every state demonstrated).
Its counts μ_E come from the same forward pass with the one-hot policy.

``agreement(w)``: the fraction of the cells the expert visits (from ρ₀) where the optimal policy
of the learned reward (hard VI on r_w, same sweeps with max) takes a move optimal for the expert
(``ties="exact"``: where the expert's own tie-broken move is among the learned reward's best).
``policy(w)`` drives the env's robot on it: every step it solves the hard VI of its map (so it
is slow on large maps: ``soft_iters`` sweeps per robot per step) and takes the env action whose
predicted pose keeps clear of obstacles and lands on the cell of highest value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxnav import geometry, grid, world
from jaxnav.env import EnvWrapper
from jaxnav.types import EnvStateView
from jaxnav.checks import require_option as need
from jaxnav.learners.common import LearnerConfig, ParallelEnvs, train_fn
from jaxnav.planners import dp

FEATURES = ("step", "near_wall", "in_range", "progress", "goal")
MOVE_FEATURE_NAMES = ("move_length",)
MOVE_FEATURES = jnp.asarray(dp.MOVE_CELLS, jnp.float32)[:, None]  # ψ [8, 1]: a move's length in cells (1 or √2)
NEG = -1e9  # log of a zero probability (finite: keeps gradients and sums NaN-free)


@dataclass(frozen=True)
class IRLConfig(LearnerConfig):
    """MaxEnt IRL settings; ``n_envs`` maps are demonstrated, ``num_updates`` gradient steps."""

    lr: float = 0.05
    """Adam step on w"""
    irl_gamma: float = 0.95
    """discount of the soft MDP (its horizon ~ 1/(1 - gamma) moves)"""
    soft_iters: int = 200
    """Jacobi sweeps of soft (and hard) value iteration"""
    horizon: int = 200
    """steps of the forward pass (discounted feature counts)"""
    starts: Literal["start", "all"] = "all"
    """expert paths from the map's start cell, or from every free cell"""
    move_feature: bool = True
    """the move feature ``move_length`` beside the state features (False: state features alone, the ablation)"""

    def validate(self) -> "IRLConfig":
        self.validate_common()
        need(self, self.lr > 0, "lr", "> 0")
        need(self, 0.0 < self.irl_gamma < 1.0, "irl_gamma", "(0, 1)")
        need(self, self.soft_iters >= 1, "soft_iters", "integers >= 1")
        need(self, self.horizon >= 1, "horizon", "integers >= 1")
        need(self, self.starts in ("start", "all"), "starts", "'start', 'all'")
        return self


def train_py_defaults(**overrides) -> IRLConfig:
    """``python train.py --algo maxent_irl``: 32 'small' maps, 300 gradient steps."""
    return IRLConfig(**{**dict(env="small", n_envs=32, num_updates=300), **overrides})


# -- the grid MDP (unbatched [H, W]; vmap over maps) ---------------------------------------------
def _shift(a: jax.Array, dy: int, dx: int, fill) -> jax.Array:
    """b[r, c] = a[r + dy, c + dx] (``fill`` outside)."""
    h, w = a.shape[:2]
    p = jnp.pad(a, ((1, 1), (1, 1)) + ((0, 0),) * (a.ndim - 2), constant_values=fill)
    return p[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def allowed_moves(free: jax.Array) -> jax.Array:
    """bool [8, H, W]: move k allowed from the cell (dp's rule: target and diagonal sides free)."""
    out = []
    for dy, dx in dp.MOVES:
        ok = free & _shift(free, dy, dx, False)
        if dy and dx:
            ok = ok & _shift(free, dy, 0, False) & _shift(free, 0, dx, False)
        out.append(ok)
    return jnp.stack(out)


def soft_values(r: jax.Array, allowed: jax.Array, goal: jax.Array, gamma: float, iters: int, hard: bool = False,
                r_move: jax.Array | None = None):
    """(V [H, W], Q [8, H, W]) of soft (``hard``: ordinary, max) value iteration on reward r [H, W]
    (module docstring) plus ``r_move`` [8] for taking move k (None: 0); Q is NEG where a move is not
    allowed; a cell without moves keeps V = r."""
    is_goal = jnp.zeros(r.shape, bool).at[goal[0], goal[1]].set(True)
    has = jnp.any(allowed, axis=0)
    r_move = jnp.zeros(len(dp.MOVES), r.dtype) if r_move is None else r_move

    def q_of(v):
        return jnp.stack([jnp.where(allowed[k], r + r_move[k] + gamma * _shift(v, dy, dx, 0.0), NEG)
                          for k, (dy, dx) in enumerate(dp.MOVES)])

    def sweep(_, v):
        q = q_of(v)
        nv = jnp.max(q, axis=0) if hard else jax.nn.logsumexp(q, axis=0)
        return jnp.where(is_goal | ~has, r, nv)

    v = jax.lax.fori_loop(0, iters, sweep, r)
    return v, q_of(v)


def soft_policy(v: jax.Array, q: jax.Array) -> jax.Array:
    """π(a | s) = exp(Q − V) [8, H, W] (0 where not allowed)."""
    return jnp.exp(jnp.minimum(q - v[None], 0.0))


def occupancy(rho0: jax.Array, pi: jax.Array, goal: jax.Array, gamma: float, horizon: int) -> jax.Array:
    """Σ_t γᵗ D_t [H, W]: the discounted state visitation from ρ₀ under π [8, H, W]; mass at the goal
    is counted once and leaves (the episode ends)."""
    not_goal = jnp.ones(rho0.shape, rho0.dtype).at[goal[0], goal[1]].set(0.0)

    def step(carry, _):
        d, disc, acc = carry
        acc = acc + disc * d
        d = d * not_goal
        nd = sum(_shift(d * pi[k], -dy, -dx, 0.0) for k, (dy, dx) in enumerate(dp.MOVES))
        return (nd, disc * gamma, acc), None

    (_, _, acc), _ = jax.lax.scan(step, (rho0, jnp.float32(1.0), jnp.zeros_like(rho0)), None, length=horizon)
    return acc


def feature_counts(occ: jax.Array, phi: jax.Array, psi: jax.Array | None = None, pi: jax.Array | None = None,
                   goal: jax.Array | None = None) -> jax.Array:
    """μ = Σ_s occ(s) φ(s) [F]; with move features ``psi`` [8, M] (and the policy π [8, H, W] and goal
    cell that took the moves) also Σ_{s ≠ goal} occ(s) Σ_a π(a | s) ψ(a) [M] after them: the
    discounted counts of the moves taken (none at the goal, where the episode ends)."""
    mu = jnp.einsum("hw,hwf->f", occ, phi)
    if psi is None:
        return mu
    moving = occ.at[goal[0], goal[1]].set(0.0)
    return jnp.concatenate([mu, jnp.einsum("hw,khw,km->m", moving, pi, psi)])


def rewards(w, phi, psi=None):
    """(r [H, W], r_move [8] or None) of weights w: the state part φ(s)ᵀw[:F], the move part ψ(a)ᵀw[F:]."""
    f = phi.shape[-1]
    return phi @ w[:f], (None if psi is None else psi @ w[f:])


def objective(w, phi, allowed, goal, rho0, mu_e, gamma: float, iters: int, psi=None):
    """L(w) = μ_Eᵀw − Σ_s ρ₀(s) V_w(s): the γ-weighted log-likelihood of the expert's paths."""
    r, r_move = rewards(w, phi, psi)
    v, _ = soft_values(r, allowed, goal, gamma, iters, r_move=r_move)
    return mu_e @ w - jnp.sum(rho0 * v)


def gradient_and_objective(w, phi, allowed, goal, rho0, mu_e, gamma: float, iters: int, horizon: int, psi=None):
    """(∇L = μ_E − μ_π, L(w)) from one soft VI: μ_π the soft policy's discounted feature counts from ρ₀
    (the learner's step, one map); ``psi`` [8, M]: move features (their weights last in w)."""
    r, r_move = rewards(w, phi, psi)
    v, q = soft_values(r, allowed, goal, gamma, iters, r_move=r_move)
    pi = soft_policy(v, q)
    g = mu_e - feature_counts(occupancy(rho0, pi, goal, gamma, horizon), phi, psi, pi, goal)
    return g, mu_e @ w - jnp.sum(rho0 * v)


def gradient(w, phi, allowed, goal, rho0, mu_e, gamma: float, iters: int, horizon: int, psi=None):
    """∇L = μ_E − μ_π (``gradient_and_objective``)."""
    return gradient_and_objective(w, phi, allowed, goal, rho0, mu_e, gamma, iters, horizon, psi)[0]


def one_hot_policy(moves: jax.Array, allowed: jax.Array) -> jax.Array:
    """[8, H, W] one-hot of a deterministic move index per cell (−1: none)."""
    return (jnp.arange(8)[:, None, None] == moves[None]).astype(jnp.float32) * allowed


def map_features(m, params) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(φ [H, W, F], free [H, W], goal cell, start cell) of map ``m`` (``FEATURES``)."""
    res = params.resolution
    free, goal, start = grid.planning_grid(m, res, params.robot_radius)
    occ = m.grid != 0
    near = grid.inflate(occ, int(math.ceil(params.d_cozy / res)))
    in_range = grid.inflate(occ, int(math.ceil(params.max_range / res)))
    l8, _, _ = dp.value_iteration(free, goal, dp.DPConfig(), res)
    ok = jnp.isfinite(l8)
    top = jnp.max(jnp.where(ok, l8, 0.0))
    progress = jnp.where(ok, 1.0 - l8 / jnp.maximum(top, res), 0.0)
    h, w = free.shape
    yy, xx = jnp.meshgrid((jnp.arange(h) + 0.5) * res, (jnp.arange(w) + 0.5) * res, indexing="ij")
    at_goal = jnp.hypot(xx - m.goal[0], yy - m.goal[1]) <= params.d_win
    phi = jnp.stack([jnp.ones((h, w)), near, in_range, progress, at_goal], axis=-1).astype(jnp.float32)
    return phi * free[..., None], free, goal, start


def expert_policy(free, goal, res: float) -> tuple[jax.Array, jax.Array]:
    """The grid MDP's optimal moves: the expert's move [H, W] (``dp.greedy_policy`` of
    ``dp.value_iteration``; ties: the lowest move index) and every optimal move, bool [8, H, W]
    (Q within 1e-4 cells of the best: octile paths tie often, and the expert is indifferent)."""
    v, _, _ = dp.value_iteration(free, goal, dp.DPConfig(), res)
    q = dp.q_values(v, free, dp.DPConfig(), res)
    best = q <= jnp.min(q, axis=0, keepdims=True) + 1e-4 * res
    return dp.greedy_policy(v, free, goal, dp.DPConfig(), res), best & jnp.isfinite(q)


@struct.dataclass
class MDPs:
    phi: jax.Array  # float32 [N, H, W, F]
    allowed: jax.Array  # bool [N, 8, H, W]
    goal: jax.Array  # int32 [N, 2]
    rho0: jax.Array  # float32 [N, H, W]: start distribution of the expert's paths
    expert: jax.Array  # int32 [N, H, W]: the expert's move (-1: none)
    expert_best: jax.Array  # bool [N, 8, H, W]: the moves optimal for the expert (its ties)
    occ_e: jax.Array  # float32 [N, H, W]: the expert's discounted visitation
    mu_e: jax.Array  # float32 [N, F]


@struct.dataclass
class RunnerState:
    params: Any  # w [F]
    opt_state: Any
    mdps: MDPs
    key: jax.Array
    t: jax.Array
    episodes: jax.Array


class MaxEntIRL(ParallelEnvs):
    """MaxEnt IRL learner: ``init(key)``, ``run(state, n)``, ``refresh_maps``, ``policy(w)``."""

    name = "maxent_irl"
    batched_fields = ("mdps",)

    def __init__(self, config: IRLConfig, env, env_params):
        self._bind(config, env, env_params)
        self.tx = optax.adam(config.lr)
        self.psi = MOVE_FEATURES if config.move_feature else None  # ψ [8, M] of the reward's move part

    def mdps(self, key) -> MDPs:
        """The demonstrated grid MDPs of ``n_envs`` maps drawn from ``key`` (with the expert's counts)."""
        c, p = self.config, self.env_params
        _, st = self.reset_envs(key)
        maps = getattr(st, "env", st).map

        def one(m):
            phi, free, goal, start = map_features(m, p)
            allowed = allowed_moves(free)
            moves, best = expert_policy(free, goal, p.resolution)
            if c.starts == "all":
                rho0 = (free & (moves >= 0)).astype(jnp.float32)
                rho0 = rho0 / jnp.maximum(jnp.sum(rho0), 1.0)
            else:
                rho0 = jnp.zeros(free.shape, jnp.float32).at[start[0], start[1]].set(1.0)
            pi_e = one_hot_policy(moves, allowed)
            occ = occupancy(rho0, pi_e, goal, c.irl_gamma, c.horizon)
            return MDPs(phi=phi, allowed=allowed, goal=goal, rho0=rho0, expert=moves, expert_best=best, occ_e=occ,
                        mu_e=feature_counts(occ, phi, self.psi, pi_e, goal))

        return jax.vmap(one)(maps)

    def init(self, key):
        k_w, k_maps, k_run = jax.random.split(key, 3)
        n_w = len(FEATURES) + (len(MOVE_FEATURE_NAMES) if self.psi is not None else 0)
        w = 0.01 * jax.random.normal(k_w, (n_w,), jnp.float32)
        return RunnerState(params=w, opt_state=self.tx.init(w), mdps=self.mdps(k_maps), key=k_run, t=jnp.int32(0),
                           episodes=jnp.int32(0))

    def refresh_maps(self, rs):
        key, k = jax.random.split(rs.key)
        return rs.replace(mdps=self.mdps(k), key=key)

    def _grad_one(self, w, mdp: MDPs):
        c = self.config
        return gradient_and_objective(w, mdp.phi, mdp.allowed, mdp.goal, mdp.rho0, mdp.mu_e, c.irl_gamma,
                                      c.soft_iters, c.horizon, self.psi)

    def step(self, rs: RunnerState, _=None):
        """One Adam ascent step on the mean log-likelihood over the maps."""
        g, ll = jax.vmap(self._grad_one, in_axes=(None, 0))(rs.params, rs.mdps)
        updates, opt_state = self.tx.update(-jnp.mean(g, axis=0), rs.opt_state, rs.params)
        w = optax.apply_updates(rs.params, updates)
        z = jnp.int32(0)
        metrics = {"episodes": z, "successes": z, "collisions": z, "timeouts": z, "return_sum": jnp.float32(0.0),
                   "reward": jnp.float32(0.0), "loss": -jnp.mean(ll), "explore": jnp.float32(0.0),
                   "safe_fraction": jnp.float32(0.0)}
        return rs.replace(params=w, opt_state=opt_state, key=rs.key, t=rs.t + 1), metrics

    def agreement(self, w, mdps: MDPs, ties: str = "expert") -> jax.Array:
        """Fraction of expert-visited cells where the optimal policy of r_w agrees with the expert.

        ``ties="expert"``: the learned policy's move (the best Q of r_w; its own ties: the lowest
        index) is one of the expert's optimal moves (the expert is indifferent among them);
        ``"exact"``: the expert's own move is among the learned reward's best (within 1e-5)."""
        c = self.config

        def one(m: MDPs):
            r, r_move = rewards(w, m.phi, self.psi)
            v, q = soft_values(r, m.allowed, m.goal, c.irl_gamma, c.soft_iters, hard=True, r_move=r_move)
            if ties == "exact":
                qe = jnp.take_along_axis(q, jnp.maximum(m.expert, 0)[None], axis=0)[0]
                ok = qe >= jnp.max(q, axis=0) - 1e-5
            else:
                mine = jnp.argmax(q, axis=0)
                ok = jnp.take_along_axis(m.expert_best, mine[None], axis=0)[0]
            visited = (m.occ_e > 0) & (m.expert >= 0)
            return jnp.sum(ok & visited), jnp.sum(visited)

        a, n = jax.vmap(one)(mdps)
        return jnp.sum(a) / jnp.maximum(jnp.sum(n), 1)

    def policy(self, w):
        """Drive on the optimal values of r_w: every step, hard VI on the robot's map, then the env
        action whose noise-free next pose keeps clear (> d_col) and lands on the best cell."""
        c, p = self.config, self.env_params

        def one(st):
            es = getattr(st, "env", st)
            phi, free, goal, _ = map_features(es.map, p)
            r, r_move = rewards(w, phi, self.psi)
            v, _ = soft_values(r, allowed_moves(free), goal, c.irl_gamma, c.soft_iters, hard=True, r_move=r_move)
            v = jnp.where(free, v, NEG)
            theta = world.wrap_angle(es.theta + world.TURNS)
            pos = es.pos[None, :] + (world.STEP_SIGN * p.step_length)[:, None] * geometry.unit(theta)
            clear = jax.vmap(world.clearance, in_axes=(0, None, None, None))(pos, es.map, es.discs, p)
            h, wd = v.shape
            cell = jnp.clip(jnp.floor(pos[:, ::-1] / p.resolution).astype(jnp.int32), 0, jnp.array([h - 1, wd - 1]))
            score = v[cell[:, 0], cell[:, 1]] - 1e-3 * jnp.abs(world.TURNS)
            score = jnp.where(clear > p.d_col, score, 2 * NEG)
            return jnp.argmax(score).astype(jnp.int32)

        return lambda obs, env_state: jax.vmap(one)(env_state)


def make_train(config: IRLConfig, env, env_params):
    """PureJaxRL-style ``train(key) -> (RunnerState, metrics per update step)``."""
    return train_fn(MaxEntIRL(config, env, env_params))


# -- training on the learned reward ------------------------------------------------------------
@struct.dataclass
class IRLRewardState(EnvStateView):
    """The env state plus its map's IRL features φ [H, W, F] (computed when the map is drawn)."""

    env: Any
    phi: jax.Array


class IRLRewardEnv(EnvWrapper):
    """A ``NavEnv`` whose reward is MaxEnt IRL's learned one (issue 18, item 4: "then NNQL trained on
    the learned reward"; ``LearnerConfig.irl_reward``).

    Per step: ``scale`` × r_w(s', a) + the env's sparse terms (+1 on reaching the goal, -1 on a
    collision: the grid MDP that r_w was learned on has no collisions, and its episode ends at the
    goal). r_w(s', a) = wᵀφ(cell of the pose after the step) + w_ℓ × the distance moved in cells (the
    move feature, when the IRL run had it). ``scale`` makes a straight one-cell move's constant part
    (w_step + w_ℓ) cost 0.01: the grid MDP has no collisions, and with a larger step cost ending an
    episode early in a collision (-1) pays (trained so, NNQL learned to crash: 81.5% collisions);
    at 0.01 a collision weighs as much as 100 moves and Q-targets stay inside NNQL's [-1, 1]. The features
    φ of a map (``map_features``: one value iteration) are computed when the map is drawn and ride
    in the state; the auto-reset keeps the map and so its φ. The env must be built with
    ``reward="sparse"`` and ``progress_weight=0`` (``run.build.make_env`` does).
    """

    def __init__(self, env, params, w, move_feature: bool = True):
        w = jnp.asarray(w, jnp.float32)
        n_w = len(FEATURES) + (len(MOVE_FEATURE_NAMES) if move_feature else 0)
        if w.shape != (n_w,):
            raise ValueError(f"irl_reward: the IRL weights have shape {tuple(w.shape)}; allowed is ({n_w},) "
                             f"(features {FEATURES + (MOVE_FEATURE_NAMES if move_feature else ())})")
        if params.reward != "sparse" or params.progress_weight != 0.0:
            raise ValueError(f"irl_reward: the env's own reward must be 'sparse' without progress "
                             f"(got reward={params.reward!r}, progress_weight={params.progress_weight})")
        self.env, self.w, self.move_feature = env, w, move_feature
        straight = float(w[0] + (w[len(FEATURES)] if move_feature else 0.0))  # r_w's part of a straight move
        self.scale = 0.01 / max(abs(straight), 1e-9)

    def _wrap(self, obs, es, params):
        return obs, IRLRewardState(env=es, phi=map_features(es.map, params)[0])

    def reset(self, key, params=None):
        params = self.default_params if params is None else params
        return self._wrap(*self.env.reset(key, params), params)

    def reset_batch(self, key, n: int, params=None):
        params = self.default_params if params is None else params
        obs, es = self.env.reset_batch(key, n, params)
        return obs, IRLRewardState(env=es, phi=jax.vmap(lambda m: map_features(m, params)[0])(es.map))

    def learned_reward(self, phi, pos_before, pos_after, params):
        """r_w of the step from ``pos_before`` to ``pos_after`` (unscaled)."""
        h, w = phi.shape[:2]
        cell = jnp.clip(jnp.floor(pos_after[::-1] / params.resolution).astype(jnp.int32), 0, jnp.array([h - 1, w - 1]))
        f = len(FEATURES)
        r = phi[cell[0], cell[1]] @ self.w[:f]
        if self.move_feature:
            r = r + self.w[f] * jnp.linalg.norm(pos_after - pos_before) / params.resolution
        return r

    def step(self, key, state: IRLRewardState, action, params=None):
        params = self.default_params if params is None else params
        obs, es, reward, term, trunc, info = self.env.step(key, state.env, action, params)
        r = self.learned_reward(state.phi, state.env.pos, info["final_pos"], params)
        info = dict(info, irl_reward=r)
        return obs, state.replace(env=es), reward + self.scale * r, term, trunc, info

    def safe_action(self, state):
        return self.env.safe_action(state.env)

    def is_safe(self, state, params=None):
        return self.env.is_safe(state.env, params)

    def apply_safe_rule(self, state, action, params=None, obs=None):
        return self.env.apply_safe_rule(state.env, action, params, obs)
