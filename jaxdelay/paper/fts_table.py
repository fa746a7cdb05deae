"""Exact finite-time stability beside Theorem 1 for linearised loops (report and ``compare``).

For each loop ``(A_L0, A_L1)`` at one delay: Theorem 1's horizon (eq. 23, Pi as printed); the
exact horizon ``T*`` and margin of :func:`jaxdelay.stability.fts` in the paper's own sense
(Definition 3: initial functions bounded pointwise, :class:`~jaxdelay.stability.SupNorm`; the
refined mesh as the convergence check) with the state whose bound is reached first; the M2
horizon beside it (L2 history, which admits spikes); and a figure of the sup-norm ``G(t)`` per
loop. Norm weights: the identity (Theorem 1's ``|x|``) and the robot default
:func:`jaxdelay.stability.state_weight` (positions by the reference amplitudes, velocities by
amplitude x 10 rad/s, integral states by amplitude / 10 rad/s).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.control import DelayedPD
from jaxdelay.document import Curves, Table
from jaxdelay.loop.closed_loop import ClosedLoop
from jaxdelay.loop.linearization import linearize
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.reference import JointStep
from jaxdelay.stability import (
    M2,
    RadauSteps,
    fts,
    growth_on_grid,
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
    """``{label: (A_L0, A_L1, controller state size)}`` of a design problem's loop per gain set
    (a controller: a PD's state size is 0, a PID's n)."""
    out = {}
    for label, gains in gain_sets.items():
        lin = linearize(design.loop(gains))
        out[label] = (np.asarray(lin.A0), np.asarray(lin.A1), getattr(gains, "state_size", 0))
    return out


def state_name(i: int, n_joints: int, joint_names=None) -> str:
    """Name of state ``i`` of the loop state ``(q1, q1', ..., qn, qn', z1, ..., zn)``; with
    ``joint_names``, joint j's position, velocity and integral state are ``name``, ``name'``
    and ``z(name)``."""
    names = joint_names or [f"q{j + 1}" for j in range(n_joints)]
    if i < 2 * n_joints:
        return names[i // 2] + ("'" if i % 2 else "")
    j = i - 2 * n_joints
    return f"z{j + 1}" if joint_names is None else f"z({names[j]})"


def fts_comparison(
    loops: dict,
    tau: float,
    figure_name: str,
    *,
    pairs=PAIRS,
    method: RadauSteps | None = None,
    t_max: float = 5.0,
    amplitude=AMPLITUDE,
    joint_names=None,
    progress=None,
) -> tuple[Table, Curves, list[str], dict]:
    """Theorem 1 vs exact FTS for ``loops = {label: (A0, A1, controller_states)}`` at ``tau``.

    Returns ``(table, figure spec (file ``figure_name``), findings, metrics)``;
    ``metrics[label]`` holds the numbers of each row (JSON-ready). Cost per loop and weight: one
    sup-norm :func:`~jaxdelay.stability.fts` vmapped over the pairs (one grid, a polished
    horizon per pair), its grid on the refined mesh (the convergence check: G at the shared
    grid times) and one M2 grid.
    ``amplitude``: the joint amplitudes of the robot weight (default the paper robot's);
    ``joint_names``: the names of the states in 'bound reached by' (default q1..qn).
    ``progress``: ``str -> None`` told which loop and weight is computed (``jaxdelay
    stability``'s progress lines on stderr); None: silent.
    """
    method = RadauSteps() if method is None else method
    n_joints = int(np.asarray(amplitude).size)
    betas = jnp.asarray([beta / alpha for alpha, beta in pairs])
    rows, growth, metrics, feedback = [], {}, {}, {}
    worst_change = 0.0
    for label, (A0, A1, nz) in loops.items():
        R = state_weight(amplitude, BANDWIDTH, controller_states=nz)
        feedback[label] = motor_feedback_ratio(A0, A1, R, n_joints)
        metrics[label] = []
        # Theorem 1 uses the identity norm: one horizon per pair, whatever the weight
        theorem1_horizons = [
            float(theorem1(A0, A1, tau, alpha, beta).horizon) for alpha, beta in pairs
        ]
        for wname, w in {"robot": R, "identity": None}.items():
            if progress is not None:
                progress(f"FTS of {label}, {wname} weight (sup norm, refined mesh, M2)")
            # G does not depend on (alpha, beta): one grid serves every pair
            sup = jax.vmap(
                lambda b, A0=A0, A1=A1, w=w: fts(
                    A0, A1, tau, 1.0, b, weight=w, t_max=t_max, method=method
                )
            )(betas)
            ts, g = np.asarray(sup.ts[0]), np.asarray(sup.growth[0])
            inside = ts <= t_max
            fine = growth_on_grid(A0, A1, tau, weight=w, t_max=t_max, method=method.refined())
            change = _mesh_change(ts, g, *fine)
            worst_change = max(worst_change, change)
            m2_ts, m2_g = growth_on_grid(A0, A1, tau, norm=M2(), weight=w, t_max=t_max)
            m2_ts, m2_g = np.asarray(m2_ts), np.asarray(m2_g)
            for p, (alpha, beta) in enumerate(pairs):
                r = beta / alpha
                t1h = theorem1_horizons[p]
                T = float(sup.horizon[p])
                worst = state_name(int(sup.worst_row[p]), n_joints, joint_names)
                row = dict(
                    weight=wname,
                    alpha=alpha,
                    beta=beta,
                    theorem1_horizon=t1h,
                    horizon=T,
                    refined_growth_change=change,
                    worst_state=worst if np.isfinite(T) else None,
                    max_growth=float(np.max(g[inside])),
                    margin=float(sup.margin[p]),
                    m2_horizon=float(
                        horizon_from_growth(m2_ts[m2_ts <= t_max], m2_g[m2_ts <= t_max], r)
                    ),
                )
                metrics[label].append(row)
                ratio = T / t1h if t1h > 0 else float("inf")
                rows.append(
                    [label, wname, r, t1h, T, row["worst_state"] or "-", row["max_growth"],
                     row["margin"], row["m2_horizon"], ratio]
                )  # fmt: skip
            if wname == "robot":
                growth[label] = (ts[inside], g[inside])
    table = Table(
        f"Finite-time stability at tau = {tau} s: Theorem 1 against the exact horizon in the "
        "norm of Definition 3 (|phi(s)|_W <= alpha for every s, |x(t)|_W < beta, "
        "|v|_W = max_i w_i |v_i|; G from the fundamental matrix) and in "
        f"M2 (L2 history); weight 'robot': positions / amplitude, velocities / (amplitude x "
        f"{BANDWIDTH:g} rad/s), integral states x {BANDWIDTH:g} rad/s / amplitude; max G and "
        f"margin over [0, {t_max:g}] s; T* = inf: FTS on all of [0, {t_max:g}] s",
        [
            "design",
            "weight",
            "beta/alpha",
            "Theorem 1 horizon [s]",
            "sup-norm T* [s]",
            "bound reached by",
            "max G",
            "margin",
            "M2 T* [s]",
            "T* / Theorem 1",
        ],
        rows,
    )
    fig = Curves(
        figure_name,
        f"Worst-case growth G(t) of the sup norm at tau = {tau} s (robot weight)",
        x=next(iter(growth.values()))[0][1:],  # t = 0 left out of the log axis
        series={k: g[1:] for k, (_, g) in growth.items()},
        xlabel="t [s]",
        ylabel="G(t) = sup |x(t)|_W / sup |phi|_W",
        logx=True,
        logy=True,
    )
    findings = [
        "Exact finite-time stability in the sense of Definition 3 (initial functions "
        "bounded pointwise): G(t) = max_i [sum_j |(W X W^-1)_ij| + int sum_j |(W X A1 W^-1)_ij|] "
        "from the fundamental matrix X (Radau IIA collocation on a graded mesh, segment by "
        f"segment); the refined mesh changes G by at most {worst_change:.1e} (relative) on any "
        "grid time of any loop. The horizon is the first crossing of beta/alpha, polished by "
        "root finding on G; 'bound reached by' names the state whose box is left first.",
    ]
    findings += _explain(metrics, feedback)
    findings.append(_why(loops, metrics, n_joints))
    return table, fig, findings, metrics


def _why(loops: dict, metrics: dict, n_joints: int) -> str:
    """The mechanism behind the horizons, with this robot's numbers."""
    damping = np.concatenate(
        [np.abs(np.diag(np.asarray(A0))[1 : 2 * n_joints : 2]) for A0, _, _ in loops.values()]
    )
    damping = damping[damping > 0]
    text = "Why the horizons are what they are. "
    if damping.size:
        lo, hi = float(np.min(damping)), float(np.max(damping))
        text += (
            f"A velocity row is q_i'' = a22 q_i' + (feedback), with |a22| = {lo:.2g}-{hi:.2g} "
            f"1/s here: from a history at its bounds a velocity settles within 1/|a22| "
            f"({1 / hi:.2g}-{1 / lo:.2g} s) at up to the ratio of the feedback to its own "
            "damping (per loop above). Where that ratio is above beta/alpha the loop can leave "
            "its box that fast; where the delayed part is negligible, the damping holds every "
            "velocity and no position moves. "
        )
    text += (
        "Later, a position whose velocity sits at its bound (one amplitude per "
        f"1/{BANDWIDTH:g} s in the robot weight) moves one amplitude in 1/bandwidth = "
        f"{1 / BANDWIDTH:g} s: the horizon at beta/alpha = 2 of the loops that move."
    )
    pairs = [
        (r["m2_horizon"], r["horizon"]) for rows in metrics.values() for r in rows
        if r["weight"] == "robot"
    ]  # fmt: skip
    spiky = [(m2, sup) for m2, sup in pairs if m2 < 1e-3 * sup]
    if spiky:
        m2, sup = min(spiky)
        text += (
            " M2 admits history spikes of width 1/|a22| at little cost: its horizons reach "
            f"{m2:.1e} s where the sup norm's is {_fmt(sup)}, which is why the sup norm of "
            "Definition 3 is the measure."
        )
    return text


def _mesh_change(ts, g, fine_ts, fine_g) -> float:
    """Largest relative change of ``G`` at the grid times both meshes share."""
    fine_ts, fine_g = np.asarray(fine_ts), np.asarray(fine_g)
    k = np.clip(np.searchsorted(fine_ts, ts), 0, fine_ts.size - 1)
    shared = np.abs(fine_ts[k] - ts) <= 1e-12 * np.maximum(ts, 1e-300)
    return float(np.max(np.abs(fine_g[k[shared]] / g[shared] - 1.0)))


def motor_feedback_ratio(A0, A1, weight, n_joints: int) -> tuple[float, float]:
    """The feedback into the velocity rows against their own damping, in box units: the
    largest over the joints of ``sum_j |A1_ij| w_i / w_j / |A0_ii|`` (delayed) and of the same
    with the instantaneous couplings ``|A0_ij|, j != i`` added. From a history at its bounds,
    a velocity row settles within ``~1 / |A0_ii|`` at no more than the second number."""
    A0, A1, w = np.asarray(A0), np.asarray(A1), np.sqrt(np.asarray(weight))
    delayed, total = [], []
    for i in range(1, 2 * n_joints, 2):
        if A0[i, i] == 0:
            continue
        scale = w[i] / w / abs(A0[i, i])
        coupling = np.abs(A0[i]) * scale
        coupling[i] = 0.0
        delayed.append(float(np.sum(np.abs(A1[i]) * scale)))
        total.append(delayed[-1] + float(np.sum(coupling)))
    return max(delayed), max(total)


def _explain(metrics: dict, feedback: dict) -> list[str]:
    """What the robot-weight rows say, in their own numbers, and why."""
    notes = []
    for label, rows in metrics.items():
        robot = [r for r in rows if r["weight"] == "robot"]
        delayed, total = feedback[label]
        parts = []
        for r in robot:
            T, why = r["horizon"], ""
            if np.isfinite(T) and T < 1e-4:
                why = ": the motor's velocity loop, within microseconds"
            elif np.isfinite(T) and abs(T * BANDWIDTH - 1.0) < 0.2:
                why = ": a state moving at its velocity bound leaves its box in 1/bandwidth"
            where = f" by {r['worst_state']}{why}" if r["worst_state"] else ""
            parts.append(
                f"beta/alpha = {r['beta'] / r['alpha']:g}: T* {_fmt(T)}{where} (Theorem 1 "
                f"{_fmt(r['theorem1_horizon'])}, M2 {_fmt(r['m2_horizon'])})"
            )
        notes.append(
            f"{label}, robot weight: the feedback into a motor velocity is up to {delayed:.2g} "
            f"x the motor's own damping |a22| delayed, {total:.2g} x with the instantaneous "
            f"coupling; max G {robot[0]['max_growth']:.3g}. " + "; ".join(parts) + "."
        )
    return notes


def _fmt(t: float) -> str:
    return "> t_max" if not np.isfinite(t) else f"{t:.3g} s"
