"""Navigating a known map from an unknown pose: the acting rules of issue 17 (b) on Monte Carlo
localization, as an env wrapper for ``eval.py --planner pf_mode|pf_qmdp|pf_greedy --localize ...``
(thesis §4.2.2 eq. 4.19-4.25, §4.4.2; SPEC §8: measured on the same held-out maps as the planners
with the true pose).

The map is known, the pose is not. Each robot carries a particle belief of its pose
(``localization.Localizer``: the likelihood-field sensor model with the free-space score of readings
at R, the env's motion model with a little
filter-side noise, the kidnap term carried by poses drawn by the readings, tempering to a minimum
ESS: the filter of ``benchmarks.localization --full-size``; on maps of up to 160 × 160 cells, by default,
the kidnap term's poses are drawn from the exact histogram filter run beside the particles, see
``PFNavEnv``'s ``proposal``); at the episode start it is the uniform
prior over free space corrected by the first readings (``Localizer.global_particles``, a pool of
``pool`` × particles poses), or all particles at the true start (``prior="known"``: tracking). The
value-iteration cost-to-go of the known map (``vi_planner.VIPlanner``, one per leg) and the filter's
model are computed once at the episode start and ride in the state. The action is
``qmdp.particle_action``: Q of the estimate's pose (``"mode"``, the most-likely-state rule) or the
expected Q over a sample of particles (``"qmdp"``), shielded by the readings, exploring while the
belief is not localized (``"greedy"``: the mode rule without that test) or while the readings
disagree with the estimate (``make_policy``). Exploring follows what the robot sees
(``wall_explore_action``: keep the sensed surfaces about 2 m off the path; straight on when nothing
is in range), not the most open direction (``qmdp.explore_action``, ``explore="open"``): in the
120 m halls the most open direction keeps the robot in the middle of halls whose readings are all
R, where no filter can tell one hall from another.

Three safety and recovery rules (measured on held-out rooms and halls maps, docs/LOCALIZATION.md):
the shield also blocks a step that comes near a ray end point of the last ``MEMORY_STEPS`` steps
(carried into the robot's frame by odometry, ``carry_points``; inflated by ``MEMORY_INFLATE``) and
near the wedge between two adjacent rays of which one hit (``wedge_points``): the 9 rays 40° apart
miss the end face of a wall that lies between them, and every collision of the wall explorer on
rooms and halls was such a face; a progress monitor (``PFNavEnv._monitor``) makes the robot explore
when the cost-to-go at the estimate has not fallen for ``STALL_STEPS`` steps (a wrong estimate in
the open, where every reading is R and agrees with any open pose, kept robots circling on another
place's plan until the episode timed out), and while it explores so the filter's kidnap term is the
unlocalized one (``Localizer.pf_step``'s ``distrust``). The robot also acts on the estimate only
when the headings of the particles around it agree (``heading_concentration`` >=
``MIN_HEADING_CONC``): in the open, readings all R fix no heading, and the plan of a position with
no heading turned the robot in circles.

Episodes do not auto-reset: a robot whose episode ended stays frozen (its filter too), which is
what ``evaluation.rollout`` counts (each robot's first episode); the belief is not rebuilt every
step for an auto-reset that nobody reads.
"""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import world
from jaxnav.checks import fail_unless
from jaxnav.env import EnvWrapper
from jaxnav.localization import (LocalizationConfig, Localizer, Particles, PoseModel, _no_discs, particle_estimate,
                                 particle_localized)
from jaxnav.planners.qmdp import (QMDPConfig, explore_action, particle_action, points_clearance, sample_indices,
                                  step_position, wall_clearance)
from jaxnav.planners.vi_planner import VIPlanner
from jaxnav.types import ACTION_B, NUM_ACTIONS, EnvParams, EnvStateView, tree_select

RULES = ("mode", "qmdp", "greedy")
MEMORY_STEPS = 8  # steps of ray end points the shield remembers (PFNavState.mem)
MEMORY_INFLATE = 0.25  # m: a remembered hit stands for a surface around it (memory_blocked)
STALL_STEPS = 50  # steps without progress on the estimate's plan before the estimate is distrusted
STALL_EXPLORE = 40  # steps of exploring along the walls that a stall orders
MIN_HEADING_CONC = 0.9  # act on the estimate only when its headings agree this well
PRIORS = ("uniform", "known")
FREE_SPACE_STEP = 1.0  # m: the filter's free-space score of readings at R (LocalizationConfig.free_space_step)
PROPOSALS = ("auto", "readings", "histogram")  # where the filter's injected poses come from (PFNavEnv's proposal)
PROPOSAL = "auto"  # the navigators' default: the histogram on maps of up to HIST_MAX_CELLS cells, else the readings
HIST_MAX_CELLS = 160 * 160  # the 120 m families (rooms, halls) and smaller; a 250 m map's histogram costs 4x more
HIST_HEADINGS = 18  # the histogram proposal's heading bins (20°)
HIST_AGREE_RADIUS = 2.0  # m: the histogram agrees with the particles' estimate when it puts
HIST_AGREE_MASS = 0.25  # at least this mass within that radius of it
HIST_P_KIDNAP = 1e-3  # the histogram's own kidnap term (it must follow a kidnapping too)


@struct.dataclass
class PFNavState(EnvStateView):
    """The env state, the pose belief, and what the episode start computed for it."""

    env: Any
    parts: Particles
    v: jax.Array  # float32 [legs, H, W]: VI cost-to-go of the known map (leg 0: to the goal, 1: back)
    model: PoseModel  # the filter's view of the map (likelihood field)
    finished: jax.Array  # bool []: the episode has ended (the robot and its filter are frozen)
    kid_pos: jax.Array  # float32 [2]: where a kidnapping carries the robot
    kid_theta: jax.Array  # float32 []
    mem: jax.Array  # float32 [memory x 9, 2]: the ray end points of the last steps, in the robot's frame now
    mem_ok: jax.Array  # bool [memory x 9]: that ray hit
    est: jax.Array  # float32 [2]: the filter's position estimate after the last step
    best: jax.Array  # float32 []: the least cost-to-go (m) of the estimate since the progress monitor's reset
    stall: jax.Array  # int32 []: steps since the estimate's cost-to-go last fell below ``best`` - 0.5 m
    calm: jax.Array  # int32 []: steps left of exploring that a stall ordered (the estimate is not trusted)
    hist: jax.Array  # float32 [n_headings, H, W]: the histogram proposal's belief ([0, 0, 0] without it)
    hist_fs: jax.Array  # float32 [n_headings, H, W, 9]: its free-space table (Localizer.free_space_table)


def ray_points(z: jax.Array, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """The robot-frame points [9, 2] that readings ``z`` [9] (m from the rim) hit, and which hit [9]."""
    rho = z + params.robot_radius
    pts = jnp.stack([rho * jnp.cos(world.RAY_ANGLES), rho * jnp.sin(world.RAY_ANGLES)], -1)
    return pts, z < params.max_range * (1.0 - 1e-4)


def carry_points(pts: jax.Array, action: jax.Array, params: EnvParams) -> jax.Array:
    """Robot-frame points [N, 2] seen in the frame after ``action``: the noise-free motion of eq. 5.12
    (``world.motion``: turn by the action's angle, then one step along the new heading; B one step
    back; the omni drive moves along the angle without turning). Odometry only, no pose."""
    turn = world.TURNS[action]
    step = world.STEP_SIGN[action] * params.step_length
    if params.drive == "omni":
        return pts - step * jnp.stack([jnp.cos(turn), jnp.sin(turn)])
    c, s = jnp.cos(turn), jnp.sin(turn)
    x = c * pts[:, 0] + s * pts[:, 1] - step
    y = -s * pts[:, 0] + c * pts[:, 1]
    return jnp.stack([x, y], -1)


def filter_config(particles: int, p_kidnap: float = 0.05, free_space_step: float = 0.0) -> LocalizationConfig:
    """The particle filter of the navigators (``benchmarks.localization --full-size``'s defaults, plus
    the free-space score every ``free_space_step`` m, which that benchmark leaves off):
    36 headings, the likelihood field with σ = 1 m, the kidnap term ``p_kidnap`` (0.005 once
    localized) carried by min(4,096, particles / 4) poses drawn by the readings each step, tempering
    to an ESS >= 0.1 × particles."""
    return LocalizationConfig(n_headings=36, sensor_model="field", sigma_min=1.0, p_kidnap=float(p_kidnap),
                              min_ess=0.1, inject_pool=max(1, min(4096, particles // 4)) if p_kidnap > 0 else 0,
                              p_kidnap_localized=0.005 if p_kidnap > 0 else None, free_space_step=float(free_space_step))


def histogram_config(headings: int, free_space_step: float, p_kidnap: float = 0.0, cell_factor: int = 1
                     ) -> LocalizationConfig:
    """The exact histogram filter beside the navigators' particles (their likelihood field with σ = 1 m and
    free-space score; ``headings`` bins, ``cell_factor`` state cells per map cell, kidnap term ``p_kidnap``):
    ``PFNavEnv``'s histogram proposal and ``benchmarks.localization_bound``'s reference."""
    return LocalizationConfig(n_headings=headings, sensor_model="field", sigma_min=1.0, p_kidnap=float(p_kidnap),
                              cell_factor=cell_factor, free_space_step=float(free_space_step))


class PFNavEnv(EnvWrapper):
    """``env`` with a particle belief of the robot's pose in the state (module docstring).

    ``particles``: per robot; ``prior``: ``"uniform"`` (unknown start) or ``"known"``; ``pool``: the
    uniform prior's candidates per particle (memory: pool × particles poses a robot at the start);
    ``kidnap_at``: at that step the robot is carried to a random free pose (clearance >= 0.5 m,
    heading uniform) that the filter is not told; ``p_kidnap``: the filter's kidnap term;
    ``heading_noise`` (rad) / ``step_noise`` (fraction): the filter's motion noise (the env's own
    motion may be noise-free; particles moved without noise never spread again after resampling);
    ``free_space_step`` (m; 0 = off): the filter's free-space score of readings at R
    (``LocalizationConfig.free_space_step``, margin 0.25 m). Measured on 32 held-out maps a family:
    within 1 m after 100 steps halls 25 -> 56% of the robots, rooms 84 -> 91%, maze 97 -> 100%; success
    96.9 -> 100% on halls and rooms; SPL +0.04 to +0.16 (docs/LOCALIZATION.md).

    ``proposal``: where the kidnap term's poses come from. ``"readings"``: ``inject_pool`` poses
    uniform over S, drawn by this step's readings. ``"auto"`` (the default): ``"histogram"`` on maps of
    up to ``HIST_MAX_CELLS`` cells with ``p_kidnap`` > 0, else ``"readings"`` (on the 250 m maps the
    histogram's work is 4x that of a 120 m map, ~10x the particles' on a CPU, and open maps have little
    for it to find). ``"histogram"``: the exact histogram
    filter (eq. 4.20 on 1 m cells × ``hist_headings`` headings, the same likelihood field and
    free-space score, a kidnap term of ``HIST_P_KIDNAP``) runs beside the particles, and the pool is
    drawn from its prediction, so the injected poses follow the whole history of readings. While the
    histogram puts less than ``HIST_AGREE_MASS`` within ``HIST_AGREE_RADIUS`` m of the particles'
    estimate (``hist_agrees``), the kidnap term is the unlocalized one. Why: on 8 held-out halls maps
    the histogram fed the navigator's readings was within 1.4 m after 100 steps on every robot, the
    particles on 62% (``benchmarks/localization_bound.py``): once the cloud has lost the true pose, a
    uniform pool of 4,096 poses lands near it (0.5 m, 10°) about once in a hundred steps. With the
    proposal: within 1 m after 50 / 100 steps on 100 / 100% of those robots (62% before), at ~2.6x
    the filter's work on a CPU (the histogram's 18 × H × W states a step; its free-space score
    precomputed per map, ``Localizer.free_space_table``: 9 MB a robot on a 120 m map).
    """

    reports_est_error = True  # info["est_error"]: evaluation.rollout keeps it over the episode

    def __init__(self, env, params: EnvParams, particles: int = 16384, prior: str = "uniform", pool: int = 16,
                 kidnap_at: int | None = None, p_kidnap: float = 0.05, heading_noise: float = 0.02,
                 step_noise: float = 0.05, memory: int = MEMORY_STEPS, free_space_step: float = FREE_SPACE_STEP,
                 proposal: str = PROPOSAL, hist_headings: int = HIST_HEADINGS):
        fail_unless(isinstance(particles, int) and particles >= 2, f"particles={particles!r}: allowed values are integers >= 2")
        fail_unless(prior in PRIORS, f"prior={prior!r}: allowed values are {', '.join(map(repr, PRIORS))}")
        fail_unless(isinstance(pool, int) and pool >= 1, f"pool={pool!r}: allowed values are integers >= 1")
        fail_unless(kidnap_at is None or (isinstance(kidnap_at, int) and 0 <= kidnap_at < params.max_steps),
                    f"kidnap_at={kidnap_at!r}: allowed values are None or 0 .. max_steps - 1 = {params.max_steps - 1}")
        fail_unless(0.0 <= p_kidnap < 1.0, f"p_kidnap={p_kidnap!r}: allowed values are [0, 1)")
        fail_unless(params.num_rays == 9, f"num_rays={params.num_rays}: the acting rules' shield reads the thesis's 9 rays")
        fail_unless(isinstance(memory, int) and memory >= 1, f"memory={memory!r}: allowed values are integers >= 1")
        fail_unless(proposal in PROPOSALS, f"proposal={proposal!r}: allowed values are {', '.join(map(repr, PROPOSALS))}")
        if proposal == "auto":
            grid = jax.eval_shape(lambda k: env.reset(k, params)[1].map.grid, jax.random.PRNGKey(0))
            proposal = "histogram" if grid.shape[-2] * grid.shape[-1] <= HIST_MAX_CELLS and p_kidnap > 0 else "readings"
        fail_unless(proposal == "readings" or p_kidnap > 0,
                    f"proposal={proposal!r} with p_kidnap={p_kidnap!r}: the histogram proposal feeds the kidnap term; "
                    "allowed are p_kidnap > 0 or proposal='readings'")
        self.env, self.n_particles, self.prior, self.pool, self.kidnap_at = env, particles, prior, pool, kidnap_at
        self.memory, self.proposal = memory, proposal
        fp = params.replace(heading_noise=float(heading_noise), step_noise=float(step_noise))
        self.loc = Localizer(fp, filter_config(particles, p_kidnap, free_space_step).validate())
        self.hloc = None
        if proposal == "histogram":  # the exact filter (eq. 4.20) on 1 m cells beside the particles, the same Z
            fail_unless(isinstance(hist_headings, int) and hist_headings >= 4,
                        f"hist_headings={hist_headings!r}: allowed values are integers >= 4")
            self.hloc = Localizer(fp, histogram_config(hist_headings, free_space_step, HIST_P_KIDNAP))

    def _z(self, obs: jax.Array, params: EnvParams) -> jax.Array:
        return obs[:params.num_rays] * params.max_range

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        params = self.default_params if params is None else params
        k_env, k_pf, k_kid = jax.random.split(key, 3)
        obs, es = self.env.reset(k_env, params)
        v = VIPlanner(self.env, params).plan_one(es.map)
        model = self.loc.model(es.map, histogram=False)
        n = self.n_particles
        if self.prior == "known":
            parts = Particles(pos=jnp.broadcast_to(es.pos, (n, 2)).astype(jnp.float32),
                              theta=jnp.broadcast_to(es.theta, (n,)).astype(jnp.float32),
                              weight=jnp.full((n,), 1.0 / n, jnp.float32))
        else:
            parts = self.loc.global_particles(k_pf, model, self._z(obs, params), n, self.pool)
        kp, kt = self.loc.uniform_poses(k_kid, model.free, 16)
        clear = jax.vmap(lambda q: world.clearance(q, es.map, _no_discs(), params))(kp)
        j = jnp.argmax(clear >= 0.5)
        pts, ok = ray_points(self._z(obs, params), params)
        mem = jnp.zeros((self.memory * 9, 2), jnp.float32).at[:9].set(pts)
        mem_ok = jnp.zeros((self.memory * 9,), bool).at[:9].set(ok)
        est, _ = particle_estimate(parts, v.shape[1:], float(params.resolution))
        hist, hist_fs = jnp.zeros((0, 0, 0), jnp.float32), jnp.zeros((0, 0, 0, 0), jnp.float32)
        if self.hloc is not None:
            if self.hloc.cfg.free_space_step > 0:
                hist_fs = self.hloc.free_space_table(model)
            hist = self.hloc.correct(model, self.hloc.uniform_prior(model), self._z(obs, params), self._fs(hist_fs))
        return obs, PFNavState(env=es, parts=parts, v=v, model=model, finished=jnp.bool_(False), kid_pos=kp[j],
                               kid_theta=kt[j], mem=mem, mem_ok=mem_ok, est=est, best=self._cost(v, es.leg, est, params),
                               stall=jnp.int32(0), calm=jnp.int32(0), hist=hist, hist_fs=hist_fs)

    def _cost(self, v: jax.Array, leg: jax.Array, pos: jax.Array, params: EnvParams) -> jax.Array:
        """The leg's VI cost-to-go (m) at position ``pos`` (its cell; clamped to the map)."""
        h, w = v.shape[1:]
        r = jnp.clip(jnp.floor(pos[1] / params.resolution).astype(jnp.int32), 0, h - 1)
        c = jnp.clip(jnp.floor(pos[0] / params.resolution).astype(jnp.int32), 0, w - 1)
        return v[jnp.clip(leg, 0, v.shape[0] - 1), r, c]

    def _monitor(self, state: PFNavState, es, parts: Particles, params: EnvParams) -> dict:
        """The progress monitor: acting on a right estimate, the cost-to-go at the estimate falls about
        a step length a step (the VI cost-to-go is monotone along its plan). A wrong estimate that the
        readings cannot refute (halls, where every reading is R in the open and any open pose agrees)
        leaves the robot circling on the plan of another place: after ``STALL_STEPS`` steps without the
        estimate's cost-to-go falling 0.5 m below its least value, the robot explores along the walls
        for ``STALL_EXPLORE`` steps (``make_policy``). The least value restarts when the estimate jumps
        (> 3 m in a step: the filter moved to another mode), the leg changes or a stall fires."""
        est, _ = particle_estimate(parts, state.v.shape[1:], float(params.resolution))
        cost = self._cost(state.v, es.leg, est, params)
        restart = (jnp.linalg.norm(est - state.est) > 3.0) | (es.leg != state.env.leg) | (state.calm > 0)
        better = cost < state.best - 0.5
        stall = jnp.where(restart | better, 0, state.stall + 1)
        fire = stall >= STALL_STEPS
        best = jnp.where(restart | better, cost, state.best)
        calm = jnp.where(fire, STALL_EXPLORE, jnp.maximum(state.calm - 1, 0))
        return {"est": est, "best": best, "stall": jnp.where(fire, 0, stall).astype(jnp.int32),
                "calm": calm.astype(jnp.int32)}

    def step(self, key: jax.Array, state: PFNavState, action: jax.Array, params: EnvParams | None = None):
        """The env's step without auto-reset (the robot carried off first at ``kidnap_at``), then the
        filter's update from the action and the new readings; a finished robot stays as it was."""
        params = self.default_params if params is None else params
        k_env, k_pf = jax.random.split(key)
        es = state.env
        if self.kidnap_at is not None:
            kid = es.time == self.kidnap_at
            es = es.replace(pos=jnp.where(kid, state.kid_pos, es.pos), theta=jnp.where(kid, state.kid_theta, es.theta))
        obs, es2, reward, term, trunc, info = self.env.step_env(k_env, es, action, params)
        z = self._z(obs, params)
        # While the progress monitor distrusts the estimate, the kidnap term is the unlocalized one (the
        # belief may sit in another hall that the readings cannot refute: only injected poses get it out).
        distrust, pool, hist = state.calm > 0, None, state.hist
        if self.hloc is not None:
            k_pf, k_h = jax.random.split(k_pf)
            pred = self.hloc.predict(state.model, state.hist, action)
            hist = self.hloc.correct(state.model, pred, z, self._fs(state.hist_fs))
            pool = self.hloc.sample_particles(k_h, pred, self.loc.cfg.inject_pool)  # scored by this Z in pf_step
            pool = (pool.pos, pool.theta)
            distrust = distrust | ~self.hist_agrees(hist, state.est)
        parts = self.loc.pf_step(k_pf, state.model, state.parts, action, z, distrust, pool)
        pts, ok = ray_points(z, params)
        mem = jnp.concatenate([pts, carry_points(state.mem, action, params)[:-9]])
        mem_ok = jnp.concatenate([ok, state.mem_ok[:-9]])
        moved = {"env": es2, "parts": parts, "finished": state.finished | term | trunc, "mem": mem, "mem_ok": mem_ok,
                 "hist": hist, **self._monitor(state, es2, parts, params)}
        kept = {"env": state.env, "parts": state.parts, "finished": state.finished, "mem": state.mem,
                "mem_ok": state.mem_ok, "est": state.est, "best": state.best, "stall": state.stall, "calm": state.calm,
                "hist": state.hist}
        state = state.replace(**tree_select(state.finished, kept, moved))
        info = dict(info, final_observation=obs, final_pos=state.env.pos, final_theta=state.env.theta,
                    est_error=jnp.linalg.norm(state.est - state.env.pos))  # the monitor's estimate of these particles
        return obs, state, reward, term, trunc, info


    @staticmethod
    def _fs(table: jax.Array) -> jax.Array | None:
        return table if table.size else None

    def hist_agrees(self, hist: jax.Array, est: jax.Array) -> jax.Array:
        """Whether the histogram puts at least ``HIST_AGREE_MASS`` within ``HIST_AGREE_RADIUS`` m of the
        particles' estimate ``est`` [2]; where it does not, the particles sit on a place that the whole
        history of readings has ruled out, and the kidnap term is the unlocalized one."""
        x, y = self.hloc.centres(hist.shape[1:])
        near = jnp.hypot(x - est[0], y - est[1]) <= HIST_AGREE_RADIUS
        return jnp.sum(jnp.where(near, jnp.sum(hist, axis=0), 0.0)) >= HIST_AGREE_MASS


def memory_blocked(state: PFNavState, params: EnvParams, cfg: QMDPConfig) -> jax.Array:
    """bool [8]: the actions whose swept step comes within d_col + margin of a point an earlier ray
    hit (``PFNavState.mem``, carried by odometry): what lies between this step's rays, e.g. the end
    face of a wall or a door jamb, that the 9 rays 40° apart can miss."""
    thr = params.d_col + cfg.clearance_margin * params.step_length + MEMORY_INFLATE
    return points_clearance(state.mem, state.mem_ok, params) <= thr


def heading_concentration(parts: Particles, pos: jax.Array, radius: float = 2.0) -> jax.Array:
    """The mean resultant length (0: headings uniform, 1: all equal) of the headings of the particles
    within ``radius`` m of ``pos``, weighted: how well the belief knows the heading where it puts the
    robot. Readings that are all R fix neither position nor heading; a position cluster can form
    there (the uniform prior's pool scored on nothing) while its headings stay spread."""
    near = jnp.sum((parts.pos - pos) ** 2, axis=-1) <= radius * radius
    w = jnp.where(near, parts.weight, 0.0)
    total = jnp.maximum(jnp.sum(w), 1e-30)
    return jnp.hypot(jnp.sum(w * jnp.cos(parts.theta)), jnp.sum(w * jnp.sin(parts.theta))) / total


def belief_blocked(parts: Particles, m, params: EnvParams, samples: int = 64, p_block: float = 0.5) -> jax.Array:
    """[8] bool: the actions whose one step collides on the known map from at least ``p_block`` of the
    pose belief, the belief's expected collision Σ_s f(s) 1[collide(s, a)] (thesis eq. 4.23 with the
    collision as R) over ``samples`` particles drawn by a systematic pass over the weights. The rays'
    shield sees only what lies on the 9 rays and between two adjacent ones of which one hit; a wall's
    end face between two rays that both miss (a door jamb a step ahead) it cannot see, the map can,
    and while the robot is not yet localized the part of its belief near the true pose still knows
    it. It adds to the rays' shield and never removes from it; a belief concentrated on a wrong place
    blocks moves that are free (measured: ``make_policy``'s ``belief_shield``)."""
    idx = sample_indices(parts.weight, samples)
    dummy = _no_discs()

    def hits(o, th):
        def one(a):
            nxt = step_position(o, th, a, params)
            return (world.clearance(nxt, m, dummy, params) <= params.d_col) | world.swept_collision(o, nxt, m, params)

        return jax.vmap(one)(jnp.arange(NUM_ACTIONS))

    hit = jax.vmap(hits)(parts.pos[idx], parts.theta[idx])  # [samples, 8]
    return jnp.mean(hit.astype(jnp.float32), axis=0) >= p_block


def wedge_blocked(z: jax.Array, params: EnvParams, cfg: QMDPConfig) -> jax.Array:
    """bool [8]: the actions whose swept step comes within d_col + margin of ``wedge_points``."""
    pts, ok = wedge_points(z, params)
    return points_clearance(pts, ok, params) <= params.d_col + cfg.clearance_margin * params.step_length


def wedge_points(z: jax.Array, params: EnvParams, samples: int = 3) -> tuple[jax.Array, jax.Array]:
    """Robot-frame points [9 x samples, 2] (and which count [9 x samples]) where a surface that a ray
    hit may continue unseen: between each pair of adjacent rays (40° apart) of which at least one hit,
    on the arc at the nearer hit's range. The neighbour that saw farther proves only its own line
    free, so a wall whose end face lies in the wedge between them is invisible to both and to a
    straight drive along the other ray (a collision seen on held-out rooms maps: the -40° ray hit a
    jamb at 0.57 m, the 0° ray read R, and F ran into the jamb). The chord of ``qmdp.wall_clearance``
    lies inside this arc; the arc is the conservative bound."""
    hit = z < params.max_range * (1.0 - 1e-4)
    rho = z + params.robot_radius
    near = jnp.minimum(rho, jnp.roll(rho, -1))
    ok = hit | jnp.roll(hit, -1)
    gap = world.wrap_angle(jnp.roll(world.RAY_ANGLES, -1) - world.RAY_ANGLES)  # [9]: 40° each
    u = (jnp.arange(samples, dtype=jnp.float32) + 1.0) / (samples + 1.0)
    ang = world.RAY_ANGLES[:, None] + u[None, :] * gap[:, None]  # [9, samples]
    pts = near[:, None, None] * jnp.stack([jnp.cos(ang), jnp.sin(ang)], -1)
    return pts.reshape(-1, 2), jnp.repeat(ok, samples)


def wall_explore_action(z: jax.Array, params: EnvParams, cfg: QMDPConfig, keep: float = 2.0,
                        extra_blocked: jax.Array | None = None) -> jax.Array:
    """Explore along what the robot sees (localization needs structure in the readings): among the
    actions the shield lets through, the one whose path over ``cfg.explore_steps`` steps passes
    nearest ``keep`` m from the sensed points and the walls between them (``qmdp.wall_clearance``);
    with nothing within R, straight ahead. B only when every forward action is shielded. (A look-ahead
    penalty as ``qmdp.particle_action``'s changed none of 96 held-out episodes: not used.)
    ``extra_blocked`` [8]: actions shielded besides (``memory_blocked``)."""
    thr = params.d_col + cfg.clearance_margin * params.step_length
    clear = jnp.minimum(wall_clearance(z, params, cfg.explore_steps), 2.0 * params.max_range)
    blocked = wall_clearance(z, params) <= thr
    if extra_blocked is not None:
        blocked = blocked | extra_blocked
    shield = jnp.where(blocked, cfg.shield_penalty, 0.0)
    back = jnp.zeros((NUM_ACTIONS,)).at[ACTION_B].set(0.5 * cfg.shield_penalty)
    seen = jnp.any(z < params.max_range * (1.0 - 1e-4))
    aim = jnp.where(seen, jnp.abs(clear - keep), 0.0)
    return jnp.argmin(shield + back + aim + 1e-3 * jnp.abs(world.TURNS)).astype(jnp.int32)


def make_policy(env: PFNavEnv, params: EnvParams, rule: str = "mode", samples: int = 256, agree_tol: float | None = 0.5,
                agree_rays: int = 7, explore: str = "walls", keep: float = 2.0, use_memory: bool = True,
                monitor: bool = True, wedges: bool = True, min_heading_conc: float = MIN_HEADING_CONC,
                belief_shield: bool = False):
    """``policy(obs [N, ...], state [N]) -> actions [N]``: ``qmdp.particle_action`` on each robot's
    belief with the cost-to-go of its current leg (rules in the module docstring).

    ``agree_tol`` (m; None: off): the readings must agree with the estimate before the robot acts
    on it: at least ``agree_rays`` of the 9 readings within ``agree_tol`` of the exact noise-free
    readings from the estimated pose on the known map (``Localizer.expected_readings``), else the
    robot explores as when the belief is spread. Without it a belief that converged on the wrong
    place (most of the weight within 2 m, the pose tens of metres off: the likelihood field's σ of
    1 m forgives near misses) drives the plan of another place, and every collision of the
    uniform-prior runs on rooms happened so.

    ``use_memory`` / ``wedges``: the shield's remembered ray end points (``memory_blocked``) and the
    wedges between rays (``wedge_blocked``), for every action the robot takes; ``monitor``: explore
    while the progress monitor distrusts the estimate (``PFNavState.calm`` > 0); ``min_heading_conc``:
    explore while the particles within 2 m of the estimate have a heading concentration below it
    (0: off); ``belief_shield``: also block the actions that collide on the known map from at least
    half of the pose belief (``belief_blocked``; off by default: on the 32 rooms and maze maps of
    docs/LOCALIZATION.md it removed rooms' one collision but cost SPL 0.09 / 0.05 and localization).

    ``explore``: ``"walls"`` (``wall_explore_action`` with ``keep`` m) or ``"open"``
    (``qmdp.explore_action``, the benchmark's rule). Measured on 32 held-out maps a family, 4,096
    particles, unknown start (docs/LOCALIZATION.md): halls 0 → 87.5%, rooms 65.6 → 87.5%, maze 100 →
    96.9%; collisions 0 → 1-2 of 32 on halls and rooms (keep = 1.5 m on 8 halls maps: 6 successes
    and a collision, 2 m: 7 and none)."""
    fail_unless(rule in RULES, f"rule={rule!r}: allowed values are {', '.join(map(repr, RULES))}")
    fail_unless(agree_tol is None or agree_tol > 0, f"agree_tol={agree_tol!r}: allowed values are None or > 0")
    fail_unless(explore in ("open", "walls"), f"explore={explore!r}: allowed values are 'open', 'walls'")
    cfg = QMDPConfig(rule="qmdp" if rule == "qmdp" else "mode", explore_spread=1e9 if rule == "greedy" else 2.0)
    res = float(params.resolution)

    def one(o, s):
        v = s.v[jnp.clip(s.leg, 0, s.v.shape[0] - 1)]
        z = o[:params.num_rays] * params.max_range
        mb = memory_blocked(s, params, cfg) if use_memory else jnp.zeros((NUM_ACTIONS,), bool)
        if wedges:
            mb = mb | wedge_blocked(z, params, cfg)
        if belief_shield:
            mb = mb | belief_blocked(s.parts, s.map, params)
        a = particle_action(params, s.map, v, s.parts, z, cfg, samples, extra_blocked=mb)
        fallback = (wall_explore_action(z, params, cfg, keep, mb) if explore == "walls"
                    else explore_action(z, params, cfg, walls=True, extra_blocked=mb))
        if explore == "walls":
            localized = particle_localized(s.parts, v.shape, res, cfg.explore_spread, cfg.localized_mass)
            a = jnp.where(localized, a, fallback)
        trust = s.calm == 0 if monitor else jnp.bool_(True)
        pos, theta = particle_estimate(s.parts, v.shape, res)
        if min_heading_conc > 0:
            trust = trust & (heading_concentration(s.parts, pos) >= min_heading_conc)
        if agree_tol is not None:
            trust = trust & (jnp.sum(jnp.abs(env.loc.expected_readings(s.map, pos, theta) - z) <= agree_tol) >= agree_rays)
        return jnp.where(trust, a, fallback)

    return jax.vmap(one)
