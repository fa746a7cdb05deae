"""Figures (matplotlib, Agg backend). Plotting only: every number comes from the caller."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

_JOINT_UNITS = {"P": ("mm", 1e3), "R": ("rad", 1.0)}


def joint_panels(ts, series: dict, joint_types, title: str, path, reference=None) -> Path:
    """One panel per joint; ``series`` maps a label to ``(N, n)`` joint positions [m / rad].

    Prismatic joints are drawn in mm, revolute in rad (as the paper's Fig. 5).
    """
    n = len(joint_types)
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.7 * n + 0.6), sharex=True)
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
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for label, values in series.items():
        ax.plot(ts, np.asarray(values), lw=1.3, label=label)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||x(t) - x_ref(t)||^2")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
