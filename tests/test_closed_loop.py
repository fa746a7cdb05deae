"""Controllers (eqs. 17-20, PID), references and the delayed closed loop against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
from jaxdelay.control.computed_torque import DelayedComputedTorque
from jaxdelay.control.pd import DelayedPD
from jaxdelay.control.pid import DelayedPID
from jaxdelay.loop.closed_loop import ClosedLoop, simulate
from jaxdelay.model import DCMotors, OpenChain, Plant, join_state
from jaxdelay.paper import paper_motors
from jaxdelay.paper.controllers import paper_pid
from jaxdelay.reference import JointSinusoid, JointStep, LoopPath, TabulatedReference
from jaxdelay.solver import ROS2

G = 9.81


def _vertical_slide():
    """One prismatic joint along z carrying 0.11 kg, driven by the paper's motor 4."""
    chain = OpenChain(
        "P",
        axes=[[0, 0, 1]],
        link_vectors=[[0, 0, 0.1]],
        com=[[0, 0, 0.05]],
        masses=[0.11],
        gravity=(0, 0, -G),
    )
    m = paper_motors()
    motor = DCMotors(**{k: getattr(m, k)[3:4] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
    return Plant(chain, motor)


def test_computed_torque_exact_model_gives_critically_damped_errors():
    """No delay, exact model: e'' + 2 w e' + w^2 e = 0, so e(t) = e0 (1 + w t) exp(-w t)."""
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    dq = jnp.asarray([0.01, 0.01, 0.05, 0.01, 0.05])
    w = 5.0
    ctrl = DelayedComputedTorque.critically_damped(plant, w)
    sim = simulate(
        plant, ctrl, JointStep(q0 + dq, q0 + dq), 0.0, 1.0, 1e-3, x0=join_state(q0, jnp.zeros(5))
    )
    t = sim.ts[:, None]
    np.testing.assert_allclose(sim.error, dq * (1 + w * t) * jnp.exp(-w * t), atol=2e-6)


@pytest.fixture(scope="module")
def slide():
    return _vertical_slide()


def test_pd_steady_error_under_gravity_and_pid_removes_it(slide):
    """PD: at rest b U + d m g = 0 with U = Kp e, so e_ss = -d2 m g / (b2 Kp); PID: e_ss = 0."""
    Kp, tau = 50.0, 0.005
    target = JointStep([0.02], [0.02])
    pd = simulate(slide, DelayedPD([Kp], [0.0]), target, tau, 1.0, 1e-3, x0=jnp.zeros(2))
    m = slide.motors
    e_ss = float(-m.d2()[0] * 0.11 * G / (m.b2()[0] * Kp))
    np.testing.assert_allclose(pd.error[-1, 0], e_ss, rtol=1e-6)
    pid = simulate(slide, DelayedPID([Kp], [500.0], [0.0]), target, tau, 4.0, 1e-3, x0=jnp.zeros(2))
    assert abs(float(pid.error[-1, 0])) < 1e-6 * abs(e_ss)
    # the integrator holds exactly the voltage that balances gravity: Ki z = -d2 m g / b2
    np.testing.assert_allclose(500.0 * pid.z[-1, 0], Kp * e_ss, rtol=1e-5)


def test_pid_anti_windup_bounds_integrator_under_saturation(slide):
    """A 0.5 m step with a 0.01 V limit keeps the voltage saturated for the whole run."""
    target = JointStep([0.5], [0.5])
    args = (target, 0.005, 2.0, 1e-3)
    wound = simulate(
        slide, DelayedPID([50.0], [500.0], [0.0], u_max=[0.01], Kaw=[0.0]), *args, x0=jnp.zeros(2)
    )
    guarded = simulate(
        slide, DelayedPID([50.0], [500.0], [0.0], u_max=[0.01]), *args, x0=jnp.zeros(2)
    )
    assert float(jnp.max(jnp.abs(wound.u))) <= 0.01 + 1e-15
    # without anti-windup z is the plain integral of the measured (delayed) error:
    # int_0^T e(t - tau) dt = tau e(0-) + int_0^{T - tau} e dt (trapezoid rule on the grid)
    e, lag = wound.error[:, 0], 5  # tau = 5 steps
    integral = 0.005 * 0.5 + float(jnp.sum(0.5 * (e[1:-lag] + e[: -lag - 1]) * 1e-3))
    np.testing.assert_allclose(wound.z[-1, 0], integral, rtol=1e-5)
    assert integral > 0.8
    # back-calculation bleeds it: z' = e - Kaw (Kp e + Ki z - u_max) -> z ~ u_max / Ki
    assert abs(float(guarded.z[-1, 0])) < 1e-3


def test_pd_linearisation_matches_decoupled_poles(slide):
    Kp, Kv = 50.0, 0.3
    loop = ClosedLoop(slide, DelayedPD([Kp], [Kv]), JointStep([0.0], [0.0]))
    y = jnp.zeros(2)
    A = jax.jacfwd(lambda yy: loop(0.0, yy, yy))(y)  # no delay: y_delayed = y
    H = slide.chain.inertia_matrix(jnp.zeros(1)).diagonal()
    poles = jd.control.decoupled_joint_poles(jnp.asarray([Kp]), jnp.asarray([Kv]), H, slide.motors)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A).real), np.sort(poles[0].real), rtol=1e-8
    )


def test_sinusoid_derivatives_closed_form():
    ref = JointSinusoid([0.1, 0.0], [0.02, 0.3], [0.5, 2.0], [0.0, 1.0])
    t = 0.37
    s = ref(t)
    w = 2 * np.pi * np.array([0.5, 2.0])
    arg = w * t + np.array([0.0, 1.0])
    np.testing.assert_allclose(s.q, [0.1, 0.0] + np.array([0.02, 0.3]) * np.sin(arg), rtol=1e-14)
    np.testing.assert_allclose(s.qd, np.array([0.02, 0.3]) * w * np.cos(arg), rtol=1e-13)
    np.testing.assert_allclose(s.qdd, -np.array([0.02, 0.3]) * w**2 * np.sin(arg), rtol=1e-13)


def test_cartesian_reference_puts_end_effector_on_path():
    chain = jd.paper.paper_chain()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    path = LoopPath(chain.end_effector(q0), period=20.0)
    ref = TabulatedReference.from_path(chain, path, 20.0, q0, knots=201)
    ts = jnp.linspace(0.0, 20.0, 57)
    samples = jax.jit(jax.vmap(ref))(ts)
    ee = jax.vmap(chain.end_effector)(samples.q)
    p = jax.vmap(path)(ts)
    assert float(jnp.max(jnp.abs(ee - p))) < 1e-6  # Hermite error between 0.1 s knots
    # velocity consistency: J(q) q' = p'
    J = jax.vmap(jax.jacfwd(chain.end_effector))(samples.q)
    _, pdot = jax.vmap(lambda t: jax.jvp(path, (t,), (1.0,)))(ts)
    np.testing.assert_allclose(jnp.einsum("kij,kj->ki", J, samples.qd), pdot, atol=1e-6)
    np.testing.assert_allclose(path(0.0), path(20.0), atol=1e-15)  # a closed loop


def test_bad_input():
    plant = jd.paper_plant()
    with pytest.raises(ValueError, match="Kp must be >= 0"):
        DelayedPD([-1.0] * 5, [0.0] * 5)
    with pytest.raises(ValueError, match="controller is for 2 joints but plant has 5"):
        ClosedLoop(plant, DelayedPD([1.0, 1.0], [0.0, 0.0]), JointStep([0] * 5, [0] * 5))
    with pytest.raises(ValueError, match="reference gives q of shape"):
        ClosedLoop(plant, DelayedPD([1.0] * 5, [0.0] * 5), JointStep([0, 0], [0, 0]))
    with pytest.raises(ValueError, match="u_max must be > 0"):
        DelayedPID([1.0], [1.0], [1.0], u_max=[0.0])
    with pytest.raises(ValueError, match="frequency must be >= 0"):
        JointSinusoid([0.0], [1.0], [-1.0])


def test_gradients_reach_gains_and_delay_and_vmap_over_delays(slide):
    """d(loss)/d(Kp, tau) through the delayed loop = central finite differences; a vmapped batch
    of delays equals the serial runs."""
    target = JointStep([0.0], [0.02], 0.05)

    def loss(kp, tau):
        sim = simulate(
            slide,
            DelayedPD(kp, jnp.zeros(1)),
            target,
            tau,
            0.3,
            1e-3,
            x0=jnp.zeros(2),
            max_delay=0.02,
        )
        return jnp.mean(sim.error**2) / 0.02**2

    f = jax.jit(loss)
    kp, tau = jnp.asarray([50.0]), 0.0123
    g_kp, g_tau = jax.jit(jax.grad(loss, argnums=(0, 1)))(kp, tau)
    eps = 1e-4
    fd_kp = (f(kp + eps, tau) - f(kp - eps, tau)) / (2 * eps)
    fd_tau = (f(kp, tau + 1e-6) - f(kp, tau - 1e-6)) / 2e-6
    np.testing.assert_allclose(g_kp[0], fd_kp, rtol=1e-5)
    np.testing.assert_allclose(g_tau, fd_tau, rtol=1e-4)
    taus = jnp.asarray([0.0, 0.005, 0.0123])
    batch = jax.jit(jax.vmap(lambda t: loss(kp, t)))(taus)
    np.testing.assert_allclose(batch, [f(kp, float(t)) for t in taus], rtol=1e-12)


def test_frozen_jacobian_ros2_matches_exact_on_paper_loop():
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    amp = jnp.asarray([0.01, 0.01, 0.1, 0.01, 0.1])
    args = (plant, paper_pid(plant), JointStep(q0, q0 + amp, 0.2), 0.1, 1.5, 1e-3)
    exact = simulate(*args)  # from rest on the reference, q0
    frozen = simulate(*args, method="ros2-frozen")
    # the typed stepper is the same run as the name
    typed = simulate(*args, method=ROS2(frozen=True))
    np.testing.assert_array_equal(typed.q, frozen.q)
    # both order 2 at dt = 1 ms; they differ by their (different) O(dt^2) errors
    assert float(jnp.max(jnp.abs((frozen.q - exact.q) / amp))) < 5e-3


def _stiff_wrist():
    """One revolute joint about z (no gravity torque) driven by the paper's stiffest motor, 5."""
    chain = OpenChain(
        "R", axes=[[0, 0, 1]], link_vectors=[[0.05, 0, 0]], com=[[0.025, 0, 0]], masses=[0.05],
        gravity=(0, 0, -G),
    )  # fmt: skip
    m = paper_motors()
    motor = DCMotors(**{k: getattr(m, k)[4:5] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
    return Plant(chain, motor)


def test_ros2_off_grid_delayed_velocity_feedback_stays_stable_and_converges():
    """Delayed velocity feedback through a stiff motor, tau off the step grid: the linear history
    of ROS2 converges (dt = 1 ms vs 0.25 ms), the cubic-Hermite history diverges."""
    plant = _stiff_wrist()
    unit = plant.motors.back_emf_gain()
    pd = DelayedPD(3.0 * unit, 0.1 * unit)
    ref, tau = JointStep([0.0], [0.1], 0.1), 0.1606
    runs = [simulate(plant, pd, ref, tau, 1.5, dt, x0=jnp.zeros(2)) for dt in (1e-3, 2.5e-4)]
    assert all(int(r.result) == 0 for r in runs)
    np.testing.assert_allclose(runs[0].q[-1], runs[1].q[::4][-1], atol=2e-4)

    class HermiteROS2(jd.solver.ROS2):
        linear_history = False

    bad = simulate(plant, pd, ref, tau, 1.5, 1e-3, x0=jnp.zeros(2), method=HermiteROS2(),
                   throw=False)  # fmt: skip
    assert int(bad.result) != 0 or float(jnp.max(jnp.abs(bad.q))) > 10.0
