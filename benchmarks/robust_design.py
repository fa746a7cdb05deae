"""Robust design over 16 delays against one single-delay design, in one process (issue 20,
goal: the robust optimisation at most 4x the single-delay one).

Problem: the delayed PD of eq. (18) on the paper's robot, step of ``experiments/compare.toml``
(2 s at dt = 4 ms, "ros2-frozen"), tracking loss. Single: at tau = 0.2 s. Robust: over
``DelayRange(0.05, 0.3, 16)`` (Gauss-Lobatto nodes; the per-delay losses vmapped in one compiled
program) with the smooth worst case (temperature 5e-4) and the delay-margin hinge at 0.3 s
(``experiments/robust_delay.toml``'s objective). Both start from Kp = 2 N_v C_E, Kv = 0.05 Kp
and take ``--steps`` adam steps (no early stop, so the two do the same number of steps):

* first: :func:`jaxdelay.design.learn` including its compile (what a user waits for);
* again: a second ``learn`` of the same structure (the compiled step reused): the steady cost;
* per step: ``again / steps``; the ratio robust / single of each, against the goal 4.

The single run goes first, then the robust one, then both again (the load of a shared machine
changes over minutes; ``uptime`` is recorded before and after).

    python benchmarks/robust_design.py [--steps 30] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import time

import _common as c

from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import resolve
from jaxdelay.design import DelayRange, DesignProblem, SmoothWorstCase, learn

GOAL = 4.0


def designs():
    config = resolve(None, [("objective", "delay_margin", 0.1)])
    problem = Problem.of(config)
    single = problem.design("step")  # tau = 0.2 s
    robust = DesignProblem(
        single.plant, single.reference, DelayRange(0.05, 0.3, 16), single.t1, single.dt,
        single.terms, N=single.N, aggregation=SmoothWorstCase(5e-4),
    )  # fmt: skip
    unit = problem.robot.plant.motors.back_emf_gain()
    start = problem.controller({"Kp": 2.0 * unit, "Kv": 0.1 * unit})
    return single, robust, start


def one(design, start, steps):
    t = time.perf_counter()
    res = learn(design, start, max_steps=steps, patience=10 * steps, rtol=0.0,
                learning_rate=0.3)  # fmt: skip
    c.block(res.params.Kp)
    return time.perf_counter() - t, res


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    load_before = os.getloadavg()
    single, robust, start = designs()
    runs = {}
    for name, design in (("single", single), ("robust", robust)):
        first, res = one(design, start, args.steps)
        runs[name] = {"first_s": first, "steps": int(res.steps), "best_loss": float(res.best_loss)}
    for name, design in (("single", single), ("robust", robust)):
        again, res = one(design, start, args.steps)
        runs[name] |= {"again_s": again, "per_step_s": again / max(int(res.steps), 1)}
    load_after = os.getloadavg()
    ratio_first = runs["robust"]["first_s"] / runs["single"]["first_s"]
    ratio_again = runs["robust"]["again_s"] / runs["single"]["again_s"]
    rows = [
        [name, r["steps"], r["first_s"], r["again_s"], r["per_step_s"], r["best_loss"]]
        for name, r in runs.items()
    ]
    c.print_table(
        ["optimisation", "steps", "first s (incl. compile)", "again s", "s per step", "best loss"],
        rows,
        title=f"Robust (16 delays) vs single-delay optimisation, load {load_before[0]:.1f} -> "
        f"{load_after[0]:.1f}",
    )
    print(f"ratio robust / single: first {ratio_first:.2f}x, again {ratio_again:.2f}x "
          f"(goal <= {GOAL:g}x)")  # fmt: skip
    path = c.write_json(
        "robust_design",
        {
            "steps": args.steps,
            "delays": robust.delays.n,
            "runs": runs,
            "ratio_first": ratio_first,
            "ratio_again": ratio_again,
            "goal": GOAL,
            "meets_goal": bool(max(ratio_first, ratio_again) <= GOAL),
            "load_before": load_before,
            "load_after": load_after,
            "cpus": os.cpu_count(),
        },
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
