"""The adaptive solver of this checkout against the one of another git revision, in one process.

For a change inside ``jaxdelay/solver/`` that must not slow the common case (issue 9: the
delayed-state history read from every accepted step instead of a ring buffer of the last
``history_steps`` steps): ``git archive REV jaxdelay/solver`` is unpacked into a temporary
package, so both solvers run on the same loop objects, in the same process, alternately.

Problems (all at tau = 0.2 s, constant history, each timed after its compile, best of repeats):

* ``pid``: the paper PID loop of ``_problems.paper_loop`` (15 states), 20 s, the default rtol
  1e-6, 201 output times (what ``compile_times.py`` and a first ``jd.simulate`` run);
* ``pd``: the paper plant under ``DelayedPD(5 N_v C_E, 0.5 N_v C_E)``, step of the paper's
  amplitudes at t = 0.1 s, 6 s, rtol 1e-6;
* ``pd_vmap``: the same over 4 delays in one ``vmap`` (as ``tests/test_adaptive_stability.py``);
* ``pid_grad``: ``jax.grad`` of the tracking loss w.r.t. a scale of Kp, PID loop over 5 s.

For each problem: compile and run time per revision, the run-time ratio (this checkout / REV),
accepted steps, the result codes (``RESULTS``; a lane that hit ``max_steps = 16`` makes the
output difference meaningless) and the largest difference of the outputs. Run from the repository
root:

    python benchmarks/adaptive_revisions.py [--baseline REV] [--repeats N] [--only NAME ...]

Writes ``results/adaptive_revisions.json`` and prints a table with the load average.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import _common as c
import _problems as p
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
from jaxdelay.control import DelayedPD
from jaxdelay.loop.closed_loop import ClosedLoop, rest_state

ROOT = Path(__file__).resolve().parents[1]
TAU = 0.2
PROBLEMS = ("pid", "pd", "pd_vmap", "pid_grad")


def baseline_solver(rev: str):
    """The ``jaxdelay.solver`` package of git revision ``rev``, imported as ``baseline_solver``
    (its relative imports stay inside it; ``jaxdelay.validate`` is this checkout's)."""
    tmp = Path(tempfile.mkdtemp(prefix="jaxdelay_baseline_"))
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "jaxdelay/solver"],
        capture_output=True, check=True,
    ).stdout  # fmt: skip
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(tmp, filter="data")
    (tmp / "jaxdelay" / "solver").rename(tmp / "baseline_solver")
    sys.path.insert(0, str(tmp))
    return importlib.import_module("baseline_solver")


def pd_loop():
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    nvce = plant.motors.back_emf_gain()
    ref = jd.reference.JointStep(q0, q0 + jnp.asarray(p.AMPLITUDE), 0.1)
    loop = ClosedLoop(plant, DelayedPD(5.0 * nvce, 0.5 * nvce), ref)
    return loop, rest_state(ref)


def problem(name: str, solve_dde):
    """``fn() -> (output, result, accepted steps)`` for one solver's ``solve_dde``, jitted
    (``pid_grad``: ``((loss, (result, steps)), gradient)``)."""
    if name == "pid":
        loop, y0 = p.paper_loop()
        ts = jnp.linspace(0.0, 20.0, 201)

        @jax.jit
        def run(tau):
            sol = solve_dde(loop, y0, tau, 20.0, saveat=ts, jump_times=jnp.asarray([1.0]))
            return sol.xs, sol.result, sol.num_steps

        return lambda: run(jnp.asarray(TAU))
    if name in ("pd", "pd_vmap"):
        loop, y0 = pd_loop()
        ts = jnp.linspace(0.0, 6.0, 121)

        def one(tau):
            sol = solve_dde(loop, y0, tau, 6.0, saveat=ts, jump_times=jnp.asarray([0.1]),
                            max_steps=16384)  # fmt: skip
            return sol.xs, sol.result, sol.num_steps

        if name == "pd":
            run = jax.jit(one)
            return lambda: run(jnp.asarray(TAU))
        run = jax.jit(jax.vmap(one))
        taus = jnp.asarray([0.0123, 0.1, TAU, 0.31])
        return lambda: run(taus)
    if name == "pid_grad":
        loop, y0 = p.paper_loop()
        ts = jnp.linspace(0.0, 5.0, 501)

        def loss(scale):
            scaled = eqx.tree_at(lambda lp: lp.controller.Kp, loop, scale * loop.controller.Kp)
            sol = solve_dde(scaled, y0, TAU, 5.0, saveat=ts, jump_times=jnp.asarray([1.0]))
            return p.tracking_loss(scaled, ts, sol.xs), (sol.result, sol.num_steps)

        run = jax.jit(jax.value_and_grad(loss, has_aux=True))
        return lambda: run(jnp.asarray(1.0))
    raise ValueError(name)


def measure(name, solvers, repeats):
    row = {"problem": name}
    outs = {}
    fns = {}
    for label, solve in solvers.items():
        fn = problem(name, solve)
        out, seconds = c.timed(lambda fn=fn: c.block(fn()))
        row[f"compile_{label}_s"] = seconds
        fns[label] = fn
        outs[label] = out
    # alternate the timed runs, so that a change of load hits both
    times = {label: [] for label in solvers}
    for _ in range(repeats):
        for label, fn in fns.items():
            times[label].append(c.best_time(lambda fn=fn: c.block(fn()), repeats=1))
    for label in solvers:
        row[f"run_{label}_s"] = min(times[label])
        leaves = jax.tree_util.tree_leaves(outs[label])
        row[f"result_{label}"] = np.asarray(leaves[1]).tolist()
        row[f"steps_{label}"] = np.asarray(leaves[2]).tolist()
    row["ratio_run"] = row["run_this_s"] / row["run_baseline_s"]
    a = np.asarray(jax.tree_util.tree_leaves(outs["this"])[0])
    b = np.asarray(jax.tree_util.tree_leaves(outs["baseline"])[0])
    row["max_output_difference"] = float(np.max(np.abs(a - b)))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git revision to compare with")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--only", nargs="*", choices=PROBLEMS, default=list(PROBLEMS))
    ap.add_argument("--out", type=Path, default=c.RESULTS_DIR)
    args = ap.parse_args(argv)
    solvers = {"this": jd.solve_dde, "baseline": baseline_solver(args.baseline).solve_dde}
    load_before = os.getloadavg()
    start = time.perf_counter()
    rows = [measure(name, solvers, args.repeats) for name in args.only]
    results = {
        "baseline": args.baseline,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "wall_s": time.perf_counter() - start,
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "adaptive_revisions.json").write_text(json.dumps(results, indent=2))
    print(f"baseline {args.baseline}; load average {load_before} -> {results['load_after']}")
    print(f"{'problem':9s} {'compile this/base s':>20s} {'run this/base s':>18s} {'ratio':>6s} "
          f"{'steps this/base':>16s} {'max |diff|':>10s}  result this/base")  # fmt: skip
    for r in rows:
        print(
            f"{r['problem']:9s} {r['compile_this_s']:9.2f}/{r['compile_baseline_s']:<9.2f} "
            f"{r['run_this_s']:8.4f}/{r['run_baseline_s']:<8.4f} {r['ratio_run']:6.2f} "
            f"{str(r['steps_this']):>8s}/{str(r['steps_baseline']):<8s} "
            f"{r['max_output_difference']:10.2e}  {r['result_this']}/{r['result_baseline']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
