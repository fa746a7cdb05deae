"""``jaxdelay optimize``: learn the gains of the ``[controller]`` law (the PD's Kp, Kv by default)
at ``problem.tau`` on ``problem.reference`` and compare them with the baseline's (eq. (19), the
law's formula, or ``[gains]``) on that reference, critical delays and delay margins included.
With a range or set of delays (``problem.tau = [lo, hi]``, ``problem.taus``) the gains are learned
over all of them (a robust design) and the report adds each gain set's exact certificate on
``[0, hi]`` and its worst-case tracking over the set; the per-joint tables are at ``hi``.
compute -> summarise -> render."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxdelay.app import plotting
from jaxdelay.app.commands.common import (
    LEARNED,
    Problem,
    check_memory,
    evaluate,
    json_gains,
    learn_stage,
    loop_table,
    margin_finding,
    optimizer_summary,
    per_joint_table,
    robot_gains_table,
    robust_finding,
    robust_stage,
    robust_summary,
    robust_table,
    step_check,
    training_finding,
    unflatten_by_name,
)
from jaxdelay.app.config import Config
from jaxdelay.app.report import Report, robot_preamble
from jaxdelay.app.run_directory import RunDir, releasing
from jaxdelay.control import AbstractController
from jaxdelay.design import DesignProblem
from jaxdelay.design.sweep import critical_delays
from jaxdelay.document import Section

TRAJECTORY = ("ts", "q", "q_ref")


@dataclass(frozen=True, eq=False)
class Computed:
    """What ``optimize`` computed: the gain sets by name (the baseline first), the optimisation
    stage, every metric of each gain set on the training reference at ``problem.eval_dt``, and
    each set's critical delay [s]."""

    problem: Problem
    design: DesignProblem
    gains: dict[str, AbstractController]
    learned: dict
    metrics: dict[str, dict]
    critical: dict[str, float]
    robust: dict | None = None


def compute(problem: Problem, run: RunDir) -> Computed:
    p = problem.config.problem
    train = problem.design(p.reference)  # over the delay set of a robust [problem]
    design = problem.design(p.reference, robust=False) if p.robust else train  # at tau_max
    baseline = problem.baseline()
    # the start's stability check reads the evaluation's compiled program (run below anyway)
    learned = learn_stage(run, problem, train, baseline, evaluation=(design, p.eval_dt))
    sets = {problem.baseline_name: baseline, LEARNED: problem.from_stage(learned)}
    ev = run.stage("evaluate", lambda: evaluate(design, sets, p.eval_dt))
    tc = run.stage(
        "critical_delays", lambda: {"tau_c": critical_delays(design, list(sets.values()))}
    )
    critical = {n: float(t) for n, t in zip(sets, tc["tau_c"])}
    robust = robust_summary(robust_stage(run, problem, p.reference, sets), sets, p.tau_max)
    return Computed(problem, design, sets, learned, unflatten_by_name(ev, sets), critical, robust)


def summarise(c: Computed) -> dict:
    """metrics.json: gains (also in units of N_v C_E), the optimiser, every metric by set."""
    p = c.problem.config.problem
    unit = np.asarray(c.problem.robot.plant.motors.back_emf_gain())
    out = {
        "robot": c.problem.robot.name,
        "tau": p.tau,
        **({"taus": list(p.taus)} if p.taus else {}),
        "reference": p.reference,
        "controller": {
            "kind": c.problem.kind,
            "baseline": c.problem.baseline_name,
            "description": c.problem.controller_text(),
        },
        "gains": {s: json_gains(g) for s, g in c.gains.items()},
    }
    if c.problem.kind != "computed_torque":  # voltage gains (the CT's are in 1/s^2 and 1/s)
        out["gains_over_NvCE"] = {
            s: {k: (np.asarray(v) / unit).tolist() for k, v in json_gains(g).items()}
            for s, g in c.gains.items()
        }
    return out | {
        "critical_delay": dict(c.critical),
        "delay_margin": {
            s: (t / p.tau_max - 1.0 if p.tau_max > 0 else float("inf"))
            for s, t in c.critical.items()
        },  # fmt: skip
        **({"robust": c.robust} if c.robust is not None else {}),
        "optimizer": optimizer_summary(c.learned),
        "metrics": {
            s: {k: np.asarray(v).tolist() for k, v in m.items() if k not in TRAJECTORY}
            for s, m in c.metrics.items()
        },
    }


def render(c: Computed, summary: dict, run: RunDir) -> tuple[Report, dict]:
    """The report (figures drawn into ``figures/``) and arrays.npz of a finished run."""
    p = c.problem.config.problem
    robot = c.problem.robot
    fig_dir = run.path / "figures"
    losses = c.learned["losses"]
    base = c.problem.baseline_name
    ev = c.metrics[base]
    figs = [
        plotting.curves(np.arange(1, len(losses) + 1), {"loss": losses}, "adam step", "loss",
                        f"Training loss at tau = {p.tau_text()} ({p.reference})",
                        fig_dir / "loss.png", logy=True),
        plotting.joint_panels(ev["ts"], {s: m["q"] for s, m in c.metrics.items()},
                              robot.plant.chain.joint_types,
                              f"{robot.name}: {p.reference} response at tau = {p.tau_max:g} s",
                              fig_dir / "response.png", reference=ev["q_ref"],
                              joint_names=robot.joint_names),
    ]  # fmt: skip
    sec = Section("optimize", f"{robot.name}: learned vs {base} gains at tau = {p.tau_text()}")
    sec.findings.append(
        training_finding(summary["optimizer"], p.reference)
        + step_check(c.problem.config, c.design, c.metrics[LEARNED], p.reference)
    )
    sec.findings.append(margin_finding(c.critical, c.metrics, p.tau_max, c.problem.config))
    if c.robust is not None:
        what = f"tau in {p.tau_text()} (training: {p.aggregation_term().describe()})"
        sec.findings.append(robust_finding(c.robust, what))
    sec.tables.append(
        robot_gains_table("Gains per joint, also in units of N_v C_E", c.gains, robot)
    )
    sec.tables.append(
        per_joint_table(
            f"Per-joint metrics (evaluation step {p.eval_dt} s)", c.metrics, robot.joint_names
        )  # fmt: skip
    )
    if c.robust is not None:
        sec.tables.append(robust_table(c.robust, what))
    sec.tables.append(loop_table(c.metrics, robot, critical=c.critical, tau=p.tau_max))
    sec.figures += [str(f.relative_to(run.path)) for f in figs]
    preamble = robot_preamble(robot, tau=p.tau_max, controller=c.problem.controller_text())
    if p.robust:
        preamble += (
            f" Trained over the delays tau in {p.tau_text()} ({p.aggregation_term().describe()})."
        )
    report = Report("jaxdelay optimize", summary=False, preamble=preamble)
    report.add(sec)
    arrays = {
        "losses": losses,
        **{f"{s}/{k}": v for s, m in c.metrics.items() for k, v in m.items()},
    }
    return report, arrays


@releasing
def run(config: Config, out, restart: bool = False, force: bool = False) -> dict:
    """The command: claim ``out``, compute (resumable), summarise, render, write.
    ``restart``, ``force``: see :class:`~jaxdelay.app.run_directory.RunDir`."""
    problem = Problem.of(config)  # the robot is checked before the directory is touched
    check_memory(problem, "optimize")  # before any work, and before the directory
    problem.check_start()
    run_dir = RunDir(out, "optimize", config, restart=restart, force=force)
    computed = compute(problem, run_dir)
    summary = summarise(computed)
    report, arrays = render(computed, summary, run_dir)
    run_dir.finish(summary, arrays, report)
    return summary
