"""Cost and convergence of the exact finite-time-stability measure (jaxdelay.stability.fts).

On the paper's loop linearised under the eq. (19) PD, the PID and the learned PD, tau = 0.2 s,
robot weight:

* cost of one :func:`~jaxdelay.stability.fts` (sup norm: the fundamental matrix segment by
  segment, the polished horizon and the maximiser) on [0, 1] s and [0, 10] s against one
  :func:`~jaxdelay.stability.spectral_abscissa` call (the default polished path, and the dense
  N = 24 generator the goal was first set against), same loop, same process, and its compile
  time; beside it the M2 norm on the same collocation (``m2_collocation``) and on the stacked
  method of steps (cost ~ (t_max / tau)^2);
* convergence: sup-norm G at a few times on the default mesh and the refined one.

Writes ``benchmarks/results/fts.json`` and prints a table. ``--quick`` leaves out the stacked
M2 cost on [0, 10] s.

    python benchmarks/fts.py [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
from functools import partial
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import best_time, timed  # noqa: E402

import jaxdelay as jd  # noqa: E402
import jaxdelay.stability as st  # noqa: E402
from jaxdelay.paper.fts_table import BANDWIDTH, learned_pd, loop_matrices  # noqa: E402
from jaxdelay.paper.model_stability_section import build_controllers  # noqa: E402
from jaxdelay.paper.references import AMPLITUDE  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tau", type=float, default=0.2)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args(argv)
    tau = args.tau
    plant, q0 = jd.paper_plant(), jd.paper.PAPER_Q0
    ctrls = build_controllers(plant, q0)
    loops = {
        "eq. (19) PD": loop_matrices(plant, ctrls["pd"], q0),
        "PID": loop_matrices(plant, ctrls["pid"], q0),
        "learned PD": loop_matrices(plant, learned_pd(), q0),
    }
    rows, cost, conv = [], {}, {}
    for name, (A0, A1, nz) in loops.items():
        R = st.state_weight(AMPLITUDE, BANDWIDTH, controller_states=nz)
        A0, A1 = jnp.asarray(A0), jnp.asarray(A1)
        abscissae = {}
        for kind, method in (("polished", None), ("dense", st.DenseGenerator())):
            a = jax.jit(partial(st.spectral_abscissa, N=24, method=method))
            run_a = lambda a=a, A0=A0, A1=A1: jax.block_until_ready(a(A0, A1, tau))  # noqa: E731
            _, compile_a = timed(run_a)
            abscissae[kind] = (best_time(run_a, args.repeats), compile_a)
        (t_a, c_a), (t_dense, _) = abscissae["polished"], abscissae["dense"]
        cases = [
            ("sup", st.SupNorm(), st.RadauSteps()),
            ("M2", st.M2(), st.RadauSteps()),
            ("M2 stacked", st.M2(), st.MethodOfSteps()),
        ]
        for label, norm, method in cases:
            for t_max in (1.0, 10.0):
                if args.quick and label == "M2 stacked" and t_max > 1.0:
                    continue

                def f(A0, A1, norm=norm, method=method, t_max=t_max, R=R):
                    return st.fts(
                        A0, A1, tau, 1.0, 2.0, norm=norm, weight=R, t_max=t_max, method=method
                    )

                f = jax.jit(f)
                run = lambda f=f, A0=A0, A1=A1: jax.block_until_ready(f(A0, A1).margin)  # noqa: E731
                _, c_f = timed(run)
                t_f = best_time(run, args.repeats)
                key = f"{name}, {label}, t_max={t_max:g}"
                cost[key] = {
                    "fts_s": t_f, "fts_compile_s": c_f, "abscissa_s": t_a,
                    "abscissa_compile_s": c_a, "ratio": t_f / t_a,
                    "dense_abscissa_s": t_dense, "ratio_dense": t_f / t_dense,
                }  # fmt: skip
                rows.append(
                    (
                        f"cost {key}",
                        f"fts {t_f * 1e3:.0f} ms (compile {c_f:.1f} s); abscissa polished "
                        f"{t_a * 1e3:.1f} ms (ratio {t_f / t_a:.1f}), dense N=24 "
                        f"{t_dense * 1e3:.0f} ms (ratio {t_f / t_dense:.1f})",
                    )
                )
        ts = np.array([1e-7, 1e-6, 1e-3, 0.1, 0.3, 0.5, 0.95])
        conv[name] = {"ts": ts.tolist()}
        for label, method in (("default", st.RadauSteps()), ("refined", st.RadauSteps().refined())):
            g = np.asarray(st.worst_case_growth(A0, A1, tau, ts, weight=R, method=method))
            conv[name][label] = g.tolist()
            rows.append((f"sup G {name}, {label}", ", ".join(f"{v:.10g}" for v in g)))
        change = np.max(np.abs(np.array(conv[name]["refined"]) / conv[name]["default"] - 1))
        conv[name]["max_relative_change"] = float(change)
        rows.append((f"sup G {name}, refined / default - 1", f"{change:.1e}"))
    for what, note in rows:
        print(f"{what:44s} {note}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load": os.getloadavg()[0],
        },
        "tau": tau,
        "cost": cost,
        "convergence": conv,
    }
    (out / "fts.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'fts.json'}")


if __name__ == "__main__":
    main()
