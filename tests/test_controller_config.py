"""Every controller from a configuration: ``[controller]`` (kind, gravity source, bandwidth,
saturation), ``[gains]``, a per-joint ``objective.u_max`` and the delay-margin term.

Truths: the controllers built directly from the library (``DelayedPD``, ``DelayedPID``,
``DelayedComputedTorque``, ``GravityCompensation``, ``paper_pid``); the holding voltage of a
one-joint pendulum worked out by hand (U_g = R_R g(q) / (N_m C_M), g = -m g0 l sin q); the
closed-form critical delay of x' = -b x - a x(t - tau) and its derivatives; central finite
differences; the Chebyshev spectrum on both sides of a reported critical delay.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app import cli
from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import ConfigError, dumps, parse_override, resolve
from jaxdelay.control import (
    DelayedComputedTorque,
    DelayedPD,
    DelayedPID,
    GravityCompensation,
    ReferenceSample,
)
from jaxdelay.design import (
    DelayMargin,
    VoltageExcess,
    critical_delay_with_gradient,
)
from jaxdelay.loop.linearization import linearize
from jaxdelay.stability import spectral_abscissa

#: a pendulum: one revolute joint about y, a point-like bob of M kg at L m along the link's z
M, L, G0 = 2.0, 0.5, 9.81
MOTOR = dict(R_R=1.2, J_M=2e-5, C_M=0.05, C_E=0.05, N_v=50.0, N_m=50.0)
PENDULUM = f"""<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>
  <joint name="swing" type="revolute">
    <parent link="base"/><child link="bob"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="3.14" velocity="3" effort="100"/>
  </joint>
  <link name="bob">
    <inertial><origin xyz="0 0 {L}" rpy="0 0 0"/><mass value="{M}"/>
      <inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
</robot>
"""


def _pendulum(tmp_path, body: str = "") -> str:
    """A config file beside pendulum.urdf (gravity -9.81 along z, q0 = 0.4 rad)."""
    (tmp_path / "pendulum.urdf").write_text(PENDULUM)
    motors = "\n".join(f"{k} = {v}" for k, v in MOTOR.items())
    f = tmp_path / "pendulum.toml"
    f.write_text(f'[robot]\nurdf = "pendulum.urdf"\nq0 = [0.4]\n[robot.motors]\n{motors}\n{body}')
    return str(f)


def _config(*overrides, path=None):
    return resolve(path, [parse_override(o) for o in overrides])


def _leaves_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-14, atol=0)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["controller.kind=lqr"], r"'controller.kind': must be one of \['pd', 'pid', "),
        (["controller.gravity=up"], r"'controller.gravity': must be one of \['default', 'none'"),
        (["controller.bandwidth=0"], "'controller.bandwidth': must be > 0"),
        (["controller.saturate=1"], "'controller.saturate': expected true or false"),
        (["gains.Kp=1"], r"'gains.Kv': give every gain of controller.kind = 'pd'"),
        (["gains.Kp=1", "gains.Kv=1", "gains.Ki=1"], "'gains.Ki': controller.kind = 'pd' has no"),
        (["controller.kind=pid", "gains.Kp=1", "gains.Kv=1"], "'gains.Ki': give every gain"),
        (["gains.Kp=[1, -1]", "gains.Kv=0"], r"'gains.Kp\[1\]': must be >= 0"),
        (["gains.Kp=inf", "gains.Kv=0"], "'gains.Kp': must be finite"),
        (["objective.u_max=[24, 0]"], r"'objective.u_max\[1\]': must be > 0"),
        (["objective.delay_margin=-1"], "'objective.delay_margin': must be >= 0"),
        (["objective.delay_margin_target=1000"], "'objective.delay_margin_target': must be <= 100"),
    ],
)
def test_bad_controller_keys_name_the_key_and_the_allowed_values(overrides, match):
    with pytest.raises(ConfigError, match=match):
        _config(*overrides)


def test_a_controller_from_the_config_is_the_librarys_with_those_gains(tmp_path):
    config = _config("controller.kind=pid", "controller.gravity=reference",
                     "controller.bandwidth=3", path=_pendulum(tmp_path))  # fmt: skip
    problem = Problem.of(config)
    plant = problem.robot.plant
    nvce = MOTOR["N_v"] * MOTOR["C_E"]
    # PID formula (paper_pid): Kp = lambda N_v C_E, Ki = lambda Kp / 4, Kv = 0
    direct = DelayedPID(3 * nvce, 3 * 3 * nvce / 4, 0.0,
                        gravity=GravityCompensation(plant, "reference"))  # fmt: skip
    _leaves_equal(problem.baseline(), direct)
    assert problem.baseline_name == "formula"
    # the user's own gains, saturated at a per-joint limit, gravity from the delayed measurement
    own = _config("controller.gravity=delayed", "controller.saturate=true", "gains.Kp=[7.5]",
                  "gains.Kv={swing = 0.25}", "objective.u_max=[6.0]",
                  path=_pendulum(tmp_path))  # fmt: skip
    p = Problem.of(own)
    _leaves_equal(p.baseline(), DelayedPD(7.5, 0.25, 6.0,
                  gravity=GravityCompensation(plant, "delayed-measurement")))  # fmt: skip
    assert p.baseline_name == "given"
    _leaves_equal(p.start_gains(p.baseline()), p.baseline())  # the optimiser starts from them
    f = tmp_path / "resolved.toml"  # the sections round-trip through a run's config.toml
    f.write_text(dumps(own))
    assert resolve(f) == own
    # computed torque without its gravity term (gravity = "none"), and its default (eq. 17)
    ct = Problem.of(_config("controller.kind=computed_torque", "controller.gravity=none",
                            path=_pendulum(tmp_path)))  # fmt: skip
    _leaves_equal(ct.baseline(), DelayedComputedTorque(plant, 25.0, 10.0, gravity=False))
    assert ct.baseline().gravity is False
    ct_default = Problem.of(_config("controller.kind=computed_torque", path=_pendulum(tmp_path)))
    assert ct_default.baseline().gravity is True  # G^ at q(t - tau), as before this section
    # the default PD has no gravity term and no saturation: the loop of before this section
    pd = Problem.of(_config(path=_pendulum(tmp_path))).baseline()
    assert pd.gravity is None and pd.u_max is None


def test_the_gravity_term_is_the_hand_computed_holding_voltage(tmp_path):
    """U_g = -d2 g(q) / b2 = R_R g(q) / (N_m C_M) with g(q) = dV/dq, V = M G0 L cos q (bob at
    (L sin q, 0, L cos q), gravity -G0 along z): with zero gains the law's voltage is U_g at the
    reference ('reference') or at the delayed measurement ('delayed')."""
    ref = ReferenceSample(jnp.array([0.3]), jnp.zeros(1), jnp.zeros(1))
    q_d = jnp.array([-0.7])
    for source, q in (("reference", 0.3), ("delayed", -0.7)):
        for kind, gains in (("pd", ["gains.Kp=0", "gains.Kv=0"]),
                            ("pid", ["gains.Kp=0", "gains.Kv=0", "gains.Ki=0"])):  # fmt: skip
            c = Problem.of(_config(f"controller.kind={kind}", f"controller.gravity={source}",
                                   *gains, path=_pendulum(tmp_path))).baseline()  # fmt: skip
            u, _ = c(0.0, q_d, jnp.zeros(1), ref, jnp.zeros(c.state_size))
            hand = MOTOR["R_R"] * (-M * G0 * L * np.sin(q)) / (MOTOR["N_m"] * MOTOR["C_M"])
            np.testing.assert_allclose(np.asarray(u), [hand], rtol=1e-12)


def test_a_per_joint_voltage_limit_weighs_each_joint_against_its_own_limit(tmp_path):
    class Sim:  # u = (3, -5) V for one second
        ts = jnp.linspace(0.0, 1.0, 11)
        u = jnp.tile(jnp.array([3.0, -5.0]), (11, 1))

    # (|u| - u_max)^2 / u_max^2 per joint: (1/2)^2 and (1/4)^2; one limit of 2 V: 1/4 and 9/4
    np.testing.assert_allclose(VoltageExcess([2.0, 4.0]).per_joint(Sim), [0.25, 0.0625])
    np.testing.assert_allclose(VoltageExcess(2.0).per_joint(Sim), [0.25, 2.25])
    assert VoltageExcess(2.0).u_max.shape == ()  # a number stays a number
    config = _config("objective.u_max={q1 = 1, q2 = 2, q3 = 3, q4 = 4, q5 = 5}")
    terms = Problem.of(config).design("step").terms
    volt = next(t for t in terms if isinstance(t, VoltageExcess))
    np.testing.assert_array_equal(volt.u_max, [1.0, 2.0, 3.0, 4.0, 5.0])
    with pytest.raises(ConfigError, match="'objective.u_max': 2 values for the 5 joints"):
        Problem.of(_config("objective.u_max=[1, 2]")).design("step")


def test_the_critical_delay_and_its_gradient_are_the_closed_forms():
    """x' = -b x - a x(t - tau), a > |b|: the root crosses at omega = sqrt(a^2 - b^2) when
    tau_c = arccos(-b / a) / omega; its derivatives by central differences of that formula."""

    def closed(a, b):
        w = np.sqrt(a * a - b * b)
        return np.arccos(-b / a) / w

    def tc(a, b):
        return critical_delay_with_gradient(jnp.array([[-b]]), jnp.array([[-a]]))

    a, b, h = 2.0, 0.5, 1e-6
    np.testing.assert_allclose(float(tc(a, b)), closed(a, b), rtol=1e-12)
    da, db = jax.grad(tc, argnums=(0, 1))(a, b)
    np.testing.assert_allclose(float(da), (closed(a + h, b) - closed(a - h, b)) / (2 * h),
                               rtol=1e-7)  # fmt: skip
    np.testing.assert_allclose(float(db), (closed(a, b + h) - closed(a, b - h)) / (2 * h),
                               rtol=1e-7)  # fmt: skip
    # stable at every delay (b > a): tau_c = inf, no gradient
    assert float(tc(0.5, 2.0)) == np.inf and float(jax.grad(tc)(0.5, 2.0)) == 0.0
    # the hinge: m = 0.25, tau = tau_c / 1.25 is the boundary (shortfall 0)
    term = DelayMargin(0.25, sharpness=None)

    class Lin:
        A0, A1 = jnp.array([[-b]]), jnp.array([[-a]])

    np.testing.assert_allclose(float(term(Lin, closed(a, b) / 1.25)), 0.0, atol=1e-12)
    np.testing.assert_allclose(float(term(Lin, closed(a, b))), 1 - 1 / 1.25, rtol=1e-12)
    assert float(DelayMargin(0.25)(Lin, closed(a, b) / 2)) < 1e-6  # twice the target: ~0


def test_the_delay_margin_gradient_is_its_central_difference():
    """d term / d Kp of a motor-driven joint under a delayed PD, x = (q, q'), q'' = a22 q' + b2 u,
    u = -Kp q(t - tau) - Kv q'(t - tau) (A0, A1 written out by hand), the smooth hinge active,
    against central differences of the same term."""
    a22, b2, kv = -40.0, 800.0, 0.02

    class Lin:
        def __init__(self, kp):
            self.A0 = jnp.array([[0.0, 1.0], [0.0, a22]])
            self.A1 = jnp.array([[0.0, 0.0], [-b2 * kp, -b2 * kv]])

    tc0 = float(critical_delay_with_gradient(Lin(1.0).A0, Lin(1.0).A1))
    assert 0 < tc0 < np.inf
    term = DelayMargin(0.25, 1.0)
    tau = tc0 / 1.2  # margin 0.2, short of the 0.25 asked for

    def value(kp):
        return term(Lin(kp), tau)

    kp, h = 1.0, 1e-5
    grad = float(jax.grad(value)(kp))
    fd = (float(value(kp + h)) - float(value(kp - h))) / (2 * h)
    assert float(value(kp)) > 0.01 and grad > 0  # the margin is short; a stiffer loop loses more
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_the_cli_refuses_gains_it_cannot_use_before_any_work(tmp_path, capsys):
    f = _pendulum(tmp_path)
    out = tmp_path / "never"
    # gains of the PD cannot be analysed as another law
    argv = ["stability", "--config", f, "--out", str(out), "--controller", "pid",
            "--set", "gains.Kp=10", "--set", "gains.Kv=0.5"]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--controller pid: the [gains] are those of controller.kind = 'pd'" in err
    # the optimiser moves log-gains: a given Kv = 0 cannot be its start
    argv = ["optimize", "--config", f, "--out", str(out), "--set", "gains.Kp=10",
            "--set", "gains.Kv={swing = 0}"]  # fmt: skip
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "config key 'gains.Kv': the optimiser starts from the given gains" in err
    assert not out.exists()


@pytest.mark.slow
def test_optimize_a_pid_with_gravity_and_a_delay_margin_from_the_cli(tmp_path, capsys):
    """One short run (about 30 s on 2 cores, all compilation): the report names the law and its
    gravity source, and the critical delay it prints is where the Chebyshev spectrum of the
    learned loop changes sign."""
    f = _pendulum(tmp_path, "[controller]\nkind = 'pid'\ngravity = 'reference'\n"
                  "[objective]\ndelay_margin = 1.0\n")  # fmt: skip
    out = tmp_path / "run"
    argv = ["optimize", "--config", f, "--out", str(out), "--steps", "2", "--tau", "0.05",
            "--set", "objective.N=8", "--set", "problem.t1=0.2", "--set", "problem.dt=0.01",
            "--set", "problem.eval_dt=0.01"]  # fmt: skip
    assert cli.main(argv) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"]["kind"] == "pid" and set(m["gains"]["learned"]) == {"Kp", "Ki", "Kv"}
    text = (out / "report.md").read_text()
    assert "**Controller**: delayed PID" in text
    assert "gravity compensation from its model at the reference" in text
    assert "objective.delay_margin = 1 asks for tau_c >= (1 + 0.25) tau" in text
    g = m["gains"]["learned"]
    problem = Problem.of(resolve(f, [("problem", "tau", 0.05)]))
    c = problem.controller({k: np.asarray(v) for k, v in g.items()})
    lin = linearize(problem.design("step").loop(c))
    tc = m["critical_delay"]["learned"]
    assert np.isfinite(tc) and m["delay_margin"]["learned"] == pytest.approx(tc / 0.05 - 1)
    below, above = (
        float(spectral_abscissa(lin.A0, lin.A1, t, N=24)) for t in (0.99 * tc, 1.01 * tc)
    )
    assert below < 0 < above, (tc, below, above)
