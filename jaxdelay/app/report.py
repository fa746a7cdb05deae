"""A report that grows by sections (:mod:`jaxdelay.document`), rendered to Markdown and JSON.

A :class:`Report` collects sections; writing it draws their figure specs into ``figures/``,
saves their arrays (``.npz``) and rewrites ``report.md`` and ``report.json`` atomically, so an
interrupted run keeps every finished section.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from jaxdelay.app.plotting import render
from jaxdelay.document import DIFFERS, NOT_PRINTED, REPRODUCED, Figure, Section
from jaxdelay.io import write_json_atomic, write_npz_atomic, write_text_atomic


def figure_path(figure: Figure | str) -> str:
    """Where a section's figure lies, relative to the output directory."""
    return figure if isinstance(figure, str) else f"figures/{figure.filename}"


@dataclasses.dataclass
class Report:
    """An ordered collection of sections, rendered to ``report.md`` and ``report.json``."""

    title: str
    sections: list[Section] = dataclasses.field(default_factory=list)
    preamble: str = ""
    #: start with the table of reproduced / differing rows per section
    summary: bool = True
    #: files (figures, arrays) already written by :meth:`write`, relative to its directory
    _written: set = dataclasses.field(default_factory=set, repr=False)

    def add(self, section: Section) -> None:
        if any(s.key == section.key for s in self.sections):
            raise ValueError(f"the report already has a section {section.key!r}")
        self.sections.append(section)

    def to_dict(self) -> dict:
        return {
            "title": self.title,
            "sections": [
                {
                    "key": s.key,
                    "title": s.title,
                    "text": s.text,
                    "counts": s.counts(),
                    "findings": s.findings,
                    "rows": [dict(dataclasses.asdict(r), ratio=r.ratio) for r in s.rows],
                    "tables": [dataclasses.asdict(t) for t in s.tables],
                    "figures": [figure_path(f) for f in s.figures],
                    "arrays": sorted(s.arrays),
                }
                for s in self.sections
            ],
        }

    def to_markdown(self) -> str:
        out = [f"# {self.title}", ""]
        if self.preamble:
            out += [self.preamble, ""]
        if self.summary:
            out += ["| section | reproduced | differs | not printed |", "|---|---|---|---|"]
            for s in self.sections:
                c = s.counts()
                out.append(
                    f"| [{s.title}](#{_anchor(s.title)}) | {c.get(REPRODUCED, 0)} | "
                    f"{c.get(DIFFERS, 0)} | {c.get(NOT_PRINTED, 0)} |"
                )
            out.append("")
        for s in self.sections:
            out += [f"## {s.title}", ""]
            if s.text:
                out += [s.text.strip(), ""]
            if s.findings:
                out += ["**Findings**", ""] + [f"- {f}" for f in s.findings] + [""]
            if s.rows:
                out += [
                    "| quantity | printed | computed | computed/printed | status | why |",
                    "|---|---|---|---|---|---|",
                ]
                for r in s.rows:
                    ratio = "" if r.ratio is None else f"{r.ratio:.4g}"
                    printed = "" if r.printed is None else _num(r.printed)
                    unit = f" {r.unit}" if r.unit else ""
                    out.append(
                        f"| {_esc(r.quantity)} | {printed} | {_num(r.computed)}{unit} | {ratio} | "
                        f"{r.status} | {_esc(r.note)} |"
                    )
                out.append("")
            for t in s.tables:
                out += [f"*{t.caption}*", "", "| " + " | ".join(map(_esc, t.columns)) + " |"]
                out.append("|" + "---|" * len(t.columns))
                out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in t.rows]
                out.append("")
            for fig in s.figures:
                out += [f"![{Path(figure_path(fig)).stem}]({figure_path(fig)})", ""]
        return "\n".join(out)

    def write(self, out_dir) -> tuple[Path, Path]:
        """Draw the sections' figures, save their arrays, and write ``report.md`` and
        ``report.json`` into ``out_dir`` atomically (each file once per report)."""
        out_dir = Path(out_dir)
        for s in self.sections:
            for fig in s.figures:
                if isinstance(fig, Figure) and figure_path(fig) not in self._written:
                    render(fig, out_dir / figure_path(fig))
                    self._written.add(figure_path(fig))
            for name, arrays in s.arrays.items():
                if name not in self._written:
                    write_npz_atomic(out_dir / name, {k: np.asarray(v) for k, v in arrays.items()})
                    self._written.add(name)
        md = write_text_atomic(out_dir / "report.md", self.to_markdown())
        js = write_json_atomic(out_dir / "report.json", self.to_dict())
        return md, js


_TYPE_WORDS = {"P": "prismatic", "R": "revolute"}


def robot_preamble(robot, tau: float | None = None, controller: str | None = None) -> str:
    """A report's first paragraph: the robot at hand (its name, joints base to tip with their
    types, rest point q0, reference amplitudes, gravity, the gain unit N_v C_E), the delay and,
    given, the controller in words (``controller``: its kind, gravity term, saturation and
    gains, e.g. ``jaxdelay.app.commands.common.Problem.controller_text``).

    ``robot``: an :class:`jaxdelay.app.robot.Robot` (or anything with its ``name``,
    ``joint_names``, ``q0``, ``amplitude`` and ``plant``). Only the paper preset (``name ==
    "paper"``) is described as the paper's robot."""
    chain, names = robot.plant.chain, tuple(robot.joint_names)
    types = tuple(chain.joint_types)
    joints = ", ".join(f"{nm} ({_TYPE_WORDS.get(t, t)})" for nm, t in zip(names, types))
    what = (
        "the paper's robot (Tables 1-2)"
        if robot.name == "paper"
        else f"{robot.name} (URDF chain with the motors of [robot.motors])"
    )
    unit = "m or rad" if "P" in types and "R" in types else ("m" if "P" in types else "rad")
    parts = [
        f"**Robot**: {what}, {len(names)} joints from base to tip: {joints}.",
        f"Rest point q0 = {_vec(robot.q0)} {unit}; reference amplitude "
        f"{_vec(robot.amplitude)} {unit}; gravity {_vec(chain.gravity)} m/s^2 in the base frame.",
        f"Gain unit N_v C_E = {_vec(robot.plant.motors.back_emf_gain())} "
        + {"m": "V s/m", "rad": "V s/rad"}.get(unit, "V s/rad (V s/m for a prismatic joint)")
        + ".",
    ]
    if tau is not None:
        parts.append(f"Design delay tau = {tau:g} s.")
    if controller:
        parts.append(f"**Controller**: {controller}.")
    return " ".join(parts)


def delay_text(tc: float, digits: int = 4) -> str:
    """A critical delay [s] in words: ``"0.1026 s"``, or what 0, inf and nan mean."""
    tc = float(tc)
    if tc == math.inf:
        return "none (stable at every delay)"
    if math.isnan(tc):
        return "not found"
    if tc == 0:
        return "0 s (unstable without delay)"
    return f"{tc:.{digits}g} s"


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.4g}" for x in np.asarray(v, float).ravel()) + "]"


def _num(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return str(x)
    return f"{x:.4g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.4e}"


def _cell(c) -> str:
    return _num(c) if isinstance(c, float) else _esc(str(c))


def _esc(text: str) -> str:
    """A table cell's text with its pipes escaped (|F(y*)|, |s - s(N)| would split the cell)."""
    return str(text).replace("|", "\\|")


def _anchor(title: str) -> str:
    return "".join(ch for ch in title.lower().replace(" ", "-") if ch.isalnum() or ch == "-")
