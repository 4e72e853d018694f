"""``python train.py --preset thesis`` (issue 19): the preset's fields, a new map at every episode end
(Alg. 5.4 line 3) and the stop after ``max_rounds`` episodes; the options' defaults change nothing."""
import importlib.util
import sys
from pathlib import Path

import jax
import numpy as np

from jaxnav.learners import nnql
from jaxnav.run.build import make_learner

# train.py is a script beside the package, not a module on the path (CI runs plain ``pytest``)
_spec = importlib.util.spec_from_file_location("_jaxnav_train_cli_preset", Path(__file__).resolve().parents[1] / "train.py")
train = sys.modules[_spec.name] = importlib.util.module_from_spec(_spec)  # dataclasses look the module up
_spec.loader.exec_module(train)


def test_preset_resolves_to_the_thesis_run():
    cfg = train._with_preset(nnql.train_py_defaults(), "thesis")
    assert cfg == nnql.thesis_defaults()
    assert (cfg.n_envs, cfg.max_rounds, cfg.new_map_each_episode, cfg.epsilon, cfg.epsilon_decay, cfg.epsilon_min,
            cfg.optimizer, cfg.lr, cfg.lr_end, cfg.hidden, cfg.obs_layout, cfg.action_set, cfg.reward) == (
        1, 500, True, 1.0, 0.995, 0.01, "sgd", 1e-3, 1e-3, 8, "thesis16", "five", "thesis")
    cfg.validate()


def test_every_preset_resolves_to_its_own_defaults_and_a_given_field_is_kept():
    """``--preset NAME`` gives exactly ``NNQLConfig(**PRESETS[NAME])`` (a field the preset leaves out
    takes NNQLConfig's default, not the generalist's: ``reactive`` runs 1 SGD step per env step, as
    ``nnql.reactive_defaults``, not the generalist's 4); a field given on the command line stays."""
    assert train._with_preset(nnql.train_py_defaults(), "reactive") == nnql.reactive_defaults()
    assert nnql.reactive_defaults().updates_per_step == 1 and nnql.train_py_defaults().updates_per_step == 4
    given = train._with_preset(nnql.train_py_defaults(lr=0.01, env="maze"), "reactive")
    assert (given.lr, given.env, given.obs) == (0.01, "maze", "reactive")


def test_new_map_each_episode_and_max_rounds():
    cfg = nnql.thesis_defaults(env="small", n_envs=1, max_rounds=2, num_updates=300)  # episodes <= 150 steps
    algo = make_learner("nnql", cfg)

    def init_and_run(key):  # one jitted program (init's and run's map generator compile together)
        rs = algo.init(key)
        return (rs, *algo.run(rs, 300))

    rs, rs2, m = jax.jit(init_and_run)(jax.random.PRNGKey(0))
    ep = np.asarray(m["episodes"])
    done_at = int(np.flatnonzero(ep)[-1])
    assert algo.finished(rs2) and int(rs2.episodes) == 2 == ep.sum()  # 2 rounds of one robot
    assert int(rs2.t) == done_at + 1 and not np.asarray(m["loss"])[done_at + 1:].any()  # then nothing changes
    assert (np.asarray(rs2.env_state.map.grid) != np.asarray(rs.env_state.map.grid)).any()  # a new map


def test_defaults_keep_the_old_maps():
    cfg = nnql.reactive_defaults(env="small", n_envs=2, num_updates=40, batch_size=8, learning_starts=8, hidden=8)
    assert not cfg.new_map_each_episode and cfg.max_rounds == 0
    algo = make_learner("nnql", cfg)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    rs2, m = jax.jit(algo.run, static_argnums=1)(rs, 40)
    assert int(m["episodes"].sum()) > 0
    np.testing.assert_array_equal(np.asarray(rs2.env_state.map.grid), np.asarray(rs.env_state.map.grid))
