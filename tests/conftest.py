import matplotlib

matplotlib.use("agg")

from hypothesis import settings  # noqa: E402

settings.register_profile("jaxnav", derandomize=True, deadline=None, database=None, max_examples=50)
settings.load_profile("jaxnav")
