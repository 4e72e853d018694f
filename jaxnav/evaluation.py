"""Evaluation of any policy on a seeded held-out map set (SPEC §3).

Per episode: success, collision, timeout, path length, SPL (success × L* / max(L, L*)), steps
and energy (distance + robot radius × |turning|). The optimal length L* is the exact optimum of
the disc robot at any heading, from its true start to the success disc around the goal
(``optimal``: a visibility graph around the boxes grown by r + d_col, the chamfered lower-bound
model, so no path the robot drives is shorter; cached by map content). ``L8``, the 8-connected
grid path between cell centres (``grid.shortest_path_length``, value iteration's own optimum),
is reported beside it.
Held-out maps come from their own key stream (``heldout_keys``), apart from training's.
"""
from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import grid, optimal

HELDOUT_STREAM = 0x4E41565F  # "NAV_": training keys never fold this in


def heldout_keys(seed: int, n: int) -> jax.Array:
    """Keys of the held-out maps: a stream disjoint from the training keys of any seed."""
    return jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), HELDOUT_STREAM), n)


def l8_length(m, resolution: float, robot_radius: float, target=None) -> jax.Array:
    """L8 (m): the 8-connected grid optimum (``grid.shortest_path_length``), jittable; vmap over maps."""
    return grid.shortest_path_length(m, resolution, robot_radius, target)


def optimal_lengths(maps, params, model: str = "lower") -> np.ndarray:
    """L* (m) of batched maps, for SPL: ``optimal.cached_lengths`` (host; doubled for a round trip)."""
    return optimal.cached_lengths(maps, params, model)


def rollout(env, params, policy: Callable, obs, state, key, max_steps: int, record: int = 0, stochastic: bool = False):
    """Run ``policy(obs [N,20], state [N]) -> actions [N]`` until each robot's first episode ends
    (``stochastic``: ``policy(obs, state, key)``, given a fresh key every step).

    Returns per-robot first-episode statistics and, for the first ``record`` robots, their
    positions [record, max_steps + 1, 2] (frozen after the episode ends).
    """
    n = obs.shape[0]

    def body(carry, k):
        obs, state, fin, out = carry
        if stochastic:
            k, k_act = jax.random.split(k)
            a = policy(obs, state, k_act)
        else:
            a = policy(obs, state)
        obs2, state2, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, n), state, a, params)
        done = (term | trunc) & ~fin
        out = {name: jnp.where(done, info[src], out[name]) for name, src in
               (("success", "success"), ("collision", "collision"), ("timeout", "timeout"),
                ("path_length", "path_length"), ("energy", "energy"), ("steps", "steps"))}
        pos = jnp.where((fin | done)[:, None], carry[1].pos, state2.pos)
        fin = fin | done
        return (obs2, state2, fin, out), pos[:record]

    zero_f = jnp.zeros((n,), jnp.float32)
    zero_b = jnp.zeros((n,), bool)
    out0 = {"success": zero_b, "collision": zero_b, "timeout": zero_b, "path_length": zero_f, "energy": zero_f,
            "steps": jnp.zeros((n,), jnp.int32)}
    (obs, state_end, fin, out), traj = jax.lax.scan(body, (obs, state, zero_b, out0), jax.random.split(key, max_steps))
    traj = jnp.concatenate([state.pos[None, :record], traj], axis=0).transpose(1, 0, 2)
    out["finished"] = fin
    return out, traj


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion k/n."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def mean_ci(x) -> tuple[float, float, float]:
    """Mean and its 95% normal-approximation interval."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return (float("nan"),) * 3
    m = float(x.mean())
    h = 1.96 * float(x.std(ddof=1)) / math.sqrt(x.size) if x.size > 1 else 0.0
    return m, m - h, m + h


def summarize(out: dict, l_opt, l8=None) -> dict:
    """Rates with Wilson CIs, SPL (against ``l_opt``, L*) and path statistics from ``rollout``
    outputs; with ``l8`` also the 8-connected optimum and SPL against it (``spl_l8``)."""
    out = {k: np.asarray(v) for k, v in out.items()}
    l_opt = np.asarray(l_opt, np.float64)
    n = int(out["success"].size)
    res = {"n_episodes": n}
    for k in ("success", "collision", "timeout"):
        c = int(out[k].sum())
        lo, hi = wilson(c, n)
        res[k] = {"rate": c / n, "ci95": [lo, hi], "count": c}
    succ = out["success"].astype(bool)
    length = out["path_length"].astype(np.float64)
    ok = np.isfinite(l_opt) & (l_opt > 0)
    spl = np.where(succ & ok, np.where(ok, l_opt, 0) / np.maximum(np.where(ok, l_opt, 1), length), 0.0)
    m, lo, hi = mean_ci(spl[ok])
    res["spl"] = {"mean": m, "ci95": [lo, hi], "maps_with_optimum": int(ok.sum())}
    # A successful path shorter than the optimum would mean a wrong yardstick (or a collision the
    # env missed): counted, so every evaluation checks it (0 expected; 1 mm slack for float32).
    res["shorter_than_optimum"] = int(np.sum(succ & ok & (length < np.where(ok, l_opt, 0.0) - 1e-3)))
    for k, arr in (("path_length", length), ("steps", out["steps"]), ("energy", out["energy"])):
        m, lo, hi = mean_ci(np.asarray(arr, np.float64)[succ]) if succ.any() else (float("nan"),) * 3
        res[k + "_successful"] = {"mean": m, "ci95": [lo, hi]}
    m, lo, hi = mean_ci(l_opt[ok])
    res["optimal_length"] = {"mean": m, "ci95": [lo, hi]}
    if l8 is not None:
        l8 = np.asarray(l8, np.float64)
        ok8 = np.isfinite(l8) & (l8 > 0)
        spl8 = np.where(succ & ok8, np.where(ok8, l8, 0) / np.maximum(np.where(ok8, l8, 1), length), 0.0)
        m, lo, hi = mean_ci(spl8[ok8])
        res["spl_l8"] = {"mean": m, "ci95": [lo, hi]}
        m, lo, hi = mean_ci(l8[ok8])
        res["l8_length"] = {"mean": m, "ci95": [lo, hi]}
    return res


def evaluate_policy(env, params, policy: Callable, keys: jax.Array, batch: int = 1000, record: int = 0):
    """One episode of ``policy`` on each held-out map of ``keys``, in jitted batches of ``batch`` maps.

    Returns ``(summary, first)``: ``summarize`` of all episodes (SPL against L*, ``optimal_lengths``,
    and against L8, both doubled for a round trip) and, for the first ``record`` maps of the first
    batch, ``(maps, positions [record, max_steps + 1, 2], per-episode outputs)`` for figures.
    """
    def run(k):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(k, params)
        out, traj = rollout(env, params, policy, obs, state, jax.random.fold_in(k[0], 1), params.max_steps, record)
        l8 = jax.vmap(lambda m: l8_length(m, params.resolution, params.robot_radius))(state.map)
        if params.round_trip:
            l8 = 2.0 * l8
        return out, traj, l8, state.map

    fn = jax.jit(run)
    outs, lopts, l8s, first = [], [], [], None
    for i in range(0, keys.shape[0], batch):
        o, traj, l8, maps = fn(keys[i:i + batch])
        o = jax.tree.map(np.asarray, o)
        outs.append(o)
        l8s.append(np.asarray(l8))
        lopts.append(optimal_lengths(maps, params))
        if first is None:
            first = (jax.tree.map(lambda x: np.asarray(x[:record]), maps), np.asarray(traj),
                     {k: v[:record] for k, v in o.items()})
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    return summarize(out, np.concatenate(lopts), np.concatenate(l8s)), first
