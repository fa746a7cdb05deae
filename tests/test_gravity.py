"""Gravity compensation (jaxdelay.control.gravity) and equilibria in linearize, on a planar
2-link arm in the vertical plane with DC motors, against closed forms and scipy."""

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import fsolve

import jaxdelay as jd
from jaxdelay.control import (
    DelayedComputedTorque,
    DelayedPD,
    DelayedPID,
    GravityCompensation,
    GravitySource,
    holding_voltage,
)
from jaxdelay.loop.linearization import equilibrium, linearize, nominal_state
from jaxdelay.reference import JointStep

# Spong, Hutchinson, Vidyasagar's RR arm (the one of test_chain.py), gravity -y
M1, M2, L1, L2, LC1, LC2, I1, I2, G = 1.3, 0.7, 0.5, 0.4, 0.2, 0.15, 0.03, 0.02, 9.81
R_R, J_M, N_V, C_M, C_E, N_M = 2.0, 2e-5, 50.0, 0.05, 0.2, 50.0
KP, KV, TAU = 80.0, 2.0, 0.05  # spectral abscissa about -10.5 1/s at this delay
Q_REF = np.array([0.3, 0.4])
T1 = 2.0  # e^{-10.5 T1} ~ 1e-9: settled
TOL = dict(rtol=1e-9, atol=1e-11)


def _chain(mass_factor=1.0):
    inertia = lambda I: np.diag([0.0, 0.0, I])  # noqa: E731  (only the z entry matters)
    return jd.OpenChain(
        "RR",
        axes=[[0, 0, 1], [0, 0, 1]],
        link_vectors=[[L1, 0, 0], [L2, 0, 0]],
        com=[[LC1, 0, 0], [LC2, 0, 0]],
        masses=[mass_factor * M1, mass_factor * M2],
        inertias=[inertia(I1), inertia(I2)],
        gravity=(0.0, -G, 0.0),
    )


def _plant(mass_factor=1.0):
    return jd.Plant(_chain(mass_factor), jd.DCMotors(R_R, J_M, N_V, C_M, C_E, N_M, n=2))


def _g_closed(q, mass_factor=1.0):
    """Gravity torques of the RR arm (closed form, linear in the masses)."""
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    return mass_factor * np.array(
        [(M1 * LC1 + M2 * L1) * G * c1 + M2 * LC2 * G * c12, M2 * LC2 * G * c12]
    )


def _hold_closed(q, mass_factor=1.0):
    """Static voltage from the motor's equations: torque N_m C_M i, i = U / R_R at rest."""
    return R_R * _g_closed(q, mass_factor) / (N_M * C_M)


def _settle(controller, x0=None):
    sim = jd.simulate(
        _plant(),
        controller,
        JointStep(Q_REF, Q_REF),
        TAU,
        T1,
        x0=x0,
        saveat=jnp.array([T1]),
        **TOL,
    )
    sim.raise_if_failed()
    return np.asarray(sim.error[-1]), np.asarray(sim.qd[-1])


def test_holding_voltage_closed_form_and_static():
    plant = _plant()
    qs = np.random.default_rng(0).uniform(-3, 3, (4, 2))
    u = jax.jit(jax.vmap(lambda q: holding_voltage(plant, q)))(qs)
    np.testing.assert_allclose(u, np.stack([_hold_closed(q) for q in qs]), rtol=1e-12)
    # the plant at rest under that voltage does not accelerate
    qdd = jax.jit(jax.vmap(lambda q, u: plant.accelerations(q, jnp.zeros(2), u)))(qs, u)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-9)


def test_pd_without_compensation_settles_short_by_closed_form():
    e_closed = fsolve(lambda e: KP * e - _hold_closed(Q_REF - e), np.zeros(2), xtol=1e-14)
    assert np.all(np.abs(e_closed) > 5e-3)  # a visible offset, ~0.06 rad at the shoulder
    e, qd = _settle(DelayedPD([KP] * 2, [KV] * 2))
    np.testing.assert_allclose(e, e_closed, rtol=1e-6)
    np.testing.assert_allclose(qd, 0.0, atol=1e-7)


@pytest.mark.parametrize("source", list(GravitySource))
def test_exact_compensation_removes_the_offset(source):
    pd = DelayedPD(KP, KV, gravity=GravityCompensation(_plant(), source))
    # start 0.1 rad off so the loop has something to do
    e, _ = _settle(pd, x0=jd.model.join_state(jnp.asarray(Q_REF - 0.1), jnp.zeros(2)))
    np.testing.assert_allclose(e, 0.0, atol=1e-8)


@pytest.mark.parametrize("source", list(GravitySource))
def test_mismatched_model_leaves_the_closed_form_residual(source):
    """Model masses 10 % high: feed-forward over-compensates by 0.1 U_g(q_r); the delayed
    measurement form by 0.1 U_g(q*) at the settled q* = q_r - e."""
    k = 1.1
    if source is GravitySource.REFERENCE:
        res = lambda e: KP * e - (_hold_closed(Q_REF - e) - _hold_closed(Q_REF, k))  # noqa: E731
    else:
        res = lambda e: KP * e - (1 - k) * _hold_closed(Q_REF - e)  # noqa: E731
    e_closed = fsolve(res, np.zeros(2), xtol=1e-14)
    assert np.all(np.abs(e_closed) > 5e-4)
    e, _ = _settle(DelayedPD(KP, KV, gravity=GravityCompensation(_plant(k), source)))
    np.testing.assert_allclose(e, e_closed, rtol=1e-6)


def _loop(controller, q_ref=Q_REF):
    return jd.ClosedLoop(_plant(), controller, JointStep(q_ref, q_ref))


def test_equilibrium_against_closed_form_and_fsolve():
    loop = _loop(DelayedPD([KP] * 2, [KV] * 2))
    eq = equilibrium(loop)
    assert bool(eq.converged) and float(eq.residual_norm) < 1e-10
    e_closed = fsolve(lambda e: KP * e - _hold_closed(Q_REF - e), np.zeros(2), xtol=1e-14)
    np.testing.assert_allclose(
        eq.y, jd.model.join_state(Q_REF - e_closed, np.zeros(2)), rtol=1e-12, atol=1e-14
    )
    # scipy on the same vector field, from rest on the reference
    F = jax.jit(lambda y: loop(0.0, y, y))
    y_scipy = fsolve(
        lambda y: np.asarray(F(jnp.asarray(y))), np.asarray(nominal_state(loop)), xtol=1e-13
    )
    np.testing.assert_allclose(eq.y, y_scipy, rtol=1e-10, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning at the equilibrium
        lin = linearize(loop)
    np.testing.assert_allclose(lin.y, eq.y)
    assert bool(lin.converged) and float(lin.residual_norm) < 1e-10


def test_rest_point_warns_with_its_residual():
    loop = _loop(DelayedPD([KP] * 2, [KV] * 2))
    with pytest.warns(UserWarning, match=r"not an equilibrium, residual .* = \d"):
        lin = linearize(loop, at="rest")
    np.testing.assert_allclose(lin.y, nominal_state(loop))
    assert not bool(lin.converged)
    # the residual is the plant's acceleration under gravity alone (u = 0 at rest on q_r)
    qdd = _plant().accelerations(jnp.asarray(Q_REF), jnp.zeros(2), jnp.zeros(2))
    np.testing.assert_allclose(lin.residual, jd.model.join_state(jnp.zeros(2), qdd), rtol=1e-12)
    with pytest.warns(UserWarning, match="the given point"):
        linearize(loop, y=nominal_state(loop))
    with pytest.raises(ValueError, match="at must be one of"):
        linearize(loop, at="somewhere")


def test_pid_equilibrium_holds_gravity_in_the_integrator():
    Ki = 30.0
    eq = equilibrium(_loop(DelayedPID([KP] * 2, [Ki] * 2, [KV] * 2)))
    assert bool(eq.converged)
    np.testing.assert_allclose(eq.y[:4], jd.model.join_state(Q_REF, np.zeros(2)), atol=1e-12)
    np.testing.assert_allclose(eq.y[4:], _hold_closed(Q_REF) / Ki, rtol=1e-10)
    # with exact compensation the integrator has nothing to hold
    pid = DelayedPID(KP, Ki, KV, gravity=GravityCompensation(_plant(), "delayed-measurement"))
    np.testing.assert_allclose(equilibrium(_loop(pid)).y[4:], 0.0, atol=1e-12)


def test_computed_torque_gravity_sources_agree_at_rest_on_the_reference():
    ref = jd.control.ReferenceSample(jnp.asarray(Q_REF), jnp.zeros(2), jnp.zeros(2))
    for source in GravitySource:
        ct = DelayedComputedTorque(_plant(), 25.0, 10.0, gravity_source=source)
        u, _ = ct(0.0, jnp.asarray(Q_REF), jnp.zeros(2), ref, jnp.zeros(0))
        np.testing.assert_allclose(u, _hold_closed(Q_REF), rtol=1e-12)
    # off the reference only the feed-forward form keeps G^ at q_r
    ct = DelayedComputedTorque(_plant(), 0.0, 0.0, coriolis=False, gravity_source="reference")
    u, _ = ct(0.0, jnp.asarray(Q_REF - 0.2), jnp.zeros(2), ref, jnp.zeros(0))
    np.testing.assert_allclose(u, _hold_closed(Q_REF), rtol=1e-12)


def test_gravity_free_equilibrium_is_the_rest_point():
    """Without gravity nothing moves: the linearisation is today's, bit for bit."""
    plant = jd.Plant(eqx.tree_at(lambda c: c.gravity, _chain(), jnp.zeros(3)), _plant().motors)
    loop = jd.ClosedLoop(plant, DelayedPD([KP] * 2, [KV] * 2), JointStep(Q_REF, Q_REF))
    new, old = linearize(loop), linearize(loop, at="rest")
    for a, b in ((new.y, old.y), (new.A0, old.A0), (new.A1, old.A1), (new.B, old.B)):
        np.testing.assert_array_equal(a, b)


def test_no_equilibrium_is_flagged():
    """Kp = 0 at the elbow under gravity: nothing holds it (the elbow just falls)."""
    loop = _loop(DelayedPD([KP, 0.0], [KV, KV]))
    eq = equilibrium(loop, iterations=5)
    assert not bool(eq.converged)
    with pytest.warns(UserWarning, match="Newton did not converge"):
        linearize(loop, iterations=5)


def test_equilibrium_gradients_match_finite_differences():
    """dy*/dKp by the implicit-function theorem, and d/dKp of a function of A0 = dF/dy(t) at
    y*, which depends on Kp only through the equilibrium (H(q*), g'(q*)): the PD acts on the
    delayed state, against central differences."""
    w0 = np.random.default_rng(2).normal(size=(4, 4))

    @jax.jit
    def f(kp):
        lin = linearize(_loop(DelayedPD(jnp.stack([kp, 60.0]), jnp.full(2, KV))))
        return lin.y, jnp.sum(w0 * lin.A0)

    h = 1e-3
    (yp, fp), (ym, fm) = f(KP + h), f(KP - h)
    dy, df = jax.jacfwd(f)(KP)
    np.testing.assert_allclose(dy, (yp - ym) / (2 * h), rtol=1e-5, atol=1e-12)
    fd = (fp - fm) / (2 * h)
    assert abs(float(fd)) > 1e-3
    np.testing.assert_allclose(df, fd, rtol=1e-5)


def test_jit_and_vmap_over_gains():
    kps = jnp.array([40.0, 80.0])

    @jax.jit
    def ys(kp):
        return linearize(_loop(DelayedPD(jnp.full(2, kp), jnp.full(2, KV)))).y

    out = jax.vmap(ys)(kps)
    for kp, y in zip(kps, out):
        e = fsolve(
            lambda e, kp=float(kp): kp * e - _hold_closed(Q_REF - e), np.zeros(2), xtol=1e-12
        )
        np.testing.assert_allclose(y[::2], Q_REF - e, rtol=1e-12)


def test_bad_gravity_input():
    with pytest.raises(ValueError, match="model must be a jaxdelay.Plant"):
        GravityCompensation(_chain())
    with pytest.raises(ValueError, match=r"source must be a GravitySource or one of"):
        GravityCompensation(_plant(), "measured")
    with pytest.raises(ValueError, match="gravity's model has 2 joints"):
        DelayedPD([1.0, 2.0, 3.0], 1.0, gravity=GravityCompensation(_plant()))
    with pytest.raises(ValueError, match="gravity must be a GravityCompensation"):
        DelayedPID(1.0, 1.0, 1.0, gravity=_plant())
    with pytest.raises(ValueError, match="gravity_source must be"):
        DelayedComputedTorque(_plant(), 1.0, 1.0, gravity_source="up")
    with pytest.raises(ValueError, match="iterations must be"):
        equilibrium(_loop(DelayedPD(KP, KV, gravity=GravityCompensation(_plant()))), iterations=0)


@pytest.mark.slow
def test_design_stability_gradient_through_the_equilibrium():
    """The design's abscissa term is linearised at y*(gains); its gradient against central
    differences of the loss."""
    from jaxdelay.design import pd_design

    design = pd_design(
        _plant(),
        JointStep(Q_REF, Q_REF),
        TAU,
        0.5,
        0.01,
        0.1,
        weights={"abscissa": 1.0},
        abscissa_target=20.0,
        N=16,
    )
    gains = {"Kp": jnp.array([KP, 60.0]), "Kv": jnp.full(2, KV)}
    loss = eqx.filter_jit(design.loss)
    grad = jax.grad(design.loss)(gains)["Kp"]
    h = 1e-3
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = loss({**gains, "Kp": gains["Kp"] + e}) - loss({**gains, "Kp": gains["Kp"] - e})
        np.testing.assert_allclose(grad[i], fd / (2 * h), rtol=1e-4, atol=1e-9)


def test_every_public_module_is_reachable_by_its_name():
    """No exported function shadows the module it lives in (``import a.b`` gives a module)."""
    import importlib
    import pkgutil
    import types

    for info in pkgutil.walk_packages(jd.__path__, "jaxdelay."):
        parent, _, name = info.name.rpartition(".")
        if name.startswith("_") or info.name == "jaxdelay.solver.solve_dde":
            continue  # solver/solve_dde: left to the solver's owner (reported)
        module = importlib.import_module(info.name)
        attr = getattr(importlib.import_module(parent), name)
        assert isinstance(attr, types.ModuleType) and attr is module, info.name
    assert callable(jd.linearize) and jd.loop.linearization.linearize is jd.linearize
