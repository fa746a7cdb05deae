"""The commands of the ``jaxdelay`` command line that read a configuration.

Each module has ``compute`` (the work, resumable stage by stage in a run directory),
``summarise`` (metrics.json from what was computed) and ``render`` (the report, figures and
arrays), and ``run(config, out)``, which chains them in a claimed run directory."""

from jaxdelay.app.commands import compare, optimize, stability, sweep

#: ``jaxdelay <name>`` -> the module implementing it
COMMANDS = {"optimize": optimize, "sweep": sweep, "compare": compare, "stability": stability}

__all__ = ["COMMANDS", "compare", "optimize", "stability", "sweep"]
