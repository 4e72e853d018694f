"""Issue 20 (Trust): run folders never mix, checkpoints are verified, bad inputs are one-line errors.

One tiny run is trained by two real ``train.py`` processes started together on the same run
name (the concurrency test); every other test works on copies of it. The CLIs' ``main`` is
called in-process where no real process is needed (no JAX start-up per case).
"""
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxnav.run import checkpoint, files, trainer

ROOT = Path(__file__).resolve().parents[1]
# a fixed scene (absolute path: the in-process CLIs run from any folder): no map generator to compile or trace
# in the train.py processes, the in-process trainings and every abstract state (restore, eval)
TINY = {"--preset": "reactive", "--nnql.env": f"scene:{ROOT / 'scenes' / 'tiny.txt'}", "--nnql.n-envs": "8", "--nnql.num-updates": "40", "--nnql.batch-size": "32",
        "--nnql.replay-capacity": "1024", "--nnql.learning-starts": "16", "--chunk": "20", "--checkpoint-every": "1"}


def tiny(**over):
    """train.py arguments of the tiny run (steps 20 and 40 saved); ``lr="1e38"`` sets ``--nnql.lr``."""
    opts = dict(TINY, **{f"--nnql.{k.replace('_', '-')}": v for k, v in over.items()})
    return [x for kv in opts.items() for x in kv] + ["--no-progress"]


TINY_ARGS = tiny()
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


def cli(name):
    """The ``main`` of train.py / eval.py, imported (once) from the checkout."""
    mod_name = f"_jaxnav_{name}_cli"
    if mod_name not in sys.modules:
        spec = importlib.util.spec_from_file_location(mod_name, ROOT / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = mod  # dataclasses look their module up while the file runs
        spec.loader.exec_module(mod)
    return sys.modules[mod_name].main


def run(args):
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, env=ENV, timeout=600)


def strict_loads(text):
    """``json.loads`` that fails on the non-standard NaN / Infinity tokens."""
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON token {c}"))


def state_of(run_dir, step=None):
    cfg = json.loads((run_dir / "config.json").read_text())
    algo = trainer.make_algo(cfg["algo"], cfg["config"])
    return checkpoint.restore(run_dir / "checkpoints", trainer.abstract_state(algo), step)


def flip_bytes_so_it_still_decodes(run_dir, step: int, n: int = 16) -> str:
    """XOR ``n`` bytes inside the largest array data file of checkpoint ``step`` at a place where
    the zstd chunks still decode (to other values), and return the restore's error message.

    Places where the flip breaks decoding (also a one-line error, tested apart) are put back and
    the next place is tried; the run is deterministic, so the same place is found every time."""
    state_dir = run_dir / "checkpoints" / str(step) / "state"
    data = max((p for p in state_dir.rglob("*") if p.is_file() and p.parent.name == "d"),
               key=lambda p: p.stat().st_size)
    clean = data.read_bytes()
    cfg = json.loads((run_dir / "config.json").read_text())
    abstract = trainer.abstract_state(trainer.make_algo(cfg["algo"], cfg["config"]))
    for frac in np.linspace(0.5, 0.95, 10):
        b = bytearray(clean)
        at = int(frac * len(b))
        b[at:at + n] = bytes(x ^ 0xFF for x in b[at:at + n])
        data.write_bytes(bytes(b))
        with pytest.raises(checkpoint.CheckpointError) as e:
            checkpoint.restore(run_dir / "checkpoints", abstract, step)
        if "fails its checksum" in str(e.value):
            return str(e.value)
        assert "cannot read array ." in str(e.value)  # did not decode: put back, try further on
    data.write_bytes(clean)
    pytest.fail(f"no flip of {data} decoded")


@pytest.fixture(scope="module")
def contested(tmp_path_factory):
    """Two real train.py processes started together on one run name: (run_dir, [(rc, stdout, stderr, wall)])."""
    runs = tmp_path_factory.mktemp("runs")
    cmd = [sys.executable, "train.py", *TINY_ARGS, "--runs-dir", str(runs), "--run-name", "same"]
    t0 = time.time()
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    results = []
    pending = dict(enumerate(procs))
    done = {}
    while pending:
        for i, p in list(pending.items()):
            if p.poll() is not None:
                done[i] = time.time() - t0
                del pending[i]
        time.sleep(0.05)
    for i, p in enumerate(procs):
        out, err = p.communicate(timeout=60)
        results.append((p.returncode, out, err, done[i]))
    return runs / "same", results


@pytest.fixture
def copy(contested, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(contested[0], dst)
    return dst


def test_two_processes_on_one_run_folder_exactly_one_trains(contested):
    run_dir, results = contested
    codes = sorted(r[0] for r in results)
    assert codes == [0, 2], [r[2] for r in results]
    (won,) = [r for r in results if r[0] == 0]
    (lost,) = [r for r in results if r[0] == 2]
    assert lost[3] < won[3]  # the loser stops at once, it does not wait for the winner
    err = lost[2].strip()
    assert "\n" not in err and err.startswith("error: ")
    assert "in use by another process" in err or "already exists" in err
    rows = files.read_metrics(run_dir / "metrics.jsonl")
    assert [r["update"] for r in rows] == [20, 40]  # one run's rows, not interleaved
    assert checkpoint.complete_steps(run_dir / "checkpoints") == [20, 40]
    assert not (run_dir / files.LOCK_NAME).exists()  # released on exit


def test_existing_run_name_is_refused(contested, capsys):
    run_dir, _ = contested
    before = sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*"))
    cfg = (run_dir / "config.json").read_bytes()
    code = cli("train")([*TINY_ARGS, "--seed", "5", "--runs-dir", str(run_dir.parent), "--run-name", "same"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err == (f"error: run folder {run_dir} already exists: use --resume {run_dir} to continue it or "
                   f"--overwrite to replace it")
    assert sorted(str(p.relative_to(run_dir)) for p in run_dir.rglob("*")) == before
    assert (run_dir / "config.json").read_bytes() == cfg


def test_resume_of_a_finished_run_says_it_is_complete(copy, capsys):
    code = cli("train")(["--resume", str(copy), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0
    assert f"run {copy} is already complete (update 40 of 40): nothing to resume" in out
    assert checkpoint.complete_steps(copy / "checkpoints") == [20, 40]


def test_run_lock_refuses_a_live_holder_and_takes_over_a_dead_ones(tmp_path):
    (tmp_path / files.LOCK_NAME).write_text("999999999\n")  # left by a killed process: no flock held
    with files.RunLock(tmp_path):
        assert (tmp_path / files.LOCK_NAME).read_text().strip() == str(os.getpid())
        with pytest.raises(files.RunLocked, match=f"in use by another process \\(pid {os.getpid()}"):
            files.RunLock(tmp_path).acquire()
    assert not (tmp_path / files.LOCK_NAME).exists()
    files.RunLock(tmp_path).acquire().release()


def test_overwrite_replaces_the_old_run_and_a_nan_loss_stops_training(copy, capsys):
    """--overwrite removes the old run first (no higher old step left for eval to load); a chunk
    with NaN loss (lr 1e38 diverges in the second chunk) stops with exit 2 and is not saved."""
    shutil.copytree(copy / "checkpoints" / "40", copy / "checkpoints" / "3000")
    (copy / "old.txt").write_text("old run")
    args = [*tiny(learning_starts="160", lr="1e38", lr_end="1e38"), "--seed", "3", "--runs-dir", str(copy.parent),
            "--run-name", copy.name, "--overwrite"]
    code = cli("train")(args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: training diverged: non-finite loss in updates 21-40") and "\n" not in err
    assert f"the last good checkpoint is step 20 in {copy / 'checkpoints'}" in err
    assert not (copy / "old.txt").exists()
    assert checkpoint.complete_steps(copy / "checkpoints") == [20]  # old 40 and 3000 gone, bad 40 not saved
    assert json.loads((copy / "config.json").read_text())["seed"] == 3
    rows = [strict_loads(line) for line in (copy / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in rows] == [20, 40]
    assert math.isfinite(rows[0]["loss"]) and "loss_note" not in rows[0]
    assert rows[1]["loss"] is None and "NaN or infinite loss" in rows[1]["loss_note"]
    _, meta = state_of(copy)
    assert meta["step"] == 20


def test_flipped_bytes_are_caught_and_fallback_is_only_on_request(contested, copy, capsys):
    msg = flip_bytes_so_it_still_decodes(copy, 40)
    assert msg.startswith(f"checkpoint step 40 ({copy / 'checkpoints' / '40'}) is corrupt: array .")
    assert msg.endswith("(--fallback restores the latest earlier step that verifies, of [20])")
    assert cli("eval")([str(copy)]) == 2  # the real process and its one line: test_undecodable_checkpoint_is_one_line
    assert capsys.readouterr().err == f"error: {msg}\n"
    assert not (copy / "eval").exists()
    # train.py --resume refuses it too, then --fallback continues from step 20 and says so
    train = cli("train")
    assert train(["--resume", str(copy), "--no-progress"]) == 2
    assert "step 40" in capsys.readouterr().err
    assert train(["--resume", str(copy), "--fallback", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning: checkpoint step 40" in err and "restored the earlier verified checkpoint step 20" in err
    assert (copy / "checkpoints_corrupt" / "40").is_dir()
    assert checkpoint.complete_steps(copy / "checkpoints") == [20, 40]
    resumed, _ = state_of(copy)
    original, _ = state_of(contested[0])
    for a, b in zip(jax.tree.leaves(original), jax.tree.leaves(resumed)):  # = the uninterrupted run
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_eval_fallback_restores_the_previous_verified_step(copy, capsys):
    """eval.py --fallback takes step 20 and says so (an unwritable --out then stops it before the
    evaluation compiles: a one-line error too)."""
    flip_bytes_so_it_still_decodes(copy, 40)
    assert cli("eval")([str(copy), "--fallback", "--out", "/proc/jaxnav-eval"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3, err
    assert err[0].startswith("warning: checkpoint step 40") and err[0].endswith("trying an earlier step")
    assert err[1] == "warning: restored the earlier verified checkpoint step 20 instead of step 40 (--fallback)"
    assert err[2].startswith("error: --out=/proc/jaxnav-eval: cannot create the output folder")


def test_undecodable_checkpoint_is_one_line(copy):
    (copy / "checkpoints" / "40" / "state" / "manifest.ocdbt").write_bytes(b"garbage!!")
    p = run(["eval.py", str(copy)])
    err = p.stderr.strip()
    assert p.returncode == 2 and "\n" not in err, err  # no Orbax / TensorStore tracebacks
    assert err.startswith(f"error: checkpoint step 40 ({copy / 'checkpoints' / '40'}) is corrupt: cannot read "
                          f"array .")


def test_config_json_parse_error_names_the_file(copy, capsys):
    (copy / "config.json").write_text('{"algo": "nnql",')
    assert cli("train")(["--resume", str(copy)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: run config {copy / 'config.json'} is not valid JSON") and "\n" not in err


@pytest.mark.parametrize("option", ["--nnql.lr", "--nnql.temperature", "--nnql.gamma", "--nnql.lr-end"])
@pytest.mark.parametrize("value", ["inf", "nan", "-inf"])
def test_non_finite_options_are_refused(option, value, tmp_path, capsys):
    assert cli("train")([f"{option}={value}", "--runs-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {option}={float(value)!r}: allowed values are finite numbers"), err
    assert not any(tmp_path.iterdir())


def test_every_float_field_of_every_learner_is_checked():
    import dataclasses

    for name, (_, cfg_cls, defaults) in trainer.ALGOS.items():
        cfg = defaults()
        for f in dataclasses.fields(cfg):
            v = getattr(cfg, f.name)
            if isinstance(v, float):
                bad = dataclasses.replace(cfg, **{f.name: float("inf")})
            elif isinstance(v, tuple) and v and all(isinstance(x, float) for x in v):
                bad = dataclasses.replace(cfg, **{f.name: v[:-1] + (float("nan"),)})
            else:
                continue
            with pytest.raises(ValueError, match=f"--{f.name.replace('_', '-')}=.*finite numbers"):
                bad.validate()


def test_unwritable_runs_dir_is_one_line(tmp_path, capsys):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    for where, why in (("/proc", "cannot write there"), (str(a_file), "it is a file, not a folder")):
        assert cli("train")(["--runs-dir", where, "--run-name", "x"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: --runs-dir={where}: {why}") and "\n" not in err
        assert err.endswith("allowed values are writable folders")


def test_strict_json_writes_null_with_a_reason(tmp_path):
    obj = {"spl": float("nan"), "ci95": [0.5, float("inf")], "n": np.float32(2.5), "sub": {"mean": -np.inf},
           "path_length": {"mean": float("nan"), "mean_note": "no successful episode"}}
    files.write_json(tmp_path / "x.json", obj)
    text = (tmp_path / "x.json").read_text()
    back = strict_loads(text)
    assert back["spl"] is None and back["spl_note"] == "not finite (nan)"
    assert back["ci95"] == [0.5, None] and back["ci95_note"] == "not finite (inf)"
    assert back["n"] == 2.5 and back["sub"] == {"mean": None, "mean_note": "not finite (-inf)"}
    assert back["path_length"] == {"mean": None, "mean_note": "no successful episode"}
    files.append_metrics(tmp_path / "m.jsonl", {"update": 1, "loss": float("nan")})
    assert files.read_metrics(tmp_path / "m.jsonl") == [{"update": 1, "loss": None, "loss_note": "not finite (nan)"}]


def test_restore_params_reads_the_network_of_a_checkpoint_whose_env_state_differs(tmp_path):
    """``checkpoint.restore_params`` (what eval.py and the benchmarks use) reads the network through
    the layout the checkpoint records: a state saved before a field was added to the env state
    (here ``env_state['last']``) is refused by ``restore`` but gives its exact network here; a
    network of another shape is refused, naming the array."""
    from flax import struct

    @struct.dataclass
    class State:
        params: dict
        env_state: dict

    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, np.float32)
    w = np.arange(6, dtype=np.float32).reshape(2, 3)
    saved = State(params={"b": np.full(3, 0.5, np.float32), "w": w}, env_state={"pos": np.ones((4, 2), np.float32)})
    mngr = checkpoint.manager(tmp_path / "ck")
    checkpoint.save(mngr, 7, saved, {"algo": "nnql"})
    mngr.close()
    now = State(params={"b": f32(3), "w": f32(2, 3)}, env_state={"last": f32(4, 2), "pos": f32(4, 2)})
    with pytest.raises(checkpoint.CheckpointError, match="does not match this config's state"):
        checkpoint.restore(tmp_path / "ck", now)
    params, meta = checkpoint.restore_params(tmp_path / "ck", now)
    assert meta["step"] == 7
    np.testing.assert_array_equal(np.asarray(params["w"]), w)
    np.testing.assert_array_equal(np.asarray(params["b"]), saved.params["b"])
    other = State(params={"b": f32(3), "w": f32(3, 3)}, env_state=now.env_state)
    with pytest.raises(checkpoint.CheckpointError, match=r"network: array \.params\['w'\] is float32\[2, 3\]"):
        checkpoint.restore_params(tmp_path / "ck", other)
