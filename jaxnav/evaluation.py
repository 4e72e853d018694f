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

from jaxnav import belief as bl
from jaxnav import grid, optimal
from jaxnav.sensors import ray_offsets_deg
from jaxnav.types import FREE, OBJECT, WALL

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


LOC_STEPS = (10, 25, 50, 100, 200, 400)  # steps of an episode at which a pose-belief env's estimate error is kept


def rollout(env, params, policy: Callable, obs, state, key, max_steps: int, record: int = 0, stochastic: bool = False,
            transitions: bool = False):
    """Run ``policy(obs [N,20], state [N]) -> actions [N]`` until each robot's first episode ends
    (``stochastic``: ``policy(obs, state, key)``, given a fresh key every step).

    Returns per-robot first-episode statistics (``success``, ``collision``, ``timeout``, ``path_length``,
    ``energy``, ``steps``, ``return``: the sum of the episode's rewards, and ``finished``) and, for the
    first ``record`` robots, their positions [record, max_steps + 1, 2]: the start, then the pose after
    each step (the last one the episode's end pose, before the auto-reset), frozen after the episode ends.
    ``transitions``: also return every step's transition, step axis first ([max_steps, N, ...]):
    ``obs``, ``action``, ``reward``, ``next_obs`` (the pre-reset observation), ``terminated``,
    ``prop`` (p_t of the state acted in) and ``valid`` (the step belongs to the first episode);
    the demonstrations of ``jaxnav.demos`` are these.
    An env with ``reports_est_error`` (the pose-belief wrappers of issue 17: ``info["est_error"]``, the
    distance of the filter's estimate from the true position) also gives ``est_error_at`` [N,
    len(LOC_STEPS)]: that distance after LOC_STEPS[j] steps of the first episode (its value at the end
    of the episode if it ended before; NaN beyond ``max_steps``), and ``est_error_end`` [N].
    """
    n = obs.shape[0]
    est = bool(getattr(env, "reports_est_error", False))  # a pose-belief env: info["est_error"] each step

    def body(carry, k):
        obs, state, fin, out, last = carry
        if stochastic:
            k, k_act = jax.random.split(k)
            a = policy(obs, state, k_act)
        else:
            a = policy(obs, state)
        obs2, state2, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, n), state, a, params)
        tr = (dict(obs=obs, action=a.astype(jnp.int32), reward=r, next_obs=info["final_observation"],
                   terminated=term, prop=state.prop.astype(jnp.int8), valid=~fin) if transitions else None)
        done = (term | trunc) & ~fin
        ret = out["return"] + jnp.where(fin, 0.0, r)
        out = {name: jnp.where(done, info[src], out[name]) for name, src in
               (("success", "success"), ("collision", "collision"), ("timeout", "timeout"),
                ("path_length", "path_length"), ("energy", "energy"), ("steps", "steps"))}
        out["return"] = ret
        if est:  # the estimate's error at LOC_STEPS of the first episode, and at its end
            t = carry[3]["est_t"] + (~fin).astype(jnp.int32)
            at = (t[:, None] == jnp.asarray(LOC_STEPS)[None, :]) & ~fin[:, None]
            out["est_t"] = t
            out["est_error_at"] = jnp.where(at, info["est_error"][:, None], carry[3]["est_error_at"])
            out["est_error_end"] = jnp.where(done, info["est_error"], carry[3]["est_error_end"])
        # The pose after the step (before an auto-reset), frozen once the first episode has ended.
        end = info["final_pos"] if "final_pos" in info else jnp.where(done[:, None], state.pos, state2.pos)
        pos = jnp.where(fin[:record, None], last, end[:record])
        fin = fin | done
        return (obs2, state2, fin, out, pos), (pos, tr)

    zero_f = jnp.zeros((n,), jnp.float32)
    zero_b = jnp.zeros((n,), bool)
    out0 = {"success": zero_b, "collision": zero_b, "timeout": zero_b, "path_length": zero_f, "energy": zero_f,
            "steps": jnp.zeros((n,), jnp.int32), "return": zero_f}
    if est:
        out0.update(est_t=jnp.zeros((n,), jnp.int32), est_error_end=zero_f,
                    est_error_at=jnp.full((n, len(LOC_STEPS)), jnp.nan, jnp.float32))
    keys = jax.random.split(key, max_steps)
    carry0 = (obs, state, zero_b, out0, state.pos[:record])
    if transitions:
        (obs, state_end, fin, out, _), (traj, trans) = jax.lax.scan(body, carry0, keys)
    else:
        # Stop once every robot's first episode has ended: the steps after it change nothing that is
        # returned (outputs and recorded poses are frozen), so this equals the scan over max_steps
        # bit for bit; a batch with a robot that times out still runs all max_steps.
        def cond(c):
            return (c[0] < max_steps) & ~jnp.all(c[1][2])

        def step(c):
            i, carry, buf = c
            carry, (pos, _) = body(carry, keys[i])
            return i + 1, carry, jax.lax.dynamic_update_index_in_dim(buf, pos, i, 0)

        buf0 = jnp.zeros((max_steps,) + state.pos[:record].shape, state.pos.dtype)
        i_end, (obs, state_end, fin, out, last), buf = jax.lax.while_loop(cond, step, (jnp.int32(0), carry0, buf0))
        after = jnp.arange(max_steps)[:, None, None] >= i_end
        traj, trans = jnp.where(after, last[None], buf), None
    traj = jnp.concatenate([state.pos[None, :record], traj], axis=0).transpose(1, 0, 2)
    out["finished"] = fin
    if est:  # a robot whose episode ended before a checkpoint keeps its last error (it is frozen there)
        t = out.pop("est_t")
        cps = jnp.asarray(LOC_STEPS)[None, :]
        before = fin[:, None] & (t[:, None] < cps) & (cps <= max_steps)
        out["est_error_at"] = jnp.where(before, out["est_error_end"][:, None], out["est_error_at"])
    return (out, traj, trans) if transitions else (out, traj)


def _rows_where(mask, a, b):
    """Pytree ``where`` of a per-robot mask [N] over leaves [N, ...]."""
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def perceived(obs: jax.Array, params) -> tuple[jax.Array, jax.Array]:
    """The readings (m from the rim) [..., n] and hit labels int8 [..., n] in an observation (eq. 5.13
    layout, and the guided one, which keeps it): WALL where the wall flag U_t is set, OBJECT for the
    other in-range readings, FREE where the ray read R (nothing in range)."""
    n = params.num_rays
    d = obs[..., :n]
    wall = obs[..., n + 2:2 * n + 2] > 0.5
    lab = jnp.where(wall, WALL, jnp.where(d < 1.0, OBJECT, FREE)).astype(jnp.int8)
    return d * params.max_range, lab


def record_episodes(env, params, policy: Callable, obs, state, key, max_steps: int, stride: int = 1) -> dict:
    """Record each robot's first episode under ``policy`` for ``viewer.animate`` (jittable; ``max_steps``
    and ``stride`` static). The same steps and keys as ``rollout``: one ``lax.scan`` over chunks of
    ``stride`` steps, each a ``lax.scan`` over its steps, so a belief snapshot costs one
    ``belief.logodds_grid`` per chunk, not per step.

    Returns arrays with the robot axis first; S = ``stride`` x ceil(max_steps / stride) steps (the
    steps past ``max_steps`` repeat the last values: every first episode has ended by then):

    - ``pos`` [N, S+1, 2], ``theta`` [N, S+1]: the start, then the pose after each step (before the
      auto-reset), frozen after the first episode ends; ``prop`` int8 [N, S+1]: p_t (SS..FS);
    - ``readings`` [N, S+1, n_rays] (m from the rim, as the robot read them) and ``labels`` int8
      [N, S+1, n_rays] (``perceived``);
    - belief envs (``belief.BeliefEnv``, ``guided.GuidedEnv``): ``belief`` int8 [N, S/stride + 1, H, W]
      at steps 0, stride, 2 stride, ...: -1 free, 0 unknown, +1 occupied (the sign of the log-odds;
      after the first episode, the belief before its last step); with a route belief also
      ``waypoint`` [N, S+1, 2] (the same: the last one is the waypoint before the last step);
    - first-episode outcomes [N]: ``success``, ``collision``, ``timeout``, ``steps``, ``path_length``.
    """
    if stride < 1:
        raise ValueError(f"stride={stride}: allowed values are integers >= 1")
    n = obs.shape[0]
    chunks = -(-max_steps // stride)
    keys = jax.random.split(key, max_steps)
    if chunks * stride > max_steps:  # steps after every episode has ended: any keys
        keys = jnp.concatenate([keys, jax.random.split(jax.random.fold_in(key, 1), chunks * stride - max_steps)])
    keys = keys.reshape((chunks, stride) + keys.shape[1:])
    is_belief = isinstance(env, bl.BeliefEnv)
    planned = is_belief and state.plan is not None

    def snapshot(rec_belief):
        b, t = rec_belief
        lay = env.layout(state.env.map.grid.shape[-2:])
        lg = jax.vmap(lambda b1, t1: bl.logodds_grid(b1, t1, lay, env.cfg, env.ev))(b, t)
        return jnp.sign(lg).astype(jnp.int8)

    def record(o, st, pos, theta, prop):
        d, lab = perceived(o, params)
        rec = {"pos": pos, "theta": theta, "readings": d, "labels": lab, "prop": prop.astype(jnp.int8)}
        if planned:
            rec["waypoint"] = st.plan.waypoint
        return rec

    def step(carry, k):
        obs, st, fin, out, last, frozen = carry
        a = policy(obs, st)
        obs2, st2, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, n), st, a, params)
        done = (term | trunc) & ~fin
        out = {name: jnp.where(done, info[name], out[name]) for name in out}
        rec = record(info["final_observation"], st2, info["final_pos"], info["final_theta"], info["prop"])
        if planned:  # at the last step the state already holds the next episode's route
            rec["waypoint"] = jnp.where(done[:, None], last["waypoint"], rec["waypoint"])
        rec = _rows_where(fin, last, rec)
        if is_belief:
            frozen = _rows_where(fin | done, frozen, (st2.belief, st2.env.time))
        return (obs2, st2, fin | done, out, rec, frozen), rec

    def chunk(carry, ks):
        carry, recs = jax.lax.scan(step, carry, ks)
        return carry, (recs, snapshot(carry[5]) if is_belief else None)

    zero_b = jnp.zeros((n,), bool)
    out0 = {"success": zero_b, "collision": zero_b, "timeout": zero_b,
            "path_length": jnp.zeros((n,), jnp.float32), "steps": jnp.zeros((n,), jnp.int32)}
    rec0 = record(obs, state, state.pos, state.theta, state.prop)
    frozen0 = (state.belief, state.env.time) if is_belief else None
    carry, (recs, snaps) = jax.lax.scan(chunk, (obs, state, zero_b, out0, rec0, frozen0), keys)
    out = carry[3]
    # [chunks, stride, N, ...] -> [N, S + 1, ...] with the start first
    for name, x in recs.items():
        x = jnp.concatenate([rec0[name][None], x.reshape((chunks * stride,) + x.shape[2:])], axis=0)
        out[name] = jnp.moveaxis(x, 0, 1)
    if is_belief:
        out["belief"] = jnp.moveaxis(jnp.concatenate([snapshot(frozen0)[None], snaps], axis=0), 0, 1)
    return out


def record_heldout(env, params, policy: Callable, keys: jax.Array, stride: int = 1) -> dict:
    """``record_episodes`` of ``policy`` on the held-out maps of ``keys`` (one jitted call; reset and
    rollout key as in ``evaluate_policy``, so a deterministic env and policy give its episodes),
    as numpy arrays plus what ``viewer.animate`` draws them with: ``maps`` (the batched ``Map``),
    ``stride``, ``max_steps``, ``ray_offsets_deg``, ``resolution`` and the robot's ``radius`` and
    ``max_range``."""
    def run(k):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(k, params)
        rec = record_episodes(env, params, policy, obs, state, jax.random.fold_in(k[0], 1), int(params.max_steps),
                              stride)
        return rec, state.map

    rec, maps = jax.jit(run)(keys)
    rec = jax.tree.map(np.asarray, rec)
    rec.update(maps=jax.tree.map(np.asarray, maps), stride=int(stride), max_steps=int(params.max_steps),
               ray_offsets_deg=ray_offsets_deg(params.num_rays, params.ray_fov_deg),
               radius=float(params.robot_radius), max_range=float(params.max_range),
               resolution=float(params.resolution))
    return rec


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
    if "est_error_at" in out:  # issue 17: the pose estimate's error over the episode (rollout's LOC_STEPS)
        res["localization"] = {}
        for j, t in enumerate(LOC_STEPS):
            e = out["est_error_at"][:, j].astype(np.float64)
            e = e[np.isfinite(e)]
            if e.size:
                res["localization"][str(t)] = {"median_m": float(np.median(e)), "p90_m": float(np.percentile(e, 90)),
                                               "below_1m": float(np.mean(e < 1.0)), "n": int(e.size)}
    if l8 is not None:
        l8 = np.asarray(l8, np.float64)
        ok8 = np.isfinite(l8) & (l8 > 0)
        spl8 = np.where(succ & ok8, np.where(ok8, l8, 0) / np.maximum(np.where(ok8, l8, 1), length), 0.0)
        m, lo, hi = mean_ci(spl8[ok8])
        res["spl_l8"] = {"mean": m, "ci95": [lo, hi]}
        m, lo, hi = mean_ci(l8[ok8])
        res["l8_length"] = {"mean": m, "ci95": [lo, hi]}
    return res


def evaluate_policy(env, params, policy: Callable, keys: jax.Array, batch: int = 1000, record: int = 0,
                    spl: bool = True):
    """One episode of ``policy`` on each held-out map of ``keys``, in jitted batches of ``batch`` maps.

    Returns ``(summary, first)``: ``summarize`` of all episodes (SPL against L*, ``optimal_lengths``,
    and against L8, both doubled for a round trip) and, for the first ``record`` maps of the first
    batch, ``(maps, positions [record, max_steps + 1, 2], per-episode outputs)`` for figures.
    ``spl=False`` skips L* (NaN: no SPL against it; SPL against L8 stays), for maps where the exact
    visibility graph is too slow on the host (clutter-250: ~3,600 nodes x 900 boxes, ~80 s a map).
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
        lopts.append(optimal_lengths(maps, params) if spl else np.full((keys[i:i + batch].shape[0],), np.nan))
        if first is None:
            first = (jax.tree.map(lambda x: np.asarray(x[:record]), maps), np.asarray(traj),
                     {k: v[:record] for k, v in o.items()})
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    return summarize(out, np.concatenate(lopts), np.concatenate(l8s)), first
