import os

# The suite is dominated by XLA compile time on the 2-core CI box, not by run time (tiny maps,
# short rollouts). LLVM optimization level 0 compiles ~2.5x faster (small-profile reset: 6.4 s ->
# 2.7 s CPU) and does not change float semantics. Set before JAX creates its CPU backend; a
# user-given XLA_FLAGS optimization level wins, and JAXNAV_TEST_XLA_O3=1 keeps the default.
if not os.environ.get("JAXNAV_TEST_XLA_O3") and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import matplotlib

matplotlib.use("agg")

from hypothesis import settings  # noqa: E402

settings.register_profile("jaxnav", derandomize=True, deadline=None, database=None, max_examples=50)
settings.load_profile("jaxnav")
