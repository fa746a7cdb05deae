r"""Worst-case growth of eq. (21) over initial functions bounded pointwise (Definition 3).

Vector norm ``|v|_W = max_i |(W v)_i|`` (``W = diag(w)``, ``w_i = sqrt(R_ii)``: a tolerance box
per state; a full ``W`` is allowed). For ``x' = A0 x + A1 x(t - tau)`` from ``phi`` on
``[-tau, 0]``, ``x(t) = X(t) phi(0) + int_{-tau}^0 X(t - s - tau) A1 phi(s) ds`` with the
fundamental matrix ``X``, so with ``psi = W phi`` (``|psi(s)|_inf <= 1``) row ``i`` of ``W x(t)``
is largest for ``psi_j = sign`` of its kernel, and

.. math:: G(t) = \sup_{|\phi(s)|_W \le 1} |x(t)|_W = \max_i \Big[ \sum_j |(W X(t) W^{-1})_{ij}|
   + \int_{\max(0, t - \tau)}^{t} \sum_j |(W X(u) A_1 W^{-1})_{ij}|\, du \Big],

exactly: a ratio of norms (not squared). The maximiser is the row ``i*``, ``phi(0) = W^{-1}
sign((W X(t) W^{-1})_{i*,:})`` and the bang-bang history ``phi(s) = W^{-1} sign((W X(t - s -
tau) A1 W^{-1})_{i*,:})``; bounded, so the supremum over continuous histories is the same
(approach it by smoothing the switches).

**Computation.** ``X~ = W X W^-1``, the fundamental matrix of the scaled system ``(W A0 W^-1,
W A1 W^-1)``, from :mod:`jaxdelay.stability.fundamental_collocation` (Radau IIA on the graded
mesh, linear in the horizon): then the point term is ``sum_j |X~_ij|`` and the kernel
``Y = X~ W A1 W^-1``, one product per node. On each mesh interval every entry of ``Y`` is the
collocation polynomial of degree ``s`` through the interval start and the ``s`` stages.
``int |Y_ij|`` is the integral of ``|p|`` split at the roots of ``p``: a sign change between two
nodes marks a root, found by Newton from the secant (3 steps; the roots carry no gradient, since
``d/dr int |p| = 0`` there). Without a kink this is the Radau quadrature of ``Y`` (order
``2 s - 1``); kinks cost the dense output's order ``s + 1`` on their own interval only. Windows
are sums of interval integrals, no differences of running totals, so a decaying loop loses no
digits. Only the polynomials whose node values take both signs (0.4 % of them on the paper
loops) are gathered, by a prefix sum, and split. ``G`` at any ``t`` (:func:`growth_at`) takes
one collocation step from the interval start holding ``t`` on every segment
(:func:`~jaxdelay.stability.fundamental_collocation.partial_step`), at the mesh's accuracy.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability.fundamental_collocation import (
    FundamentalMatrix,
    RadauSteps,
    fundamental_matrix,
    partial_step,
    radau_iia,
)

__all__ = ["SupGrid", "growth_at", "growth_grid", "maximiser", "row_growth_at"]

#: Newton steps on a kink interval's collocation polynomial (from the secant start)
NEWTON_STEPS = 3


@functools.cache
def _polynomial_maps(s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes ``theta = (0, c_1, ..., c_s)``, the monomial coefficients ``C`` (``coef = C v``) and
    the node antiderivatives ``Q`` (``F(theta_m) = (Q v)_m``, ``F(0) = 0``) of the degree-``s``
    polynomial through values ``v`` at ``theta``."""
    c, _ = radau_iia(s)
    theta = np.concatenate([[0.0], c])
    V = np.vander(theta, increasing=True)
    C = np.linalg.inv(V)
    powers = np.arange(s + 1)
    Q = (theta[:, None] ** (powers + 1) / (powers + 1)) @ C
    return theta, C, Q


def _horner(coef: Array, x: Array) -> Array:
    """``sum_k coef[k] x^k`` with ``coef`` on axis 0."""
    acc = jnp.zeros_like(x) + coef[-1]
    for k in range(coef.shape[0] - 2, -1, -1):
        acc = acc * x + coef[k]
    return acc


def _secant_newton(coef, lo, hi, a, b):
    """Root in ``[a, b]`` of the polynomial ``coef`` (axis 0) with values ``lo``, ``hi`` at the
    ends of opposite signs: secant start, then Newton, kept inside; no gradient."""
    coef = jax.lax.stop_gradient(coef)
    s = coef.shape[0] - 1
    powers = jnp.arange(1, s + 1, dtype=coef.dtype).reshape((-1,) + (1,) * (coef.ndim - 1))
    dcoef = coef[1:] * powers
    r = a + (b - a) * lo / jnp.where(lo != hi, lo - hi, 1.0)
    for _ in range(NEWTON_STEPS):
        p, dp = _horner(coef, r), _horner(dcoef, r)
        r = jnp.clip(r - p / jnp.where(dp == 0, 1.0, dp), a, b)
    return jax.lax.stop_gradient(r)


def _roots(v: Array, s: int) -> Array:
    """Roots (in ``theta``) of the node polynomial inside each sub-interval with a sign change.

    ``v``: ``(..., s + 1, m)`` node values. Returns ``(..., s, m)``, NaN where none.
    """
    theta, C, _ = _polynomial_maps(s)
    coef = jnp.einsum("kq,...qm->k...m", jnp.asarray(C, v.dtype), v)[..., None, :]
    lo, hi = v[..., :-1, :], v[..., 1:, :]
    kink = lo * hi < 0
    a = jnp.asarray(theta[:-1], v.dtype)[:, None]
    b = jnp.asarray(theta[1:], v.dtype)[:, None]
    return jnp.where(kink, _secant_newton(coef, lo, hi, a, b), jnp.nan)


#: sign changes between values below this fraction of the batch's largest are rounding noise
#: (a decayed layer): they move the integral by less than that fraction and are not split
NOISE_LEVEL = 1e-13


def _combine(M: np.ndarray, v: Array) -> list[Array]:
    """``[sum_m M[q, m] v[m] for q]``, written out: elementwise, so that XLA fuses it with what
    follows (a ``(s, s + 1)`` by ``(s + 1, N)`` dot runs ~10x slower on the CPU)."""
    return [sum(float(M[q, m]) * v[m] for m in range(M.shape[1])) for q in range(M.shape[0])]


def _compact(flag: Array, capacity: int) -> tuple[Array, Array]:
    """Indices of the first ``capacity`` true entries of ``flag`` (``(N,)``; padded with 0) and
    their count: a prefix sum and one scatter. (``jnp.nonzero`` runs 2x slower here, and a
    log-depth ``associative_scan`` 2x faster but adds ~1 s of compile.)"""
    rank = jnp.cumsum(flag.astype(jnp.int32))
    slot = jnp.where(flag, rank - 1, capacity)
    index = jnp.arange(flag.shape[0], dtype=jnp.int32)
    picked = jnp.zeros(capacity, jnp.int32).at[slot].set(index, mode="drop")
    return picked, rank[-1]


def _abs_integrals(v: Array, s: int, capacity: int | None = None) -> tuple[Array, Array]:
    """``int_0^1 |p|`` of the node polynomials ``v`` (``(s + 1, N)``: one per column): ``(N,)``,
    and the count of polynomials with a sign change beyond ``capacity`` (integrated as if
    without; 0 normally).

    Without a sign change between two nodes the piece is ``|F(theta_{q+1}) - F(theta_q)|``;
    a piece with one is split at the root. ``capacity`` (for large ``N``): only that many
    polynomials whose nodes take both signs are gathered and split; ``None``: every one is.
    """
    theta, C, Q = _polynomial_maps(s)
    base = sum(jnp.abs(d) for d in _combine(np.diff(Q, axis=0), v))  # |F(th_q+1) - F(th_q)|
    # node-wise extremes, written out like _combine (a reduction over axis 0 is ~4x slower)
    highest = functools.reduce(jnp.maximum, list(v))
    lowest = functools.reduce(jnp.minimum, list(v))
    floor = NOISE_LEVEL * jax.lax.stop_gradient(jnp.maximum(jnp.max(highest), -jnp.min(lowest)))
    theta = jnp.asarray(theta, v.dtype)
    a, b = theta[:-1, None], theta[1:, None]

    def split(v):
        """``|F(r) - F(a)| + |F(b) - F(r)| - |F(b) - F(a)|`` at the root ``r`` of each piece
        with a sign change in ``[a, b]``, summed over the pieces (``v``: ``(s + 1, M)``)."""
        lo, hi = v[:-1], v[1:]
        kink = (lo * hi < 0) & (jnp.maximum(jnp.abs(lo), jnp.abs(hi)) > floor)
        coef = (jnp.asarray(C, v.dtype) @ v)[:, None, :]  # (s + 1, 1, M)
        F = jnp.asarray(Q, v.dtype) @ v
        r = _secant_newton(coef, lo, hi, a, b)
        powers = jnp.arange(1, s + 2, dtype=v.dtype)[:, None, None]
        F_r = _horner(jnp.concatenate([jnp.zeros_like(coef[:1]), coef / powers]), r)
        extra = jnp.abs(F_r - F[:-1]) + jnp.abs(F[1:] - F_r) - jnp.abs(F[1:] - F[:-1])
        return jnp.sum(jnp.where(kink, extra, 0.0), axis=0)

    if capacity is None:
        return base + split(v), jnp.asarray(0)
    # a superset of the polynomials with a sign change beyond the floor: both signs present
    both = (highest > floor) & (lowest < -floor)
    picked, count = _compact(both, capacity)
    extra = jnp.where(jnp.arange(capacity) < count, split(v[:, picked]), 0.0)
    return base.at[picked].add(extra), jnp.maximum(count - capacity, 0)


def _node_values(start: Array, stages: Array) -> Array:
    """``(s + 1, ..., n, n)``, node-major: the interval starts ``(..., n, n)``, then the stages
    ``(..., s, n, n)``."""
    return jnp.concatenate([start[None], jnp.moveaxis(stages, -3, 0)])


def _mesh_nodes(start: Array, stages: Array) -> Array:
    """``(s + 1, P, n, n)``: a segment's interval starts ``(P, n, n)`` and stages ``(s, P, n, n)``
    (:class:`FundamentalMatrix` is node-major already)."""
    return jnp.concatenate([start[None], stages])


def _sum_rows(Y: Array, widths: Array, s: int, capacity: int | None = None):
    """``int sum_j |Y_ij|`` over intervals: ``Y`` ``(s + 1, B, n, n)`` at the nodes, ``widths``
    ``(B,)``; returns ``(B, n)`` and the unresolved sign changes (``capacity``: default all)."""
    _, batch, n, _ = Y.shape
    per_entry, dropped = _abs_integrals(Y.reshape(s + 1, -1), s, capacity)
    return jnp.sum(per_entry.reshape(batch, n, n), axis=-1) * widths[:, None], dropped


class SupGrid(eqx.Module):
    """``G`` on the mesh grid (``ts``, ``growth``: ``(K P + 1,)``; ``rows``: ``(K P + 1, n)``),
    with what it came from: the fundamental matrix ``fm`` of the **scaled** system ``W X W^-1``
    (``A0 = W A0 W^-1``, ``A1 = W A1 W^-1`` here, so that ``|.|_W`` is the max norm), the
    interval integrals (``(K, P, n)``), ``W^-1``, and the count of sign changes left unsplit
    (beyond the per-segment capacity; 0 normally)."""

    ts: Array
    growth: Array
    rows: Array
    fm: FundamentalMatrix
    interval_integrals: Array
    unresolved_kinks: Array
    A0: Array
    A1: Array
    W_inv: Array


#: polynomials with a sign change split per segment, as a fraction of its intervals x entries
#: (the paper loops have 0.4 %)
KINK_CAPACITY = 1 / 16


def growth_grid(A0, A1, tau, W, method: RadauSteps) -> SupGrid:
    """``G`` on the mesh grid of ``[0, K tau]`` (``tau > 0``); see the module docstring.

    The grid is every interval start ``k tau + o_g`` and the end ``K tau`` (flattened: ``(K P +
    1,)``). Each segment is reduced to its rows (point values and interval integrals) inside
    the collocation loop. ``X`` is computed for the scaled system ``W X W^-1`` (eq. (21) with
    ``W A0 W^-1``, ``W A1 W^-1``), whose point term is ``sum_j |X_ij|`` and whose kernel is
    ``X A1``: one product per node.
    """
    s, n = method.stages, A0.shape[0]
    W_inv = jnp.linalg.inv(W)
    A0, A1 = W @ A0 @ W_inv, W @ A1 @ W_inv
    widths = jnp.asarray(method.widths(), A0.dtype) * tau
    P = widths.shape[0]
    capacity = max(64, int(P * n * n * KINK_CAPACITY))

    def reduce(start, stages):
        point = jnp.sum(jnp.abs(start), axis=-1)  # (P, n)
        I, dropped = _sum_rows(_mesh_nodes(start, stages) @ A1, widths, s, capacity)
        return point, I, dropped

    fm, (point, I, dropped) = fundamental_matrix(A0, A1, tau, method, reduce)
    own = jnp.cumsum(I, axis=1) - I  # [k tau, k tau + o_g)
    remaining = jnp.cumsum(I[:, ::-1], axis=1)[:, ::-1]  # [k tau + o_g, (k + 1) tau)
    previous = jnp.concatenate([jnp.zeros_like(remaining[:1]), remaining[:-1]])
    K = fm.start.shape[0]
    end = jnp.sum(jnp.abs(fm.end), axis=-1) + remaining[-1, 0]
    rows = jnp.concatenate([(point + own + previous).reshape(-1, n), end[None]])
    ts = jnp.arange(K, dtype=A0.dtype)[:, None] * tau + fm.offsets[None, :]
    ts = jnp.append(ts.reshape(-1), K * tau)
    return SupGrid(ts, jnp.max(rows, axis=-1), rows, fm, I, jnp.sum(dropped), A0, A1, W_inv)


def _locate(t, tau, fm: FundamentalMatrix, K: int):
    """Segment ``k``, interval ``g`` and the offset ``delta`` into it of ``t`` (``K tau`` is the
    end of the last interval)."""
    k = jnp.clip(jnp.floor(t / tau).astype(int), 0, K - 1)
    o = jnp.clip(t - k * tau, 0.0, tau)
    P = fm.offsets.shape[0]
    g = jnp.clip(jnp.searchsorted(fm.offsets, o, side="right") - 1, 0, P - 1)
    return k, g, o - fm.offsets[g]


def row_growth_at(tau, t, grid: SupGrid, method: RadauSteps):
    """Per-row growth ``g_i(t)`` (``(n,)``; ``G = max_i g_i``) at one time ``0 <= t <= K tau``,
    with the :class:`PartialStep` (of the scaled system) it took."""
    s, K = method.stages, method.segments
    fm, A1 = grid.fm, grid.A1
    k, g, delta = _locate(t, tau, fm, K)
    step = partial_step(grid.A0, A1, fm, g, delta, s)
    partial, _ = _sum_rows(
        _node_values(step.start, step.stages) @ A1, delta * jnp.ones(K, A1.dtype), s
    )
    I = grid.interval_integrals
    P = fm.offsets.shape[0]
    before = (jnp.arange(P) < g)[:, None]
    own = jnp.sum(jnp.where(before, I[k], 0.0), axis=0) + partial[k]
    km1 = jnp.maximum(k - 1, 0)
    prev = jnp.sum(jnp.where(~before, I[km1], 0.0), axis=0) - partial[km1]
    point = jnp.sum(jnp.abs(step.stages[k, -1]), axis=-1)
    return point + own + jnp.where(k > 0, prev, 0.0), step


def growth_at(tau, ts, grid: SupGrid, method: RadauSteps) -> Array:
    """``G`` at times ``ts`` (``(T,)``); NaN at times the segments do not reach."""
    K = method.segments

    def one(t):
        rows, _ = row_growth_at(tau, t, grid, method)
        return jnp.where((t >= 0) & (t <= K * tau * (1 + 1e-12)), jnp.max(rows), jnp.nan)

    return jax.vmap(one)(jnp.asarray(ts, grid.A1.dtype))


def maximiser(tau, t, grid: SupGrid, method: RadauSteps, rows, step):
    """``(row i*, phi(0), s_nodes, phi_nodes)`` of the worst initial function at time ``t``
    (``rows``, ``step``: :func:`row_growth_at` there).

    The history is piecewise constant (bang-bang); ``s_nodes`` ascend on ``[-tau, 0]`` and come
    in pairs at every switch (a repeated ``s`` is a jump), so linear interpolation between the
    nodes reproduces it. ``|phi(s)|_W = 1`` wherever the kernel is non-zero; 0 where ``t - s -
    tau < 0`` (``X = 0`` there, any value is as good).
    """
    s, K = method.stages, method.segments
    fm, A1, W_inv = grid.fm, grid.A1, grid.W_inv
    n = A1.shape[0]
    rows, step = jax.lax.stop_gradient((rows, step))
    row = jnp.argmax(rows)
    k, g, delta = _locate(t, tau, fm, K)
    phi_zero = W_inv @ jnp.sign(step.stages[k, -1][row])

    theta, _, _ = _polynomial_maps(s)
    theta = jnp.asarray(theta, A1.dtype)
    P = fm.offsets.shape[0]
    km1 = jnp.maximum(k - 1, 0)
    # pieces in u (the kernel's time) ascending: segment k - 1 (all intervals), segment k (all),
    # the partial step [k tau + o_g, t]; masked pieces collapse onto the window's edges
    vals = jnp.concatenate(
        [
            _mesh_nodes(fm.start[km1], fm.stages[km1]),
            _mesh_nodes(fm.start[k], fm.stages[k]),
            _node_values(step.start[k], step.stages[k])[:, None],
        ],
        axis=1,
    )  # (s + 1, 2P + 1, n, n)
    y = jnp.moveaxis((vals @ A1)[..., row, :], 0, 1)  # (2P + 1, s + 1, n)
    starts = jnp.concatenate(
        [km1 * tau + fm.offsets, k * tau + fm.offsets, (k * tau + fm.offsets[g])[None]]
    )
    widths = jnp.concatenate([fm.widths, fm.widths, delta[None]])
    u = starts[:, None] + theta[None, :] * widths[:, None]  # (2P + 1, s + 1)
    lo = jnp.maximum(t - tau, 0.0)
    piece = jnp.arange(2 * P + 1)
    in_prev = (piece < P) & (k > 0) & (piece >= g)
    in_own = (piece >= P) & (piece < 2 * P) & (piece - P < g)
    valid = in_prev | in_own | (piece == 2 * P)
    # masked pieces of segment k - 1 sit at the window start, of segment k at the partial start
    park = jnp.where(piece < P, lo, k * tau + fm.offsets[g])
    u = jnp.where(valid[:, None], jnp.clip(u, lo, t), park[:, None])

    r = _roots(y, s)  # (2P + 1, s, n) in theta
    r_u = starts[:, None, None] + r * widths[:, None, None]
    a, b = u[:, :-1], u[:, 1:]  # sub-interval ends, clipped: (2P + 1, s)
    inside = (r_u > a[..., None]) & (r_u < b[..., None])
    cuts = jnp.sort(jnp.where(inside, r_u, b[..., None]), axis=-1)  # (2P + 1, s, n)
    edges = jnp.concatenate([a[..., None], cuts, b[..., None]], axis=-1)  # n + 2 breakpoints
    mid = 0.5 * (edges[..., :-1] + edges[..., 1:])  # (2P + 1, s, n + 1)
    va, vb = y[:, :-1, :], y[:, 1:, :]  # (2P + 1, s, n)
    sa = jnp.where(va != 0, jnp.sign(va), jnp.sign(vb))
    sb = jnp.where(vb != 0, jnp.sign(vb), jnp.sign(va))
    after = ~jnp.isnan(r_u[..., None, :]) & (mid[..., :, None] > r_u[..., None, :])
    value = jnp.where(after, sb[..., None, :], sa[..., None, :])  # (2P + 1, s, n + 1, n)
    value = jnp.where(valid[:, None, None, None], value, 0.0)
    # two nodes per piece, u ascending -> s = t - tau - u descending
    u_nodes = jnp.stack([edges[..., :-1], edges[..., 1:]], axis=-1).reshape(-1)
    v_nodes = jnp.stack([value, value], axis=-2).reshape(-1, n)
    # masked pieces sit at zero width on the window's edges: give them a neighbour's value
    live = jnp.broadcast_to(valid[:, None, None, None], value.shape[:-1] + (2,)).reshape(-1)
    v_nodes = v_nodes[_nearest_live(live)]
    s_nodes = jax.lax.cummax((t - tau - u_nodes)[::-1])  # ascending, rounding included
    phi_nodes = (v_nodes @ W_inv.T)[::-1]
    # the rest of [-tau, 0]: where u < 0 (t < tau) the history does not act
    s_end = t - tau - lo
    tail = jnp.where(k > 0, phi_nodes[-1], 0.0)
    s_nodes = jnp.concatenate([s_nodes, jnp.stack([s_end, 0.0])])
    phi_nodes = jnp.concatenate([phi_nodes, jnp.stack([tail, tail])])
    return row, phi_zero, s_nodes, phi_nodes


def _nearest_live(live: Array) -> Array:
    """Index of the last live entry at or before each position (the first live one where none
    is before)."""
    idx = jnp.arange(live.shape[0])
    before = jax.lax.cummax(jnp.where(live, idx, -1))
    first = jnp.argmax(live)
    return jnp.where(before >= 0, before, first)
