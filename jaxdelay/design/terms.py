r"""Loss terms of a design problem: one equinox Module per term, each with its weight.

A :class:`~jaxdelay.design.DesignProblem` minimises

.. math:: L(\text{controller}) = \sum_k w_k\, \ell_k(\text{controller}),

one term :math:`\ell_k` per Module below. A term owns its weight ``w_k`` (a static number >= 0;
a term of weight 0 is reported by :meth:`DesignProblem.metrics` but never computed for the
loss) and its own parameters. Two kinds, by what they read:

* **simulation terms** (:class:`AbstractSimulationTerm`) read the delayed closed loop's
  :class:`jaxdelay.Simulation`; ``per_joint(sim)`` gives the ``(n,)`` values of
  :mod:`jaxdelay.design.objectives` and ``term(sim)`` their mean over the joints:

  ================================  =================================================  =====
  :class:`Tracking` (``scale``)       (1/T) int ((q_ref,i - q_i) / scale_i)^2 dt          1
  :class:`Effort` (``u_scale``)       (1/T) int (u_i / u_scale)^2 dt                      1
  :class:`VoltageExcess` (``u_max``)  (1/T) int max(|u_i| - u_max, 0)^2 dt / u_max^2      1
  ================================  =================================================  =====

* **linearisation terms** (:class:`AbstractLinearizationTerm`) read the loop linearised at its
  equilibrium (:class:`jaxdelay.Linearization`, eqs. 12-13) and the delay; ``term(lin, tau)``:

  ==================================================  ==========================================
  :class:`AbscissaHinge` (``target``, ``N``)          max(sigma + target, 0), sigma the spectral
                                                      abscissa of system (21) [1/s]
  :class:`Theorem1Margin` (``alpha, beta, t_final``)  max(-margin, 0), Theorem 1's margin of
                                                      condition (23) at ``t_final``
  :class:`FTSMargin` (``alpha, beta, horizon,``       max(ln max_{t <= horizon} G(t) -
  ``state_weight, norm, method, sharpness``)          ln(beta / alpha), 0), exact FTS (sup norm
                                                      by default), smoothed
  :class:`DelayMargin` (``margin, sharpness``)        max(1 - tau_c / ((1 + margin) tau), 0),
                                                      tau_c the critical delay, smoothed
  ==================================================  ==========================================

Every constructor checks its input and names the parameter and the allowed range. Array
parameters are pytree leaves (so a term can be vmapped over, e.g. ``scale``); the weight and the
discretisation sizes are static.
"""

from __future__ import annotations

import abc
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.design.objectives import control_effort, tracking_error, voltage_excess
from jaxdelay.loop.closed_loop import Simulation
from jaxdelay.loop.linearization import Linearization
from jaxdelay.stability import (
    M2,
    Chebyshev,
    MethodOfSteps,
    RadauSteps,
    SupNorm,
    fts,
    fts_hinge,
    growth_on_grid,
    spectral_abscissa,
    theorem1,
)
from jaxdelay.stability.delay_margin import critical_delay_info
from jaxdelay.validate import check_chebyshev_degree, check_delay, check_positive

__all__ = [
    "AbscissaHinge",
    "AbstractLinearizationTerm",
    "AbstractSimulationTerm",
    "AbstractTerm",
    "DelayMargin",
    "Effort",
    "FTSMargin",
    "Theorem1Margin",
    "Tracking",
    "VoltageExcess",
]


def check_weight(weight, name: str = "weight") -> float:
    """A term weight: a real number, finite and >= 0 (static: it decides what is computed)."""
    if isinstance(weight, bool) or not isinstance(weight, int | float | np.number | np.ndarray):
        raise ValueError(f"{name} must be a finite number >= 0; got {weight!r}")
    if np.ndim(weight) != 0 or not (np.isfinite(float(weight)) and float(weight) >= 0):
        raise ValueError(f"{name} must be a finite number >= 0; got {weight!r}")
    return float(weight)


def _positive_vector(name: str, value) -> Array:
    a = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if a is None or a.ndim > 1 or a.size == 0 or not np.all(np.isfinite(a) & (a > 0)):
        raise ValueError(
            f"{name} must be a number or one value per joint, each finite and > 0; got {value!r}"
        )
    return jnp.asarray(a)


class AbstractTerm(eqx.Module):
    """One weighted loss term; subclass :class:`AbstractSimulationTerm` or
    :class:`AbstractLinearizationTerm` to write your own."""

    weight: eqx.AbstractVar[float]

    def with_weight(self, weight) -> AbstractTerm:
        """The same term with another weight (the weight is static, so not ``eqx.tree_at``)."""
        return dataclasses.replace(self, weight=weight)


class AbstractSimulationTerm(AbstractTerm):
    """A term computed from the closed-loop simulation: ``term(sim)`` = mean of ``per_joint``."""

    @abc.abstractmethod
    def per_joint(self, sim: Simulation) -> Array:
        """``(n,)`` per-joint values (what :class:`~jaxdelay.design.DesignMetrics` reports)."""

    def __call__(self, sim: Simulation) -> Array:
        return jnp.mean(self.per_joint(sim))


class AbstractLinearizationTerm(AbstractTerm):
    """A term computed from the loop linearised at its equilibrium: ``term(lin, tau)``."""

    def at_delay(self, tau: float):
        """The term for a problem built at the (concrete) delay ``tau``: fixes whatever static
        size depends on the delay (the default: nothing)."""
        return self

    @abc.abstractmethod
    def __call__(self, lin: Linearization, tau: Array) -> Array:
        """The scalar term of the linear delay system (21) ``(lin.A0, lin.A1)`` at ``tau``."""


class Tracking(AbstractSimulationTerm):
    """Normalised tracking ISE ``(1/T) int ((q_ref - q) / scale)^2 dt`` (1 = an error as large as
    the amplitude all the time).

    Args:
        scale: joint amplitudes [m or rad], a number or ``(n,)``, > 0.  weight: >= 0.
    """

    scale: Array
    weight: float = eqx.field(static=True)

    def __init__(self, scale, weight=1.0):
        self.scale = _positive_vector("Tracking.scale", scale)
        self.weight = check_weight(weight, "Tracking.weight")

    def per_joint(self, sim):
        return tracking_error(sim, self.scale)


class Effort(AbstractSimulationTerm):
    """Mean squared voltage ``(1/T) int (u / u_scale)^2 dt``.

    Args:
        u_scale: voltage scale [V] > 0.  weight: >= 0.
    """

    u_scale: Array
    weight: float = eqx.field(static=True)

    def __init__(self, u_scale=1.0, weight=1.0):
        self.u_scale = check_positive("Effort.u_scale", u_scale, shape=())
        self.weight = check_weight(weight, "Effort.weight")

    def per_joint(self, sim):
        return control_effort(sim, self.u_scale)


class VoltageExcess(AbstractSimulationTerm):
    """Mean squared excess over the voltage limit, ``(1/T) int max(|u| - u_max, 0)^2 dt / u_max^2``.

    Joint i's excess is measured against its own limit ``u_max_i`` (and normalised by it) when
    ``u_max`` is one limit per joint; a number is every joint's limit.

    Args:
        u_max: voltage limit [V] > 0: a number, or ``(n,)`` one per joint (a
            :class:`~jaxdelay.design.DesignProblem` checks the length).  weight: >= 0.
    """

    u_max: Array
    weight: float = eqx.field(static=True)

    def __init__(self, u_max=24.0, weight=1.0):
        if np.ndim(u_max) == 0:  # a number: as before, a 0-d limit
            self.u_max = check_positive("VoltageExcess.u_max", u_max, shape=())
        else:
            self.u_max = _positive_vector("VoltageExcess.u_max", u_max)
        self.weight = check_weight(weight, "VoltageExcess.weight")

    def per_joint(self, sim):
        return voltage_excess(sim, self.u_max) / self.u_max**2


class AbscissaHinge(AbstractLinearizationTerm):
    """``max(sigma + target, 0)``: zero once the spectral abscissa sigma of system (21) is below
    ``-target`` (exact stability with a decay rate of at least ``target``).

    Args:
        target: decay rate [1/s] >= 0.  N: Chebyshev degree of the spectrum (>= 4).  weight: >= 0.
    """

    target: Array
    weight: float = eqx.field(static=True)
    N: int = eqx.field(static=True)

    def __init__(self, target=0.0, weight=1.0, N=24):
        self.target = check_delay("AbscissaHinge.target", target)
        self.weight = check_weight(weight, "AbscissaHinge.weight")
        self.N = check_chebyshev_degree("AbscissaHinge.N", N)

    def abscissa(self, lin: Linearization, tau) -> Array:
        """sigma [1/s], by :func:`jaxdelay.stability.spectral_abscissa` (implicit gradients)."""
        return spectral_abscissa(lin.A0, lin.A1, tau, N=self.N)

    def __call__(self, lin, tau):
        return jnp.maximum(self.abscissa(lin, tau) + self.target, 0.0)


class Theorem1Margin(AbstractLinearizationTerm):
    """``max(-margin, 0)`` with Theorem 1's margin of condition (23) at ``t_final``:
    ``ln(beta / (alpha (1 + tau))) - lambda_max(Pi) t_final``
    (see :func:`jaxdelay.stability.theorem1`).

    Args:
        alpha, beta: bounds on the squared norms of history and state, > 0.
        t_final: the time [s] >= 0 at which the margin is taken.  weight: >= 0.
    """

    alpha: Array
    beta: Array
    t_final: Array
    weight: float = eqx.field(static=True)

    def __init__(self, alpha=1.0, beta=2.0, t_final=0.0, weight=1.0):
        self.alpha = check_positive("Theorem1Margin.alpha", alpha, shape=())
        self.beta = check_positive("Theorem1Margin.beta", beta, shape=())
        self.t_final = check_delay("Theorem1Margin.t_final", t_final)
        self.weight = check_weight(weight, "Theorem1Margin.weight")

    def result(self, lin: Linearization, tau):
        """The full :class:`~jaxdelay.stability.Theorem1Result` of the linearised loop."""
        return theorem1(lin.A0, lin.A1, tau, self.alpha, self.beta, t_final=self.t_final)

    def __call__(self, lin, tau):
        return jnp.maximum(-self.result(lin, tau).margin, 0.0)


class FTSMargin(AbstractLinearizationTerm):
    """Exact finite-time stability on ``[0, horizon]`` as a loss: the negative part of the FTS
    margin, ``max(ln max_{t <= horizon} G(t) - ln(beta / alpha), 0)``, with ``G`` the
    worst-case growth of :func:`jaxdelay.stability.fts` in ``norm`` with state weight ``R``;
    zero iff the loop is finite-time stable on ``[0, horizon]``.

    With ``sharpness = p`` (default 20) the hinge is smooth (:func:`jaxdelay.stability.fts_hinge`):
    ``(1/p) ln(1 + sum_{t, i} exp(p (ln g_i(t) - ln(beta / alpha))))`` over the grid times and,
    for the sup norm, the states (``G = max_i g_i``), a soft maximum and the hinge in one, at
    most ``ln(1 + #terms) / p`` above the exact hinge: its gradient vanishes nowhere (also
    where the worst state changes), so a design inside the FTS set still feels the bound it
    approaches. ``sharpness=None`` is the exact hinge (flat inside, steep outside).

    Args:
        alpha, beta: > 0 (bounds on norms for the sup norm, on squared norms for M2).
        horizon: [s] > 0 (static).  state_weight: R of the state norm, a positive diagonal
            ``(m,)`` (e.g. :func:`jaxdelay.stability.state_weight`), a symmetric positive
            definite ``(m, m)``, or None for the identity.  weight: >= 0.
        norm: :class:`jaxdelay.stability.SupNorm` (default; the paper's Definition 3) or
            :class:`jaxdelay.stability.M2`.
        method: the norm's method (default :class:`jaxdelay.stability.RadauSteps`; for M2 also
            :class:`jaxdelay.stability.MethodOfSteps` or :class:`jaxdelay.stability.Chebyshev`);
            under ``vmap`` over the delay give it ``segments >= horizon / tau``.
        sharpness: ``p > 0`` of the smooth hinge, or None for the exact one (static).
    """

    alpha: Array
    beta: Array
    state_weight: Array | None
    horizon: float = eqx.field(static=True)
    weight: float = eqx.field(static=True)
    norm: SupNorm | M2 = eqx.field(static=True)
    method: RadauSteps | MethodOfSteps | Chebyshev = eqx.field(static=True)
    sharpness: float | None = eqx.field(static=True)

    def __init__(
        self,
        alpha=1.0,
        beta=2.0,
        horizon=1.0,
        state_weight=None,
        weight=1.0,
        method=None,
        norm=None,
        sharpness=20.0,
    ):
        self.alpha = check_positive("FTSMargin.alpha", alpha, shape=())
        self.beta = check_positive("FTSMargin.beta", beta, shape=())
        self.horizon = float(check_positive("FTSMargin.horizon", horizon, shape=()))
        if state_weight is not None:
            R = np.asarray(state_weight, dtype=float)
            square = R.ndim == 2 and R.shape[0] == R.shape[1]
            if not (R.ndim == 1 or square) or not np.all(np.isfinite(R)):
                raise ValueError(
                    "FTSMargin.state_weight must be None, a finite diagonal (m,) or an (m, m) "
                    f"matrix; got shape {R.shape}"
                )
            state_weight = jnp.asarray(R)
        self.state_weight = state_weight
        self.weight = check_weight(weight, "FTSMargin.weight")
        norm = SupNorm() if norm is None else norm
        if not isinstance(norm, SupNorm | M2):
            raise ValueError(
                f"FTSMargin.norm must be SupNorm() or M2(...); got {type(norm).__name__}"
            )
        sup = isinstance(norm, SupNorm)
        allowed = (RadauSteps,) if sup else (RadauSteps, MethodOfSteps, Chebyshev)
        method = allowed[0]() if method is None else method
        if not isinstance(method, allowed):
            names = " or ".join(f"{c.__name__}(...)" for c in allowed)
            raise ValueError(
                f"FTSMargin.method must be {names} for norm={type(norm).__name__}(); got "
                f"{type(method).__name__}"
            )
        self.norm, self.method = norm, method
        if sharpness is not None:
            sharpness = float(check_positive("FTSMargin.sharpness", sharpness, shape=()))
        self.sharpness = sharpness

    def at_delay(self, tau: float):
        """Fix the method's segment count, ``ceil(horizon / tau)``, so that the term can be
        evaluated under ``jit``/``vmap`` over the delay (delays below ``tau`` then cover less
        than ``horizon`` and give NaN: give ``method=...(segments=...)`` for those)."""
        steps = isinstance(self.method, MethodOfSteps | RadauSteps)
        if steps and self.method.segments is None and tau > 0:
            K = max(int(np.ceil(self.horizon / tau - 1e-9)), 1)
            return dataclasses.replace(self, method=dataclasses.replace(self.method, segments=K))
        return self

    def result(self, lin: Linearization, tau):
        """The full :class:`~jaxdelay.stability.FTSResult` on ``[0, horizon]``."""
        return fts(
            lin.A0,
            lin.A1,
            tau,
            self.alpha,
            self.beta,
            norm=self.norm,
            weight=self.state_weight,
            t_max=self.horizon,
            method=self.method,
        )

    def __call__(self, lin, tau):
        ts, growth = growth_on_grid(
            lin.A0,
            lin.A1,
            tau,
            norm=self.norm,
            weight=self.state_weight,
            t_max=self.horizon,
            method=self.method,
            rows=isinstance(self.norm, SupNorm) and self.sharpness is not None,
        )
        return fts_hinge(growth, ts, self.alpha, self.beta, self.horizon, self.sharpness)


def _crossing_np(A0, A1):
    r = critical_delay_info(A0, A1)
    return np.asarray(r.tau, np.float64), np.asarray(r.omega, np.float64)


def _crossing(A0, A1):
    """``(tau_c, omega_c)`` of :func:`jaxdelay.stability.critical_delay_info` on the host."""
    out = jax.ShapeDtypeStruct((), A0.dtype)
    return jax.pure_callback(_crossing_np, (out, out), A0, A1, vmap_method="sequential")


@jax.custom_jvp
def critical_delay_with_gradient(A0: Array, A1: Array) -> Array:
    """The critical delay tau_c [s] of system (21) (:func:`jaxdelay.stability.critical_delay`,
    the eigenvalue method on the host), differentiable in ``A0`` and ``A1``.

    At tau_c a root crosses the imaginary axis at ``s = i omega_c``. With ``v``, ``w`` its right
    and left null vectors of ``M(s) = s I - A0 - A1 e^{-s tau}`` and ``den = w^H M'(s) v``, the
    root moves by ``ds = w^H (dA0 + dA1 e^{-s tau}) v / den`` under a change of the matrices and
    by ``ds/dtau = -s e^{-s tau} w^H A1 v / den`` with the delay, so keeping ``Re s = 0`` gives
    (implicit-function theorem) ``dtau_c = -Re ds / Re ds/dtau``. ``inf`` (stable at every
    delay), ``0`` (unstable without delay) and ``nan`` have a zero derivative: no crossing moves
    there. ``vmap`` runs the host computation once per item.
    """
    return _crossing(A0, A1)[0]


@critical_delay_with_gradient.defjvp
def _critical_delay_jvp(primals, tangents):
    A0, A1 = primals
    dA0, dA1 = tangents
    tau, omega = _crossing(A0, A1)
    ok = jnp.isfinite(tau) & jnp.isfinite(omega) & (tau > 0) & (omega > 0)
    t = jnp.where(ok, tau, 0.0)
    s = 1j * jnp.where(ok, omega, 1.0)
    E = jnp.exp(-s * t)
    eye = jnp.eye(A0.shape[0])
    U, _, Vh = jnp.linalg.svd(s * eye - A0 - A1 * E)
    v, w = Vh[-1].conj(), U[:, -1]  # the smallest singular value's right and left vectors
    den = jnp.vdot(w, (eye + t * A1 * E) @ v)
    ds_dtau = -s * E * jnp.vdot(w, A1 @ v) / den
    ds = jnp.vdot(w, (dA0 + dA1 * E) @ v) / den
    dtau = jnp.where(ok, -jnp.real(ds) / jnp.where(ok, jnp.real(ds_dtau), 1.0), 0.0)
    return tau, dtau


class DelayMargin(AbstractLinearizationTerm):
    """A delay margin as a loss: zero once the loop stays stable up to ``(1 + margin) tau``.

    With tau_c the critical delay of system (21) (the smallest delay at which the linearised
    loop loses stability; :func:`critical_delay_with_gradient`) and the shortfall
    ``x = 1 - tau_c / ((1 + margin) tau)`` (<= 0 iff ``tau_c >= (1 + margin) tau``; 1 for a loop
    unstable without delay, ``-inf`` for one stable at every delay), the term is the smooth
    hinge ``ln(1 + e^{p x}) / p`` with ``p = sharpness`` (default 20: at most ``ln 2 / p = 0.035``
    at the boundary, below 1e-3 once tau_c exceeds the target by 25 %), or ``max(x, 0)`` with
    ``sharpness=None``. At ``tau = 0`` the target is 0 and only a loop unstable without delay
    is penalised. The critical delay is computed on the host (not under ``jit``'s control flow:
    one eigenvalue problem of size ``2 (2n)^2`` per evaluation) and differentiated by the
    implicit-function theorem at the crossing root.

    Args:
        margin: m >= 0, the relative margin asked for.  weight: >= 0.
        sharpness: ``p > 0`` of the smooth hinge, or None for the exact one (static).
    """

    margin: Array
    weight: float = eqx.field(static=True)
    sharpness: float | None = eqx.field(static=True)

    def __init__(self, margin=0.25, weight=1.0, sharpness=20.0):
        self.margin = check_positive("DelayMargin.margin", margin, strict=False, shape=())
        self.weight = check_weight(weight, "DelayMargin.weight")
        if sharpness is not None:
            sharpness = float(check_positive("DelayMargin.sharpness", sharpness, shape=()))
        self.sharpness = sharpness

    def critical_delay(self, lin: Linearization) -> Array:
        """tau_c [s] of the linearised loop (differentiable; see the class)."""
        return critical_delay_with_gradient(lin.A0, lin.A1)

    def shortfall(self, lin: Linearization, tau) -> Array:
        """``x = 1 - tau_c / ((1 + margin) tau)``: > 0 where the margin is not met."""
        tc = self.critical_delay(lin)
        target = (1.0 + self.margin) * jnp.asarray(tau, float)
        positive = target > 0
        finite = jnp.isfinite(tc)
        x = 1.0 - jnp.where(finite, tc, 0.0) / jnp.where(positive, target, 1.0)
        x = jnp.where(finite, x, -jnp.inf)  # stable at every delay: no shortfall at all
        # tau = 0: only a loop unstable without delay (tau_c = 0) falls short
        return jnp.where(positive, x, jnp.where(tc > 0, -jnp.inf, 1.0))

    def __call__(self, lin, tau):
        x = self.shortfall(lin, tau)
        if self.sharpness is None:
            return jnp.maximum(x, 0.0)
        return jnp.logaddexp(0.0, self.sharpness * x) / self.sharpness
