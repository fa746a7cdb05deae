"""``jaxdelay stability``: the configured robot (``[robot]``, the paper's by default) linearised
at rest on ``q0`` under the delayed PD (eq. 19 gains), the PID and the delayed computed torque,
each built from ``[controller]`` (its gravity term, bandwidth and saturation) by
:meth:`~jaxdelay.app.commands.common.Problem.controller`, or under the ``[gains]`` of
``controller.kind`` alone; analysed at ``problem.tau``
(:func:`jaxdelay.paper.model_stability_section.model_stability_section` computes the section;
this module checks the input and writes the report)."""

from __future__ import annotations

from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import Config, ControllerConfig
from jaxdelay.app.report import Report, robot_preamble
from jaxdelay.io import check_output_dir
from jaxdelay.paper.model_stability_section import CONTROLLERS, model_stability_section
from jaxdelay.stability.spectrum import one_lapack_thread

#: the section's controller keys -> ``controller.kind``
KIND_OF = {"pd": "pd", "pid": "pid", "computed-torque": "computed_torque"}


def analysed(problem: Problem, controllers=None) -> list[str]:
    """The section's controller keys to analyse: ``controllers`` (``--controller``; a
    ``computed_torque`` spelt as in the config is accepted), else all three, or with ``[gains]``
    ``controller.kind`` alone (the gains belong to that law)."""
    given = bool(problem.config.gains.given())
    own = next(k for k, v in KIND_OF.items() if v == problem.kind)
    if controllers is None:
        return [own] if given else list(CONTROLLERS)
    names = [c.replace("_", "-") for c in controllers]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        raise ValueError(f"--controller must be one of {list(CONTROLLERS)}; got {bad[0]}")
    other = [c for c in names if c != own]
    if given and other:
        raise ValueError(
            f"--controller {other[0]}: the [gains] are those of controller.kind = "
            f"{problem.kind!r}; analyse that controller, or leave [gains] out"
        )
    return names


def run(config: Config, out, controllers=None, n_taus: int = 48) -> Report:
    """Analyse and write ``out/report.md``, ``report.json`` and ``figures/``."""
    problem = Problem.of(config)
    names = analysed(problem, controllers)
    given = problem.given_gains()
    built = {
        n: problem.controller(given if KIND_OF[n] == problem.kind else None, kind=KIND_OF[n])
        for n in names
    }
    check_output_dir(out)
    paper = problem.robot.name == "paper"
    # the default laws keep the section's own labels (the paper's cite its simulation section)
    default = config.controller == ControllerConfig() and given is None
    words = {} if default else {
        "labels": {n: problem.controller_label(c, KIND_OF[n]) for n, c in built.items()},
        "descriptions": {n: problem.controller_text(c, KIND_OF[n]) for n, c in built.items()},
    }  # fmt: skip
    # one BLAS thread: every call of the section blocks until its result is on the host, and its
    # eigenproblems are small (150-650 states); OpenBLAS's thread per core made each of them
    # about 5x dearer in CPU time on the shared 2-core machine (a 6-DOF PID loop's abscissa:
    # 200 ms instead of 42 ms), and the report changes by rounding only (3e-15)
    with one_lapack_thread():
        section = model_stability_section(
            problem.robot.plant,
            problem.robot.q0,
            tau=config.problem.tau,
            controllers=names,
            n_taus=n_taus,
            N=config.objective.N,
            amplitude=problem.robot.amplitude,
            omega0=config.problem.omega0,
            # the paper's learned PD joins the FTS table, and its text cites the paper, on the
            # paper's robot only
            **({} if paper else {"learned_gains": None, "robot": problem.robot.name}),
            joint_names=problem.robot.joint_names,
            built=built,
            **words,
        )
    lines = [problem.controller_text(c, KIND_OF[n]) for n, c in built.items()]
    text = lines[0] if len(lines) == 1 else " ".join(f"[{n}] {t}" for n, t in zip(built, lines))
    report = Report(
        f"jaxdelay stability report ({problem.robot.name})",
        preamble=robot_preamble(problem.robot, tau=config.problem.tau, controller=text),
    )
    report.add(section)
    report.write(out)
    return report
