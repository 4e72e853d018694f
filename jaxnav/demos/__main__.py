"""``python -m jaxnav.demos``: record demonstrations into an .npz file (``jaxnav.run.demos.main``)."""
import sys

from jaxnav.run.demos import main

sys.exit(main())
