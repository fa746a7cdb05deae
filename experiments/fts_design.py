"""README table "Exact FTS as a design objective": eq. (19), learned without and with the FTS term.

Without: the learned gains of ``jaxdelay compare --config experiments/compare.toml`` (tracking
only; :data:`jaxdelay.paper.fts_table.LEARNED_PD`). With: the run of
``jaxdelay optimize --config experiments/fts_design.toml --out runs/fts_design`` (same problem
and optimiser, plus the ``fts`` term). Each gain set is evaluated on the step at dt = 1 ms
(tracking), the linearised loop (spectral abscissa, critical delay, Theorem 1 at alpha = 1,
beta = 2) and exact FTS (horizon at beta / alpha = 2 at N = 24 and 48, margin over [0, 1 s],
closed-form upper bound on the horizon). Writes ``<run>/fts_table.json`` and prints a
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

import jaxdelay as jd  # noqa: E402
from jaxdelay.app.commands.common import Problem  # noqa: E402
from jaxdelay.app.config import resolve  # noqa: E402
from jaxdelay.design import FTS_BANDWIDTH, formula_gains  # noqa: E402
from jaxdelay.design.sweep import critical_delays  # noqa: E402
from jaxdelay.paper.fts_table import LEARNED_PD, horizon_upper_bound  # noqa: E402
from jaxdelay.stability import fts, state_weight  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learned", default="runs/fts_design")
    parser.add_argument("--config", default=str(Path(__file__).parent / "fts_design.toml"))
    args = parser.parse_args(argv)
    config = resolve(args.config)
    problem = Problem.of(config)
    plant, q0 = problem.robot.plant, problem.robot.q0
    design = problem.design("step", dt=config.problem.eval_dt)
    run = np.load(Path(args.learned) / "stages" / "optimize.npz")
    sets = {
        "eq. (19)": formula_gains(plant, q0, config.problem.omega0),
        "learned, tracking only": {k: jnp.asarray(v) for k, v in LEARNED_PD.items()},
        "learned, tracking + FTS": {"Kp": jnp.asarray(run["Kp"]), "Kv": jnp.asarray(run["Kv"])},
    }
    metrics = eqx.filter_jit(design.metrics)
    tc = critical_delays(
        design, {k: jnp.stack([g[k] for g in sets.values()]) for k in ("Kp", "Kv")}
    )
    R = state_weight(design.scale, FTS_BANDWIDTH)
    o = config.objective
    ratio, T = o.beta / o.alpha, o.fts_target
    table = {}
    for i, (name, g) in enumerate(sets.items()):
        m = metrics(g)
        lin = jd.linearize(design.loop(g))
        res = {
            N: fts(
                lin.A0,
                lin.A1,
                design.tau,
                o.alpha,
                o.beta,
                weight=R,
                t_max=T,
                n_times=51,
                N=N,
            )
            for N in (24, 48)
        }
        table[name] = {
            "Kp": np.asarray(g["Kp"]).tolist(),
            "Kv": np.asarray(g["Kv"]).tolist(),
            "tracking": float(np.mean(m["tracking"])),
            "abscissa": float(m["abscissa"]),
            "critical_delay": float(tc[i]),
            "theorem1_horizon": float(m["theorem1_horizon"]),
            "fts_horizon_N24": float(res[24].horizon),
            "fts_horizon_N48": float(res[48].horizon),
            "fts_horizon_upper_bound": horizon_upper_bound(
                np.asarray(lin.A0), np.asarray(lin.A1), float(design.tau), R, ratio
            ),
            "fts_margin_N24": float(res[24].margin),
            "fts_margin_N48": float(res[48].margin),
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
