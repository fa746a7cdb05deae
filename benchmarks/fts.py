"""Cost and convergence of the exact finite-time-stability measure (jaxdelay.stability.fts).

* cost of one :func:`~jaxdelay.stability.fts` grid (201 + 40 times on [0, 10] s) against one
  :func:`~jaxdelay.stability.spectral_abscissa` call, same loop, same N, same process (the
  paper's loop linearised under the eq. (19) PD and under the learned PD, tau = 0.2 s);
* convergence in N: max G and G at a few times, N = 12 ... 64, with the closed-form layer bound
  of :func:`~jaxdelay.stability.layer_lower_bound` beside it.

Writes ``benchmarks/results/fts.json`` and prints a table.

    python benchmarks/fts.py [--repeats 3]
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
from _common import best_time  # noqa: E402

import jaxdelay as jd  # noqa: E402
import jaxdelay.stability as st  # noqa: E402
from jaxdelay.paper.fts_table import BANDWIDTH, learned_pd, loop_matrices  # noqa: E402
from jaxdelay.paper.model_stability_section import build_controllers  # noqa: E402
from jaxdelay.paper.references import AMPLITUDE  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tau", type=float, default=0.2)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args(argv)
    tau = args.tau
    plant, q0 = jd.paper_plant(), jd.paper.PAPER_Q0
    loops = {
        "eq. (19) PD": loop_matrices(plant, build_controllers(plant, q0)["pd"], q0),
        "learned PD": loop_matrices(plant, learned_pd(), q0),
    }
    R = st.state_weight(AMPLITUDE, BANDWIDTH)
    rows, cost, conv = [], {}, {}
    for name, (A0, A1, _) in loops.items():
        A0, A1 = jnp.asarray(A0), jnp.asarray(A1)
        for N in (16, 24):
            f = jax.jit(lambda A0, A1, N=N: st.fts(A0, A1, tau, 1.0, 2.0, weight=R, N=N).margin)
            a = jax.jit(partial(st.spectral_abscissa, N=N))
            t_f = best_time(
                lambda f=f, A0=A0, A1=A1: jax.block_until_ready(f(A0, A1)), args.repeats
            )
            t_a = best_time(
                lambda a=a, A0=A0, A1=A1: jax.block_until_ready(a(A0, A1, tau)), args.repeats
            )
            cost[f"{name}, N={N}"] = {"fts_s": t_f, "abscissa_s": t_a, "ratio": t_f / t_a}
            rows.append(
                (
                    f"cost {name}, N = {N}",
                    f"fts {t_f * 1e3:.0f} ms, abscissa {t_a * 1e3:.0f} ms, ratio {t_f / t_a:.2f}",
                )
            )
        ts = np.array([1e-6, 1e-3, 0.1, 1.0])
        lb = np.asarray(st.layer_lower_bound(A0, A1, tau, ts[:3], weight=R))
        conv[name] = {"ts": ts.tolist(), "layer_lower_bound": lb.tolist()}
        for N in (12, 16, 24, 32, 48, 64):
            g = np.asarray(st.worst_case_growth(A0, A1, tau, ts, weight=R, N=N))
            gmax = float(np.max(st.fts(A0, A1, tau, 1.0, 2.0, weight=R, N=N).growth))
            conv[name][f"N={N}"] = {"G": g.tolist(), "max_G": gmax}
            rows.append(
                (
                    f"convergence {name}, N = {N}",
                    f"max G {gmax:.5g}; G(ts) " + ", ".join(f"{v:.5g}" for v in g),
                )
            )
        rows.append((f"closed-form layer bound {name}", ", ".join(f"{v:.3g}" for v in lb)))
    for what, note in rows:
        print(f"{what:40s} {note}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "tau": tau,
        "cost": cost,
        "convergence": conv,
    }
    (out / "fts.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'fts.json'}")


if __name__ == "__main__":
    main()
