"""``train.py --log``: training curves in TensorBoard / wandb, the same scalars as metrics.jsonl (issue 21)."""
import struct
from pathlib import Path

import pytest

from jaxnav.run import files, loggers, trainer

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(env="small", n_envs=8, num_updates=20, batch_size=32, replay_capacity=1024, learning_starts=16,
            reward="sparse", progress_weight=0.1)


def event_scalars(logdir: Path) -> dict:
    """tag -> [(step, value)] of every scalar in the tensorboardX event files under ``logdir`` (TFRecord
    framing: length u64, its crc u32, the Event proto, its crc u32)."""
    from tensorboardX.proto import event_pb2

    out = {}
    for path in sorted(logdir.rglob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            (n,) = struct.unpack("<Q", data[i:i + 8])
            ev = event_pb2.Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def test_missing_package_is_refused_with_the_extra(monkeypatch):
    real = loggers.importlib.util.find_spec
    monkeypatch.setattr(loggers.importlib.util, "find_spec",
                        lambda name, *a: None if name in ("tensorboardX", "wandb") else real(name, *a))
    with pytest.raises(loggers.LoggerUnavailable, match=r'--log tensorboard needs the package tensorboardX.*"\.\[log\]"'):
        loggers.check("tensorboard")
    with pytest.raises(loggers.LoggerUnavailable, match=r'--log wandb needs the package wandb.*"\.\[wandb\]"'):
        loggers.check("wandb")
    with pytest.raises(loggers.LoggerUnavailable, match="allowed values are 'none', 'tensorboard', 'wandb'"):
        loggers.check("mlflow")
    loggers.check("none")


def test_train_py_names_the_flag_when_the_package_is_missing(monkeypatch, tmp_path, capsys):
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("train_script", ROOT / "train.py")
    train = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "train_script", train)
    spec.loader.exec_module(train)
    real = loggers.importlib.util.find_spec
    monkeypatch.setattr(loggers.importlib.util, "find_spec",
                        lambda name, *a: None if name == "tensorboardX" else real(name, *a))
    assert train.main(["--log", "tensorboard", "--runs-dir", str(tmp_path)]) == 2
    assert 'error: --log tensorboard needs the package tensorboardX' in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before anything was written


def test_scalars_are_the_numbers_of_a_row():
    row = {"update": 20, "env_steps": 160, "success_rate": None, "loss": 0.5, "loss_note": "x", "explore": 1}
    assert loggers.scalars(row) == {"env_steps": 160.0, "loss": 0.5, "explore": 1.0}


def test_tensorboard_gets_the_metrics_jsonl_scalars(tmp_path):
    pytest.importorskip("tensorboardX", reason="train.py --log tensorboard needs the optional extra: "
                                               "pip install -e '.[log]'")
    trainer.train(tmp_path / "run", "nnql", TINY, seed=0, chunk=10, progress=False, plots=False, log="tensorboard")
    rows = files.read_metrics(tmp_path / "run" / "metrics.jsonl")
    got = event_scalars(tmp_path / "run" / "tensorboard")
    want = set().union(*(loggers.scalars(r) for r in rows))
    assert {"success_rate", "loss", "explore", "env_steps", "steps_per_s"} <= want
    assert set(got) == want
    assert [s for s, _ in got["loss"]] == [r["update"] for r in rows] == [10, 20]
    for s, v in got["loss"]:
        assert v == pytest.approx(next(r["loss"] for r in rows if r["update"] == s), rel=1e-6)
