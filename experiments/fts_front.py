"""The tracking / finite-time-stability front: PD gains learned for tracking + w * FTSMargin.

At ``problem.tau`` (0.2 s) on the step, with the optimiser of ``experiments/compare.toml``
(derivative-time parametrisation from eq. (19)'s Kp, Kv = td_init Kp), learn the gains for
``tracking + w * FTSMargin(alpha = 1, beta, T)`` (the paper's Definition 3: sup norm, the robot
weight ``state_weight(amplitude, 10 rad/s)``) for every ``beta / alpha`` in ``front.ratios``, FTS
horizon ``T`` in ``front.horizons`` and weight ``w`` in ``front.weights`` (or
``front.weights_by_horizon``); ``w = 0`` (tracking only) is learned once.

Every design is evaluated as ``compare`` does: tracking ISE on the step at ``problem.eval_dt``,
spectral abscissa, critical delay; and by :func:`jaxdelay.stability.fts` (sup norm, robot weight)
on ``[0, max(T, front.eval_t_max)]``: the polished horizon ``T*`` at every ratio, the margin
``ln(beta / alpha) - ln max_{t <= T} G`` over ``[0, T]`` of every horizon, the state that
reaches its bound first, and ``T*`` on the refined mesh (the convergence check). Eq. (19) is a
reference row.

The weight is a traced array of the loss (``tracking + w * FTSMargin``, the same sum
:meth:`DesignProblem.loss` forms with ``FTSMargin(weight=w)``): one compiled adam step serves
every weight and both ratios of a horizon (a term's ``weight`` is static, so a problem per
weight would compile the step anew each time).

When no design reaches the goal (``front.goal_*``: sup-norm FTS on ``[0, goal_horizon]`` at
``goal_ratio`` with ISE <= ``goal_ise_factor`` x the tracking-only ISE) and ``front.fallbacks``,
the goal's family is rerun at its best weight with the exact hinge (``sharpness = None``) and
from the tracking-only gains (smooth and exact hinge).

Resumable: each finished design goes into ``<out>/designs.json`` (skipped on a rerun), each
optimisation checkpoints to ``<out>/checkpoints/``. Writes ``<out>/front.json``, a markdown
table to stdout and the figure ``--figure`` (default ``docs/figures/fts_front.png``).

    python experiments/fts_front.py --config experiments/fts_front.toml --out runs/fts_front
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdelay.app.commands.common import Problem  # noqa: E402
from jaxdelay.app.config import dumps, resolve  # noqa: E402
from jaxdelay.control import DelayedPD  # noqa: E402
from jaxdelay.design import (  # noqa: E402
    FTS_BANDWIDTH,
    DesignProblem,
    FTSMargin,
    Tracking,
    learn,
    parametrization_from_name,
)
from jaxdelay.design.sweep import critical_delays  # noqa: E402
from jaxdelay.optimize import minimize  # noqa: E402
from jaxdelay.paper.fts_table import state_name  # noqa: E402
from jaxdelay.stability import RadauSteps, SupNorm, fts, state_weight  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


class SweptLoss(eqx.Module):
    """``tracking + w * FTSMargin`` of the design variables, ``w`` a traced leaf (the problem's
    own FTS weight is 1 and only switches the term on)."""

    problem: DesignProblem
    controller: DelayedPD
    parametrization: object
    w: jax.Array
    i_tracking: int = eqx.field(static=True)
    i_fts: int = eqx.field(static=True)

    def __call__(self, variables):
        c = self.parametrization.from_variables(self.controller, variables)
        values = self.problem.term_values(c)
        return values[self.i_tracking] + self.w * values[self.i_fts]


def index_of(terms, kind) -> int:
    return next(i for i, t in enumerate(terms) if isinstance(t, kind))


def read_config(path: Path):
    """``(jaxdelay Config, [front] table)``: the file less ``[front]`` goes through ``resolve``."""
    raw = tomllib.loads(path.read_text())
    front = raw.pop("front")
    overrides = [(s, k, v) for s, table in raw.items() for k, v in table.items()]
    return resolve(None, overrides), front


def with_objective(config, **kw):
    return dataclasses.replace(config, objective=dataclasses.replace(config.objective, **kw))


def gains(c: DelayedPD) -> dict:
    return {"Kp": np.asarray(c.Kp, float).tolist(), "Kv": np.asarray(c.Kv, float).tolist()}


def pd(g: dict) -> DelayedPD:
    return DelayedPD(jnp.asarray(g["Kp"], float), jnp.asarray(g["Kv"], float))


def finite_or_str(x: float):
    """JSON has no inf: ``"inf"`` for an infinite horizon."""
    x = float(x)
    return x if math.isfinite(x) else ("inf" if x > 0 else ("-inf" if x < 0 else "nan"))


class Evaluator:
    """Tracking at ``eval_dt``, abscissa, critical delay and sup-norm FTS of a gain set."""

    def __init__(self, problem: Problem, ratios, horizons, t_max: float):
        self.design = problem.design("step", dt=problem.config.problem.eval_dt)
        self.eval_dt = problem.config.problem.eval_dt
        self.R = state_weight(problem.robot.amplitude, FTS_BANDWIDTH)
        self.n = problem.robot.n
        self.ratios, self.horizons, self.t_max = ratios, horizons, t_max

    def __call__(self, c: DelayedPD, ratio: float | None = None) -> dict:
        d = self.design
        m = d.metrics(c, self.eval_dt)
        lin = d.linearize(c)
        out = {
            **gains(c),
            "tracking": float(np.mean(m.tracking)),
            "failed": bool(m.failed),
            "abscissa": float(m.abscissa),
            "critical_delay": finite_or_str(critical_delays(d, [c])[0]),
            "fts": {},
        }
        for r in self.ratios:
            per_T = {}
            for T in self.horizons:
                res = fts(lin.A0, lin.A1, d.tau, 1.0, r, norm=SupNorm(), weight=self.R,
                          t_max=self.t_max, t_final=T, method=RadauSteps())  # fmt: skip
                inside = np.asarray(res.ts) <= T
                per_T[f"{T:g}"] = {
                    "margin": float(res.margin),
                    "max_growth": float(np.max(np.asarray(res.growth)[inside])),
                }
            horizon = float(res.horizon)
            row = int(res.worst_row)
            entry = {
                "horizon": finite_or_str(horizon),
                "worst_state": state_name(row, self.n) if math.isfinite(horizon) else None,
                "max_growth": float(np.max(np.asarray(res.growth))),  # on [0, t_max]
                "on": per_T,
            }
            if ratio is not None and r == ratio:  # the convergence check at the run's ratio
                fine = fts(lin.A0, lin.A1, d.tau, 1.0, r, norm=SupNorm(), weight=self.R,
                           t_max=self.t_max, method=RadauSteps().refined())  # fmt: skip
                entry["horizon_refined"] = finite_or_str(fine.horizon)
            out["fts"][f"{r:g}"] = entry
        return out


def horizon_of(design: dict, ratio: float) -> float:
    return float(design["fts"][f"{ratio:g}"]["horizon"])  # "inf" -> inf


def margin_of(design: dict, ratio: float, T: float) -> float:
    return design["fts"][f"{ratio:g}"]["on"][f"{T:g}"]["margin"]


def key_of(ratio, T, w, sharpness, start, lr=None) -> str:
    tail = "" if lr is None else f"_lr{lr:g}"
    return f"r{ratio:g}_T{T:g}_w{w:g}_p{sharpness or 'exact'}_{start}{tail}"


def save_json(path: Path, data) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(HERE / "fts_front.toml"))
    parser.add_argument("--out", default="runs/fts_front")
    parser.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "fts_front.png"))
    parser.add_argument("--progress", action="store_true", help="adam's progress line (stderr)")
    args = parser.parse_args(argv)
    t_all = time.perf_counter()
    config, front = read_config(Path(args.config))
    out = Path(args.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(dumps(config) + "\n# [front]\n# " + json.dumps(front) + "\n")
    ratios = [float(r) for r in front["ratios"]]
    horizons = [float(T) for T in front["horizons"]]
    by_T = {float(k): v for k, v in front.get("weights_by_horizon", {}).items()}
    t_max = max([float(front.get("eval_t_max", 5.0)), *horizons])
    g_ratio, g_T = float(front["goal_ratio"]), float(front["goal_horizon"])
    g_factor = float(front["goal_ise_factor"])
    if g_T not in horizons or g_ratio not in ratios:
        raise SystemExit("front.goal_ratio / goal_horizon must be among front.ratios / horizons")

    o = config.optimize
    par = parametrization_from_name(o.parametrization)
    opt = dict(learning_rate=o.learning_rate, b1=o.b1, max_steps=o.steps, patience=o.patience,
               rtol=o.rtol, clip_norm=o.clip_norm, checkpoint_every=o.checkpoint_every,
               progress=args.progress)  # fmt: skip
    base = Problem.of(config)
    formula = base.formula_gains()
    start = base.start_gains(formula)
    evaluate = Evaluator(base, ratios, horizons, t_max)

    designs_file = out / "designs.json"
    designs = json.loads(designs_file.read_text()) if designs_file.exists() else {}
    done_before = set(designs)

    def record(key, d):
        designs[key] = d
        save_json(designs_file, designs)

    def log(msg):
        print(msg, flush=True)

    # references: eq. (19) and the tracking-only design (w = 0, learned once)
    if "eq19" not in designs:
        log("evaluating eq. (19)")
        record("eq19", {"kind": "eq. (19)", **evaluate(formula)})
    if "tracking_only" not in designs:
        log("learning the tracking-only design (w = 0)")
        tr_problem = Problem.of(with_objective(config, fts=0.0)).design("step")
        res = learn(tr_problem, start, par, checkpoint=out / "checkpoints" / "tracking_only.ckpt",
                    **opt)  # fmt: skip
        ev = evaluate(res.params)
        record("tracking_only", {"kind": "tracking only", "w": 0.0, **optimizer(res), **ev})
        log(f"  tracking only: {res.steps} steps ({res.stopped}), {res.seconds:.1f} s, "
            f"ISE {ev['tracking']:.4g}")  # fmt: skip
    ise_tr = designs["tracking_only"]["tracking"]
    tracking_gains = pd(designs["tracking_only"])

    problems: dict = {}

    def problem_for(ratio, T, sharpness):
        k = (ratio, T, sharpness)
        if k not in problems:
            cfg = with_objective(config, fts=1.0, alpha=1.0, beta=ratio, fts_target=T,
                                 fts_norm="sup", fts_sharpness=sharpness or 0.0)  # fmt: skip
            problems[k] = Problem.of(cfg).design("step")
        return problems[k]

    def run(ratio, T, w, sharpness, start_name, lr=None):
        key = key_of(ratio, T, w, sharpness, start_name, lr)
        if key in designs:
            return designs[key]
        p = problem_for(ratio, T, sharpness)
        fts_term = p.terms[index_of(p.terms, FTSMargin)]
        assert isinstance(fts_term.norm, SupNorm) and fts_term.sharpness == sharpness
        c0 = start if start_name == "eq19" else tracking_gains
        loss = SweptLoss(p, c0, par, jnp.asarray(w, float), index_of(p.terms, Tracking),
                         index_of(p.terms, FTSMargin))  # fmt: skip
        t = time.perf_counter()
        settings = opt if lr is None else {**opt, "learning_rate": lr}
        res = minimize(loss, par.to_variables(c0), checkpoint=out / "checkpoints" / f"{key}.ckpt",
                       **settings)  # fmt: skip
        wall = time.perf_counter() - t
        c = par.from_variables(c0, res.params)
        term = p.term_values(c)
        ev = evaluate(c, ratio)
        d = {
            "kind": "tracking + w FTS", "ratio": ratio, "horizon_T": T, "w": w,
            "sharpness": sharpness, "start": start_name,
            "learning_rate": settings["learning_rate"], **optimizer(res),
            "wall_with_compile": wall, "hinge_final": float(term[index_of(p.terms, FTSMargin)]),
            **ev,
        }  # fmt: skip
        record(key, d)
        fi = d["fts"][f"{ratio:g}"]
        log(f"  done {key}: {res.steps} steps ({res.stopped}, {res.skipped} skipped), "
            f"{res.seconds:.1f} s, ISE {ev['tracking']:.4g}, T* {fi['horizon']} "
            f"({fi['worst_state']}), margin[0,{T:g}] {margin_of(d, ratio, T):.3g}")  # fmt: skip
        return d

    plan = [(r, T, float(w)) for T in horizons for r in ratios
            for w in by_T.get(T, front["weights"])]  # fmt: skip
    sharp = config.objective.fts_sharpness or None
    for i, (r, T, w) in enumerate(plan):
        log(f"[{i + 1}/{len(plan)}] beta/alpha = {r:g}, T = {T:g} s, w = {w:g}"
            + (" (done)" if key_of(r, T, w, sharp, "eq19") in designs else ""))  # fmt: skip
        run(r, T, w, sharp, "eq19")

    def reaches_goal(d):
        return horizon_of(d, g_ratio) > g_T and d["tracking"] <= g_factor * ise_tr

    sweep_hits = [k for k, d in designs.items() if k.endswith("_eq19") and reaches_goal(d)
                  and d.get("sharpness") == sharp]  # fmt: skip
    fallbacks = front.get("fallbacks", "if_missed")
    if fallbacks not in ("always", "if_missed", "never"):
        raise SystemExit("front.fallbacks must be 'always', 'if_missed' or 'never'")
    if fallbacks == "always" or (fallbacks == "if_missed" and not sweep_hits):
        fam = [designs[key_of(g_ratio, g_T, float(w), sharp, "eq19")]
               for w in by_T.get(g_T, front["weights"])]  # fmt: skip
        fts_ok = [d for d in fam if horizon_of(d, g_ratio) > g_T]
        # the best weight: the lowest ISE among the FTS designs, else the largest FTS horizon
        best = (
            min(fts_ok, key=lambda d: d["tracking"])
            if fts_ok
            else max(fam, key=lambda d: (horizon_of(d, g_ratio), -d["tracking"]))
        )
        w_best = best["w"]
        log(
            f"the sweep {'reaches' if sweep_hits else 'misses'} the goal; the exact hinge and "
            f"the warm start from the tracking-only gains at w = {w_best:g}"
        )
        for s, st in ((None, "eq19"), (sharp, "tracking"), (None, "tracking")):
            log(f"[fallback] w = {w_best:g}, sharpness = {s}, start = {st}")
            run(g_ratio, g_T, w_best, s, st)

    # further runs of the goal's family: [[front.extra]] w, sharpness (0: exact), start
    # ("eq19" | "tracking"), learning_rate (optional)
    for e in front.get("extra", []):
        lr = e.get("learning_rate")
        s_e = float(e.get("sharpness", 0.0)) or None
        log(f"[extra] w = {e['w']:g}, sharpness = {s_e}, start = {e['start']}, lr = {lr}")
        run(g_ratio, g_T, float(e["w"]), s_e, e["start"], None if lr is None else float(lr))

    summary = summarise(designs, ratios, horizons, g_ratio, g_T, g_factor, ise_tr, reaches_goal)
    previous = []
    if (out / "front.json").exists():
        previous = json.loads((out / "front.json").read_text())["summary"].get("invocations", [])
    summary["invocations"] = [*previous, {
        "wall_seconds": time.perf_counter() - t_all,
        "designs_computed": sorted(set(designs) - done_before),
    }]  # fmt: skip
    summary["wall_seconds_all_invocations"] = sum(i["wall_seconds"] for i in summary["invocations"])
    save_json(out / "front.json", {"designs": designs, "summary": summary})
    print_table(designs, g_ratio, g_T)
    print()
    for line in summary["findings"]:
        print("- " + line)
    figure(designs, ratios, horizons, g_ratio, g_T, g_factor, ise_tr, Path(args.figure), t_max)
    print(f"wrote {out / 'front.json'}, {args.figure} "
          f"({time.perf_counter() - t_all:.0f} s this invocation)")  # fmt: skip


def optimizer(res) -> dict:
    return {
        "steps": int(res.steps),
        "stopped": str(res.stopped),
        "skipped": int(res.skipped),
        "seconds": float(res.seconds),
        "initial_loss": float(res.losses[0]),
        "best_loss": float(res.best_loss),
    }


def summarise(designs, ratios, horizons, g_ratio, g_T, g_factor, ise_tr, reaches_goal) -> dict:
    hits = {k: d for k, d in designs.items() if reaches_goal(d)}
    runs = [d for d in designs.values() if "steps" in d and d["kind"] != "tracking only"]
    findings = [
        f"Tracking-only ISE {ise_tr:.4g}; the goal: sup-norm FTS on [0, {g_T:g} s] at beta/alpha "
        f"= {g_ratio:g} (T* > {g_T:g} s) with ISE <= {g_factor:g} x {ise_tr:.4g} = "
        f"{g_factor * ise_tr:.4g}."
    ]
    if hits:
        best = min(hits, key=lambda k: hits[k]["tracking"])
        findings.append(
            f"Reached by {len(hits)} design(s); the best: {best} (ISE {hits[best]['tracking']:.4g},"
            f" T* at {g_ratio:g} = {hits[best]['fts'][f'{g_ratio:g}']['horizon']})."
        )
    else:
        fts_ok = {k: d for k, d in designs.items() if horizon_of(d, g_ratio) > g_T}
        close = min(fts_ok, key=lambda k: fts_ok[k]["tracking"]) if fts_ok else None
        findings.append(
            "Not reached by any design. "
            + (f"The FTS design (T* > {g_T:g} s at {g_ratio:g}) with the lowest ISE: {close}, ISE "
               f"{fts_ok[close]['tracking']:.4g} = {fts_ok[close]['tracking'] / ise_tr:.3g} x "
               "tracking only." if close else "No design is FTS there.")
        )  # fmt: skip
    odd = []
    for k, d in designs.items():
        if d.get("failed"):
            odd.append(f"{k}: the evaluation simulation failed")
        if d.get("skipped"):
            odd.append(f"{k}: {d['skipped']} adam steps skipped by the NaN guard")
        if d.get("stopped") == "non_finite":
            odd.append(f"{k}: stopped on non-finite losses")
        if "steps" in d and d["steps"] < 30:
            odd.append(f"{k}: stopped after {d['steps']} steps ({d['stopped']})")
        for r, e in d["fts"].items():
            if "horizon_refined" in e:
                h, hr = float(e["horizon"]), float(e["horizon_refined"])
                if not (h == hr or abs(h - hr) <= 1e-6 * max(abs(h), 1e-12)):
                    odd.append(f"{k}: T* at {r} {h} vs {hr} on the refined mesh")
    for r in ratios:
        for T in horizons:
            fam = sorted((d for d in runs if d.get("ratio") == r and d.get("horizon_T") == T
                          and d.get("start") == "eq19" and d.get("sharpness") is not None),
                         key=lambda d: d["w"])  # fmt: skip
            ise = [d["tracking"] for d in fam]
            marg = [margin_of(d, r, T) for d in fam]
            if any(b < a * (1 - 1e-3) for a, b in zip(ise, ise[1:])):
                odd.append(f"beta/alpha {r:g}, T {T:g}: ISE not monotone in w: "
                           + ", ".join(f"{x:.4g}" for x in ise))  # fmt: skip
            if any(b < a - 1e-3 for a, b in zip(marg, marg[1:])):
                odd.append(f"beta/alpha {r:g}, T {T:g}: margin not monotone in w: "
                           + ", ".join(f"{x:.3g}" for x in marg))  # fmt: skip
    findings += odd or ["Nothing odd: no NaN, no skipped step, both orderings monotone in w."]
    secs = [d["seconds"] for d in runs]
    if secs:
        findings.append(
            f"{len(runs)} optimisations with the FTS term: adam loop {np.median(secs):.1f} s "
            f"median ({min(secs):.1f}-{max(secs):.1f} s; the first of each horizon and hinge "
            "includes the compilation of the step)."
        )
    return {"goal_hits": sorted(hits), "findings": findings, "tracking_only_ise": ise_tr}


def fmt_h(h) -> str:
    h = float(h)
    return "inf" if math.isinf(h) else f"{h:.4g}"


def print_table(designs, g_ratio, g_T):
    cols = ["design", "beta/alpha", "T [s]", "w", "hinge", "start", "steps", "adam [s]",
            "Kp", "Kv", "ISE", "T* at beta/alpha [s]", "T* refined", "bound reached by",
            "margin [0,T]", f"T* at {g_ratio:g}", f"margin [0,{g_T:g}] at {g_ratio:g}",
            "abscissa [1/s]", "critical delay [s]"]  # fmt: skip
    print("| " + " | ".join(cols) + " |")
    print("|---" * len(cols) + "|")
    vec = lambda v: "[" + ", ".join(f"{x:.3g}" for x in v) + "]"  # noqa: E731

    def order(kd):
        k, d = kd
        return (d.get("kind") != "eq. (19)", d.get("kind") != "tracking only",
                d.get("start", ""), d.get("sharpness") is None, d.get("horizon_T", 0),
                d.get("ratio", 0), d.get("w", 0))  # fmt: skip

    for k, d in sorted(designs.items(), key=order):
        r, T = d.get("ratio"), d.get("horizon_T")
        own = d["fts"][f"{r:g}"] if r else None
        cells = [
            d["kind"] if r is None else k,
            f"{r:g}" if r else "-",
            f"{T:g}" if T else "-",
            f"{d['w']:g}" if "w" in d else "-",
            (
                "-"
                if r is None
                else ("exact" if d["sharpness"] is None else f"p={d['sharpness']:g}")
            ),
            d.get("start", "-"),
            f"{d['steps']} ({d['stopped']})" if "steps" in d else "-",
            f"{d['seconds']:.1f}" if "seconds" in d else "-",
            vec(d["Kp"]),
            vec(d["Kv"]),
            f"{d['tracking']:.4g}",
            fmt_h(own["horizon"]) if own else "-",
            fmt_h(own.get("horizon_refined", "nan")) if own else "-",
            (own["worst_state"] or "-") if own else "-",
            f"{margin_of(d, r, T):.3g}" if r else "-",
            fmt_h(d["fts"][f"{g_ratio:g}"]["horizon"]),
            f"{margin_of(d, g_ratio, g_T):.3g}",
            f"{d['abscissa']:.4g}",
            fmt_h(d["critical_delay"]),
        ]
        print("| " + " | ".join(cells) + " |")
    # the references at every ratio
    print()
    print("| reference | beta/alpha | T* [s] | bound reached by | margin [0,1] | margin [0,5] |")
    print("|---|---|---|---|---|---|")
    for k in ("eq19", "tracking_only"):
        d = designs[k]
        for r, e in d["fts"].items():
            ms = " | ".join(f"{e['on'][T]['margin']:.3g}" for T in sorted(e["on"], key=float))
            print(
                f"| {d['kind']} | {r} | {fmt_h(e['horizon'])} | {e['worst_state'] or '-'} | {ms} |"
            )


def figure(designs, ratios, horizons, g_ratio, g_T, g_factor, ise_tr, path: Path, t_max):
    """Top row: ISE against the sup-norm T* per beta / alpha (log-log; no crossing on
    ``[0, t_max]`` drawn at ``2 t_max``). Bottom row: ISE against the margin over
    ``[0, g_T]`` at that beta / alpha (> 0: FTS there). The goal region is shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_inf = t_max * 2.0
    clip = lambda h: x_inf if math.isinf(h) else h  # noqa: E731
    fig, axes = plt.subplots(2, len(ratios), figsize=(6.4 * len(ratios), 9.6), sharey=True)
    axes = np.asarray(axes).reshape(2, len(ratios))
    colours = {T: c for T, c in zip(horizons, ("tab:blue", "tab:orange", "tab:green"))}
    all_h = [horizon_of(d, r) for d in designs.values() for r in ratios]
    x_min = max(min([h for h in all_h if h > 0] + [1e-3]) / 3, 1e-12)
    ys_all = [d["tracking"] for d in designs.values()]
    sweep = lambda d: d.get("start") == "eq19" and d.get("sharpness") is not None  # noqa: E731
    for col, r in enumerate(ratios):
        for row, (xof, xlabel) in enumerate((
            (lambda d, r=r: clip(horizon_of(d, r)),
             f"sup-norm FTS horizon T* at beta/alpha = {r:g} [s] (drawn at {x_inf:g}: no "
             f"crossing on [0, {t_max:g}])"),
            (lambda d, r=r: margin_of(d, r, g_T),
             f"margin ln(beta/alpha) - ln max G over [0, {g_T:g} s] at beta/alpha = {r:g}"),
        )):  # fmt: skip
            ax = axes[row, col]
            for T in horizons:
                fam = sorted(
                    (
                        d
                        for d in designs.values()
                        if d.get("ratio") == r and d.get("horizon_T") == T and sweep(d)
                    ),
                    key=lambda d: d["w"],
                )
                if not fam:
                    continue
                xs, ys = [xof(d) for d in fam], [d["tracking"] for d in fam]
                ax.plot(xs, ys, "o-", color=colours[T], label=f"tracking + w FTS, T = {T:g} s")
                for x, y, d in zip(xs, ys, fam):
                    ax.annotate(f"{d['w']:g}", (x, y), textcoords="offset points",
                                xytext=(4, 3 if T == horizons[0] else -9), fontsize=7,
                                color=colours[T])  # fmt: skip
            others = [d for d in designs.values() if d.get("ratio") not in (None, r) and sweep(d)]
            if others:
                ax.plot([xof(d) for d in others], [d["tracking"] for d in others], "x",
                        color="grey", alpha=0.6,
                        label="designs for the other beta/alpha, at this one")  # fmt: skip
            for d in (d for d in designs.values() if d.get("ratio") == r and not sweep(d)):
                lab = ("exact hinge" if d["sharpness"] is None else "smooth hinge") + (
                    ", from tracking only" if d["start"] == "tracking" else ", from eq. (19)"
                )
                ax.plot(xof(d), d["tracking"], "D", mfc="none", ms=8,
                        label=f"{lab} (w = {d['w']:g}, T = {d['horizon_T']:g} s, "
                              f"lr {d.get('learning_rate', 0.3):g})")  # fmt: skip
            for k, mk, lab in (("eq19", "s", "eq. (19)"), ("tracking_only", "*", "tracking only")):
                d = designs[k]
                ax.plot(xof(d), d["tracking"], mk, color="k", ms=11, label=lab)
            ylo, yhi = min(ys_all) / 1.5, max(ys_all) * 1.5
            goal_lab = f"goal: FTS on [0, {g_T:g} s], ISE <= {g_factor:g} x tracking only"
            if row == 0:
                ax.set_xscale("log")
                ax.set_xlim(x_min, x_inf * 1.5)
                ax.axvline(t_max, color="grey", lw=0.6, ls=":")
                x_goal = (g_T, x_inf * 1.5)
            else:
                ax.axvline(0.0, color="grey", lw=0.8)
                x_goal = (0.0, ax.get_xlim()[1])
            if r == g_ratio:
                ax.fill_between(x_goal, [ylo] * 2, [g_factor * ise_tr] * 2, color="tab:green",
                                alpha=0.15, label=goal_lab)  # fmt: skip
            ax.set_yscale("log")
            ax.set_ylim(ylo, yhi)
            ax.set_xlabel(xlabel, fontsize=8)
            ax.set_title(f"beta/alpha = {r:g}")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6.5, loc="upper left")
    for row in range(2):
        axes[row, 0].set_ylabel("tracking ISE on the step (eval dt = 1 ms)")
    fig.suptitle("Tracking against finite-time stability (Definition 3: sup norm, robot weight) "
                 "at tau = 0.2 s; labels: term weight w")  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
