"""README table "Every controller designed": learned PD, PID and computed torque at tau = 0.2 s.

The paper robot, tau = 0.2 s, trained on the step reference (2 s at dt = 4 ms, the problem of
``experiments/compare.toml``), tracking only. Three laws are learned from the same kind of start,
a 5 rad/s bandwidth without delay (the controllers of the paper's simulation section,
:func:`jaxdelay.paper.simulation_section.controllers`, with a derivative time Td = Kv / Kp of
0.1 s where that law has none), by adam in the derivative-time variables (log Kp, log Td, and
log Ki for the PID), with the same budget:

* delayed PD (eq. 18) on the voltages: ``DelayedPD``;
* PID on the voltages: ``DelayedPID``;
* the paper's delayed computed torque (eqs. 17 + 20, exact model): ``DelayedComputedTorque``.

Each learned law, its start and the eq. (19) PD are then evaluated at dt = 1 ms: the tracking ISE
on the step at tau = 0.2 s and at tau = 0 (the delay's effect on the same gains), the spectral
abscissa at 0.2 s and the critical delay of the loop linearised at its equilibrium. Writes
``<out>/controllers.json`` and prints a markdown table.

    python experiments/controllers.py [--steps 100] [--out runs/controllers]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import jaxdelay as jd  # noqa: E402
import jaxdelay.design as jdd  # noqa: E402
from jaxdelay.control import DelayedComputedTorque, DelayedPD, DelayedPID  # noqa: E402
from jaxdelay.paper.references import AMPLITUDE, paper_reference  # noqa: E402

TAU = 0.2


def _ki(c):
    return c.Ki


def starts(plant, bandwidth: float = 5.0, td: float = 0.1) -> dict:
    """The starts: a ``bandwidth`` [rad/s] without delay for each law (PD and PID with Kp =
    bandwidth N_v C_E, Kv = td Kp; PID with Ki = bandwidth Kp / 4; computed torque critically
    damped, Kp = w^2, Kv = 2 w)."""
    kp = bandwidth * plant.motors.back_emf_gain()
    return {
        "PD": (DelayedPD(kp, td * kp), jdd.DerivativeTime()),
        "PID": (DelayedPID(kp, bandwidth * kp / 4.0, td * kp), jdd.DerivativeTime(extra=_ki)),
        "computed torque": (
            DelayedComputedTorque.critically_damped(plant, bandwidth),
            jdd.DerivativeTime(),
        ),
    }


@eqx.filter_jit
def _metrics(problem, controller):
    # one compile per controller type: the delay is a leaf of the problem
    return problem.metrics(controller)


def _gains(c, unit) -> dict:
    """Gains for the table: the voltage laws' in units of N_v C_E, the computed torque's raw."""
    scale = 1.0 if isinstance(c, DelayedComputedTorque) else np.asarray(unit)
    where = (lambda c: (c.Kp, c.Ki, c.Kv)) if isinstance(c, DelayedPID) else None
    leaves = jdd.named_leaves(c, where or (lambda c: (c.Kp, c.Kv)))
    return {k: (np.asarray(v) / scale).tolist() for k, v in leaves.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="adam steps at most per law")
    parser.add_argument("--out", default="runs/controllers")
    args = parser.parse_args(argv)
    t_start = time.perf_counter()
    plant, q0 = jd.paper_plant(), np.asarray(jd.model.PAPER_Q0)
    unit = plant.motors.back_emf_gain()
    reference = paper_reference("step", plant, q0)
    tracking = (jdd.Tracking(AMPLITUDE),)
    train = jdd.DesignProblem(plant, reference, TAU, 2.0, 4e-3, tracking)
    evaluate = jdd.DesignProblem(plant, reference, TAU, 2.0, 1e-3, tracking)

    Kp19, Kv19 = (jdd.formula_gains(plant, q0, 100.0)[k] for k in ("Kp", "Kv"))
    rows = {"eq. (19) PD, omega0 = 100 rad/s": DelayedPD(Kp19, Kv19)}
    training = {}
    for name, (start, param) in starts(plant).items():
        t0 = time.perf_counter()
        res = jdd.learn(
            train,
            start,
            param,
            learning_rate=0.3,
            max_steps=args.steps,
            patience=15,
            rtol=1e-3,
            progress=False,
        )
        training[name] = {
            "initial_loss": float(res.losses[0]),
            "best_loss": float(res.best_loss),
            "steps": int(res.steps),
            "stopped": str(res.stopped),
            "seconds": time.perf_counter() - t0,
        }
        print(
            f"{name}: loss {res.losses[0]:.4g} -> {res.best_loss:.4g} in {res.steps} steps "
            f"({res.stopped}, {training[name]['seconds']:.0f} s)",
            flush=True,
        )
        rows[f"{name}, start (5 rad/s)"] = start
        rows[f"{name}, learned"] = res.params

    names = list(rows)
    tau_c = {}
    for kind in {type(c) for c in rows.values()}:  # one batch per controller type
        group = [n for n in names if type(rows[n]) is kind]
        for n, t in zip(group, jdd.critical_delays(evaluate, [rows[n] for n in group])):
            tau_c[n] = float(t)
    results = {}
    for n in names:
        at_tau = _metrics(evaluate, rows[n])
        at_zero = _metrics(evaluate.with_delay(0.0), rows[n])
        results[n] = {
            "gains": _gains(rows[n], unit),
            "tracking_tau": float(np.mean(at_tau.tracking)),
            "tracking_0": float(np.mean(at_zero.tracking)),
            "failed": bool(at_tau.failed),
            "abscissa": float(at_tau.abscissa),
            "critical_delay": tau_c[n],
        }
    seconds = time.perf_counter() - t_start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "controllers.json", "w") as f:
        json.dump({"training": training, "results": results, "seconds": seconds}, f, indent=1)
    print(
        "\n| law | Kp, Kv (joint 1) | tracking ISE, tau = 0.2 s | tau = 0 | abscissa [1/s] "
        "| critical delay [s] |\n|---|---|---|---|---|---|"
    )
    for n, r in results.items():
        g = ", ".join(f"{k} {v[0]:.3g}" for k, v in r["gains"].items())
        print(
            f"| {n} | {g} | {r['tracking_tau']:.3g}{' (failed)' if r['failed'] else ''} | "
            f"{r['tracking_0']:.3g} | {r['abscissa']:.3g} | {r['critical_delay']:.3g} |"
        )
    print(f"\ntotal {seconds:.0f} s")


if __name__ == "__main__":
    main()
