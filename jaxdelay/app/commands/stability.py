"""``jaxdelay stability``: the configured robot (``[robot]``, the paper's by default) linearised
under the delayed PD (eq. 19 gains), the PID and the delayed computed torque at rest on ``q0``,
analysed at ``problem.tau`` (:func:`jaxdelay.paper.model_stability_section.model_stability_section`
computes the section; this module checks the input and writes the report)."""

from __future__ import annotations

from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import Config
from jaxdelay.app.report import Report, robot_preamble
from jaxdelay.io import check_output_dir
from jaxdelay.paper.model_stability_section import CONTROLLERS, model_stability_section


def run(config: Config, out, controllers=None, n_taus: int = 48) -> Report:
    """Analyse and write ``out/report.md``, ``report.json`` and ``figures/``."""
    if controllers is not None:
        bad = [c for c in controllers if c not in CONTROLLERS]
        if bad:
            raise ValueError(f"--controller must be one of {list(CONTROLLERS)}; got {bad[0]}")
    problem = Problem.of(config)
    check_output_dir(out)
    paper = problem.robot.name == "paper"
    section = model_stability_section(
        problem.robot.plant,
        problem.robot.q0,
        tau=config.problem.tau,
        controllers=controllers,
        n_taus=n_taus,
        N=config.objective.N,
        amplitude=problem.robot.amplitude,
        omega0=config.problem.omega0,
        # the paper's learned PD joins the FTS table, and its text cites the paper, on the
        # paper's robot only
        **({} if paper else {"learned_gains": None, "robot": problem.robot.name}),
        joint_names=problem.robot.joint_names,
    )
    report = Report(
        f"jaxdelay stability report ({problem.robot.name})",
        preamble=robot_preamble(problem.robot, tau=config.problem.tau),
    )
    report.add(section)
    report.write(out)
    return report
