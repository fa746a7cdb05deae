"""Report section: stability of the paper's robot, linearised from the model (eqs. 12-13, 21, 23).

The printed A_L0, A_L1 are analysed in :mod:`jaxdelay.paper.stability_section`; here the loop is
rebuilt from the model: plant (Tables 1-2) + controller + a constant reference at q0, linearised
at the loop's equilibrium (Newton; under gravity the PD settles 0.5 mm below q0 on joint 4) by
:func:`jaxdelay.loop.linearization.linearize`, then analysed exactly
(characteristic roots, critical delay, tau chart) and with Theorem 1.
"""

from __future__ import annotations

import sys
import time

import jax.numpy as jnp
import numpy as np

from jaxdelay.control import DelayedPD, eq19_gains
from jaxdelay.document import Row, Section, Table, TauChart, Theorem1Chart
from jaxdelay.loop.closed_loop import ClosedLoop
from jaxdelay.loop.linearization import linearize
from jaxdelay.model.plant import Plant
from jaxdelay.paper.fts_table import LEARNED_PD, fts_comparison, loop_matrices
from jaxdelay.paper.printed import PAPER_ALPHA, PAPER_BETA, PAPER_Q0
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.paper.simulation_section import controllers as simulation_controllers
from jaxdelay.reference import JointStep
from jaxdelay.stability import critical_delay_info, rightmost_roots_info, theorem1
from jaxdelay.stability.charts import chart_critical_delay, tau_chart, theorem1_chart
from jaxdelay.validate import check_int

#: controller keys accepted by :func:`model_stability_section` (and the CLI)
CONTROLLERS = ("pd", "pid", "computed-torque")
_LABELS = {
    "pd": "delayed PD, eq. (19) gains",
    "pid": "PID (simulation section)",
    "computed-torque": "delayed computed torque (eqs. 17+20)",
}
#: a second (alpha, beta) with beta/alpha > 1 + tau, so that eq. (23) is not void at t = 0
ALT_ALPHA, ALT_BETA = 1.0, 10.0


def build_controllers(plant: Plant, q0, omega0: float = 100.0) -> dict:
    """The three analysed controllers, keyed as :data:`CONTROLLERS`.

    pd: eq. (19) gains with H_ii at q0 and ``omega0`` [rad/s] (Kv clipped at 0, see Gains);
    pid and computed-torque: those of :func:`jaxdelay.paper.simulation_section.controllers`.
    """
    H = plant.chain.inertia_matrix(jnp.asarray(q0, dtype=float))
    Kp, Kv = eq19_gains(jnp.diag(H), plant.motors, omega0)
    sim = list(simulation_controllers(plant).values())
    return {"pd": DelayedPD(Kp, Kv), "pid": sim[0], "computed-torque": sim[1]}


def _log(msg: str) -> None:
    print(f"  model stability: {msg}", file=sys.stderr, flush=True)


def model_stability_section(
    plant: Plant,
    q0=PAPER_Q0,
    tau: float = 0.2,
    controllers=None,
    n_taus: int = 48,
    N: int = 24,
    N_check: int = 48,
    k: int = 6,
    amplitude=AMPLITUDE,
    learned_gains: dict | None = LEARNED_PD,
    omega0: float = 100.0,
) -> Section:
    """Linearise the paper's loop under each controller and analyse eq. (21) for it.

    Args:
        plant: the paper plant.
        q0: ``(n,)`` configuration held by the reference [m / rad].
        tau: the delay examined [s], >= 0.
        controllers: subset of :data:`CONTROLLERS` (default: all).
        n_taus: points of the tau chart (log-spaced, 1e-4 s to 300 s; one vmapped call each).
        N: discretisation size of the spectrum; ``N_check``: the size used to check that the
            roots at ``tau`` do not move with N.
        k: rightmost roots tabulated.
        amplitude: ``(n,)`` joint amplitudes of the FTS table's robot weight [m / rad].
        learned_gains: ``{"Kp", "Kv"}`` of a learned PD added to the FTS table (default the
            paper robot's, from ``jaxdelay compare``; None for another robot).
        omega0: [rad/s] of the PD's eq. (19) gains.
    """
    names = list(CONTROLLERS) if controllers is None else list(controllers)
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        raise ValueError(f"controller must be one of {list(CONTROLLERS)}; got {bad}")
    tau = float(tau)
    if not np.isfinite(tau) or tau < 0:
        raise ValueError(f"tau must be a finite delay >= 0 [s]; got {tau}")
    check_int("n_taus", n_taus, 2)
    q0 = jnp.asarray(q0, dtype=float)
    ctrls = build_controllers(plant, q0, omega0)
    ref = JointStep(q0, q0, 0.0)
    taus = np.geomspace(1e-4, 300.0, n_taus)
    rows, tables, findings, figures = [], [], [], []
    charts, crit_marks, fts_loops = {}, {}, {}
    summary = []
    for name in names:
        label = _LABELS[name]
        t0 = time.perf_counter()
        lin = linearize(ClosedLoop(plant, ctrls[name], ref))
        A0, A1 = np.asarray(lin.A0), np.asarray(lin.A1)
        fts_loops[label] = (A0, A1, ctrls[name].state_size)
        info = rightmost_roots_info(A0, A1, tau, k=k, N=N)
        check = rightmost_roots_info(A0, A1, tau, k=k, N=N_check)
        absc, absc2 = float(info.abscissa), float(check.abscissa)
        cd = critical_delay_info(A0, A1)
        chart = tau_chart(A0, A1, taus, N=N)
        tc_chart, _ = chart_critical_delay(A0, A1, taus, chart=chart)
        charts[label] = np.asarray(chart.abscissa)
        tc_best = cd.tau if np.isfinite(cd.tau) else tc_chart
        crit_marks[name] = tc_best
        _log(f"{name}: linearised and analysed ({time.perf_counter() - t0:.1f} s)")

        stable = absc < 0
        resid = float(jnp.max(jnp.abs(lin.residual)))
        rows += [
            Row(f"{label}: spectral abscissa at tau = {tau} s (N = {N})", None, absc, "1/s"),
            Row(
                f"{label}: spectral abscissa at tau = {tau} s (N = {N_check})",
                None,
                absc2,
                "1/s",
                note="N-independence check",
            ),
            Row(
                f"{label}: critical delay (eigenvalue method)",
                None,
                cd.tau,
                "s",
                note=f"status {cd.status}; omega = {cd.omega:.4g} rad/s",
            ),
            Row(
                f"{label}: critical delay (tau chart + bisection)",
                None,
                tc_chart,
                "s",
                note=f"{n_taus} log-spaced delays in [1e-4, 300] s",
            ),
            Row(
                f"{label}: |F(y*)| at the nominal point",
                None,
                resid,
                "m/s^2 or rad/s^2",
                note="nominal point at rest on q0 with z = 0 is not an equilibrium: gravity "
                "on joint 4 is unbalanced (no gravity term / integrator not charged)"
                if resid > 1e-9
                else "an equilibrium (gravity compensated by the model)",
            ),
        ]
        r, conv, res = (np.asarray(v) for v in (info.roots, info.converged, info.residuals))
        r2 = np.asarray(check.roots)
        tables.append(
            Table(
                f"{label}: rightmost characteristic roots at tau = {tau} s (N = {N}; "
                f"nearest root at N = {N_check})",
                [
                    "#",
                    "Re s [1/s]",
                    "Im s [rad/s]",
                    "residual",
                    "converged",
                    f"|s - s(N={N_check})|",
                ],
                [
                    [
                        i + 1,
                        float(s.real),
                        float(s.imag),
                        float(e),
                        bool(c),
                        float(np.min(np.abs(r2 - s))),
                    ]
                    for i, (s, c, e) in enumerate(zip(r, conv, res))
                ],
            )
        )
        th_rows = []
        for alpha, beta in ((PAPER_ALPHA, PAPER_BETA), (ALT_ALPHA, ALT_BETA)):
            for variant in ("theorem", "proof"):
                t1 = theorem1(A0, A1, tau, alpha, beta, variant=variant)
                th_rows.append(
                    [
                        alpha,
                        beta,
                        variant,
                        bool(t1.positive_definite),
                        float(t1.pi_eigenvalues[0]),
                        float(t1.lambda_max),
                        float(t1.horizon),
                    ]
                )
        tables.append(
            Table(
                f"{label}: Theorem 1 (eq. 23) with its own A_L0, A_L1, tau = {tau} s",
                ["alpha", "beta", "Pi", "Pi > 0", "min eig Pi", "lambda_max [1/s]", "horizon [s]"],
                th_rows,
            )
        )
        tc1 = theorem1_chart(A0, A1, taus, ALT_ALPHA, ALT_BETA, N=N, chart=chart)
        figures.append(
            Theorem1Chart(
                f"model_stability_theorem1_{name}.png",
                f"{label}: Theorem 1 horizon (alpha = {ALT_ALPHA}, beta = {ALT_BETA}) vs exact",
                taus=taus,
                abscissa=np.asarray(chart.abscissa),
                horizon=np.asarray(tc1.horizon),
            )
        )
        stable_grid = np.asarray(chart.abscissa) < 0
        summary.append(
            [
                label,
                absc,
                "stable" if stable else "unstable",
                float(tc_best),
                th_rows[2][5],
                th_rows[2][6],
                float(np.mean(stable_grid)),
            ]
        )
        findings.append(
            f"{label}: {'asymptotically stable' if stable else 'unstable'} at tau = {tau} s "
            f"(abscissa {absc:.4g} 1/s; {absc2:.4g} at N = {N_check}; largest root residual "
            f"{float(np.max(res[conv])) if conv.any() else float('nan'):.2g}); critical delay "
            f"{tc_best:.5g} s. Theorem 1 with alpha = {ALT_ALPHA}, beta = {ALT_BETA}: "
            f"lambda_max = {th_rows[2][5]:.3g} 1/s, horizon {th_rows[2][6]:.3g} s; with the "
            f"paper's alpha = {PAPER_ALPHA}, beta = {PAPER_BETA}, beta/alpha = 1 + tau and the "
            "horizon is 0."
        )
        if name == "computed-torque":
            many = rightmost_roots_info(A0, A1, tau, k=4 * lin.n, N=N)
            slow = np.asarray(many.roots)[np.asarray(many.converged)]
            findings.append(_freeze_finding(lin, ctrls[name], slow, tau))
    figures.insert(
        0,
        TauChart(
            "model_stability_tau_chart.png",
            "Spectral abscissa of the linearised paper loop against the delay",
            taus=taus,
            series={k: np.asarray(v) for k, v in charts.items()},
            critical={f"{n}: {v:.3g} s": v for n, v in crit_marks.items()},
        ),
    )
    tables.insert(
        0,
        Table(
            f"Summary at tau = {tau} s (Theorem 1 column: alpha = {ALT_ALPHA}, beta = {ALT_BETA}, "
            "Pi as printed in the theorem)",
            [
                "controller",
                "abscissa [1/s]",
                "verdict",
                "critical delay [s]",
                "lambda_max(Pi) [1/s]",
                "Theorem 1 horizon [s]",
                "stable fraction of tau grid",
            ],
            summary,
        ),
    )
    if learned_gains is not None:
        pd = DelayedPD(jnp.asarray(learned_gains["Kp"]), jnp.asarray(learned_gains["Kv"]))
        fts_loops["learned PD (jaxdelay compare)"] = loop_matrices(plant, pd, q0)
    fts_tab, fts_fig, fts_notes, _ = fts_comparison(
        fts_loops, tau, "model_stability_fts_growth.png", amplitude=amplitude
    )
    tables.append(fts_tab)
    figures.append(fts_fig)
    findings += fts_notes
    findings.append(
        "Roots past the slow ones (e.g. the 6th PD root) depend on which generator eigenvalues "
        "a given N resolves and polishes: each listed root is a genuine root (residual column), "
        "but the list is not guaranteed to be complete beyond the abscissa-defining roots, "
        "which agree between N and N_check to the digits shown."
    )
    findings.append(
        "Theorem 1 is far more conservative than the exact test: Pi contains A_L1^T A_L1, whose "
        "entries are the actuator gains b2 Kp, b2 Kv and (computed torque) a22 ~ 1e5-4e7 1/s, so "
        "lambda_max(Pi) ~ 1e10-1e15 1/s and the guaranteed horizon is nanoseconds or less, for "
        "loops that are exactly stable for every delay up to their critical delay. Pi does not "
        "depend on tau, and the horizon vanishes for any system once tau >= beta/alpha - 1."
    )
    return Section(
        key="model_stability",
        title="Stability of the robot linearised from the model (eqs. 12-13, 21, Theorem 1)",
        text=(
            "The paper plant (Tables 1-2) with each controller and a constant reference at q0 "
            "is linearised by forward-mode autodiff at the loop's equilibrium, found by Newton "
            "on F(y*, y*) = 0 (`jaxdelay.linearize`; the PD without gravity term settles 0.5 mm "
            "below q0 on joint 4, the PID's integrator holds the weight): A_L0 = dF/dy(t), "
            "A_L1 = dF/dy(t - tau) with y = (x, z). Exact "
            "stability from det(sI - A_L0 - A_L1 e^{-s tau}) = 0 (pseudospectral generator, "
            f"Newton-polished roots, N = {N}, checked at N = {N_check}); critical delays by the "
            "eigenvalue (Kronecker) method and, independently, by bisection on a tau chart. "
            "Controllers: delayed PD with eq. (19) gains (omega0 = 100 rad/s, H_ii at q0); the "
            "PID and the delayed computed torque of the simulation section (5 rad/s bandwidth). "
            f"Theorem 1 at the paper's alpha = {PAPER_ALPHA}, beta = {PAPER_BETA} and at "
            f"alpha = {ALT_ALPHA}, beta = {ALT_BETA} (beta/alpha > 1 + tau)."
        ),
        rows=rows,
        tables=tables,
        figures=figures,
        findings=findings,
    )


def _freeze_finding(lin, ctrl, roots, tau) -> str:
    """Why the delayed computed-torque loop barely moves: a closed form for its slow roots.

    Per decoupled joint (exact model), eq. (20) leaves q'' = a_c + alpha (q' - q'(t - tau)) with
    alpha = A_L0[2i+1, 2i+1] (the actuator's a22 over 1 - d2 H_ii) and a_c = -(Kp + Kv s) e^{-s tau}
    in Laplace terms. Near s = 0, 1 - e^{-s tau} ~ s tau, so s^2 (1 - alpha tau) ~ -Kp: a pair at
    s ~ +- i sqrt(Kp / (1 - alpha tau)), an inertia multiplied by |alpha| tau ~ 1e4-1e7.
    """
    n = lin.n
    alpha = np.asarray([float(lin.A0[2 * i + 1, 2 * i + 1]) for i in range(n)])
    Kp = np.asarray(ctrl.Kp)
    pred = np.sqrt(Kp / (1.0 - alpha * tau))
    slow = roots[np.abs(roots) < 10 * pred.max()] if roots.size else roots
    found = np.abs(slow.imag[slow.imag > 0]) if slow.size else np.array([])
    return (
        "Delayed computed torque: eq. (20) cancels a22 q' with the delayed velocity, leaving "
        "alpha (q'(t) - q'(t - tau)) with alpha = a22 / (1 - d2 H_ii) in each joint; near s = 0 "
        f"this is an inertia multiplied by 1 - alpha tau, so each joint has a pair at "
        f"s ~ +-i sqrt(Kp / (1 - alpha tau)): predicted {np.array2string(pred, precision=3)} "
        f"rad/s (joints 1-5), found among the rightmost roots "
        f"{np.array2string(np.sort(found), precision=3)} rad/s with real parts "
        f"~{float(np.max(roots.real)) if roots.size else float('nan'):.2g} 1/s. The other "
        f"rightmost roots sit at s ~ 2 pi i k / tau ({2 * np.pi / tau:.4g} k rad/s), where "
        "1 - e^{-s tau} = 0: q'(t) = q'(t - tau). Periods of 1e3-1e4 s and near-zero damping: "
        "that is the frozen response seen in the simulation section."
    )
