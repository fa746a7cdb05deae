"""Report section: stability of a robot, linearised from the model (eqs. 12-13, 21, 23).

The printed A_L0, A_L1 are analysed in :mod:`jaxdelay.paper.stability_section`; here the loop is
rebuilt from the model: plant (the paper's, Tables 1-2, or any other) + controller + a constant
reference at q0, linearised at the loop's equilibrium (Newton; under gravity a PD without gravity
term settles off q0, as the section says per controller) by
:func:`jaxdelay.loop.linearization.linearize`, then analysed exactly
(characteristic roots, critical delay, tau chart) and with Theorem 1. Every sentence about the
robot is computed from it, or is given only for the paper's robot (``robot=None``).
"""

from __future__ import annotations

import sys
import time

import jax.numpy as jnp
import numpy as np

from jaxdelay.control import (
    DelayedComputedTorque,
    DelayedPD,
    DelayedPID,
    eq19_gains,
    holding_voltage,
)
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
#: the same controllers' labels on another robot than the paper's (no "simulation section")
_ROBOT_LABELS = {
    "pd": "delayed PD, eq. (19) gains",
    "pid": "PID, 5 rad/s bandwidth",
    "computed-torque": "delayed computed torque (eqs. 17+20), 5 rad/s bandwidth",
}
#: what each controller is, for the section text (the paper robot's text: the simulation section)
_DESCRIPTIONS = {
    "pd": "the delayed PD with eq. (19) gains (omega0 = {omega0:g} rad/s, H_ii at q0)",
    "pid": "a PID on voltages of 5 rad/s bandwidth without delay (Kp = 5 N_v C_E, "
    "Ki = 5 Kp / 4, Kv = 0)",
    "computed-torque": "the delayed computed torque of eqs. 17+20 (exact model, Kp = 25 1/s^2, "
    "Kv = 10 1/s: 5 rad/s, critically damped)",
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


class _Progress:
    """Progress lines on stderr while the section works: which controller, what is being
    computed, the time since the section started. A 6-DOF loop takes tens of seconds per
    controller (compiles on a cold cache, the dense fallback of the chart's long delays), and a
    command that prints nothing for that long looks hung."""

    def __init__(self):
        self.start = time.perf_counter()

    def __call__(self, msg: str) -> None:
        _log(f"[{time.perf_counter() - self.start:6.1f} s] {msg}")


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
    robot: str | None = None,
    joint_names=None,
    built: dict | None = None,
    labels: dict | None = None,
    descriptions: dict | None = None,
) -> Section:
    """Linearise the robot's loop under each controller and analyse eq. (21) for it.

    Args:
        plant: the robot (default text: the paper plant).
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
        robot: the robot's name in the text (e.g. its URDF file); None: the paper's robot, whose
            text cites its tables and the simulation section.
        joint_names: ``(n,)`` names of the joints in the tables and text (default q1..qn).
        built: ``{key: controller}`` for the keys of ``controllers``, analysed instead of
            :func:`build_controllers`' (e.g. a configuration's law with its gravity term or
            the user's gains; ``jaxdelay stability``).  labels, descriptions: ``{key: text}``,
            the row label and the sentence of the section text of each such controller
            (default: those of :func:`build_controllers`' laws).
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
    names_j = _joint_names(joint_names, plant.n)
    labels = {**(_LABELS if robot is None else _ROBOT_LABELS), **(labels or {})}
    ctrls = build_controllers(plant, q0, omega0) if built is None else dict(built)
    missing = [c for c in names if c not in ctrls]
    if missing:
        raise ValueError(f"built has no controller for {missing}")
    holding = np.asarray(holding_voltage(plant, q0))
    where = f"linearised at its equilibrium near q0 = {_vector(q0)}"
    equilibria = {}
    ref = JointStep(q0, q0, 0.0)
    taus = np.geomspace(1e-4, 300.0, n_taus)
    rows, tables, findings, figures = [], [], [], []
    charts, crit_marks, fts_loops = {}, {}, {}
    summary = []
    progress = _Progress()
    for i, name in enumerate(names):
        label = labels[name]
        t0 = time.perf_counter()

        def say(msg, name=name, i=i):
            progress(f"{name} ({i + 1}/{len(names)}): {msg}")

        say("equilibrium (Newton) and linearisation")
        lin = linearize(ClosedLoop(plant, ctrls[name], ref))
        A0, A1 = np.asarray(lin.A0), np.asarray(lin.A1)
        fts_loops[label] = (A0, A1, ctrls[name].state_size)
        say(f"{k} rightmost roots at tau = {tau:g} s (N = {N}, check at N = {N_check}), "
            f"{A0.shape[0]} states")  # fmt: skip
        info = rightmost_roots_info(A0, A1, tau, k=k, N=N)
        check = rightmost_roots_info(A0, A1, tau, k=k, N=N_check)
        absc, absc2 = float(info.abscissa), float(check.abscissa)
        say("critical delay (eigenvalue method)")
        cd = critical_delay_info(A0, A1)
        say(f"tau chart ({n_taus} delays in [1e-4, 300] s) and its first crossing")
        chart = tau_chart(A0, A1, taus, N=N)
        tc_chart, _ = chart_critical_delay(A0, A1, taus, chart=chart)
        charts[label] = np.asarray(chart.abscissa)
        say("Theorem 1")
        tc_best = cd.tau if np.isfinite(cd.tau) else tc_chart
        crit_marks[name] = tc_best
        _log(f"{name}: linearised and analysed ({time.perf_counter() - t0:.1f} s)")

        stable = absc < 0
        resid = float(jnp.max(jnp.abs(lin.residual)))
        offset = np.asarray(lin.y)[: 2 * plant.n : 2] - np.asarray(q0)
        held = equilibrium_note(
            gravity_term(ctrls[name]), offset, holding, names_j, plant.chain.joint_types
        )
        equilibria[name] = held
        is_eq = "an equilibrium" if bool(lin.converged) else "NOT an equilibrium (no convergence)"
        rows += [
            Row(
                f"{label}: spectral abscissa at tau = {tau} s (N = {N})",
                None,
                absc,
                "1/s",
                note=where,
            ),
            Row(
                f"{label}: spectral abscissa at tau = {tau} s (N = {N_check})",
                None,
                absc2,
                "1/s",
                note=f"N-independence check; {where}",
            ),
            Row(
                f"{label}: critical delay (eigenvalue method)",
                None,
                cd.tau,
                "s",
                note=f"status {cd.status}; omega = {cd.omega:.4g} rad/s; {where}",
            ),
            Row(
                f"{label}: critical delay (tau chart + Brent root finding)",
                None,
                tc_chart,
                "s",
                note=f"{n_taus} log-spaced delays in [1e-4, 300] s; {where}",
            ),
            Row(
                f"{label}: |F(y*)| at the equilibrium y* near q0 (Newton)",
                None,
                resid,
                "m/s^2 or rad/s^2",
                note=f"{is_eq}: {held}",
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
            f"lambda_max = {th_rows[2][5]:.3g} 1/s, horizon {th_rows[2][6]:.3g} s; with "
            + _paper_pair(
                robot,
                f"beta/alpha = {PAPER_BETA / PAPER_ALPHA:g}"
                + (" = 1 + tau" if abs(PAPER_BETA / PAPER_ALPHA - 1 - tau) < 1e-12 else ""),
            )
            + f" the horizon is {th_rows[0][6]:.3g} s."
        )
        if name == "computed-torque":
            say(f"{4 * lin.n} rightmost roots (the frozen response)")
            many = rightmost_roots_info(A0, A1, tau, k=4 * lin.n, N=N)
            slow = np.asarray(many.roots)[np.asarray(many.converged)]
            findings.append(
                _freeze_finding(lin, ctrls[name], slow, tau, names_j, paper=robot is None)
            )
    figures.insert(
        0,
        TauChart(
            "model_stability_tau_chart.png",
            "Spectral abscissa of the linearised "
            + ("paper loop" if robot is None else f"loops of {robot}")
            + " against the delay",
            taus=taus,
            series={k: np.asarray(v) for k, v in charts.items()},
            critical={f"{n}: {v:.3g} s": v for n, v in crit_marks.items()},
        ),
    )
    tables.insert(
        0,
        Table(
            f"Summary at tau = {tau} s (each loop {where}; Theorem 1 column: "
            f"alpha = {ALT_ALPHA}, beta = {ALT_BETA}, Pi as printed in the theorem)",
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
    tables.insert(
        1,
        gains_table(
            f"Gains of the analysed controllers ({len(names_j)} joints, base to tip)",
            {labels[nm]: ctrls[nm] for nm in names},
            names_j,
            plant.motors.back_emf_gain(),
            plant.chain.joint_types,
        ),
    )
    if learned_gains is not None:
        pd = DelayedPD(jnp.asarray(learned_gains["Kp"]), jnp.asarray(learned_gains["Kv"]))
        fts_loops["learned PD (jaxdelay compare)"] = loop_matrices(plant, pd, q0)
    progress(f"exact finite-time stability table ({len(fts_loops)} loops)")
    fts_tab, fts_fig, fts_notes, _ = fts_comparison(
        fts_loops,
        tau,
        "model_stability_fts_growth.png",
        amplitude=amplitude,
        joint_names=None if robot is None else names_j,
        progress=progress,
    )
    progress("done")
    tables.append(fts_tab)
    figures.append(fts_fig)
    findings += fts_notes
    findings.append(
        "Roots past the slow ones depend on which generator eigenvalues "
        "a given N resolves and polishes: each listed root is a genuine root (residual column), "
        "but the list is not guaranteed to be complete beyond the abscissa-defining roots, "
        "which agree between N and N_check to the digits shown."
    )
    findings.append(theorem1_finding([row[4] for row in summary], [row[5] for row in summary]))
    return Section(
        key="model_stability",
        title=(
            "Stability of the robot linearised from the model (eqs. 12-13, 21, Theorem 1)"
            if robot is None
            else f"Stability of {robot} linearised from the model (eqs. 12-13, 21, Theorem 1)"
        ),
        text=section_text(
            robot, names_j, q0, names, equilibria, omega0, N, N_check, labels, descriptions
        ),  # fmt: skip
        rows=rows,
        tables=tables,
        figures=figures,
        findings=findings,
    )


def _joint_names(joint_names, n: int) -> tuple[str, ...]:
    if joint_names is None:
        return tuple(f"q{i + 1}" for i in range(n))
    if len(joint_names) != n:
        raise ValueError(f"{len(joint_names)} joint names for the {n} joints: {joint_names}")
    return tuple(str(v) for v in joint_names)


def _vector(v) -> str:
    """``[0.5, 0, 0.2]``: a short vector for the text."""
    return "[" + ", ".join(f"{float(x):.4g}" for x in np.asarray(v, float).ravel()) + "]"


def _paper_pair(robot, more: str = "") -> str:
    """The printed (alpha, beta) pair in words; ``more``: added to its parenthesis."""
    pair = f"alpha = {PAPER_ALPHA}, beta = {PAPER_BETA}"
    if robot is None:
        return f"the paper's {pair}" + (f" ({more})" if more else "")
    return f"{pair} (eq. 23's printed example{'; ' + more if more else ''})"


def gravity_term(ctrl) -> str:
    """What a controller does about gravity, in words."""
    if isinstance(ctrl, DelayedComputedTorque):
        if not ctrl.gravity:
            return "no gravity term"
        return f"gravity from its model (G^ at the {ctrl.gravity_source.value.replace('-', ' ')})"
    g = getattr(ctrl, "gravity", None)
    if g is not None:
        extra = " and its integrator" if isinstance(ctrl, DelayedPID) else ""
        return f"gravity compensation from its model at the {g.source.value}{extra}"
    return "no gravity term; its integrator" if isinstance(ctrl, DelayedPID) else "no gravity term"


def equilibrium_note(term: str, offset, holding, joint_names, joint_types) -> str:
    """What holds a loop at its equilibrium y* near q0, in words (computed, any robot).

    Args:
        term: :func:`gravity_term` of the controller.
        offset: ``(n,)`` q* - q0 of the equilibrium [m / rad].
        holding: ``(n,)`` the voltages U_g(q0) that hold the arm at q0 against gravity [V].
        joint_names, joint_types: ``(n,)`` names and ``"P"`` / ``"R"`` types.
    """
    offset, holding = np.asarray(offset, float), np.asarray(holding, float)
    joint_types = tuple(joint_types)
    size = np.where(np.asarray(joint_types) == "P", 1e3, 1.0) * np.abs(offset)
    j = int(np.argmax(size))
    off = f"{size[j]:.2g} {'mm' if joint_types[j] == 'P' else 'rad'}"
    moved = np.abs(offset[j]) > 1e-12  # [m / rad]; below: Newton's rounding
    largest = f"largest offset q* - q0 {off} on {joint_names[j]}" if moved else "q* = q0"
    if not np.any(np.abs(holding) > 1e-9):
        return (
            f"{term.removesuffix('; its integrator')}; no gravity load at q0 (U_g(q0) = 0): "
            f"the arm rests on q0 ({largest})"
        )
    k = int(np.argmax(np.abs(holding)))
    load = f"holding voltage U_g(q0) up to {abs(holding[k]):.3g} V on {joint_names[k]}"
    if term == "no gravity term":
        return (
            f"no gravity term: the arm settles {off} off q0 on {joint_names[j]}, where "
            f"Kp e = U_g ({load})"
        )
    return f"{term} holds the weight ({load}; {largest})"


def section_text(
    robot, joint_names, q0, controllers, equilibria, omega0, N, N_check, labels=None,
    descriptions=None,
) -> str:  # fmt: skip
    """The section's text: what was linearised (robot, controllers, q0) and how it is analysed.

    ``robot`` None: the paper's robot (its tables and simulation section are cited); else the
    robot's name. ``equilibria``: controller key -> :func:`equilibrium_note`. ``labels``,
    ``descriptions``: ``{key: text}`` replacing the default label and sentence of a controller
    (a configuration's own law); with ``descriptions`` the controllers are described by them
    alone, also on the paper's robot."""
    labels = {**(_LABELS if robot is None else _ROBOT_LABELS), **(labels or {})}
    if robot is None:
        plant = "The paper plant (Tables 1-2)"
        ctrl = (
            f"delayed PD with eq. (19) gains (omega0 = {omega0:g} rad/s, H_ii at q0); the PID "
            "and the delayed computed torque of the simulation section (5 rad/s bandwidth)"
        )
    else:
        plant = f"{robot} ({len(joint_names)} joints, base to tip: {', '.join(joint_names)})"
        ctrl = "; ".join(_DESCRIPTIONS[c].format(omega0=omega0) for c in controllers)
    if descriptions:
        ctrl = "; ".join(
            descriptions.get(c) or _DESCRIPTIONS[c].format(omega0=omega0) for c in controllers
        )
    held = "; ".join(f"{labels[c]}: {equilibria[c]}" for c in controllers if c in equilibria)
    return (
        f"{plant} with each controller and a constant reference at q0 = {_vector(q0)} is "
        "linearised by forward-mode autodiff at the loop's equilibrium y*, found by Newton on "
        f"F(y*, y*) = 0 (`jaxdelay.linearize`; {held}): A_L0 = dF/dy(t), "
        "A_L1 = dF/dy(t - tau) with y = (x, z). Exact "
        "stability from det(sI - A_L0 - A_L1 e^{-s tau}) = 0 (pseudospectral generator, "
        f"Newton-polished roots, N = {N}, checked at N = {N_check}); critical delays by the "
        "eigenvalue (Kronecker) method and, independently, by root finding (Brent) on a tau chart. "
        f"Controllers: {ctrl}. Theorem 1 at {_paper_pair(robot)} and at "
        f"alpha = {ALT_ALPHA}, beta = {ALT_BETA} (beta/alpha > 1 + tau)."
    )


def theorem1_finding(lambda_max, horizon) -> str:
    """Why Theorem 1 is conservative, with the analysed loops' own lambda_max and horizons."""
    lam = np.asarray(lambda_max, float)
    hor = np.asarray(horizon, float)
    lam, hor = lam[np.isfinite(lam)], hor[np.isfinite(hor)]
    here = ""
    if lam.size:
        here = f" Here lambda_max(Pi) = {_span(lam)} 1/s"
        if hor.size:
            here += f" and the guaranteed horizon {_span(hor)} s"
        here += f" (alpha = {ALT_ALPHA}, beta = {ALT_BETA})."
    return (
        "Theorem 1 is far more conservative than the exact test: Pi contains A_L1^T A_L1, whose "
        "entries include the actuator gains b2 Kp, b2 Kv (and, for the computed torque, a22), "
        "so lambda_max(Pi) is large and the guaranteed horizon short, for loops that the exact "
        f"test finds stable up to their critical delay.{here} Pi does not "
        "depend on tau, and the horizon vanishes for any system once tau >= beta/alpha - 1."
    )


def _span(v) -> str:
    """``"2.4e+04"`` or ``"3e+08-2e+12"``: a range of values at 2 digits."""
    lo, hi = f"{np.min(v):.2g}", f"{np.max(v):.2g}"
    return lo if lo == hi else f"{lo}-{hi}"


def controller_gains(ctrl, joint_types="R") -> list[tuple[str, str, np.ndarray]]:
    """``(gain, unit, (n,) values)`` of a PD, PID or computed-torque controller; the units of
    the voltage gains per rad, per m or both, as ``joint_types`` (``"R"`` / ``"P"`` each) has."""
    if isinstance(ctrl, DelayedComputedTorque):
        return [("Kp", "1/s^2", np.asarray(ctrl.Kp)), ("Kv", "1/s", np.asarray(ctrl.Kv))]
    kinds = [u for t, u in (("R", "rad"), ("P", "m")) if t in tuple(joint_types)] or ["rad"]
    units = {
        "Kp": " or ".join(f"V/{u}" for u in kinds),
        "Ki": " or ".join(f"V/({u} s)" for u in kinds),
        "Kv": " or ".join(f"V s/{u}" for u in kinds),
    }
    keys = ("Kp", "Ki", "Kv") if isinstance(ctrl, DelayedPID) else ("Kp", "Kv")
    return [(k, units[k], np.asarray(getattr(ctrl, k))) for k in keys]


def gains_table(
    caption: str, controllers: dict, joint_names, back_emf=None, joint_types=None
) -> Table:
    """The gains of each controller, per joint; with ``back_emf`` ``(n,)`` (N_v C_E [V s/rad])
    the voltage gains also in its units (Kp / (N_v C_E) in rad/s, Kv / (N_v C_E) in 1).
    ``joint_types``: ``"R"`` / ``"P"`` per joint, for the units (default revolute)."""
    n = len(joint_names)
    rows = []
    scaled_units = {"Kp": "rad/s", "Ki": "rad/s^2", "Kv": "1"}
    for label, ctrl in controllers.items():
        for gain, unit, v in controller_gains(ctrl, joint_types or "R"):
            v = np.broadcast_to(np.asarray(v, float), (n,))
            rows.append([label, gain, unit, *[float(x) for x in v]])
            if back_emf is not None and unit.startswith("V"):
                w = v / np.broadcast_to(np.asarray(back_emf, float), (n,))
                rows.append([label, f"{gain} / (N_v C_E)", scaled_units[gain],
                             *[float(x) for x in w]])  # fmt: skip
    return Table(caption, ["controller", "gain", "unit", *joint_names], rows)


def _freeze_finding(lin, ctrl, roots, tau, joint_names=None, paper: bool = True) -> str:
    """Why the delayed computed-torque loop barely moves: a closed form for its slow roots.

    Per decoupled joint (exact model), eq. (20) leaves q'' = a_c + alpha (q' - q'(t - tau)) with
    alpha = A_L0[2i+1, 2i+1] (the actuator's a22 over 1 - d2 H_ii) and a_c = -(Kp + Kv s) e^{-s tau}
    in Laplace terms. Near s = 0, 1 - e^{-s tau} ~ s tau, so s^2 (1 - alpha tau) ~ -Kp: a pair at
    s ~ +- i sqrt(Kp / (1 - alpha tau)), an inertia multiplied by |alpha| tau ~ 1e4-1e7.
    ``paper``: the paper's robot, whose simulation section shows the frozen response.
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
        f"rad/s ({', '.join(_joint_names(joint_names, n))}), found among the rightmost roots "
        f"{np.array2string(np.sort(found), precision=3)} rad/s with real parts "
        f"~{float(np.max(roots.real)) if roots.size else float('nan'):.2g} 1/s. The other "
        f"rightmost roots sit at s ~ 2 pi i k / tau ({2 * np.pi / tau:.4g} k rad/s), where "
        "1 - e^{-s tau} = 0: q'(t) = q'(t - tau). "
        + (
            f"Periods of {_span(2 * np.pi / found)} s and near-zero damping: a frozen response"
            + (", as the simulation section shows." if paper else ".")
            if found.size
            else ""
        )
    ).rstrip()
