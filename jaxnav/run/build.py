"""Build what a driver runs from a config: the env (``jaxnav.make``) and the learner on it.

Learners never build their env (ARCHITECTURE.md): ``make_env`` turns a learner config's env
fields (``env``, ``backend``, ``reward``, ``progress_weight``, ``safe_rule``, ``obs``) into
``(env, env_params)`` (``obs='guided'``: the env wrapped in ``jaxnav.guided.GuidedEnv``), and ``make_learner`` hands that env to the learner class.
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
    overrides = {"reward": config.reward, "progress_weight": config.progress_weight,
                 "drive": getattr(config, "drive", "diff"), **(env_overrides or {})}
    env, params = jaxnav.make(config.env, backend=config.backend, **overrides)
    if not config.safe_rule:
        params = params.replace(safe_rule=False)
    if getattr(config, "obs", "reactive") == "guided":
        env = GuidedEnv(env, params=params, plan=PlanConfig(known_map=bool(getattr(config, "known_map", False))),
                        shield=SteerConfig() if getattr(config, "shield", True) else None,
                        aim=getattr(config, "guide_to", "waypoint"), bearing=getattr(config, "bearing", False))
    return env, params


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
