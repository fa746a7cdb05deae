"""A report that grows by sections: each compares printed numbers with computed ones.

A :class:`Section` holds prose, comparison rows (printed beside computed, with a status and the
reason when they differ), free-form tables and figure paths. A :class:`Report` renders its
sections to Markdown and JSON; later parts of the project add sections, never change old ones.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from jaxdelay.io import write_json_atomic, write_text_atomic

REPRODUCED = "reproduced"
DIFFERS = "differs"
NOT_PRINTED = "not printed"


@dataclasses.dataclass
class Row:
    """One printed-vs-computed comparison.

    ``status`` is ``reproduced`` when |computed/printed - 1| <= rtol, else ``differs`` (with
    ``note`` saying why); ``not printed`` rows give computed values the paper does not state.
    """

    quantity: str
    printed: float | None
    computed: float
    unit: str = ""
    note: str = ""
    rtol: float = 5e-3
    status: str = dataclasses.field(init=False)

    def __post_init__(self):
        self.computed = float(self.computed)
        if self.printed is None:
            self.status = NOT_PRINTED
        else:
            self.printed = float(self.printed)
            self.status = REPRODUCED if _close(self.computed, self.printed, self.rtol) else DIFFERS

    @property
    def ratio(self) -> float | None:
        """computed / printed (None when not printed or printed is 0)."""
        if self.printed in (None, 0.0):
            return None
        return self.computed / self.printed


def _close(a: float, b: float, rtol: float) -> bool:
    if b == 0.0:
        return abs(a) <= rtol
    return math.isfinite(a) and abs(a / b - 1.0) <= rtol


@dataclasses.dataclass
class Table:
    """A free-form table: a caption, column names and rows of cells."""

    caption: str
    columns: list[str]
    rows: list[list]


@dataclasses.dataclass
class Section:
    """One part of the report (e.g. actuators, gains, simulation, stability)."""

    key: str
    title: str
    text: str = ""
    rows: list[Row] = dataclasses.field(default_factory=list)
    tables: list[Table] = dataclasses.field(default_factory=list)
    figures: list[str] = dataclasses.field(default_factory=list)
    findings: list[str] = dataclasses.field(default_factory=list)

    def counts(self) -> dict[str, int]:
        """Number of rows per status."""
        out: dict[str, int] = {}
        for r in self.rows:
            out[r.status] = out.get(r.status, 0) + 1
        return out


@dataclasses.dataclass
class Report:
    """An ordered collection of sections, rendered to ``report.md`` and ``report.json``."""

    title: str
    sections: list[Section] = dataclasses.field(default_factory=list)
    preamble: str = ""
    #: start with the table of reproduced / differing rows per section
    summary: bool = True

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
                    "figures": s.figures,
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
                        f"| {r.quantity} | {printed} | {_num(r.computed)}{unit} | {ratio} | "
                        f"{r.status} | {r.note} |"
                    )
                out.append("")
            for t in s.tables:
                out += [f"*{t.caption}*", "", "| " + " | ".join(t.columns) + " |"]
                out.append("|" + "---|" * len(t.columns))
                out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in t.rows]
                out.append("")
            for fig in s.figures:
                out += [f"![{Path(fig).stem}]({fig})", ""]
        return "\n".join(out)

    def write(self, out_dir) -> tuple[Path, Path]:
        """Write ``report.md`` and ``report.json`` into ``out_dir`` atomically."""
        out_dir = Path(out_dir)
        md = write_text_atomic(out_dir / "report.md", self.to_markdown())
        js = write_json_atomic(out_dir / "report.json", self.to_dict())
        return md, js


def _num(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return str(x)
    return f"{x:.4g}" if 1e-3 <= abs(x) < 1e5 else f"{x:.4e}"


def _cell(c) -> str:
    return _num(c) if isinstance(c, float) else str(c)


def _anchor(title: str) -> str:
    return "".join(ch for ch in title.lower().replace(" ", "-") if ch.isalnum() or ch == "-")
