"""Test configuration shared by the suite."""

import os

from hypothesis import settings

from oidviz.blas import limit_process

# The configuration the oidviz command and the app run with (oidviz.blas): one BLAS thread.
limit_process()

# CI (CI=true) replays a fixed, seed-derived set of examples so that a submission's result
# does not depend on the draw; local runs keep drawing new examples each time.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
