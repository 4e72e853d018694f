"""Build what a driver runs from a config: the env (``jaxnav.make``) and the learner on it.

Learners never build their env (ARCHITECTURE.md): ``make_env`` turns a learner config's env
fields (``env``, ``backend``, ``reward``, ``progress_weight``, ``safe_rule``, ``obs``, ``localize``) into
``(env, env_params)`` (``obs='guided'``: the env wrapped in ``jaxnav.guided.GuidedEnv``; ``localize``: in
``jaxnav.localization.LocalizedEnv``), and ``make_learner`` hands that env to the learner class.
"""
from __future__ import annotations

import dataclasses

import jaxnav
from jaxnav.belief import PlanConfig
from jaxnav.guided import GuidedEnv, SteerConfig
from jaxnav.learners import bc, irl, linear_sarsa, mc, nnql, pso_tune, tabular

# name -> (learner class, config class, the config ``python train.py --algo NAME`` starts from)
ALGOS = {
    "nnql": (nnql.NNQL, nnql.NNQLConfig, nnql.train_py_defaults),
    "qlearning": (tabular.QLearning, tabular.TabularConfig, tabular.qlearning_defaults),
    "sarsa": (tabular.Sarsa, tabular.TabularConfig, tabular.sarsa_defaults),
    "linear_sarsa": (linear_sarsa.LinearSarsa, linear_sarsa.LinearSarsaConfig, linear_sarsa.train_py_defaults),
    "mc": (mc.MonteCarlo, mc.MCConfig, mc.train_py_defaults),
    "bc": (bc.BC, bc.BCConfig, bc.train_py_defaults),
    "maxent_irl": (irl.MaxEntIRL, irl.IRLConfig, irl.train_py_defaults),
    "pso_tune": (pso_tune.PSOTune, pso_tune.PSOTuneConfig, pso_tune.train_py_defaults),
}


def make_env(config, env_overrides: dict | None = None):
    """``(env, env_params)`` of a learner config: its profile and backend, with the learner's
    reward settings, drive and safe-state rule written into ``EnvParams`` (plus ``env_overrides``)."""
    irl_run = getattr(config, "irl_reward", "")
    reward = {"reward": "sparse", "progress_weight": 0.0} if irl_run else \
        {"reward": config.reward, "progress_weight": config.progress_weight}
    overrides = {**reward, "drive": getattr(config, "drive", "diff"), **(env_overrides or {})}
    env, params = jaxnav.make(config.env, backend=config.backend, **overrides)
    if not config.safe_rule:
        params = params.replace(safe_rule=False)
    if irl_run:
        if getattr(config, "obs", "reactive") != "reactive":
            raise ValueError(f"irl_reward={irl_run!r}: allowed with obs='reactive' only")
        w, move_feature = irl_weights(irl_run)
        env = irl.IRLRewardEnv(env, params, w, move_feature)
    if getattr(config, "obs", "reactive") == "guided":
        env = GuidedEnv(env, params=params, plan=PlanConfig(known_map=bool(getattr(config, "known_map", False))),
                        shield=SteerConfig() if getattr(config, "shield", True) else None,
                        aim=getattr(config, "guide_to", "waypoint"), bearing=getattr(config, "bearing", False))
    if getattr(config, "localize", "none") != "none":
        from jaxnav.localization import LocalizationConfig, LocalizedEnv

        env = LocalizedEnv(env, params, LocalizationConfig(n_headings=36, sensor_model="rays"),
                           particles=int(config.localize_particles), prior=config.localize)
    return env, params


def irl_weights(run_dir) -> tuple:
    """(w, move_feature) of the latest checkpoint of a ``maxent_irl`` run folder (``LearnerConfig.irl_reward``)."""
    import jax
    from pathlib import Path

    from jaxnav.run import checkpoint, files

    run_dir = Path(run_dir)
    if not (run_dir / "config.json").exists():
        raise ValueError(f"irl_reward={str(run_dir)!r}: no run folder there (no config.json); allowed values are "
                         "folders of `train.py --algo maxent_irl` runs")
    saved = files.read_json(run_dir / "config.json", "run config")
    if saved.get("algo") != "maxent_irl":
        raise ValueError(f"irl_reward={str(run_dir)!r}: a {saved.get('algo')!r} run; allowed values are folders of "
                         "`train.py --algo maxent_irl` runs")
    learner = make_learner("maxent_irl", saved["config"])
    abstract = jax.eval_shape(learner.init, jax.random.PRNGKey(0))
    w, _ = checkpoint.restore_params(run_dir / "checkpoints", abstract)
    return w, learner.config.move_feature


def config_of(algo: str, config):
    """The config object of learner ``algo`` from a config object or a dict of its fields."""
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r}: allowed values are {', '.join(map(repr, ALGOS))}")
    cfg_cls = ALGOS[algo][1]
    if isinstance(config, cfg_cls):
        return config
    names = {f.name for f in dataclasses.fields(cfg_cls)}
    unknown = sorted(set(config) - names)
    if unknown:
        raise ValueError(f"config fields {unknown} are not {cfg_cls.__name__} fields ({sorted(names)})")
    return cfg_cls(**config)


def make_learner(algo: str, config, env_overrides: dict | None = None):
    """The learner ``algo`` (an ``ALGOS`` name) on the env its config names.

    ``config``: the learner's config object or a dict of its fields (as config.json stores it).
    """
    cfg = config_of(algo, config).validate()
    env, params = make_env(cfg, env_overrides)
    return ALGOS[algo][0](cfg, env, params)
