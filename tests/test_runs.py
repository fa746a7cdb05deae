"""The optimize / sweep / compare commands end to end with tiny settings, each checked against a
truth computed here from the library's parts: the loss of the written gains recomputed from a
design built by hand, the written critical delays against the spectrum on either side, a resumed
sweep bit-identical to the uninterrupted one, the report's ratios from the written metrics."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app.cli import main
from jaxdelay.control import DelayedPD, eq19_gains
from jaxdelay.design import pd_design
from jaxdelay.loop.linearization import linearize
from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.references import AMPLITUDE, paper_reference
from jaxdelay.paper.robot import paper_plant
from jaxdelay.stability import spectral_abscissa

TINY = [
    "--set", "problem.t1=0.2", "--set", "problem.dt=0.01", "--set", "problem.eval_dt=0.01",
    "--set", "objective.N=12",
]  # fmt: skip


def _run(*args):
    return main([*args, *TINY])


def _gains(d):
    return {k: jnp.asarray(v) for k, v in d.items()}


@pytest.fixture(scope="module")
def optimize_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "opt"
    assert _run("optimize", "--out", str(out), "--steps", "2") == 0
    return out


def test_optimize_writes_gains_whose_loss_is_the_reported_one(optimize_dir, capsys):
    files = {p.name for p in optimize_dir.iterdir()}
    assert {"config.toml", "metrics.json", "arrays.npz", "report.md", "figures", "stages"} <= files
    m = json.loads((optimize_dir / "metrics.json").read_text())
    assert m["optimizer"]["steps"] == 2 and set(m["metrics"]) == {"eq. (19)", "learned"}
    # the design the config describes, built here from the library's parts
    plant, q0 = paper_plant(), jnp.asarray(PAPER_Q0)
    design = pd_design(plant, paper_reference("step", plant, q0), 0.2, 0.2, 0.01, AMPLITUDE, N=12)
    # eq. (19) of H_ii(q0) and the motors; the learned gains' loss is the optimiser's best loss
    Kp, Kv = eq19_gains(jnp.diag(plant.chain.inertia_matrix(q0)), plant.motors, 100.0)
    np.testing.assert_allclose(m["gains"]["eq. (19)"]["Kp"], Kp, rtol=1e-12)
    np.testing.assert_allclose(m["gains"]["eq. (19)"]["Kv"], Kv, rtol=1e-12, atol=1e-300)
    loss = float(design.loss(_gains(m["gains"]["learned"])))
    assert loss == pytest.approx(m["optimizer"]["best_loss"], rel=1e-9)
    assert loss == pytest.approx(np.mean(m["metrics"]["learned"]["tracking"]), rel=1e-9)  # dt equal
    # a rerun loads every stage; another configuration in the same directory is refused
    stage = optimize_dir / "stages" / "optimize.npz"
    before = stage.stat().st_mtime_ns
    assert _run("optimize", "--out", str(optimize_dir), "--steps", "2") == 0
    assert stage.stat().st_mtime_ns == before
    assert json.loads((optimize_dir / "metrics.json").read_text()) == m
    capsys.readouterr()
    assert _run("optimize", "--out", str(optimize_dir), "--steps", "3") == 2
    assert "optimize.steps: 2 there, 3 now" in capsys.readouterr().err
    assert stage.stat().st_mtime_ns == before


def test_sweep_critical_delays_bracket_the_spectrum_and_resume_bit_identically(
    optimize_dir, tmp_path
):
    out = tmp_path / "sweep"
    args = [
        "sweep", "--out", str(out), "--num", "4",
        "--set", "sweep.chunk=2", "--set", "sweep.t1=0.2", "--set", "sweep.dt=0.01",
        "--set", "sweep.tau_max=0.4", "--set", f"sweep.learned='{optimize_dir}'",
        "--set", "sweep.map_kp=[1.0, 8.0]", "--set", "sweep.map_kv=[0.0, 1.0]",
    ]  # fmt: skip
    assert _run(*args) == 0
    m = json.loads((out / "metrics.json").read_text())
    with np.load(out / "arrays.npz") as a:
        first = {k: a[k] for k in a.files}
    # the learned gains' critical delay: stable just below it, unstable just above, by the
    # Chebyshev spectrum (another method than the eigenvalue crossing the sweep uses)
    plant, q0 = paper_plant(), jnp.asarray(PAPER_Q0)
    design = pd_design(plant, paper_reference("step", plant, q0), 0.2, 0.2, 0.01, AMPLITUDE, N=24)
    learned = m["gain_sets"]["learned"]
    tc = learned["critical_delay"]
    assert 0 < tc < np.inf
    lin = linearize(design.loop(_gains({"Kp": learned["Kp"], "Kv": learned["Kv"]})))
    below, above = (
        float(spectral_abscissa(lin.A0, lin.A1, t, N=24)) for t in (0.99 * tc, 1.01 * tc)
    )
    assert below < 0 < above, (below, above)
    for name in m["gain_sets"]:
        np.testing.assert_array_equal(
            first[f"{name}/stable"], first["tau"] < m["gain_sets"][name]["critical_delay"]
        )
    # an interrupted run (a chunk and the results missing) resumes to the same bits
    (out / "stages" / "sweep_eq_19_001.npz").unlink()
    (out / "metrics.json").unlink()
    (out / "arrays.npz").unlink()
    assert _run(*args) == 0
    with np.load(out / "arrays.npz") as a:
        assert set(a.files) == set(first)
        for k in first:
            np.testing.assert_array_equal(a[k], first[k], err_msg=k)
    assert json.loads((out / "metrics.json").read_text()) == m


def test_compare_reports_the_ratio_of_the_written_metrics(tmp_path):
    out = tmp_path / "cmp"
    assert _run(
        "compare", "--out", str(out), "--steps", "2",
        "--set", "compare.references=['sinusoid-fast']", "--set", "compare.sweep_num=2",
    ) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    ref = m["references"]["sinusoid-fast"]
    assert len(ref["learned"]["tracking"]) == 5
    ratio = np.mean(ref["learned"]["tracking"]) / np.mean(ref["eq. (19)"]["tracking"])
    assert m["tracking_ratio_learned_over_formula"]["sinusoid-fast"] == pytest.approx(ratio)
    text = (out / "report.md").read_text()
    assert f"sinusoid-fast {ratio:.3g}" in text and "sinusoid-fast (not trained on)" in text
    assert (out / "figures" / "fts_growth.png").is_file()  # a figure spec, drawn by the report


def test_a_repeated_evaluation_does_not_retrace():
    from jaxdelay.app.commands import common
    from jaxdelay.app.config import resolve

    problem = common.Problem.of(resolve())
    design = problem.design("sinusoid-fast", t1=0.2, dt=0.01)
    sets = {"eq. (19)": problem.formula_gains()}
    before = common.trace_counts["evaluate"]
    first = common.evaluate(design, sets, 0.01)
    unit = problem.robot.plant.motors.back_emf_gain()
    sets["eq. (19)"] = DelayedPD(5.0 * unit, 0.5 * unit)  # other values, same shapes
    second = common.evaluate(design, sets, 0.01)
    assert common.trace_counts["evaluate"] == before + 1
    assert not np.array_equal(first["eq. (19)/q"], second["eq. (19)/q"])


def test_bad_input_leaves_no_output_directory(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", "--out", str(out), "--set", "sweep.num=0"]) == 2
    assert "'sweep.num': must be >= 1" in capsys.readouterr().err
    assert main(["optimize", "--out", str(out), "--tau", "-0.2"]) == 2
    assert main(["sweep", "--out", str(out), "--set", "sweep.learned='nowhere'"]) == 2
    assert "sweep.learned" in capsys.readouterr().err
    assert main(["optimize", "--out", str(out), "--set", "robot.urdf='nowhere.urdf'",
                 "--set", "robot.motors.R_R=1", "--set", "robot.motors.J_M=1",
                 "--set", "robot.motors.C_M=1", "--set", "robot.motors.C_E=1",
                 "--set", "robot.motors.N_v=1", "--set", "robot.motors.N_m=1"]) == 2  # fmt: skip
    assert "'robot.urdf': file" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_stability_of_a_urdf_robot_from_its_config(tmp_path):
    """`jaxdelay stability --config` on the 6-DOF arm: the reported critical delay is where the
    Chebyshev spectrum of the loop built here changes sign (about 40 s on 2 cores)."""
    from pathlib import Path

    from jaxdelay.app.commands.common import Problem
    from jaxdelay.app.config import resolve

    config = Path(__file__).parent.parent / "experiments" / "arm6_compare.toml"
    out = tmp_path / "stab"
    argv = ["stability", "--config", str(config), "--out", str(out), "--controller", "pd",
            "--n-taus", "4", "--set", "objective.N=12"]  # fmt: skip
    assert main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    rows = {r["quantity"]: r["computed"] for r in report["sections"][0]["rows"]}
    tc = next(v for k, v in rows.items() if "critical delay (eigenvalue method)" in k)
    problem = Problem.of(resolve(config))
    design = problem.design("step")
    lin = linearize(design.loop(problem.formula_gains()))
    below, above = (
        float(spectral_abscissa(lin.A0, lin.A1, t, N=24)) for t in (0.99 * tc, 1.01 * tc)
    )
    assert below < 0 < above, (tc, below, above)
