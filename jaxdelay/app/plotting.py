"""Figures. Plotting only: every number comes from the caller.

Figures are built as :class:`matplotlib.figure.Figure` objects, not through pyplot, so drawing
needs no GUI backend and this module switches none (a notebook's backend stays as it is).
:func:`render` draws a figure spec of :mod:`jaxdelay.document`.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure as _MplFigure
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

from jaxdelay import document

_JOINT_UNITS = {"P": ("mm", 1e3), "R": ("rad", 1.0)}


def joint_panels(
    ts, series: dict, joint_types, title: str, path, reference=None, joint_names=None
) -> Path:
    """One panel per joint; ``series`` maps a label to ``(N, n)`` joint positions [m / rad].

    Prismatic joints are drawn in mm, revolute in rad (as the paper's Fig. 5). Each panel is
    labelled with its joint's name from ``joint_names`` (default ``q1 .. qn``).
    """
    return _save(joint_panels_figure(ts, series, joint_types, title, reference, joint_names), path)


def joint_panels_figure(
    ts, series: dict, joint_types, title: str, reference=None, joint_names=None
) -> _MplFigure:
    """The figure of :func:`joint_panels`, not saved."""
    n = len(joint_types)
    names = _joint_names(joint_names, n)
    label_size = 8 if max(len(nm) for nm in names) > 10 else None  # URDF names are long
    fig = _MplFigure(figsize=(7, 1.7 * n + 0.6))
    axes = fig.subplots(n, 1, sharex=True)
    axes = np.atleast_1d(axes)
    for i, (ax, jt) in enumerate(zip(axes, joint_types)):
        unit, scale = _JOINT_UNITS[jt]
        if reference is not None:
            ax.plot(ts, np.asarray(reference)[:, i] * scale, "k--", lw=1.2, label="reference")
        for label, values in series.items():
            ax.plot(ts, np.asarray(values)[:, i] * scale, lw=1.2, label=label)
        ax.set_ylabel(f"{names[i]} [{unit}]", fontsize=label_size)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.suptitle(title, fontsize=10, y=0.995)
    fig.legend(handles, labels, loc="upper center", ncol=3, fontsize=8, bbox_to_anchor=(0.5, 0.975))
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    return fig


def _joint_names(joint_names, n: int) -> tuple[str, ...]:
    """The panels' joint names: ``joint_names`` (n of them) or ``q1 .. qn``."""
    if joint_names is None or len(joint_names) == 0:
        return tuple(f"q{i + 1}" for i in range(n))
    if len(joint_names) != n:
        raise ValueError(f"{len(joint_names)} joint names for {n} joints: {list(joint_names)}")
    return tuple(str(nm) for nm in joint_names)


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


@dataclasses.dataclass(frozen=True)
class SymlogScale:
    """A symmetric-log scale whose labelled decades are evenly spaced (see :func:`symlog_scale`).

    ``linthresh``, ``linscale``: matplotlib's symlog parameters; ``major``: the labelled tick
    values (0 and +-10^k every ``stride`` decades); ``minor``: every other decade."""

    linthresh: float
    linscale: float
    stride: int
    major: tuple[float, ...]
    minor: tuple[float, ...]


def symlog_scale(values, max_labels: int = 5, max_decades: int = 12) -> SymlogScale | None:
    """The symmetric-log scale of signed ``values`` (None where no value is finite and nonzero).

    The linear part ends at the decade of the smallest nonzero |value| (at most ``max_decades``
    below the largest). Labels sit every ``stride`` decades, at most ``max_labels`` per sign,
    and the linear part is stretched to ``stride`` decades as well, so that 0 and +-linthresh
    are as far apart as any two neighbouring labels and no two labels crowd each other.
    """
    vals = np.abs(np.asarray(values, dtype=float)).ravel()
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if not vals.size:
        return None
    hi = int(np.ceil(np.log10(vals.max())))
    lo = max(int(np.floor(np.log10(vals.min()))), hi - max_decades)
    hi = max(hi, lo + 1)
    stride = max(1, int(np.ceil((hi - lo) / max_labels)))
    labelled = [10.0**k for k in range(lo, hi + stride, stride)]
    others = [10.0**k for k in range(lo, hi + stride + 1) if 10.0**k not in labelled]
    # matplotlib's linear half spans linscale / (1 - 1/10) decades: make it ``stride`` decades
    return SymlogScale(
        10.0**lo,
        0.9 * stride,
        stride,
        tuple([-v for v in reversed(labelled)] + [0.0] + labelled),
        tuple([-v for v in reversed(others)] + others),
    )


def _power_label(v: float, _pos=None) -> str:
    if v == 0:
        return "0"
    k = int(round(np.log10(abs(v))))
    return f"${'-' if v < 0 else ''}10^{{{k}}}$"


def _apply_symlog(axis, scale: SymlogScale) -> None:
    """Set ``axis`` (an x or y :class:`~matplotlib.axis.Axis`) to ``scale``'s ticks and labels."""
    axis.set_major_locator(FixedLocator(scale.major))
    axis.set_minor_locator(FixedLocator(scale.minor))
    axis.set_major_formatter(FuncFormatter(_power_label))
    axis.set_minor_formatter(NullFormatter())


def tau_chart_plot(
    taus, series: dict, title: str, path, critical: dict | None = None, logx: bool = True
) -> Path:
    """Spectral abscissa against the delay; ``series`` maps a label to ``(T,)`` [1/s].

    ``critical`` maps a label to a critical delay [s] drawn as a vertical line. The y axis is
    symmetric-log so that abscissae of 1e-6 and 1e0 are both visible (:func:`symlog_scale`).
    """
    return _save(tau_chart_figure(taus, series, title, critical, logx), path)


def tau_chart_figure(
    taus, series: dict, title: str, critical: dict | None = None, logx: bool = True
) -> _MplFigure:
    """The figure of :func:`tau_chart_plot`, not saved."""
    fig = _MplFigure(figsize=(7, 4.2))
    ax = fig.subplots()
    taus = np.asarray(taus)
    for label, values in series.items():
        ax.plot(taus, np.asarray(values), lw=1.3, label=label)
    # critical delays: grey verticals told apart by their dashes, named in the legend (labels
    # written beside the lines overlapped wherever two critical delays were close)
    styles = iter([":", "--", "-.", (0, (1, 3)), (0, (5, 2, 1, 2))] * 4)
    for label, tc in (critical or {}).items():
        if np.isfinite(tc) and tc > 0:
            ax.axvline(tc, ls=next(styles), lw=1.1, color="0.35", label=f"critical delay {label}")
    ax.axhline(0.0, color="k", lw=0.8)
    if logx:
        ax.set_xscale("log")
    scale = symlog_scale(np.concatenate([np.ravel(v) for v in series.values()]))
    if scale is not None:
        ax.set_yscale("symlog", linthresh=scale.linthresh, linscale=scale.linscale)
        _apply_symlog(ax.yaxis, scale)
    ax.set_xlabel("tau [s]")
    ax.set_ylabel("spectral abscissa [1/s]\n(symmetric log; < 0: stable)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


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
    return _save(gain_chart_figure(Kp, Kv, abscissa, title, xlabel, ylabel), path)


#: the gain map's colours: Crameri's perceptually uniform diverging "berlin" (matplotlib >= 3.10):
#: light blue (strongly stable) through black (a = 0) to light red (strongly unstable)
GAIN_MAP_CMAP = "berlin"


def gain_chart_figure(Kp, Kv, abscissa, title: str, xlabel="Kp", ylabel="Kv") -> _MplFigure:
    """The figure of :func:`gain_chart_plot`, not saved: the abscissa in colour on a symmetric
    log norm centred at 0 (:func:`symlog_scale`), its colour bar labelled in 1/s, the boundary
    a = 0 drawn white edged in black (visible on every colour) and grid points without a value
    grey."""
    from matplotlib import patheffects
    from matplotlib.colors import SymLogNorm
    from matplotlib.lines import Line2D

    Kp, Kv, abscissa = np.asarray(Kp), np.asarray(Kv), np.asarray(abscissa, dtype=float)
    fig = _MplFigure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    scale = symlog_scale(abscissa, max_labels=4)
    cmap = _cmap(GAIN_MAP_CMAP).with_extremes(bad="0.6")
    if scale is None:  # every value 0 or missing
        norm, scale_note = None, ""
    else:
        # symmetric about a = 0 (black), to the largest |a|: the whole colour range is used
        top = float(np.max(np.abs(abscissa[np.isfinite(abscissa)])))
        norm = SymLogNorm(scale.linthresh, scale.linscale, vmin=-top, vmax=top, base=10)
        scale_note = "; symmetric log"
    logx = bool(Kp.min() > 0 and Kp.max() / Kp.min() > 10)  # a geometric grid: equal cells
    mesh = ax.pcolormesh(_edges(Kp, logx), _edges(Kv, False), np.ma.masked_invalid(abscissa),
                         shading="flat", cmap=cmap, norm=norm)  # fmt: skip
    bar = fig.colorbar(mesh, ax=ax)
    bar.set_label(f"spectral abscissa a [1/s]{scale_note}\n(a < 0: stable, a > 0: unstable)")
    if scale is not None:
        _apply_symlog(bar.ax.yaxis, scale)
    handles = []
    if np.nanmin(abscissa) < 0 < np.nanmax(abscissa):
        edge = [patheffects.withStroke(linewidth=3.4, foreground="k")]
        ax.contour(Kp, Kv, abscissa, levels=[0.0], colors="w", linewidths=1.6).set(
            path_effects=edge
        )
        handles.append(
            Line2D([], [], color="w", lw=1.6, path_effects=edge, label="a = 0: stability boundary")
        )
    if not np.isfinite(abscissa).all():
        handles.append(Line2D([], [], color="0.6", lw=6, label="no value"))
    if handles:
        ax.legend(handles=handles, fontsize=8, loc="upper right", framealpha=0.85)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def _edges(x, log: bool) -> np.ndarray:
    """Cell edges around grid points ``x`` (midpoints, geometric ones on a log axis)."""
    x = np.asarray(x, dtype=float)
    if x.size == 1:
        return np.array([x[0] / 2, x[0] * 2] if log else [x[0] - 0.5, x[0] + 0.5])
    y = np.log(x) if log else x
    mid = (y[1:] + y[:-1]) / 2
    e = np.concatenate([[2 * y[0] - mid[0]], mid, [2 * y[-1] - mid[-1]]])
    return np.exp(e) if log else e


def _cmap(name: str):
    from matplotlib import colormaps

    return colormaps[name]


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
        figure.ts,
        figure.series,
        figure.joint_types,
        figure.title,
        path,
        figure.reference,
        joint_names=figure.joint_names or None,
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
