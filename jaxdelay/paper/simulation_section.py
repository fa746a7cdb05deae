"""Report section: the delayed closed loop of Section 5 simulated (analogues of Figs. 5-8).

The paper prints no numbers for its simulations, only figures, and states neither the gains of
its PID baseline nor the reference signals' amplitudes; the choices below are the library's and
are stated in the section text. The claim checked is the paper's: "the proposed controller
solved the latency problem" where PID did not (Figs. 6-7).
"""

from __future__ import annotations

import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.control import DelayedComputedTorque, DelayedPD
from jaxdelay.document import Curves, JointPanels, Row, Section, Table
from jaxdelay.loop.closed_loop import simulate
from jaxdelay.model.plant import Plant, join_state
from jaxdelay.paper.controllers import paper_computed_torque, paper_pid
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.reference import JointSinusoid, JointStep, LoopPath, TabulatedReference


def controllers(plant: Plant, bandwidth: float = 5.0):
    """The two controllers compared, both of bandwidth ``bandwidth`` [rad/s] without delay:
    :func:`~jaxdelay.paper.controllers.paper_pid` and
    :func:`~jaxdelay.paper.controllers.paper_computed_torque`."""
    return {
        "PID": paper_pid(plant, bandwidth),
        "proposed (eqs. 17+20)": paper_computed_torque(plant, bandwidth),
    }


def _rms(error, scale):
    return np.sqrt(np.mean((np.asarray(error) / np.asarray(scale)) ** 2, axis=0))


def simulation_section(
    plant: Plant,
    q0,
    tau: float = 0.2,
    t_joint: float = 10.0,
    t_path: float = 20.0,
    dt: float = 1e-3,
    rtol: float = 1e-6,
    check_tolerance: bool = True,
) -> Section:
    """Simulate the loop for the step, sinusoid and Cartesian references at tau = 0 and ``tau``.

    Adaptive Rodas4 at ``rtol`` (atol ``1e-3 rtol`` in m, rad, m/s, rad/s), output every ``dt``
    seconds; ``check_tolerance`` reruns one loop at ``rtol / 10`` and reports the difference.
    Its figure specs are ``fig5..fig8*.png`` and its arrays ``simulation.npz``.
    """
    q0 = jnp.asarray(q0, dtype=float)
    x0 = join_state(q0, jnp.zeros_like(q0))
    amp = jnp.asarray(AMPLITUDE)
    ctrls = controllers(plant)
    taus = (0.0, tau)
    arrays, rms_rows, figures, rows = {}, [], [], []

    counter = iter(range(1, 100))

    def run(ctrl, ref, t1, delay, tol=rtol, start=x0):
        t = time.perf_counter()
        if isinstance(ctrl, DelayedComputedTorque) and delay > 0:
            # eq. (20) leaves a22 t (q'(t) - q'(t - tau)) in the plant: a neutral-like loop in
            # which every velocity jump recurs, nearly undamped, one delay later. Resolving each
            # echo to rtol 1e-6 takes more than 16 000 adaptive steps in 10 s, so this loop runs
            # on the fixed-step L-stable ROS2 grid (whose damping smooths the echoes; first order)
            sim = simulate(plant, ctrl, ref, delay, t1, dt, x0=start, method="ros2")
            how = f"ROS2 dt = {dt} s"
        else:
            grid = jnp.linspace(0.0, t1, round(t1 / dt) + 1)
            sim = simulate(
                plant, ctrl, ref, delay, t1, x0=start, rtol=tol, atol=1e-3 * tol, saveat=grid,
                max_steps=16384,
            )  # fmt: skip
            how = f"Rodas4 rtol {tol:g}"
        sim = sim.raise_if_failed()
        print(
            f"  simulation {next(counter)}: {type(ctrl).__name__}, {type(ref).__name__}, "
            f"tau = {delay} s, {t1} s, {how}: {int(sim.num_steps)} steps "
            f"({time.perf_counter() - t:.1f} s)",
            file=sys.stderr,
            flush=True,
        )
        return sim

    refs = {
        "step": JointStep(q0, q0 + amp, 1.0),
        "sinusoid": JointSinusoid(q0, amp, 0.1),
    }
    results = {}
    for rname, ref in refs.items():
        for cname, ctrl in ctrls.items():
            for delay in taus:
                sim = run(ctrl, ref, t_joint, delay)
                results[rname, cname, delay] = sim
                key = f"{rname}/{cname}/tau={delay}"
                arrays[key + "/q"] = sim.q
                rms_rows.append([rname, cname, delay, *(float(v) for v in _rms(sim.error, amp))])
        ts = np.asarray(results[rname, cname, 0.0].ts)
        series = {f"{c}, tau = {d} s": results[rname, c, d].q for c in ctrls for d in taus}
        fig = "fig6_step.png" if rname == "step" else "fig7_sinusoid.png"
        figures.append(
            JointPanels(
                fig,
                f"{rname} responses, PID vs proposed, tau = 0 and {tau} s",
                ts=ts,
                series={k: np.asarray(v) for k, v in series.items()},
                joint_types=plant.chain.joint_types,
                reference=np.asarray(results[rname, cname, 0.0].q_ref),
            )
        )
        arrays[f"{rname}/ts"] = ts

    # Fig. 5: joint trajectories along the Cartesian loop (stand-in for Fig. 4's path)
    path = LoopPath(plant.chain.end_effector(q0), period=t_path)
    cart = TabulatedReference.from_path(plant.chain, path, t_path, q0, knots=int(t_path * 10) + 1)
    path_runs = {f"{c}, tau = {tau} s": run(ctrls[c], cart, t_path, tau) for c in ctrls}
    path_runs["PID, tau = 0.0 s"] = run(ctrls["PID"], cart, t_path, 0.0)
    any_run = next(iter(path_runs.values()))
    figures.append(
        JointPanels(
            "fig5_joint_trajectories.png",
            "Joint trajectories along the Cartesian loop",
            ts=np.asarray(any_run.ts),
            series={k: np.asarray(s.q) for k, s in path_runs.items()},
            joint_types=plant.chain.joint_types,
            reference=np.asarray(any_run.q_ref),
        )
    )
    ee_error = eqx.filter_jit(
        jax.vmap(lambda q, t: jnp.linalg.norm(plant.chain.end_effector(q) - path(t)))
    )
    for label, sim in path_runs.items():
        arrays[f"cartesian/{label}/q"] = sim.q
        err = float(jnp.max(ee_error(sim.q, sim.ts)))
        rows.append(Row(f"Cartesian loop, {label}: max end-effector error", None, err, "m"))

    # Fig. 8: regulation from an offset, controlled (PID) vs uncontrolled (u = 0)
    hold = JointStep(q0, q0, 0.0)
    x_start = join_state(q0 + amp, jnp.zeros_like(q0))
    off = DelayedPD(jnp.zeros(plant.n), jnp.zeros(plant.n))
    reg = {
        f"PID, tau = {tau} s": run(ctrls["PID"], hold, t_joint, tau, start=x_start),
        "uncontrolled (u = 0)": run(off, hold, t_joint, tau, start=x_start),
    }
    norms = {k: jnp.sum((s.x - x0) ** 2, axis=1) for k, s in reg.items()}
    figures.append(
        Curves(
            "fig8_state_norm.png",
            "Squared norm of the state deviation, controlled vs uncontrolled",
            x=np.asarray(reg[f"PID, tau = {tau} s"].ts),
            series={k: np.asarray(v) for k, v in norms.items()},
            xlabel="t [s]",
            ylabel="||x(t) - x0||^2",
            logy=True,
        )
    )
    for k, v in norms.items():
        rows.append(Row(f"||x - x0||^2 at t = {t_joint} s, {k}", None, float(v[-1]), "m^2, rad^2"))

    if check_tolerance:
        coarse = results["step", "PID", tau]
        fine = run(ctrls["PID"], refs["step"], t_joint, tau, tol=rtol / 10)
        diff = float(jnp.max(jnp.abs(fine.q - coarse.q) / amp))
        rows.append(
            Row(
                f"step, PID, tau = {tau} s: max |q(rtol) - q(rtol/10)| / amplitude, rtol = {rtol}",
                None,
                diff,
                "1",
                note="adaptive Rodas4 (L-stable) at the paper's stiff actuators",
            )
        )

    rms = {(r[0], r[1], r[2]): np.asarray(r[3:]) for r in rms_rows}
    pid_name, ct_name = list(ctrls)
    findings = []
    for rname in refs:
        p0, p1 = rms[rname, pid_name, 0.0].mean(), rms[rname, pid_name, tau].mean()
        c0, c1 = rms[rname, ct_name, 0.0].mean(), rms[rname, ct_name, tau].mean()
        verdict = "holds" if c1 < p1 and c1 <= 1.1 * c0 else "does not hold"
        findings.append(
            f"{rname}: mean normalised RMS error, PID {p0:.3g} (tau = 0) -> {p1:.3g} "
            f"(tau = {tau} s); proposed {c0:.3g} -> {c1:.3g}. The paper's claim (the proposed "
            f"controller removes the delay's effect, PID does not) {verdict} in this simulation."
        )
    findings.append(
        "Why the proposed law fails with any delay: eq. (20) cancels the actuator's velocity "
        "term a22 t q' (|a22| ~ 1e5-4e7 1/s) with the delayed velocity q'(t - tau). What remains "
        "in the plant, a22 t (q'(t) - q'(t - tau)), is a velocity feedback of that size that holds "
        "q'(t) close to q'(t - tau), so the joints can barely accelerate. PID acts through the "
        "motor's own back-EMF damping and only loses phase to the delay."
    )
    return Section(
        key="simulation",
        title="Simulation: the delayed closed loop (Figs. 5-8)",
        text=(
            f"Paper plant (Tables 1-2), initial state at rest at q0 with a constant history, "
            "latency tau in the measured q and q'. Adaptive Rodas4 (L-stable Rosenbrock, order 4) "
            f"at rtol {rtol} (atol {1e-3 * rtol:g}), stepping onto the step's jump and its echoes "
            f"t_j + k tau, output every {dt} s; the delayed computed-torque loop (tau > 0) on "
            f"fixed-step ROS2 at dt = {dt} s instead, since its velocity jumps recur undamped "
            "every delay (a neutral-like loop that would take over 16 000 adaptive steps). "
            "Controllers, both with a 5 rad/s bandwidth without delay: PID on voltages with "
            "Kp = 5 N_v C_E, Ki = 5 Kp / 4, Kv = 0; the proposed delayed computed torque (eq. 17 "
            "through eq. 20, exact model) with Kp = 25 1/s^2, Kv = 10 1/s. Table 4's gains are not "
            "used: read in SI units they give joint time constants of 1e3-1e5 s (see Gains). "
            "References: a step at t = 1 s and a 0.1 Hz sinusoid of 10 mm (prismatic) / 0.1 rad "
            "(revolute) around q0; a smooth closed Cartesian loop (30, 20, 10 mm; stand-in for "
            "Fig. 4, whose data the paper does not give) mapped to joints by inverse kinematics. "
            "Errors are normalised by the reference amplitude."
        ),
        rows=rows,
        tables=[
            Table(
                "Normalised RMS tracking error per joint",
                ["reference", "controller", "tau [s]", *[f"q{i + 1}" for i in range(plant.n)]],
                rms_rows,
            )
        ],
        figures=figures,
        findings=findings,
        arrays={"simulation.npz": {k: np.asarray(v) for k, v in arrays.items()}},
    )
