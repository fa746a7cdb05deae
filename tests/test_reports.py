"""Reports and figures describe the robot at hand (issue 21): the text builders and the plotting
functions on small fake inputs, no robot compiled (the whole file runs in a few seconds)."""

from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from jaxdelay.app import plotting
from jaxdelay.app.commands.common import sweep_finding
from jaxdelay.app.report import delay_text, robot_preamble
from jaxdelay.control import DelayedPD, DelayedPID
from jaxdelay.paper import model_stability_section as mss

ARM = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
PAPER_ONLY = ("Tables 1-2", "joints 1-5", "paper", "simulation section", "joint 4")


def _fake_robot(name="arm6.urdf", names=ARM, types="RRRRRR"):
    n = len(names)
    chain = SimpleNamespace(joint_types=tuple(types), gravity=np.array([0.0, 0.0, 9.81]))
    motors = SimpleNamespace(back_emf_gain=lambda: np.full(n, 4.09))
    return SimpleNamespace(
        name=name,
        joint_names=names,
        q0=np.zeros(n),
        amplitude=np.full(n, 0.1),
        plant=SimpleNamespace(chain=chain, motors=motors),
    )


def _stability_text(robot):
    names = ARM if robot else tuple(f"q{i + 1}" for i in range(5))
    types = "RRRRRR" if robot else "PPRPR"
    n = len(names)
    holding = np.zeros(n) if robot else np.array([0, 0, 0, 0.02, 0])
    offset = np.zeros(n) if robot else np.array([0, 0, 0, -5e-4, 0])
    eq = {
        c: mss.equilibrium_note(term, offset, holding, names, types)
        for c, term in (
            ("pd", "no gravity term"),
            ("pid", "no gravity term; its integrator"),
            ("computed-torque", "gravity from its model (G^ at the delayed measurement)"),
        )
    }
    return mss.section_text(robot, names, np.zeros(n), list(mss.CONTROLLERS), eq, 10.0, 12, 48), eq


def test_a_urdf_robots_stability_text_names_it_and_its_joints_and_nothing_of_the_paper():
    text, eq = _stability_text("arm6.urdf")
    assert "arm6.urdf" in text and all(nm in text for nm in ARM)
    assert "omega0 = 10 rad/s" in text  # the configured omega0, not the paper's 100
    for phrase in PAPER_ONLY:
        assert phrase not in text, phrase
    # at a pose without gravity load, nothing claims gravity compensation for the PD
    assert "no gravity load at q0" in eq["pd"] and "compensat" not in eq["pd"]
    assert "integrator" not in eq["pid"]  # it holds no weight there
    paper, eq = _stability_text(None)
    assert "Tables 1-2" in paper and "simulation section" in paper
    assert eq["pd"].startswith("no gravity term: the arm settles 0.5 mm off q0 on q4")
    assert "integrator holds the weight" in eq["pid"]


def test_gravity_term_of_each_controller():
    pd = DelayedPD(jnp.ones(2), jnp.ones(2))
    pid = DelayedPID(jnp.ones(2), jnp.ones(2), jnp.zeros(2))
    assert mss.gravity_term(pd) == "no gravity term"
    assert mss.gravity_term(pid).endswith("its integrator")


def test_freeze_and_theorem1_findings_use_the_robots_joints_and_numbers():
    n = len(ARM)
    lin = SimpleNamespace(n=n, A0=np.diag(np.tile([0.0, -1e4], n)))
    ctrl = SimpleNamespace(Kp=np.full(n, 25.0))
    roots = np.array([-1e-4 + 0.05j, -1e-4 - 0.05j])
    text = mss._freeze_finding(lin, ctrl, roots, 0.2, ARM, paper=False)
    assert ", ".join(ARM) in text and "Periods of 1.3e+02 s" in text
    assert "joints 1-5" not in text and "simulation section" not in text
    text = mss.theorem1_finding([3e8, 2e12], [4e-9, 1e-6])
    assert "3e+08-2e+12 1/s" in text and "4e-09-1e-06 s" in text
    assert "1e10-1e15" not in text  # the paper robot's range is not claimed for another


def test_gains_table_lists_every_gain_per_joint_in_si_and_nv_ce_units():
    pd = DelayedPD(jnp.arange(1.0, 7.0), 0.1 * jnp.arange(1.0, 7.0))
    pid = DelayedPID(jnp.ones(6), jnp.ones(6), jnp.zeros(6))
    table = mss.gains_table("gains", {"eq. (19)": pd, "PID": pid}, ARM, np.full(6, 2.0))
    assert table.columns == ["controller", "gain", "unit", *ARM]
    rows = {(r[0], r[1]): r[3:] for r in table.rows}
    assert set(rows) == {
        ("eq. (19)", "Kp"), ("eq. (19)", "Kp / (N_v C_E)"), ("eq. (19)", "Kv"),
        ("eq. (19)", "Kv / (N_v C_E)"), ("PID", "Kp"), ("PID", "Kp / (N_v C_E)"), ("PID", "Ki"),
        ("PID", "Ki / (N_v C_E)"), ("PID", "Kv"), ("PID", "Kv / (N_v C_E)"),
    }  # fmt: skip
    np.testing.assert_allclose(rows["eq. (19)", "Kp / (N_v C_E)"], np.arange(1.0, 7.0) / 2)
    units = {(r[0], r[1]): r[2] for r in table.rows}
    assert units["eq. (19)", "Kp"] == "V/rad" and units["PID", "Ki / (N_v C_E)"] == "rad/s^2"
    mixed = mss.gains_table("g", {"pd": pd}, ARM, None, "RRPRRR")
    assert [r[2] for r in mixed.rows] == ["V/rad or V/m", "V s/rad or V s/m"]


def test_robot_preamble_describes_the_robot_at_hand():
    text = robot_preamble(_fake_robot(), tau=0.2)
    assert "arm6.urdf" in text and all(f"{nm} (revolute)" in text for nm in ARM)
    assert "q0 = [0, 0, 0, 0, 0, 0] rad" in text and "tau = 0.2 s" in text
    assert "V s/rad." in text and "V s/m" not in text  # every joint revolute
    assert "paper" not in text
    paper = robot_preamble(_fake_robot("paper", ("q1", "q2"), "PR"))
    assert "the paper's robot" in paper and "q1 (prismatic)" in paper and "m or rad" in paper


def test_a_sweep_without_an_unstable_delay_says_so():
    m = {
        "critical_delay": np.inf, "first_unstable_grid_delay": np.inf,
        "tracking_mean_min": 0.1, "tracking_mean_max": 0.2, "theorem1_horizon_max": 1e-3,
        "failed_simulations": 0, "failed_delays": [],
    }  # fmt: skip
    text = sweep_finding("eq. (19)", m, 4, (0.0, 0.4))
    assert "no unstable delay on the grid [0, 0.4] s" in text
    assert "stable at every delay" in text and "inf" not in text
    m = dict(m, critical_delay=0.1026, first_unstable_grid_delay=0.1333)
    text = sweep_finding("eq. (19)", m, 4, (0.0, 0.4))
    assert "critical delay 0.1026 s (first unstable grid delay 0.1333 s)" in text
    assert delay_text(np.inf) == "none (stable at every delay)" and delay_text(0.25) == "0.25 s"


def _labels(fig, axis):
    """The drawn, non-empty tick labels of ``axis`` and their boxes in pixels."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    lo, hi = sorted(axis.axes.get_ylim() if axis.axis_name == "y" else axis.axes.get_xlim())
    out = []
    for tick in axis.get_major_ticks():
        for label in (tick.label1, tick.label2):  # left / bottom, right / top (a colour bar's)
            if lo <= tick.get_loc() <= hi and label.get_visible() and label.get_text():
                out.append((label.get_text(), label.get_window_extent(renderer)))
    return out


def _no_overlap(labels):
    for i, (a, box_a) in enumerate(labels):
        for b, box_b in labels[i + 1 :]:
            assert not box_a.overlaps(box_b), f"tick labels {a!r} and {b!r} overlap"


@pytest.mark.parametrize(
    "series",
    [
        # the chart: a stable loop near 0 (|a| ~ 1e-3) beside unstable ones
        {
            "pd": np.r_[-1e-3 * np.ones(8), np.geomspace(1e-3, 30.0, 8)],
            "pid": -np.geomspace(1e-3, 1, 16),
        },
        # 1e-12 to 1e3: the decades are labelled every other one or sparser
        {"a": np.r_[-np.geomspace(1e3, 1e-12, 8), np.geomspace(1e-12, 1e3, 8)]},
        {"a": -np.geomspace(2.0, 0.5, 16)},  # less than a decade
    ],
)
def test_symlog_tau_chart_tick_labels_do_not_overlap(series):
    fig = plotting.tau_chart_figure(np.geomspace(1e-4, 300, 16), series, "t", {"pd": 0.1})
    labels = _labels(fig, fig.axes[0].yaxis)
    assert len(labels) >= 3 and "0" in [t for t, _ in labels]
    _no_overlap(labels)


def test_symlog_scale_spaces_zero_like_any_two_labels():
    scale = plotting.symlog_scale([-1e-3, 5e-3, 20.0])
    assert scale.linthresh == 1e-3 and 0.0 in scale.major
    # matplotlib's linear half spans linscale / (1 - 1/10) decades: one stride, as the labels
    assert scale.linscale / 0.9 == pytest.approx(scale.stride)
    assert plotting.symlog_scale([0.0, np.nan]) is None


def test_joint_panels_are_labelled_with_joint_names():
    ts = np.linspace(0, 1, 5)
    q = np.zeros((5, 6))
    fig = plotting.joint_panels_figure(ts, {"eq. (19)": q}, "RRRRRP", "t", q, joint_names=ARM)
    assert [ax.get_ylabel() for ax in fig.axes] == [f"{nm} [rad]" for nm in ARM[:5]] + [
        "wrist_3 [mm]"
    ]
    fig = plotting.joint_panels_figure(ts, {"x": q[:, :2]}, "PR", "t")
    assert [ax.get_ylabel() for ax in fig.axes] == ["q1 [mm]", "q2 [rad]"]
    with pytest.raises(ValueError, match="2 joint names for 6 joints"):
        plotting.joint_panels_figure(ts, {"x": q}, "RRRRRR", "t", joint_names=("a", "b"))


def test_gain_map_has_a_uniform_labelled_colour_scale_centred_on_the_boundary():
    from matplotlib.colors import SymLogNorm

    kp, kv = np.array([1.0, 2.0, 4.0, 8.0, 16.0]), np.array([0.0, 0.1, 0.3, 1.0])
    a = np.outer(np.array([-2.0, -1.0, 0.5, 3.0]), np.array([1.0, 0.1, 0.01, -0.5, 40.0]))
    a[0, 0] = np.nan  # a grid point without a value
    fig = plotting.gain_chart_figure(kp, kv, a, "map", "Kp / (N_v C_E)", "Kv / (N_v C_E)")
    ax, bar = fig.axes
    mesh = ax.collections[0]
    assert isinstance(mesh.norm, SymLogNorm) and mesh.norm.vmin == -mesh.norm.vmax
    assert mesh.norm.vmax >= np.nanmax(np.abs(a))
    assert mesh.cmap.name.startswith(plotting.GAIN_MAP_CMAP)
    assert "spectral abscissa a [1/s]" in bar.get_ylabel() and "stable" in bar.get_ylabel()
    labels = _labels(fig, bar.yaxis)
    assert len(labels) >= 3
    _no_overlap(labels)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "a = 0: stability boundary" in legend and "no value" in legend
