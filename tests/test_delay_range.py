"""Robust design over a set of delays: the delay sets and aggregations, the vmapped loss against
single-delay losses computed one by one, its gradient against central differences, the exact
certificate against the closed form of the scalar delay equation, and the config's errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _plants import slide as one_joint_slide

import jaxdelay.design as jdd
from jaxdelay.app.config import ConfigError, dumps, resolve
from jaxdelay.control import DelayedPD
from jaxdelay.reference import JointStep

REF = JointStep([0.0], [0.01], 0.05)
GAINS = DelayedPD(jnp.asarray([2.0]), jnp.asarray([0.01]))


# -- delay sets and aggregations --------------------------------------------------------------


@pytest.mark.parametrize("n", [2, 3, 5, 16])
def test_lobatto_range_integrates_polynomials_and_includes_the_ends(n):
    lo, hi = 0.05, 0.3
    d = jdd.DelayRange(lo, hi, n)
    t, w = np.asarray(d.taus), np.asarray(d.weights)
    assert (t[0], t[-1]) == (lo, hi) and np.all(np.diff(t) > 0)
    assert w.sum() == pytest.approx(1.0, abs=1e-14) and np.all(w > 0)
    for k in range(2 * n - 2):  # exact to degree 2n - 3: the mean of tau^k over [lo, hi]
        exact = (hi ** (k + 1) - lo ** (k + 1)) / ((k + 1) * (hi - lo))
        assert np.sum(w * t**k) == pytest.approx(exact, rel=1e-12)
    assert (d.lo, d.hi, d.n) == (lo, hi, n)


def test_uniform_range_and_explicit_set():
    u = jdd.DelayRange(0.0, 1.0, 5, rule="uniform")
    np.testing.assert_allclose(u.taus, np.linspace(0, 1, 5))
    np.testing.assert_allclose(u.weights, [1 / 8, 1 / 4, 1 / 4, 1 / 4, 1 / 8])
    s = jdd.DelaySet([0.1, 0.3, 0.2], [1.0, 2.0, 1.0])
    np.testing.assert_allclose(s.weights, [0.25, 0.5, 0.25])
    assert (s.lo, s.hi) == (0.1, 0.3)
    np.testing.assert_allclose(jdd.DelaySet([0.1, 0.2]).weights, [0.5, 0.5])


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: jdd.DelayRange(0.3, 0.05, 4), "0 <= lo < hi"),
        (lambda: jdd.DelayRange(-0.1, 0.2, 4), "0 <= lo < hi"),
        (lambda: jdd.DelayRange(0.0, math.inf, 4), "DelayRange.hi must be a finite number"),
        (lambda: jdd.DelayRange(0.0, 0.2, 1), r"DelayRange.n must be an integer in \[2, 4096\]"),
        (lambda: jdd.DelayRange(0.0, 0.2, 4.0), "DelayRange.n must be an integer"),
        (lambda: jdd.DelayRange(0.0, 0.2, 4, rule="gauss"), "DelayRange.rule must be one of"),
        (lambda: jdd.DelaySet([]), "DelaySet.taus must be a list of 1 to"),
        (lambda: jdd.DelaySet([0.1, -0.1]), "DelaySet.taus must be finite delays >= 0"),
        (lambda: jdd.DelaySet([0.1, 0.1]), "DelaySet.taus must be distinct"),
        (lambda: jdd.DelaySet([0.1, 0.2], [1.0]), "one weight per delay"),
        (lambda: jdd.DelaySet([0.1, 0.2], [1.0, 0.0]), "weights must be finite and > 0"),
        (lambda: jdd.SmoothWorstCase(0.0), "temperature must be finite and > 0"),
    ],
)
def test_delay_set_errors_name_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_smooth_worst_case_within_its_bound_of_the_max():
    rng = np.random.default_rng(0)
    for T in (1e-3, 0.1, 1.0):
        agg = jdd.SmoothWorstCase(T)
        for n in (1, 4, 16):
            L = jnp.asarray(rng.uniform(0, 1, n))
            v = float(agg(L, jnp.full(n, 1 / n)))
            assert float(L.max()) <= v <= float(L.max()) + agg.bound(n) + 1e-15
        L = jnp.full(16, 0.3)  # all equal: the upper bound is reached
        assert float(agg(L, L)) == pytest.approx(0.3 + T * math.log(16), rel=1e-13)
    w = jnp.asarray([0.2, 0.3, 0.5])
    assert float(jdd.WeightedMean()(jnp.asarray([1.0, 2.0, 4.0]), w)) == pytest.approx(2.8)


# -- the certificate: x' = -a x - b x(t - tau) ---------------------------------------------------


@pytest.mark.parametrize("a, b", [(1.0, 2.0), (0.5, 3.0), (-1.0, 4.0)])
def test_certificate_matches_the_scalar_closed_form(a, b):
    # a < |b|, a + b > 0: stable at tau = 0, the root crosses at omega = sqrt(b^2 - a^2) when
    # cos(omega tau) = -a / b, i.e. tau_c = arccos(-a / b) / sqrt(b^2 - a^2)
    tc = math.acos(-a / b) / math.sqrt(b * b - a * a)
    A0, A1 = np.array([[-a]]), np.array([[-b]])
    cert = jdd.robust_certificate(A0, A1, 0.999 * tc)
    assert cert.stable_at_zero and cert.holds
    assert cert.critical_delay == pytest.approx(tc, rel=1e-10)
    assert cert.crossing_frequency == pytest.approx(math.sqrt(b * b - a * a), rel=1e-10)
    assert not jdd.robust_certificate(A0, A1, 1.001 * tc).holds
    assert "NOT certified" in jdd.robust_certificate(A0, A1, 1.001 * tc).describe()


def test_certificate_delay_independent_and_unstable_cases():
    # a >= |b|: stable at every delay (tau_c = inf)
    cert = jdd.robust_certificate(np.array([[-2.0]]), np.array([[1.0]]), 1e3)
    assert cert.holds and math.isinf(cert.critical_delay)
    # a + b < 0: unstable already at tau = 0
    cert = jdd.robust_certificate(np.array([[1.0]]), np.array([[-0.5]]), 0.0)
    assert not cert.stable_at_zero and not cert.holds and cert.critical_delay == 0.0
    with pytest.raises(ValueError, match="hi must be a delay >= 0"):
        jdd.robust_certificate(np.array([[-1.0]]), np.array([[0.0]]), -1.0)


# -- the robust problem on the one-joint slide ---------------------------------------------------


@pytest.fixture(scope="module")
def problems():
    plant = one_joint_slide()
    terms = (jdd.Tracking(0.01), jdd.DelayMargin(0.0, weight=0.5))
    delays = jdd.DelaySet([0.02, 0.035, 0.06], [1.0, 2.0, 1.5])
    # N = 4: the metrics' abscissa at the lowest degree (only its shape is checked): less to compile
    robust = jdd.DesignProblem(plant, REF, delays, 0.2, 5e-3, terms, N=4)
    single = jdd.DesignProblem(plant, REF, 0.06, 0.2, 5e-3, terms, N=4)
    return robust, single, delays


def test_robust_loss_is_the_weighted_mean_of_single_delay_losses(problems):
    robust, single, delays = problems
    assert robust.robust and not single.robust and robust.max_delay == 0.06
    assert float(robust.tau) == 0.06
    taus, w = np.asarray(delays.taus), np.asarray(delays.weights)
    # the truth, one delay at a time: tracking at tau_i; DelayMargin (at the largest delay) once
    tracking = np.array([float(single.with_delay(t).term_values(GAINS)[0]) for t in taus])
    margin = float(single.term_values(GAINS)[1])
    expected = np.sum(w * tracking) + 0.5 * margin
    assert float(robust.loss(GAINS)) == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(robust.losses_per_delay(GAINS), tracking, rtol=1e-12)


@pytest.mark.slow  # a third compiled loss (about 30 s on 2 loaded cores)
def test_robust_worst_case_loss_is_within_its_bound_of_the_max(problems):
    robust, single, delays = problems
    taus = np.asarray(delays.taus)
    tracking = np.array([float(single.with_delay(t).term_values(GAINS)[0]) for t in taus])
    margin = float(single.term_values(GAINS)[1])
    worst = jdd.DesignProblem(
        robust.plant, REF, delays, 0.2, 5e-3, robust.terms, N=4,
        aggregation=jdd.SmoothWorstCase(1e-4),
    )  # fmt: skip
    v = float(worst.loss(GAINS)) - 0.5 * margin
    assert tracking.max() <= v + 1e-15 <= tracking.max() + 1e-4 * math.log(3) + 1e-12


@pytest.mark.slow
def test_robust_gradient_matches_central_differences(problems):
    robust, _, _ = problems

    def loss(kp, kv):
        return robust.loss(DelayedPD(jnp.asarray([kp]), jnp.asarray([kv])))

    g = jax.grad(loss, argnums=(0, 1))(2.0, 0.01)
    for i, h in enumerate((1e-4, 1e-6)):
        at = [(2.0 + d, 0.01) if i == 0 else (2.0, 0.01 + d) for d in (h, -h)]
        fd = (float(loss(*at[0])) - float(loss(*at[1]))) / (2 * h)
        assert float(g[i]) == pytest.approx(fd, rel=1e-5)


def test_robust_certificate_of_the_problem(problems):
    robust, single, delays = problems
    cert = robust.certificate(GAINS)
    lin = single.linearize(GAINS)
    tc = float(jdd.critical_delay_with_gradient(lin.A0, lin.A1))
    assert cert.hi == 0.06 and cert.critical_delay == pytest.approx(tc, rel=1e-12)
    assert cert.holds == (cert.stable_at_zero and tc >= 0.06)


@pytest.mark.slow  # compiles the vmapped metrics (about 60 s on 2 loaded cores)
def test_robust_metrics_have_a_delay_axis(problems):
    robust, single, delays = problems
    m = robust.metrics(GAINS)
    assert m.tracking.shape == (3, 1) and m.abscissa.shape == (3,)
    one = single.with_delay(0.035).metrics(GAINS)
    np.testing.assert_allclose(m.tracking[1], one.tracking, rtol=1e-12)


def test_robust_problem_rebuilds_and_refuses_bad_arguments(problems):
    import dataclasses

    robust, single, delays = problems
    again = dataclasses.replace(robust, N=12)
    assert again.robust and again.N == 12 and again.max_delay == robust.max_delay
    assert robust.with_max_delay(0.1).max_delay == 0.1
    assert not robust.with_delay(0.03).robust
    with pytest.raises(ValueError, match="aggregation combines the losses of a delay set"):
        jdd.DesignProblem(
            single.plant, REF, 0.05, 0.2, 5e-3, single.terms, aggregation=jdd.WeightedMean()
        )
    with pytest.raises(ValueError, match="aggregation must be"):
        jdd.DesignProblem(single.plant, REF, delays, 0.2, 5e-3, single.terms, aggregation="max")
    with pytest.raises(ValueError, match="max_delay must be finite and >= tau = 0.06"):
        jdd.DesignProblem(single.plant, REF, delays, 0.2, 5e-3, single.terms, max_delay=0.05)
    with pytest.raises(ValueError, match="losses_per_delay needs a robust problem"):
        single.losses_per_delay(GAINS)


# -- the configuration ----------------------------------------------------------------------------


def test_config_delay_range_and_set(tmp_path):
    c = resolve(None, [("problem", "tau", [0.05, 0.3]), ("problem", "aggregation", "worst")])
    p = c.problem
    assert p.robust and p.tau == (0.05, 0.3) and p.tau_max == 0.3 and p.n_delays == 16
    d = p.delay_set()
    assert isinstance(d, jdd.DelayRange) and (d.lo, d.hi, d.n) == (0.05, 0.3, 16)
    assert isinstance(p.aggregation_term(), jdd.SmoothWorstCase)
    f = tmp_path / "c.toml"
    f.write_text(dumps(c))
    assert resolve(f) == c
    c = resolve(None, [("problem", "taus", [0.1, 0.3, 0.2]), ("problem", "weights", [1, 2, 1])])
    assert c.problem.tau == 0.3 and isinstance(c.problem.delay_set(), jdd.DelaySet)
    f.write_text(dumps(c))
    assert resolve(f) == c
    assert not resolve().problem.robust and resolve().problem.delay_set() is None


@pytest.mark.parametrize(
    "overrides, match",
    [
        ([("problem", "tau", [0.3, 0.05])], r"'problem.tau': a range \[lo, hi\] needs 0 <= lo"),
        ([("problem", "tau", [0.1, 0.2, 0.3])], "'problem.tau': expected a delay .* problem.taus"),
        ([("problem", "tau", [-0.1, 0.2])], r"'problem.tau\[0\]': must be >= 0"),
        ([("problem", "tau", "fast")], "'problem.tau': expected a number"),
        ([("problem", "n_delays", 1)], r"'problem.n_delays': must be >= 2 \(allowed: \[2, 409"),
        ([("problem", "weights", [1.0])], "'problem.weights': weights go with explicit delays"),
        ([("problem", "taus", [0.1, 0.1])], "'problem.taus': the delays must be distinct"),
        ([("problem", "taus", [0.1])], "'problem.taus': expected 2 to 4096 delays"),
        ([("problem", "taus", [0.1, 0.2]), ("problem", "weights", [1.0])],
         "'problem.weights': expected one weight per delay"),
        ([("problem", "taus", [0.1, 0.2]), ("problem", "weights", [1.0, 0.0])],
         r"'problem.weights\[1\]': must be > 0"),
        ([("problem", "taus", [0.1, 0.2]), ("problem", "tau", 0.5)],
         "'problem.tau': with problem.taus, problem.tau is their largest delay 0.2"),
        ([("problem", "aggregation", "max")], "'problem.aggregation': must be one of"),
        ([("problem", "temperature", 0.0)], "'problem.temperature': must be > 0"),
    ],
)  # fmt: skip
def test_config_errors_name_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        resolve(None, overrides)


def test_commands_of_one_delay_refuse_a_range():
    from jaxdelay.app.commands.common import Problem, check_memory, one_delay_only

    c = resolve(None, [("problem", "tau", [0.05, 0.3]), ("problem", "n_delays", 4)])
    with pytest.raises(ConfigError, match="'problem.tau': `jaxdelay sweep` analyses one delay"):
        check_memory(Problem.of(c), "sweep")
    with pytest.raises(ConfigError, match="`jaxdelay stability` analyses one delay"):
        one_delay_only(c, "stability")
    one_delay_only(c, "optimize")
    design = Problem.of(c).design("step")
    assert design.robust and design.delays.n == 4 and design.max_delay == 0.3
    assert not Problem.of(c).design("step", robust=False).robust
