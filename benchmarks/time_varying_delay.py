"""Time-varying delays: the paper's closed loop, adaptive Rodas4, constant delay vs sample-and-hold
vs piecewise-constant random jitter, at the same tolerance, in one process (issue 20 item 2).

Problem ``paper``: ``_problems.paper_loop()`` (PID, 15 states, step reference at t = 1 s, stiff
actuators, poles near -1e5 .. -4e7 1/s), ``solve_dde`` adaptive at rtol 1e-6, atol 1e-9 (the
defaults), over ``T`` seconds (default 5):

- ``constant``: ``tau = 0.2`` (a float), and the same as ``ConstantDelay(0.2)``;
- ``sample-and-hold``: ``SampleAndHold(tau0, h)``, ``tau(t) = tau0 + (t mod h)``, with
  ``tau0 = 0.2 - h / 2`` (the same mean delay), for a 5 Hz and a 20 Hz controller;
- ``jitter``: ``PiecewiseConstantDelay.random_jitter(0.18, 0.04, period, T, seed=0)``, a packet
  delay redrawn every ``period`` (1 s and 0.25 s), its switching times propagated
  ``propagation_levels = 4`` times (Rodas4's order: beyond that a jump is below the method's
  order for the non-stiff part; unbounded propagation of every switching time through ~100
  delays would exceed any step budget).

Problem ``linear``: the 10-state linear DDE of the other benchmarks (``_common.linear_system``,
non-stiff), T = 20, constant ``tau = 1`` against ``SmoothDelay(1, 0.2, 1)``,
``SampleAndHold(0.9, 0.2)`` and jitter ``random_jitter(0.9, 0.2, 2.0, 20, seed=0)``: the cost of
the time-varying machinery itself where a jump does not start a stiff transient.

Measured: best wall time of repeats after the compile (the cases timed in turn, round after
round), accepted and rejected steps, time per
step, and the ratio to the constant delay (goal: a time-varying simulation at most 1.5x a
constant-delay one). The time is dominated by the number of steps: every jump of the delay
(a sample time, a switching time) ends a step and restarts the controller at the left limit.

    python benchmarks/time_varying_delay.py [--quick] [--t1 5] [--repeats 5] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import time

import _common as c
import _problems as p
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
from jaxdelay.solver.delays import breakpoint_schedule

TAU = 0.2
GOAL = 1.5


def paper_cases(t1: float):
    """``(name, tau)`` pairs: the constant delay first (the baseline), then the typed delays."""
    out = [("constant float 0.2", TAU), ("ConstantDelay(0.2)", jd.ConstantDelay(TAU))]
    for h in (0.2, 0.05):
        out.append((f"SampleAndHold(h={h:g})", jd.SampleAndHold(TAU - h / 2, h)))
    for period in (1.0, 0.25):
        jitter = jd.PiecewiseConstantDelay.random_jitter(
            0.18, 0.04, period, t1, seed=0, propagation_levels=4
        )
        out.append((f"jitter(period={period:g})", jitter))
    return out


def linear_cases(t1: float):
    """The linear problem's delays, the constant ``tau = 1`` first."""
    return [
        ("constant float 1.0", 1.0),
        ("SmoothDelay(1, 0.2, 1)", jd.SmoothDelay(1.0, 0.2, 1.0)),
        ("SampleAndHold(0.9, h=0.2)", jd.SampleAndHold(0.9, 0.2)),
        (
            "jitter(period=2)",
            jd.PiecewiseConstantDelay.random_jitter(
                0.9, 0.2, 2.0, t1, seed=0, propagation_levels=4
            ),
        ),
    ]


def measure(problem, vf, y0, jumps, cases, t1, repeats, max_steps, positions):
    """One row per case: best time after the compile, steps, ratio to the first case.

    Every case is compiled first; then ``repeats`` rounds time each case once, in turn, so that
    a change of the shared machine's load hits every case alike (best of the rounds).
    """
    runs, firsts, sols = [], [], []
    for name, tau in cases:

        def run(tau=tau):
            return c.block(jd.solve_dde(vf, y0, tau, t1, jump_times=jumps, max_steps=max_steps))

        start = time.perf_counter()
        sols.append(run())
        firsts.append(time.perf_counter() - start)
        runs.append(run)
        print(f"{problem} {name}: compiled and ran in {firsts[-1]:.1f} s", flush=True)
    best = list(firsts)
    for _ in range(repeats):
        for i, run in enumerate(runs):
            best[i] = min(best[i], c.best_time(run, 1))
    rows, base = [], None
    for (name, tau), sol, first, seconds in zip(cases, sols, firsts, best):
        n_bp = None
        if isinstance(tau, jd.AbstractDelay) and not isinstance(tau, jd.ConstantDelay):
            n_bp = int(breakpoint_schedule(tau, 0.0, t1, np.asarray(jumps), max_steps)[0].size)
        steps = int(sol.num_steps)
        x_end = np.asarray(sol.xs[-1])[positions]
        if base is None:
            base = dict(seconds=seconds, steps=steps, x_end=x_end)
        rows.append(
            dict(
                problem=problem,
                case=name,
                seconds=seconds,
                compile_seconds=max(first - seconds, 0.0),
                steps=steps,
                rejected=int(sol.num_rejected),
                us_per_step=1e6 * seconds / max(steps, 1),
                breakpoints=n_bp,
                ratio=seconds / base["seconds"],
                step_ratio=steps / base["steps"],
                meets_goal=seconds / base["seconds"] <= GOAL,
                # how far the delay's variation moves the final state (max abs)
                end_shift=float(np.max(np.abs(x_end - base["x_end"]))),
                result=jd.RESULTS.describe(int(sol.result)),
            )
        )
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--t1", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--max-steps", type=int, default=32768)
    parser.add_argument("--problems", default="paper,linear", help="comma-separated subset")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    t1 = 2.0 if args.quick else args.t1
    repeats = 1 if args.quick else args.repeats
    loop, y0 = p.paper_loop()
    jumps = loop.reference.jump_times()
    load_before = os.getloadavg()

    problems = args.problems.split(",")
    rows = []
    if "paper" in problems:
        rows += measure(
            "paper", loop, y0, jumps, paper_cases(t1), t1, repeats, args.max_steps, slice(0, 10, 2)
        )
    a0, a1 = c.linear_system()
    A0, A1 = jnp.asarray(a0), jnp.asarray(a1)

    def linear(t, x, xd, args):
        return A0 @ x + A1 @ xd

    t1_lin = 20.0
    rows += [] if "linear" not in problems else measure(
        "linear", linear, jnp.asarray(c.linear_x0()), [], linear_cases(t1_lin), t1_lin,
        max(repeats, 10), args.max_steps, slice(None),
    )  # fmt: skip
    load_after = os.getloadavg()
    c.print_table(
        [
            "problem",
            "case",
            "seconds",
            "steps",
            "rejected",
            "us/step",
            "bps",
            "steps/const",
            "ratio",
            "<=1.5",
        ],  # fmt: skip
        [
            [
                r["problem"],
                r["case"],
                r["seconds"],
                r["steps"],
                r["rejected"],
                r["us_per_step"],
                "-" if r["breakpoints"] is None else r["breakpoints"],
                r["step_ratio"],
                r["ratio"],
                r["meets_goal"],
            ]
            for r in rows
        ],  # fmt: skip
        title=f"adaptive Rodas4, rtol 1e-6; paper T = {t1:g} s (load {load_before[0]:.1f})",
    )
    path = c.write_json(
        "time_varying_delay",
        dict(
            t1=t1,
            rtol=1e-6,
            atol=1e-9,
            repeats=repeats,
            goal_ratio=GOAL,
            load_average_before=load_before,
            load_average_after=load_after,
            rows=rows,
        ),
        args.out,
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
