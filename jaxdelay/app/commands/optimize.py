"""``jaxdelay optimize``: learn Kp, Kv at ``problem.tau`` on ``problem.reference`` and compare them
with eq. (19)'s on that reference. compute -> summarise -> render."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxdelay.app import plotting
from jaxdelay.app.commands.common import (
    FORMULA,
    LEARNED,
    Problem,
    check_memory,
    evaluate,
    gains_of,
    json_gains,
    learn_stage,
    loop_table,
    optimizer_summary,
    per_joint_table,
    robot_gains_table,
    step_check,
    training_finding,
    unflatten_by_name,
)
from jaxdelay.app.config import Config
from jaxdelay.app.report import Report, robot_preamble
from jaxdelay.app.run_directory import RunDir, releasing
from jaxdelay.control import DelayedPD
from jaxdelay.design import DesignProblem
from jaxdelay.document import Section

TRAJECTORY = ("ts", "q", "q_ref")


@dataclass(frozen=True, eq=False)
class Computed:
    """What ``optimize`` computed: the gain sets by name, the optimisation stage, and every
    metric of each gain set on the training reference at ``problem.eval_dt``."""

    problem: Problem
    design: DesignProblem
    gains: dict[str, DelayedPD]
    learned: dict
    metrics: dict[str, dict]


def compute(problem: Problem, run: RunDir) -> Computed:
    p = problem.config.problem
    design = problem.design(p.reference)
    formula = problem.formula_gains()
    # the start's stability check reads the evaluation's compiled program (run below anyway)
    learned = learn_stage(run, problem, design, formula, evaluation=(design, p.eval_dt))
    sets = {FORMULA: formula, LEARNED: gains_of(learned)}
    ev = run.stage("evaluate", lambda: evaluate(design, sets, p.eval_dt))
    return Computed(problem, design, sets, learned, unflatten_by_name(ev, sets))


def summarise(c: Computed) -> dict:
    """metrics.json: gains (also in units of N_v C_E), the optimiser, every metric by set."""
    p = c.problem.config.problem
    unit = np.asarray(c.problem.robot.plant.motors.back_emf_gain())
    return {
        "robot": c.problem.robot.name,
        "tau": p.tau,
        "reference": p.reference,
        "gains": {s: json_gains(g) for s, g in c.gains.items()},
        "gains_over_NvCE": {
            s: {k: (np.asarray(v) / unit).tolist() for k, v in json_gains(g).items()}
            for s, g in c.gains.items()
        },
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
    ev = c.metrics[FORMULA]
    figs = [
        plotting.curves(np.arange(1, len(losses) + 1), {"loss": losses}, "adam step", "loss",
                        f"Training loss at tau = {p.tau} s ({p.reference})",
                        fig_dir / "loss.png", logy=True),
        plotting.joint_panels(ev["ts"], {s: m["q"] for s, m in c.metrics.items()},
                              robot.plant.chain.joint_types,
                              f"{robot.name}: {p.reference} response at tau = {p.tau} s",
                              fig_dir / "response.png", reference=ev["q_ref"],
                              joint_names=robot.joint_names),
    ]  # fmt: skip
    sec = Section("optimize", f"{robot.name}: learned vs eq. (19) gains at tau = {p.tau} s")
    sec.findings.append(
        training_finding(summary["optimizer"], p.reference)
        + step_check(c.problem.config, c.design, c.metrics[LEARNED], p.reference)
    )
    sec.tables.append(
        robot_gains_table("Gains per joint, also in units of N_v C_E", c.gains, robot)
    )
    sec.tables.append(
        per_joint_table(
            f"Per-joint metrics (evaluation step {p.eval_dt} s)", c.metrics, robot.joint_names
        )  # fmt: skip
    )
    sec.tables.append(loop_table(c.metrics, robot))
    sec.figures += [str(f.relative_to(run.path)) for f in figs]
    report = Report("jaxdelay optimize", summary=False, preamble=robot_preamble(robot, tau=p.tau))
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
    run_dir = RunDir(out, "optimize", config, restart=restart, force=force)
    computed = compute(problem, run_dir)
    summary = summarise(computed)
    report, arrays = render(computed, summary, run_dir)
    run_dir.finish(summary, arrays, report)
    return summary
