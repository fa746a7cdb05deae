"""The typed design layer (DesignProblem, terms, parametrisations) on a one-joint slide: the same
numbers as the dict-based PDDesign it replaces, gradients of PID, computed-torque and
PD + gravity designs against central finite differences, and clear errors for bad input."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plants import slide as one_joint_slide

import jaxdelay.design as jdd
from jaxdelay.control import (
    DelayedComputedTorque,
    DelayedPD,
    DelayedPID,
    GravityCompensation,
)
from jaxdelay.reference import JointStep
from jaxdelay.stability import M2, Chebyshev, state_weight


@pytest.fixture(scope="module")
def slide():
    return one_joint_slide()


REF = JointStep([0.0], [0.01], 0.1)

# The dict-based PDDesign.loss of jaxdelay 0.1.0 (commit 8ecf3a3, before this layer replaced
# it), one term at a time, at Kp = 2, Kv = 0.01 on the slide: pd_design(plant, REF, 0.05, 1.0,
# 2e-3, 0.01, x0=0, weights={term: 1}, u_scale=0.3, u_max=0.005, abscissa_target=50,
# t_final=1e-3, alpha=1, beta=3, fts_target=0.5, N=12); its fts term was the Chebyshev
# discretisation at N = 12 on 51 times.
OLD_LOSS = {
    "tracking": 0.22490819893289335,
    "effort": 0.0011955600656480354,
    "voltage": 1.7355969361061563,
    "abscissa": 47.797851740692074,
    "theorem1": 419889440.8900231,
    "fts": 1.2682273717206234,
}


def _terms():
    return {
        "tracking": jdd.Tracking(0.01),
        "effort": jdd.Effort(0.3),
        "voltage": jdd.VoltageExcess(0.005),
        "abscissa": jdd.AbscissaHinge(50.0, N=12),
        "theorem1": jdd.Theorem1Margin(1.0, 3.0, 1e-3),
        "fts": jdd.FTSMargin(
            1.0,
            3.0,
            0.5,
            state_weight(jnp.asarray([0.01]), 10.0),
            method=Chebyshev(12, 51),
            norm=M2(),
            sharpness=None,
        ),
    }


@pytest.mark.slow  # 27 s; the dict-based layer it checks against is deprecated (issue 21)
def test_typed_terms_give_the_numbers_of_the_dict_based_design(slide):
    pd = DelayedPD([2.0], [0.01])
    weights = {"tracking": 1.0, "effort": 0.5, "voltage": 2.0, "abscissa": 0.1, "fts": 0.3}
    terms = tuple(t.with_weight(weights.get(k, 0.0)) for k, t in _terms().items())
    problem = jdd.DesignProblem(slide, REF, 0.05, 1.0, 2e-3, terms, x0=jnp.zeros(2))
    values = dict(zip(OLD_LOSS, problem.term_values(pd), strict=True))
    assert values.pop("theorem1") is None  # weight 0: not computed
    for name, value in values.items():
        np.testing.assert_allclose(float(value), OLD_LOSS[name], rtol=1e-12, err_msg=name)
    expected = sum(w * OLD_LOSS[k] for k, w in weights.items())
    np.testing.assert_allclose(float(problem.loss(pd)), expected, rtol=1e-12)
    # the deprecated dict wrapper builds the same terms, in the order of LOSS_TERMS
    design = jdd.pd_design(
        slide,
        REF,
        0.05,
        1.0,
        2e-3,
        0.01,
        x0=jnp.zeros(2),
        weights=weights,
        u_scale=0.3,
        u_max=0.005,
        abscissa_target=50.0,
        t_final=1e-3,
        alpha=1.0,
        beta=3.0,
        fts_target=0.5,
        N=12,
    )
    for ours, theirs in zip(problem.terms, design.problem.terms, strict=True):
        assert type(ours) is type(theirs) and ours.weight == theirs.weight
        for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(theirs), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-15)
    assert design.weights == tuple(sorted(weights.items()))


def test_metrics_are_typed_and_match_the_terms(slide):
    terms = tuple(_terms().values())
    problem = jdd.DesignProblem(slide, REF, 0.05, 1.0, 2e-3, terms, x0=jnp.zeros(2), N=12)
    m = problem.metrics(DelayedPD([2.0], [0.01]))
    assert isinstance(m, jdd.DesignMetrics) and m.ts is None
    np.testing.assert_allclose(m.tracking, [OLD_LOSS["tracking"]], rtol=1e-12)
    np.testing.assert_allclose(m.effort, [OLD_LOSS["effort"]], rtol=1e-12)
    np.testing.assert_allclose(float(m.abscissa) + 50.0, OLD_LOSS["abscissa"], rtol=1e-12)
    np.testing.assert_allclose(-float(m.theorem1_margin), OLD_LOSS["theorem1"], rtol=1e-12)
    assert bool(m.stable) == (float(m.abscissa) < 0) and not bool(m.failed)
    # without a Theorem1Margin term its metrics are None, not NaN
    bare = jdd.DesignProblem(slide, REF, 0.05, 1.0, 2e-3, (jdd.Tracking(0.01),))
    assert bare.metrics(DelayedPD(2.0, 0.01)).theorem1_margin is None


def _fd_check(problem, controller, parametrization, h=1e-5, rtol=2e-4):
    """jax.grad of the loss in the log design variables against central differences."""
    v0 = parametrization.to_variables(controller)
    lv0 = tuple(jnp.log(v) for v in v0)

    def f(lv):
        return problem.loss(parametrization.from_variables(controller, tuple(map(jnp.exp, lv))))

    value_and_grad = eqx.filter_jit(jax.value_and_grad(f))  # one compile for both
    value, grad = value_and_grad(lv0)
    assert np.isfinite(float(value)) and float(value) > 0
    for k in range(len(lv0)):
        for i in range(lv0[k].shape[0]):
            e = [jnp.zeros_like(x) for x in lv0]
            e[k] = e[k].at[i].set(h)
            up = tuple(x + d for x, d in zip(lv0, e, strict=True))
            dn = tuple(x - d for x, d in zip(lv0, e, strict=True))
            fd = (float(value_and_grad(up)[0]) - float(value_and_grad(dn)[0])) / (2 * h)
            np.testing.assert_allclose(
                float(grad[k][i]), fd, rtol=rtol, atol=1e-9 * abs(float(value))
            )


@pytest.mark.slow  # 25-36 s: the certified abscissa's three solves compile into the gradient
def test_pid_design_gradient_matches_finite_differences(slide):
    # tracking plus an active abscissa hinge; Kp, Td = Kv / Kp and Ki are the variables
    terms = (jdd.Tracking(0.01), jdd.AbscissaHinge(50.0, weight=0.01, N=8))
    problem = jdd.DesignProblem(slide, REF, 0.05, 0.3, 5e-3, terms, x0=jnp.zeros(2))
    pid = DelayedPID([2.0], [1.0], [0.02])
    param = jdd.DerivativeTime(extra=lambda c: c.Ki)
    assert param.variable_names(pid) == ("Kp", "Kv/Kp", "Ki")
    _fd_check(problem, pid, param)


@pytest.mark.slow  # about 80 s on 2 loaded cores: XLA compiles the CT law's H(q), h(q, q') twice
def test_computed_torque_design_gradient_matches_finite_differences(slide):
    terms = (jdd.Tracking(0.01), jdd.AbscissaHinge(50.0, weight=0.01, N=8))
    problem = jdd.DesignProblem(slide, REF, 0.05, 0.3, 5e-3, terms, x0=jnp.zeros(2))
    ct = DelayedComputedTorque.critically_damped(slide, 5.0)
    _fd_check(problem, ct, jdd.Leaves(lambda c: (c.Kp, c.Kv)))


def test_pd_with_gravity_compensation_learns_only_its_gains():
    """Under gravity along the slide the compensated PD is designable: learning lowers the loss and
    the controller's model (its own leaves) stays fixed. (The gradient through the equilibrium
    under gravity is checked against finite differences in test_gravity.py.)"""
    plant = one_joint_slide(gravity=(-9.81, 0, 0))
    problem = jdd.DesignProblem(plant, REF, 0.05, 0.3, 5e-3, (jdd.Tracking(0.01),))
    pd = DelayedPD(1.0, 0.01, gravity=GravityCompensation(plant))
    res = jdd.learn(problem, pd, max_steps=15, learning_rate=0.2, progress=False)
    assert isinstance(res.params, DelayedPD) and res.best_loss < 0.5 * float(res.losses[0])
    same = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), res.params.gravity, pd.gravity)
    assert all(jax.tree.leaves(same))  # the model was not a design variable
    names = jdd.named_leaves(res.params, lambda c: (c.Kp, c.Kv, c.gravity.model.chain.masses))
    assert list(names) == ["Kp", "Kv", "gravity.model.chain.masses"]


def test_leaves_and_derivative_time_are_inverse_maps():
    pid = DelayedPID([2.0, 3.0], [1.0, 0.5], [0.02, 0.3])
    for param in (jdd.Leaves(lambda c: (c.Ki, c.Kv)), jdd.DerivativeTime(extra=lambda c: c.Ki)):
        back = param.from_variables(pid, param.to_variables(pid))
        for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(pid), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-15)
    Kp, Td = jdd.DerivativeTime().to_variables(pid)
    np.testing.assert_allclose(Td, np.asarray([0.02, 0.3]) / np.asarray([2.0, 3.0]))


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: jdd.parametrization_from_name("derivative_time"), "parametrization must be one"),
        (lambda: jdd.from_design_variables({"Kp": 1.0, "Td": 1.0}, "log"), "parametrization"),
        (lambda: jdd.Leaves(lambda c: c).check(DelayedPD(1.0, 1.0)), "select array leaves"),
        (lambda: jdd.Leaves(lambda c: c.Ki).check(DelayedPD(1.0, 1.0)), "could not select"),
        (lambda: jdd.Leaves(lambda c: (c.Kp, c.Kp)).check(DelayedPD(1.0, 1.0)), "more than once"),
        (lambda: jdd.DerivativeTime().check(DelayedPD(1.0, 0.0)), r"Kv/Kp must be finite and > 0"),
        (lambda: jdd.Tracking(-1.0), "Tracking.scale"),
        (lambda: jdd.Effort(0.0), "Effort.u_scale"),
        (lambda: jdd.VoltageExcess(24.0, weight=-1.0), "VoltageExcess.weight"),
        (lambda: jdd.AbscissaHinge(N=3), r"AbscissaHinge.N must be in \[4, 200\] \(an integer\)"),
        (lambda: jdd.Theorem1Margin(beta=0.0), "Theorem1Margin.beta"),
        (lambda: jdd.FTSMargin(horizon=-1.0), "FTSMargin.horizon"),
        (lambda: jdd.FTSMargin(method="steps"), "FTSMargin.method"),
    ],
)
def test_bad_parametrization_or_term_names_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"terms": ()}, "terms must be a non-empty tuple"),
        ({"terms": ("tracking",)}, "terms must be a non-empty tuple"),
        ({"terms": (jdd.Tracking(0.01, weight=0.0),)}, "at least one term weight"),
        ({"terms": (jdd.Tracking([0.01, 0.02]),)}, r"Tracking.scale .* shape \(1,\)"),
        ({"tau": -0.1}, "tau"),
        ({"dt": 2.0}, "dt must be <= t1"),
        ({"max_delay": 0.01}, "max_delay"),
        ({"method": "euler"}, "method must be one of"),
        ({"x0": jnp.zeros(3)}, r"x0 must have shape \(2,\)"),
    ],
)
def test_bad_problem_input_names_the_parameter(slide, kwargs, match):
    args = {"tau": 0.05, "t1": 1.0, "dt": 4e-3, "terms": (jdd.Tracking(0.01),), **kwargs}
    with pytest.raises(ValueError, match=match):
        jdd.DesignProblem(
            slide, REF, args.pop("tau"), args.pop("t1"), args.pop("dt"), args.pop("terms"), **args
        )
    problem = jdd.DesignProblem(slide, REF, 0.05, 1.0, 4e-3, (jdd.Tracking(0.01),))
    with pytest.raises(ValueError, match="controller must be"):
        jdd.learn(problem, {"Kp": 1.0, "Kv": 1.0}, progress=False)


class _CountingTracking(jdd.Tracking):
    """Tracking that counts how often it is traced (a Python side effect runs only then)."""

    def per_joint(self, sim):
        _TRACES.append(1)
        return super().per_joint(sim)


_TRACES = []


def test_the_loss_compiles_once_per_structure(slide):
    # the loss is one jitted program of (problem, controller): new gains, a new delay (a leaf)
    # and a new problem object of the same structure reuse it; the value is that of the term on
    # a direct simulation
    problem = jdd.DesignProblem(
        slide, REF, 0.05, 0.5, 5e-3, (_CountingTracking(0.01),), x0=jnp.zeros(2), max_delay=0.1
    )
    first = problem.loss(DelayedPD([2.0], [0.01]))
    traced = len(_TRACES)
    other = DelayedPD([3.0], [0.02])
    again = problem.with_delay(0.08)
    loss = again.loss(other)
    rebuilt = jdd.DesignProblem(
        slide, REF, 0.05, 0.5, 5e-3, (_CountingTracking(0.01),), x0=jnp.zeros(2), max_delay=0.1
    )
    np.testing.assert_array_equal(rebuilt.loss(DelayedPD([2.0], [0.01])), first)
    assert len(_TRACES) == traced
    direct = jnp.mean(jdd.tracking_error(again.simulate(other), 0.01))
    np.testing.assert_allclose(loss, direct, rtol=1e-12)
    assert abs(float(loss) - float(first)) > 1e-3 * float(first)  # not the first call's value


def test_a_delay_beyond_max_delay_is_refused_before_the_compiled_call(slide):
    problem = jdd.DesignProblem(slide, REF, 0.05, 0.5, 5e-3, (jdd.Tracking(0.01),), max_delay=0.1)
    pd = DelayedPD([2.0], [0.01])
    for call in (problem.with_delay(0.2).loss, problem.with_delay(0.2).metrics):
        with pytest.raises(ValueError, match=r"tau = 0.2 exceeds the problem's max_delay = 0.1"):
            call(pd)
    with pytest.raises(ValueError, match="tau must be >= 0"):
        problem.with_delay(-0.01).loss(pd)
