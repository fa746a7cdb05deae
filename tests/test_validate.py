"""The one validator module: one rule per quantity, the same rule at every entry point."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay.stability as st
from jaxdelay.solver import ROS2, solve_dde
from jaxdelay.stability.charts import tau_chart
from jaxdelay.stability.exact_fts import clenshaw_curtis_weights
from jaxdelay.stability.spectrum import chebyshev_nodes
from jaxdelay.validate import (
    check_chebyshev_degree,
    check_delay,
    check_int,
    check_positive,
    is_concrete,
)

A0, A1 = jnp.array([[-1.0]]), jnp.array([[0.5]])


@pytest.mark.parametrize("bad", [3, 201, 4.0, True, "8"])
def test_chebyshev_degree_rule_names_the_range(bad):
    with pytest.raises(ValueError, match=r"N must be in \[4, 200\] \(an integer\)"):
        check_chebyshev_degree("N", bad)


@pytest.mark.parametrize(
    "entry",
    [
        lambda N: st.spectral_abscissa(A0, A1, 1.0, N=N),
        lambda N: st.rightmost_roots(A0, A1, 1.0, k=1, N=N),
        lambda N: tau_chart(A0, A1, [0.5, 1.0], N=N),
        lambda N: st.worst_case_growth(A0, A1, 1.0, [0.3], norm=st.M2(), method=st.Chebyshev(N)),
        lambda N: chebyshev_nodes(N),
        lambda N: clenshaw_curtis_weights(N),
    ],
    ids=["spectral_abscissa", "rightmost_roots", "tau_chart", "worst_case_growth", "nodes",
         "weights"],
)  # fmt: skip
def test_every_entry_point_uses_the_one_degree_rule(entry):
    with pytest.raises(ValueError, match=r"N must be in \[4, 200\] \(an integer\)"):
        entry(3)
    entry(4)  # the smallest degree allowed runs


def test_chebyshev_weights_at_the_smallest_degree_integrate_exactly():
    # Clenshaw-Curtis at N = 4 integrates polynomials of degree <= 4 exactly on [-1, 1]
    x, _ = chebyshev_nodes(4)
    w = clenshaw_curtis_weights(4)
    for k in range(5):
        assert float(w @ x**k) == pytest.approx((1 - (-1) ** (k + 1)) / (k + 1), abs=1e-14)


def test_positive_and_delay_messages_name_parameter_and_range():
    with pytest.raises(ValueError, match=r"alpha must be > 0 everywhere; got \[0.0\]"):
        check_positive("alpha", [0.0])
    with pytest.raises(ValueError, match=r"F must be >= 0 everywhere"):
        check_positive("F", [-1.0, 0.0], strict=False)
    with pytest.raises(ValueError, match=r"beta must be finite"):
        check_positive("beta", np.nan, shape=())
    with pytest.raises(ValueError, match=r"beta must have shape \(\)"):
        check_positive("beta", [1.0, 2.0], shape=())
    with pytest.raises(ValueError, match=r"tau must be >= 0 \(a delay in seconds\)"):
        check_delay("tau", -0.1)
    with pytest.raises(ValueError, match=r"k must be in \[1, 3\] \(an integer\); got 4"):
        check_int("k", 4, 1, 3)
    np.testing.assert_array_equal(check_positive("x", [1.0, 2.0]), [1.0, 2.0])


def test_traced_values_are_checked_for_shape_only():
    @jax.jit
    def f(tau, alpha):
        assert not is_concrete((tau, alpha))
        return check_delay("tau", tau) + check_positive("alpha", alpha, shape=())

    assert float(f(-1.0, -1.0)) == -2.0  # values unknown at trace time: no error, no NaN
    assert is_concrete((1.0, jnp.ones(2)))


def test_frozen_ros2_is_ros2_with_the_jacobian_at_the_start():
    """ROS2(frozen=True) (and its name "ros2-frozen") equals ROS2 given by hand the Jacobian of
    f(t0, x, x(t0 - tau)) at x(t0): the same run, step for step."""

    def vf(t, x, xd, a):
        return jnp.array([-50.0 * x[0] ** 3 + xd[1], -x[1] + 0.5 * jnp.sin(x[0]) * xd[0]])

    x0 = jnp.array([0.7, -0.2])
    jac = jax.jacfwd(lambda z: vf(0.0, z, x0, None))(x0)
    by_hand = solve_dde(vf, x0, 0.3, 1.0, 0.01, method=ROS2(jacobian=jac))
    typed = solve_dde(vf, x0, 0.3, 1.0, 0.01, method=ROS2(frozen=True))
    named = solve_dde(vf, x0, 0.3, 1.0, 0.01, method="ros2-frozen")
    np.testing.assert_allclose(typed.xs, by_hand.xs, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(named.xs, typed.xs)
    exact = solve_dde(vf, x0, 0.3, 1.0, 0.01, method="ros2")
    assert float(jnp.max(jnp.abs(exact.xs - typed.xs))) > 1e-8  # the Jacobian did change
    with pytest.raises(ValueError, match="either jacobian= or frozen=True"):
        ROS2(jacobian=jac, frozen=True)
