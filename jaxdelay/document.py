"""The report's document model: plain data that the paper's sections return and the app renders.

A :class:`Section` holds prose, comparison rows (printed beside computed, with a status and the
reason when they differ), free-form tables, figure specs and arrays to save. Figure specs are
typed descriptions of a plot (:class:`JointPanels`, :class:`Curves`, :class:`TauChart`,
:class:`Theorem1Chart`): every number is in the spec, and :mod:`jaxdelay.app.plotting` draws it,
so nothing below the app imports matplotlib or writes files.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = [
    "DIFFERS",
    "NOT_PRINTED",
    "REPRODUCED",
    "Curves",
    "Figure",
    "JointPanels",
    "Row",
    "Section",
    "Table",
    "TauChart",
    "Theorem1Chart",
]


@dataclasses.dataclass(frozen=True)
class Figure:
    """A figure to draw; ``filename`` (``.png``) is relative to the report's ``figures/``."""

    filename: str
    title: str


@dataclasses.dataclass(frozen=True)
class JointPanels(Figure):
    """One panel per joint: ``series`` label -> ``(N, n)`` joint positions [m / rad] at ``ts``
    ``(N,)``; prismatic joints in mm, revolute in rad (as the paper's Fig. 5). Panels are
    labelled with ``joint_names`` (default ``q1 .. qn``)."""

    ts: np.ndarray = None
    series: dict = None
    joint_types: tuple = ()
    reference: np.ndarray | None = None
    joint_names: tuple = ()


@dataclasses.dataclass(frozen=True)
class Curves(Figure):
    """Several curves ``label -> (len(x),)`` against ``x``; ``vlines``: ``label -> x`` markers."""

    x: np.ndarray = None
    series: dict = None
    xlabel: str = ""
    ylabel: str = ""
    logx: bool = False
    logy: bool = False
    vlines: dict | None = None


@dataclasses.dataclass(frozen=True)
class TauChart(Figure):
    """Spectral abscissa [1/s] against the delay, ``series`` label -> ``(T,)``; ``critical``:
    label -> critical delay [s] drawn as a vertical line."""

    taus: np.ndarray = None
    series: dict = None
    critical: dict | None = None
    logx: bool = True


@dataclasses.dataclass(frozen=True)
class Theorem1Chart(Figure):
    """Theorem 1's horizon [s] beside the exact spectral abscissa [1/s] over the delay."""

    taus: np.ndarray = None
    abscissa: np.ndarray = None
    horizon: np.ndarray = None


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
    #: figure specs (rendered by the app into ``figures/``) or paths of figures already written,
    #: relative to the output directory
    figures: list[Figure | str] = dataclasses.field(default_factory=list)
    findings: list[str] = dataclasses.field(default_factory=list)
    #: arrays to save: file name (``.npz``) -> ``{name: array}``
    arrays: dict[str, dict] = dataclasses.field(default_factory=dict)

    def counts(self) -> dict[str, int]:
        """Number of rows per status."""
        out: dict[str, int] = {}
        for r in self.rows:
            out[r.status] = out.get(r.status, 0) + 1
        return out
