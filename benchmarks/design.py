"""Gain design on the paper's robot: gradient vs finite differences, vmapped vs serial delay
sweeps, and the wall time of one optimisation.

Problem: the delayed PD of eq. (18) on the paper's robot, step of 10 mm / 0.1 rad at t = 0.1 s,
tau = 0.2 s, 2 s at dt = 4 ms ("ros2-frozen"), loss = mean normalised ISE (the settings of
``experiments/compare.toml``); gains near the learned optimum (Kp = 3.7 N_v C_E, Kv = 1e-3 N_v C_E).

* gradient: one reverse-mode ``value_and_grad`` of the loss w.r.t. the 10 gains against central
  finite differences (20 loss evaluations, relative step h); accuracy of each against a
  Richardson-extrapolated central difference (h and h/2);
* sweep: ``delay_sweep`` over T delays, before (``lax.map`` of the metrics over the delays,
  default BLAS threads: the sweep on one CPU device before it was vmapped) against after, in one
  process, at the problem's N and at N = 8; the parts of one delay (simulation, linearisation,
  eigenvalues, polished abscissa); the sweep's simulation at fixed steps against adaptive Rodas4
  (``--sweep-only``: only these);
* optimisation: ``learn_pd_gains`` from the eq. (19) gains (adam, lr 0.3, rtol 1e-3) until it
  stops, with adam's momentum b1 = 0.5 and patience 10, and with optax's b1 = 0.9 and patience 15
  (the settings of ``compare.toml``), each in a fresh process (as a user runs it; the two
  alternate, ``--repeats`` times): wall time including compile, the compile (tracing + lowering
  + XLA, from ``jax.monitoring``), steps, seconds per step, the learned loss at dt = 4 ms and
  re-evaluated at dt = 1 ms.

    python benchmarks/design.py [--quick] [--only-optimisation | --sweep-only] [--repeats N]
        [--out DIR]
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
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
from jaxdelay.control import DelayedPD
from jaxdelay.design import formula_gains, learn_pd_gains, pd_design, with_max_delay
from jaxdelay.design.objectives import tracking_error
from jaxdelay.design.sweep import delay_sweep
from jaxdelay.paper.references import AMPLITUDE, paper_reference
from jaxdelay.stability import (
    generator_eigenvalues,
    one_lapack_thread,
    rightmost_roots_info,
    spectral_abscissa,
)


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


def _old_sweep(problem, controller):
    """The sweep as it ran on one CPU device before the vmapped path: ``lax.map`` of the
    metrics over the delays, BLAS threads left at their default (the "before" peer)."""
    run = eqx.filter_jit(
        lambda p, t: jax.lax.map(lambda tau: p.with_delay(tau).metrics(controller), t)
    )
    return lambda taus: c.block(run(problem, jnp.asarray(taus)))


def _wall_cpu(fn, repeats):
    """Best wall and best process (CPU) time of ``fn()`` over ``repeats`` calls."""
    best = (np.inf, np.inf)
    for _ in range(repeats):
        w, p = time.perf_counter(), time.process_time()
        fn()
        best = (min(best[0], time.perf_counter() - w), min(best[1], time.process_time() - p))
    return best


def sweep_throughput(design, gains, num, coarse_N=8, repeats=2):
    """Delays/s of ``delay_sweep`` before (lax.map, default BLAS threads) and after (vmapped,
    one BLAS thread) in one process, at the problem's N and at ``coarse_N``; the parts of one
    delay (simulation, linearisation, eigenvalues, polished abscissa), each vmapped."""
    taus = np.linspace(0.0, 0.4, num)
    long = with_max_delay(design, 0.4).problem
    ctrl = DelayedPD(gains["Kp"], gains["Kv"])
    old = _old_sweep(long, ctrl)
    runs = {
        "before": lambda: old(taus),
        "after": lambda: delay_sweep(long, ctrl, taus),
        f"after_N{coarse_N}": lambda: delay_sweep(long, ctrl, taus, N=coarse_N),
    }
    compile_s, outs = {}, {}
    for k, f in runs.items():
        outs[k], compile_s[k] = c.timed(f)
    times = {k: [] for k in runs}
    for _ in range(repeats):  # interleaved: the machine's load moves all of them alike
        for k, f in runs.items():
            times[k].append(_wall_cpu(f, 1))
    best = {k: (min(w for w, _ in v), min(p for _, p in v)) for k, v in times.items()}
    _, t_new_size = c.timed(lambda: delay_sweep(long, ctrl, taus[: num - 3]))
    ref, after, coarse = outs["before"], outs["after"].metrics, outs[f"after_N{coarse_N}"].metrics
    lin = eqx.filter_jit(lambda p: p.linearize(ctrl))(long)
    roots = jax.jit(jax.vmap(lambda t: rightmost_roots_info(lin.A0, lin.A1, t, 1).roots[0]))(
        jnp.asarray(taus)
    )
    parts = {
        "simulation": eqx.filter_jit(
            lambda p, t: jax.vmap(lambda tau: p.with_delay(tau).simulate(ctrl, throw=False).q)(t)
        ),
        "linearisation (once)": eqx.filter_jit(lambda p, t: p.linearize(ctrl).A0),
    }
    for N in (long.N, coarse_N):
        parts[f"eigenvalues N={N}"] = eqx.filter_jit(
            lambda p, t, N=N: jax.vmap(lambda tau: generator_eigenvalues(lin.A0, lin.A1, tau, N))(t)
        )
        parts[f"abscissa N={N}"] = eqx.filter_jit(
            lambda p, t, N=N: jax.vmap(lambda tau: spectral_abscissa(lin.A0, lin.A1, tau, N=N))(t)
        )
    part_ms = {}
    with one_lapack_thread():
        for k, f in parts.items():
            c.block(f(long, jnp.asarray(taus)))
            w, p = _wall_cpu(lambda f=f: c.block(f(long, jnp.asarray(taus))), repeats + 1)
            part_ms[k] = {"wall_ms": 1e3 * w / num, "cpu_ms": 1e3 * p / num}
    return {
        "delays": num,
        "load_average": os.getloadavg(),
        "compile_s": compile_s,
        "wall_s": {k: v[0] for k, v in best.items()},
        "cpu_s": {k: v[1] for k, v in best.items()},
        "delays_per_s": {k: num / v[0] for k, v in best.items()},
        "speedup_after_over_before": best["before"][0] / best["after"][0],
        "new_size_same_bucket_s": t_new_size,
        "after_vs_before_max_abs_abscissa": float(np.max(np.abs(after.abscissa - ref.abscissa))),
        "after_vs_before_max_rel_tracking": float(
            np.max(np.abs(after.tracking / np.asarray(ref.tracking) - 1))
        ),
        "coarse_N": coarse_N,
        "coarse_vs_after_max_abs_abscissa": float(np.max(np.abs(coarse.abscissa - after.abscissa))),
        "coarse_stable_flags_equal": bool(np.array_equal(coarse.stable, after.stable)),
        "rightmost_root_max_abs_s_tau": float(np.max(np.abs(np.asarray(roots) * taus))),
        "per_delay_ms": part_ms,
    }


def simulation_paths(design, gains, num=16, repeats=2):
    """The sweep's simulation, vmapped over ``num`` delays: the problem's fixed steps
    (ROS2-frozen, 4 ms) against adaptive Rodas4 (``dt=None``) at two tolerances; the tracking
    metric of each against Rodas4 at rtol 1e-8 on the same 4 ms output grid."""
    long = with_max_delay(design, 0.4).problem
    ctrl = DelayedPD(gains["Kp"], gains["Kv"])
    taus = jnp.linspace(0.0, 0.4, num)
    scale = long.terms[0].scale
    grid = jnp.linspace(0.0, long.t1, round(long.t1 / long.dt) + 1)

    def tracking(tau, rtol):
        if rtol is None:
            sim = long.with_delay(tau).simulate(ctrl, throw=False)
        else:
            sim = jd.simulate(
                long.plant, ctrl, long.reference, tau, long.t1, None, x0=long.x0,
                rtol=rtol, atol=1e-3 * rtol, saveat=grid, max_delay=0.4, max_steps=8192,
                history_steps=4096, throw=False,
            )  # fmt: skip
        return tracking_error(sim, scale), sim.num_steps, sim.result

    run = eqx.filter_jit(lambda t, rtol: jax.vmap(lambda tau: tracking(tau, rtol))(t))
    ref = run(taus, 1e-8)
    out = {"delays": num, "reference": "Rodas4 rtol 1e-8 on the 4 ms grid"}
    for name, rtol in (("ros2-frozen 4 ms", None), ("rodas4 rtol 1e-3", 1e-3),
                       ("rodas4 rtol 1e-5", 1e-5)):  # fmt: skip
        res, t_compile = c.timed(lambda rtol=rtol: c.block(run(taus, rtol)))
        w, p = _wall_cpu(lambda rtol=rtol: c.block(run(taus, rtol)), repeats)
        out[name] = {
            "compile_s": t_compile,
            "wall_ms_per_delay": 1e3 * w / num,
            "cpu_ms_per_delay": 1e3 * p / num,
            "max_steps": int(np.max(res[1])),
            "failed": int(np.sum(np.asarray(res[2]) != 0)),
            "tracking_max_rel_err": float(np.max(np.abs(res[0] / ref[0] - 1))),
        }
    out["reference_failed"] = int(np.sum(np.asarray(ref[2]) != 0))
    return out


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


def _print_gradient(grad):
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


def _print_sweeps(sweeps, sims):
    rows = []
    for s in sweeps:
        for k in s["wall_s"]:
            rows.append(
                [
                    s["delays"],
                    k,
                    s["compile_s"][k],
                    s["wall_s"][k],
                    1e3 * s["cpu_s"][k] / s["delays"],
                    s["delays_per_s"][k],
                ]
            )
    c.print_table(
        ["delays", "sweep", "compile + run [s]", "run [s]", "CPU [ms/delay]", "delays/s"],
        rows,
        "delay_sweep before (lax.map, default BLAS threads) and after (vmapped, one BLAS thread)",
    )
    for s in sweeps:
        print(
            f"{s['delays']} delays (load {s['load_average'][0]:.1f}): after/before "
            f"{s['speedup_after_over_before']:.2f}x; |abscissa after - before| <= "
            f"{s['after_vs_before_max_abs_abscissa']:.1e}, tracking rel. "
            f"{s['after_vs_before_max_rel_tracking']:.1e}; N = {s['coarse_N']} vs the problem's: "
            f"|abscissa diff| <= {s['coarse_vs_after_max_abs_abscissa']:.1e}, stable flags equal "
            f"{s['coarse_stable_flags_equal']}; rightmost |s tau| <= "
            f"{s['rightmost_root_max_abs_s_tau']:.2f}; "
            f"delays - 3: {s['new_size_same_bucket_s']:.2f} s"
        )
    parts = sweeps[0]["per_delay_ms"]
    c.print_table(
        ["part (vmapped, one BLAS thread)", "wall [ms/delay]", "CPU [ms/delay]"],
        [[k, v["wall_ms"], v["cpu_ms"]] for k, v in parts.items()],
        f"one delay's parts ({sweeps[0]['delays']} delays)",
    )
    c.print_table(
        ["simulation", "compile [s]", "wall [ms/delay]", "CPU [ms/delay]", "steps", "failed",
         "tracking rel. err"],
        [[k, v["compile_s"], v["wall_ms_per_delay"], v["cpu_ms_per_delay"], v["max_steps"],
          v["failed"], v["tracking_max_rel_err"]]
         for k, v in sims.items() if isinstance(v, dict)],
        f"the sweep's simulation, vmapped over {sims['delays']} delays ({sims['reference']})",
    )  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="0.5 s horizon, 64 delays, no optimisation"
    )
    ap.add_argument("--out", default=None)
    ap.add_argument("--only-optimisation", action="store_true", help="skip gradient and sweeps")
    ap.add_argument("--sweep-only", action="store_true", help="only the delay sweep parts")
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
    for _ in range(0 if (args.quick or args.sweep_only) else args.repeats):
        # with a compilation cache only the first optimiser: its second run reads the cache
        for label, b1, patience in OPTIMISERS[: 1 if args.compilation_cache else None]:
            load = os.getloadavg()  # before the run: the run itself adds to it
            run = _fresh_process(b1, patience, args.compilation_cache)
            opt.append({"optimiser": label, **run, "load": load})
    plant, q0, design, gains = problem(t1=t1)
    grad, sweeps, sims = None, [], None
    if not args.only_optimisation:
        grad = None if args.sweep_only else gradient_vs_fd(design, gains)
        sweeps = [sweep_throughput(design, gains, n) for n in ((64,) if args.quick else (64, 256))]
        sims = simulation_paths(design, gains)
    path = c.write_json(
        "design",
        {
            "settings": {"t1": t1, "dt": 0.004, "tau": 0.2},
            "gradient": grad,
            "sweep": sweeps,
            "simulation_paths": sims,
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
    if grad:
        _print_gradient(grad)
    if sweeps:
        _print_sweeps(sweeps, sims)
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
