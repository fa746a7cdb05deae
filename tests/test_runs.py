"""The optimize / sweep / compare commands end to end on the paper robot, with tiny settings:
output files, resume after an interruption, refusal of a different configuration, bad input."""

import json

import numpy as np
import pytest

from jaxdelay.app.cli import main

TINY = [
    "--set", "problem.t1=0.2", "--set", "problem.dt=0.01", "--set", "problem.eval_dt=0.01",
    "--set", "objective.N=12",
]  # fmt: skip


def _run(*args):
    return main([*args, *TINY])


@pytest.fixture(scope="module")
def optimize_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "opt"
    assert _run("optimize", "--out", str(out), "--steps", "2") == 0
    return out


def test_optimize_writes_a_complete_run_and_resumes(optimize_dir, capsys):
    files = {p.name for p in optimize_dir.iterdir()}
    assert {"config.toml", "metrics.json", "arrays.npz", "report.md", "figures", "stages"} <= files
    m = json.loads((optimize_dir / "metrics.json").read_text())
    assert (
        m["optimizer"]["steps"] == 2
        and m["optimizer"]["best_loss"] <= m["optimizer"]["initial_loss"]
    )
    assert set(m["metrics"]) == {"eq. (19)", "learned"}
    assert len(m["metrics"]["learned"]["tracking"]) == 5
    stage = optimize_dir / "stages" / "optimize.npz"
    before = stage.stat().st_mtime_ns
    assert _run("optimize", "--out", str(optimize_dir), "--steps", "2") == 0
    assert stage.stat().st_mtime_ns == before  # loaded, not recomputed
    assert json.loads((optimize_dir / "metrics.json").read_text()) == m
    # another configuration in the same directory is refused and changes nothing
    capsys.readouterr()
    assert _run("optimize", "--out", str(optimize_dir), "--steps", "3") == 2
    assert "another command or configuration" in capsys.readouterr().err
    assert stage.stat().st_mtime_ns == before


def test_sweep_resumes_after_an_interruption(optimize_dir, tmp_path):
    out = tmp_path / "sweep"
    args = [
        "sweep", "--out", str(out), "--num", "4",
        "--set", "sweep.chunk=2", "--set", "sweep.t1=0.2", "--set", "sweep.dt=0.01",
        "--set", "sweep.tau_max=0.3", "--set", f"sweep.learned='{optimize_dir}'",
        "--set", "sweep.map_kp=[1.0, 8.0]", "--set", "sweep.map_kv=[0.0, 1.0]",
    ]  # fmt: skip
    assert _run(*args) == 0
    m = json.loads((out / "metrics.json").read_text())
    with np.load(out / "arrays.npz") as a:
        first = {k: a[k] for k in a.files}
    assert first["eq. (19)/abscissa"].shape == (4,)
    for name, g in m["gain_sets"].items():
        # stable grid delays lie below the critical delay (an independent eigenvalue method)
        stable = first[f"{name}/stable"]
        np.testing.assert_array_equal(stable, first["tau"] < g["critical_delay"])
    # an interrupted run: one chunk and the results missing
    (out / "stages" / "sweep_eq_19_001.npz").unlink()
    (out / "metrics.json").unlink()
    (out / "arrays.npz").unlink()
    assert _run(*args) == 0
    with np.load(out / "arrays.npz") as a:
        for k in first:
            np.testing.assert_array_equal(a[k], first[k])
    assert json.loads((out / "metrics.json").read_text()) == m


def test_compare_reports_both_gain_sets_on_each_reference(tmp_path):
    out = tmp_path / "cmp"
    assert _run(
        "compare", "--out", str(out), "--steps", "2",
        "--set", "compare.references=['sinusoid-fast']", "--set", "compare.sweep_num=2",
    ) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["references"]) == {"sinusoid-fast"}
    for ref in m["references"].values():
        for s in ("eq. (19)", "learned"):
            assert len(ref[s]["tracking"]) == 5 and np.all(np.isfinite(ref[s]["tracking"]))
    assert set(m["tracking_ratio_learned_over_formula"]) == {"sinusoid-fast"}
    assert "not trained on" in (out / "report.md").read_text()


def test_bad_input_leaves_no_output_directory(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["sweep", "--out", str(out), "--set", "sweep.num=0"]) == 2
    assert "'sweep.num': must be >= 1" in capsys.readouterr().err
    assert main(["optimize", "--out", str(out), "--tau", "-0.2"]) == 2
    assert main(["sweep", "--out", str(out), "--set", "sweep.learned='nowhere'"]) == 2
    assert "sweep.learned" in capsys.readouterr().err
    assert not out.exists()
