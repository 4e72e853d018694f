"""Data-parallel training over a device mesh (issue 8), on 4 fake CPU devices in a subprocess so
the other tests keep one device."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    # XLA_FLAGS replaces the conftest's flags, so keep its compile-time optimization level 0 (same floats).
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu",
               XLA_FLAGS="--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=0")
    p = subprocess.run([sys.executable, str(ROOT / "tests/scripts/sharded_equivalence.py"), str(out)], cwd=ROOT,
                       env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_four_devices_equal_one(sharded):
    """Same key, same parameters: the partitioner changes only the order of float reductions
    (measured 0.0 on CPU; the bound allows reassociation of the gradient means)."""
    assert sharded["obs_sharding_4"] == ["batch"]
    assert sharded["params_max_abs_diff"] <= 1e-5
    assert sharded["obs_max_abs_diff"] <= 1e-5


def test_checkpoints_move_between_device_counts(sharded):
    """Saved on 4 and resumed on 1, saved on 1 and resumed on 4: both finish on the resumed layout
    with the same parameters."""
    assert sharded["devices_4to1"] == 1 and sharded["devices_1to4"] == 4
    assert sharded["cross_restore_max_abs_diff"] <= 1e-5


def test_batch_must_divide_by_the_device_count(sharded):
    assert "does not divide by the 4 devices" in sharded["indivisible_error"]
    assert "multiples of 4" in sharded["indivisible_error"]


def test_train_py_rejects_a_bad_devices_value():
    p = subprocess.run([sys.executable, "train.py", "--devices", "7", "--no-progress"], cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert "--devices=7: allowed values are 'all' or an integer 1..1" in p.stderr
