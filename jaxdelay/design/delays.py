r"""Sets of delays for a robust design, how a loss is combined over them, and the exact certificate
that the loop is stable at every delay of ``[0, hi]``.

A robust :class:`~jaxdelay.design.DesignProblem` (``tau=`` one of the sets below instead of a
number) evaluates its loss at every delay ``tau_i`` of the set (``jax.vmap`` over
:meth:`~jaxdelay.design.DesignProblem.with_delay`) and combines the values ``L_i`` with an
aggregation:

* :class:`WeightedMean`: ``sum_i w_i L_i`` (the weights sum to 1): for a :class:`DelayRange`
  the quadrature of the mean ``(1 / (hi - lo)) int_lo^hi L(tau) dtau``;
* :class:`SmoothWorstCase` (temperature ``T``): ``T ln sum_i e^{L_i / T}``, a smooth maximum with
  ``max_i L_i <= value <= max_i L_i + T ln n`` (``n`` delays; the weights are not used).

The sets:

* :class:`DelayRange` ``(lo, hi, n)``: ``n >= 2`` nodes on ``[lo, hi]``, by default
  **Gauss-Lobatto-Legendre** (``rule="lobatto"``): it includes both ends (the worst case of a loop
  that degrades with the delay is usually at ``hi``, so the worst-case aggregation must see it),
  and its weights integrate polynomials of degree ``2n - 3`` exactly (the mean of a smooth
  ``L(tau)`` to spectral accuracy; plain Gauss-Legendre is two degrees better but never samples
  the ends). ``rule="uniform"``: equispaced nodes with trapezoid weights (second order).
* :class:`DelaySet` ``(taus, weights)``: explicit delays with positive weights (default equal),
  normalised to sum 1.

The certificate (:func:`robust_certificate`, a :class:`RobustCertificate`): the linear delay
system (21) ``x' = A0 x + A1 x(t - tau)`` is exponentially stable for **every**
``tau in [0, hi]`` iff it is stable at ``tau = 0`` (``A0 + A1`` Hurwitz) and no root reaches the
imaginary axis for ``tau < hi``, i.e. iff its critical delay ``tau_c`` (the smallest delay at
which a root crosses, found exactly from the crossing frequencies by the eigenvalue method of
:func:`jaxdelay.stability.delay_margin.critical_delay_info`) is ``>= hi``: the roots move
continuously with the delay (for retarded systems), so stability can only be lost through a
crossing. This is exact, not sampled: no delay between the set's nodes is skipped.
"""

from __future__ import annotations

import abc
import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability.delay_margin import critical_delay_info

__all__ = [
    "DELAY_RULES",
    "AbstractAggregation",
    "AbstractDelays",
    "DelayRange",
    "DelaySet",
    "RobustCertificate",
    "SmoothWorstCase",
    "WeightedMean",
    "robust_certificate",
]

#: the node rules of :class:`DelayRange`
DELAY_RULES = ("lobatto", "uniform")

#: largest number of delays of a set (each one is a vmapped simulation of the loss)
MAX_DELAYS = 4096


def _finite_number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number | np.ndarray):
        raise ValueError(f"{name} must be a finite number; got {value!r}")
    if np.ndim(value) != 0 or not np.isfinite(float(value)):
        raise ValueError(f"{name} must be a finite number; got {value!r}")
    return float(value)


def lobatto_nodes(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Lobatto-Legendre nodes and weights on ``[-1, 1]`` (``n >= 2``): the ends and the
    roots of ``P'_{n-1}``, weights ``2 / (n (n - 1) P_{n-1}(x)^2)`` (sum 2; exact for degree
    ``2n - 3``)."""
    P = np.polynomial.legendre.Legendre.basis(n - 1)
    inner = np.sort(P.deriv().roots().real) if n > 2 else np.zeros(0)
    x = np.concatenate([[-1.0], inner, [1.0]])
    w = 2.0 / (n * (n - 1) * P(x) ** 2)
    return x, w


class AbstractDelays(eqx.Module):
    """A finite set of delays ``taus`` [s] (``(n,)``, >= 0) with weights ``weights`` (``(n,)``,
    > 0, sum 1); both pytree leaves, so that a new set of the same size reuses the compiled loss."""

    taus: eqx.AbstractVar[Array]
    weights: eqx.AbstractVar[Array]

    @property
    def n(self) -> int:
        return int(self.taus.shape[0])

    @property
    def hi(self) -> float:
        """The largest delay [s] (the certificate's bound and the history buffer's)."""
        return float(np.max(np.asarray(self.taus)))

    @property
    def lo(self) -> float:
        """The smallest delay [s]."""
        return float(np.min(np.asarray(self.taus)))

    @abc.abstractmethod
    def describe(self) -> str:
        """The set in words, for reports."""


class DelayRange(AbstractDelays):
    """``n`` delays on ``[lo, hi]`` [s] with quadrature weights for the mean over the range.

    Args:
        lo, hi: the range [s], ``0 <= lo < hi``.
        n: number of nodes, ``2 <= n <= 4096`` (both ends are nodes; one delay: give ``tau`` as a
            number).
        rule: ``"lobatto"`` (default; Gauss-Lobatto-Legendre, see the module) or ``"uniform"``
            (equispaced, trapezoid weights).
    """

    taus: Array
    weights: Array
    range_lo: float = eqx.field(static=True)
    range_hi: float = eqx.field(static=True)
    rule: str = eqx.field(static=True)

    def __init__(self, lo, hi, n: int = 16, rule: str = "lobatto"):
        lo = _finite_number("DelayRange.lo", lo)
        hi = _finite_number("DelayRange.hi", hi)
        if not 0.0 <= lo < hi:
            raise ValueError(
                f"DelayRange needs 0 <= lo < hi (delays in seconds); got lo = {lo!r}, hi = {hi!r}"
            )
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 2 <= n <= MAX_DELAYS:
            raise ValueError(
                f"DelayRange.n must be an integer in [2, {MAX_DELAYS}] (both ends are nodes; one "
                f"delay: give tau as a number); got {n!r}"
            )
        if rule not in DELAY_RULES:
            raise ValueError(f"DelayRange.rule must be one of {list(DELAY_RULES)}; got {rule!r}")
        n = int(n)
        if rule == "lobatto":
            x, w = lobatto_nodes(n)
            taus = lo + (hi - lo) * (x + 1.0) / 2.0
            weights = w / 2.0
        else:
            taus = np.linspace(lo, hi, n)
            weights = np.full(n, 1.0 / (n - 1))
            weights[[0, -1]] /= 2.0
        taus[[0, -1]] = lo, hi  # the ends exactly, not lo + (hi - lo) * 1 in rounding
        self.taus = jnp.asarray(taus)
        self.weights = jnp.asarray(weights / weights.sum())
        self.range_lo, self.range_hi, self.rule = lo, hi, rule

    @property
    def hi(self) -> float:
        return self.range_hi

    @property
    def lo(self) -> float:
        return self.range_lo

    def describe(self) -> str:
        rule = "Gauss-Lobatto-Legendre" if self.rule == "lobatto" else "uniform (trapezoid)"
        return f"{self.n} delays on [{self.lo:g}, {self.hi:g}] s ({rule} nodes)"


class DelaySet(AbstractDelays):
    """Explicit delays with weights.

    Args:
        taus: ``(n,)`` delays [s], each finite and >= 0, ``1 <= n <= 4096``, no two equal.
        weights: ``(n,)``, each finite and > 0 (default: equal); normalised to sum 1.
    """

    taus: Array
    weights: Array

    def __init__(self, taus, weights=None):
        t = np.asarray(taus, dtype=float) if not isinstance(taus, str) else None
        if t is None or t.ndim != 1 or not 1 <= t.size <= MAX_DELAYS:
            raise ValueError(
                f"DelaySet.taus must be a list of 1 to {MAX_DELAYS} delays [s]; got {taus!r}"
            )
        if not np.all(np.isfinite(t) & (t >= 0)):
            raise ValueError(f"DelaySet.taus must be finite delays >= 0 [s]; got {t.tolist()}")
        if np.unique(t).size != t.size:
            raise ValueError(f"DelaySet.taus must be distinct; got {t.tolist()}")
        if weights is None:
            w = np.ones_like(t)
        else:
            w = np.asarray(weights, dtype=float) if not isinstance(weights, str) else None
            if w is None or w.shape != t.shape:
                raise ValueError(
                    f"DelaySet.weights must be one weight per delay ({t.size}); got {weights!r}"
                )
            if not np.all(np.isfinite(w) & (w > 0)):
                raise ValueError(f"DelaySet.weights must be finite and > 0; got {w.tolist()}")
        self.taus = jnp.asarray(t)
        self.weights = jnp.asarray(w / w.sum())

    def describe(self) -> str:
        return f"{self.n} delays in [{self.lo:g}, {self.hi:g}] s (explicit)"


class AbstractAggregation(eqx.Module):
    """How per-delay losses ``L`` (``(n,)``) with weights ``w`` (``(n,)``, sum 1) become one."""

    @abc.abstractmethod
    def __call__(self, losses: Array, weights: Array) -> Array:
        """The combined loss (a differentiable scalar)."""

    @abc.abstractmethod
    def describe(self) -> str:
        """The aggregation in words, for reports."""


class WeightedMean(AbstractAggregation):
    """``sum_i w_i L_i``: for a :class:`DelayRange` the quadrature of the mean of ``L`` over the
    range. A NaN (a failed simulation at any delay) stays NaN."""

    def __call__(self, losses, weights):
        return jnp.sum(weights * losses)

    def describe(self) -> str:
        return "weighted mean over the delays"


class SmoothWorstCase(AbstractAggregation):
    """``T ln sum_i exp(L_i / T)``: a smooth maximum of the per-delay losses (weights unused).

    Bound: ``max_i L_i <= value <= max_i L_i + T ln n`` for ``n`` delays (equality on the left
    as ``T -> 0``; the upper bound is reached when every ``L_i`` is equal). Its gradient is the
    softmax of ``L / T``: every delay contributes, the worst ones most, so the gradient does not
    jump when the worst delay changes. ``T`` is in the loss's own units: about 1 % of the loss
    makes it a close maximum that is still smooth.

    Args:
        temperature: ``T > 0`` (static).
    """

    temperature: float = eqx.field(static=True)

    def __init__(self, temperature: float):
        t = _finite_number("SmoothWorstCase.temperature", temperature)
        if not t > 0:
            raise ValueError(f"SmoothWorstCase.temperature must be finite and > 0; got {t!r}")
        self.temperature = t

    def bound(self, n: int) -> float:
        """``T ln n``: how far above the maximum of ``n`` losses the value can be."""
        return self.temperature * math.log(n)

    def __call__(self, losses, weights):
        del weights  # the worst case is over the delays, whatever their quadrature weight
        return self.temperature * jax.nn.logsumexp(losses / self.temperature)

    def describe(self) -> str:
        return f"smooth worst case over the delays (log-sum-exp, temperature {self.temperature:g})"


@dataclasses.dataclass(frozen=True)
class RobustCertificate:
    """Exact asymptotic stability of the linearised loop (system 21) for every ``tau in [0, hi]``.

    Attributes:
        stable_at_zero: ``A0 + A1`` is Hurwitz (no root with ``Re s >= 0`` at ``tau = 0``) and no
            root sits at ``s = 0`` for every delay (structural zeros: marginal at best).
        critical_delay: tau_c [s], the smallest delay at which a root reaches the imaginary axis
            (``inf``: never; ``0``: not stable at ``tau = 0``; ``nan``: the eigenvalue method
            failed, and then the certificate does not hold).
        crossing_frequency: omega_c [rad/s] of that crossing (``nan`` if none).
        hi: the bound [s] certified.
        holds: ``stable_at_zero and critical_delay >= hi``: stable at every delay of ``[0, hi]``.
        status: :class:`~jaxdelay.stability.delay_margin.CriticalDelayResult`'s status.
    """

    stable_at_zero: bool
    critical_delay: float
    crossing_frequency: float
    hi: float
    holds: bool
    status: str

    @property
    def margin(self) -> float:
        """``tau_c / hi - 1`` (>= 0 iff the certificate holds for a loop stable at 0)."""
        return self.critical_delay / self.hi - 1.0 if self.hi > 0 else math.inf

    def describe(self) -> str:
        """The certificate in a sentence."""
        if not self.stable_at_zero:
            return (
                f"not certified on [0, {self.hi:g}] s: the linearised loop is not asymptotically "
                f"stable without delay ({self.status})"
            )
        tc = "inf (stable at every delay)" if math.isinf(self.critical_delay) else (
            f"{self.critical_delay:.4g} s (crossing at omega = {self.crossing_frequency:.4g} "
            "rad/s)")  # fmt: skip
        if self.holds:
            return (
                f"certified: asymptotically stable for every tau in [0, {self.hi:g}] s "
                f"(critical delay {tc} >= {self.hi:g} s)"
            )
        return f"NOT certified on [0, {self.hi:g}] s: critical delay {tc} < {self.hi:g} s"


def robust_certificate(A0, A1, hi: float) -> RobustCertificate:
    """The :class:`RobustCertificate` of system (21) ``(A0, A1)`` on ``[0, hi]``: stable at
    ``tau = 0`` and critical delay ``>= hi``, from the exact crossing frequencies
    (:func:`~jaxdelay.stability.delay_margin.critical_delay_info`; NumPy, on the host).

    Args:
        A0, A1: ``(m, m)`` real matrices [1/s].  hi: the bound [s], finite and >= 0.
    """
    hi = _finite_number("hi", hi)
    if hi < 0:
        raise ValueError(f"hi must be a delay >= 0 [s]; got {hi!r}")
    r = critical_delay_info(np.asarray(A0, float), np.asarray(A1, float))
    stable0 = bool(r.stable_at_zero) and r.structural_zeros == 0
    tc = float(r.tau)
    holds = stable0 and not math.isnan(tc) and tc >= hi  # nan: unknown, so not certified
    return RobustCertificate(stable0, tc, float(r.omega), hi, bool(holds), r.status)
