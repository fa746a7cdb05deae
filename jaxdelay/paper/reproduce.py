"""`jaxdelay reproduce`: rebuild the paper's model from its tables and report, number by number.

Sections are built by the functions in :data:`SECTIONS`, in order; later parts of the project
(simulation, stability) append theirs here.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from jaxdelay.model.presets import PAPER_Q0, paper_plant
from jaxdelay.paper.actuator_section import actuator_section
from jaxdelay.paper.gains_section import gains_section
from jaxdelay.paper.model_section import model_section
from jaxdelay.paper.model_stability_section import model_stability_section
from jaxdelay.paper.simulation_section import simulation_section
from jaxdelay.paper.stability_section import printed_matrices_section
from jaxdelay.report import Report

#: name -> builder(plant, out_dir) of one report section, in report order.
SECTIONS = {
    "model": lambda plant, out: model_section(plant, PAPER_Q0),
    "actuators": lambda plant, out: actuator_section(plant.motors),
    "gains": lambda plant, out: gains_section(plant, PAPER_Q0),
    "printed_stability": lambda plant, out: printed_matrices_section(),
    "simulation": lambda plant, out: simulation_section(plant, PAPER_Q0, out),
    "model_stability": lambda plant, out: model_stability_section(plant, out, PAPER_Q0),
}

PREAMBLE = (
    "Reproduction of Buzurovic et al., *Stability of the Robotic System with Time Delay in Open "
    "Kinematic Chain Configuration*, from its printed tables. Every number below is computed by "
    "jaxdelay from Tables 1-2 and the paper's equations; printed values are transcribed from the "
    "paper. A row *differs* when |computed/printed - 1| > 0.5 % (printed values carry 3-4 "
    "digits); the *why* column says what would explain it. No computed value is adjusted to "
    "match a printed one."
)


def build_report(sections=None, plant=None, out_dir="results", write: bool = False) -> Report:
    """The reproduction report with the named ``sections`` (default: all, in order).

    Sections that write figures or arrays put them under ``out_dir``. With ``write``, the
    report files are rewritten after every section, so an interrupted run keeps what it did.
    """
    plant = paper_plant() if plant is None else plant
    names = list(SECTIONS) if sections is None else list(sections)
    unknown = [s for s in names if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown report section(s) {unknown}; allowed: {list(SECTIONS)}")
    report = Report("jaxdelay reproduction report", preamble=PREAMBLE)
    for name in names:
        t = time.perf_counter()
        print(f"[{name}] ...", file=sys.stderr, flush=True)
        report.add(SECTIONS[name](plant, out_dir))
        if write:
            report.write(out_dir)
        print(f"[{name}] done in {time.perf_counter() - t:.1f} s", file=sys.stderr, flush=True)
    return report


def reproduce(out_dir="results", sections=None) -> tuple[Path, Path]:
    """Build the report and write ``out_dir/report.md`` and ``out_dir/report.json``."""
    return build_report(sections, out_dir=out_dir, write=True).write(out_dir)
