"""Exact finite-time stability beside Theorem 1 for linearised loops (report and ``compare``).

For each loop ``(A_L0, A_L1)`` at one delay: Theorem 1's horizon (eq. 23, Pi as printed), the
exact horizon ``T*`` and margin of :func:`jaxdelay.stability.fts` (M2 norm, method of steps on
the fundamental matrix, with its refined mesh as the convergence check), and a figure of
``G(t)`` per loop. Norm weights: the identity (Theorem 1's ``|x|``) and the robot default
:func:`jaxdelay.stability.state_weight` (positions by the reference amplitudes, velocities by
amplitude x 10 rad/s).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdelay.control import DelayedPD
from jaxdelay.document import Curves, Table
from jaxdelay.loop.closed_loop import ClosedLoop
from jaxdelay.loop.linearization import linearize
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.reference import JointStep
from jaxdelay.stability import (
    MethodOfSteps,
    fts,
    horizon_from_growth,
    state_weight,
    theorem1,
)

__all__ = [
    "BANDWIDTH",
    "LEARNED_PD",
    "PAIRS",
    "design_loops",
    "fts_comparison",
    "learned_pd",
    "loop_matrices",
]

#: (alpha, beta) pairs tabulated; beta / alpha = 1.2 is the paper's ratio (alpha 2.5, beta 3)
PAIRS = ((2.5, 3.0), (1.0, 2.0), (1.0, 10.0))
#: bandwidth [rad/s] of the default velocity weight
BANDWIDTH = 10.0
#: the learned PD at tau = 0.2 s of ``jaxdelay compare --config experiments/compare.toml``
#: (``runs/compare/stages/optimize.npz``; V/m, V s/m or V/rad, V s/rad per joint)
LEARNED_PD = {
    "Kp": (5.19674386, 5.21342524, 0.5194431, 2.08686584, 33.0137559),
    "Kv": (0.50132749, 0.51450184, 0.04979502, 0.19755784, 3.2063546),
}


def learned_pd() -> DelayedPD:
    """The delayed PD with :data:`LEARNED_PD` gains."""
    return DelayedPD(jnp.asarray(LEARNED_PD["Kp"]), jnp.asarray(LEARNED_PD["Kv"]))


def loop_matrices(plant, controller, q0) -> tuple[np.ndarray, np.ndarray, int]:
    """``(A_L0, A_L1, controller state size)`` at rest on a constant reference at ``q0``."""
    q0 = jnp.asarray(q0, float)
    lin = linearize(ClosedLoop(plant, controller, JointStep(q0, q0, 0.0)))
    return np.asarray(lin.A0), np.asarray(lin.A1), controller.state_size


def design_loops(design, gain_sets: dict) -> dict:
    """``{label: (A_L0, A_L1, 0)}`` of a :class:`jaxdelay.design.PDDesign` per PD gain set."""
    out = {}
    for label, gains in gain_sets.items():
        lin = linearize(design.loop(gains))
        out[label] = (np.asarray(lin.A0), np.asarray(lin.A1), 0)
    return out


def fts_comparison(
    loops: dict,
    tau: float,
    figure_name: str,
    *,
    pairs=PAIRS,
    method: MethodOfSteps | None = None,
    t_max: float = 5.0,
    amplitude=AMPLITUDE,
) -> tuple[Table, Curves, list[str], dict]:
    """Theorem 1 vs exact FTS for ``loops = {label: (A0, A1, controller_states)}`` at ``tau``.

    Returns ``(table, figure spec (file ``figure_name``), findings, metrics)``;
    ``metrics[label]`` holds the numbers of each row (JSON-ready). Cost: four
    :func:`~jaxdelay.stability.fts` grids per loop (two weights; ``method`` and its refinement,
    the convergence check). ``amplitude``: the joint amplitudes of the robot weight (default
    the paper robot's).
    """
    method = MethodOfSteps() if method is None else method
    rows, growth, findings, metrics = [], {}, [], {}
    worst_change = 0.0
    for label, (A0, A1, nz) in loops.items():
        R = state_weight(amplitude, BANDWIDTH, controller_states=nz)
        weights = {"identity": None, "robot": R}
        metrics[label] = []
        for wname, w in weights.items():
            # G does not depend on (alpha, beta): one grid per weight and mesh serves every pair
            res, fine = (
                fts(A0, A1, tau, 1.0, 1.0, weight=w, t_max=t_max, method=m)
                for m in (method, method.refined())
            )
            ts = np.asarray(res.ts)
            inside = ts <= t_max
            g, g_fine = np.asarray(res.growth)[inside], np.asarray(fine.growth)
            g_fine = np.interp(ts[inside], np.asarray(fine.ts), g_fine)
            grid_change = float(np.max(np.abs(np.log(g_fine) - np.log(g))))
            worst_change = max(worst_change, grid_change)
            for alpha, beta in pairs:
                r = beta / alpha
                t1h = float(theorem1(A0, A1, tau, alpha, beta).horizon)
                T = float(horizon_from_growth(ts[inside], g, r))
                T2 = float(horizon_from_growth(np.asarray(fine.ts), np.asarray(fine.growth), r))
                row = dict(
                    weight=wname,
                    alpha=alpha,
                    beta=beta,
                    theorem1_horizon=t1h,
                    horizon=T,
                    horizon_refined=T2,
                    max_growth=float(np.max(g)),
                    margin=float(np.log(r) - np.log(np.max(g))),
                )
                metrics[label].append(row)
                ratio = T / t1h if t1h > 0 else float("inf")
                rows.append(
                    [label, wname, alpha, beta, t1h, T, T2, row["max_growth"], row["margin"], ratio]
                )
            if wname == "robot":
                growth[label] = (ts[inside], g)
    table = Table(
        f"Theorem 1 vs exact finite-time stability at tau = {tau} s (M2 norm of the history; "
        f"G by the method of steps on the fundamental matrix, and on the refined mesh; weight "
        f"'robot': positions / amplitude, velocities / (amplitude x {BANDWIDTH:g} rad/s); "
        f"max G and margin over [0, {t_max:g}] s)",
        [
            "design",
            "weight",
            "alpha",
            "beta",
            "Theorem 1 horizon [s]",
            "exact T* [s]",
            "T* (refined mesh)",
            "max G",
            "margin",
            "T* / Theorem 1",
        ],
        rows,
    )
    fig = Curves(
        figure_name,
        f"Worst-case growth G(t) at tau = {tau} s (robot weight, method of steps)",
        x=next(iter(growth.values()))[0][1:],  # t = 0 left out of the log axis
        series={k: g[1:] for k, (_, g) in growth.items()},
        xlabel="t [s]",
        ylabel="G(t)",
        logx=True,
        logy=True,
    )
    findings.append(
        "Exact finite-time stability (M2 norm ||phi||^2 = |phi(0)|^2 + (1/tau) int |phi|^2), G "
        "from the fundamental matrix by the method of steps; the refined mesh (2x steps, 2 more "
        f"Gauss points) changes G by at most {worst_change:.1e} (relative) on any grid time of "
        "any loop. Loops with delayed velocity feedback into the motors' fast velocity loop "
        "(a22 ~ 1e5-4e7 1/s) have a worst case made of a history spike of width 1/|a22|: it "
        "costs little in the norm and is amplified within ~1/|a22| seconds, so G jumps within "
        "microseconds and T* is of the order of Theorem 1's horizon; the spike echoes at every "
        "k tau, decaying with the loop. Loops without it (eq. 19 PD, Kv = 0) are finite-time "
        "stable for seconds."
    )
    return table, fig, findings, metrics
