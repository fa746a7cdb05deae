"""Deprecated module path: the sweeps live in :mod:`jaxdelay.design.sweep`."""

from jaxdelay.design.sweep import *  # noqa: F403
from jaxdelay.design.sweep import __all__, _delay_metrics  # noqa: F401
