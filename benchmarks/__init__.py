"""The benchmark scripts, run from the repository root as ``python -m benchmarks.<script>``.

``benchmarks.common`` is what they share (machine description, result files, the timed random-action
rollout); their results are written to ``benchmarks/results/``.
"""
