"""The drivers end to end: train.py as a subprocess, eval.py as one (--help) and through its main() in
process (the same CLI code without another interpreter start), checkpoints, resume = uninterrupted."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import helpers
from jaxnav.run import checkpoint, files, trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(env="small", n_envs=8, num_updates=40, batch_size=32, replay_capacity=1024, learning_starts=16,
            reward="sparse", progress_weight=0.1)
TINY_ARGS = ["--preset", "reactive", "--nnql.env", "small", "--nnql.n-envs", "8", "--nnql.num-updates", "40", "--nnql.batch-size", "32",
             "--nnql.replay-capacity", "1024", "--nnql.learning-starts", "16", "--chunk", "20", "--no-progress"]


def run(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, env=env, timeout=600, **kw)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """One tiny run through the real train.py, shared by the eval tests."""
    runs = tmp_path_factory.mktemp("runs")
    p = run(["train.py", *TINY_ARGS, "--runs-dir", str(runs), "--run-name", "tiny"])
    assert p.returncode == 0, p.stderr
    return runs / "tiny"


def eval_main(monkeypatch, capsys, argv):
    """``python eval.py ARGV`` through its main() in process (no interpreter start, no re-import of
    JAX): (exit status, stdout, stderr)."""
    monkeypatch.chdir(ROOT)  # as the subprocess ran (scene:scenes/... paths)
    ev = _eval_module(monkeypatch)
    capsys.readouterr()
    code = ev.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_train_py_writes_the_run_folder(trained_run):
    for name in ("config.json", "metrics.jsonl", "fig5_3_successes_per_50_episodes.png",
                 "fig5_4_reward_and_exploration.png"):
        assert (trained_run / name).exists(), name
    rows = files.read_metrics(trained_run / "metrics.jsonl")
    assert [r["update"] for r in rows] == [20, 40]
    assert checkpoint.complete_steps(trained_run / "checkpoints") == [40]


def test_eval_py_reports(trained_run, tmp_path, capsys, monkeypatch):
    out = tmp_path / "ev"
    code, _, err = eval_main(monkeypatch, capsys, [trained_run, "--n-maps", "16", "--batch", "16", "--out", out])
    assert code == 0, err
    report = json.loads((out / "eval.json").read_text())
    for scenario in ("heldout", "thesis_round_trip"):
        r = report[scenario]
        assert r["n_episodes"] == 16
        total = r["success"]["count"] + r["collision"]["count"] + r["timeout"]["count"]
        assert total == 16
        assert 0.0 <= r["spl"]["mean"] <= 1.0
    assert (out / "report.md").read_text().startswith("# Evaluation of nnql")
    assert (out / "fig5_2_paths.png").stat().st_size > 1000


def test_eval_py_on_other_envs_json(trained_run, tmp_path, capsys, monkeypatch):
    """``--env`` (repeatable: a profile and a scene file) gives one row per env; ``--json`` one line."""
    out = tmp_path / "ev"
    code, stdout, err = eval_main(monkeypatch, capsys, [trained_run, "--n-maps", "2", "--batch", "2", "--out", out,
                                                        "--no-round-trip", "--env", "small", "--env",
                                                        "scene:scenes/tiny.txt", "--json"])
    assert code == 0, err
    line = json.loads(stdout.strip().splitlines()[-1])
    assert list(line["envs"]) == ["small", "scene:scenes/tiny.txt"]
    for r in line["envs"].values():
        assert abs(r["success"] + r["collision"] + r["timeout"] - 1.0) < 1e-9
        assert r["shorter_than_optimum"] == 0
    report = json.loads((out / "eval.json").read_text())
    assert report["envs"]["scene:scenes/tiny.txt"]["heldout"]["max_steps"] == 200  # the scene's own step limit
    assert (out / "fig5_2_paths_scene_scenes_tiny_txt.png").stat().st_size > 1000
    md = (out / "report.md").read_text()
    assert "| scene:scenes/tiny.txt | heldout |" in md and "%" in md


def test_eval_py_env_errors(trained_run, tmp_path, capsys, monkeypatch):
    code, _, err = eval_main(monkeypatch, capsys, [trained_run, "--env", "nowhere", "--out", tmp_path / "a"])
    assert code == 2 and "--env='nowhere': allowed values are 'thesis-250'" in err
    bad = tmp_path / "bad.txt"  # a malformed scene: one line naming the file
    bad.write_text("jaxnav-scene: 1\nresolution: 1.0\nmap:\n###\n#S#\n")
    code, _, err = eval_main(monkeypatch, capsys, [trained_run, "--env", f"scene:{bad}", "--out", tmp_path / "b"])
    assert code == 2 and str(bad) in err and len(err.strip().splitlines()) == 1


def test_eval_py_localize(trained_run, tmp_path, capsys, monkeypatch):
    """``--localize known --kidnap-at 3``: the same maps with the pose from a particle filter; the
    report records the setting; a bad value names the flag."""
    out = tmp_path / "ev"
    code, _, err = eval_main(monkeypatch, capsys, [trained_run, "--n-maps", "4", "--batch", "4", "--out", out,
                                                   "--no-round-trip", "--localize", "known", "--particles", "32",
                                                   "--kidnap-at", "3", "--p-kidnap", "0.01", "--json"])
    assert code == 0, err
    report = json.loads((out / "eval.json").read_text())
    assert report["localize"] == {"prior": "known", "particles": 32, "kidnap_at": 3, "p_kidnap": 0.01}
    r = report["heldout"]
    assert r["success"]["count"] + r["collision"]["count"] + r["timeout"]["count"] == 4
    code, _, err = eval_main(monkeypatch, capsys, [trained_run, "--localize", "uniform", "--particles", "1", "--out",
                                                   tmp_path / "b"])
    assert code == 2 and "particles=1: allowed values are integers >= 2" in err


_eval_module = helpers.eval_module  # eval.py as a module (its main() in process)


def test_eval_py_planner(tmp_path, capsys, monkeypatch):
    """``--planner thermal --env ...``: a navigator evaluated with no checkpoint, row for row what
    ``evaluation.evaluate_policy`` gives for ``reactive.make_policy`` on the same held-out maps;
    a navigator with a run, without --env or with a checkpoint-only flag is refused by name."""
    import jaxnav
    from jaxnav import evaluation
    from jaxnav.planners import navigators, reactive

    out = tmp_path / "ev"
    ev = _eval_module(monkeypatch)
    assert ev.main(["--planner", "thermal", "--env", "scene:scenes/tiny.txt", "--n-maps", "3", "--batch", "3",
                    "--no-round-trip", "--out", str(out)]) == 0
    report = json.loads((out / "eval.json").read_text())
    assert report["planner"] == "thermal" and report["step"] is None
    env, params = jaxnav.make("scene:scenes/tiny.txt")
    ref, _ = evaluation.evaluate_policy(env, params, reactive.make_policy(params), evaluation.heldout_keys(0, 3), 3)
    got = report["envs"]["scene:scenes/tiny.txt"]["heldout"]
    for k in ("success", "collision", "timeout"):
        assert got[k]["count"] == ref[k]["count"], k
    np.testing.assert_allclose(got["path_length_successful"]["mean"], ref["path_length_successful"]["mean"], rtol=1e-6)
    assert (out / "report.md").read_text().startswith("# Evaluation of the navigator thermal")
    capsys.readouterr()
    for argv, msg in [(["--planner", "thermal"], "give the env(s) to evaluate on with --env"),
                      (["runs/x", "--planner", "thermal", "--env", "small"], "not both"),
                      (["--planner", "thermal", "--env", "small", "--localize", "known"], "--localize: allowed only with a checkpoint")]:
        assert ev.main(argv) == 2
        assert msg in capsys.readouterr().err
    import typing

    hint = typing.get_type_hints(ev.Args, globalns=vars(ev))["planner"]  # Optional[Literal[...]]
    assert set(navigators.NAVIGATORS) == set(typing.get_args(typing.get_args(hint)[0]))


def test_eval_py_animate(trained_run, tmp_path, capsys, monkeypatch):
    """``eval.py --animate K`` (through its main(), in process): a GIF of K held-out episodes with
    ceil(longest episode / stride) + 1 frames that Pillow opens; bad values name the flag."""
    from PIL import Image

    ev = _eval_module(monkeypatch)
    out = tmp_path / "ev"
    assert ev.main([str(trained_run), "--n-maps", "2", "--batch", "2", "--no-round-trip", "--animate", "2",
                    "--animate-stride", "10", "--out", str(out)]) == 0
    anim = json.loads((out / "eval.json").read_text())["envs"]["small"]["animation"]
    assert anim["files"] == ["episodes.gif"] and anim["stride"] == 10 and len(anim["steps"]) == 2
    with Image.open(out / "episodes.gif") as im:
        assert im.n_frames == anim["frames"] == -(-max(anim["steps"]) // 10) + 1
    assert "![episodes](episodes.gif)" in (out / "report.md").read_text()
    capsys.readouterr()
    assert ev.main([str(trained_run), "--n-maps", "2", "--animate", "3"]) == 2
    assert "--animate=3: allowed values are integers 0..2" in capsys.readouterr().err


def test_eval_py_missing_checkpoint(tmp_path, capsys, monkeypatch):
    code, _, err = eval_main(monkeypatch, capsys, [tmp_path / "nope"])
    assert code == 2 and "missing checkpoint" in err


def test_eval_py_partial_checkpoint(trained_run, tmp_path, capsys, monkeypatch):
    broken = tmp_path / "broken"
    (broken / "checkpoints" / "40.orbax-checkpoint-tmp-1").mkdir(parents=True)
    shutil.copy(trained_run / "config.json", broken / "config.json")
    code, _, err = eval_main(monkeypatch, capsys, [broken])
    assert code == 2 and "only partial" in err


def test_eval_py_wrong_format_version(trained_run, tmp_path, capsys, monkeypatch):
    bad = tmp_path / "bad"
    shutil.copytree(trained_run, bad)
    meta_file = bad / "checkpoints" / "40" / "meta" / "metadata"
    meta = json.loads(meta_file.read_text())
    meta["format_version"] = 99
    meta_file.write_text(json.dumps(meta))
    code, _, err = eval_main(monkeypatch, capsys, [bad])
    assert code == 2 and "format_version=99" in err


def test_train_py_refuses_bad_values(tmp_path):
    p = run(["train.py", "--nnql.exploration", "softmax", "--runs-dir", str(tmp_path)])
    assert p.returncode != 0 and "boltzmann" in (p.stderr + p.stdout)
    p = run(["train.py", "--nnql.gamma", "1.5", "--runs-dir", str(tmp_path)])
    assert p.returncode == 2 and "--nnql.gamma=1.5" in p.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_help_lists_options():
    for script in ("train.py", "eval.py"):
        p = run([script, "--help"])
        assert p.returncode == 0 and "--seed" in p.stdout


def test_resume_equals_uninterrupted(tmp_path):
    cfg = dict(TINY, maps_refresh_every=30)
    full, _ = trainer.train(tmp_path / "full", "nnql", cfg, seed=1, chunk=20, progress=False, plots=False)
    trainer.train(tmp_path / "cut", "nnql", cfg, seed=1, chunk=20, progress=False, plots=False, stop_after=20)
    assert checkpoint.complete_steps(tmp_path / "cut" / "checkpoints") == [20]
    resumed, _ = trainer.train(tmp_path / "cut", "nnql", cfg, seed=1, resume=True, progress=False, plots=False)
    for a, b in zip(jax.tree.leaves(full.params), jax.tree.leaves(resumed.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = files.read_metrics(tmp_path / "cut" / "metrics.jsonl")
    assert [r["update"] for r in rows] == [20, 30, 40]


def test_checkpoint_round_trip_and_tmp_folder_ignored(tmp_path):
    algo = trainer.make_algo("nnql", TINY)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    rs, _ = jax.jit(algo.run, static_argnums=1)(rs, 5)
    mngr = checkpoint.manager(tmp_path)
    checkpoint.save(mngr, 5, rs, {"algo": "nnql", "update": 5})
    mngr.close()
    (tmp_path / "9.orbax-checkpoint-tmp-77").mkdir()  # a crash mid-save of a later step
    restored, meta = checkpoint.restore(tmp_path, trainer.abstract_state(algo))
    assert meta["step"] == 5
    for a, b in zip(jax.tree.leaves(rs), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    act = jax.jit(lambda r: algo.policy(r.params)(r.obs, r.env_state))
    np.testing.assert_array_equal(act(rs), act(restored))
    checkpoint.manager(tmp_path).close()  # opening a manager cleans the partial folder
    assert not list(tmp_path.glob("*orbax-checkpoint-tmp*"))


def test_restore_rejects_a_different_config(tmp_path):
    algo = trainer.make_algo("nnql", TINY)
    rs = jax.jit(algo.init)(jax.random.PRNGKey(0))
    mngr = checkpoint.manager(tmp_path)
    checkpoint.save(mngr, 1, rs, {"algo": "nnql", "update": 1})
    mngr.close()
    other = trainer.make_algo("nnql", dict(TINY, hidden=16))
    with pytest.raises(checkpoint.CheckpointError, match="does not match"):
        checkpoint.restore(tmp_path, trainer.abstract_state(other))


def test_ctrl_c_saves_a_checkpoint(tmp_path):
    """SIGINT mid-run: the chunk in flight finishes, train.py saves it and exits 130 with the resume command."""
    import signal
    import time

    args = [a if a != "40" else "100000" for a in TINY_ARGS]  # a budget it will not finish
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "train.py", *args, "--runs-dir", str(tmp_path), "--run-name", "cut",
                             "--checkpoint-every", "1000"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / "cut" / "metrics.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and len(files.read_metrics(metrics)) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "resume with: python train.py --resume" in err
    steps = checkpoint.complete_steps(tmp_path / "cut" / "checkpoints")
    assert steps and steps[-1] >= 40 and steps[-1] % 20 == 0


def test_train_py_on_the_estimate(tmp_path, capsys, monkeypatch):
    """``train.py --nnql.localize known`` (issue 17 (c)): the learner trains on a particle filter's
    estimate (``localization.LocalizedEnv``), not the true pose. Checked against the true pose the
    env state still carries: at the start the estimate is it (V_t equals the sector of the goal seen
    from the true pose, computed here from the state); 10 update steps later V_t is the sector seen
    from the estimate, which differs from the true pose and tracks it within 0.6 m.
    eval.py evaluates such a run on its own filter (the report says so); ``--localize`` replaces
    that filter (not a second one around it), ``--localize none`` removes it; bad values name the field."""
    import types

    import jaxnav.env as jenv
    from jaxnav.localization import LocalizedEnv, PoseBeliefState
    from jaxnav.run import build

    tr = helpers.train_module(monkeypatch)
    runs = tmp_path / "runs"
    args = [a for a in TINY_ARGS if a != "--no-progress"]
    args[args.index("--nnql.num-updates") + 1] = "10"
    assert tr.main([*args, "--chunk", "10", "--no-progress", "--nnql.localize", "known",
                    "--nnql.localize-particles", "16", "--runs-dir", str(runs), "--run-name", "est"]) == 0
    cfg = json.loads((runs / "est" / "config.json").read_text())["config"]
    assert cfg["localize"] == "known" and cfg["localize_particles"] == 16

    lrn, layout = trainer.learner_and_layout("nnql", cfg)  # train.py's learner and its compiled functions
    assert isinstance(lrn.env, LocalizedEnv) and lrn.env.n_particles == 16
    rs = layout.init(jax.random.PRNGKey(3))
    assert isinstance(rs.env_state, PoseBeliefState)
    es = rs.env_state
    np.testing.assert_array_equal(np.asarray(rs.obs[:, 9]) * 8, jax.vmap(jenv.target_sector)(es.pos, es.theta, es.target))
    rs, _ = layout.run(rs, 10)
    es = rs.env_state
    np.testing.assert_array_equal(np.asarray(rs.obs[:, 9]) * 8,
                                  jax.vmap(jenv.target_sector)(es.est_pos, es.est_theta, es.target))
    err = np.linalg.norm(np.asarray(es.est_pos) - np.asarray(es.pos), axis=-1)
    assert np.median(err) < 0.6 and np.any(err > 0), err

    out = tmp_path / "ev"
    code, _, err = eval_main(monkeypatch, capsys, [runs / "est", "--n-maps", "2", "--batch", "2", "--out", out,
                                                   "--no-round-trip", "--json"])
    assert code == 0, err
    report = json.loads((out / "eval.json").read_text())
    assert report["localize"]["prior"] == "known" and report["localize"]["particles"] == 16
    assert "Monte Carlo localization" in (out / "report.md").read_text()
    ev = _eval_module(monkeypatch)
    swapped = ev.localized(lrn, types.SimpleNamespace(localize="uniform", particles=8, kidnap_at=None, p_kidnap=None,
                                                      planner=None))
    assert swapped.env.n_particles == 8 and swapped.env.prior == "uniform"
    assert not isinstance(swapped.env.env, LocalizedEnv)
    plain = ev.true_pose(lrn)  # --localize none
    assert not isinstance(plain.env, LocalizedEnv) and plain.config.localize == "none"
    for bad, msg in ((dict(localize="gps"), "localize='gps': allowed values are 'none', 'known', 'uniform'"),
                     (dict(localize_particles=1), "localize-particles=1: allowed values are integers >= 2"),
                     (dict(obs="guided"), "localize='known': allowed values are 'none' unless obs='reactive'")):
        with pytest.raises(ValueError, match=msg):
            build.make_learner("nnql", dict(cfg, **bad))
