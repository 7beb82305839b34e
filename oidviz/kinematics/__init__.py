"""Body and wing kinematics (being split into the modules of this package; see conventions)."""

from oidviz.kinematics.conventions import *  # noqa: F403
from oidviz.kinematics.conventions import __all__  # noqa: F401
