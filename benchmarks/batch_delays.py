"""256 delays in one vmapped jaxdelay call vs a jitcdde loop over the same delays, equal accuracy.

Problem: the 10-state linear DDE of ``linear_work_precision.py`` (T = 20) for 256 delays
``tau in linspace(0.2, 1.0, 256)`` (max_delay = 1). jaxdelay: one ``jax.jit(jax.vmap(...))``
call of RK4 over all delays at a fixed step; the delays are off the step grid, so RK4's error is
governed by the breakpoint kinks. jitcdde: one compiled module with tau as a control parameter,
looped over the delays (each solve stepped exactly onto the breakpoints tau, 2 tau), at the
loosest rtol (atol = rtol/100) whose error is no larger than jaxdelay's.

Error: max abs error over t = 2..20 and over a subset of the delays (every 16th in the full run),
against scipy DOP853 method of steps at rtol 1e-12, atol 1e-14 for each of those delays.
Goal: jitcdde loop time / jaxdelay batch time >= 10.

    python benchmarks/batch_delays.py [--quick] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import _common as c
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    repeats = 2 if args.quick else args.repeats
    dts = [0.02] if args.quick else [0.05, 0.02, 0.01]
    stride = 64 if args.quick else 16

    a0, a1 = c.linear_system()
    x0 = c.linear_x0()
    t1, samples, max_delay = c.LIN_T1, c.LIN_SAMPLES, 1.0
    taus = np.linspace(0.2, 1.0, args.batch)
    check = np.arange(0, args.batch, stride)
    refs = np.stack(
        [c.scipy_method_of_steps(a0, a1, x0, taus[i], t1, samples, 1e-12, 1e-14)[0] for i in check]
    )
    A0, A1 = jnp.asarray(a0), jnp.asarray(a1)

    def vf(t, x, xd, args):
        return A0 @ x + A1 @ xd

    rows = []
    jit_run, jit_compile = c.jitcdde_linear(a0, a1, max_delay=max_delay)
    rtols = [10.0 ** (-k / 2) for k in range(6, 23)]  # 1e-3 .. 1e-11, half decades
    jit_err_cache = {}

    def jit_err(rtol):
        if rtol not in jit_err_cache:
            out = np.stack([jit_run(x0, taus[i], samples, rtol) for i in check])
            jit_err_cache[rtol] = float(np.max(np.abs(out - refs)))
        return jit_err_cache[rtol]

    for dt in dts:
        idx = np.rint(samples / (t1 / np.ceil(t1 / dt - 1e-9))).astype(int)

        @jax.jit
        def batch(taus_, dt=dt, idx=idx):
            return jax.vmap(
                lambda tau: jd.solve_dde(vf, jnp.asarray(x0), tau, t1, dt, max_delay=max_delay).xs[
                    idx
                ]
            )(taus_)

        taus_j = jnp.asarray(taus)
        start = time.perf_counter()
        out = np.asarray(batch(taus_j))
        compile_s = time.perf_counter() - start
        t_jd = c.best_time(lambda b=batch, x=taus_j: c.block(b(x)), repeats)
        err_jd = float(np.max(np.abs(out[check] - refs)))
        chosen = next((r for r in rtols if jit_err(r) <= err_jd), None)
        if chosen is None:
            rows.append(
                dict(
                    dt=dt,
                    jaxdelay_error=err_jd,
                    jaxdelay_seconds=t_jd,
                    note="no jitcdde rtol down to 1e-11 reaches this error",
                )
            )
            continue
        t_jit = c.best_time(
            lambda r=chosen: [jit_run(x0, tau, samples, r) for tau in taus], max(1, repeats // 2)
        )
        rows.append(
            dict(
                dt=dt,
                jaxdelay_error=err_jd,
                jaxdelay_seconds=t_jd,
                jaxdelay_compile_seconds=compile_s - t_jd,
                jitcdde_rtol=chosen,
                jitcdde_error=jit_err(chosen),
                jitcdde_loop_seconds=t_jit,
                jitcdde_compile_seconds=jit_compile,
                speedup=t_jit / t_jd,
            )
        )

    c.print_table(
        [
            "dt",
            "jaxdelay err",
            "jaxdelay batch [ms]",
            "jitcdde rtol",
            "jitcdde err",
            "jitcdde loop [ms]",
            "speedup (goal >= 10)",
        ],
        [
            [
                r["dt"],
                r["jaxdelay_error"],
                r["jaxdelay_seconds"] * 1e3,
                r.get("jitcdde_rtol", "-"),
                r.get("jitcdde_error", "-"),
                r.get("jitcdde_loop_seconds", float("nan")) * 1e3,
                r.get("speedup", float("nan")),
            ]
            for r in rows
        ],
        title=f"{args.batch} delays in [0.2, 1], 10-state linear DDE, T = 20",
    )
    speedups = [r["speedup"] for r in rows if "speedup" in r]
    path = c.write_json(
        "batch_delays",
        dict(
            quick=args.quick,
            batch=args.batch,
            taus="linspace(0.2, 1.0, batch)",
            error_checked_on=[float(taus[i]) for i in check],
            reference="scipy DOP853 method of steps, rtol 1e-12, atol 1e-14, per checked delay",
            rows=rows,
            goal=dict(
                goal="speedup >= 10",
                min_speedup=min(speedups) if speedups else None,
                reached=bool(speedups) and min(speedups) >= 10.0,
            ),
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
