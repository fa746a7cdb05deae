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
* optimisation: ``learn_pd_gains`` from the eq. (19) gains (adam, lr 0.3, rtol 1e-3) until it
  stops, with adam's momentum b1 = 0.5 and patience 10, and with optax's b1 = 0.9 and patience 15
  (the settings of ``compare.toml``), each in a fresh process (as a user runs it; the two
  alternate, ``--repeats`` times): wall time including compile, the compile (tracing + lowering
  + XLA, from ``jax.monitoring``), steps, seconds per step, the learned loss at dt = 4 ms and
  re-evaluated at dt = 1 ms.

    python benchmarks/design.py [--quick] [--only-optimisation] [--repeats N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import defaultdict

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
    # a new size in the same power-of-two bucket reuses the compilation
    _, t_new_size = c.timed(lambda: delay_sweep(long, gains, taus[: num - 3]))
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
        "new_size_same_bucket_s": t_new_size,
    }


COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_seconds = defaultdict(float)


def _on_event(event, duration, **kwargs):
    if event in COMPILE_EVENTS:
        _compile_seconds["total"] += duration


jax.monitoring.register_event_duration_secs_listener(_on_event)

#: the optimiser settings compared: (label, b1, patience); lr 0.3 and rtol 1e-3 for both
OPTIMISERS = (("b1 = 0.5, patience 10", 0.5, 10), ("b1 = 0.9, patience 15", 0.9, 15))


def optimisation(plant, q0, design, b1, patience):
    formula = formula_gains(plant, q0, 100.0)
    unit = np.asarray(plant.motors.back_emf_gain())
    init = {"Kp": formula["Kp"], "Kv": 1e-3 * plant.motors.back_emf_gain()}
    compile0 = _compile_seconds["total"]
    t0 = time.perf_counter()
    res = learn_pd_gains(
        design, init, learning_rate=0.3, b1=b1, max_steps=200, patience=patience, rtol=1e-3
    )
    total = time.perf_counter() - t0
    compile_s = _compile_seconds["total"] - compile0
    fine = pd_design(
        plant, design.reference, 0.2, design.t1, 0.001, AMPLITUDE, max_delay=design.max_delay
    )
    return {
        "b1": b1,
        "patience": patience,
        "steps": res.steps,
        "stopped": res.stopped,
        "initial_loss": float(res.losses[0]),
        "best_loss": res.best_loss,
        "best_loss_at_1ms": float(fine.loss(res.params)),
        "wall_s": total,
        "compile_s": compile_s,
        "seconds_per_step": (total - compile_s) / res.steps,
        "Kp_over_NvCE": (np.asarray(res.params["Kp"]) / unit).tolist(),
        "Kv_over_NvCE": (np.asarray(res.params["Kv"]) / unit).tolist(),
    }


def _fresh_process(b1, patience, cache_dir=None) -> dict:
    """:func:`optimisation` in a new Python process: no compile is shared with any other, unless
    ``cache_dir`` names a JAX persistent compilation cache."""
    env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false"}
    if cache_dir:
        env.update(JAX_ENABLE_COMPILATION_CACHE="true", JAX_COMPILATION_CACHE_DIR=str(cache_dir))
    cmd = [sys.executable, __file__, "--one", str(b1), str(patience)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    lines = [x for x in r.stdout.splitlines() if x.startswith("RESULT=")]
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"optimisation b1={b1} failed:\n{r.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT=") :])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="0.5 s horizon, 64 delays, no optimisation"
    )
    ap.add_argument("--out", default=None)
    ap.add_argument("--only-optimisation", action="store_true", help="skip gradient and sweeps")
    ap.add_argument("--repeats", type=int, default=1, help="fresh processes per optimiser")
    ap.add_argument(
        "--compilation-cache",
        metavar="DIR",
        help="run with JAX's persistent compilation cache in DIR (a second run reads it)",
    )
    ap.add_argument("--one", nargs=2, type=float, help=argparse.SUPPRESS)  # child: b1 patience
    args = ap.parse_args(argv)
    t1 = 0.5 if args.quick else 2.0
    if args.one:
        plant, q0, design, _ = problem(t1=t1)
        r = optimisation(plant, q0, design, args.one[0], int(args.one[1]))
        print("RESULT=" + json.dumps(r), flush=True)
        return
    opt = []
    for _ in range(0 if args.quick else args.repeats):
        # with a compilation cache only the first optimiser: its second run reads the cache
        for label, b1, patience in OPTIMISERS[: 1 if args.compilation_cache else None]:
            load = os.getloadavg()  # before the run: the run itself adds to it
            run = _fresh_process(b1, patience, args.compilation_cache)
            opt.append({"optimiser": label, **run, "load": load})
    plant, q0, design, gains = problem(t1=t1)
    if args.only_optimisation:
        grad, sweeps = None, []
    else:
        grad = gradient_vs_fd(design, gains)
        sweeps = [sweep_throughput(design, gains, n) for n in ((64,) if args.quick else (64, 256))]
    path = c.write_json(
        "design",
        {
            "settings": {"t1": t1, "dt": 0.004, "tau": 0.2},
            "gradient": grad,
            "sweep": sweeps,
            "optimisation": opt,
            "load_average": os.getloadavg(),
        },
        args.out,
    )
    if opt:
        c.print_table(
            [
                "adam",
                "steps",
                "loss (4 ms) -> learned",
                "learned at 1 ms",
                "wall [s] incl. compile",
                "compile [s]",
                "s/step",
                "load",
            ],
            [
                [
                    o["optimiser"],
                    o["steps"],
                    f"{o['initial_loss']:.3g} -> {o['best_loss']:.5g}",
                    f"{o['best_loss_at_1ms']:.5g}",
                    o["wall_s"],
                    o["compile_s"],
                    o["seconds_per_step"],
                    f"{o['load'][0]:.1f}",
                ]
                for o in opt
            ],
            "optimisation at tau = 0.2 s from eq. (19), each in a fresh process (load average "
            f"{opt[0]['load'][0]:.1f} to {opt[-1]['load'][0]:.1f})",
        )
    if grad is None:
        print(f"\nwrote {path}")
        return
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
        [
            "delays",
            "compile + run [s]",
            "vmapped [s]",
            "delays - 3 [s]",
            "serial [s]",
            "speedup",
            "delays/s",
        ],
        [
            [
                s["delays"],
                s["vmapped_compile_s"],
                s["vmapped_s"],
                s["new_size_same_bucket_s"],
                s["serial_s"],
                s["speedup"],
                s["delays_per_s_vmapped"],
            ]
            for s in sweeps
        ],
        "delay sweep: one vmapped call vs a loop of jitted single-delay calls",
    )
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
