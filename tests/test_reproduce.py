"""`jaxdelay reproduce`: the report's numbers against the paper's tables re-read by hand, closed
forms and an independent scipy solution; every verdict against its computed/printed ratio."""

import json
import math
import re

import numpy as np
import pytest
from _paper_tables import TABLE2, TABLE3, TABLE4, motor, pi_block_top, prismatic_H_ii

from jaxdelay.app.cli import main
from jaxdelay.app.report import Report
from jaxdelay.document import Row, Section


@pytest.fixture(scope="module")
def report_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    sections = ["model", "actuators", "gains", "printed_stability"]  # simulation: own test
    assert main(["reproduce", "--out", str(out), "--sections", *sections]) == 0
    assert (out / "report.md").read_text().startswith("# jaxdelay reproduction report")
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]
    return json.loads((out / "report.json").read_text())


def _rows(report, key):
    (section,) = [s for s in report["sections"] if s["key"] == key]
    return {r["quantity"]: r for r in section["rows"]}, section


def _eq7(i):
    """Eq. (7) with F = 0 for actuator i (0-based), in plain Python."""
    R, J, Nv, CM, CE, Nm = motor(i)
    return {"a22": -(CM * CE / R) / J, "b2": CM / (Nv * J * R), "d2": -1.0 / (Nv * J * Nm)}


def _verdict(printed, computed, rtol):
    """The report's rule, restated: reproduced iff |computed / printed - 1| <= rtol."""
    if printed is None:
        return "not printed"
    if printed == 0.0:
        return "reproduced" if abs(computed) <= rtol else "differs"
    return "reproduced" if abs(computed / printed - 1.0) <= rtol else "differs"


def test_every_verdict_follows_the_computed_to_printed_ratio(report_json):
    rows = [r for s in report_json["sections"] for r in s["rows"]]
    assert len(rows) >= 30
    for r in rows:
        assert r["status"] == _verdict(r["printed"], r["computed"], r["rtol"]), r
        if r["printed"] not in (None, 0.0):
            assert r["ratio"] == pytest.approx(r["computed"] / r["printed"], rel=1e-15)


def test_actuator_rows_are_eq7_on_table2_beside_table3(report_json):
    rows, section = _rows(report_json, "actuators")
    (table2,) = [t for t in section["tables"] if t["caption"].startswith("Table 2")]
    for i in range(5):
        assert table2["rows"][i][1:7] == [TABLE2[k][i] for k in table2["columns"][1:7]]
        for key, value in _eq7(i).items():
            row = rows[f"actuator {i + 1} {key}"]
            assert row["printed"] == TABLE3[key][i]
            assert row["computed"] == pytest.approx(value, rel=1e-12)
    # the verdicts by hand: eq. (7) reproduces 7 of 15 entries; d2 never (Table 3 prints it
    # positive), actuator 3 is off by 10x (a22) and 100x (b2)
    by_hand = [
        f"actuator {i + 1} {key}"
        for i in range(5)
        for key, value in _eq7(i).items()
        if abs(value / TABLE3[key][i] - 1) <= 5e-3
    ]
    assert [q for q, r in rows.items() if r["status"] == "reproduced"] == by_hand
    assert len(by_hand) == 7 and not any(q.endswith("d2") or " 3 " in q for q in by_hand)
    # actuator 4's b2 = C_M / (N_v J_M R_R) needs N_v = C_M / (b2 J_M R_R) ~ 974 instead of 994
    note = rows["actuator 4 b2"]["note"]
    nv = float(re.search(r"N_v = ([0-9.]+) instead of 994", note).group(1))
    R, J, _, CM, _, _ = motor(3)
    assert nv == pytest.approx(CM / (TABLE3["b2"][3] * J * R), rel=1e-3)


def test_gain_rows_are_eq19_by_hand(report_json):
    """Kv from Table 4's Kp, eq. (19) as printed and by critical damping, for the prismatic
    joints 1, 2 and 4, whose H_ii is the mass they carry (Table 1): 1.01, 0.81, 0.11 kg."""
    rows, _ = _rows(report_json, "gains")
    for i in (0, 1, 3):
        R, J, Nv, CM, CE, Nm = motor(i)
        J_eff = prismatic_H_ii(i) + Nv * Nm * J
        Kp = TABLE4["Kp"][i]
        printed_formula = 2 * math.sqrt(Kp * J_eff * R) / (Nm * CM) - Nv * CE  # F = 0
        critical = 2 * math.sqrt(Kp * J_eff * R / (Nm * CM)) - Nv * CE
        for label, value in (
            ("eq. (19) as printed", printed_formula),
            ("critical damping", critical),
        ):
            row = rows[f"joint {i + 1} Kv, {label}"]
            assert row["printed"] == TABLE4["Kv"][i]
            assert row["computed"] == pytest.approx(value, rel=1e-9)
            assert row["computed"] < 0 < row["printed"] and row["status"] == "differs"


def test_report_rows_and_sections():
    r = Row("x", 2.0, 2.009)
    assert r.status == "reproduced" and abs(r.ratio - 1.0045) < 1e-12
    assert Row("x", 2.0, 2.02).status == "differs"
    assert Row("x", None, 1.0).status == "not printed"
    rep = Report("t")
    rep.add(Section("a", "A"))
    with pytest.raises(ValueError, match="already has a section 'a'"):
        rep.add(Section("a", "A again"))


def test_unknown_section_is_an_error(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--sections", "nope"]) == 2
    assert "unknown report section" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_printed_stability_rows_against_closed_forms(report_json):
    """lambda_max(Pi) of the printed matrices is the top eigenvalue of the decoupled states-9-10
    block: A_L0 = [[0, 1], [0, -4.2e6]], A_L1 = [[0, 1], [0, -3.2e5]] give (theorem variant)
    [[1, 1], [1, r]] with r = 2 (-4.2e6) + 1 + (3.2e5)^2 + 1, so lambda_max = r + 1/(r - 1) + ...;
    beta / alpha = 3 / 2.5 = 1 + tau, so the horizon of (23) is 0, not 3.9e-8 s."""
    rows, _ = _rows(report_json, "printed_stability")
    top = pi_block_top(-4.2e6, -3.2e5)
    lam = rows["lambda_max(Pi), Pi with A1^T A1 (theorem)"]
    assert lam["computed"] == pytest.approx(top, rel=1e-13)
    assert lam["printed"] == 4.1e7 and lam["status"] == "differs"
    t_est = rows["T_est: horizon of condition (23) [s]"]
    assert t_est["printed"] == 3.9e-8 and t_est["computed"] == 0.0 and t_est["status"] == "differs"


def _pid_joint1_error(tau, ts, t_step=1.0):
    """Normalised step error of joint 1 under the section's PID, independently of jaxdelay.

    Joint 1 of the paper robot is prismatic along a fixed axis and carries every link, so it is
    exactly decoupled (H_1j = 0, h_1 = 0) with H_11 = sum of Table 1's masses. With eq. (5)
    (F = 0, L_R = 0, U = R_R I_R + N_v C_E q'): J_eff q'' = (N_m C_M / R_R) (U - N_v C_E q'),
    J_eff = H_11 + N_v N_m J_M; PID U = Kp e + Ki z, z' = e, e = r(t) - q(t - tau),
    Kp = 5 N_v C_E, Ki = 5 Kp / 4. Solved by the method of steps with scipy's Radau.
    """
    from scipy.integrate import solve_ivp

    R, J, Nv, CM, CE, Nm = motor(0)
    g, k = Nm * CM / (R * (prismatic_H_ii(0) + Nv * Nm * J)), Nv * CE
    Kp, pieces = 5 * k, []
    Ki = 5 * Kp / 4

    def q(t):  # the joint rests at q = 0 (normalised) until the step
        for a, b, sol in pieces:
            if a <= t <= b + 1e-12:
                return sol.sol(t)[0]
        return 0.0

    def rhs(t, y):
        e = 1.0 - (q(t - tau) if tau > 0 else y[0])
        return [y[1], g * (Kp * e + Ki * y[2] - k * y[1]), e]

    t0, y0, h = t_step, [0.0, 0.0, 0.0], tau if tau > 0 else ts[-1]
    while t0 < ts[-1]:
        t1 = min(t0 + h, ts[-1])
        sol = solve_ivp(
            rhs, (t0, t1), y0, method="Radau", rtol=1e-11, atol=1e-14, dense_output=True
        )
        pieces.append((t0, t1, sol))
        t0, y0 = t1, sol.y[:, -1]
    return np.array([1.0 - q(t) if t >= t_step else 0.0 for t in ts])


def _rms(e):
    return float(np.sqrt(np.mean(np.square(e))))


@pytest.mark.slow
def test_simulation_section_short(tmp_path):
    """(Slow, 2-2.5 min: the closed forms of the proposed law are also checked, on the loop
    itself, by tests/test_closed_loop.py.) Short runs of every simulation against closed forms:
    the proposed law at tau = 0 makes
    every joint's error obey e'' + 10 e' + 25 e = 0 (exact model, Kp = 25, Kv = 10), so all joints
    share one normalised RMS error, (1 + 5 s) e^{-5 s} after the step and (2 pi 0.1) t e^{-5 t}
    for the sinusoid; joint 1 under PID against an independent scipy solution, tau = 0 and 0.2."""
    import jaxdelay as jd
    from jaxdelay.paper.simulation_section import simulation_section

    t1, dt, tau = 1.5, 5e-3, 0.2
    sec = simulation_section(
        jd.paper_plant(),
        jd.paper.PAPER_Q0,
        tau=tau,
        t_joint=t1,
        t_path=1.0,
        dt=dt,
        check_tolerance=False,
    )
    from jaxdelay.app.report import figure_path

    report = Report("test")
    report.add(sec)
    report.write(tmp_path)
    for fig in sec.figures:
        assert (tmp_path / figure_path(fig)).stat().st_size > 10_000
    assert (tmp_path / "simulation.npz").exists()
    rms = {(r[0], r[1], r[2]): np.asarray(r[3:]) for r in sec.tables[0].rows}
    proposed = "proposed (eqs. 17+20)"
    ts = np.linspace(0.0, t1, round(t1 / dt) + 1)
    s = ts - 1.0
    step = _rms(np.where(s >= 0, (1 + 5 * s) * np.exp(-5 * np.maximum(s, 0)), 0.0))
    np.testing.assert_allclose(rms["step", proposed, 0.0], step, rtol=1e-6)
    sinus = _rms(2 * np.pi * 0.1 * ts * np.exp(-5 * ts))
    np.testing.assert_allclose(rms["sinusoid", proposed, 0.0], sinus, rtol=1e-5)
    for delay in (0.0, tau):
        truth = _rms(_pid_joint1_error(delay, ts))
        assert rms["step", "PID", delay][0] == pytest.approx(truth, rel=1e-5)
    # the claim's verdict is the one the table's numbers give
    for finding, ref in zip(sec.findings, ("step", "sinusoid")):
        c0, c1 = rms[ref, proposed, 0.0].mean(), rms[ref, proposed, tau].mean()
        holds = c1 < rms[ref, "PID", tau].mean() and c1 <= 1.1 * c0
        assert finding.startswith(ref) and ("does not hold" not in finding) == holds
