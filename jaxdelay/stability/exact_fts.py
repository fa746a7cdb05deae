r"""Exact finite-time stability (FTS) of the linear delay system (21), x' = A0 x + A1 x(t - tau).

Definition 3 and eq. (22) of the paper: the loop is finite-time stable w.r.t. ``(alpha, beta,
T)`` if every initial function bounded by ``alpha`` keeps ``x(t)`` below ``beta`` on ``[0, T]``.
With the **worst-case growth** ``G(t) = sup_phi |x(t; phi)| / ||phi||`` of the linear map
``phi -> x(t)`` this holds iff ``G(t) < beta / alpha`` on ``[0, T]``. Hence

* **horizon** ``T*(alpha, beta)`` = the first ``t`` with ``G(t) >= beta / alpha``, polished by
  root finding on ``G`` (1e-10 relative), not read off a grid;
* **margin** over ``[0, T]`` = ``ln(beta / alpha) - ln max_{t <= T} G(t)`` (> 0 iff FTS on
  ``[0, T]``; the max on the method's grid).

Two norms of the initial function, chosen by a typed ``norm`` argument:

* :class:`SupNorm` (default; the paper's Definition 3): ``||phi|| = sup_s |phi(s)|_W``,
  ``|v|_W = max_i w_i |v_i|`` with ``w_i = sqrt(R_ii)`` from the diagonal ``weight`` (a tolerance
  box per state; a full ``weight`` uses ``W = L^T``, ``R = L L^T``). ``G`` is a ratio of norms::

      G(t) = max_i [ sum_j |(W X(t) W^-1)_ij|
                     + int_{max(0, t - tau)}^t sum_j |(W X(u) A1 W^-1)_ij| du ]

  with the fundamental matrix ``X``: exact, up to the computation of ``X`` (Radau IIA
  collocation on a graded mesh, segment by segment: :class:`RadauSteps`,
  :mod:`jaxdelay.stability.fundamental_collocation`) and of the integral of ``|.|`` (split at
  the entries' sign changes: :mod:`jaxdelay.stability.sup_growth`). Cost linear in
  ``t_max``. The maximiser is bang-bang: row ``i*``, ``phi(0) = W^-1 sign(W X(t) W^-1)_{i*,:}``,
  ``phi(s) = W^-1 sign(W X(t - s - tau) A1 W^-1)_{i*,:}``.
* :class:`M2` (``history_weight = kappa``): the Hilbert norm
  ``||phi||^2 = |phi(0)|_R^2 + (kappa / tau) int_{-tau}^0 |phi(s)|_R^2 ds``; ``G`` is the
  *squared* ratio (``G < beta / alpha`` with ``alpha``, ``beta`` bounds on squared norms). It
  admits history spikes of width ``1 / |a22|`` at little cost, which stiff loops amplify: the
  loops with delayed velocity feedback are M2-FTS for femtoseconds only. ``G`` is the top
  eigenvalue of the Gramian ``L^T [X R^-1 X^T + (tau/kappa) int X A1 R^-1 A1^T X^T du] L``.
  Methods: :class:`RadauSteps` (default; ``X`` collocated as for the sup norm, the window
  integral by the Radau quadrature on the stages, cost linear in ``t_max``, the horizon polished:
  :mod:`jaxdelay.stability.m2_collocation`), :class:`MethodOfSteps` (``X`` by stacked
  block-Toeplitz exponentials, :mod:`jaxdelay.stability.fundamental_gramian`; cost ``(t_max /
  tau)^2``, the horizon interpolated on its grid) or :class:`Chebyshev` (the pseudospectral
  generator; not converged on stiff loops). On the learned paper loop RadauSteps agrees with
  its refinement to 2e-11 where MethodOfSteps' default mesh is 8e-8 off, and [0, 10 s] costs
  a third.

M2 gives only a sufficient condition for Definition 3 (``||phi||_M2^2 <= (1 + kappa) sup_s
|phi(s)|_R^2``), and a loose one on stiff loops, through the spikes it admits:
:class:`SupNorm` is the measure of Definition 3.

``tau = 0``: ``phi -> e^{(A0 + A1) t} phi(0)``, ``G = ||W e^{(A0 + A1) t} W^-1||_inf`` (sup norm)
or ``||L^T e^{(A0 + A1) t} L^-T||_2^2`` (M2).

Everything is traceable: ``jit``/``vmap`` over ``tau`` and the matrices (hence gains), and
``grad`` of ``margin`` and ``horizon`` (the horizon by the implicit-function theorem at the
polished crossing, ``dT/dp = -dG/dp / dG/dt``). Under ``jit``/``vmap`` over ``tau`` the methods
need a static segment count (``RadauSteps(segments=K)`` covers ``[0, K tau]``,
``MethodOfSteps(segments=K)`` ``[0, (K + 1) tau)``) and ``tau > 0``; where that falls short of
``t_max`` the horizon and the margin are NaN rather than computed on a shorter grid.
"""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability import chebyshev_growth, fundamental_gramian, m2_collocation, sup_growth
from jaxdelay.stability.chebyshev_growth import clenshaw_curtis_weights
from jaxdelay.stability.fundamental_collocation import RadauSteps, check_resolution
from jaxdelay.stability.fundamental_gramian import MethodOfSteps
from jaxdelay.validate import (
    check_chebyshev_degree,
    check_delay,
    check_int,
    check_positive,
    check_static_float,
    check_system,
    concrete_value,
)

__all__ = [
    "M2",
    "Chebyshev",
    "FTSResult",
    "MethodOfSteps",
    "RadauSteps",
    "SupNorm",
    "clenshaw_curtis_weights",
    "fts",
    "fts_hinge",
    "growth_on_grid",
    "horizon_from_growth",
    "layer_lower_bound",
    "state_weight",
    "worst_case_growth",
]

#: root-finding steps of the horizon polish (Illinois with bisection; stops at 1e-10 relative)
POLISH_STEPS = 80
#: relative bracket width at which the horizon polish stops
POLISH_RTOL = 1e-10


class SupNorm(eqx.Module):
    """Initial functions bounded pointwise: ``||phi|| = sup_{-tau <= s <= 0} |phi(s)|_W`` with the
    weighted max norm ``|v|_W = max_i w_i |v_i|`` (Definition 3 of the paper). ``G`` is a ratio
    of norms. Method: :class:`RadauSteps`."""


class M2(eqx.Module):
    """The Hilbert norm ``||phi||^2 = |phi(0)|_R^2 + (kappa / tau) int |phi(s)|_R^2 ds`` of
    ``M2 = R^n x L2`` (``kappa = history_weight`` > 0). ``G`` is a squared ratio. Methods:
    :class:`MethodOfSteps`, :class:`Chebyshev`."""

    history_weight: float = eqx.field(static=True, default=1.0)

    def __check_init__(self):
        check_static_float("M2.history_weight", self.history_weight, positive=True)


class Chebyshev(eqx.Module):
    """The pseudospectral discretisation of the solution operator (see the module docstring).

    Attributes:
        N: Chebyshev degree (static, an integer in [4, 200]).
        n_times: uniform grid points on ``[0, t_max]`` of :func:`fts` (static, >= 2).
    """

    N: int = eqx.field(static=True, default=24)
    n_times: int = eqx.field(static=True, default=201)

    def __check_init__(self):
        check_chebyshev_degree("Chebyshev.N", self.N)
        check_int("Chebyshev.n_times", self.n_times, 2)


def state_weight(amplitude, bandwidth: float, controller_states: int = 0) -> Array:
    """Default norm weight ``R = diag(...)`` for the robot state ``(q_1, q_1', ..., q_n, q_n', z)``.

    Positions by the reference amplitudes ``a_i`` (``1 / a_i^2``), velocities by amplitude x
    bandwidth (``1 / (a_i omega)^2``), and ``controller_states`` extra states (integrals of the
    position error, one per joint, as in the PID) by amplitude / bandwidth
    (``omega^2 / a_i^2``). So ``|x|_R = 1`` is a deviation of one amplitude, or a velocity of one
    amplitude per ``1 / omega`` seconds. Returns ``(2n + controller_states,)``.
    """
    a = jnp.asarray(amplitude, dtype=jnp.result_type(float)).reshape(-1)
    check_positive("amplitude", a)
    w = check_static_float("bandwidth", bandwidth, positive=True)
    n = a.size
    if controller_states not in (0, n):
        raise ValueError(
            f"controller_states must be 0 or one per joint ({n}); got {controller_states}"
        )
    plant = jnp.stack([1.0 / a**2, 1.0 / (a * w) ** 2], axis=1).reshape(-1)
    extra = (w / a) ** 2 if controller_states else jnp.zeros(0)
    return jnp.concatenate([plant, extra])


def _weight_factor(weight, n: int) -> Array:
    """``L^T`` with ``R = L L^T`` (``(n, n)``); ``weight`` is ``None``, ``(n,)`` or ``(n, n)``.

    Values are checked when known (outside ``jit``); traced weights are checked for shape.
    """
    if weight is None:
        return jnp.eye(n)
    w = jnp.asarray(weight, dtype=jnp.result_type(float))
    if w.shape == (n,):
        check_positive("weight", w)  # a diagonal of R > 0
        return jnp.diag(jnp.sqrt(w))
    if w.shape == (n, n):
        L = jnp.linalg.cholesky(0.5 * (w + w.T))
        value = concrete_value(weight)
        if value is not None and not np.all(np.linalg.eigvalsh(0.5 * (value + value.T)) > 0):
            raise ValueError("weight must be symmetric positive definite")
        return L.T
    raise ValueError(f"weight must be None, ({n},) or ({n}, {n}); got shape {w.shape}")


def _norm_and_method(norm, method):
    """Check the pair and fill in the default method, ``RadauSteps``."""
    norm = SupNorm() if norm is None else norm
    if isinstance(norm, SupNorm):
        method = RadauSteps() if method is None else method
        if not isinstance(method, RadauSteps):
            raise ValueError(
                f"norm=SupNorm() takes method=RadauSteps(...); got {type(method).__name__}"
            )
    elif isinstance(norm, M2):
        method = RadauSteps() if method is None else method
        if not isinstance(method, MethodOfSteps | RadauSteps | Chebyshev):
            raise ValueError(
                "norm=M2(...) takes method=RadauSteps(...), MethodOfSteps(...) or "
                f"Chebyshev(...); got {type(method).__name__}"
            )
    else:
        raise ValueError(f"norm must be SupNorm() or M2(...); got {type(norm).__name__}")
    return norm, method


def _with_segments(method, tau_value, t_end):
    """``method`` with ``segments = ceil(t_end / tau)`` filled in (needs a concrete ``tau``)."""
    if method.segments is not None:
        return method
    if tau_value is None or t_end is None:
        raise ValueError(
            f"tau (or the times) are traced (jit/vmap): pass method={type(method).__name__}"
            "(segments=K) with a static K >= t_max / tau"
        )
    K = int(np.ceil(float(t_end) / float(tau_value) - 1e-9))
    limit = 400 if isinstance(method, MethodOfSteps) else 100_000
    if K > limit:
        raise ValueError(
            f"t_max / tau = {float(t_end) / float(tau_value):.1f} delays; "
            f"{type(method).__name__} covers at most {limit}: shorten t_max"
        )
    return dataclasses.replace(method, segments=max(K, 1))


def _prepare(A0, A1, tau, weight, norm, method, t_end):
    """Checked ``(A0, A1, tau, W, norm, method)``; ``method`` is ``None`` for ``tau = 0``."""
    tau_value = concrete_value(tau)  # before jnp makes it a tracer under jit
    A0, A1 = check_system(A0, A1)
    tau = check_delay("tau", tau)
    norm, method = _norm_and_method(norm, method)
    W = _weight_factor(weight, A0.shape[0])
    if tau_value is not None and float(tau_value) == 0.0:
        return A0, A1, tau, W, norm, None
    if not isinstance(method, Chebyshev):
        method = _with_segments(method, tau_value, t_end)
    if isinstance(method, MethodOfSteps):
        fundamental_gramian.check_scale(A0, A1, tau_value, method)
    if isinstance(method, RadauSteps):
        check_resolution(A0, tau_value, method)
    return A0, A1, tau, W, norm, method


def worst_case_growth(
    A0: Array,
    A1: Array,
    tau: float | Array,
    ts,
    *,
    norm: SupNorm | M2 | None = None,
    weight=None,
    method: RadauSteps | MethodOfSteps | Chebyshev | None = None,
) -> Array:
    """Worst-case growth ``G(t)`` of eq. (21) at the times ``ts`` (see the module docstring).

    Args:
        A0, A1: ``(n, n)`` matrices of eq. (21) [1/s].  tau: delay [s], >= 0.
        ts: ``(K,)`` times [s], >= 0 (any order).
        norm: :class:`SupNorm` (default; ``G = sup |x(t)|_W / sup |phi|_W``) or :class:`M2`
            (``G = sup |x(t)|_R^2 / ||phi||^2``).
        weight: ``R``: ``None`` (identity), ``(n,)`` diagonal or ``(n, n)`` SPD (see
            :func:`state_weight` for the robot default).
        method: :class:`RadauSteps` (default), or for M2 also :class:`MethodOfSteps` or
            :class:`Chebyshev`.

    Returns:
        ``(K,)`` values of ``G`` (dimensionless), differentiable in ``A0``, ``A1``, ``tau``.
    """
    t_value = concrete_value(ts)
    ts = check_positive("ts", ts, strict=False, shape=(None,))  # times [s] after the start
    t_end = None if t_value is None else np.max(t_value, initial=0.0)
    A0, A1, tau, W, norm, method = _prepare(A0, A1, tau, weight, norm, method, t_end)
    if method is None:
        return _ode_at(A0, A1, ts, W, isinstance(norm, SupNorm))
    if isinstance(norm, SupNorm):
        return _sup_at(A0, A1, tau, ts, W, method)
    if isinstance(method, Chebyshev):
        return _chebyshev_at(A0, A1, tau, ts, W, norm.history_weight, method.N)
    if isinstance(method, RadauSteps):
        return _m2_collocation_at(A0, A1, tau, ts, W, norm.history_weight, method)
    return _steps_at(A0, A1, tau, ts, W, norm.history_weight, method)


@eqx.filter_jit
def _sup_at(A0, A1, tau, ts, W, method):
    grid = sup_growth.growth_grid(A0, A1, tau, W, method)
    return sup_growth.growth_at(tau, ts, grid, method)


@eqx.filter_jit
def _m2_collocation_at(A0, A1, tau, ts, Lt, history_weight, method):
    grid = m2_collocation.growth_grid(A0, A1, tau, Lt, history_weight, method)
    return m2_collocation.growth_at(tau, ts, grid, method, history_weight)


@eqx.filter_jit
def _chebyshev_at(A0, A1, tau, ts, Lt, history_weight, N):
    return chebyshev_growth.growth_at(A0, A1, tau, ts, Lt, N, history_weight)


def _ode_growth(A, t, W, W_inv, sup: bool):
    """``tau = 0`` at one time: ``||W e^{A t} W^-1||_inf`` or ``||W e^{A t} W^-1||_2^2``."""
    V = chebyshev_growth.ode_propagator(A, t, W, W_inv)
    if sup:
        return jnp.max(jnp.sum(jnp.abs(V), axis=-1))
    return jnp.linalg.eigvalsh(V @ V.T)[-1]


@eqx.filter_jit
def _ode_at(A0, A1, ts, W, sup: bool):
    W_inv = jnp.linalg.inv(W)
    return jax.vmap(lambda t: _ode_growth(A0 + A1, t, W, W_inv, sup))(ts)


@eqx.filter_jit
def _steps_at(A0, A1, tau, ts, Lt, history_weight, method):
    return fundamental_gramian.growth_at(A0, A1, tau, ts, Lt, history_weight, method)


class FTSResult(eqx.Module):
    """Exact finite-time stability of eq. (21) (see the module docstring for the definitions).

    Attributes:
        horizon: ``T*`` [s], first ``t`` with ``G(t) >= beta / alpha`` (``inf`` if none on
            ``[0, t_max]``); polished by root finding on ``G`` for the sup norm (and for
            ``tau = 0``), interpolated in ``ln G`` on the grid for M2.
        margin: ``ln(beta / alpha) - ln max_{t <= t_final} G(t)`` (the max on the grid).
        ts: ``(K,)`` grid [s], ascending (the method's grid; it may run past ``t_max``, where
            it does not count).  growth: ``(K,)`` ``G`` on the grid.
        t_worst: [s] where the maximiser below is taken: the horizon if finite, else the grid
            argmax of ``G`` on ``[0, t_final]``.
        growth_worst: ``G(t_worst)``.
        worst_row: sup norm: the state ``i*`` whose bound is reached first; M2: -1.
        unresolved_kinks: sup norm: kernel entries on mesh intervals whose sign changes were
            left unsplit because a segment held more than its capacity
            (:data:`jaxdelay.stability.sup_growth.KINK_CAPACITY`); 0 normally, and :func:`fts`
            warns otherwise. M2: 0.
        phi_zero: ``(n,)`` the maximising initial function's value ``phi(0)``.
        phi_nodes: ``(P, n)`` its history on ``[-tau, 0)`` at the times ``s_nodes`` (``(P,)``,
            ascending; a repeated time is a jump: interpolate linearly between the nodes).
            Sup norm: bang-bang, ``|phi(s)|_W = 1`` (``phi(0)`` too). M2: ``phi(0)`` and the
            history are independent (the worst case jumps at 0); ``||phi||^2 = 1``.
    """

    horizon: Array
    margin: Array
    ts: Array
    growth: Array
    t_worst: Array
    growth_worst: Array
    worst_row: Array
    unresolved_kinks: Array
    phi_zero: Array
    phi_nodes: Array
    s_nodes: Array


def horizon_from_growth(ts: Array, growth: Array, ratio) -> Array:
    """First ``t`` with ``G(t) >= ratio`` on a grid (``FTSResult.ts``, ``.growth``), linear in
    ``ln G`` between grid points. ``G`` does not depend on ``alpha``, ``beta``: one grid serves
    every pair (the polished value is :func:`fts`'s ``horizon``)."""
    return _crossing(ts, jnp.log(growth), jnp.log(ratio))


def _crossing(ts: Array, log_g: Array, level: Array) -> Array:
    """First ``t`` where ``log_g`` reaches ``level`` (linear in ``ln G`` between grid points)."""
    above = log_g >= level
    k = jnp.argmax(above)
    any_above = jnp.any(above)
    km1 = jnp.maximum(k - 1, 0)
    g0, g1 = log_g[km1], log_g[k]
    frac = jnp.clip((level - g0) / jnp.where(g1 > g0, g1 - g0, 1.0), 0.0, 1.0)
    t = jnp.where(k == 0, ts[0], ts[km1] + frac * (ts[k] - ts[km1]))
    return jnp.where(any_above, t, jnp.inf)


def _polish(f, lo, hi, f_lo, f_hi):
    """Root of ``f`` in ``[lo, hi]`` (``f_lo = f(lo) < 0 <= f_hi = f(hi)``) by the Illinois
    method with a bisection step every fourth, to ``POLISH_RTOL`` of ``hi``; no gradient (the
    caller differentiates the root implicitly)."""
    lo, hi, f_lo, f_hi = (jax.lax.stop_gradient(v) for v in (lo, hi, f_lo, f_hi))

    def cond(state):
        i, lo, hi, *_ = state
        return (i < POLISH_STEPS) & (hi - lo > POLISH_RTOL * jnp.abs(hi))

    def body(state):
        i, lo, hi, f_lo, f_hi, side = state
        secant = hi - f_hi * (hi - lo) / jnp.where(f_hi > f_lo, f_hi - f_lo, 1.0)
        bisect = (i % 4 == 3) | ~(secant > lo) | ~(secant < hi)
        t = jnp.where(bisect, 0.5 * (lo + hi), secant)
        f_t = f(t)
        up = f_t >= 0  # the root is below t
        # Illinois: halve the value kept twice at the same end
        f_lo_new = jnp.where(up, jnp.where(side == -1, 0.5 * f_lo, f_lo), f_t)
        f_hi_new = jnp.where(up, f_t, jnp.where(side == 1, 0.5 * f_hi, f_hi))
        return (
            i + 1,
            jnp.where(up, lo, t),
            jnp.where(up, t, hi),
            f_lo_new,
            f_hi_new,
            jnp.where(up, -1, 1),
        )

    state = (0, lo, hi, f_lo, f_hi, 0)
    _, lo, hi, *_ = jax.lax.while_loop(cond, body, state)
    return jax.lax.stop_gradient(hi)


def fts(
    A0: Array,
    A1: Array,
    tau: float | Array,
    alpha: float | Array,
    beta: float | Array,
    *,
    norm: SupNorm | M2 | None = None,
    weight=None,
    t_max: float = 10.0,
    t_final: float | Array | None = None,
    method: RadauSteps | MethodOfSteps | Chebyshev | None = None,
) -> FTSResult:
    """Exact FTS horizon and margin of eq. (21) from ``G`` on the method's grid of ``[0, t_max]``.

    Args:
        A0, A1: ``(n, n)`` [1/s].  tau: delay [s], >= 0.
        alpha, beta: bounds on ``||phi||`` and ``|x(t)|`` (> 0; squared norms for M2).
        norm: :class:`SupNorm` (default, Definition 3) or :class:`M2`.
        weight: ``R`` (``None``, ``(n,)`` or ``(n, n)``).  t_max: grid end [s] > 0 (static).
        t_final: the margin is taken over ``[0, t_final]`` (default ``t_max``; <= ``t_max``).
        method: :class:`RadauSteps` (default), or for M2 also :class:`MethodOfSteps` or
            :class:`Chebyshev`.

    Returns:
        :class:`FTSResult`; ``jit``/``vmap``/``grad``-able in the arrays (``t_max``, the norm and
        the method are static).
    """
    t_max = check_static_float("t_max", t_max, positive=True)
    A0, A1, tau, W, norm, method = _prepare(A0, A1, tau, weight, norm, method, t_max)
    alpha = check_positive("alpha", alpha, shape=())
    beta = check_positive("beta", beta, shape=())
    t_final = t_max if t_final is None else t_final
    value = concrete_value(t_final)
    if value is not None and not (value.shape == () and 0.0 <= float(value) <= t_max):
        raise ValueError(f"t_final must be a scalar in [0, t_max = {t_max}] [s]; got {value}")
    t_final = jnp.asarray(t_final, dtype=A0.dtype)
    if method is None:
        if isinstance(norm, M2):  # tau = 0: the Chebyshev branch holds the closed form
            return _fts_m2(A0, A1, tau, alpha, beta, W, t_final, norm, t_max, Chebyshev())
        return _fts_ode_sup(A0, A1, alpha, beta, W, t_final, t_max)
    if isinstance(norm, SupNorm):
        result = _fts_sup(A0, A1, tau, alpha, beta, W, t_final, t_max, method)
        kinks = concrete_value(result.unresolved_kinks)
        if kinks is not None and np.any(kinks > 0):
            warnings.warn(
                f"fts: {int(np.max(kinks))} kernel entries with sign changes were integrated "
                "without splitting (more than a segment's capacity): G may be off by the dense "
                "output's error on those intervals; raise RadauSteps.steps_per_delay",
                stacklevel=2,
            )
        return result
    return _fts_m2(A0, A1, tau, alpha, beta, W, t_final, norm, t_max, method)


def growth_on_grid(
    A0: Array,
    A1: Array,
    tau: float | Array,
    *,
    norm: SupNorm | M2 | None = None,
    weight=None,
    t_max: float = 10.0,
    method: RadauSteps | MethodOfSteps | Chebyshev | None = None,
    rows: bool = False,
) -> tuple[Array, Array]:
    """``(ts, G(ts))`` on the method's grid of ``[0, t_max]`` (as :func:`fts`, without the
    horizon polish and the maximiser): what a design loss needs. ``tau > 0``.

    ``rows=True`` (sup norm): ``G`` per state, ``(K, n)``, whose maximum over the states is
    ``G`` (a loss can take a soft maximum over both)."""
    t_max = check_static_float("t_max", t_max, positive=True)
    A0, A1, tau, W, norm, method = _prepare(A0, A1, tau, weight, norm, method, t_max)
    if method is None:
        raise ValueError("growth_on_grid needs tau > 0 (use fts for tau = 0)")
    if rows and not isinstance(norm, SupNorm):
        raise ValueError("growth_on_grid(rows=True) needs norm=SupNorm()")
    return _grid(A0, A1, tau, W, norm, t_max, method, rows)


@eqx.filter_jit
def _grid(A0, A1, tau, W, norm, t_max, method, rows=False):
    if isinstance(norm, SupNorm):
        grid = sup_growth.growth_grid(A0, A1, tau, W, method)
        return grid.ts, grid.rows if rows else grid.growth
    if isinstance(method, Chebyshev):
        grid = chebyshev_growth.growth_grid(
            A0, A1, tau, W, norm.history_weight, t_max, method.n_times, method.N
        )
        return grid.ts, grid.growth
    if isinstance(method, RadauSteps):
        grid = m2_collocation.growth_grid(A0, A1, tau, W, norm.history_weight, method)
        return grid.ts, grid.growth
    grid = fundamental_gramian.growth_grid(A0, A1, tau, W, norm.history_weight, t_max, method)
    return grid.ts.reshape(-1), grid.growth.reshape(-1)


def _summary(ts, growth, level, t_max, t_final):
    """``ln G``, the first grid crossing index (and whether there is one), the margin and the
    argmax index on ``[0, t_final]`` (times past ``t_max`` do not count)."""
    log_g = jnp.log(jnp.maximum(growth, jnp.finfo(growth.dtype).tiny))
    counted = jnp.where(ts <= t_max * (1 + 1e-12), log_g, -jnp.inf)
    inside = ts <= t_final + 1e-12 * t_max
    margin = level - jnp.max(jnp.where(inside, log_g, -jnp.inf))
    above = counted >= level
    k_max = jnp.argmax(jnp.where(inside, log_g, -jnp.inf))
    return log_g, jnp.argmax(above), jnp.any(above), margin, k_max


def _horizon_and_worst(excess, ts, log_g, level, k_cross, any_above, k_max):
    """Polished horizon, ``t_worst`` and ``ln G(t_worst)`` with its auxiliary output.

    ``excess(t) -> (ln G(t) - level, aux)``. The first grid crossing ``[ts[k - 1], ts[k]]`` is
    polished without gradient; one evaluation with ``jvp`` at ``t_worst`` (the root, else the
    grid argmax) gives ``G`` there and the implicit-function derivative of the root,
    ``dT/dp = -(d excess / dp) / (d excess / dt)``.
    """
    km1 = jnp.maximum(k_cross - 1, 0)
    root = _polish(
        lambda t: excess(t)[0], ts[km1], ts[k_cross], log_g[km1] - level, log_g[k_cross] - level
    )
    crossed = any_above & (k_cross > 0)
    t_eval = jax.lax.stop_gradient(jnp.where(crossed, root, ts[k_max]))
    value, slope, aux = jax.jvp(excess, (t_eval,), (jnp.ones_like(t_eval),), has_aux=True)
    slope = jax.lax.stop_gradient(slope)
    t_root = t_eval - (value - jax.lax.stop_gradient(value)) / jnp.where(slope > 0, slope, jnp.inf)
    horizon = jnp.where(crossed, t_root, jnp.where(any_above, ts[0], jnp.inf))
    t_worst = jnp.where(crossed, t_root, ts[k_max])
    return horizon, t_worst, value + level, aux


@eqx.filter_jit
def _fts_sup(A0, A1, tau, alpha, beta, W, t_final, t_max, method):
    grid = sup_growth.growth_grid(A0, A1, tau, W, method)
    ts, growth = grid.ts, grid.growth
    level = jnp.log(beta / alpha)
    log_g, k_cross, any_above, margin, k_max = _summary(ts, growth, level, t_max, t_final)

    def excess(t):
        rows, step = sup_growth.row_growth_at(tau, t, grid, method)
        return jnp.log(jnp.max(rows)) - level, (rows, step)

    horizon, t_worst, log_worst, (rows, step) = _horizon_and_worst(
        excess, ts, log_g, level, k_cross, any_above, k_max
    )
    row, phi_zero, s_nodes, phi_nodes = sup_growth.maximiser(
        tau, jax.lax.stop_gradient(t_worst), grid, method, rows, step
    )
    # with a traced tau the static segment count may fall short of t_max
    covered = method.segments * tau >= t_max * (1.0 - 1e-12)
    horizon, margin = (jnp.where(covered, v, jnp.nan) for v in (horizon, margin))
    return FTSResult(
        horizon=horizon,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=t_worst,
        growth_worst=jnp.exp(log_worst),
        worst_row=row,
        unresolved_kinks=grid.unresolved_kinks,
        phi_zero=phi_zero,
        phi_nodes=phi_nodes,
        s_nodes=s_nodes,
    )


#: grid of the tau = 0 sup-norm branch: geometric towards 0, then uniform
ODE_GEOMETRIC_LEVELS, ODE_UNIFORM = 40, 400


@eqx.filter_jit
def _fts_ode_sup(A0, A1, alpha, beta, W, t_final, t_max):
    """``tau = 0``, sup norm: ``G = ||W e^{(A0 + A1) t} W^-1||_inf`` on a graded grid."""
    h = t_max / ODE_UNIFORM
    ts = jnp.concatenate(
        [
            jnp.zeros(1),
            h * 2.0 ** -jnp.arange(ODE_GEOMETRIC_LEVELS, 0, -1.0),
            h * jnp.arange(1, ODE_UNIFORM + 1.0),
        ]
    ).astype(A0.dtype)
    W_inv = jnp.linalg.inv(W)
    A = A0 + A1
    growth = jax.vmap(lambda t: _ode_growth(A, t, W, W_inv, True))(ts)
    level = jnp.log(beta / alpha)
    log_g, k_cross, any_above, margin, k_max = _summary(ts, growth, level, t_max, t_final)

    def excess(t):
        V = chebyshev_growth.ode_propagator(A, t, W, W_inv)
        return jnp.log(jnp.max(jnp.sum(jnp.abs(V), axis=-1))) - level, V

    horizon, t_worst, log_worst, V = _horizon_and_worst(
        excess, ts, log_g, level, k_cross, any_above, k_max
    )
    V = jax.lax.stop_gradient(V)
    row = jnp.argmax(jnp.sum(jnp.abs(V), axis=-1))
    n = A0.shape[0]
    return FTSResult(
        horizon=horizon,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=t_worst,
        growth_worst=jnp.exp(log_worst),
        worst_row=row,
        unresolved_kinks=jnp.asarray(0),
        phi_zero=W_inv @ jnp.sign(V[row]),
        phi_nodes=jnp.zeros((2, n), A0.dtype),  # tau = 0: no history
        s_nodes=jnp.zeros(2, A0.dtype),
    )


@eqx.filter_jit
def _fts_m2(A0, A1, tau, alpha, beta, Lt, t_final, norm, t_max, method):
    history_weight = norm.history_weight
    if isinstance(method, RadauSteps):
        return _fts_m2_collocation(A0, A1, tau, alpha, beta, Lt, t_final, t_max, method, norm)
    if isinstance(method, Chebyshev):
        grid = chebyshev_growth.growth_grid(
            A0, A1, tau, Lt, history_weight, t_max, method.n_times, method.N
        )
        ts, growth = grid.ts, grid.growth
        covered = True
    else:
        grid = fundamental_gramian.growth_grid(A0, A1, tau, Lt, history_weight, t_max, method)
        ts, growth = grid.ts.reshape(-1), grid.growth.reshape(-1)
        covered = (method.segments + 1) * tau >= t_max * (1.0 - 1e-12)
    growth = jnp.maximum(growth, jnp.finfo(A0.dtype).tiny)
    level = jnp.log(beta / alpha)
    counted = jnp.where(ts <= t_max * (1 + 1e-12), jnp.log(growth), -jnp.inf)
    horizon = _crossing(ts, counted, level)
    _, k_cross, _, margin, k_max = _summary(ts, growth, level, t_max, t_final)
    k = jnp.where(jnp.isfinite(horizon), k_cross, k_max)
    if isinstance(method, Chebyshev):
        phi_zero, s_nodes, phi_nodes = chebyshev_growth.maximiser(grid, k)
    else:
        phi_zero, s_nodes, phi_nodes = fundamental_gramian.maximiser(
            grid, k, tau, history_weight, Lt
        )
    horizon, margin = (jnp.where(covered, v, jnp.nan) for v in (horizon, margin))
    return FTSResult(
        horizon=horizon,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=ts[k],
        growth_worst=growth[k],
        worst_row=jnp.asarray(-1),
        unresolved_kinks=jnp.asarray(0),
        phi_zero=phi_zero,
        phi_nodes=phi_nodes,
        s_nodes=s_nodes,
    )


def _fts_m2_collocation(A0, A1, tau, alpha, beta, Lt, t_final, t_max, method, norm):
    """M2 on the collocated fundamental matrix: grid, polished horizon and the maximiser at
    ``t_worst``, as :func:`_fts_sup`."""
    kappa = norm.history_weight
    grid = m2_collocation.growth_grid(A0, A1, tau, Lt, kappa, method)
    ts, growth = grid.ts, grid.growth
    level = jnp.log(beta / alpha)
    log_g, k_cross, any_above, margin, k_max = _summary(ts, growth, level, t_max, t_final)

    def excess(t):
        gram, V, step = m2_collocation.gram_at(tau, t, grid, method, kappa)
        g = jnp.maximum(jnp.linalg.eigvalsh(gram)[-1], jnp.finfo(A0.dtype).tiny)
        return jnp.log(g) - level, (gram, V, step)

    horizon, t_worst, log_worst, (gram, V, step) = _horizon_and_worst(
        excess, ts, log_g, level, k_cross, any_above, k_max
    )
    phi_zero, s_nodes, phi_nodes = m2_collocation.maximiser(
        tau, jax.lax.stop_gradient(t_worst), grid, method, kappa, gram, V, step
    )
    covered = method.segments * tau >= t_max * (1.0 - 1e-12)
    horizon, margin = (jnp.where(covered, v, jnp.nan) for v in (horizon, margin))
    return FTSResult(
        horizon=horizon,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=t_worst,
        growth_worst=jnp.exp(log_worst),
        worst_row=jnp.asarray(-1),
        unresolved_kinks=jnp.asarray(0),
        phi_zero=phi_zero,
        phi_nodes=phi_nodes,
        s_nodes=s_nodes,
    )


def fts_hinge(growth: Array, ts: Array, alpha, beta, t_target, sharpness=None) -> Array:
    """Design loss for exact FTS on ``[0, t_target]``: the negative part of the margin,
    ``max(ln max_{t <= t_target} G(t) - ln(beta / alpha), 0)``.

    ``sharpness`` ``p`` (``None``: the exact hinge) makes it smooth: ``(1/p) ln(1 + sum_t
    exp(p (ln G(t) - ln(beta / alpha))))``, a soft maximum over the grid times and the hinge in
    one, above the exact hinge by at most ``ln(1 + #terms) / p``: zero gradient nowhere, so a
    design that sits inside the FTS set still feels the bound it approaches. ``ts``: ``(K,)``
    grid times; ``growth``: ``(K,)`` grid values from :func:`fts`, or ``(K, n)`` per state
    (:func:`growth_on_grid` with ``rows=True``: the soft maximum then runs over the states too).
    """
    inside = ts <= t_target + 1e-12 * ts[-1]
    if growth.ndim == 2:
        inside = jnp.broadcast_to(inside[:, None], growth.shape)
    excess = jnp.log(growth) - jnp.log(beta / alpha)
    if sharpness is None:
        return jnp.maximum(jnp.max(jnp.where(inside, excess, -jnp.inf)), 0.0)
    p = float(sharpness)
    terms = jnp.where(inside, p * excess, -jnp.inf).reshape(-1)
    terms = jnp.concatenate([jnp.zeros(1, excess.dtype), terms])
    return jax.nn.logsumexp(terms) / p


def layer_lower_bound(
    A0: Array, A1: Array, tau: float | Array, ts, *, weight=None, history_weight: float = 1.0
) -> Array:
    r"""Closed-form lower bound on the exact ``G(t)``, ``0 <= t <= tau``, from decoupled rows.

    If row ``i`` of ``A0`` has no off-diagonal entry (``x_i' = a x_i + r . x(t - tau)``, e.g. a
    motor's velocity row), then for ``t <= tau`` exactly
    ``x_i(t) = e^{a t} phi_i(0) + int_0^t e^{a (t - u)} r . phi(u - tau) du``, and the norm of
    this functional in ``M2`` (diagonal ``R``) gives

    .. math:: G(t) \ge R_{ii} x_i(t)^2 / \|\phi\|^2 \text{ maximised} =
       e^{2 a t} + R_{ii}\, \frac{\tau}{\kappa}\, r^T R^{-1} r \int_0^t e^{2 a u}\, du.

    For a stiff row (``a ~ -1e7 1/s``) the second term reaches ``tau R_ii r^T R^{-1} r /
    (2 |a| kappa)`` within ``~1 / |a|`` seconds: a history spike of width ``1 / |a|`` costs little
    in ``M2`` and is amplified by the fast loop. Returns ``(K,)`` (the max over decoupled rows;
    ``0`` where no row is decoupled or ``t > tau``). ``weight``: ``None`` or ``(n,)`` diagonal.
    """
    A0, A1 = check_system(A0, A1)
    tau = check_delay("tau", tau)
    history_weight = check_positive("history_weight", history_weight, shape=())
    n = A0.shape[0]
    Rd = jnp.ones(n) if weight is None else jnp.asarray(weight, float)
    if Rd.shape != (n,):
        raise ValueError(f"weight must be None or a ({n},) diagonal; got shape {Rd.shape}")
    ts = jnp.asarray(ts, float)
    a = jnp.diag(A0)
    decoupled = jnp.sum(jnp.abs(A0 - jnp.diag(a)), axis=1) == 0
    gain = Rd * (tau / history_weight) * jnp.sum(A1**2 / Rd[None, :], axis=1)

    def at(t):
        # int_0^t e^{2 a u} du, stable for a -> 0
        integral = jnp.where(a == 0, t, jnp.expm1(2 * a * t) / jnp.where(a == 0, 1.0, 2 * a))
        g = jnp.exp(2 * a * t) + gain * integral
        return jnp.where(
            (t <= tau) & jnp.any(decoupled), jnp.max(jnp.where(decoupled, g, 0.0)), 0.0
        )

    return jax.vmap(at)(ts)
