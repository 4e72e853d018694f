"""Every benchmark script runs end to end at a toy size (results are not written).

The figures themselves belong to the scripts' real runs (benchmarks/results/, never timed here);
this only keeps a refactor from breaking a script nobody runs in CI, as a moved import once did.
peers.py needs the separate ``bench`` extra (JaxMARL, rejax) and is left out.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SMOKE = {
    "ablations": ["--env", "small", "--only", "baseline", "--seeds", "2", "--n-envs", "8", "--num-updates", "10",
                  "--maps", "4", "--no-save"],
    "nnql_learning": ["--env", "small", "--n-envs", "8", "--num-updates", "20", "--chunk", "10", "--curve-maps", "4",
                      "--final-maps", "4", "--no-save"],
    "classical": ["--algos", "qlearning", "--env", "small", "--scale", "0.004", "--n-maps", "4", "--batch", "4",
                  "--chunk", "5", "--no-save"],
    "train_throughput": ["--n-envs", "8", "--steps", "2", "--repeats", "1", "--no-env-only", "--no-save"],
    "env_throughput": ["--quick", "--profile", "small", "--raycast", "boxes"],
    "dp_throughput": ["--quick", "--profile", "small", "--planner-maps", "4", "--slip-batch", "1"],
    "mjx_throughput": ["--quick"],
    "compare_ch6": ["--maps", "4", "--batch", "4", "--timing-maps", "2", "--methods", "value_iteration", "thermal",
                    "--scenarios", "static", "--no-save"],
}


@pytest.mark.parametrize("script", sorted(SMOKE))
def test_benchmark_runs(script, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, f"benchmarks/{script}.py", *SMOKE[script]], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{script}: exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert "|" in proc.stdout, f"{script} printed no table:\n{proc.stdout[-2000:]}"
