"""Evaluate a trained run: ``python eval.py runs/<run-name>`` (or ``--checkpoint DIR --step K``).

Runs the greedy policy (thesis Alg. 5.5, with the safe-state rule) on a seeded held-out set of
maps drawn apart from the training maps, and on the thesis scenario (start (10, 10), goal
(240, 240), round trip). ``--env NAME`` (repeatable: a profile, ``scene:PATH``, or ``all`` for
every built-in map family) evaluates the checkpoint on maps of other families than it was
trained on, one row per env. Reports success/collision/timeout rates (percent, 95% intervals),
path length, SPL against the exact optimum L* (``jaxnav.optimal``; L8, the 8-connected grid
optimum, beside it), steps and energy; writes report.md, eval.json and Fig. 5.2-style pictures
(the optimal path in green, the greedy path in blue; ``--fig-runs M`` adds the shortest of M
exploring runs, as the thesis selects) into ``<run>/eval/``. ``--animate K`` adds an animated
GIF (``episodes.gif``; an MP4 beside it when ffmpeg is on PATH) of the greedy episodes on the first
K held-out maps, recorded in one jitted rollout (``evaluation.record_heldout``) and drawn by
``viewer.animate``. ``--planner NAME --env FAMILY`` evaluates a non-learning navigator (the belief
planner, the value-iteration oracle, the IR wall follower) the same way, with no checkpoint. ``--json`` prints one JSON line on stdout (the progress lines go to stderr) for scripts.
A missing, partial, corrupt (array checksums are verified) or incompatible checkpoint exits with
status 2 and one line saying which and why; ``--fallback`` evaluates the latest earlier step that
verifies instead. eval.json is strict JSON: a statistic without a value is null, with a note why.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Optional

import tyro


@dataclass(frozen=True)
class Args:
    """Evaluate a jaxnav checkpoint on held-out maps (thesis Alg. 5.5)."""

    run: Optional[Path] = None
    """run folder written by train.py (positional)"""
    planner: Optional[Literal["belief_planner", "known_map_planner", "value_iteration", "thermal", "pf_mode", "pf_qmdp",
                              "pf_greedy"]] = None
    """evaluate a non-learning navigator instead of a checkpoint (no run folder; give --env): the
    planners the learners are measured against (jaxnav.planners.navigators); output in runs/planner_NAME/eval.
    pf_mode / pf_qmdp / pf_greedy: the known map and an unknown pose (give --localize uniform or known):
    a particle filter and the VI cost-to-go, acting on the estimate (exploring until localized), on
    QMDP over the particles, or on the estimate from the first step"""
    checkpoint: Optional[Path] = None
    """checkpoint folder (default RUN/checkpoints); the run config is read from its parent"""
    step: Optional[int] = None
    """checkpoint step to load (default: the latest complete one)"""
    n_maps: int = 1000
    """held-out maps"""
    seed: int = 0
    """seed of the held-out map set"""
    round_trip: bool = True
    """also evaluate the thesis scenario as a round trip (goal, then back to the start)"""
    batch: int = 1000
    """maps evaluated per jitted call"""
    out: Optional[Path] = None
    """output folder (default RUN/eval)"""
    fallback: bool = False
    """if the checkpoint fails verification (corrupt data), evaluate the latest earlier step that passes"""
    env: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """env(s) to evaluate on (repeatable): a profile, scene:PATH, or 'all' (every built-in family); default: the run's own"""
    json: bool = False
    """print one JSON line (per-env summary) on stdout"""
    fig_runs: int = 0
    """Fig. 5.2: also run M exploring episodes per figure map and draw the shortest successful one"""
    fig_temperature: Optional[float] = None
    """temperature (or epsilon) of those runs (default: the run's floor, temperature_min / epsilon_min)"""
    animate: int = 0
    """watch K episodes: an animated GIF (and an MP4 when ffmpeg is on PATH) of the greedy episodes on the
    first K held-out maps of each env side by side, with the belief and waypoint beneath for belief
    observations (0: none)"""
    animate_stride: int = 0
    """env steps per animation frame (0: about 100 frames over the longest of the K episodes)"""
    animate_fps: float = 10.0
    """animation frames per second"""
    localize: Optional[Literal["none", "uniform", "known"]] = None
    """the pose the policy sees (issue 17; thesis §4.2.2): 'none' the true one; 'uniform' an unknown
    start: Monte Carlo localization from a uniform prior over the known map, V/I and the safe-state
    rule from its estimate; 'known' the same filter started at the true pose (reactive learners; with
    --planner pf_*: that navigator's filter). Default: as the run was trained (the true pose, or its
    own filter for a run trained on the estimate, ``train.py --nnql.localize``)"""
    particles: Optional[int] = None
    """with --localize: particles per robot (default 256 for learners, 16384 for --planner pf_*)"""
    kidnap_at: Optional[int] = None
    """with --localize: carry every robot to a random free pose at this step of its episode, unknown to its filter"""
    p_kidnap: Optional[float] = None
    """with --localize: the filter's kidnap term (LocalizationConfig.p_kidnap; 0.01 lets it find a kidnapped
    robot); default 0 for learners, 0.05 for --planner pf_* (its poses drawn by the readings)"""
    free_space_step: Optional[float] = None
    """with --planner pf_*: the filter also scores readings at R by the free space along the ray, sampled every
    this many m (LocalizationConfig.free_space_step; default 1.0; 0 = off, the plain likelihood field)"""
    proposal: Optional[str] = None
    """with --planner pf_*: where the filter's injected poses come from: 'histogram' (drawn from the exact
    histogram filter on 1 m cells x 18 headings run beside the particles), 'readings' (uniform poses scored by
    this step's readings alone) or 'auto' (default: the histogram on maps of up to 160 x 160 cells, else the
    readings)"""


MAX_ANIMATE = 8  # episodes side by side in one animation
ANIMATE_FRAMES = 100  # frames of an animation with the automatic stride


NOT_FAMILIES = ("small", "robotino", "mixed", "thermal-lines")  # ``--env all``: every built-in family but these other
# scales, the training mix and the thermal-camera world (its observation appends the camera's pixels)


def env_names(requested, own: str) -> list[str]:
    """The evaluated env names in order (default: the run's own; 'all' expanded), each checked."""
    from jaxnav import PROFILES

    names = []
    for e in (requested or (own,)):
        for x in ([p for p in PROFILES if p not in NOT_FAMILIES] if e == "all" else [e]):
            if x not in names:
                names.append(x)
    for e in names:
        if not (e in PROFILES or e.startswith("scene:")):
            raise ValueError(f"--env={e!r}: allowed values are {', '.join(map(repr, PROFILES))}, 'scene:PATH' or 'all'")
    return names


def learner_on(algo_name: str, config: dict, env_name: str, trained):
    """The trained learner rebuilt on env ``env_name`` with the run's env options (reward, progress,
    safe-state rule, backend) and that env's own step limit; refused with a clear error if its
    observation layout differs from the one the policy was trained on."""
    from jaxnav.env import obs_size
    from jaxnav.run import build

    if env_name == trained.config.env:
        return trained
    algo = build.make_learner(algo_name, dict(config, env=env_name))
    a, b = obs_size(trained.env_params), obs_size(algo.env_params)
    if a != b:
        raise ValueError(f"--env={env_name!r}: its observation has {b} values (num_rays={algo.env_params.num_rays}); "
                         f"the policy trained on {trained.config.env!r} takes {a}: allowed are envs with its ray layout")
    return algo


def localize_settings(args) -> dict:
    """``--localize``'s filter settings with their defaults filled in (a learner's ``LocalizedEnv``:
    256 particles, no kidnap term; a ``--planner pf_*``: 16,384 particles, p_kidnap 0.05, the free-space score
    of readings at R every 1 m, injected poses from the histogram proposal)."""
    nav = args.planner is not None
    if not nav:
        return {"prior": args.localize, "particles": args.particles or 256, "kidnap_at": args.kidnap_at,
                "p_kidnap": args.p_kidnap if args.p_kidnap is not None else 0.0}
    from jaxnav.planners import localized

    return {"prior": args.localize, "particles": args.particles or 16384, "kidnap_at": args.kidnap_at,
            "p_kidnap": args.p_kidnap if args.p_kidnap is not None else 0.05,
            "free_space_step": localized.FREE_SPACE_STEP if args.free_space_step is None else args.free_space_step,
            "proposal": args.proposal or localized.PROPOSAL}


def _proposal_words(proposal) -> str:
    """The report's words for ``--proposal`` (none for a learner's filter, which has no such setting)."""
    if proposal is None:
        return ""
    from jaxnav.planners import localized

    hist = f", injected poses drawn from the histogram filter beside the particles (1 m cells × {localized.HIST_HEADINGS} headings)"
    cells = math.isqrt(localized.HIST_MAX_CELLS)
    return {"histogram": hist, "readings": ", injected poses drawn by the readings",
            "auto": f"{hist} on maps of up to {cells} × {cells} cells, by the readings on larger ones"}[proposal]


def localized(lrn, args):
    """The learner on its env wrapped in ``localization.LocalizedEnv`` (``--localize``): the pose it
    acts on comes from a particle filter; refused for observations other than eq. 5.13's 20 values.
    A run trained on the estimate (``--nnql.localize``) has its own filter replaced by this one."""
    from jaxnav.localization import LocalizationConfig, LocalizedEnv

    obs, backend = getattr(lrn.config, "obs", "reactive"), getattr(lrn.config, "backend", "raycast")
    if obs != "reactive" or backend != "raycast":
        raise ValueError(f"--localize={args.localize!r}: allowed for runs with the reactive observation on the raycast "
                         f"backend (this run: obs={obs!r}, backend={backend!r})")
    opt = localize_settings(args)
    cfg = LocalizationConfig(n_headings=36, sensor_model="rays", p_kidnap=opt["p_kidnap"])
    inner = lrn.env.env if isinstance(lrn.env, LocalizedEnv) else lrn.env  # a run trained on the estimate: its filter replaced
    env = LocalizedEnv(inner, lrn.env_params, cfg, particles=opt["particles"], prior=opt["prior"],
                       kidnap_at=opt["kidnap_at"])
    return type(lrn)(lrn.config, env, lrn.env_params)


def true_pose(lrn):
    """The learner acting on the true pose: a run trained on the estimate without its filter."""
    from jaxnav.localization import LocalizedEnv

    if not isinstance(lrn.env, LocalizedEnv):
        return lrn
    return type(lrn)(dataclasses.replace(lrn.config, localize="none"), lrn.env.env, lrn.env_params)


def pct(stat) -> str:
    """``98.9% [98.0, 99.4]``: a rate and its 95% interval in percent, one decimal."""
    lo, hi = stat["ci95"]
    return f"{100 * stat['rate']:.1f}% [{_num(100 * lo, '.1f')}, {_num(100 * hi, '.1f')}]"


def fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def explain(res: dict) -> dict:
    """Add the reason beside each statistic that has no value (strict JSON writes null + the note)."""
    reasons = {}
    if res["success"]["count"] == 0:
        for k in ("path_length_successful", "steps_successful", "energy_successful"):
            reasons[k] = "no successful episode"
    if res["spl"].get("maps_with_optimum", 1) == 0:
        reasons["spl"] = reasons["optimal_length"] = "no map with a finite optimal path (goal unreachable)"
    for k, why in reasons.items():
        stat = res.get(k)
        if isinstance(stat, dict):
            if not _finite(stat.get("mean")):
                stat.setdefault("mean_note", why)
            if not all(_finite(v) for v in stat.get("ci95", [])):
                stat.setdefault("ci95_note", why)
    return res


def _num(x, fmt=".3f") -> str:
    return format(x, fmt) if _finite(x) else "n/a"


def main(argv=None) -> int:
    """The CLI: every error is one line ``error: ...`` on stderr with exit status 2 (an unexpected
    exception too; ``JAXNAV_TRACEBACK=1`` shows its traceback instead)."""
    try:
        return _main(argv)
    except Exception as e:
        if os.environ.get("JAXNAV_TRACEBACK"):
            raise
        first = (str(e).strip().splitlines() or [""])[0][:300]
        return fail(f"{type(e).__name__}: {first} (JAXNAV_TRACEBACK=1 shows the traceback)")


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        argv = ["--run", argv[0]] + argv[1:]
    args = tyro.cli(Args, args=argv)
    localize_given = args.localize is not None
    args = dataclasses.replace(args, localize=args.localize or "none")
    if args.free_space_step is not None:
        from jaxnav.planners.navigators import POSE_BELIEF

        if args.planner not in POSE_BELIEF:
            return fail(f"--free-space-step: allowed only with --planner {' / '.join(POSE_BELIEF)} (a learner's filter "
                        f"casts exact rays, which score readings at R already)")
        if not (math.isfinite(args.free_space_step) and args.free_space_step >= 0):
            return fail(f"--free-space-step={args.free_space_step}: allowed values are numbers >= 0 (m; 0 = off)")
    if args.proposal is not None:
        from jaxnav.planners.localized import PROPOSALS
        from jaxnav.planners.navigators import POSE_BELIEF

        if args.planner not in POSE_BELIEF:
            return fail(f"--proposal: allowed only with --planner {' / '.join(POSE_BELIEF)} (the navigators' filter)")
        if args.proposal not in PROPOSALS:
            return fail(f"--proposal={args.proposal!r}: allowed values are {', '.join(map(repr, PROPOSALS))}")
    if args.planner is not None:
        if args.run is not None or args.checkpoint is not None:
            return fail(f"--planner={args.planner!r} evaluates a navigator without a checkpoint: give it or a run folder, not both")
        if not args.env:
            return fail(f"--planner={args.planner!r}: give the env(s) to evaluate on with --env (a profile, scene:PATH or 'all')")
        from jaxnav.planners.navigators import POSE_BELIEF

        if args.planner in POSE_BELIEF and args.localize == "none":
            return fail(f"--planner={args.planner!r} acts on a pose belief: give --localize uniform (an unknown start) "
                        f"or --localize known (tracking from the true start)")
        if args.planner not in POSE_BELIEF and args.localize != "none":
            return fail(f"--localize: allowed only with a checkpoint or --planner "
                        f"{' / '.join(POSE_BELIEF)} ({args.planner!r} reads the true pose)")
        for flag, bad in (("--fig-runs", args.fig_runs != 0),
                          ("--step", args.step is not None), ("--fallback", args.fallback)):
            if bad:
                return fail(f"{flag}: allowed only with a checkpoint (the navigators are deterministic and not trained)")
    elif args.run is None and args.checkpoint is None:
        return fail("give a run folder (python eval.py runs/NAME), --checkpoint DIR or --planner NAME")
    if args.n_maps < 1 or args.batch < 1:
        return fail(f"--n-maps={args.n_maps}, --batch={args.batch}: allowed values are integers >= 1")
    if args.fig_runs < 0:
        return fail(f"--fig-runs={args.fig_runs}: allowed values are integers >= 0")
    if not 0 <= args.animate <= min(MAX_ANIMATE, args.n_maps):
        return fail(f"--animate={args.animate}: allowed values are integers 0..{min(MAX_ANIMATE, args.n_maps)} "
                    f"(episodes side by side, at most {MAX_ANIMATE} and at most --n-maps)")
    if args.animate_stride < 0:
        return fail(f"--animate-stride={args.animate_stride}: allowed values are integers >= 0 (0: automatic)")
    if not (math.isfinite(args.animate_fps) and args.animate_fps > 0):
        return fail(f"--animate-fps={args.animate_fps}: allowed values are numbers > 0")

    from jaxnav.run import checkpoint, files, trainer

    checkpoint.quiet()
    if args.planner is not None:
        try:
            names = env_names(args.env, "")
            opts = localize_settings(args) if args.localize != "none" else {}
            learners = {e: PlannerRun(args.planner, e, **opts) for e in names}
        except (ValueError, TypeError, OSError) as e:
            return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
        run_dir = Path("runs") / f"planner_{args.planner}"
        return _evaluate(args, learners, names, None, args.planner, None, {}, "-", run_dir, names[0])
    ckpt_dir = args.checkpoint or args.run / "checkpoints"
    run_dir = args.run or Path(ckpt_dir).parent
    cfg_file = run_dir / "config.json"
    if not Path(ckpt_dir).exists():
        return fail(f"missing checkpoint: no folder {ckpt_dir}")
    try:
        try:
            step, meta = checkpoint.read_meta(ckpt_dir, args.step)
        except checkpoint.CheckpointError:
            if not args.fallback:
                raise
            step, meta = args.step, {}  # this step's metadata is the corrupt part: the config comes from the run
        algo_name = meta.get("algo")
        config = meta.get("config")
        if (config is None or algo_name is None) and cfg_file.exists():
            saved = files.read_json(cfg_file, "run config")
            algo_name, config = algo_name or saved.get("algo"), config or saved.get("config")
        if algo_name is None or config is None:
            return fail(f"checkpoint {ckpt_dir} names no algorithm or config and there is no {cfg_file}")
        algo = trainer.make_algo(algo_name, config)
        net, meta = checkpoint.restore_params(ckpt_dir, trainer.abstract_state(algo), step, fallback=args.fallback)
        step = int(meta["step"])
    except (checkpoint.CheckpointError, ValueError, TypeError, OSError) as e:
        return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    try:
        names = env_names(args.env, algo.config.env)
        learners = {e: learner_on(algo_name, config, e, algo) for e in names}
        if args.localize != "none":
            learners = {e: localized(lrn, args) for e, lrn in learners.items()}
        elif localize_given:  # --localize none: the true pose, a run trained on the estimate too
            learners = {e: true_pose(lrn) for e, lrn in learners.items()}
    except (ValueError, TypeError, OSError) as e:
        return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    return _evaluate(args, learners, names, net, algo_name, step, meta, ckpt_dir, run_dir, algo.config.env)


class PlannerRun:
    """A navigator of ``jaxnav.planners.navigators`` on env ``env_name`` in a learner's shape (``env``,
    ``env_params``, ``policy(net)``) for the evaluation loop; it has no network."""

    def __init__(self, planner: str, env_name: str, **options):
        import jaxnav
        from jaxnav.planners import navigators

        env, self.env_params = jaxnav.make(env_name)
        self.env, self._policy = navigators.make(planner, env, self.env_params, **options)

    def policy(self, net=None):
        return self._policy


def _evaluate(args, learners: dict, names: list, net, algo_name: str, step, meta: dict, ckpt_dir, run_dir,
              own_env: str) -> int:
    """Every env's held-out (and round-trip) rows, the report, figures and animations (a checkpoint's
    or a navigator's: ``net`` None)."""
    import jax

    from jaxnav import evaluation, viewer
    from jaxnav.run import files

    out_dir = args.out or run_dir / "eval"
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return fail(f"--out={out_dir}: cannot create the output folder ({e.strerror or e})")
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    if args.planner is None:
        say(f"loaded {algo_name} checkpoint step {step} ({meta.get('env_steps', '?')} env steps) from {ckpt_dir}")
    else:
        say(f"navigator {algo_name} (no checkpoint: nothing trained)")

    report = {"algo": algo_name, "checkpoint": str(ckpt_dir), "step": step, "env_steps": meta.get("env_steps"),
              "env": own_env, "heldout_seed": args.seed, "n_maps": args.n_maps, "device": str(jax.devices()[0]),
              "envs": {}}
    if args.planner is not None:
        report["planner"] = args.planner
    if args.localize != "none":
        report["localize"] = localize_settings(args)
    elif getattr(getattr(learners[names[0]], "config", None), "localize", "none") != "none":
        c = learners[names[0]].config  # trained on the estimate, evaluated on it with the run's own filter
        report["localize"] = {"prior": c.localize, "particles": c.localize_particles, "kidnap_at": None,
                              "p_kidnap": 0.0, "from": "the run's config"}
    figures = []
    for k, e in enumerate(names):
        lrn = learners[e]
        env, params = lrn.env, lrn.env_params
        policy = lrn.policy(net)
        scenarios = [("heldout", params)]
        if args.round_trip and k == 0:
            scenarios.append(("thesis_round_trip", params.replace(round_trip=True, max_steps=2 * params.max_steps)))
        rows = {}
        for name, p in scenarios:
            t0 = time.time()
            keys = evaluation.heldout_keys(args.seed, args.n_maps)
            res, first = evaluation.evaluate_policy(env, p, policy, keys, args.batch, record=max(4, args.animate))
            res["wall_time_s"] = time.time() - t0
            res["max_steps"] = int(p.max_steps)
            rows[name] = explain(res)
            say(f"{e} {name}: success {pct(res['success'])}, collision {pct(res['collision'])}, "
                f"timeout {pct(res['timeout'])}, SPL {_num(res['spl']['mean'])}, paths shorter than L* "
                f"{res['shorter_than_optimum']} ({res['wall_time_s']:.1f} s)")
            if res.get("localization", {}).get("100"):
                lz = res["localization"]["100"]
                say(f"{e} {name}: pose estimate after 100 steps within 1 m on {100 * lz['below_1m']:.1f}% of the "
                    f"robots (median error {lz['median_m']:.2f} m, 90th percentile {lz['p90_m']:.2f} m)")
            if name == "heldout":
                figures.append((e, lrn, params, first))
        report["envs"][e] = rows
        if k == 0:
            report.update(rows)  # the first env's rows also stay at the top level, as before --env
    # Every figure's title names the run and step (or the navigator) and the family.
    label = f"{run_dir.resolve().name}, {algo_name} step {step}" if args.planner is None else f"navigator {algo_name}"
    try:
        files.write_json(out_dir / "eval.json", report)
        fig_files = [draw_fig5_2(out_dir, e, lrn, params, first, algo_name, net, args, k == 0, label)
                     for k, (e, lrn, params, first) in enumerate(figures)]
        if args.animate:
            for k, (e, lrn, params, first) in enumerate(figures):
                t0 = time.time()
                written, rec = write_animation(out_dir, e, lrn, params, first, net, args, k == 0, label)
                size = sum(os.path.getsize(f) for f in written)
                frames = viewer.frame_count(rec["steps"], rec["stride"])
                report["envs"][e]["animation"] = {"files": [Path(f).name for f in written], "episodes": args.animate,
                                                  "steps": [int(x) for x in rec["steps"]], "stride": rec["stride"],
                                                  "frames": frames, "bytes": size,
                                                  "wall_time_s": round(time.time() - t0, 2),
                                                  "record_s": rec["timing_s"]["record"],
                                                  "render_s": rec["timing_s"]["render"]}
                say(f"{e}: animated {args.animate} episodes, {frames} frames (stride {rec['stride']}), "
                    f"{size / 1e6:.2f} MB in {time.time() - t0:.1f} s (recording {rec['timing_s']['record']:.1f} s "
                    f"with its compile, drawing {rec['timing_s']['render']:.1f} s): "
                    + ", ".join(str(out_dir / Path(f).name) for f in written))
                fig_files += [Path(f).name for f in written if f.endswith(".gif")]
            files.write_json(out_dir / "eval.json", report)
        write_report(out_dir / "report.md", report, fig_files)
    except OSError as e:
        return fail(f"cannot write the evaluation into {out_dir}: {e.strerror or e}")
    if args.json:
        import json

        def brief(r):
            spl = r["spl"]["mean"]
            return {"success": r["success"]["rate"], "collision": r["collision"]["rate"],
                    "timeout": r["timeout"]["rate"], "spl": spl if _finite(spl) else None,
                    "shorter_than_optimum": r["shorter_than_optimum"]}

        print(json.dumps({"algo": algo_name, "step": step, "n_maps": args.n_maps, "seed": args.seed,
                          "envs": {e: brief(r["heldout"]) for e, r in report["envs"].items()}}, allow_nan=False))
    else:
        print(f"wrote {out_dir / 'report.md'}, {out_dir / 'eval.json'}, " + ", ".join(str(out_dir / f) for f in fig_files))
    return 0


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name.replace("scene:", "scene_"))


def write_animation(out_dir, env_name, lrn, params, first, net_params, args, own: bool, label: str):
    """``--animate K``: the greedy episodes on the first K held-out maps (the evaluated ones: same maps,
    same rollout key) recorded in one jitted rollout and written by ``viewer.animate``; returns
    (written paths, the recording)."""
    import numpy as np

    from jaxnav import evaluation, viewer

    k = args.animate
    stride = args.animate_stride or max(1, -(-int(np.max(first[2]["steps"][:k])) // ANIMATE_FRAMES))
    keys = evaluation.heldout_keys(args.seed, args.n_maps)[:k]
    t0 = time.time()
    rec = evaluation.record_heldout(lrn.env, params, lrn.policy(net_params), keys, stride)
    t1 = time.time()
    name = "episodes.gif" if own else f"episodes_{_slug(env_name)}.gif"
    written = viewer.animate(out_dir / name, rec, title=f"{label} on {env_name}: greedy episodes, held-out maps",
                             titles=[f"{env_name}: held-out map {i}" for i in range(k)], fps=args.animate_fps)
    rec["timing_s"] = {"record": round(t1 - t0, 2), "render": round(time.time() - t1, 2)}
    return written, rec


def draw_fig5_2(out_dir, env_name, lrn, params, first, algo_name, net_params, args, own: bool,
                label: str | None = None) -> str:
    """Fig. 5.2 as the thesis draws it: on each of the first 4 held-out maps the optimal path
    (green, solid) beside the learner's greedy path (dark blue, dashed) and, with ``--fig-runs M``,
    the shortest successful one of M exploring runs (orange, dash-dot with dots: the thesis's
    "several runs, keep the shortest"); titled with ``label`` (run and checkpoint step) and the family."""
    import jax
    import numpy as np

    from jaxnav import evaluation, optimal, viewer

    maps, traj, o4 = first
    n_fig = min(4, args.n_maps, len(o4["steps"]))
    best = [None] * n_fig
    if args.fig_runs:
        c = lrn.config
        t = args.fig_temperature if args.fig_temperature is not None else (
            c.temperature_min if c.exploration == "boltzmann" else c.epsilon_min)
        pol = lrn.sampling_policy(net_params, t)
        env = lrn.env
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(evaluation.heldout_keys(args.seed, n_fig), params)
        run = jax.jit(lambda k: evaluation.rollout(env, params, pol, obs, st, k, params.max_steps, record=n_fig,
                                                   stochastic=True))
        for r in range(args.fig_runs):
            out, tr = run(jax.random.fold_in(jax.random.PRNGKey(args.seed), 1000 + r))
            out, tr = jax.tree.map(np.asarray, out), np.asarray(tr)
            for i in range(n_fig):
                if out["success"][i] and (best[i] is None or out["path_length"][i] < best[i][0]):
                    best[i] = (float(out["path_length"][i]), tr[i, :int(out["steps"][i]) + 1])
    panels = []
    for i in range(n_fig):
        m = jax.tree.map(lambda x: x[i], maps)
        n = int(o4["steps"][i]) + 1
        status = "success" if o4["success"][i] else ("collision" if o4["collision"][i] else "timeout")
        opt = optimal.path(m, params)
        paths = []
        if len(opt):
            l_opt = float(np.sum(np.linalg.norm(np.diff(opt, axis=0), axis=-1)))
            paths.append((opt, None, f"optimal L* {l_opt:.1f} m", viewer.OPTIMAL_STYLE))
        paths.append((traj[i, :n], None, f"greedy ({status}, {float(o4['path_length'][i]):.1f} m)", viewer.GREEDY_STYLE))
        if best[i] is not None:
            paths.append((best[i][1], None, f"shortest of {args.fig_runs} runs ({best[i][0]:.1f} m)", viewer.RUNS_STYLE))
        elif args.fig_runs:
            paths.append((traj[i, :1], None, f"none of {args.fig_runs} runs succeeded", viewer.RUNS_STYLE))
        panels.append({"m": m, "paths": paths, "title": f"{env_name}: held-out map {i}"})
    name = "fig5_2_paths.png" if own else f"fig5_2_paths_{_slug(env_name)}.png"
    viewer.render_grid_png(out_dir / name, panels, params.resolution,
                           title=f"Fig. 5.2: {label or algo_name} on {env_name}\n"
                                 f"(green solid: optimal, blue dashed: greedy)")
    return name


def write_report(path, r: dict, fig_files=("fig5_2_paths.png",)) -> None:
    def mean(x):
        if not _finite(x.get("mean")):
            return f"n/a ({x.get('mean_note', 'no value')})"
        return f"{x['mean']:.3f} [{_num(x['ci95'][0])}, {_num(x['ci95'][1])}]"

    na = {"mean": float("nan"), "mean_note": "not measured"}
    if r.get("planner"):
        head = [f"# Evaluation of the navigator {r['planner']} (not trained)", "",
                f"Held-out seed {r['heldout_seed']}, {r['n_maps']} maps per env (`evaluation.heldout_keys`, the "
                f"maps a checkpoint is evaluated on). Device: {r['device']}.", ""]
    else:
        head = [f"# Evaluation of {r['algo']} (trained on {r['env']}), checkpoint step {r['step']}", "",
                f"Checkpoint: `{r['checkpoint']}` ({r['env_steps']} env steps). Held-out seed {r['heldout_seed']}, "
                f"{r['n_maps']} maps per env, drawn apart from the training maps. Device: {r['device']}.", ""]
    if r.get("localize"):
        lz = r["localize"]
        head += [f"The pose is not known (issue 17): Monte Carlo localization, prior `{lz['prior']}`, {lz['particles']:,} "
                 f"particles per robot, kidnap term p = {lz['p_kidnap']}"
                 + (f", free-space score of readings at R every {lz['free_space_step']} m" if lz.get("free_space_step")
                    else "")
                 + _proposal_words(lz.get("proposal"))
                 + (" (the run's own filter: it was trained on the estimate)" if lz.get("from") else "")
                 + (f", every robot carried to a random free pose at step {lz['kidnap_at']}" if lz.get("kidnap_at") is not None
                    else "") + ".", ""]
    lines = head + [
             "| env | scenario | success | collision | timeout | SPL | SPL vs L8 | path length (m) | L* (m) | L8 (m) "
             "| steps | energy |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for env_name, rows in r.get("envs", {r["env"]: r}).items():
        for name in ("heldout", "thesis_round_trip"):
            if name in rows:
                s = rows[name]
                lines.append(f"| {env_name} | {name} | {pct(s['success'])} | {pct(s['collision'])} | "
                             f"{pct(s['timeout'])} | {mean(s['spl'])} | {mean(s.get('spl_l8', na))} | "
                             f"{mean(s['path_length_successful'])} | {mean(s['optimal_length'])} | "
                             f"{mean(s.get('l8_length', na))} | {mean(s['steps_successful'])} | "
                             f"{mean(s['energy_successful'])} |")
    loc = [(env_name, name, rows[name]["localization"]) for env_name, rows in r.get("envs", {}).items()
           for name in ("heldout", "thesis_round_trip") if rows.get(name, {}).get("localization")]
    if loc:
        steps = sorted({int(t) for _, _, lz in loc for t in lz})
        lines += ["", "Error of the pose estimate (m, from the true position) after t steps of the episode (a robot "
                  "whose episode ended before t: at its end), median / 90th percentile / share of robots within 1 m:", "",
                  "| env | scenario | " + " | ".join(f"t = {t}" for t in steps) + " |",
                  "|---|---|" + "---|" * len(steps)]
        for env_name, name, lz in loc:
            cells = [f"{lz[str(t)]['median_m']:.2f} / {lz[str(t)]['p90_m']:.2f} / {100 * lz[str(t)]['below_1m']:.0f}%"
                     if str(t) in lz else "–" for t in steps]
            lines.append(f"| {env_name} | {name} | " + " | ".join(cells) + " |")
    lines += ["", "Rates: 95% Wilson intervals; means: 95% normal intervals. Path length, steps and energy are over "
              "successful episodes. SPL = success × L* / max(L, L*), L* the exact optimum of the disc robot at any "
              "heading to the goal's success disc (`jaxnav.optimal`, lower-bound model; out and back for the round "
              "trip); SPL vs L8 uses the 8-connected grid optimum between cell centres instead.", ""]
    lines += [f"![{'episodes' if f.endswith('.gif') else 'paths'}]({f})" for f in fig_files] + [""]
    Path(path).write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
