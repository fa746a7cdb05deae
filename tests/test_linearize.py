"""Linearisation of the delayed loop (eqs. 12-13) against hand derivations, finite differences
and decay rates measured in nonlinear simulations."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
import jaxdelay.stability as st
from jaxdelay.control import DelayedPD, DelayedPID, eq19_gains
from jaxdelay.loop.closed_loop import ClosedLoop, simulate
from jaxdelay.loop.linearization import Linearization, linearize, nominal_state
from jaxdelay.model import DCMotors, OpenChain, Plant, join_state
from jaxdelay.paper import paper_motors
from jaxdelay.paper.simulation_section import controllers
from jaxdelay.reference import JointStep

MASS = 0.11


def _slide(transfer=None):
    """One horizontal prismatic joint (axis x, gravity along z: h = 0) carrying 0.11 kg, driven
    by the paper's motor 4."""
    chain = OpenChain(
        "P",
        axes=[[1, 0, 0]],
        link_vectors=[[0.1, 0, 0]],
        com=[[0.05, 0, 0]],
        masses=[MASS],
        gravity=(0, 0, -9.81),
    )
    m = paper_motors()
    motor = DCMotors(**{k: getattr(m, k)[3:4] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
    return Plant(chain, motor, transfer)


def _hand(plant, t=1.0):
    """From (t - d H) q'' = a t q' + b U + d h with H = m, h = 0 (plant.py):
    q'' = a_eff q' + g U, a_eff = a t / (t - d m), g = b / (t - d m)."""
    mo = plant.motors
    a, b, d = float(mo.a22()[0]), float(mo.b2()[0]), float(mo.d2()[0])
    den = t - d * MASS
    return a * t / den, b / den


@pytest.mark.parametrize("transfer", [None, 2.5])
def test_single_joint_pd_matches_hand_linearisation(transfer):
    plant = _slide(None if transfer is None else [transfer])
    a_eff, g = _hand(plant, 1.0 if transfer is None else transfer)
    Kp, Kv = 3.0, 0.2
    ref = JointStep([0.02], [0.02])
    lin = linearize(ClosedLoop(plant, DelayedPD([Kp], [Kv]), ref))
    assert isinstance(lin, Linearization)
    np.testing.assert_allclose(lin.A0, [[0, 1], [0, a_eff]], rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(lin.A1, [[0, 0], [-Kp * g, -Kv * g]], rtol=1e-13)
    np.testing.assert_allclose(lin.B, [[0], [g]], rtol=1e-13)
    np.testing.assert_allclose(lin.y, [0.02, 0.0])
    np.testing.assert_allclose(lin.residual, 0.0, atol=1e-12)


def test_single_joint_pid_matches_hand_linearisation():
    plant = _slide()
    a_eff, g = _hand(plant)
    Kp, Ki, Kv = 3.0, 7.0, 0.2
    lin = linearize(ClosedLoop(plant, DelayedPID([Kp], [Ki], [Kv]), JointStep([0.0], [0.0])))
    # y = (q, q', z); z' = q_r - q(t - tau) (no saturation: no anti-windup term)
    np.testing.assert_allclose(lin.A0, [[0, 1, 0], [0, a_eff, Ki * g], [0, 0, 0]], rtol=1e-13)
    np.testing.assert_allclose(
        lin.A1, [[0, 0, 0], [-Kp * g, -Kv * g, 0], [-1, 0, 0]], rtol=1e-13, atol=1e-300
    )


@pytest.fixture(scope="module")
def paper():
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    H = plant.chain.inertia_matrix(q0)
    Kp, Kv = eq19_gains(jnp.diag(H), plant.motors, 100.0)
    return plant, q0, DelayedPD(Kp, Kv + 0.3)


def _central_differences(f, y, rel=1e-6):
    cols = []
    for i in range(y.shape[0]):
        h = rel * max(1.0, abs(float(y[i])))
        e = jnp.zeros_like(y).at[i].set(h)
        cols.append((f(y + e) - f(y - e)) / (2 * h))
    return jnp.stack(cols, axis=1)


def _rpr_loop():
    """Three joints R-P-R under gravity with the paper's motors 3-5 and a PID: coupled H(q),
    Coriolis and gravity stiffness, and a controller state z."""
    chain = OpenChain(
        "RPR",
        axes=[[1, 0, 0], [0, 0, 1], [0, 0, 1]],
        link_vectors=[[0, 0, 0.17], [0, 0, 0.165], [0, 0.1, 0.2]],
        com=[[0, 0, 0.1], [0, 0, 0.1], [0, 0.05, 0.1]],
        masses=[0.5, 0.1, 0.05],
        inertias=[np.eye(3) * 1e-3, np.eye(3) * 1e-4, np.eye(3) * 1e-4],
        gravity=(0, 0, -9.81),
    )
    m = paper_motors()
    keys = ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")
    plant = Plant(chain, DCMotors(**{k: getattr(m, k)[2:5] for k in keys}))
    pid = DelayedPID([0.5, 0.8, 0.3], [0.2, 0.1, 0.4], [0.05, 0.02, 0.01])
    ref = jd.reference.JointSinusoid(jnp.array([0.1, 0.02, -0.2]), jnp.full(3, 0.01), 0.3)
    return ClosedLoop(plant, pid, ref)


@pytest.mark.parametrize("which", ["rpr", pytest.param("paper", marks=pytest.mark.slow)])
def test_loop_against_central_differences(which, request):
    """Off-equilibrium point with nonzero velocities, so Coriolis and H(q) terms all enter."""
    rng = np.random.default_rng(0)
    if which == "paper":
        plant, q0, pd = request.getfixturevalue("paper")
        loop = ClosedLoop(plant, pd, jd.reference.JointSinusoid(q0, jnp.full(5, 0.01), 0.3))
        y = join_state(q0 + 0.05 * rng.normal(size=5), 0.3 * rng.normal(size=5))
    else:
        loop = _rpr_loop()
        plant = loop.plant
        x = join_state(jnp.array([0.3, 0.05, -0.4]), jnp.array([0.2, -0.1, 0.5]))
        y = jnp.concatenate([x, jnp.array([0.01, -0.02, 0.03])])
    yd = y + 0.02 * rng.normal(size=y.shape[0])
    t = 0.7
    lin = linearize(loop, t, y, yd)
    F = eqx.filter_jit(loop)
    fd0 = _central_differences(lambda v: F(t, v, yd), y)
    fd1 = _central_differences(lambda v: F(t, y, v), yd)
    # FD truncation/rounding error relative to each row's scale (entries span 1 ... 4e7)
    for A, fd in ((lin.A0, fd0), (lin.A1, fd1)):
        scale = jnp.max(jnp.abs(fd), axis=1, keepdims=True) + 1.0
        assert float(jnp.max(jnp.abs(A - fd) / scale)) < 1e-6
    u, _ = loop.inputs(t, y, yd)
    P = eqx.filter_jit(plant)
    fdB = _central_differences(lambda v: P(y[: 2 * plant.n], v), u)
    np.testing.assert_allclose(lin.B, fdB, rtol=1e-6, atol=1e-6 * float(jnp.max(jnp.abs(fdB))))
    np.testing.assert_allclose(lin.u, u)


def _peak_decay_rate(ts, norm, t_from):
    """Slope of log(norm) through its local maxima after ``t_from`` (exact for one damped mode:
    e^{sigma t} |c(t)| with c periodic has its peaks exactly one period apart)."""
    ln = np.log(np.asarray(norm))
    ts = np.asarray(ts)
    peaks = np.nonzero((ln[1:-1] > ln[:-2]) & (ln[1:-1] >= ln[2:]) & (ts[1:-1] >= t_from))[0] + 1
    assert peaks.size >= 3
    return np.polyfit(ts[peaks], ln[peaks], 1)[0]


def test_single_joint_decay_rate_matches_abscissa():
    """Real dominant root: ||x - x_ref|| ~ e^{sigma t}. sigma tau = W(-g Kp tau / |a_eff|) to
    leading order (Lambert W); the abscissa of the linearised loop must predict the slope."""
    plant = _slide()
    Kp, tau = 0.5, 0.2
    ref = JointStep([0.0], [0.0])
    pd = DelayedPD([Kp], [0.0])
    lin = linearize(ClosedLoop(plant, pd, ref))
    sigma = float(st.spectral_abscissa(lin.A0, lin.A1, tau))
    a_eff, g = _hand(plant)
    from scipy.special import lambertw

    approx = float(lambertw(-g * Kp * tau / abs(a_eff)).real) / tau
    assert sigma == pytest.approx(approx, rel=1e-4)  # fast pole shifts it by O(1/|a_eff|)
    sim = simulate(plant, pd, ref, tau, 6.0, 1e-3, x0=jnp.array([0.01, 0.0]))
    norm = jnp.linalg.norm(sim.x - join_state(sim.q_ref, sim.qd_ref), axis=1)
    ts = np.asarray(sim.ts)
    sel = (ts >= 2.0) & (ts <= 6.0)
    slope = np.polyfit(ts[sel], np.log(np.asarray(norm)[sel]), 1)[0]
    assert slope == pytest.approx(sigma, rel=1e-3)


@pytest.mark.slow  # 21 s; simulated growth against the abscissa: test_adaptive_stability
def test_paper_pid_decay_rate_matches_abscissa():
    """The paper's robot under PID (simulation section's gains) at tau = 0.2 s, from a small
    offset, simulated on the nonlinear model with ROS2: the envelope of ||x - x_ref|| decays at
    the spectral abscissa of the loop linearised at rest on the reference (within 2 %)."""
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    pid = controllers(plant)["PID"]
    ref = JointStep(q0, q0, 0.0)
    tau = 0.2
    lin = linearize(ClosedLoop(plant, pid, ref))
    info = st.rightmost_roots_info(lin.A0, lin.A1, tau, k=4)
    sigma = float(info.abscissa)
    assert -1.5 < sigma < -0.5 and bool(info.converged[0])
    x0 = join_state(q0 + 1e-4 * jnp.array([1.0, -1.0, 1.0, 1.0, -1.0]), jnp.zeros(5))
    sim = simulate(plant, pid, ref, tau, 7.0, 1e-3, x0=x0).raise_if_failed()
    norm = jnp.linalg.norm(sim.x - join_state(sim.q_ref, sim.qd_ref), axis=1)
    rate = _peak_decay_rate(sim.ts, norm, 2.0)
    assert rate == pytest.approx(sigma, rel=0.02)


def test_nominal_state_and_bad_input():
    plant = _slide()
    loop = ClosedLoop(plant, DelayedPID([1.0], [1.0], [0.0]), JointStep([0.1], [0.3], 1.0))
    np.testing.assert_allclose(nominal_state(loop, 2.0), [0.3, 0.0, 0.0])
    with pytest.raises(ValueError, match="loop"):
        linearize(plant)
    with pytest.raises(ValueError, match="y must have shape"):
        linearize(loop, y=jnp.zeros(2))
    with pytest.raises(ValueError, match="y_delayed"):
        linearize(loop, y_delayed=jnp.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        linearize(loop, y=jnp.array([jnp.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="t must be"):
        linearize(loop, t=jnp.zeros(2))
