"""Work-precision on a 10-state linear DDE: jaxdelay RK4 vs jitcdde, ddeint and scipy.

Problem: ``x'(t) = A0 x(t) + A1 x(t - 1)`` on ``[0, 20]``, ``x(t) = linspace(1, -1, 10)`` for
``t <= 0``, with the fixed random stable pair of ``_common.linear_system`` (spectral abscissa
-0.13). Error: max abs error over t = 2, 3, ..., 20 against a reference from scipy DOP853 by the
method of steps at rtol 1e-12, atol 1e-14 (cross-checked against a jaxdelay RK4 run at
dt = 1e-3; the difference is printed and stored).

Times are best-of-``--repeats`` wall times after compilation, one trajectory per call, all in
this process. jaxdelay's time is the public ``solve_dde`` call (host-side checks included);
compile times (jaxdelay: first call minus best; jitcdde: code generation plus gcc) are reported
separately. The "single trajectory" goal (jaxdelay within 2x of jitcdde at equal accuracy) is
read off by log-log interpolation of jitcdde's time at each jaxdelay error.

    python benchmarks/linear_work_precision.py [--quick] [--repeats 7]
"""

from __future__ import annotations

import argparse
import time

import _common as c
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few points, few repeats")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=None, help="results folder")
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else args.repeats

    a0, a1 = c.linear_system()
    x0 = c.linear_x0()
    tau, t1, samples = 1.0, c.LIN_T1, c.LIN_SAMPLES
    ref, _ = c.scipy_method_of_steps(a0, a1, x0, tau, t1, samples, rtol=1e-12, atol=1e-14)
    A0, A1 = jnp.asarray(a0), jnp.asarray(a1)

    def vf(t, x, xd, args):
        return A0 @ x + A1 @ xd

    def jd_run(dt):
        sol = jd.solve_dde(vf, jnp.asarray(x0), tau, t1, dt, method="rk4")
        return np.asarray(sol.xs)

    def jd_err(xs, dt):
        idx = np.rint(samples / dt).astype(int)
        return float(np.max(np.abs(xs[idx] - ref)))

    check_dt = 1e-3
    ref_check = jd_err(jd_run(check_dt), check_dt)
    rows = []

    dts = [0.1, 0.05, 0.02] if args.quick else [0.2, 0.1, 0.05, 0.02, 0.01, 0.005]
    for dt in dts:
        start = time.perf_counter()
        xs = jd_run(dt)
        first = time.perf_counter() - start
        best = c.best_time(lambda dt=dt: jd_run(dt), repeats)
        rows.append(
            dict(
                tool="jaxdelay rk4",
                setting=f"dt={dt}",
                error=jd_err(xs, dt),
                seconds=best,
                compile_seconds=max(first - best, 0.0),
            )
        )

    try:
        jit_run, jit_compile = c.jitcdde_linear(a0, a1, max_delay=tau)
        rtols = [1e-3, 1e-5, 1e-7] if args.quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]
        for rtol in rtols:
            out = jit_run(x0, tau, samples, rtol)
            best = c.best_time(lambda rtol=rtol: jit_run(x0, tau, samples, rtol), repeats)
            rows.append(
                dict(
                    tool="jitcdde",
                    setting=f"rtol={rtol:g}",
                    error=float(np.max(np.abs(out - ref))),
                    seconds=best,
                    compile_seconds=jit_compile,
                )
            )
    except Exception as err:  # pragma: no cover
        rows.append(
            dict(
                tool="jitcdde",
                setting="failed",
                error=float("nan"),
                seconds=float("nan"),
                note=f"{type(err).__name__}: {err}",
            )
        )

    try:
        grids = [100, 400] if args.quick else [100, 400, 1600, 6400]
        for n in grids:
            tt = np.linspace(0.0, t1, n + 1)
            idx = np.rint(samples / (t1 / n)).astype(int)
            out = c.ddeint_linear(a0, a1, x0, tau, tt)
            best = c.best_time(
                lambda tt=tt: c.ddeint_linear(a0, a1, x0, tau, tt),
                1 if n > 1000 else min(repeats, 3),
            )
            rows.append(
                dict(
                    tool="ddeint",
                    setting=f"grid={n}",
                    error=float(np.max(np.abs(out[idx] - ref))),
                    seconds=best,
                )
            )
    except Exception as err:  # pragma: no cover
        rows.append(
            dict(
                tool="ddeint",
                setting="failed",
                error=float("nan"),
                seconds=float("nan"),
                note=f"{type(err).__name__}: {err}",
            )
        )

    for method in ("RK45", "DOP853"):
        rtols = [1e-4, 1e-7] if args.quick else [1e-3, 1e-5, 1e-7, 1e-9]
        for rtol in rtols:
            out, nfev = c.scipy_method_of_steps(a0, a1, x0, tau, t1, samples, rtol, method=method)
            best = c.best_time(
                lambda rtol=rtol, method=method: c.scipy_method_of_steps(
                    a0, a1, x0, tau, t1, samples, rtol, method=method
                ),
                min(repeats, 3),
            )
            rows.append(
                dict(
                    tool=f"scipy {method} (method of steps)",
                    setting=f"rtol={rtol:g}",
                    error=float(np.max(np.abs(out - ref))),
                    seconds=best,
                    nfev=nfev,
                )
            )

    # single-trajectory goal: jaxdelay time / jitcdde time at the same error
    jd_rows = [r for r in rows if r["tool"] == "jaxdelay rk4"]
    jit_rows = [r for r in rows if r["tool"] == "jitcdde" and np.isfinite(r["error"])]
    matched = []
    for r in jd_rows:
        t_jit = c.interp_loglog(
            r["error"], [q["error"] for q in jit_rows], [q["seconds"] for q in jit_rows]
        )
        matched.append(
            dict(
                error=r["error"],
                jaxdelay_seconds=r["seconds"],
                jitcdde_seconds=t_jit,
                ratio=r["seconds"] / t_jit,
            )
        )
    finite = [m["ratio"] for m in matched if np.isfinite(m["ratio"])]

    c.print_table(
        ["tool", "setting", "max error", "time [ms]", "compile [s]"],
        [
            [r["tool"], r["setting"], r["error"], r["seconds"] * 1e3, r.get("compile_seconds", "")]
            for r in rows
        ],
        title="10-state linear DDE, tau = 1, T = 20 (reference: scipy DOP853 MoS rtol 1e-12)",
    )
    print(f"reference check: jaxdelay rk4 dt={check_dt} vs scipy reference: {ref_check:.2e}")
    c.print_table(
        ["error", "jaxdelay [ms]", "jitcdde at same error [ms]", "ratio (goal <= 2)"],
        [
            [m["error"], m["jaxdelay_seconds"] * 1e3, m["jitcdde_seconds"] * 1e3, m["ratio"]]
            for m in matched
        ],
        title="single trajectory at equal accuracy",
    )
    path = c.write_json(
        "linear_work_precision",
        dict(
            quick=args.quick,
            problem="x' = A0 x + A1 x(t-1), n = 10, T = 20, constant past",
            reference="scipy DOP853 method of steps, rtol 1e-12, atol 1e-14",
            reference_vs_jaxdelay_rk4_dt_1e_3=ref_check,
            rows=rows,
            matched_to_jitcdde=matched,
            single_trajectory_goal=dict(
                goal="ratio <= 2",
                worst_ratio=max(finite) if finite else None,
                best_ratio=min(finite) if finite else None,
                reached=bool(finite) and max(finite) <= 2.0,
            ),
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
