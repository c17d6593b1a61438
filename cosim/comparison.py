"""Moved to `cosim.studies.comparison`; this name stays for existing imports."""

from cosim.studies.comparison import *  # noqa: F403
from cosim.studies.comparison import __all__  # noqa: F401
