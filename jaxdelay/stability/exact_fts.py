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
``beta / alpha = 1.2`` the sup-norm statement needs ``kappa < 0.2``.

In ``tau -> 0`` the map is ``phi -> e^{(A0 + A1) t} phi(0)`` plus a history term of size
``O(tau)``, so ``G(t) -> ||R^{1/2} e^{(A0 + A1) t} R^{-1/2}||_2^2``; ``tau = 0`` returns that.

Computation
-----------
The generator of the solution semigroup is discretised as in :mod:`jaxdelay.stability.spectrum`
(Chebyshev collocation at ``N + 1`` extremal nodes ``s_j = tau th_j``, ``th_0 = 0``,
``th_N = -1``; :func:`~jaxdelay.stability.spectrum.generator_matrix`, reused). With ``A_N`` the
generator in real time and ``u = (phi(s_0), ..., phi(s_N))`` the node values,
``x(t) ~ E e^{A_N t} u`` (``E`` picks node 0). The norm is discretised with Clenshaw-Curtis
weights ``w_j`` (``sum w_j = 1``, exact for polynomials of degree ``N``):
``||phi||^2 ~ u^T W u`` with ``W = diag(1 + kappa w_0, kappa w_1, ..., kappa w_N) (x) R``, so

.. math:: G_N(t) = \| R^{1/2} E\, e^{A_N t}\, W^{-1/2} \|_2^2,

the largest eigenvalue of an ``n x n`` Gram matrix; its top right singular vector gives the
maximising initial function (node values ``W^{-1/2} v``, a polynomial of degree ``N``).
:func:`fts` evaluates ``G_N`` on a uniform grid of step ``h`` plus the times ``h 2^-k``,
``k = 1..40`` (the layers of stiff loops at ``t = 0+`` last ~``1 / |a22|`` ~ 1e-8 s):
``e^{A_N h 2^-40} - I`` by Taylor series, squared 40 times in the form ``(I + Q)^2 - I = 2 Q +
Q^2`` (which keeps the digits of a small ``Q``; plain squaring of ``e^{X}`` with ``||X|| ~ 1e-7``
loses them), then one ``(n x n(N+1)) @ (n(N+1) x n(N+1))`` product per uniform step (only
``E e^{A_N t}`` is propagated). :func:`worst_case_growth` takes one ``expm`` per requested time,
with up to 64 squarings (``jax.scipy.linalg.expm`` returns NaN beyond its default 16, and the
paper's generators need ~25). Both agree with scipy's ``expm`` to ~1e-9 on the printed A_L0,
A_L1 (``tests/test_fts.py``).

Discretisation error. The discrete space holds polynomial histories of degree ``N``; node 0
carries both ``phi(0)`` and one quadrature weight of the history, so ``G_N(0) = 1 / (1 +
kappa w_0)`` with ``w_0 = 1 / (2 (N^2 - 1))`` (N even). Worst-case histories of the exact
problem are discontinuous (at ``s = t - tau`` for ``t < tau``), so ``G_N -> G`` algebraically,
not spectrally (about ``1 / N`` on a scalar DDE, ``1 / N^2`` on the eq. (19) loop). Where a stiff
row sees the delayed state (``x_i' = a x_i + r . x(t - tau)``, ``|a| tau >> N^2``), the exact
worst case is a history spike of width ``1 / |a|`` that no degree-``N`` polynomial forms:
``G_N`` then grows with ``N`` towards the closed form of :func:`layer_lower_bound` and is not
converged; compare ``N`` with ``2 N``. The horizon is the crossing of the grid values,
interpolated linearly in ``ln G``; a crossing that recrosses within one step is missed.

Everything is traceable: ``jit``/``vmap`` over ``tau`` and the matrices (hence gains), and
``grad`` of ``margin`` and ``horizon`` (piecewise-smooth: through ``expm`` and the symmetric
eigenvalue problem; the horizon's derivative is that of the interpolated crossing).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability.spectrum import generator_matrix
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
    "DEFAULT_FTS_N",
    "FTSResult",
    "clenshaw_curtis_weights",
    "fts",
    "fts_hinge",
    "horizon_from_growth",
    "layer_lower_bound",
    "state_weight",
    "worst_case_growth",
]

#: default Chebyshev degree of the solution-operator discretisation
DEFAULT_FTS_N = 24
#: extra grid times h 2^-k, k = 1..GEOMETRIC_LEVELS, between 0 and the first uniform step h
GEOMETRIC_LEVELS = 40


def clenshaw_curtis_weights(N: int) -> np.ndarray:
    """Clenshaw-Curtis weights at the extremal nodes ``cos(j pi / N)`` on ``[-1, 1]``, ``(N + 1,)``.

    Exact for polynomials of degree ``<= N``; they sum to 2 (Trefethen, Spectral Methods in
    MATLAB, ``clencurt``).
    """
    N = check_chebyshev_degree("N", N)
    theta = np.pi * np.arange(N + 1) / N
    w = np.zeros(N + 1)
    v = np.ones(N - 1)
    inner = np.arange(1, N)
    if N % 2 == 0:
        w[0] = w[N] = 1.0 / (N**2 - 1)
        for k in range(1, N // 2):
            v -= 2.0 * np.cos(2 * k * theta[inner]) / (4 * k**2 - 1)
        v -= np.cos(N * theta[inner]) / (N**2 - 1)
    else:
        w[0] = w[N] = 1.0 / N**2
        for k in range(1, (N - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * k * theta[inner]) / (4 * k**2 - 1)
    w[inner] = 2.0 * v / N
    return w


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


def _expm(A: Array) -> Array:
    """``expm`` with enough squarings for stiff generators (``||A||_1`` up to ~1e18).

    ``jax.scipy.linalg.expm`` returns NaN beyond its default 16 squarings (``||A||_1 >~ 3.5e5``);
    the paper's scaled generators reach ``||A||_1 ~ 1e7 t / tau``.
    """
    return jax.scipy.linalg.expm(A, max_squarings=64)


def _expm1_small(X: Array, terms: int = 18) -> Array:
    """``e^X - I`` by Taylor-Horner for ``||X||_1 <= 1`` (error ``< 1 / 19!``), else by expm."""
    eye = jnp.eye(X.shape[0], dtype=X.dtype)
    acc = eye
    for k in range(terms, 1, -1):
        acc = eye + (X @ acc) / k
    taylor = X @ acc
    small = jnp.max(jnp.sum(jnp.abs(X), axis=0)) <= 1.0
    return jnp.where(small, taylor, _expm(jnp.where(small, 0.0, X)) - eye)


class _Operator(eqx.Module):
    """Pieces of ``R^{1/2} E e^{A_N t} W^{-1/2}`` for one system (``tau > 0`` and ``tau = 0``)."""

    scaled_generator: Array  # tau * A_N, (M, M)
    ode: Array  # A0 + A1, (n, n)
    Lt: Array  # R^{1/2}, (n, n)
    Lt_inv: Array  # R^{-1/2}, (n, n)
    c_inv_sqrt: Array  # (N + 1,), node weights ** -1/2
    tau: Array  # tau where > 0, else 1
    delayed: Array  # tau > 0

    def right(self, rows: Array) -> Array:
        """``rows @ W^{-1/2}`` for ``rows`` of shape ``(n, M)`` (node-major)."""
        n = self.Lt.shape[0]
        blocks = rows.reshape(n, -1, n) * self.c_inv_sqrt[None, :, None]
        return (blocks @ self.Lt_inv).reshape(n, -1)

    def gram_delayed(self, rows: Array) -> Array:
        K = self.Lt @ self.right(rows)
        return K @ K.T

    def gram_ode(self, t: Array) -> Array:
        K = self.Lt @ _expm(self.ode * t) @ self.Lt_inv
        return K @ K.T


def _operator(A0, A1, tau, Lt, N, history_weight) -> _Operator:
    delayed = tau > 0
    tau_safe = jnp.where(delayed, tau, 1.0)
    w = 0.5 * clenshaw_curtis_weights(N)  # on th in [-1, 0]: sum 1
    c = history_weight * jnp.asarray(w)
    c = c.at[0].add(1.0)
    return _Operator(
        scaled_generator=generator_matrix(A0, A1, tau_safe, N),
        ode=A0 + A1,
        Lt=Lt,
        Lt_inv=jnp.linalg.inv(Lt),
        c_inv_sqrt=c**-0.5,
        tau=tau_safe,
        delayed=delayed,
    )


def _top(gram: Array) -> tuple[Array, Array]:
    """Largest eigenvalue and its eigenvector of a symmetric PSD ``(n, n)`` matrix."""
    lam, vec = jnp.linalg.eigh(0.5 * (gram + gram.T))
    return lam[-1], vec[:, -1]


def _check_inputs(A0, A1, tau, history_weight):
    A0, A1 = check_system(A0, A1)
    tau = check_delay("tau", tau)
    history_weight = check_positive("history_weight", history_weight, shape=())
    return A0, A1, tau, history_weight


def worst_case_growth(
    A0: Array,
    A1: Array,
    tau: float | Array,
    ts,
    *,
    weight=None,
    N: int = DEFAULT_FTS_N,
    history_weight: float = 1.0,
) -> Array:
    """Worst-case growth ``G(t) = sup ||x(t)||_R^2 / ||phi||^2`` of eq. (21) at the times ``ts``.

    Args:
        A0, A1: ``(n, n)`` matrices of eq. (21) [1/s].  tau: delay [s], >= 0.
        ts: ``(K,)`` times [s], >= 0 (any order; one matrix exponential each).
        weight: norm weight ``R``: ``None`` (identity), ``(n,)`` diagonal or ``(n, n)`` SPD
            (see :func:`state_weight` for the robot default).
        N: Chebyshev degree (static).  history_weight: ``kappa`` of the norm (> 0).

    Returns:
        ``(K,)`` values of ``G`` (dimensionless), differentiable in ``A0``, ``A1``, ``tau``.
    """
    A0, A1, tau, history_weight = _check_inputs(A0, A1, tau, history_weight)
    N = check_chebyshev_degree("N", N)
    Lt = _weight_factor(weight, A0.shape[0])
    ts = check_positive("ts", ts, strict=False, shape=(None,))  # times [s] after the start
    return _growth_at(A0, A1, tau, ts, Lt, N, history_weight)


@eqx.filter_jit
def _growth_at(A0, A1, tau, ts, Lt, N, history_weight):
    op = _operator(A0, A1, tau, Lt, N, history_weight)
    n = A0.shape[0]

    def one(t):
        rows = _expm(op.scaled_generator * (t / op.tau))[:n]
        g_delay = _top(op.gram_delayed(rows))[0]
        g_ode = _top(op.gram_ode(t))[0]
        return jnp.where(op.delayed, g_delay, g_ode)

    return jax.vmap(one)(ts)


class FTSResult(eqx.Module):
    """Exact finite-time stability of eq. (21) (see the module docstring for the definitions).

    Attributes:
        horizon: ``T*`` [s], first ``t`` with ``G(t) >= beta / alpha`` (``inf`` if none on
            ``[0, t_max]``).
        horizon_sup: the same for ``G(t) >= beta / ((1 + kappa) alpha)``: FTS under the sup-norm
            hypothesis ``|phi(s)|_R^2 <= alpha`` of eq. (22).
        margin: ``ln(beta / alpha) - ln max_{t <= t_final} G(t)``.
        ts: ``(K,)`` grid [s] on ``[0, t_max]``.  growth: ``(K,)`` ``G`` on the grid.
        t_worst: [s] where the maximiser below is taken: the first grid time with
            ``G >= beta / alpha``, else the grid argmax of ``G`` on ``[0, t_final]``.
        growth_worst: ``G(t_worst)``.
        phi_nodes: ``(N + 1, n)`` maximising initial function at the nodes ``s_nodes``
            (a degree-``N`` polynomial; normalised so that ``||phi||^2 = 1`` in the discrete norm).
        s_nodes: ``(N + 1,)`` node times in ``[-tau, 0]`` [s], ``s_nodes[0] = 0``.
        N: Chebyshev degree (static).
    """

    horizon: Array
    horizon_sup: Array
    margin: Array
    ts: Array
    growth: Array
    t_worst: Array
    growth_worst: Array
    phi_nodes: Array
    s_nodes: Array
    N: int = eqx.field(static=True)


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
    n_times: int = 201,
    N: int = DEFAULT_FTS_N,
    history_weight: float = 1.0,
) -> FTSResult:
    """Exact FTS horizon and margin of eq. (21) from ``G`` on a uniform grid of ``[0, t_max]``.

    Args:
        A0, A1: ``(n, n)`` [1/s].  tau: delay [s], >= 0.
        alpha, beta: bounds on ``||phi||^2`` and ``|x(t)|_R^2`` (> 0).
        weight: ``R`` (``None``, ``(n,)`` or ``(n, n)``).  t_max: grid end [s] > 0 (static).
        t_final: the margin is taken over ``[0, t_final]`` (default ``t_max``; <= ``t_max``).
        n_times: grid points (static, >= 2).  N: Chebyshev degree (static).
        history_weight: ``kappa`` of the norm.

    Returns:
        :class:`FTSResult`; ``jit``/``vmap``/``grad``-able in the arrays (``t_max``, ``n_times``
        and ``N`` are static).
    """
    A0, A1, tau, history_weight = _check_inputs(A0, A1, tau, history_weight)
    alpha = check_positive("alpha", alpha, shape=())
    beta = check_positive("beta", beta, shape=())
    N = check_chebyshev_degree("N", N)
    Lt = _weight_factor(weight, A0.shape[0])
    t_max = check_static_float("t_max", t_max, positive=True)
    n_times = check_int("n_times", n_times, 2)
    t_final = t_max if t_final is None else t_final
    value = concrete_value(t_final)
    if value is not None and not (value.shape == () and 0.0 <= float(value) <= t_max):
        raise ValueError(f"t_final must be a scalar in [0, t_max = {t_max}] [s]; got {value}")
    t_final = jnp.asarray(t_final, dtype=A0.dtype)
    return _fts(A0, A1, tau, alpha, beta, Lt, t_final, history_weight, t_max, int(n_times), N)


@eqx.filter_jit
def _fts(A0, A1, tau, alpha, beta, Lt, t_final, history_weight, t_max, n_times, N):
    n = A0.shape[0]
    op = _operator(A0, A1, tau, Lt, N, history_weight)
    h = t_max / (n_times - 1)
    # times h 2^-k (k = GEOMETRIC_LEVELS..1) resolve the microsecond layers of stiff loops at
    # t = 0+; their exponentials are the squarings that lead to e^{A_N h}.
    ladder = 2.0 ** -jnp.arange(GEOMETRIC_LEVELS, 0, -1, dtype=A0.dtype)
    uniform = jnp.linspace(0.0, t_max, n_times, dtype=A0.dtype)
    ts = jnp.concatenate([uniform[:1], h * ladder, uniform[1:]])

    def ladder_of(A, dt):
        Q0 = _expm1_small(A * (dt * 2.0**-GEOMETRIC_LEVELS))
        # square in the form e^X - I: (I + Q)^2 - I = 2 Q + Q^2 keeps the digits of small Q
        Q, small = jax.lax.scan(lambda Q, _: (2.0 * Q + Q @ Q, Q), Q0, None, GEOMETRIC_LEVELS)
        eye = jnp.eye(A.shape[0], dtype=A.dtype)
        return eye + Q, eye + small  # e^{A dt}; e^{A dt 2^-k}, k = GEOMETRIC_LEVELS..1

    step, small = ladder_of(op.scaled_generator, h / op.tau)
    step_ode, small_ode = ladder_of(op.ode, h)
    M = step.shape[0]

    def advance(carry, _):
        rows, ode = carry
        return (rows @ step, ode @ step_ode), (rows, ode)

    rows0 = jnp.eye(n, M, dtype=A0.dtype)
    _, (rows, odes) = jax.lax.scan(advance, (rows0, jnp.eye(n, dtype=A0.dtype)), None, n_times)
    rows = jnp.concatenate([rows[:1], small[:, :n], rows[1:]])
    odes = jnp.concatenate([odes[:1], small_ode, odes[1:]])

    def grams(r, e):
        K = op.Lt @ e @ op.Lt_inv
        return jnp.where(op.delayed, op.gram_delayed(r), K @ K.T)

    G_mats = jax.vmap(grams)(rows, odes)
    growth, vecs = jax.vmap(_top)(G_mats)
    growth = jnp.maximum(growth, jnp.finfo(A0.dtype).tiny)
    log_g = jnp.log(growth)
    level = jnp.log(beta / alpha)
    horizon = _crossing(ts, log_g, level)
    horizon_sup = _crossing(ts, log_g, level - jnp.log1p(history_weight))
    inside = ts <= t_final + 1e-12 * t_max
    margin = level - jnp.max(jnp.where(inside, log_g, -jnp.inf))
    k_cross = jnp.argmax(log_g >= level)
    k_max = jnp.argmax(jnp.where(inside, log_g, -jnp.inf))
    k = jnp.where(jnp.isfinite(horizon), k_cross, k_max)
    # maximiser: right singular vector v = K^T y / sigma of K = R^{1/2} E e^{A_N t} W^{-1/2},
    # node values W^{-1/2} v (tau = 0: phi(0) = R^{-1/2} K^T y / sigma, the rest zero)
    y = vecs[k]
    sigma = jnp.sqrt(growth[k])
    K = op.Lt @ op.right(rows[k])
    v = (K.T @ y) / sigma
    phi_delay = (v.reshape(-1, n) * op.c_inv_sqrt[:, None]) @ op.Lt_inv.T
    K0 = op.Lt @ odes[k] @ op.Lt_inv
    phi_ode = jnp.zeros((N + 1, n), A0.dtype).at[0].set(op.Lt_inv @ (K0.T @ y) / sigma)
    th = 0.5 * (np.cos(np.pi * np.arange(N + 1) / N) - 1.0)
    return FTSResult(
        horizon=horizon,
        horizon_sup=horizon_sup,
        margin=margin,
        ts=ts,
        growth=growth,
        t_worst=ts[k],
        growth_worst=growth[k],
        phi_nodes=jnp.where(op.delayed, phi_delay, phi_ode),
        s_nodes=jnp.where(op.delayed, tau, 0.0) * jnp.asarray(th, A0.dtype),
        N=N,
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
