r"""Exact finite-time stability (FTS) of the linear delay system (21), x' = A0 x + A1 x(t - tau).

Definition
----------
Initial functions ``phi`` on ``[-tau, 0]`` are measured in the Hilbert norm of the state space
``M2 = R^n x L2(-tau, 0; R^n)``,

.. math:: \|\phi\|^2 = |\phi(0)|_R^2 + \frac{\kappa}{\tau}\int_{-\tau}^0 |\phi(s)|_R^2\, ds,
   \qquad |v|_R^2 = v^T R v,

with a symmetric positive definite weight ``R`` (``weight``) and a history weight ``kappa``
(``history_weight``, default 1). The **worst-case growth** is

.. math:: G(t) = \sup_{\phi \ne 0} |x(t; \phi)|_R^2 / \|\phi\|^2,

the squared norm of the (linear, bounded) map ``phi -> x(t)``. For a bound ``alpha`` on
``||phi||^2`` and ``beta`` on ``|x(t)|_R^2``: ``|x(t)|_R^2 < beta`` for every ``t <= T`` and
every ``||phi||^2 <= alpha`` iff ``G(t) < beta / alpha`` on ``[0, T]``. Hence

* **horizon** ``T*(alpha, beta)`` = the first ``t`` with ``G(t) >= beta / alpha``;
* **margin** over ``[0, T]`` = ``ln(beta / alpha) - ln max_{t <= T} G(t)`` (> 0 iff FTS on
  ``[0, T]``).

Relation to the sup-norm bound of eq. (22) (``|phi(s)|^2 <= alpha`` for all ``s``, as in
Theorem 1): ``||phi||^2 <= (1 + kappa) sup_s |phi(s)|_R^2``, so FTS holds under the sup-norm
hypothesis on ``[0, T]`` whenever ``G(t) < beta / ((1 + kappa) alpha)`` there
(``horizon_sup``; sufficient, not necessary). ``G(0) = 1`` (``x(0) = phi(0)``), so at the paper's
``beta / alpha = 1.2`` the sup-norm statement needs ``kappa < 0.2``. In ``tau -> 0`` the map is
``phi -> e^{(A0 + A1) t} phi(0)``, so ``G(t) = ||R^{1/2} e^{(A0 + A1) t} R^{-1/2}||_2^2``;
``tau = 0`` returns that.

Computation
-----------
Two methods, chosen by a typed ``method`` argument:

* :class:`MethodOfSteps` (default; :mod:`jaxdelay.stability.fundamental_gramian`): ``G(t)`` in
  closed form from the fundamental matrix ``X`` of eq. (21), ``G = lambda_max(L [X R^-1 X^T +
  (tau / kappa) int_{t - tau}^t X A1 R^-1 A1^T X^T du] L^T)``, ``X`` exact by the method of
  steps (block-Toeplitz matrix exponentials), the window integral by Gauss-Legendre on a mesh
  graded into the boundary layers after each ``k tau``. Its only discretisation error is that
  quadrature (1e-9 relative on a stiff row with ``a = -1e6 1/s``, 1e-15 on a scalar DDE at the
  defaults; ``MethodOfSteps.refined()`` is the check). It resolves the history spikes of width
  ``1 / |a|`` that make the stiff loops' worst cases.
* :class:`Chebyshev` (:mod:`jaxdelay.stability.chebyshev_growth`): the pseudospectral generator
  the spectrum builds, ``x(t) ~ E e^{A_N t} phi_N``. Cheap and converged on non-stiff loops;
  **not converged** where a stiff row sees the delayed state (it cannot form the spikes).

Everything is traceable: ``jit``/``vmap`` over ``tau`` and the matrices (hence gains), and
``grad`` of ``margin`` and ``horizon`` (piecewise-smooth: through the matrix exponentials and
the symmetric eigenvalue problem; the horizon's derivative is that of the interpolated
crossing). Under ``jit``/``vmap`` over ``tau`` the method of steps needs a static segment count
(``MethodOfSteps(segments=K)``) and ``tau > 0``; where ``(K + 1) tau < t_max`` the horizon and
the margin are NaN rather than computed on a shorter grid.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability import chebyshev_growth, fundamental_gramian
from jaxdelay.stability.chebyshev_growth import clenshaw_curtis_weights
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
    "Chebyshev",
    "FTSResult",
    "MethodOfSteps",
    "clenshaw_curtis_weights",
    "fts",
    "fts_hinge",
    "horizon_from_growth",
    "layer_lower_bound",
    "state_weight",
    "worst_case_growth",
]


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


def _check_inputs(A0, A1, tau, history_weight):
    A0, A1 = check_system(A0, A1)
    tau = check_delay("tau", tau)
    history_weight = check_positive("history_weight", history_weight, shape=())
    return A0, A1, tau, history_weight


def _method(method):
    method = MethodOfSteps() if method is None else method
    if not isinstance(method, MethodOfSteps | Chebyshev):
        raise ValueError(
            f"method must be MethodOfSteps(...) or Chebyshev(...); got {type(method).__name__}"
        )
    return method


def _with_segments(method: MethodOfSteps, tau_value, t_end) -> MethodOfSteps:
    """``method`` with ``segments = ceil(t_end / tau)`` filled in (needs a concrete ``tau``)."""
    if method.segments is not None:
        return method
    if tau_value is None or t_end is None:
        raise ValueError(
            "tau (or the times) are traced (jit/vmap): pass method=MethodOfSteps(segments=K) "
            "with a static K >= t_max / tau"
        )
    K = int(np.ceil(float(t_end) / float(tau_value) - 1e-9))
    if K > 400:
        raise ValueError(
            f"t_max / tau = {float(t_end) / float(tau_value):.1f} delays; MethodOfSteps covers "
            "at most 400 (cost ~ segments^2): shorten t_max, or use Chebyshev()"
        )
    return dataclasses.replace(method, segments=max(K, 1))


def worst_case_growth(
    A0: Array,
    A1: Array,
    tau: float | Array,
    ts,
    *,
    weight=None,
    method: MethodOfSteps | Chebyshev | None = None,
    history_weight: float = 1.0,
) -> Array:
    """Worst-case growth ``G(t) = sup ||x(t)||_R^2 / ||phi||^2`` of eq. (21) at the times ``ts``.

    Args:
        A0, A1: ``(n, n)`` matrices of eq. (21) [1/s].  tau: delay [s], >= 0.
        ts: ``(K,)`` times [s], >= 0 (any order).
        weight: norm weight ``R``: ``None`` (identity), ``(n,)`` diagonal or ``(n, n)`` SPD
            (see :func:`state_weight` for the robot default).
        method: :class:`MethodOfSteps` (default, exact up to quadrature) or :class:`Chebyshev`.
        history_weight: ``kappa`` of the norm (> 0).

    Returns:
        ``(K,)`` values of ``G`` (dimensionless), differentiable in ``A0``, ``A1``, ``tau``.
    """
    tau_value, t_value = concrete_value(tau), concrete_value(ts)  # before jnp makes tracers
    A0, A1, tau, history_weight = _check_inputs(A0, A1, tau, history_weight)
    method = _method(method)
    Lt = _weight_factor(weight, A0.shape[0])
    ts = check_positive("ts", ts, strict=False, shape=(None,))  # times [s] after the start
    if isinstance(method, Chebyshev):
        return _chebyshev_at(A0, A1, tau, ts, Lt, history_weight, method.N)
    if tau_value is not None and float(tau_value) == 0.0:
        return _ode_at(A0, A1, ts, Lt)
    t_end = None if t_value is None else np.max(t_value, initial=0.0)
    method = _with_segments(method, tau_value, t_end)
    fundamental_gramian.check_scale(A0, A1, tau_value, method)
    return _steps_at(A0, A1, tau, ts, Lt, history_weight, method)


@eqx.filter_jit
def _chebyshev_at(A0, A1, tau, ts, Lt, history_weight, N):
    return chebyshev_growth.growth_at(A0, A1, tau, ts, Lt, N, history_weight)


@eqx.filter_jit
def _ode_at(A0, A1, ts, Lt):
    """``tau = 0``: ``||L e^{(A0 + A1) t} L^{-1}||_2^2`` at ``ts``."""
    Lt_inv = jnp.linalg.inv(Lt)
    gram = jax.vmap(lambda t: chebyshev_growth.ode_gram(A0 + A1, t, Lt, Lt_inv))(ts)
    return jnp.linalg.eigvalsh(gram)[..., -1]


@eqx.filter_jit
def _steps_at(A0, A1, tau, ts, Lt, history_weight, method):
    return fundamental_gramian.growth_at(A0, A1, tau, ts, Lt, history_weight, method)


class FTSResult(eqx.Module):
    """Exact finite-time stability of eq. (21) (see the module docstring for the definitions).

    Attributes:
        horizon: ``T*`` [s], first ``t`` with ``G(t) >= beta / alpha`` (``inf`` if none on
            ``[0, t_max]``).
        horizon_sup: the same for ``G(t) >= beta / ((1 + kappa) alpha)``: FTS under the sup-norm
            hypothesis ``|phi(s)|_R^2 <= alpha`` of eq. (22).
        margin: ``ln(beta / alpha) - ln max_{t <= t_final} G(t)``.
        ts: ``(K,)`` grid [s], ascending (the method's grid; it may run past ``t_max``, where
            it does not count).  growth: ``(K,)`` ``G`` on the grid.
        t_worst: [s] where the maximiser below is taken: the first grid time with
            ``G >= beta / alpha``, else the grid argmax of ``G`` on ``[0, t_final]``.
        growth_worst: ``G(t_worst)``.
        phi_zero: ``(n,)`` the maximising initial function's value ``phi(0)``.
        phi_nodes: ``(P, n)`` its history on ``[-tau, 0)`` at the times ``s_nodes`` (``(P,)``,
            ascending; a repeated time is a jump, or an end point where the mesh runs outside
            the window: interpolate linearly between the nodes). In M2,
            ``phi(0)`` and the history are independent: the worst case has a jump at 0.
            Normalised so that ``||phi||^2 = 1``.
    """

    horizon: Array
    horizon_sup: Array
    margin: Array
    ts: Array
    growth: Array
    t_worst: Array
    growth_worst: Array
    phi_zero: Array
    phi_nodes: Array
    s_nodes: Array


def horizon_from_growth(ts: Array, growth: Array, ratio) -> Array:
    """First ``t`` with ``G(t) >= ratio`` on a grid (``FTSResult.ts``, ``.growth``), as :func:`fts`.

    ``G`` does not depend on ``alpha``, ``beta``: one :func:`fts` grid serves every pair.
    """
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


def fts(
    A0: Array,
    A1: Array,
    tau: float | Array,
    alpha: float | Array,
    beta: float | Array,
    *,
    weight=None,
    t_max: float = 10.0,
    t_final: float | Array | None = None,
    method: MethodOfSteps | Chebyshev | None = None,
    history_weight: float = 1.0,
) -> FTSResult:
    """Exact FTS horizon and margin of eq. (21) from ``G`` on the method's grid of ``[0, t_max]``.

    Args:
        A0, A1: ``(n, n)`` [1/s].  tau: delay [s], >= 0.
        alpha, beta: bounds on ``||phi||^2`` and ``|x(t)|_R^2`` (> 0).
        weight: ``R`` (``None``, ``(n,)`` or ``(n, n)``).  t_max: grid end [s] > 0 (static).
        t_final: the margin is taken over ``[0, t_final]`` (default ``t_max``; <= ``t_max``).
        method: :class:`MethodOfSteps` (default) or :class:`Chebyshev`.
        history_weight: ``kappa`` of the norm.

    Returns:
        :class:`FTSResult`; ``jit``/``vmap``/``grad``-able in the arrays (``t_max`` and the
        method are static).
    """
    tau_value = concrete_value(tau)  # before jnp makes it a tracer under jit
    A0, A1, tau, history_weight = _check_inputs(A0, A1, tau, history_weight)
    alpha = check_positive("alpha", alpha, shape=())
    beta = check_positive("beta", beta, shape=())
    method = _method(method)
    Lt = _weight_factor(weight, A0.shape[0])
    t_max = check_static_float("t_max", t_max, positive=True)
    t_final = t_max if t_final is None else t_final
    value = concrete_value(t_final)
    if value is not None and not (value.shape == () and 0.0 <= float(value) <= t_max):
        raise ValueError(f"t_final must be a scalar in [0, t_max = {t_max}] [s]; got {value}")
    t_final = jnp.asarray(t_final, dtype=A0.dtype)
    if isinstance(method, MethodOfSteps):
        if tau_value is not None and float(tau_value) == 0.0:
            method = Chebyshev()  # tau = 0: its ODE branch is the closed form
        else:
            method = _with_segments(method, tau_value, t_max)
            fundamental_gramian.check_scale(A0, A1, tau_value, method)
    return _fts(A0, A1, tau, alpha, beta, Lt, t_final, history_weight, t_max, method)


@eqx.filter_jit
def _fts(A0, A1, tau, alpha, beta, Lt, t_final, history_weight, t_max, method):
    if isinstance(method, Chebyshev):
        grid = chebyshev_growth.growth_grid(
            A0, A1, tau, Lt, history_weight, t_max, method.n_times, method.N
        )
        ts, growth = grid.ts, grid.growth
        covered = True
    else:
        grid = fundamental_gramian.growth_grid(A0, A1, tau, Lt, history_weight, t_max, method)
        ts, growth = grid.ts.reshape(-1), grid.growth.reshape(-1)
        # with a traced tau the static segment count may fall short of t_max
        covered = (method.segments + 1) * tau >= t_max * (1.0 - 1e-12)
    growth = jnp.maximum(growth, jnp.finfo(A0.dtype).tiny)
    log_g = jnp.log(growth)
    counted = jnp.where(ts <= t_max * (1 + 1e-12), log_g, -jnp.inf)
    level = jnp.log(beta / alpha)
    horizon = _crossing(ts, counted, level)
    horizon_sup = _crossing(ts, counted, level - jnp.log1p(history_weight))
    inside = ts <= t_final + 1e-12 * t_max
    margin = level - jnp.max(jnp.where(inside, log_g, -jnp.inf))
    k_cross = jnp.argmax(counted >= level)
    k_max = jnp.argmax(jnp.where(inside, log_g, -jnp.inf))
    k = jnp.where(jnp.isfinite(horizon), k_cross, k_max)
    if isinstance(method, Chebyshev):
        phi_zero, s_nodes, phi_nodes = chebyshev_growth.maximiser(grid, k)
    else:
        phi_zero, s_nodes, phi_nodes = fundamental_gramian.maximiser(
            grid, k, tau, history_weight, Lt
        )
    # NaN (not a silently short horizon) where the grid does not reach t_max
    horizon, horizon_sup, margin = (
        jnp.where(covered, v, jnp.nan) for v in (horizon, horizon_sup, margin)
    )
    return FTSResult(
        horizon=horizon,
        horizon_sup=horizon_sup,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=ts[k],
        growth_worst=growth[k],
        phi_zero=phi_zero,
        phi_nodes=phi_nodes,
        s_nodes=s_nodes,
    )


def fts_hinge(growth: Array, ts: Array, alpha, beta, t_target) -> Array:
    """Design loss for exact FTS: ``max(ln max_{t <= t_target} G(t) - ln(beta / alpha), 0)``.

    Zero when the loop is finite-time stable on ``[0, t_target]`` (``horizon >= t_target``),
    else the log-excess of the worst growth over the allowed ratio: the negative part of the
    margin over ``[0, t_target]``. ``growth``, ``ts``: ``(K,)`` grid values from :func:`fts`.
    """
    inside = ts <= t_target + 1e-12 * ts[-1]
    worst = jnp.max(jnp.where(inside, jnp.log(growth), -jnp.inf))
    return jnp.maximum(worst - jnp.log(beta / alpha), 0.0)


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
    A0, A1, tau, history_weight = _check_inputs(A0, A1, tau, history_weight)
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
