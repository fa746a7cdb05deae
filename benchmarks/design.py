"""Gain design on the paper's robot: gradient vs finite differences, vmapped vs serial delay
sweeps, and the wall time of one optimisation.

Problem: the delayed PD of eq. (18) on the paper's robot, step of 10 mm / 0.1 rad at t = 0.1 s,
tau = 0.2 s, 2 s at dt = 4 ms ("ros2-frozen"), loss = mean normalised ISE (the settings of
``experiments/compare.toml``); gains near the learned optimum (Kp = 3.7 N_v C_E, Kv = 1e-3 N_v C_E).

* gradient: one reverse-mode ``value_and_grad`` of the loss w.r.t. the 10 gains against central
  finite differences (20 loss evaluations, relative step h); accuracy of each against a
  Richardson-extrapolated central difference (h and h/2);
* sweep: ``delay_sweep`` over T delays in one vmapped call against a Python loop over the same
  delays of one jitted single-delay evaluation (both after compile; same metrics);
* optimisation: ``learn_pd_gains`` from the eq. (19) gains (adam, lr 0.3, patience 15, rtol 1e-3)
  until it stops, wall time with and without the first (compiling) step.

    python benchmarks/design.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import time

import _common as c
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
from jaxdelay.design import formula_gains, learn_pd_gains, pd_design, with_max_delay
from jaxdelay.design.sweep import delay_sweep
from jaxdelay.paper.references import AMPLITUDE, paper_reference


def problem(t1=2.0, dt=0.004, max_delay=0.2):
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    design = pd_design(
        plant, paper_reference("step", plant, q0), 0.2, t1, dt, AMPLITUDE, max_delay=max_delay
    )
    unit = plant.motors.back_emf_gain()
    return plant, q0, design, {"Kp": 3.7 * unit, "Kv": 1e-3 * unit}


def _flat(g):
    return np.concatenate([np.asarray(g["Kp"]), np.asarray(g["Kv"])])


def _unflat(x, n):
    return {"Kp": jnp.asarray(x[:n]), "Kv": jnp.asarray(x[n:])}


def gradient_vs_fd(design, gains, h=1e-4):
    n = design.n
    loss = jax.jit(lambda g: design.loss(g))
    vg = jax.jit(jax.value_and_grad(lambda g: design.loss(g)))
    (_, ad), t_compile = c.timed(lambda: c.block(vg(gains)))
    c.block(loss(gains))
    x0 = _flat(gains)

    def fd(step):
        out = np.empty(2 * n)
        for i in range(2 * n):
            e = np.zeros(2 * n)
            e[i] = step * x0[i]
            up = float(loss(_unflat(x0 + e, n)))
            dn = float(loss(_unflat(x0 - e, n)))
            out[i] = (up - dn) / (2 * e[i])
        return out

    t_ad = c.best_time(lambda: c.block(vg(gains)), repeats=3)
    t_fwd = c.best_time(lambda: c.block(loss(gains)), repeats=3)
    g_fd, t_fd = c.timed(lambda: fd(h))
    g_fd2 = fd(h / 2)
    richardson = (4 * g_fd2 - g_fd) / 3
    ad = _flat(ad)
    scale = np.abs(richardson) + 1e-300
    return {
        "h": h,
        "forward_s": t_fwd,
        "grad_s": t_ad,
        "grad_over_forward": t_ad / t_fwd,
        "fd_s": t_fd,
        "fd_over_grad": t_fd / t_ad,
        "grad_compile_s": t_compile,
        "ad_rel_err_vs_richardson_max": float(np.max(np.abs(ad - richardson) / scale)),
        "fd_rel_err_vs_richardson_max": float(np.max(np.abs(g_fd - richardson) / scale)),
        "ad": ad.tolist(),
        "fd_richardson": richardson.tolist(),
    }


def sweep_throughput(design, gains, num):
    taus = np.linspace(0.0, 0.4, num)
    long = with_max_delay(design, 0.4)
    _, t_compile = c.timed(lambda: delay_sweep(long, gains, taus))
    t_vmap = c.best_time(lambda: delay_sweep(long, gains, taus), repeats=2)
    one = jax.jit(lambda tau: long.with_delay(tau).metrics(gains))
    c.block(one(0.1))

    def serial():
        return [c.block(one(t)) for t in taus]

    t_serial = c.best_time(serial, repeats=1)
    return {
        "delays": num,
        "vmapped_s": t_vmap,
        "serial_s": t_serial,
        "speedup": t_serial / t_vmap,
        "delays_per_s_vmapped": num / t_vmap,
        "vmapped_compile_s": t_compile,
    }


def optimisation(plant, q0, design):
    formula = formula_gains(plant, q0, 100.0)
    init = {"Kp": formula["Kp"], "Kv": 1e-3 * plant.motors.back_emf_gain()}
    t0 = time.perf_counter()
    res = learn_pd_gains(design, init, learning_rate=0.3, max_steps=200, patience=15, rtol=1e-3)
    total = time.perf_counter() - t0
    return {
        "steps": res.steps,
        "stopped": res.stopped,
        "initial_loss": float(res.losses[0]),
        "best_loss": res.best_loss,
        "wall_s": total,
        "Kp_over_NvCE": (
            np.asarray(res.params["Kp"]) / np.asarray(plant.motors.back_emf_gain())
        ).tolist(),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="0.5 s horizon, 64 delays, no optimisation"
    )
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    t1 = 0.5 if args.quick else 2.0
    plant, q0, design, gains = problem(t1=t1)
    grad = gradient_vs_fd(design, gains)
    sweeps = [sweep_throughput(design, gains, n) for n in ((64,) if args.quick else (64, 256))]
    opt = None if args.quick else optimisation(plant, q0, design)
    path = c.write_json(
        "design",
        {
            "settings": {"t1": t1, "dt": 0.004, "tau": 0.2},
            "gradient": grad,
            "sweep": sweeps,
            "optimisation": opt,
        },
        args.out,
    )
    c.print_table(
        [
            "forward [s]",
            "grad [s]",
            "grad/forward",
            "FD (20 evals) [s]",
            "FD/grad",
            "AD rel. err",
            "FD rel. err",
        ],
        [
            [
                grad["forward_s"],
                grad["grad_s"],
                grad["grad_over_forward"],
                grad["fd_s"],
                grad["fd_over_grad"],
                grad["ad_rel_err_vs_richardson_max"],
                grad["fd_rel_err_vs_richardson_max"],
            ]
        ],
        "gradient of the tracking loss (10 gains) vs central finite differences",
    )
    c.print_table(
        ["delays", "vmapped [s]", "serial [s]", "speedup", "delays/s"],
        [
            [s["delays"], s["vmapped_s"], s["serial_s"], s["speedup"], s["delays_per_s_vmapped"]]
            for s in sweeps
        ],
        "delay sweep: one vmapped call vs a loop of jitted single-delay calls",
    )
    if opt:
        c.print_table(
            ["steps", "stopped", "loss", "wall [s] (incl. compile)"],
            [
                [
                    opt["steps"],
                    opt["stopped"],
                    f"{opt['initial_loss']:.3g} -> {opt['best_loss']:.3g}",
                    opt["wall_s"],
                ]
            ],
            "optimisation at tau = 0.2 s",
        )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
