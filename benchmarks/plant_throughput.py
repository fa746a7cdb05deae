"""Cost of the paper's plant x' = f(x, u) (eq. 10) and its Jacobians, before and after the
recursive model, in one process.

*before*: the autodiff Lagrangian (``jaxdelay.model.lagrangian.lagrangian_plant``: H from
kinematic Jacobians, h from a JVP of H q' and gradients of T and V, plain autodiff through the
solve), i.e. jaxdelay's model before issue 9. *after*: ``jd.paper_plant()`` (composite-rigid-body
H, Newton-Euler h, derivatives by the implicit-function rule with analytic Newton-Euler
derivatives); *after, jacfwd through the solve*: the same recursive model differentiated by plain
autodiff, the other way to get its Jacobian.

Per-evaluation times are measured inside a jitted ``lax.scan`` whose carry feeds each evaluation
into the next (so nothing is hoisted), single state and vmapped over a batch, best of several
runs. Compile times: the scan of one evaluation, of one Jacobian, and a first ``jd.simulate`` of
the paper PID loop (ROS2, dt = 1 ms, compile + run). Writes
``benchmarks/results/plant_throughput.json`` and prints a table.

    python benchmarks/plant_throughput.py [--quick] [--batch 64] [--steps 2000] [--repeats 7]
"""

from __future__ import annotations

import argparse

import _common
import _problems
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
from jaxdelay.model.lagrangian import lagrangian_plant
from jaxdelay.model.plant import solve_coupled


def _plain_autodiff(plant):
    """f(x, u) of the recursive model without the custom derivative rule."""

    def f(x, u):
        q, qd = jd.model.split_state(x)
        return jd.model.join_state(qd, solve_coupled(plant, q, qd, u))

    return f


def _scan_cost(fn, x0, u, steps, repeats):
    """(seconds per evaluation, first call [s]) of ``fn`` chained ``steps`` times in a scan."""

    def body(x, _):
        return x + 1e-9 * fn(x, u), None

    run = jax.jit(lambda x: jax.lax.scan(body, x, None, length=steps)[0])
    _, first = _common.timed(lambda: _common.block(run(x0)))
    best = _common.best_time(lambda: _common.block(run(x0)), repeats=repeats)
    return best / steps, first


def _cases(f, with_primal=True):
    jac_x = jax.jacfwd(f, argnums=0)
    jac_u = jax.jacfwd(f, argnums=1)
    # the scan needs a (2n,) output: fold the matrices to a vector
    cases = {"f(x, u)": f} if with_primal else {}
    cases["df/dx"] = lambda x, u: jac_x(x, u).sum(axis=1)
    cases["df/du"] = lambda x, u: jac_u(x, u).sum(axis=1)
    cases["df/dx and df/du"] = lambda x, u: jac_x(x, u).sum(axis=1) + jac_u(x, u).sum(axis=1)
    return cases


def _first_simulate(plant, t1):
    loop, y0 = _problems.paper_loop()
    sim, seconds = _common.timed(
        lambda: _common.block(
            jd.simulate(
                plant,
                loop.controller,
                loop.reference,
                0.2,
                t1,
                dt=1e-3,
                x0=y0[:10],
                method="ros2",
            ).q
        )
    )
    return seconds, np.asarray(sim)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--sim-t1", type=float, default=2.0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.steps, args.repeats, args.sim_t1 = 500, 3, 0.5

    after = jd.paper_plant()
    models = {
        "before (autodiff Lagrangian)": lagrangian_plant(after),
        "after (recursive, IFT rule)": after,
        "after, jacfwd through the solve": _plain_autodiff(after),
    }
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(rng.normal(scale=0.1, size=10))
    u = jnp.asarray(rng.normal(size=5))
    xb = jnp.asarray(rng.normal(scale=0.1, size=(args.batch, 10)))
    ub = jnp.asarray(rng.normal(size=(args.batch, 5)))

    rows = []
    for model_name, model in models.items():
        # "after, jacfwd" has the same primal as "after": only its Jacobians are timed
        for case, fn in _cases(model, with_primal=isinstance(model, eqx.Module)).items():
            single, compile_single = _scan_cost(fn, x0, u, args.steps, args.repeats)
            batched_fn = jax.vmap(fn)
            batch_steps = max(args.steps // 10, 20)
            batched, _ = _scan_cost(batched_fn, xb, ub, batch_steps, args.repeats)
            rows.append(
                {
                    "model": model_name,
                    "case": case,
                    "us_per_eval": single * 1e6,
                    "us_per_state_vmapped": batched / args.batch * 1e6,
                    "first_call_s": compile_single,
                }
            )

    sims = {}
    for model_name in ("before (autodiff Lagrangian)", "after (recursive, IFT rule)"):
        seconds, states = _first_simulate(models[model_name], args.sim_t1)
        sims[model_name] = {"first_simulate_s": seconds, "states": states}
    sim_diff = float(
        np.max(
            np.abs(
                sims["after (recursive, IFT rule)"]["states"]
                - sims["before (autodiff Lagrangian)"]["states"]
            )
        )
    )

    base = {r["case"]: r for r in rows if r["model"].startswith("before")}
    for r in rows:
        r["speedup_vs_before"] = base[r["case"]]["us_per_eval"] / r["us_per_eval"]
    _common.print_table(
        ["model", "case", "us / eval", "us / state (vmap)", "first call [s]", "speed-up"],
        [
            [
                r["model"],
                r["case"],
                r["us_per_eval"],
                r["us_per_state_vmapped"],
                r["first_call_s"],
                r["speedup_vs_before"],
            ]
            for r in rows
        ],
        title=f"paper plant inside a jitted lax.scan (batch {args.batch} for vmap)",
    )
    _common.print_table(
        ["model", f"first jd.simulate, paper PID loop, ROS2 dt = 1 ms, t1 = {args.sim_t1} s [s]"],
        [[k, v["first_simulate_s"]] for k, v in sims.items()],
        title="compile + run of a first simulate",
    )
    print(f"\nmax |states after - states before| over that simulation: {sim_diff:.2e}")
    path = _common.write_json(
        "plant_throughput",
        {
            "settings": vars(args),
            "rows": rows,
            "first_simulate": {k: v["first_simulate_s"] for k, v in sims.items()},
            "simulate_max_state_difference": sim_diff,
        },
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
