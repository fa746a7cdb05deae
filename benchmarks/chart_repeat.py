"""A repeated ``gain_chart`` call: cached (module-level jit) against a retrace per call.

``gain_chart`` used to build a new ``jax.jit`` closure on every call, so a second identical call
traced and compiled again (1.64 s in issue 12). It now calls a module-level ``eqx.filter_jit``
function, cached on the ``system`` callable, the grid shapes and ``N``. Measured on a 10-state
system (the paper's printed A_L0, A_L1 with A_L1 scaled by Kp and A_L0's diagonal shifted by
-Kv), a 4 x 4 grid at N = 24, one process:

* first call (trace + compile + run);
* a repeated call with the same ``system`` (the cached path);
* a call with a new but identical callable (a fresh ``lambda``): what every call cost before.

Writes ``benchmarks/results/chart_repeat.json`` and prints a table.

    python benchmarks/chart_repeat.py [--grid 4] [--repeats 3]
"""

from __future__ import annotations

import argparse

import _common
import jax
import jax.numpy as jnp

from jaxdelay.paper import paper_matrices
from jaxdelay.stability.charts import gain_chart


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    A0, A1 = (jnp.asarray(m) for m in paper_matrices())
    eye = jnp.eye(A0.shape[0])

    def system(kp, kv):
        return A0 - kv * eye, kp * A1

    kp = jnp.linspace(0.5, 1.5, args.grid)
    kv = jnp.linspace(0.0, 1.0, args.grid)
    tau = 0.2

    def run(fn):
        return jax.block_until_ready(gain_chart(fn, kp, kv, tau).abscissa)

    first, t_first = _common.timed(lambda: run(system))
    t_cached = _common.best_time(lambda: run(system), repeats=args.repeats)
    t_fresh = _common.best_time(lambda: run(lambda p, v: system(p, v)), repeats=args.repeats)
    again = run(system)
    assert bool(jnp.all((first == again) | (jnp.isnan(first) & jnp.isnan(again))))
    rows = [
        ("first call (trace + compile + run)", t_first, t_first / t_cached),
        ("repeated call, same system (cached)", t_cached, 1.0),
        ("call with a fresh identical lambda (retraces)", t_fresh, t_fresh / t_cached),
    ]
    _common.print_table(
        ["call", "seconds", "x cached"],
        rows,
        title=f"gain_chart, {args.grid} x {args.grid} grid, 10 states, N = 24",
    )
    path = _common.write_json(
        "chart_repeat",
        {
            "grid": args.grid,
            "N": 24,
            "states": int(A0.shape[0]),
            "first_s": t_first,
            "cached_s": t_cached,
            "fresh_lambda_s": t_fresh,
            "fresh_over_cached": t_fresh / t_cached,
        },
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
