"""The notebooks run top to bottom (small settings: JAXDELAY_NOTEBOOK_SMALL=1) and compute the
right numbers: after each one, a probe cell run in the same kernel reads what the notebook
computed, which is checked here against values worked out by hand from the paper's tables."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from _paper_tables import TABLE2, TABLE3, motor, pi_block_top, prismatic_H_ii

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))

#: per notebook, a cell that prints what the notebook computed as one JSON line
PROBES = {
    "01_reproduce": """
rows = {r.quantity: r for s in report.sections for r in s.rows}
print("PROBE=" + json.dumps({
    "lambda_max": check["computed"]["theorem"]["lambda_max"],
    "horizon": check["computed"]["theorem"]["horizon"],
    "actuator": {q: [r.printed, r.computed, r.status] for q, r in rows.items()
                 if q.startswith("actuator")},
}))
""",
    "02_learned_vs_formula": """
print("PROBE=" + json.dumps({"Kp": np.asarray(formula["Kp"]).tolist(),
                             "Kv": np.asarray(formula["Kv"]).tolist()}))
""",
    "03_delay_sweeps": """
lin0 = design.problem.linearize(jd.control.DelayedPD(gains["Kp"], gains["Kv"]))
print("PROBE=" + json.dumps({
    "taus": np.asarray(taus).tolist(),
    "abscissa": np.asarray(sweep["abscissa"]).tolist(),
    "stable": np.asarray(sweep["stable"]).tolist(),
    "tau_c": float(tau_c),
    "A0_plus_A1": np.asarray(lin0.A0 + lin0.A1).tolist(),
}))
""",
}


def test_there_are_three_notebooks():
    assert [p.stem for p in NOTEBOOKS] == list(PROBES)


def _run(path, tmp_path, monkeypatch) -> dict:
    monkeypatch.setenv("JAXDELAY_NOTEBOOK_SMALL", "1")
    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import json\n" + PROBES[path.stem]))
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()  # raises CellExecutionError if a cell fails
    (probe,) = [
        line[len("PROBE="):]
        for o in nb.cells[-1].outputs if o.get("name") == "stdout"
        for line in o["text"].splitlines() if line.startswith("PROBE=")
    ]  # fmt: skip
    return json.loads(probe)


def _check_reproduce(out):
    # Theorem 1 on the printed matrices: the top of the decoupled states-9-10 block; the log
    # ratio ln(beta / (alpha (1 + tau))) = ln(3 / (2.5 * 1.2)) = 0, so no horizon
    assert out["lambda_max"] == pytest.approx(pi_block_top(-4.2e6, -3.2e5), rel=1e-13)
    assert out["horizon"] == 0.0
    for i in range(5):
        R, J, Nv, CM, CE, Nm = motor(i)
        eq7 = {"a22": -(CM * CE / R) / J, "b2": CM / (Nv * J * R), "d2": -1.0 / (Nv * J * Nm)}
        for key, value in eq7.items():
            printed, computed, status = out["actuator"][f"actuator {i + 1} {key}"]
            assert printed == TABLE3[key][i] and computed == pytest.approx(value, rel=1e-12)
            assert status == ("reproduced" if abs(value / printed - 1) <= 5e-3 else "differs")


def _check_formula_gains(out):
    # eq. (19) at omega0 = 100 rad/s for the prismatic joints (H_ii = mass carried); the
    # critical-damping Kv is negative for every joint (back-EMF over-damps), so it is clipped to 0
    for i in (0, 1, 3):
        R, J, Nv, CM, CE, Nm = motor(i)
        J_eff = prismatic_H_ii(i) + Nv * Nm * J
        kp = (0.5 * 100.0) ** 2 * J_eff * R / (Nm * CM)
        assert out["Kp"][i] == pytest.approx(kp, rel=1e-12)
        assert 2 * math.sqrt(kp * J_eff * R / (Nm * CM)) - Nv * CE < 0
    assert out["Kv"] == [0.0] * len(TABLE2["R_R"])


def _check_sweep(out):
    # at tau = 0 the delay system is the ODE x' = (A0 + A1) x: its abscissa is numpy's
    assert out["taus"][0] == 0.0
    ode = float(np.max(np.linalg.eigvals(np.asarray(out["A0_plus_A1"])).real))
    assert out["abscissa"][0] == pytest.approx(ode, rel=1e-6, abs=1e-9)
    # stability at each delay (spectral abscissa) agrees with the critical delay (an independent
    # eigenvalue method) wherever the delay is not within 1 % of it
    for tau, stable in zip(out["taus"], out["stable"]):
        if abs(tau - out["tau_c"]) > 0.01 * max(out["tau_c"], 1e-3):
            assert stable == (tau < out["tau_c"]), (tau, out["tau_c"])


CHECKS = {
    "01_reproduce": _check_reproduce,
    "02_learned_vs_formula": _check_formula_gains,
    "03_delay_sweeps": _check_sweep,
}


# 02 and 03 (48 s and 82 s on 2 cores) in the slow run; their numbers are the library's, which
# the default run checks directly (test_design_problem, test_sweep)
@pytest.mark.parametrize(
    "path",
    [p if p.stem == "01_reproduce" else pytest.param(p, marks=pytest.mark.slow) for p in NOTEBOOKS],
    ids=lambda p: p.stem,
)
def test_notebook_computes_the_right_numbers(path, tmp_path, monkeypatch):
    CHECKS[path.stem](_run(path, tmp_path, monkeypatch))
