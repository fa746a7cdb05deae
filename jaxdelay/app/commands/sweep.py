"""``jaxdelay sweep``: the baseline gains of the ``[controller]`` law (eq. (19), the law's
formula, or ``[gains]``) and the learned ones over a grid of delays, their critical delays, a
(Kp, Kv) stability map and optionally gains re-optimised per delay.
compute -> summarise -> render."""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import numpy as np

from jaxdelay.app import plotting
from jaxdelay.app.commands.common import (
    LEARNED,
    Problem,
    check_memory,
    chunked_sweep,
    gain_leaves,
    json_gains,
    learned_from,
    robot_gains_table,
    slug,
    sweep_finding,
    sweep_summary,
)
from jaxdelay.app.config import Config
from jaxdelay.app.report import Report, robot_preamble
from jaxdelay.app.run_directory import RunDir, log, releasing
from jaxdelay.control import AbstractController
from jaxdelay.design.sweep import critical_delays, gain_map, reoptimize_per_delay
from jaxdelay.document import Section


@dataclass(frozen=True, eq=False)
class Computed:
    """What ``sweep`` computed. ``sweeps[name]``: every metric at every delay of ``taus``;
    ``critical[name]`` [s]; ``gain_map``: abscissa over (map_kp, map_kv) at problem.tau;
    ``reoptimized``: the per-delay optimisation (None when sweep.reoptimize = 0)."""

    problem: Problem
    gains: dict[str, AbstractController]
    taus: np.ndarray
    sweeps: dict[str, dict]
    critical: dict[str, float]
    gain_map: np.ndarray
    reoptimized: dict | None
    reoptimized_from: str


def compute(problem: Problem, run: RunDir, gains: dict[str, AbstractController]) -> Computed:
    p, s = problem.config.problem, problem.config.sweep
    base = problem.baseline_name
    # the computed torque's gains are in 1/s^2 and 1/s: its map is in those units (unit 1)
    unit = 1.0 if problem.kind == "computed_torque" else None
    taus = np.linspace(s.tau_min, s.tau_max, s.num)
    design = problem.design(p.reference, t1=s.t1, dt=s.dt, max_delay=max(float(taus.max()), p.tau))
    log(f"sweeping {len(taus)} delays in [{s.tau_min}, {s.tau_max}] s on "
        f"{len(jax.devices())} device(s)")  # fmt: skip
    sweeps = {n: chunked_sweep(run, design, g, taus, s.chunk, slug(n)) for n, g in gains.items()}
    tc = run.stage(
        "critical_delays", lambda: {"tau_c": critical_delays(design, list(gains.values()))}
    )
    critical = {n: float(t) for n, t in zip(gains, tc["tau_c"])}
    gmap = run.stage(
        "gain_map",
        lambda: {"abscissa": gain_map(design, gains[base], s.map_kp, s.map_kv, p.tau,
                                      unit=unit).abscissa},
    )["abscissa"]  # fmt: skip
    start = LEARNED if LEARNED in gains else base  # warm start from the learned gains
    ro = None
    if s.reoptimize:
        rt = np.linspace(max(s.tau_min, 1e-3), s.tau_max, s.reoptimize)
        init = gains[start] if start == LEARNED else problem.start_gains(gains[base])
        o = problem.config.optimize

        def reopt():
            t = time.perf_counter()
            log(f"  re-optimising the gains at {len(rt)} delays in one vmapped optimisation")
            r = reoptimize_per_delay(design, init, rt, steps=s.reoptimize_steps,
                                     learning_rate=o.learning_rate, clip_norm=o.clip_norm,
                                     parametrization=problem.parametrization())  # fmt: skip
            return {"tau": rt, **gain_leaves(r.params),
                    "best_loss": r.best_loss, "losses": r.losses,
                    "seconds": time.perf_counter() - t}  # fmt: skip

        ro = run.stage("reoptimize", reopt)
    return Computed(problem, gains, taus, sweeps, critical, gmap, ro, start)


def summarise(c: Computed) -> dict:
    s = c.problem.config.sweep
    out = {
        "robot": c.problem.robot.name,
        "controller": {
            "kind": c.problem.kind,
            "baseline": c.problem.baseline_name,
            "description": c.problem.controller_text(),
        },
        "devices": len(jax.devices()),
        "taus": [float(c.taus[0]), float(c.taus[-1]), len(c.taus)],
        "gain_sets": {
            n: {**json_gains(g), **sweep_summary(c.taus, c.sweeps[n], c.critical[n])}
            for n, g in c.gains.items()
        },
        "gain_map": {
            "tau": c.problem.config.problem.tau,
            "kp": list(s.map_kp),
            "kv": list(s.map_kv),
            "stable_points": int(np.sum(c.gain_map < 0)),
            "points": int(c.gain_map.size),
        },
    }
    if c.reoptimized is not None:
        ro = c.reoptimized
        unit, _, _, kp_key = _kp_unit(c.problem)
        ok = np.isfinite(ro["best_loss"])
        out["reoptimize"] = {
            "tau": ro["tau"].tolist(),
            "from": c.reoptimized_from,
            kp_key: (ro["Kp"] / unit).tolist(),
            "best_loss": ro["best_loss"].tolist(),
            "seconds": float(ro["seconds"]),
            "failed_delays": ro["tau"][~ok].tolist(),
        }
    return out


def _kp_unit(problem: Problem):
    """``(unit (n,), name, axis label, metrics key)`` of the Kp the map and re-optimisation
    report: N_v C_E for the voltage laws (PD, PID), 1 for the computed torque (1/s^2)."""
    if problem.kind == "computed_torque":
        return np.ones(problem.robot.n), "Kp [1/s^2]", "Kp [1/s^2]", "Kp"
    unit = np.asarray(problem.robot.plant.motors.back_emf_gain())
    return unit, "Kp/(N_v C_E)", "Kp / (N_v C_E) [rad/s]", "Kp_over_NvCE"


def _map_words(problem: Problem) -> tuple[str, str, str]:
    """``(title line, x label, y label)`` of the (Kp, Kv) map of ``problem``'s law."""
    if problem.kind == "computed_torque":
        return ("(every joint: Kp = kp [1/s^2], Kv = kv [1/s])", "Kp [1/s^2]", "Kv [1/s]")
    fixed = ", Ki fixed at the swept set's" if problem.kind == "pid" else ""
    return (f"(every joint: Kp = kp N_v C_E, Kv = kv N_v C_E{fixed})",
            "Kp / (N_v C_E) [rad/s]", "Kv / (N_v C_E)")  # fmt: skip


def render(c: Computed, summary: dict, run: RunDir) -> tuple[Report, dict]:
    p, s = c.problem.config.problem, c.problem.config.sweep
    robot = c.problem.robot
    map_title, map_x, map_y = _map_words(c.problem)
    fig_dir = run.path / "figures"
    vl = {f"tau_c {n}": t for n, t in c.critical.items()}
    curves = [  # (series of a sweep, y label, title, file, log y, critical-delay markers)
        (lambda sw: sw["tracking"].mean(axis=1), "mean normalised ISE",
         "Tracking error against the delay", "tracking_vs_tau", True, vl),
        (lambda sw: sw["abscissa"], "spectral abscissa [1/s]",
         "Exact stability against the delay", "abscissa_vs_tau", False, vl),
        (lambda sw: sw["theorem1_horizon"], "Theorem 1 horizon [s]",
         "Theorem 1 (eq. 23) horizon", "theorem1_horizon_vs_tau", True, None),
    ]  # fmt: skip
    figs = [
        plotting.curves(c.taus, {n: series(sw) for n, sw in c.sweeps.items()}, "tau [s]", ylabel,
                        f"{robot.name}: {title}", fig_dir / f"{name}.png", logy=logy,
                        vlines=marks)
        for series, ylabel, title, name, logy, marks in curves
    ] + [
        plotting.gain_chart_plot(s.map_kp, s.map_kv, c.gain_map,
                                 f"{robot.name}: spectral abscissa over (Kp, Kv) at "
                                 f"tau = {p.tau} s\n{map_title}",
                                 fig_dir / "gain_map.png", xlabel=map_x, ylabel=map_y),
    ]  # fmt: skip
    sec = Section("sweep", f"{robot.name}: delay sweep over {len(c.taus)} delays")
    for n, m in summary["gain_sets"].items():
        sec.findings.append(sweep_finding(n, m, len(c.taus), (c.taus[0], c.taus[-1])))
    sec.tables.append(
        robot_gains_table("Swept gains per joint, also in units of N_v C_E", c.gains, robot)
    )
    g = summary["gain_map"]
    sec.findings.append(
        f"(Kp, Kv) map at tau = {g['tau']} s: {g['stable_points']} of {g['points']} grid points "
        "stable."
    )
    arrays = {
        "tau": c.taus,
        **{f"{n}/{k}": v for n, sw in c.sweeps.items() for k, v in sw.items()},
        "gain_map/abscissa": c.gain_map,
    }
    if c.reoptimized is not None:
        ro, rt = c.reoptimized, c.reoptimized["tau"]
        unit, kp_name, kp_label, _ = _kp_unit(c.problem)
        kp = ro["Kp"] / unit
        arrays.update({f"reoptimize/{k}": v for k, v in ro.items()})
        figs.append(
            plotting.curves(
                rt,
                {nm: kp[:, i] for i, nm in enumerate(robot.joint_names)},
                "tau [s]",
                f"learned {kp_label}",
                "Gains re-optimised at each delay",
                fig_dir / "reoptimized_kp.png",
                logy=True,
            )  # fmt: skip
        )
        failed = summary["reoptimize"]["failed_delays"]
        sec.findings.append(
            f"re-optimised from the {c.reoptimized_from} gains at {len(rt)} delays "
            f"({s.reoptimize_steps} adam steps each, {float(ro['seconds']):.1f} s in one call): "
            f"{kp_name} of {robot.joint_names[0]} from {kp[0, 0]:.3g} at tau = {rt[0]:.3g} s "
            f"to {kp[-1, 0]:.3g} at {rt[-1]:.3g} s."
            + (
                f" The loss was never finite at tau = {np.round(failed, 4).tolist()} s "
                "(simulation unstable at this step; rerun with a smaller sweep.dt): gains left at "
                "the start."
                if failed
                else ""
            )
        )
    sec.figures += [str(f.relative_to(run.path)) for f in figs]
    preamble = robot_preamble(robot, tau=p.tau, controller=c.problem.controller_text())
    report = Report("jaxdelay sweep", summary=False, preamble=preamble)
    report.add(sec)
    return report, arrays


@releasing
def run(config: Config, out, restart: bool = False, force: bool = False) -> dict:
    """The command: claim ``out``, compute (resumable), summarise, render, write.
    ``restart``, ``force``: see :class:`~jaxdelay.app.run_directory.RunDir`."""
    problem = Problem.of(config)
    check_memory(problem, "sweep")  # before any work, and before the directory
    gains = {problem.baseline_name: problem.baseline()}
    if config.sweep.learned:
        gains[LEARNED] = learned_from(config.sweep.learned, problem.robot.n, problem)
    if config.sweep.reoptimize and LEARNED not in gains:
        problem.check_start()  # the re-optimisation starts from the given gains
    run_dir = RunDir(out, "sweep", config, restart=restart, force=force)
    computed = compute(problem, run_dir, gains)
    summary = summarise(computed)
    report, arrays = render(computed, summary, run_dir)
    run_dir.finish(summary, arrays, report)
    return summary
