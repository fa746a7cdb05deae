"""`jaxdelay reproduce`: report files, structure and the key printed-vs-computed verdicts."""

import json

import pytest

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


def test_actuator_verdicts(report_json):
    rows, section = _rows(report_json, "actuators")
    assert rows["actuator 1 b2"]["status"] == "reproduced"
    assert rows["actuator 5 a22"]["status"] == "reproduced"
    assert rows["actuator 1 d2"]["status"] == "differs"
    assert "N_v = 973.9" in rows["actuator 4 b2"]["note"]
    assert any("A_i[1,0] = 1" in f for f in section["findings"])


def test_gain_verdicts(report_json):
    rows, section = _rows(report_json, "gains")
    kv = rows["joint 1 Kv, critical damping"]
    assert kv["status"] == "differs" and kv["computed"] < 0 < kv["printed"]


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


def test_printed_stability_verdicts(report_json):
    rows, _ = _rows(report_json, "printed_stability")
    lam = rows["lambda_max(Pi), Pi with A1^T A1 (theorem)"]
    # Pi's top eigenvalue is dominated by (A_L1)_{10,10}^2 = (3.2e5)^2 as printed
    assert lam["status"] == "differs" and abs(lam["computed"] / 3.2e5**2 - 1) < 1e-2
    assert rows["T_est: horizon of condition (23) [s]"]["computed"] == 0.0


def test_simulation_section_short(tmp_path):
    """Short runs of every simulation: figures and arrays written, claims stated with numbers."""
    import jaxdelay as jd
    from jaxdelay.paper.simulation_section import simulation_section

    sec = simulation_section(
        jd.paper_plant(),
        jd.paper.PAPER_Q0,
        t_joint=1.5,
        t_path=1.0,
        dt=5e-3,
        check_tolerance=False,
    )
    from jaxdelay.app.report import Report, figure_path

    report = Report("test")
    report.add(sec)
    report.write(tmp_path)
    for fig in sec.figures:
        assert (tmp_path / figure_path(fig)).stat().st_size > 10_000
    assert (tmp_path / "simulation.npz").exists()
    rms = {(r[0], r[1], r[2]): r[3:] for r in sec.tables[0].rows}
    # PID loses accuracy to the delay (its error grows), never diverges
    assert min(rms["step", "PID", 0.2]) > max(rms["step", "PID", 0.0])
    assert any("claim" in f for f in sec.findings)
