"""Stability charts against closed forms: Hayes' region and critical delay of
x' = a x + b x(t - tau), Lambert W roots, and Theorem 1's Pi = 2 a + b^2 + 1 for scalars."""

import json
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import lambertw

from jaxdelay.stability.charts import (
    chart_critical_delay,
    gain_chart,
    tau_chart,
    theorem1_chart,
)

TAUS = np.linspace(0.0, 3.0, 61)  # one grid shape for the module: one compile


def scalar(a, b):
    return jnp.array([[a]]), jnp.array([[b]])


def critical_delay_closed_form(a, b):
    """b < -|a|: the root i omega with omega = sqrt(b^2 - a^2), cos(omega tau) = -a / b."""
    om = np.sqrt(b * b - a * a)
    return np.arccos(-a / b) / om


def hayes_boundary(a, tau):
    """Hayes (1950): for a tau < 1 the region is a + b < 0 and b > -xi / (tau sin xi), with xi
    in (0, pi) solving xi = a tau tan(xi) (xi = pi/2 at a = 0)."""
    if abs(a) < 1e-12:
        xi = np.pi / 2
    elif a < 0:
        xi = brentq(lambda x: np.tan(x) - x / (a * tau), np.pi / 2 + 1e-12, np.pi - 1e-12)
    else:
        xi = brentq(lambda x: np.tan(x) - x / (a * tau), 1e-9, np.pi / 2 - 1e-12)
    return -xi / (tau * np.sin(xi))


@pytest.mark.parametrize("a, b", [(-0.5, -2.0), (0.3, -1.5)])
def test_tau_chart_and_critical_delay_closed_form(a, b):
    tc = critical_delay_closed_form(a, b)
    chart = tau_chart(*scalar(a, b), TAUS)
    sa = np.asarray(chart.abscissa)
    assert not np.any(np.isnan(sa))
    far = np.abs(TAUS - tc) > 1e-3
    np.testing.assert_array_equal((sa < 0)[far], (TAUS < tc)[far])
    # principal Lambert W branch is the rightmost root (real b)
    for i in (5, 20, 40):
        t = TAUS[i]
        truth = (a + lambertw(b * t * np.exp(-a * t), 0) / t).real
        assert sa[i] == pytest.approx(truth, rel=1e-10, abs=1e-13)
    assert sa[0] == pytest.approx(a + b, rel=1e-12)
    found, _ = chart_critical_delay(*scalar(a, b), TAUS, chart=chart)
    assert found == pytest.approx(tc, rel=1e-9)


def test_chart_critical_delay_edge_cases():
    # stable for every delay (|b| < -a), unstable at zero (a + b > 0)
    assert chart_critical_delay(*scalar(-2.0, 1.0), TAUS)[0] == float("inf")
    assert chart_critical_delay(*scalar(1.0, -0.5), TAUS)[0] == 0.0


def test_gain_chart_matches_hayes_region():
    tau = 1.0
    a_grid = np.linspace(-2.0, 0.8, 15)
    b_grid = np.linspace(-3.0, 1.0, 21)
    chart = gain_chart(lambda p, v: scalar(p, v), a_grid, b_grid, tau)
    assert chart.abscissa.shape == (b_grid.size, a_grid.size)
    stable = np.asarray(chart.stable)
    checked = 0
    for i, a in enumerate(a_grid):
        b_c = hayes_boundary(a, tau)
        for j, b in enumerate(b_grid):
            if min(abs(b - b_c), abs(a + b)) < 0.02:
                continue  # too close to the boundary to call
            assert stable[j, i] == (b > b_c and a + b < 0), (a, b)
            checked += 1
    assert checked > 250


def test_repeated_gain_chart_does_not_retrace():
    """The compiled chart is cached at module level: a second call with the same map, grid
    shapes and N (another delay: tau is traced) neither traces nor compiles the vmapped
    abscissa again (JAX's own compile log, which names the function it traces)."""
    records = []
    handler = logging.Handler()
    handler.emit = lambda record: records.append(record.getMessage())
    logger = logging.getLogger("jax")
    logger.addHandler(handler)

    def system(p, v):
        return scalar(p, v)

    a_grid, b_grid = np.linspace(-2.0, -1.0, 3), np.linspace(-0.5, 0.5, 2)
    try:
        with jax.log_compiles():
            first = gain_chart(system, a_grid, b_grid, 1.0, N=8)
            n_first = sum("_gain_chart" in r for r in records)
            second = gain_chart(system, a_grid, b_grid, 0.5, N=8)
            n_second = sum("_gain_chart" in r for r in records) - n_first
    finally:
        logger.removeHandler(handler)
    assert n_first >= 2  # traced and compiled once: the log does see _gain_chart
    assert n_second == 0
    # both delays give the principal Lambert W branch (real b)
    for chart, tau in ((first, 1.0), (second, 0.5)):
        for i, a in enumerate(a_grid):
            for j, b in enumerate(b_grid):
                truth = (a + lambertw(b * tau * np.exp(-a * tau), 0) / tau).real
                assert float(chart.abscissa[j, i]) == pytest.approx(truth, rel=1e-9, abs=1e-12)


def test_theorem1_chart_scalar_closed_form():
    """Scalar: Pi = 2 a + b^2 + 1 (both variants); horizon = ln(beta/(alpha(1 + tau)))/Pi."""
    alpha, beta = 1.0, 3.0
    a, b = -1.0, -0.5  # exactly stable for every delay (|b| < -a)
    pi = 2 * a + b * b + 1
    ch = theorem1_chart(*scalar(a, b), TAUS, alpha, beta)
    assert float(ch.lambda_max) == pytest.approx(pi, rel=1e-14)
    assert float(ch.tau_theorem_limit) == pytest.approx(beta / alpha - 1.0)
    assert bool(jnp.all(ch.exact_stable))
    # Pi = 2a + b^2 + 1 = -0.75 < 0: all-time bound wherever beta / alpha > 1 + tau
    np.testing.assert_array_equal(ch.theorem_all_time, TAUS < beta / alpha - 1.0)
    np.testing.assert_array_equal(np.asarray(ch.horizon)[TAUS >= 2.0], 0.0)
    # a = -0.55, b = -0.5: delay-independent stable (|b| < -a) but Pi = 0.15 > 0: finite horizon
    a, b = -0.55, -0.5
    ch = theorem1_chart(*scalar(a, b), TAUS, alpha, beta, variant="proof")
    pi = 2 * a + b * b + 1
    keep = TAUS < 2.0
    expected = np.log(beta / (alpha * (1 + TAUS[keep]))) / pi
    np.testing.assert_allclose(np.asarray(ch.horizon)[keep], expected, rtol=1e-12)
    assert bool(jnp.all(ch.exact_stable)) and not bool(jnp.any(ch.theorem_all_time))


def test_theorem1_region_inside_delay_independent_region():
    """a <= -(1 + b^2)/2 (theorem, all time) implies a < -|b| (exact, every delay); equality
    only at |b| = 1. Checked on a grid with the charts' numbers, not the formula."""
    for b in (-2.0, -1.0, -0.3, 0.5, 1.5):
        a = -(1 + b * b) / 2 - 1e-3
        ch = theorem1_chart(*scalar(a, b), TAUS, 1.0, 10.0)
        assert bool(jnp.all(ch.theorem_all_time[TAUS < 9.0]))
        assert bool(jnp.all(ch.exact_stable))


def test_bad_input():
    A0, A1 = scalar(-1.0, -0.5)
    with pytest.raises(ValueError, match="taus"):
        tau_chart(A0, A1, [0.1, -0.2])
    with pytest.raises(ValueError, match="taus"):
        tau_chart(A0, A1, np.ones((2, 2)))
    with pytest.raises(ValueError, match="N must"):
        tau_chart(A0, A1, TAUS, N=1)
    with pytest.raises(ValueError, match="A0"):
        tau_chart(np.ones((2, 3)), A1, TAUS)
    with pytest.raises(ValueError, match="system"):
        gain_chart("not callable", [1.0], [1.0], 0.1)
    with pytest.raises(ValueError, match="tau"):
        gain_chart(lambda p, v: scalar(p, v), [1.0], [1.0], -0.1)
    with pytest.raises(ValueError, match="Kv"):
        gain_chart(lambda p, v: scalar(p, v), [1.0], [np.nan], 0.1)
    with pytest.raises(ValueError, match="alpha"):
        theorem1_chart(A0, A1, TAUS, -1.0, 3.0)
    with pytest.raises(ValueError, match="variant"):
        theorem1_chart(A0, A1, TAUS, 1.0, 3.0, variant="other")
    with pytest.raises(ValueError, match="increasing"):
        chart_critical_delay(A0, A1, TAUS[::-1])


@pytest.mark.parametrize(
    "argv, word",
    [
        (["--tau", "-0.1"], "--tau"),
        (["--controller", "lqr"], "--controller"),
        (["--tau", "nan"], "--tau"),
    ],
)
def test_cli_stability_bad_input(tmp_path, capsys, argv, word):
    from jaxdelay.app.cli import main

    assert main(["stability", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert "jaxdelay stability: error" in err and word in err


def test_cli_stability_help(capsys):
    from jaxdelay.app.cli import main

    with pytest.raises(SystemExit) as e:
        main(["stability", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--controller" in out and "computed-torque" in out and "--tau" in out


@pytest.mark.slow
def test_cli_stability_pid_writes_report(tmp_path):
    """The paper robot under PID: stable at 0.2 s, critical delay ~0.259 s (both methods)."""
    from jaxdelay.app.cli import main

    assert main(["stability", "--out", str(tmp_path), "--controller", "pid", "--n-taus", "12"]) == 0
    rep = json.loads((tmp_path / "report.json").read_text())
    (sec,) = rep["sections"]
    assert sec["key"] == "model_stability"
    rows = {r["quantity"]: r["computed"] for r in sec["rows"]}
    absc = [v for k, v in rows.items() if "spectral abscissa" in k]
    crit = [v for k, v in rows.items() if "critical delay" in k]
    assert all(-1.1 < v < -0.9 for v in absc)
    assert all(abs(v - 0.259) < 1e-3 for v in crit)
    for fig in sec["figures"]:
        assert (tmp_path / fig).is_file()
