"""Cost and accuracy of the spectral abscissa of eq. (21) for a 10-state system.

* one 10-state ``spectral_abscissa`` after compile (the paper's printed A_L0, A_L1 and the loop
  linearised from the model under the eq. (19) PD), split into its parts: generator
  eigenvalues (LAPACK ``geev`` on the ``n (N + 1)`` matrix) and the rest (Newton polish, SVD
  checks);
* a 1000-point tau chart in one vmapped, jitted call (:func:`jaxdelay.stability.charts.tau_chart`);
* accuracy against the discretisation size N (abscissa and its error against N = 64).

Writes ``benchmarks/results/stability_abscissa.json`` and prints a table.

    python benchmarks/stability_abscissa.py [--repeats 10] [--chart-points 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import jaxdelay as jd  # noqa: E402
import jaxdelay.stability as st  # noqa: E402
from jaxdelay.stability.charts import tau_chart  # noqa: E402
from jaxdelay.stability.spectrum import generator_eigenvalues  # noqa: E402


def _best(fn, *args, repeats):
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return min(ts)


def _pd_loop():
    from jaxdelay.control import DelayedPD, eq19_gains

    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    Kp, Kv = eq19_gains(jnp.diag(plant.chain.inertia_matrix(q0)), plant.motors, 100.0)
    lin = jd.linearize(jd.ClosedLoop(plant, DelayedPD(Kp, Kv), jd.reference.JointStep(q0, q0)))
    return lin.A0, lin.A1


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--chart-points", type=int, default=1000)
    parser.add_argument("--tau", type=float, default=0.2)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args(argv)
    tau = args.tau
    systems = {"printed A_L0, A_L1": jd.paper.paper_matrices(), "linearised PD loop": _pd_loop()}
    rows, timing = [], {}
    for name, (A0, A1) in systems.items():
        A0, A1 = jnp.asarray(A0), jnp.asarray(A1)
        for N in (12, 16, 24):
            sa = jax.jit(partial(st.spectral_abscissa, N=N, method=st.DenseGenerator()))
            ge = jax.jit(partial(generator_eigenvalues, N=N))
            t_sa = _best(sa, A0, A1, tau, repeats=args.repeats)
            t_eig = _best(ge, A0, A1, tau, repeats=args.repeats)
            timing[f"{name}, N={N}"] = {"total_s": t_sa, "generator_eig_s": t_eig}
            rows.append((f"abscissa, {name}, N = {N}", t_sa, f"eig {t_eig * 1e3:.1f} ms of it"))
    A0, A1 = (jnp.asarray(a) for a in systems["linearised PD loop"])
    taus = jnp.linspace(1e-3, 2.0, args.chart_points)
    t0 = time.perf_counter()
    jax.block_until_ready(tau_chart(A0, A1, taus).abscissa)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(tau_chart(A0, A1, taus).abscissa)
    t_chart = time.perf_counter() - t0
    rows.append((f"tau chart, {args.chart_points} points, one call", t_chart, "after compile"))
    rows.append((f"tau chart, {args.chart_points} points, first call", t_first, "with compile"))
    accuracy = {}
    for name, (A0, A1) in systems.items():
        dense = st.DenseGenerator()  # the dense solve at each N (the default would certify)
        ref = float(st.spectral_abscissa(A0, A1, tau, N=64, method=dense))
        accuracy[name] = {"N=64": ref}
        for N in (8, 12, 16, 20, 24, 32, 48):
            v = float(st.spectral_abscissa(A0, A1, tau, N=N, method=dense))
            accuracy[name][f"N={N}"] = v
            rows.append(
                (
                    f"accuracy, {name}, N = {N}",
                    None,
                    f"abscissa {v:.10g}, |err vs N=64| {abs(v - ref):.2g}",
                )
            )
    print(f"{'what':58s} {'time':>10s}  note")
    for what, t, note in rows:
        ts = "" if t is None else f"{t * 1e3:8.1f} ms"
        print(f"{what:58s} {ts:>10s}  {note}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "tau": tau,
        "single_abscissa": timing,
        "tau_chart": {"points": args.chart_points, "seconds": t_chart, "first_call": t_first},
        "accuracy_vs_N": accuracy,
    }
    (out / "stability_abscissa.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'stability_abscissa.json'}")


if __name__ == "__main__":
    main()
