"""Deprecated module path: the objectives live in :mod:`jaxdelay.design.objectives`."""

from jaxdelay.design.objectives import *  # noqa: F403
from jaxdelay.design.objectives import __all__  # noqa: F401
