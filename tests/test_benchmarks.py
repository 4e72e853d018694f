"""Every benchmark script runs end to end at a toy size (results are not written).

The figures themselves belong to the scripts' real runs (benchmarks/results/, never timed here);
this only keeps a refactor from breaking a script nobody runs in CI, as a moved import once did.
The scripts run as modules of the ``benchmarks`` package from the repository root
(``python -m benchmarks.<script>``; here in the pytest process through ``runpy``, as ``-m`` runs
them, which saves an interpreter start and JAX import per script). peers.py needs the separate
``bench`` extra (JaxMARL, rejax): only its ``--help`` is checked.

XLA compile time is nearly all of it, so each SMOKE compiles as few programs as still run the script's
code end to end: one size where a ``--quick`` preset compiles the same code at several (``--n-envs``),
one learner or method, one update step where more would add a map redraw, and, wherever the script
draws maps in a jitted program (learners' init and held-out resets), ``TINY``: a fixed 12 x 10 scene,
which compiles no map generator (the random maps of ``small`` add seconds to every such program).
"""
import runpy
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.stem for p in (ROOT / "benchmarks").glob("*.py") if p.stem not in ("__init__", "common"))

TINY = "scene:scenes/tiny.txt"  # a fixed scene: no map generator to compile

SMOKE = {
    "family_stats": ["--quick", "--profiles", "clutter"],  # the quickest generator to compile (traps: ~2x)
    "generalization": ["--quick", "--methods", "thermal"],  # the cheapest navigator to compile (the belief planner: ~2x)
    "budget_sweep": ["--quick", "--learners", "pso_tune:n_particles=2"],  # one learner (TINY saves nothing here)
    "optimal_check": ["--profiles", TINY, "--maps", "4", "--no-save"],
    "large_scene": ["--quick", "--modes", "opaque", "--no-save"],
    "ablations": ["--env", TINY, "--only", "baseline", "--seeds", "2", "--n-envs", "8", "--num-updates", "1",
                  "--maps", "4", "--no-save"],  # 1 update: one chunk, no map redraw in the vmapped training
    "nnql_learning": ["--env", TINY, "--n-envs", "8", "--num-updates", "20", "--chunk", "10", "--curve-maps", "4",
                      "--final-maps", "4", "--no-save"],
    "thesis_run": ["--env", TINY, "--seeds", "1", "--rounds", "2", "--bin", "1", "--chunk", "200", "--heldout-maps", "4",
                   "--no-save"],
    "demonstrations": ["--env", TINY, "--episodes", "2", "--demonstrators", "vi", "--n-envs", "4",
                       "--nnql-updates", "5", "--no-bc", "--n-maps", "4", "--no-save"],  # record, seeded NNQL, score
    "classical": ["--algos", "qlearning", "--env", TINY, "--scale", "0.0004", "--n-maps", "4", "--batch", "4",
                  "--no-save"],  # 1 update, no map refresh: trainer init + run, one evaluation
    "train_throughput": ["--n-envs", "8", "--steps", "2", "--repeats", "1", "--no-env-only", "--no-save",
                         "--variant", f"default:env={TINY}"],
    "env_throughput": ["--quick", "--profile", TINY, "--raycast", "boxes", "--n-envs", "64"],  # one N: 2 compiles
    "dp_throughput": ["--quick", "--profile", TINY, "--batch-sizes", "8", "--slip-batch", "1"],  # vmapped + B = 1
    "mjx_throughput": ["--quick", "--n-envs", "4"],  # one N: one rollout compile per backend (quick: 4 16)
    "localization": ["--quick", "--rules", "qmdp", "--filters", "--kidnap-at", "5", "--p-kidnap", "0.01"],
    "localization_bound": ["--quick"],  # TINY, 2 robots, 12 steps, 256 particles
    "step_profile": ["--quick"],
    "irl_agreement": ["--quick", "--move-feature", "yes", "--env", TINY],
    "train_matrix": ["--quick", "--obs", "reactive", "--retrain", "--train", TINY, "--test", TINY],
    "compare_ch6": ["--maps", "4", "--batch", "4", "--timing-maps", "2", "--methods", "value_iteration", "thermal_line",
                    "--scenarios", "thermal-lines", "--no-save"],
}

# One process imports every script as ``benchmarks.<name>`` and asks it for --help.
HELP_ALL = """
import contextlib, importlib, io, sys
for name in sys.argv[1:]:
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            importlib.import_module("benchmarks." + name).main(["--help"])
    except SystemExit as e:
        assert e.code == 0, f"{name} --help: exit {e.code}"
    else:
        raise AssertionError(f"{name} --help did not exit")
    assert "python -m benchmarks." + name in out.getvalue(), f"{name} --help:\\n{out.getvalue()}"
"""


def test_every_script_is_a_module_with_help():
    assert set(SCRIPTS) - {"peers"} == set(SMOKE), "every benchmark script but peers needs a SMOKE entry"
    for name in SCRIPTS:
        src = (ROOT / "benchmarks" / f"{name}.py").read_text()
        assert "sys.path" not in src, f"benchmarks/{name}.py edits sys.path"
    proc = subprocess.run([sys.executable, "-c", HELP_ALL, *SCRIPTS], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.parametrize("script", sorted(SMOKE))
def test_benchmark_runs(script, monkeypatch, capsys):
    """``python -m benchmarks.<script> SMOKE...`` in process: ``runpy`` runs the module as ``__main__``
    the way ``-m`` does (its ``if __name__ == "__main__"`` block, ``sys.argv``), without the interpreter
    start and JAX import a subprocess costs per script."""
    monkeypatch.chdir(ROOT)
    monkeypatch.syspath_prepend(str(ROOT))
    monkeypatch.setattr(sys, "argv", [f"benchmarks/{script}.py", *SMOKE[script]])
    code = 0
    with warnings.catch_warnings():  # the module may be imported already (another test, another script)
        warnings.filterwarnings("ignore", message=".*found in sys.modules after import of package", category=RuntimeWarning)
        try:
            runpy.run_module(f"benchmarks.{script}", run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code
    out, err = capsys.readouterr()
    assert code in (0, None), f"{script}: exit {code}\n{out[-3000:]}\n{err[-3000:]}"
    assert "|" in out, f"{script} printed no table:\n{out[-2000:]}"


def test_demonstrations_steps_to_target(monkeypatch):
    """The budget sweep's summary: first budget reaching the target, the one it stays there from, and
    the ratios (a bound when scratch never gets there)."""
    monkeypatch.syspath_prepend(str(ROOT))  # the scripts are modules of the repository's benchmarks package
    from benchmarks.demonstrations import steps_table, steps_to_target

    def row(method, n_ep, steps, succ):
        return {"method": method, "demonstrator": "-" if n_ep == 0 else "vi", "demo_episodes": n_ep,
                "demo_transitions": 10 * n_ep, "env_steps": steps, "heldout_success": succ}

    rows = [row("nnql (scratch)", 0, 2000, 0.96), row("nnql (scratch)", 0, 4000, 0.5), row("nnql (scratch)", 0, 8000, 0.96),
            row("nnql (scratch)", 0, 16000, 0.97), row("bc", 5, 0, 0.99), row("nnql + demos", 5, 8000, 0.97),
            row("nnql + demos", 5, 4000, 0.95), row("nnql + demos", 5, 2000, 0.9), row("nnql + demos", 5, 16000, 0.96)]
    s = {x["method"]: x for x in steps_to_target(rows, 0.95)}
    assert set(s) == {"nnql (scratch)", "nnql + demos"}  # BC has no env steps
    assert (s["nnql (scratch)"]["first"], s["nnql (scratch)"]["stays"]) == (2000, 8000)
    seeded = s["nnql + demos"]
    assert seeded["budgets_env_steps"] == [2000, 4000, 8000, 16000] and (seeded["first"], seeded["stays"]) == (4000, 4000)
    assert (seeded["first_ratio"], seeded["first_bound"]) == (2.0, "=")  # scratch's first hit is earlier
    assert (seeded["stays_ratio"], seeded["stays_bound"]) == (0.5, "=")
    rows[0]["heldout_success"] = rows[2]["heldout_success"] = rows[3]["heldout_success"] = 0.9  # scratch never gets there
    s = {x["method"]: x for x in steps_to_target(rows, 0.95)}
    assert s["nnql (scratch)"]["first"] is None and s["nnql (scratch)"]["stays"] is None
    assert s["nnql + demos"]["stays_bound"] == "<" and s["nnql + demos"]["stays_ratio"] == 4000 / 16000
    text = "\n".join(steps_table(list(s.values()), 0.95, 4, "small"))
    assert "> 16,000" in text and "< 0.250" in text


def test_demonstrations_budget_figure(tmp_path, monkeypatch):
    """The budget sweep's figure: a PNG beside the table for two or more budgets, none for one."""
    from argparse import Namespace

    monkeypatch.syspath_prepend(str(ROOT))
    from benchmarks.demonstrations import budget_figure

    def row(method, n_ep, steps, success):
        return {"method": method, "demonstrator": "vi" if n_ep else "-", "demo_episodes": n_ep, "env_steps": steps,
                "heldout_success": success}

    rows = [row("nnql (scratch)", 0, 1000, 0.2), row("nnql (scratch)", 0, 4000, 0.9), row("bc", 200, 0, 0.3),
            row("nnql + demos", 200, 1000, 0.5), row("nnql + demos", 200, 4000, 0.8)]
    args = Namespace(env="rooms", obs="guided", n_maps=4, no_safe_rule=True)
    paths = budget_figure(rows, args, str(tmp_path / "sweep_cpu.md"))
    assert paths == [str(tmp_path / "sweep_cpu.png")] and (tmp_path / "sweep_cpu.png").stat().st_size > 1000
    assert budget_figure(rows[:1], args, str(tmp_path / "one_cpu.md")) == []


def test_localization_bound_takes_the_error_at_the_episode_end(monkeypatch):
    """``at_steps``: after t steps of the first episode, or at its last step if it ended before (by hand)."""
    import numpy as np

    monkeypatch.syspath_prepend(str(ROOT))
    from benchmarks.localization_bound import at_steps

    live = np.array([[1, 1], [1, 1], [1, 0], [0, 0]], bool)  # robot 0 drives 3 steps, robot 1 two
    err = np.array([[9.0, 8.0], [7.0, 6.0], [5.0, -1.0], [-1.0, -1.0]])
    out = {"live": live, "pf_err": err, "hist_err": err + 100, "hist_mass1": err / 10}
    rows = at_steps(out, [1, 2, 4, 5])
    assert sorted(rows) == [1, 2, 4]  # t = 5 is past the 4 steps run
    np.testing.assert_array_equal(rows[1]["pf_err"], [9.0, 8.0])
    np.testing.assert_array_equal(rows[2]["pf_err"], [7.0, 6.0])
    np.testing.assert_array_equal(rows[4]["pf_err"], [5.0, 6.0])  # each robot's last live step
    np.testing.assert_array_equal(rows[4]["hist_err"], [105.0, 106.0])
