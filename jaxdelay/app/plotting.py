"""Figures. Plotting only: every number comes from the caller.

Figures are built as :class:`matplotlib.figure.Figure` objects, not through pyplot, so drawing
needs no GUI backend and this module switches none (a notebook's backend stays as it is).
:func:`render` draws a figure spec of :mod:`jaxdelay.document`.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as _MplFigure

from jaxdelay import document

_JOINT_UNITS = {"P": ("mm", 1e3), "R": ("rad", 1.0)}


def joint_panels(ts, series: dict, joint_types, title: str, path, reference=None) -> Path:
    """One panel per joint; ``series`` maps a label to ``(N, n)`` joint positions [m / rad].

    Prismatic joints are drawn in mm, revolute in rad (as the paper's Fig. 5).
    """
    n = len(joint_types)
    fig = _MplFigure(figsize=(7, 1.7 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=True)
    axes = np.atleast_1d(axes)
    for i, (ax, jt) in enumerate(zip(axes, joint_types)):
        unit, scale = _JOINT_UNITS[jt]
        if reference is not None:
            ax.plot(ts, np.asarray(reference)[:, i] * scale, "k--", lw=1.2, label="reference")
        for label, values in series.items():
            ax.plot(ts, np.asarray(values)[:, i] * scale, lw=1.2, label=label)
        ax.set_ylabel(f"q{i + 1} [{unit}]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(title, fontsize=10, y=0.995)
    fig.legend(handles, labels, loc="upper center", ncol=3, fontsize=8, bbox_to_anchor=(0.5, 0.975))
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return _save(fig, path)


def norm_plot(ts, series: dict, title: str, path, log: bool = True) -> Path:
    """Squared state norms ||x(t)||^2 of several runs, ``series`` label -> ``(N,)``."""
    return curves(ts, series, "t [s]", "||x(t) - x_ref(t)||^2", title, path, logy=log)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    return path


def tau_chart_plot(
    taus, series: dict, title: str, path, critical: dict | None = None, logx: bool = True
) -> Path:
    """Spectral abscissa against the delay; ``series`` maps a label to ``(T,)`` [1/s].

    ``critical`` maps a label to a critical delay [s] drawn as a vertical line. The y axis is
    symmetric-log so that abscissae of 1e-6 and 1e0 are both visible.
    """
    fig = _MplFigure(figsize=(7, 3.4))
    ax = fig.subplots()
    taus = np.asarray(taus)
    for label, values in series.items():
        ax.plot(taus, np.asarray(values), lw=1.3, label=label)
    for label, tc in (critical or {}).items():
        if np.isfinite(tc) and tc > 0:
            ax.axvline(tc, ls=":", lw=1.0, color="0.3")
            ax.annotate(label, (tc, 0), fontsize=7, rotation=90, va="bottom", ha="right")
    ax.axhline(0.0, color="k", lw=0.8)
    if logx:
        ax.set_xscale("log")
    vals = np.concatenate([np.abs(np.asarray(v)).ravel() for v in series.values()])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    ax.set_yscale("symlog", linthresh=float(max(np.min(vals), 1e-12)) if vals.size else 1e-6)
    ax.set_xlabel("tau [s]")
    ax.set_ylabel("spectral abscissa [1/s]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def theorem1_chart_plot(taus, abscissa, horizon, title: str, path) -> Path:
    """Theorem 1's horizon [s] (left axis, log) beside the exact spectral abscissa (right axis)
    over the delay; infinite horizons are drawn at the top of the axis."""
    taus, abscissa, horizon = (np.asarray(v, dtype=float) for v in (taus, abscissa, horizon))
    fig = _MplFigure(figsize=(7, 3.4))
    ax = fig.subplots()
    finite = horizon[np.isfinite(horizon) & (horizon > 0)]
    top = 10 * finite.max() if finite.size else 1.0
    shown = np.where(np.isinf(horizon), top, np.where(horizon > 0, horizon, np.nan))
    ax.plot(taus, shown, "C0", lw=1.3, label="Theorem 1 horizon (inf drawn at top)")
    ax.set_yscale("log")
    ax.set_xlabel("tau [s]")
    ax.set_ylabel("horizon [s]", color="C0")
    ax2 = ax.twinx()
    ax2.plot(taus, abscissa, "C3", lw=1.3, label="spectral abscissa")
    ax2.axhline(0.0, color="C3", lw=0.6, ls=":")
    ax2.set_ylabel("spectral abscissa [1/s]", color="C3")
    lines = ax.get_lines()[:1] + ax2.get_lines()[:1]
    ax.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def gain_chart_plot(Kp, Kv, abscissa, title: str, path, xlabel="Kp", ylabel="Kv") -> Path:
    """Spectral abscissa ``(V, P)`` over a gain grid, with the stability boundary (level 0)."""
    Kp, Kv, abscissa = np.asarray(Kp), np.asarray(Kv), np.asarray(abscissa, dtype=float)
    fig = _MplFigure(figsize=(6, 4.2))
    ax = fig.subplots()
    mag = np.sign(abscissa) * np.log10(
        1.0
        + np.abs(abscissa)
        / max(np.nanmin(np.abs(abscissa[np.abs(abscissa) > 0]), initial=1.0), 1e-300)
    )
    mesh = ax.pcolormesh(Kp, Kv, mag, shading="auto", cmap="coolwarm")
    fig.colorbar(mesh, ax=ax, label="sign(a) log10(1 + |a| / min|a|)")
    if np.nanmin(abscissa) < 0 < np.nanmax(abscissa):
        ax.contour(Kp, Kv, abscissa, levels=[0.0], colors="k", linewidths=1.2)
    if Kp.min() > 0 and Kp.max() / Kp.min() > 50:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def curves(
    x, series: dict, xlabel: str, ylabel: str, title: str, path, logx=False, logy=False, vlines=None
) -> Path:
    """Several curves ``label -> (len(x),)`` against ``x``; ``vlines``: ``label -> x`` markers
    (drawn only inside the range of ``x``)."""
    fig = _MplFigure(figsize=(7, 3.4))
    ax = fig.subplots()
    lo, hi = float(np.min(x)), float(np.max(x))
    for label, values in series.items():
        ax.plot(np.asarray(x), np.asarray(values, dtype=float), lw=1.4, label=label)
    for label, xv in (vlines or {}).items():
        if lo <= xv <= hi:
            ax.axvline(xv, ls=":", color="k", lw=1)
            ax.annotate(label, (xv, 0.95), xycoords=("data", "axes fraction"), fontsize=7)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def grouped_bars(groups, series: dict, ylabel: str, title: str, path, logy=True) -> Path:
    """Bars per group (e.g. per joint or per reference), one colour per ``series`` label."""
    groups = list(groups)
    fig = _MplFigure(figsize=(max(6, 0.9 * len(groups) * len(series)), 3.4))
    ax = fig.subplots()
    width = 0.8 / max(len(series), 1)
    for k, (label, values) in enumerate(series.items()):
        pos = np.arange(len(groups)) + (k - (len(series) - 1) / 2) * width
        ax.bar(pos, np.asarray(values, dtype=float), width, label=label)
    ax.set_xticks(np.arange(len(groups)), groups, fontsize=8)
    if logy:
        ax.set_yscale("log")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


@functools.singledispatch
def render(figure: document.Figure, path) -> Path:
    """Draw a figure spec of :mod:`jaxdelay.document` into ``path`` (PNG)."""
    raise TypeError(f"no renderer for figure spec {type(figure).__name__}")


@render.register
def _(figure: document.JointPanels, path) -> Path:
    return joint_panels(
        figure.ts, figure.series, figure.joint_types, figure.title, path, figure.reference
    )


@render.register
def _(figure: document.Curves, path) -> Path:
    return curves(
        figure.x,
        figure.series,
        figure.xlabel,
        figure.ylabel,
        figure.title,
        path,
        logx=figure.logx,
        logy=figure.logy,
        vlines=figure.vlines,
    )


@render.register
def _(figure: document.TauChart, path) -> Path:
    return tau_chart_plot(
        figure.taus, figure.series, figure.title, path, figure.critical, figure.logx
    )


@render.register
def _(figure: document.Theorem1Chart, path) -> Path:
    return theorem1_chart_plot(figure.taus, figure.abscissa, figure.horizon, figure.title, path)
