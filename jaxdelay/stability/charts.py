r"""Stability charts of system (21), ``x'(t) = A0 x(t) + A1 x(t - tau)``, each in one jitted call.

* :func:`tau_chart` -- spectral abscissa over a grid of delays (one ``jax.vmap`` of
  :func:`jaxdelay.stability.spectral_abscissa`, jitted once per grid shape and ``N``).
* :func:`gain_chart` -- spectral abscissa over a ``(Kp, Kv)`` grid for a user-supplied map
  ``(Kp, Kv) -> (A0, A1)`` (e.g. the loop linearised by :func:`jaxdelay.linearize`).
* :func:`theorem1_chart` -- Theorem 1's horizon (eq. 23) beside exact asymptotic stability
  over the same delay grid: how conservative the theorem is.
* :func:`chart_critical_delay` -- the first sign change of a tau chart, refined by Brent's
  method on the spectral abscissa; an independent cross-check of
  :func:`jaxdelay.stability.critical_delay` that also works where its Kronecker pencil is
  singular.

The discretisation size ``N`` is static (it fixes the generator matrix's shape); every grid
point uses the same ``N``. Points where no polished root converged are NaN.

Theorem 1 against the exact answer (why the chart is instructive): ``Pi`` does not depend on
the delay, so the theorem's horizon ``ln(beta / (alpha (1 + tau))) / lambda_max`` depends on tau
only through ``1 + tau``; it is 0 for every system once ``tau >= beta / alpha - 1``, and it is
infinite (a bound for all time) only when ``lambda_max(Pi) <= 0``. For the scalar equation
``x' = a x + b x(t - tau)``, ``Pi = 2 a + b^2 + 1``, so the theorem guarantees all-time bounds
only for ``a <= -(1 + b^2) / 2``, strictly inside the exact delay-independent region ``a < -|b|``
(tangent at ``|b| = 1``), itself inside Hayes' delay-dependent region.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from scipy.optimize import brentq

from jaxdelay.stability.spectrum import DEFAULT_N, spectral_abscissa
from jaxdelay.stability.theorem1_condition import theorem1
from jaxdelay.validate import (
    check_chebyshev_degree,
    check_delay,
    check_delayed_system,
    check_grid,
    check_positive,
    check_system,
)

__all__ = [
    "DelayPlaneChart",
    "GainChart",
    "TauChart",
    "Theorem1Chart",
    "chart_critical_delay",
    "delay_plane_chart",
    "gain_chart",
    "tau_chart",
    "theorem1_chart",
]


class TauChart(eqx.Module):
    """Spectral abscissa over a delay grid.

    Attributes:
        taus: ``(T,)`` delays [s].  abscissa: ``(T,)`` max Re s [1/s] (NaN where unresolved).
        N: discretisation size used (static).
    """

    taus: Array
    abscissa: Array
    N: int = eqx.field(static=True)

    @property
    def stable(self) -> Array:
        """``(T,)`` bool, exponential stability (abscissa < 0)."""
        return self.abscissa < 0


@partial(jax.jit, static_argnums=(3,))
def _tau_chart(A0, A1, taus, N):
    return jax.vmap(lambda t: spectral_abscissa(A0, A1, t, N=N))(taus)


def tau_chart(A0: Array, A1: Array, taus, *, N: int = DEFAULT_N) -> TauChart:
    """Spectral abscissa of eq. (21) at every delay of ``taus``, in one vmapped, jitted call.

    Args:
        A0, A1: ``(n, n)`` matrices A_L0, A_L1 [1/s].
        taus: ``(T,)`` delays [s], >= 0.
        N: Chebyshev degree of the generator discretisation (static).

    Returns:
        :class:`TauChart`.
    """
    A0, A1 = check_system(A0, A1)
    taus = check_grid("taus", taus, nonnegative=True)
    N = check_chebyshev_degree("N", N)
    return TauChart(taus, _tau_chart(A0, A1, taus, N), N)


class DelayPlaneChart(eqx.Module):
    """Spectral abscissa of a system with several delays over a plane of two delay parameters.

    Attributes:
        x: ``(X,)``.  y: ``(Y,)`` [s].  abscissa: ``(Y, X)`` max Re s [1/s] (row ``j`` is
        ``y[j]``).  N: discretisation size (static).
    """

    x: Array
    y: Array
    abscissa: Array
    N: int = eqx.field(static=True)

    @property
    def stable(self) -> Array:
        """``(Y, X)`` bool, exponential stability (abscissa < 0)."""
        return self.abscissa < 0


@partial(jax.jit, static_argnums=(4, 5))
def _plane_chart(A0, A1, x, y, delays, N):
    def row(b):
        return jax.vmap(lambda a: spectral_abscissa(A0, A1, delays(a, b), N=N))(x)

    return jax.lax.map(row, y)


def delay_plane_chart(
    A0: Array, A1: Array, x, y, delays: Callable[[Array, Array], Array], *, N: int = DEFAULT_N
) -> DelayPlaneChart:
    """Spectral abscissa of ``x' = A0 x + sum_k A1[k] x(t - tau_k)`` over a plane: ``tau =
    delays(x_i, y_j)`` (``(m,)``, one delay per matrix of ``A1``) at every grid point, one
    jitted call (a ``vmap`` along ``x``, a loop along ``y``).

    Args:
        A0: ``(n, n)``.  A1: ``(m, n, n)`` [1/s].  x, y: grids [s] >= 0.
        delays: ``(a, b) -> (m,)`` delays [s] (e.g. sensing and actuation delays ``(tau_s,
            tau_a) -> (tau_a, tau_s, tau_s + tau_a)``,
            :meth:`jaxdelay.Linearization.sensing_and_actuation`); hashable (static).
        N: Chebyshev degree (static).
    """
    if np.ndim(A1) != 3:
        raise ValueError(f"A1 must be (m, n, n) stacked matrices; got shape {np.shape(A1)}")
    A0, A1, _ = check_delayed_system(A0, A1, np.zeros(np.shape(A1)[0]))
    x = check_grid("x", x, nonnegative=True)
    y = check_grid("y", y, nonnegative=True)
    N = check_chebyshev_degree("N", N)
    return DelayPlaneChart(x, y, _plane_chart(A0, A1, x, y, delays, N), N)


class GainChart(eqx.Module):
    """Spectral abscissa over a ``(Kp, Kv)`` grid at one delay.

    Attributes:
        Kp: ``(P,)``.  Kv: ``(V,)`` (units of the map that built the system).
        abscissa: ``(V, P)`` max Re s [1/s]; row j is ``Kv[j]``, column i is ``Kp[i]``.
        tau: delay [s].  N: discretisation size (static).
    """

    Kp: Array
    Kv: Array
    abscissa: Array
    tau: Array
    N: int = eqx.field(static=True)

    @property
    def stable(self) -> Array:
        """``(V, P)`` bool, exponential stability (abscissa < 0)."""
        return self.abscissa < 0


def gain_chart(
    system: Callable[[Array, Array], tuple[Array, Array]],
    Kp,
    Kv,
    tau,
    *,
    N: int = DEFAULT_N,
) -> GainChart:
    """Spectral abscissa of eq. (21) over the grid ``Kp x Kv``, in one vmapped, jitted call.

    Args:
        system: ``(Kp, Kv) -> (A0, A1)``, traceable (scalars in, ``(n, n)`` matrices out), e.g.
            ``lambda kp, kv: (lambda l: (l.A0, l.A1))(linearize(ClosedLoop(plant,
            DelayedPD(kp * Kp0, kv), ref)))``.
        Kp: ``(P,)`` grid of the first argument.  Kv: ``(V,)`` grid of the second.
        tau: delay [s], >= 0.
        N: Chebyshev degree (static).

    Returns:
        :class:`GainChart` with ``abscissa`` of shape ``(V, P)``.
    """
    if not callable(system):
        raise ValueError(f"system must be a callable (Kp, Kv) -> (A0, A1); got {system!r}")
    Kp = check_grid("Kp", Kp)
    Kv = check_grid("Kv", Kv)
    tau = check_delay("tau", tau)
    N = check_chebyshev_degree("N", N)
    shapes = jax.eval_shape(system, Kp[0], Kv[0])
    if not (isinstance(shapes, tuple | list) and len(shapes) == 2):
        raise ValueError("system must return a pair (A0, A1)")
    check_system(np.zeros(shapes[0].shape), np.zeros(shapes[1].shape))
    return GainChart(Kp, Kv, _gain_chart(system, Kp, Kv, tau, N), tau, N)


# Module level, so that the compiled function is cached across calls: a second call with the
# same ``system`` (the same callable object, or an equal equinox Module) and grid shapes does
# not retrace. filter_jit treats ``system``'s arrays as traced and the rest (a function, ``N``)
# as static.
@eqx.filter_jit
def _gain_chart(system, Kp, Kv, tau, N):
    def one(p, v):
        A0, A1 = system(p, v)
        return spectral_abscissa(A0, A1, tau, N=N)

    return jax.vmap(lambda v: jax.vmap(lambda p: one(p, v))(Kp))(Kv)


#: one compiled abscissa per (N, shapes), shared by every refinement step of every call
_abscissa = jax.jit(spectral_abscissa, static_argnames=("N",))


class Theorem1Chart(eqx.Module):
    """Theorem 1 (eq. 23) beside exact asymptotic stability over a delay grid.

    Attributes:
        taus: ``(T,)`` [s].  abscissa: ``(T,)`` exact spectral abscissa [1/s].
        horizon: ``(T,)`` Theorem 1's horizon [s] (``inf``: bound for all time; 0: no bound).
        lambda_max: max eig(Pi) [1/s] (independent of tau).  positive_definite: Pi > 0.
        tau_theorem_limit: ``beta / alpha - 1`` [s]: beyond it the horizon is 0 for any system.
        alpha, beta: the bounds used.  variant: ``"theorem"`` or ``"proof"`` (static).
    """

    taus: Array
    abscissa: Array
    horizon: Array
    lambda_max: Array
    positive_definite: Array
    tau_theorem_limit: Array
    alpha: Array
    beta: Array
    variant: str = eqx.field(static=True)

    @property
    def exact_stable(self) -> Array:
        """``(T,)`` bool: asymptotically stable (abscissa < 0)."""
        return self.abscissa < 0

    @property
    def theorem_all_time(self) -> Array:
        """``(T,)`` bool: the theorem bounds ``||x||^2 < beta`` for all time (horizon = inf)."""
        return jnp.isinf(self.horizon)


def theorem1_chart(
    A0: Array,
    A1: Array,
    taus,
    alpha,
    beta,
    *,
    variant: str = "theorem",
    N: int = DEFAULT_N,
    chart: TauChart | None = None,
) -> Theorem1Chart:
    """Theorem 1's horizon (eq. 23) and the exact spectral abscissa over ``taus``.

    Args:
        A0, A1: ``(n, n)`` [1/s].  taus: ``(T,)`` delays [s], >= 0.
        alpha, beta: squared-norm bounds of Theorem 1 (> 0).
        variant: Pi with ``A1^T A1`` (``"theorem"``) or ``A1 A1^T`` (``"proof"``, eq. 27).
        N: Chebyshev degree (static).  chart: a precomputed :func:`tau_chart` on ``taus``.
    """
    A0, A1 = check_system(A0, A1)
    taus = check_grid("taus", taus, nonnegative=True)
    alpha = check_positive("alpha", alpha, shape=())
    beta = check_positive("beta", beta, shape=())
    if variant not in ("theorem", "proof"):
        raise ValueError(f"variant must be 'theorem' or 'proof'; got {variant!r}")
    if chart is None:
        chart = tau_chart(A0, A1, taus, N=N)
    elif chart.taus.shape != taus.shape:
        raise ValueError(f"chart has {chart.taus.shape[0]} delays but taus has {taus.shape[0]}")
    res = jax.vmap(lambda t: theorem1(A0, A1, t, alpha, beta, variant=variant))(taus)
    return Theorem1Chart(
        taus=taus,
        abscissa=chart.abscissa,
        horizon=res.horizon,
        lambda_max=res.lambda_max[0],
        positive_definite=res.positive_definite[0],
        tau_theorem_limit=beta / alpha - 1.0,
        alpha=alpha,
        beta=beta,
        variant=variant,
    )


def chart_critical_delay(
    A0: Array,
    A1: Array,
    taus,
    *,
    N: int = DEFAULT_N,
    chart: TauChart | None = None,
    bisections: int = 60,
    rtol: float = 1e-12,
) -> tuple[float, TauChart]:
    """Smallest delay on or refined from a grid at which the abscissa becomes >= 0.

    Finds the first grid interval ``[tau_i, tau_{i+1}]`` with abscissa < 0 at ``tau_i`` and >= 0
    at ``tau_{i+1}`` and refines it on :func:`spectral_abscissa` by Brent's method
    (``scipy.optimize.brentq``; host loop, each step one jitted call). The abscissa is a
    continuous function of the delay (the real part of the rightmost root), smooth near a
    crossing, so Brent's interpolation needs 6 to 9 calls where plain bisection needed 40 to
    reach ``rtol`` (a second per call on a 6-DOF PID loop under load, half the run time of
    ``jaxdelay stability`` before); it keeps the bracket, so the answer is the bisection's to
    ``rtol``. A crossing between two grid points whose abscissa are both negative is
    missed, so the grid must be fine enough (the result is an upper bound of the first
    crossing it sees).

    Args:
        A0, A1: ``(n, n)`` [1/s].  taus: ``(T,)`` increasing delays [s], >= 0.
        N: Chebyshev degree (static).  chart: a precomputed :func:`tau_chart` on ``taus``.
        bisections: maximum refinement steps (Brent's iterations).  rtol: relative accuracy
            of the refined delay.

    Returns:
        ``(tau_c, chart)``: ``tau_c`` [s] is ``0.0`` if unstable at ``taus[0]``, ``inf`` if stable
        on the whole grid, ``nan`` if the abscissa is NaN at the bracketing points.
    """
    A0, A1 = check_system(A0, A1)
    taus = check_grid("taus", taus, nonnegative=True)
    if taus.shape[0] > 1 and not bool(jnp.all(jnp.diff(taus) > 0)):
        raise ValueError("taus must be strictly increasing")
    if chart is None:
        chart = tau_chart(A0, A1, taus, N=N)
    sa = np.asarray(chart.abscissa)
    t = np.asarray(taus)
    if np.isnan(sa[0]):
        return float("nan"), chart
    if sa[0] >= 0:
        return 0.0, chart
    bad = np.nonzero(~(sa < 0))[0]
    if bad.size == 0:
        return float("inf"), chart
    i = int(bad[0])
    if np.isnan(sa[i]):
        return float("nan"), chart
    lo, hi = float(t[i - 1]), float(t[i])
    f = partial(_abscissa, N=chart.N)

    class _Unresolved(Exception):
        """The abscissa is NaN inside the bracket: no refined delay."""

    ends = {lo: float(sa[i - 1]), hi: float(sa[i])}

    def g(tau):
        # the bracket's ends are the chart's own values (as the bisection used them): no second
        # evaluation, and no sign that a recomputation at rounding level could flip
        v = ends[tau] if tau in ends else float(f(A0, A1, tau))
        if np.isnan(v):
            raise _Unresolved
        return v

    # the grid's values bracket the crossing (sa[i - 1] < 0 <= sa[i]); brentq's tolerance
    # |x - x*| <= xtol + rtol |x*| with these halves matches the bisection's midpoint of a
    # bracket of relative width rtol
    try:
        root = brentq(
            g, lo, hi, xtol=0.25 * rtol * lo, rtol=max(0.25 * rtol, 4 * np.finfo(float).eps),
            maxiter=max(int(bisections), 1), full_output=False, disp=False,
        )  # fmt: skip
    except _Unresolved:
        return float("nan"), chart
    return float(root), chart
