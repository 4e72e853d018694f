"""jaxnav next to its peers, in one run on one machine, reported as ratios (issue 6, part 2).

1. **Env throughput vs JaxMARL's JaxNav** (``jaxmarl.environments.jaxnav.JaxNav``). Both are
   stepped with uniform random actions inside one ``jax.jit(lax.scan(jax.vmap(step)))`` over N
   parallel envs, the observation and reward folded into a per-env checksum (so the rays are
   not dead code), compile excluded. Two rows:

   a. **9 beams** both: jaxnav's thesis layout (9 rays, 40° apart over 360°, R = 6 m) against
      JaxNav with ``lidar_num_beams=9`` and ``lidar_angle_factor=8/9`` (its beams are
      ``linspace(-π·f, π·f, beams)``; f = 8/9 puts 9 distinct beams 40° apart, the same layout).
   b. **200 beams**: JaxNav's default lidar (200 beams ``linspace(-π, π, 200)``, i.e. 199
      distinct directions 1.81° apart, 6 m) against jaxnav with ``num_rays=200``,
      ``ray_fov_deg=360`` (200 rays 1.8° apart) and R = 6 m.

   JaxNav is a multi-agent env; it runs with ``num_agents=1`` (one robot per env, as jaxnav)
   and discrete actions (15). Two JaxNav variants are timed:

   - ``JaxNav restart``: ``step_env`` plus a restart at the episode's start state with its cached
     start observation when the episode ends: what jaxnav's ``step`` does (restart on the same
     map, cached reset observation). The like-for-like comparison; the issue's target
     (jaxnav >= 5x) is checked against it.
   - ``JaxNav step``: the library's own ``step`` (``MultiAgentEnv.step``), whose auto-reset calls
     ``reset`` -- a new map and start/goal (with a flood fill) -- on every step, selected when
     done. This is what JaxMARL's training loops run.

   What each casts against: JaxNav samples each beam at ``lidar_range_resolution`` = 0.05 m
   steps (120 points per beam over 6 m, from the robot's centre) and looks each point up in its
   occupancy grid (11 x 11 cells of 1 m by default, border walls plus up to 30 % random filled
   cells); a wall thinner than a sample step along the beam can be missed and a reading is
   quantised to 0.05 m. jaxnav's rays are exact: analytic slab tests against the map's box list
   (a union of exactly the occupied cells), range R measured from the robot's rim (0.5 m
   radius), plus the map border and the goal's line-of-sight ray. jaxnav maps: ``thesis-250``
   (250 x 250 cells, 10-30 random rectangles, K = 32 boxes), ``small`` (32 x 32 cells, K = 8)
   and the ``tiny`` scene (12 x 10 cells), the last two with R = 6 m, the closest in size to
   JaxNav's 11 x 11 maps. The cost of a jaxnav ray grows with K, not with the grid size.

2. **Training throughput**: jaxnav's NNQL (``train_py_defaults()``, its jitted ``run(state,
   steps)`` chunk) next to rejax's DQN on gymnax ``CartPole-v1``, in env steps per second of
   training (collection + replay + SGD), compile excluded. Rejax rows: its published CartPole
   DQN config (``configs/gymnax/cartpole.yaml``: 10 envs, batch 100, 5 SGD steps per vector
   step, dueling 64x64 network) and rejax matched to jaxnav's settings (same N, batch 2048, 1
   SGD step per vector step, buffer 200 000, learning after 2048 transitions).

Timing: each contender is compiled (``lower().compile()``, timed apart), called once to warm
up, then timed in ``--repeats`` rounds that interleave all contenders of a comparison (the
order rotates each round; the machine is shared). One round of a contender is ``k`` calls,
``k`` fixed per contender so that a round lasts at least ``--min-time`` seconds. Reported:
median and best steps/s and the **ratio of medians** (jaxnav / peer).

Run it in a separate environment with the peers installed (``pip install -e ".[bench]"``)::

    python -m benchmarks.peers                 # full run, writes results/peers_<device>.{md,json}
    python -m benchmarks.peers --quick         # smoke test (N = 64, no files)
"""
from __future__ import annotations

import argparse
import importlib.metadata as md
import math
import os
import statistics
import time

from benchmarks import common

TARGET = 5.0  # jaxnav >= 5x JaxNav's steps/s at equal beams and N (issue 6)
PKGS = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "jaxmarl", "gymnax", "rejax", "distrax", "jaxnav")
TINY_SCENE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes", "tiny.txt")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.peers", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--n-envs", type=int, nargs="+", default=[64, 1024, 4096], help="parallel envs (env section)")
    p.add_argument("--beams", type=int, nargs="+", default=[9, 200], choices=(9, 200), help="rows of the env section")
    p.add_argument("--steps", type=int, default=10, help="env steps per jitted call (scan length)")
    p.add_argument("--repeats", type=int, default=5, help="interleaved timed rounds per contender")
    p.add_argument("--min-time", type=float, default=0.3, help="seconds a timed round lasts at least")
    p.add_argument("--jaxnav-profiles", nargs="+", default=["thesis-250", "small", f"scene:{TINY_SCENE}"],
                   help="jaxnav maps (profiles or scene:PATH); all but thesis-250 get max_range=6")
    p.add_argument("--map-pool", type=int, default=1024, help="distinct jaxnav maps drawn; larger N tile them")
    p.add_argument("--train-n-envs", type=int, nargs="+", default=[1024, 4096], help="parallel envs (training section)")
    p.add_argument("--train-steps", type=int, default=25, help="update steps (vector env steps) per training call")
    p.add_argument("--skip-env", action="store_true")
    p.add_argument("--skip-train", action="store_true")
    p.add_argument("--no-jaxmarl-step", action="store_true", help="skip the 'JaxNav step' (new map every step) variant")
    common.add_output_args(p, "peers", "smoke test: N=64, 2 rounds, training N=256, no files")
    a = p.parse_args(argv)
    if a.quick:
        a.n_envs, a.repeats, a.min_time, a.train_n_envs, a.train_steps = [64], 2, 0.05, [256], 10
    return a


def versions() -> dict:
    out = {}
    for name in PKGS:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


# -- contenders -------------------------------------------------------------------------------
class Contender:
    """A jitted call ``carry -> carry`` doing ``work`` env steps, and its first carry."""

    def __init__(self, name, lib, fn, carry, work, info):
        self.name, self.lib, self.fn, self.carry, self.work, self.info = name, lib, fn, carry, work, info
        self.times: list[float] = []
        self.calls = 1
        self.compiled = None

    def compile(self):
        import jax

        if getattr(self, "compiled", None) is None:
            t0 = time.perf_counter()
            self.compiled = self.fn.lower(self.carry).compile()
            self.compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.carry = jax.block_until_ready(self.compiled(self.carry))
        self.warm_s = time.perf_counter() - t0

    def calibrate(self, min_time):
        self.calls = max(1, math.ceil(min_time / max(self.warm_s, 1e-6)))

    def round(self):
        import jax

        t0 = time.perf_counter()
        for _ in range(self.calls):
            self.carry = self.compiled(self.carry)
        jax.block_until_ready(self.carry)
        self.times.append(time.perf_counter() - t0)

    def summary(self) -> dict:
        rates = [self.work * self.calls / t for t in self.times]
        return {"name": self.name, "lib": self.lib, **self.info, "work_per_call": self.work, "calls_per_round": self.calls,
                "compile_s": round(self.compile_s, 3), "warm_call_s": round(self.warm_s, 4),
                "round_s": [round(t, 4) for t in self.times],
                "steps_per_s_median": statistics.median(rates), "steps_per_s_best": max(rates)}


def jaxnav_env_contender(profile: str, n: int, steps: int, beams: int, pool_n: int, cache: dict) -> Contender:
    import jax
    import jax.numpy as jnp

    import jaxnav

    over = {} if profile == "thesis-250" else {"max_range": 6.0}
    if beams != 9:
        over.update(num_rays=beams, ray_fov_deg=360.0)
    env, params = jaxnav.make(profile, **over)
    if profile not in cache:  # maps drawn once per profile (the ray layout does not change them)
        env9, params9 = jaxnav.make(profile, **{k: v for k, v in over.items() if k == "max_range"})
        cache[profile] = common.draw_pool(env9, params9, pool_n, min(pool_n, 1024))
    pool = cache[profile]
    st = common.states_for(pool, n, env, params, recompute_obs=beams != 9)  # this layout's cached reset observation
    roll = common.make_rollout(env, params, n, steps)  # jit(scan(vmap(step))), state donated

    def call(c):
        s, acc, key = c
        key, sub = jax.random.split(key)
        s, a, _ = roll(s, sub)
        return s, acc + a, key

    m = jax.tree.map(lambda x: x[0], pool.map)
    info = {"profile": profile, "n_envs": n, "beams": beams, "max_range_m": params.max_range,
            "map_cells": list(m.grid.shape), "boxes_K": int(m.boxes.shape[-1]),
            "obs_size": int(jaxnav.env.obs_size(params))}
    label = profile if not profile.startswith("scene:") else "scene " + os.path.basename(profile)
    return Contender(f"jaxnav {label}", "jaxnav", jax.jit(call, donate_argnums=0),
                     (st, jnp.zeros((n,), jnp.float32), jax.random.PRNGKey(1)), n * steps, info)


def jaxmarl_env_contender(beams: int, n: int, steps: int, restart: bool) -> Contender:
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.jaxnav import JaxNav

    env = JaxNav(num_agents=1, act_type="Discrete", lidar_num_beams=beams,
                 lidar_angle_factor=(beams - 1) / beams if beams == 9 else 1.0)
    agent = env.agents[0]
    n_act = env.agent_action_space().n
    obs, st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    obs0 = obs[agent]

    def one(k, s, s0, o0):
        ka, ks = jax.random.split(k)
        act = {agent: jax.random.randint(ka, (), 0, n_act)}
        if restart:  # jaxnav's semantics: restart at the episode start, cached start observation
            o, s1, r, d, _ = env.step_env(ks, s, act)
            done = d["__all__"]
            s1 = jax.tree.map(lambda a, b: jax.lax.select(done, a, b), s0, s1)
            o = jnp.where(done, o0, o[agent])
        else:  # the library's step: auto-reset draws a new scenario (map, start, goal)
            o, s1, r, d, _ = env.step(ks, s, act)
            o = o[agent]
        return s1, o.sum() + r[agent]

    vone = jax.vmap(one)

    def call(c):
        s, s0, o0, acc, key = c
        key, sub = jax.random.split(key)

        def body(carry, k):
            s, acc = carry
            s, x = vone(jax.random.split(k, n), s, s0, o0)
            return (s, acc + x), None

        (s, acc), _ = jax.lax.scan(body, (s, acc), jax.random.split(sub, steps))
        return s, s0, o0, acc, key

    carry = (st, jax.tree.map(jnp.copy, st), obs0, jnp.zeros((n,), jnp.float32), jax.random.PRNGKey(1))
    info = {"profile": "JaxNav default map (Grid-Rand-Poly 11x11, fill 0.3)", "n_envs": n, "beams": beams,
            "max_range_m": float(env.lidar_max_range), "map_cells": list(st.map_data.shape[1:]),
            "samples_per_beam": int(env.lidar_ranges.shape[0]),
            "distinct_beam_directions": int(len({round(float(a) % (2 * math.pi), 5) for a in env.lidar_angles})),
            "obs_size": int(obs0.shape[-1]), "variant": "restart" if restart else "step"}
    name = "JaxNav restart" if restart else "JaxNav step"
    return Contender(name, "jaxmarl", jax.jit(call, donate_argnums=0), carry, n * steps, info)


def nnql_contender(n: int, steps: int) -> Contender:
    import jax

    from jaxnav.learners.nnql import train_py_defaults
    from jaxnav.run.build import make_learner

    cfg = train_py_defaults(n_envs=n, num_updates=10 ** 6)
    algo = make_learner("nnql", cfg)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    # One call = ``steps`` update steps (each: one env step of all N robots + SGD); the state is
    # returned (the metrics are dropped, as the rejax chunk returns only its train state).
    fn = jax.jit(lambda s: algo.run(s, steps)[0], donate_argnums=0)
    info = {"env": cfg.env, "n_envs": n, "batch_size": cfg.batch_size, "updates_per_env_step": cfg.updates_per_step,
            "replay_capacity": cfg.replay_capacity, "learning_starts": cfg.learning_starts,
            "network": f"20-{cfg.hidden}-8 {cfg.activation}", "optimizer": cfg.optimizer}
    return Contender(f"jaxnav NNQL N={n}", "jaxnav", fn, rs, n * steps, info)


def rejax_contender(label: str, cfg: dict, iters: int) -> Contender:
    import jax
    from rejax import DQN

    algo = DQN.create(**cfg)
    ts = jax.tree.map(jax.numpy.copy, algo.init_state(jax.random.PRNGKey(0)))  # q and target params share buffers: copy to donate
    chunk = jax.jit(lambda t: jax.lax.fori_loop(0, iters, lambda _, x: algo.train_iteration(x), t), donate_argnums=0)
    t0 = time.perf_counter()
    compiled = chunk.lower(ts).compile()
    compile_s = time.perf_counter() - t0
    while int(ts.global_step) <= algo.fill_buffer:  # fill the buffer first: time learning, not filling
        ts = compiled(ts)
    info = {"env": "gymnax CartPole-v1", "n_envs": algo.num_envs, "batch_size": algo.batch_size,
            "updates_per_env_step": algo.num_epochs, "replay_capacity": algo.buffer_size,
            "learning_starts": algo.fill_buffer, "network": cfg.get("agent", "QNetwork") + " 4-64-64-2 swish",
            "optimizer": "adam", "config": {k: v for k, v in cfg.items() if k != "env"}}
    c = Contender(label, "rejax", chunk, ts, algo.num_envs * iters, info)
    c.compiled, c.compile_s = compiled, compile_s
    return c


REJAX_CARTPOLE = dict(  # rejax configs/gymnax/cartpole.yaml, dqn entry
    env="CartPole-v1", agent="DuelingQNetwork", agent_kwargs={"activation": "swish"}, num_envs=10,
    buffer_size=50_000, fill_buffer=5_000, batch_size=100, max_grad_norm=10.0, learning_rate=0.001, num_epochs=5,
    total_timesteps=100_000, polyak=0.98, eps_start=1.0, eps_end=0.05, exploration_fraction=0.5, gamma=0.99,
    ddqn=True, normalize_observations=False)


def rejax_matched(n: int) -> dict:
    return {**REJAX_CARTPOLE, "agent": "QNetwork", "num_envs": n, "batch_size": 2048, "num_epochs": 1,
            "buffer_size": 200_000, "fill_buffer": 2048, "total_timesteps": 10 ** 8}


# -- running ----------------------------------------------------------------------------------
def run_group(title: str, contenders: list[Contender], repeats: int, min_time: float) -> list[dict]:
    for c in contenders:
        c.compile()
        c.calibrate(min_time)
        print(f"  [{title}] {c.name:>26s}: compile {c.compile_s:6.2f} s, warm call {c.warm_s:.3f} s, "
              f"{c.calls} call(s)/round", flush=True)
    for r in range(repeats):
        k = r % len(contenders)
        for c in contenders[k:] + contenders[:k]:
            c.round()
    out = []
    for c in contenders:
        s = c.summary()
        out.append(s)
        print(f"  [{title}] {c.name:>26s}: {s['steps_per_s_median']:>14,.0f} steps/s median "
              f"({s['steps_per_s_best']:,.0f} best)", flush=True)
    import jax
    for c in contenders:  # checksums must be finite (the observation was consumed)
        leaves = [x for x in jax.tree.leaves(c.carry) if getattr(x, "dtype", None) is not None and x.dtype.kind == "f"]
        if leaves and not all(bool(jax.numpy.isfinite(x).all()) for x in leaves[-1:]):
            raise FloatingPointError(f"{c.name}: non-finite checksum")
        c.carry = c.compiled = None
    return out


def ratio_rows(group: list[dict], section: str, key: dict) -> list[dict]:
    ours = [g for g in group if g["lib"] == "jaxnav"]
    peers = [g for g in group if g["lib"] != "jaxnav"]
    rows = []
    for a in ours:
        for b in peers:
            rows.append({"section": section, **key, "jaxnav": a["name"], "peer": b["name"],
                         "jaxnav_steps_per_s": a["steps_per_s_median"], "peer_steps_per_s": b["steps_per_s_median"],
                         "ratio": a["steps_per_s_median"] / b["steps_per_s_median"]})
    return rows


def markdown(ratios: list[dict], groups: list[dict]) -> str:
    """Env table (one row per jaxnav map, both JaxNav variants), training table, training settings."""
    out = []
    env = [r for r in ratios if r["section"] == "env"]
    if env:
        out += ["**Env throughput** (steps/s, median of interleaved rounds; ratio = jaxnav / JaxNav)", "",
                "| beams | N | jaxnav map | jaxnav | JaxNav restart | ratio | target (>= 5x) | JaxNav step | ratio |",
                "|---:|---:|---|---:|---:|---:|---|---:|---:|"]
        keys = []
        for r in env:
            k = (r["beams"], r["n_envs"], r["jaxnav"])
            if k not in keys:
                keys.append(k)
        for beams, n, name in keys:
            by = {r["peer"]: r for r in env if (r["beams"], r["n_envs"], r["jaxnav"]) == (beams, n, name)}
            rs, st = by.get("JaxNav restart"), by.get("JaxNav step")
            ours = (rs or st)["jaxnav_steps_per_s"]
            cell = lambda r: (common.fmt_rate(r["peer_steps_per_s"]), f"{r['ratio']:.2f}x") if r else ("-", "-")
            tgt = ("MET" if rs["ratio"] >= TARGET else "NOT MET") if rs else "-"
            out.append(f"| {beams} | {n} | {name.removeprefix('jaxnav ')} | {common.fmt_rate(ours)} | "
                       f"{' | '.join(cell(rs))} | {tgt} | {' | '.join(cell(st))} |")
        out.append("")
    train = [r for r in ratios if r["section"] == "train"]
    if train:
        out += ["**Training throughput** (env steps/s of training, median of interleaved rounds)", "",
                "| N | jaxnav | jaxnav steps/s | peer | peer steps/s | ratio (jaxnav / peer) |",
                "|---:|---|---:|---|---:|---:|"]
        for r in train:
            out.append(f"| {r['n_envs']} | {r['jaxnav']} | {common.fmt_rate(r['jaxnav_steps_per_s'])} | {r['peer']} | "
                       f"{common.fmt_rate(r['peer_steps_per_s'])} | {r['ratio']:.2f}x |")
        out += ["", "Training settings:", "",
                "| contender | env | envs | batch | SGD steps per vector step | replay | learning starts | network |",
                "|---|---|---:|---:|---:|---:|---:|---|"]
        for g in groups:
            for c in g["contenders"] if g["section"] == "train" else []:
                out.append(f"| {c['name']} | {c['env']} | {c['n_envs']} | {c['batch_size']} | {c['updates_per_env_step']} "
                           f"| {c['replay_capacity']} | {c['learning_starts']} | {c['network']} ({c['optimizer']}) |")
    return "\n".join(out)


def main(argv=None):
    args = parse_args(argv)
    import jax

    vers = versions()
    print(f"backend={jax.default_backend()} device={jax.devices()[0].device_kind}  versions={vers}", flush=True)
    save = common.wants_files(args)
    command = common.command("peers", argv)
    load_start = common.loadavg()
    groups, ratios = [], []

    def report(final: bool):
        table = markdown(ratios, groups)
        if save:
            meta = {"command": command, "complete": final, "args": vars(args), "versions": vers,
                    "loadavg_at_start": load_start, "machine": common.describe(), "groups": groups, "notes": NOTES + [
                        f"Peer versions: jaxmarl {vers['jaxmarl']}, gymnax {vers['gymnax']}, rejax {vers['rejax']}, "
                        f"distrax {vers['distrax']}; jax {vers['jax']}, flax {vers['flax']}, optax {vers['optax']}. "
                        f"Load average at start: {load_start}.",
                        "" if final else "**Incomplete run**: only the rows above were measured."]}
            return table, common.save_results(args.name, ratios, meta, table, results_dir=args.results_dir)
        return table, None

    if not args.skip_env:
        pool_cache: dict = {}
        for beams in args.beams:
            for n in args.n_envs:
                cs = [jaxnav_env_contender(p, n, args.steps, beams, min(args.map_pool, max(args.n_envs)), pool_cache)
                      for p in args.jaxnav_profiles]
                cs.append(jaxmarl_env_contender(beams, n, args.steps, restart=True))
                if not args.no_jaxmarl_step:
                    cs.append(jaxmarl_env_contender(beams, n, args.steps, restart=False))
                g = run_group(f"env {beams} beams N={n}", cs, args.repeats, args.min_time)
                groups.append({"section": "env", "beams": beams, "n_envs": n, "contenders": g})
                ratios.extend(ratio_rows(g, "env", {"n_envs": n, "beams": beams}))
                report(final=False)
    if not args.skip_train:
        for n in args.train_n_envs:
            cs = [nnql_contender(n, args.train_steps),
                  rejax_contender(f"rejax DQN matched N={n}", rejax_matched(n), args.train_steps)]
            if n == args.train_n_envs[0]:
                cs.append(rejax_contender("rejax DQN CartPole config (10 envs)", REJAX_CARTPOLE, 500))
            g = run_group(f"train N={n}", cs, args.repeats, args.min_time)
            groups.append({"section": "train", "n_envs": n, "contenders": g})
            ratios.extend(ratio_rows(g, "train", {"n_envs": n}))
            report(final=False)
    table, paths = report(final=True)
    common.print_table(table, paths)
    return ratios


NOTES = [
    "steps/s = env steps (N x scan steps x calls) / wall time of one timed round; the contenders of one "
    "comparison are timed in interleaved rounds (order rotated each round); ratio = ratio of the medians. "
    "Compile time excluded (reported per contender in the JSON).",
    "env, 9 beams: jaxnav's thesis layout (9 rays 40 deg apart, 360 deg) vs JaxNav lidar_num_beams=9, "
    "lidar_angle_factor=8/9 (9 distinct beams 40 deg apart). env, 200 beams: JaxNav's default lidar (200 beams "
    "over [-pi, pi], 199 distinct directions) vs jaxnav num_rays=200, ray_fov_deg=360. Range 6 m both (JaxNav from "
    "the robot centre, jaxnav from the rim of its 0.5 m robot). JaxNav num_agents=1, 15 discrete actions; jaxnav 8.",
    "Exactness: jaxnav's ray casts are exact (analytic slab tests against boxes that are exactly the occupied "
    "cells, plus border and the goal line-of-sight ray). JaxNav samples each beam every 0.05 m (120 grid "
    "look-ups per beam): readings quantised to 0.05 m, thin wall corners can be missed.",
    "'JaxNav restart' = step_env + restart at the episode start with the cached start observation (jaxnav's "
    "auto-reset semantics; the target is checked against it). 'JaxNav step' = the library's step, which draws a "
    "new scenario (map, start, goal, flood-fill validity check) every step for its auto-reset.",
    "jaxnav maps: thesis-250 (250x250 cells, K=32 boxes); small (32x32, K=8) and scene tiny (12x10) with "
    "max_range=6. JaxNav: its default Grid-Rand-Poly 11x11 map (1 m cells, fill 0.3).",
    "train: jaxnav NNQL with train_py_defaults() (settings table above) vs rejax DQN on gymnax CartPole-v1: its "
    "published config (rejax configs/gymnax/cartpole.yaml: 10 envs, batch 100, 5 SGD steps per vector step, "
    "dueling 64x64) and matched to jaxnav (same N, batch 2048, 1 SGD step per vector step, replay 200000). "
    "CartPole's step is a few flops; jaxnav's casts rays on 250x250 maps, so the training ratio compares whole "
    "training loops, not env costs. rejax's replay samples without replacement (jax.random.choice with p over the "
    "whole buffer) on every SGD step, so its cost grows with the buffer size and is amortised over more envs per "
    "vector step at larger N; jaxnav's replay draws uniform indices (with replacement).",
    "Run in a separate environment with the peers: pip install -e '.[bench]' (jaxmarl 0.2.0, gymnax 0.0.9, "
    "rejax 0.1.3; rejax 0.1.3 needs gymnax 0.0.x, whose step returns 5 values).",
]


if __name__ == "__main__":
    main()
