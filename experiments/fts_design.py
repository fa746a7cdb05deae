"""README table "Exact FTS as a design objective": eq. (19), learned without and with the FTS term.

Without: the learned gains of ``jaxdelay compare --config experiments/compare.toml`` (tracking
only; :data:`jaxdelay.paper.fts_table.LEARNED_PD`). With: the run of
``jaxdelay optimize --config experiments/fts_design.toml --out runs/fts_design`` (same problem
and optimiser, plus the ``fts`` term). Each gain set is evaluated on the step at dt = 1 ms
(tracking), the linearised loop (spectral abscissa, critical delay, Theorem 1 at alpha = 1,
beta = 2) and exact FTS (horizon at beta / alpha = 2, max G and margin over [0, 1 s], by the
method of steps and on its refined mesh). Writes ``<run>/fts_table.json`` and prints a
markdown table.

    python experiments/fts_design.py --learned runs/fts_design
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdelay.app.commands.common import Problem  # noqa: E402
from jaxdelay.app.config import resolve  # noqa: E402
from jaxdelay.control import DelayedPD  # noqa: E402
from jaxdelay.design import FTS_BANDWIDTH  # noqa: E402
from jaxdelay.design.sweep import critical_delays  # noqa: E402
from jaxdelay.paper.fts_table import LEARNED_PD  # noqa: E402
from jaxdelay.stability import MethodOfSteps, fts, state_weight  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learned", default="runs/fts_design")
    parser.add_argument("--config", default=str(Path(__file__).parent / "fts_design.toml"))
    args = parser.parse_args(argv)
    config = resolve(args.config)
    problem = Problem.of(config)
    design = problem.design("step", dt=config.problem.eval_dt)
    pd = lambda g: DelayedPD(jnp.asarray(g["Kp"]), jnp.asarray(g["Kv"]))  # noqa: E731
    sets = {
        "eq. (19)": problem.formula_gains(),
        "learned, tracking only": pd(LEARNED_PD),
        "learned, tracking + FTS": pd(np.load(Path(args.learned) / "stages" / "optimize.npz")),
    }
    metrics = eqx.filter_jit(design.metrics)
    tc = critical_delays(design, list(sets.values()))
    R = state_weight(problem.robot.amplitude, FTS_BANDWIDTH)
    o = config.objective
    T = o.fts_target
    table = {}
    for i, (name, c) in enumerate(sets.items()):
        m = metrics(c)
        lin = design.linearize(c)
        exact, refined = (
            fts(lin.A0, lin.A1, design.tau, o.alpha, o.beta, weight=R, t_max=T, method=k)
            for k in (MethodOfSteps(), MethodOfSteps().refined())
        )
        table[name] = {
            "Kp": np.asarray(c.Kp).tolist(),
            "Kv": np.asarray(c.Kv).tolist(),
            "tracking": float(np.mean(m.tracking)),
            "abscissa": float(m.abscissa),
            "critical_delay": float(tc[i]),
            "theorem1_horizon": float(m.theorem1_horizon),
            "fts_horizon": float(exact.horizon),
            "fts_horizon_refined": float(refined.horizon),
            "fts_max_growth": float(jnp.max(jnp.where(exact.ts <= T, exact.growth, 0.0))),
            "fts_margin": float(exact.margin),
            "fts_margin_refined": float(refined.margin),
        }
    cols = list(next(iter(table.values())))[2:]
    print("| gains | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, row in table.items():
        print(f"| {name} | " + " | ".join(f"{row[c]:.3g}" for c in cols) + " |")
    for name, row in table.items():
        print(name, "Kp", np.round(row["Kp"], 4), "Kv", np.round(row["Kv"], 4))
    out = Path(args.learned) / "fts_table.json"
    out.write_text(json.dumps(table, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
