r"""Worst-case growth of eq. (21) in the M2 norm from the collocated fundamental matrix.

The Gramian form of :mod:`jaxdelay.stability.fundamental_gramian`,

.. math:: G(t) = \lambda_{max}\Big( V V^T + \tfrac{\tau}{\kappa}
   \int_{\max(0, t - \tau)}^{t} Y(u) Y(u)^T du \Big), \qquad
   V = L^T X(t) L^{-T}, \quad Y = L^T X(u) A_1 L^{-T},

(``R = L L^T``, ``kappa`` the history weight), with ``X`` from the Radau IIA collocation of
:mod:`jaxdelay.stability.fundamental_collocation` instead of the stacked block-Toeplitz
exponential: the cost is **linear in the horizon** (the exponential's is ``(t_max / tau)^2``).
The system is scaled once, ``(L^T A0 L^{-T}, L^T A1 L^{-T})``, so ``V`` is the scaled ``X`` and
``Y = X A1`` (one product per node). On each mesh interval ``[o, o + w]`` the window integral
is the Radau quadrature on the collocation stages, ``w sum_i b_i Y(o + c_i w) Y(o + c_i w)^T``
(exact to degree ``2 s - 1``, the order of ``X`` at the mesh points), and windows are sums of
whole interval integrals, as in :mod:`jaxdelay.stability.sup_growth`. ``G`` at any ``t``
(:func:`growth_at`) takes one collocation step from the interval start holding ``t`` on every
segment. The maximiser: with ``y`` the top eigenvector of the Gramian and ``sigma^2 = G``,
``phi(0) = L^{-T} V^T y / sigma`` and ``phi(s) = (tau / kappa) L^{-T} Y(t - s - tau)^T y /
sigma``, continuous, returned at the window's collocation nodes.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.stability.fundamental_collocation import (
    FundamentalMatrix,
    RadauSteps,
    fundamental_matrix,
    partial_step,
    radau_iia,
)

__all__ = ["M2Grid", "gram_at", "growth_at", "growth_grid", "maximiser"]


class M2Grid(eqx.Module):
    """``G`` on the mesh grid (``ts``, ``growth``: ``(K P + 1,)``) with what it came from: the
    fundamental matrix ``fm`` of the **scaled** system (``A0``, ``A1`` scaled here), the interval
    integrals ``int Y Y^T`` (``(K, P, n, n)``) and ``L^{-T}``."""

    ts: Array
    growth: Array
    fm: FundamentalMatrix
    interval_integrals: Array
    A0: Array
    A1: Array
    Lt_inv: Array


def _stage_gram(Y: Array, widths: Array, s: int) -> Array:
    """``w sum_i b_i Y_i Y_i^T`` for stages ``Y`` ``(s, B, n, n)`` and widths ``(B,)``."""
    _, A = radau_iia(s)
    b = jnp.asarray(A[-1], Y.dtype)  # Radau IIA is stiffly accurate: b is A's last row
    return jnp.einsum("q,qpab,qpcb->pac", b, Y, Y) * widths[:, None, None]


def _gram(V: Array, window: Array, tau, history_weight) -> Array:
    gram = V @ jnp.swapaxes(V, -1, -2) + (tau / history_weight) * window
    return 0.5 * (gram + jnp.swapaxes(gram, -1, -2))


def growth_grid(A0, A1, tau, Lt, history_weight, method: RadauSteps) -> M2Grid:
    """``G`` on the mesh grid of ``[0, K tau]`` (``tau > 0``): every interval start ``k tau +
    o_g`` and the end ``K tau``; see the module docstring."""
    s, n = method.stages, A0.shape[0]
    Lt_inv = jnp.linalg.inv(Lt)
    A0, A1 = Lt @ A0 @ Lt_inv, Lt @ A1 @ Lt_inv
    widths = jnp.asarray(method.widths(), A0.dtype) * tau

    def reduce(start, stages):
        return _stage_gram(stages @ A1, widths, s)

    fm, parts = fundamental_matrix(A0, A1, tau, method, reduce)  # parts: (K, P, n, n)
    own = jnp.cumsum(parts, axis=1) - parts  # [k tau, k tau + o_g)
    remaining = jnp.cumsum(parts[:, ::-1], axis=1)[:, ::-1]  # [k tau + o_g, (k + 1) tau)
    previous = jnp.concatenate([jnp.zeros_like(remaining[:1]), remaining[:-1]])
    K = fm.start.shape[0]
    V = jnp.concatenate([fm.start.reshape(-1, n, n), fm.end[None]])
    window = jnp.concatenate([(own + previous).reshape(-1, n, n), remaining[-1, :1]])
    # one eigvalsh at a time (the batched LAPACK kernel can deadlock XLA:CPU's pool; see
    # fundamental_collocation.fundamental_matrix)
    growth = jax.lax.map(
        lambda g: jnp.linalg.eigvalsh(g)[-1], _gram(V, window, tau, history_weight)
    )
    ts = jnp.arange(K, dtype=A0.dtype)[:, None] * tau + fm.offsets[None, :]
    ts = jnp.append(ts.reshape(-1), K * tau)
    return M2Grid(ts, growth, fm, parts, A0, A1, Lt_inv)


def _locate(t, tau, fm: FundamentalMatrix, K: int):
    k = jnp.clip(jnp.floor(t / tau).astype(int), 0, K - 1)
    o = jnp.clip(t - k * tau, 0.0, tau)
    P = fm.offsets.shape[0]
    g = jnp.clip(jnp.searchsorted(fm.offsets, o, side="right") - 1, 0, P - 1)
    return k, g, o - fm.offsets[g]


def gram_at(tau, t, grid: M2Grid, method: RadauSteps, history_weight):
    """The Gramian (``(n, n)``; ``G`` is its top eigenvalue) at one ``0 <= t <= K tau``, with
    ``V`` there and the :class:`PartialStep` it took."""
    s, K = method.stages, method.segments
    fm, A1 = grid.fm, grid.A1
    k, g, delta = _locate(t, tau, fm, K)
    step = partial_step(grid.A0, A1, fm, g, delta, s)
    partial = _stage_gram(jnp.swapaxes(step.stages @ A1, 0, 1), delta * jnp.ones(K, A1.dtype), s)
    I = grid.interval_integrals
    P = fm.offsets.shape[0]
    before = (jnp.arange(P) < g)[:, None, None]
    own = jnp.sum(jnp.where(before, I[k], 0.0), axis=0) + partial[k]
    km1 = jnp.maximum(k - 1, 0)
    prev = jnp.sum(jnp.where(~before, I[km1], 0.0), axis=0) - partial[km1]
    V = step.stages[k, -1]
    window = own + jnp.where(k > 0, prev, 0.0)
    return _gram(V, window, tau, history_weight), V, step


def growth_at(tau, ts, grid: M2Grid, method: RadauSteps, history_weight) -> Array:
    """``G`` at times ``ts`` (``(T,)``); NaN at times the segments do not reach."""
    K = method.segments

    def one(t):
        gram, _, _ = gram_at(tau, t, grid, method, history_weight)
        inside = (t >= 0) & (t <= K * tau * (1 + 1e-12))
        return jnp.where(inside, jnp.linalg.eigvalsh(gram)[-1], jnp.nan)

    return jax.vmap(one)(jnp.asarray(ts, grid.A1.dtype))


def maximiser(tau, t, grid: M2Grid, method: RadauSteps, history_weight, gram, V, step):
    """``(phi(0), s_nodes, phi_nodes)`` of the worst initial function at ``t`` (``gram``, ``V``,
    ``step``: :func:`gram_at` there); ``||phi||_M2 = 1`` up to the quadrature.

    The history is continuous: its values at the collocation nodes of the window (segment
    ``k - 1`` from ``t - tau``, segment ``k`` up to ``t``), ``s_nodes`` ascending on ``[-tau,
    0]`` (non-strictly); linear interpolation between them is the natural reading. Where ``t -
    s - tau < 0`` (``X = 0`` there) it is 0.
    """
    s, K = method.stages, method.segments
    fm, A1, Lt_inv = grid.fm, grid.A1, grid.Lt_inv
    n = A1.shape[0]
    gram, V, step = jax.lax.stop_gradient((gram, V, step))
    lam, vec = jnp.linalg.eigh(gram)
    y, sigma = vec[:, -1], jnp.sqrt(lam[-1])
    phi_zero = Lt_inv @ V.T @ y / sigma
    k, g, delta = _locate(t, tau, fm, K)
    km1 = jnp.maximum(k - 1, 0)
    c, _ = radau_iia(s)
    theta = jnp.concatenate([jnp.zeros(1, A1.dtype), jnp.asarray(c, A1.dtype)])
    P = fm.offsets.shape[0]

    def nodes(start, stages):  # (P, n, n), (s, P, n, n) -> (P, s + 1, n, n)
        return jnp.moveaxis(jnp.concatenate([start[None], stages]), 0, 1)

    vals = jnp.concatenate(
        [
            nodes(fm.start[km1], fm.stages[km1]),
            nodes(fm.start[k], fm.stages[k]),
            jnp.concatenate([step.start[k][None], step.stages[k]])[None],
        ]
    )  # (2P + 1, s + 1, n, n), u ascending
    starts = jnp.concatenate(
        [km1 * tau + fm.offsets, k * tau + fm.offsets, (k * tau + fm.offsets[g])[None]]
    )
    widths = jnp.concatenate([fm.widths, fm.widths, delta[None]])
    u = (starts[:, None] + theta[None, :] * widths[:, None]).reshape(-1)
    piece = jnp.repeat(jnp.arange(2 * P + 1), s + 1)
    lo = jnp.maximum(t - tau, 0.0)
    live = ((piece < P) & (k > 0) & (u >= lo)) | ((piece >= P) & (piece < P + g)) | (piece == 2 * P)
    kernel = (vals @ A1).reshape(-1, n, n)  # Y(u) at every node
    phi = (tau / history_weight) * (kernel.transpose(0, 2, 1) @ y) @ Lt_inv.T / sigma
    # dead nodes take the nearest live value before them (the first live one at the start)
    idx = jnp.arange(u.shape[0])
    before = jax.lax.cummax(jnp.where(live, idx, -1))
    source = jnp.where(before >= 0, before, jnp.argmax(live))
    u = jnp.clip(jnp.where(live, u, u[source]), lo, t)
    phi = phi[source]
    s_nodes = jax.lax.cummax((t - tau - u)[::-1])  # ascending, rounding included
    phi_nodes = phi[::-1]
    s_end = t - tau - lo  # (t - tau, 0]: u < 0 before t = tau, where the history does not act
    tail = jnp.where(k > 0, phi_nodes[-1], 0.0)
    s_nodes = jnp.concatenate([s_nodes, jnp.stack([s_end, 0.0])])
    phi_nodes = jnp.concatenate([phi_nodes, jnp.stack([tail, tail])])
    return phi_zero, s_nodes, phi_nodes
