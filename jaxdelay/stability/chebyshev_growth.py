r"""Worst-case growth of eq. (21) from the pseudospectral generator (Chebyshev collocation).

The generator of the solution semigroup is discretised as in :mod:`jaxdelay.stability.spectrum`
(Chebyshev collocation at ``N + 1`` extremal nodes ``s_j = tau th_j``, ``th_0 = 0``,
``th_N = -1``; :func:`~jaxdelay.stability.spectrum.generator_matrix`, reused). With ``A_N`` the
generator in real time and ``u = (phi(s_0), ..., phi(s_N))`` the node values,
``x(t) ~ E e^{A_N t} u`` (``E`` picks node 0). The M2 norm is discretised with Clenshaw-Curtis
weights ``w_j`` (``sum w_j = 1``, exact for polynomials of degree ``N``):
``||phi||^2 ~ u^T W u`` with ``W = diag(1 + kappa w_0, kappa w_1, ..., kappa w_N) (x) R``, so

.. math:: G_N(t) = \| R^{1/2} E\, e^{A_N t}\, W^{-1/2} \|_2^2,

the largest eigenvalue of an ``n x n`` Gram matrix; its top right singular vector gives the
maximising initial function (node values ``W^{-1/2} v``, a polynomial of degree ``N``). The grid
is uniform of step ``h`` plus the times ``h 2^-k``, ``k = 1..40``: ``e^{A_N h 2^-40} - I`` by
Taylor series, squared 40 times in the form ``(I + Q)^2 - I = 2 Q + Q^2``.

**Where it converges and where not.** The discrete space holds polynomial histories of degree
``N``; ``G_N(0) = 1 / (1 + kappa w_0)``. Worst-case histories of the exact problem are
discontinuous, so ``G_N -> G`` algebraically (about ``1 / N`` on a scalar DDE, ``1 / N^2`` on the
eq. (19) loop). Where a stiff row sees the delayed state (``|a| tau >> N^2``) the worst case is a
history spike of width ``1 / |a|`` that no degree-``N`` polynomial forms, and its echoes at
every ``k tau``: ``G_N`` then grows with ``N`` at every time and is not converged (measured on
the learned PD loop: ``G_N(1 s)`` doubles with ``N`` from 24 to 96). The method of steps of
:mod:`jaxdelay.stability.fundamental_gramian` has no such limit; this discretisation stays as
the cheap alternative for non-stiff loops and for comparison.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability.spectrum import generator_matrix
from jaxdelay.validate import check_chebyshev_degree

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


def ode_propagator(A: Array, t: Array, Lt: Array, Lt_inv: Array) -> Array:
    """``K = L e^{A t} L^{-1}``: the tau = 0 limit (``A = A0 + A1``) of the map phi -> x(t)."""
    return Lt @ _expm(A * t) @ Lt_inv


def ode_gram(A: Array, t: Array, Lt: Array, Lt_inv: Array) -> Array:
    """``K K^T`` (:func:`ode_propagator`), whose top eigenvalue is the M2 ``G(t)``."""
    K = ode_propagator(A, t, Lt, Lt_inv)
    return K @ K.T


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
        return ode_gram(self.ode, t, self.Lt, self.Lt_inv)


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


def growth_at(A0, A1, tau, ts, Lt, N, history_weight) -> Array:
    """``G_N`` at the times ``ts`` (one ``expm`` each; ``tau = 0`` gives the ODE value)."""
    op = _operator(A0, A1, tau, Lt, N, history_weight)
    n = A0.shape[0]

    def one(t):
        rows = _expm(op.scaled_generator * (t / op.tau))[:n]
        g_delay = _top(op.gram_delayed(rows))[0]
        g_ode = _top(op.gram_ode(t))[0]
        return jnp.where(op.delayed, g_delay, g_ode)

    return jax.vmap(one)(ts)


class ChebyshevGrid(eqx.Module):
    """``G_N`` on the grid ``0, h 2^-40 .. h 2^-1, h, 2 h, .., t_max``; maximiser parts."""

    ts: Array  # (K,) [s]
    growth: Array  # (K,)
    vecs: Array  # (K, n) top eigenvectors
    rows: Array  # (K, n, M) E e^{A_N t}
    odes: Array  # (K, n, n) e^{(A0 + A1) t} (tau = 0)
    op: _Operator


def growth_grid(A0, A1, tau, Lt, history_weight, t_max, n_times, N) -> ChebyshevGrid:
    """``G_N`` on ``[0, t_max]`` from one exponential per grid level (see the module docstring)."""
    N = check_chebyshev_degree("N", N)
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

    growth, vecs = jax.vmap(_top)(jax.vmap(grams)(rows, odes))
    return ChebyshevGrid(ts, growth, vecs, rows, odes, op)


def maximiser(grid: ChebyshevGrid, k) -> tuple[Array, Array, Array]:
    """``(phi(0), s_nodes, phi_nodes)`` of the maximiser at grid index ``k`` (``s`` ascending).

    The right singular vector ``v = K^T y / sigma`` of ``K = R^{1/2} E e^{A_N t} W^{-1/2}`` gives
    the node values ``W^{-1/2} v``; for ``tau = 0`` only ``phi(0)`` is non-zero.
    """
    op = grid.op
    n = op.Lt.shape[0]
    N = op.c_inv_sqrt.shape[0] - 1
    y = grid.vecs[k]
    sigma = jnp.sqrt(grid.growth[k])
    K = op.Lt @ op.right(grid.rows[k])
    v = (K.T @ y) / sigma
    phi_delay = (v.reshape(-1, n) * op.c_inv_sqrt[:, None]) @ op.Lt_inv.T
    K0 = op.Lt @ grid.odes[k] @ op.Lt_inv
    phi_ode = jnp.zeros((N + 1, n), y.dtype).at[0].set(op.Lt_inv @ (K0.T @ y) / sigma)
    phi = jnp.where(op.delayed, phi_delay, phi_ode)[::-1]
    th = 0.5 * (np.cos(np.pi * np.arange(N + 1) / N) - 1.0)[::-1]
    s_nodes = jnp.where(op.delayed, op.tau, 0.0) * jnp.asarray(th, y.dtype)
    return phi[-1], s_nodes, phi
