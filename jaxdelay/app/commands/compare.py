"""``jaxdelay compare``: the gains of the ``[controller]`` law learned at ``problem.tau`` on
``problem.reference`` against the baseline's (eq. (19), the law's formula, or ``[gains]``) on
every metric, on each of ``compare.references`` and over a delay sweep. With a range or set of
delays (``problem.tau = [lo, hi]``, ``problem.taus``) the gains are learned over all of them and
the report adds each set's exact certificate on ``[0, hi]`` and its worst-case tracking on the
training reference; the evaluations are at ``hi``.
compute -> summarise -> render."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from jaxdelay.app import plotting
from jaxdelay.app.commands.common import (
    LEARNED,
    LOOP_WIDE,
    PER_JOINT,
    Problem,
    check_memory,
    chunked_sweep,
    evaluate,
    json_gains,
    learn_stage,
    loop_table,
    optimizer_summary,
    per_joint_table,
    robot_gains_table,
    robust_finding,
    robust_stage,
    robust_summary,
    robust_table,
    slug,
    step_check,
    sweep_summary,
    training_finding,
    unflatten_by_name,
)
from jaxdelay.app.config import Config
from jaxdelay.app.report import Report, delay_text, robot_preamble
from jaxdelay.app.run_directory import RunDir, log, releasing
from jaxdelay.control import AbstractController
from jaxdelay.design import DesignProblem
from jaxdelay.design.sweep import critical_delays
from jaxdelay.document import Section
from jaxdelay.paper.fts_table import design_loops, fts_comparison
from jaxdelay.paper.references import HORIZON


@dataclass(frozen=True, eq=False)
class Computed:
    """What ``compare`` computed: ``evaluations[reference][gain set]`` every metric with the
    trajectories; ``sweeps[gain set]`` every metric at every delay of ``taus``; ``critical``."""

    problem: Problem
    train: DesignProblem
    gains: dict[str, AbstractController]
    learned: dict
    evaluations: dict[str, dict[str, dict]]
    taus: np.ndarray
    sweeps: dict[str, dict]
    critical: dict[str, float]
    robust: dict | None = None


def compute(problem: Problem, run: RunDir) -> Computed:
    p, c = problem.config.problem, problem.config.compare
    train = problem.design(p.reference, max_delay=max(p.tau_max, c.sweep_tau_max))
    # the sweeps and critical delays read the loop at one delay (tau_max) of a robust design
    one = problem.design(p.reference, max_delay=max(p.tau_max, c.sweep_tau_max), robust=False)
    formula = problem.baseline()
    # the start's stability check reads the compiled evaluation on the training reference
    # (run below anyway) when it is one of compare.references
    check = None
    if p.reference in c.references:
        ev = problem.design(p.reference, t1=HORIZON[p.reference], dt=p.eval_dt, robust=False)
        check = (ev, p.eval_dt)
    learned = learn_stage(run, problem, train, formula, evaluation=check)
    gains = {problem.baseline_name: formula, LEARNED: problem.from_stage(learned)}
    evaluations = {}
    for ref in c.references:
        design = problem.design(ref, t1=HORIZON[ref], dt=p.eval_dt, robust=False)  # at tau_max

        def evaluate_on(design=design, ref=ref):
            t = time.perf_counter()
            out = evaluate(design, gains, p.eval_dt)
            log(f"  evaluated {ref} ({HORIZON[ref]} s at dt = {p.eval_dt} s, "
                f"{time.perf_counter() - t:.1f} s)")  # fmt: skip
            return out

        ev = run.stage(f"evaluate_{slug(ref)}", evaluate_on)
        evaluations[ref] = unflatten_by_name(ev, gains)
    taus = np.linspace(0.0, c.sweep_tau_max, c.sweep_num)
    sweeps = {n: chunked_sweep(run, one, g, taus, len(taus), slug(n)) for n, g in gains.items()}
    tc = run.stage("critical_delays", lambda: {"tau_c": critical_delays(one, list(gains.values()))})
    critical = {n: float(t) for n, t in zip(gains, tc["tau_c"])}
    robust = robust_summary(robust_stage(run, problem, p.reference, gains), gains, p.tau_max)
    return Computed(problem, one, gains, learned, evaluations, taus, sweeps, critical, robust)


def tracking_ratio(c: Computed) -> dict[str, float]:
    """Mean tracking error, learned / baseline (eq. (19), formula or given), per reference."""
    base = c.problem.baseline_name
    return {
        ref: float(np.mean(d[LEARNED]["tracking"]) / np.mean(d[base]["tracking"]))
        for ref, d in c.evaluations.items()
    }


def summarise(c: Computed) -> dict:
    p = c.problem.config.problem
    return {
        "robot": c.problem.robot.name,
        "tau": p.tau,
        "trained_on": p.reference,
        "controller": {
            "kind": c.problem.kind,
            "baseline": c.problem.baseline_name,
            "description": c.problem.controller_text(),
        },
        "gains": {s: json_gains(g) for s, g in c.gains.items()},
        "optimizer": optimizer_summary(c.learned),
        "references": {
            ref: {
                s: {k: np.asarray(m[k]).tolist() for k in (*PER_JOINT, *LOOP_WIDE, "failed")}
                for s, m in d.items()
            }
            for ref, d in c.evaluations.items()
        },
        "critical_delay": dict(c.critical),
        "delay_sweep": {s: sweep_summary(c.taus, c.sweeps[s], c.critical[s]) for s in c.gains},
        "tracking_ratio_learned_over_formula": tracking_ratio(c),
        **({"robust": c.robust} if c.robust is not None else {}),
    }


def render(c: Computed, summary: dict, run: RunDir) -> tuple[Report, dict]:
    p = c.problem.config.problem
    robot = c.problem.robot
    trained = p.reference
    names = list(c.gains)
    ev_by_ref = c.evaluations
    fig_dir = run.path / "figures"
    figs = [
        plotting.grouped_bars(
            list(ev_by_ref),
            {s: [np.mean(ev_by_ref[r][s]["tracking"]) for r in ev_by_ref] for s in names},
            "mean normalised ISE",
            f"{robot.name}: tracking error per reference at tau = {p.tau_max:g} s (trained on "
            f"{trained})",
            fig_dir / "tracking_per_reference.png",
        )
    ]
    if trained in ev_by_ref:
        figs.append(
            plotting.grouped_bars(
                list(robot.joint_names),
                {s: ev_by_ref[trained][s]["tracking"] for s in names},
                "normalised ISE",
                f"Per-joint tracking error on the training reference ({trained})",
                fig_dir / "tracking_per_joint.png",
            )  # fmt: skip
        )
    base = c.problem.baseline_name
    for ref, d in ev_by_ref.items():
        first = d[base]
        figs.append(
            plotting.joint_panels(
                first["ts"],
                {s: m["q"] for s, m in d.items()},
                robot.plant.chain.joint_types,
                f"{robot.name}: {ref} at tau = {p.tau_max:g} s",
                fig_dir / f"response_{slug(ref)}.png",
                reference=first["q_ref"],
                joint_names=robot.joint_names,
            )  # fmt: skip
        )
    figs.append(
        plotting.curves(
            c.taus,
            {
                f"{s} (tau_c {delay_text(c.critical[s], 3)})": c.sweeps[s]["tracking"].mean(axis=1)
                for s in names
            },
            "tau [s]",
            "mean normalised ISE",
            f"Robustness to the delay ({trained})",
            fig_dir / "tracking_vs_tau.png",
            logy=True,
            vlines={f"tau_c {s}": c.critical[s] for s in names},
        )  # fmt: skip
    )

    sec = Section("compare", f"{robot.name}: learned vs {base} gains at tau = {p.tau_max:g} s")
    sec.findings.append(
        training_finding(summary["optimizer"], trained)
        + step_check(c.problem.config, c.train, ev_by_ref.get(trained, {}).get(LEARNED), trained)
    )
    sec.tables.append(
        robot_gains_table("Gains per joint, also in units of N_v C_E", c.gains, robot)
    )
    ratio = summary["tracking_ratio_learned_over_formula"]
    better = [r for r, v in ratio.items() if v < 1]
    sec.findings.append(
        f"Mean tracking error, learned / {base}: "
        + ", ".join(f"{r} {v:.3g}" for r, v in ratio.items())
        + f" -- the learned gains track better on {len(better)} of {len(ratio)} references."
    )
    first_ref = ev_by_ref[next(iter(ev_by_ref))]
    sec.findings.append(
        "Stability of the linearised loop: spectral abscissa "
        + ", ".join(f"{s} {float(first_ref[s]['abscissa']):.3g} 1/s" for s in names)
        + "; critical delay "
        + ", ".join(f"{s} {delay_text(c.critical[s])}" for s in names)
        + "."
    )
    for ref, d in ev_by_ref.items():
        sec.tables.append(
            per_joint_table(
                f"{ref} ({'trained' if ref == trained else 'not trained on'}): per-joint metrics",
                d,
                robot.joint_names,
            )
        )
    if c.robust is not None:
        what = f"tau in {p.tau_text()} (training: {p.aggregation_term().describe()})"
        sec.findings.append(robust_finding(c.robust, what))
        sec.tables.append(robust_table(c.robust, what))
    sec.tables.append(loop_table(first_ref, robot, critical=c.critical, tau=p.tau_max))
    fts_tab, fts_fig, fts_notes, summary["fts"] = fts_comparison(
        design_loops(c.train, c.gains),
        p.tau_max,
        "fts_growth.png",
        amplitude=robot.amplitude,
        joint_names=None if robot.name == "paper" else robot.joint_names,
    )
    sec.tables.append(fts_tab)
    sec.findings += fts_notes
    sec.figures += [str(f.relative_to(run.path)) for f in figs] + [fts_fig]
    preamble = robot_preamble(robot, tau=p.tau_max, controller=c.problem.controller_text())
    if p.robust:
        preamble += (
            f" Trained over the delays tau in {p.tau_text()} ({p.aggregation_term().describe()})."
        )
    report = Report("jaxdelay compare", summary=False, preamble=preamble)
    report.add(sec)
    arrays = {
        "tau": c.taus,
        "losses": c.learned["losses"],
        **{f"sweep/{s}/{k}": v for s, sw in c.sweeps.items() for k, v in sw.items()},
        **{
            f"{ref}/{s}/{k}": v
            for ref, d in ev_by_ref.items()
            for s, m in d.items()
            for k, v in m.items()
        },  # fmt: skip
    }
    return report, arrays


@releasing
def run(config: Config, out, restart: bool = False, force: bool = False) -> dict:
    """The command: claim ``out``, compute (resumable), summarise, render, write.
    ``restart``, ``force``: see :class:`~jaxdelay.app.run_directory.RunDir`."""
    problem = Problem.of(config)
    check_memory(problem, "compare")  # before any work, and before the directory
    problem.check_start()
    run_dir = RunDir(out, "compare", config, restart=restart, force=force)
    computed = compute(problem, run_dir)
    summary = summarise(computed)
    report, arrays = render(computed, summary, run_dir)
    run_dir.finish(summary, arrays, report)
    return summary
