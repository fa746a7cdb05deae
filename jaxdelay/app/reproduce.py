"""`jaxdelay reproduce`: the paper's report sections (:mod:`jaxdelay.paper.reproduce`), built in
order and written after each one, so an interrupted run keeps every finished section."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from jaxdelay.app.report import Report
from jaxdelay.paper.reproduce import PREAMBLE, SECTIONS  # noqa: F401 (SECTIONS re-exported)
from jaxdelay.paper.robot import paper_plant


def build_report(sections=None, plant=None, out_dir="results", write: bool = False) -> Report:
    """The reproduction report with the named ``sections`` (default: all, in order).

    With ``write``, the report, its figures and arrays are written into ``out_dir`` after every
    section, so an interrupted run keeps what it did.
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
        report.add(SECTIONS[name](plant))
        if write:
            report.write(out_dir)
        print(f"[{name}] done in {time.perf_counter() - t:.1f} s", file=sys.stderr, flush=True)
    return report


def reproduce(out_dir="results", sections=None) -> tuple[Path, Path]:
    """Build the report and write ``out_dir/report.md`` and ``out_dir/report.json``."""
    return build_report(sections, out_dir=out_dir, write=True).write(out_dir)
