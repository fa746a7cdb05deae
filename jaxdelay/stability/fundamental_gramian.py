r"""Worst-case growth of eq. (21) from the fundamental matrix, by the method of steps.

For ``x' = A0 x(t) + A1 x(t - tau)`` the solution from an initial function ``phi`` is
(variation of constants)

.. math:: x(t) = X(t)\, \phi(0) + \int_{-\tau}^0 X(t - s - \tau) A_1 \phi(s)\, ds,

with the fundamental matrix ``X`` (``X' = A0 X + A1 X(t - tau)``, ``X(0) = I``, ``X = 0`` before
0). In the M2 norm ``||phi||^2 = |phi(0)|_R^2 + (kappa / tau) int |phi|_R^2`` the adjoint of
``phi -> x(t)`` gives the worst-case growth in closed form,

.. math:: G(t) = \lambda_{max}\Big( L \big[ X R^{-1} X^T + \tfrac{\tau}{\kappa}
   \int_{\max(0, t - \tau)}^{t} X(u) A_1 R^{-1} A_1^T X(u)^T du \big] L^T \Big),
   \qquad R = L^T L,

an ``n x n`` eigenvalue problem: no discretisation of the initial function, so nothing to
converge in a degree ``N``. What remains is computing ``X`` and the window integral.

**X exactly.** On segment ``k`` (``u = k tau + s``, ``0 <= s <= tau``) write ``X_k(s)``. The
stacked ``Z(s) = (X_0(s), ..., X_K(s))`` solves ``Z' = M Z`` with the block lower-bidiagonal
``M = I (x) A0 + shift (x) A1``, so ``Z(s) = e^{M s} Z(0)`` and ``Z(0) = (I, X(tau), X(2 tau),
...)`` follows segment by segment (``X(k tau) = X_{k-1}(tau)``). ``e^{M s}`` is block lower
Toeplitz: it is held as its first block column (``(K + 1, n, n)``) and products of such
matrices are block convolutions. It is built by a Taylor series at ``s 2^-levels`` and
squaring in the form ``(I + D)^2 - I = 2 D + D^2`` (which keeps the digits of a small ``D``),
which also yields ``e^{M s 2^-l}`` for every level ``l`` on the way.

**The window integral.** ``X`` is smooth on each open segment except for boundary layers of
width ``~1 / |a|`` after each ``k tau`` (a stiff row ``a ~ -4e7 1/s`` answering the jump of
``X`` at 0 and its echoes). Each segment is therefore meshed geometrically towards its start
(offsets ``h 2^-l``, ``l = 1..layer_levels``; ``h = tau / steps_per_delay``) and uniformly after
``h``, the same mesh on every segment, and each mesh interval is integrated by Gauss-Legendre
(``gauss_points``); the node values are ``e^{M c w} Z(o)`` exactly. The quadrature error is the
only discretisation error; it falls like ``w^(2 p)`` and is checked by refinement in the tests.

Cost: one block convolution is ``(K + 1)^2 n^3`` flops with ``K = ceil(t_max / tau)`` segments;
a grid evaluation takes about ``(p + 1)(levels + m) + (p + 1) levels_total`` of them.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.validate import concrete_value

__all__ = ["GrowthGrid", "MethodOfSteps", "check_scale", "growth_at", "growth_grid", "maximiser"]

#: the Taylor series of ``e^{M delta}`` starts ``TAYLOR_MARGIN`` halvings below the finest mesh
#: offset, so that ``||M delta||_1 <= 1`` for ``||A0|| + ||A1|| <= 2^TAYLOR_MARGIN / offset``
TAYLOR_MARGIN = 10
TAYLOR_TERMS = 16


class MethodOfSteps(eqx.Module):
    """Settings of the fundamental-matrix computation of ``G`` (all static).

    Attributes:
        steps_per_delay: uniform mesh intervals per delay (a power of two, ``h = tau / m``).
        layer_levels: geometric mesh levels ``h 2^-l`` at each segment start (the boundary
            layers of stiff rows; also the grid of :func:`growth_grid` near ``t = 0``).
        gauss_points: Gauss-Legendre points per mesh interval.
        segments: delays ``K`` spanned (``None``: ``ceil(t_max / tau)``, needs a concrete
            ``tau``); cost grows like ``K^2``.
    """

    steps_per_delay: int = eqx.field(static=True, default=32)
    layer_levels: int = eqx.field(static=True, default=48)
    gauss_points: int = eqx.field(static=True, default=6)
    segments: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        m = self.steps_per_delay
        if isinstance(m, bool) or not isinstance(m, int) or m < 1 or m & (m - 1):
            raise ValueError(f"steps_per_delay must be a power of two >= 1; got {m!r}")
        for name, low, high in (("layer_levels", 1, 200), ("gauss_points", 1, 12)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValueError(f"{name} must be an integer in [{low}, {high}]; got {v!r}")
        s = self.segments
        if s is not None and (isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= 400):
            raise ValueError(f"segments must be None or an integer in [1, 400]; got {s!r}")

    @property
    def log2_steps(self) -> int:
        return int(self.steps_per_delay).bit_length() - 1

    @property
    def total_levels(self) -> int:
        """Halvings from ``tau`` to the Taylor start of every ladder."""
        return self.log2_steps + self.layer_levels + TAYLOR_MARGIN

    def offsets(self) -> np.ndarray:
        """Mesh offsets in a segment, in units of ``tau``: 0, the geometric levels, then ``i h``."""
        m, r, L = self.steps_per_delay, self.log2_steps, self.layer_levels
        geometric = 2.0 ** -np.arange(r + L, r, -1)
        return np.concatenate([[0.0], geometric, np.arange(1, m) / m])

    def refined(self) -> MethodOfSteps:
        """Twice the uniform steps and two more Gauss points (the refinement check)."""
        return MethodOfSteps(
            2 * self.steps_per_delay, self.layer_levels, self.gauss_points + 2, self.segments
        )


def check_scale(A0, A1, tau, method: MethodOfSteps) -> None:
    """Refuse (when the values are known) systems too stiff for the Taylor start of the ladders:
    ``(||A0||_1 + ||A1||_1) tau 2^-total_levels <= 1``."""
    values = [None if v is None else concrete_value(v) for v in (A0, A1, tau)]
    if any(v is None for v in values):
        return
    a0, a1, t = values
    norm = np.abs(a0).sum(axis=0).max() + np.abs(a1).sum(axis=0).max()
    limit = 2.0**method.total_levels / max(float(t), 1e-300)
    if not norm <= limit:
        raise ValueError(
            f"||A0||_1 + ||A1||_1 = {norm:.3g} 1/s exceeds {limit:.3g} 1/s, the range of "
            f"MethodOfSteps(layer_levels={method.layer_levels}) at tau = {float(t)} s: raise "
            "layer_levels"
        )


def _toeplitz_index(J: int):
    idx = np.arange(J)[:, None] - np.arange(J)[None, :]
    return np.clip(idx, 0, None), idx >= 0


def _conv(A: Array, B: Array) -> Array:
    """First block column of ``T(A) T(B)``: ``C[j] = sum_{i <= j} A[i] @ B[j - i]``."""
    idx, mask = _toeplitz_index(A.shape[0])
    Bs = jnp.where(mask[:, :, None, None], B[idx], 0.0)  # Bs[j, i] = B[j - i]
    return jnp.einsum("iab,jibc->jac", A, Bs)


def _generator_times(A0: Array, A1: Array, B: Array) -> Array:
    """``M B`` for the lifted generator ``M``: ``A0 B[j] + A1 B[j - 1]``."""
    shifted = jnp.concatenate([jnp.zeros_like(B[:1]), B[:-1]])
    return A0 @ B + A1 @ shifted


def _ladder(A0: Array, A1: Array, delta0: Array, J: int, squarings: int) -> Array:
    """``e^{M delta0 2^l} - I`` for ``l = 0..squarings``: ``(squarings + 1, J, n, n)``."""
    n = A0.shape[0]
    eye = jnp.zeros((J, n, n), A0.dtype).at[0].set(jnp.eye(n, dtype=A0.dtype))

    def horner(i, acc):  # Taylor-Horner, k = TAYLOR_TERMS .. 2 (a loop keeps the compile small)
        return eye + _generator_times(A0, A1, acc) * (delta0 / (TAYLOR_TERMS - i))

    acc = jax.lax.fori_loop(0, TAYLOR_TERMS - 1, horner, eye)
    D0 = _generator_times(A0, A1, acc) * delta0

    def square(D, _):
        nxt = 2.0 * D + _conv(D, D)
        return nxt, nxt

    _, rest = jax.lax.scan(square, D0, None, squarings)
    return jnp.concatenate([D0[None], rest])


def _apply(D: Array, Z: Array) -> Array:
    """``e^{M delta} Z`` for ``D = e^{M delta} - I`` (first block column) and stacked ``Z``."""
    return Z + _conv(D, Z)


class GrowthGrid(eqx.Module):
    """``G`` on the mesh grid ``t = k tau + o`` (``k = 0..K``, ``o`` the ``P`` segment offsets).

    Attributes:
        ts: ``(K + 1, P)`` times [s].  growth: ``(K + 1, P)`` ``G`` there.
        gram: ``(K + 1, P, n, n)`` the matrix whose top eigenvalue is ``G``.
        V: ``(K + 1, P, n, n)`` ``L X(t) L^{-1}``.  Y: ``(K + 1, P, n, n)`` ``L X(t) A1 L^{-1}``
            (the maximising initial function is built from them).
    """

    ts: Array
    growth: Array
    gram: Array
    V: Array
    Y: Array


def _segment_count(method: MethodOfSteps) -> int:
    if method.segments is None:  # the public functions fill it in (jaxdelay.stability.fts)
        raise ValueError("MethodOfSteps.segments must be set here")
    return method.segments


def _segment_starts(E_tau: Array) -> Array:
    """``Z(0) = (X(0), X(tau), ..., X(K tau))`` from ``X(k tau) = [e^{M tau} Z(0)]_{k - 1}``."""
    J, n = E_tau.shape[0], E_tau.shape[1]
    idx, mask = (jnp.asarray(a) for a in _toeplitz_index(J))

    def step(c, k):
        # row k - 1 of T(E_tau) c uses only c[0..k-1], all known
        rows = jnp.where(mask[k - 1][:, None, None], E_tau[idx[k - 1]], 0.0)
        return c.at[k].set(jnp.einsum("iab,ibc->ac", rows, c)), None

    c0 = jnp.zeros((J, n, n), E_tau.dtype).at[0].set(jnp.eye(n, dtype=E_tau.dtype))
    c, _ = jax.lax.scan(step, c0, jnp.arange(1, J))
    return c


class _Mesh(eqx.Module):
    offsets: Array  # (P,) [s]
    ends: Array  # (P,) [s], interval ends
    Z: Array  # (P, J, n, n): X_k at each offset
    parts: Array  # (J, P, n, n): int of Y Y^T over each interval of each segment
    Lt: Array
    Lt_inv: Array
    B: Array  # A1 L^{-1}
    nodes: Array  # Gauss nodes on [0, 1]
    node_weights: Array


def _mesh(A0, A1, tau, Lt, J: int, method: MethodOfSteps) -> _Mesh:
    r, L, p = method.log2_steps, method.layer_levels, method.gauss_points
    total = method.total_levels
    dtype = A0.dtype
    Lt_inv = jnp.linalg.inv(Lt)
    B = A1 @ Lt_inv

    # one ladder per start: tau (the mesh offsets) and x_q tau (the Gauss nodes), so that
    # D[0, total - l] = e^{M tau 2^-l} - I and D[q + 1, total - l] = e^{M x_q tau 2^-l} - I
    x, wq = np.polynomial.legendre.leggauss(p)
    x, wq = jnp.asarray(0.5 * (x + 1.0), dtype), jnp.asarray(0.5 * wq, dtype)
    starts = jnp.concatenate([jnp.ones(1, dtype), x]) * (tau * 2.0**-total)
    D = jax.vmap(lambda d: _ladder(A0, A1, d, J, total))(starts)
    D_main = D[0]
    c = _segment_starts(D_main[total].at[0].add(jnp.eye(A0.shape[0], dtype=dtype)))

    # Z at the offsets 0, tau 2^-l (l = r + L .. r + 1), i h (i = 1 .. m - 1)
    geometric = np.arange(r + L, r, -1)
    Z_geo = jax.vmap(lambda D: _apply(D, c))(D_main[total - geometric])
    D_h = D_main[total - r]

    def uniform(Z, _):
        Z = _apply(D_h, Z)
        return Z, Z

    _, Z_uni = jax.lax.scan(uniform, c, None, method.steps_per_delay - 1)
    Z = jnp.concatenate([c[None], Z_geo, Z_uni])
    offsets = jnp.asarray(method.offsets(), dtype) * tau
    ends = jnp.append(offsets[1:], tau)

    # Gauss nodes o_g + x_q w_g. Widths in ladder levels: the first interval (0, tau 2^-(r+L))
    # and [tau 2^-l, tau 2^-(l-1)] have width tau 2^-l; the uniform ones h = tau 2^-r.
    width_levels = np.concatenate([[r + L], geometric, np.full(method.steps_per_delay - 1, r)])
    widths = tau * 2.0 ** -jnp.asarray(width_levels, dtype)
    D_nodes = D[1:, total - width_levels]  # (p, P, J, n, n): e^{M x_q w_g} - I
    X_nodes = jax.vmap(lambda Dq: jax.vmap(_apply)(Dq, Z))(D_nodes)
    Y_nodes = jnp.einsum("ab,qgkbc,cd->qgkad", Lt, X_nodes, B)
    parts = jnp.einsum("q,g,qgkab,qgkcb->kgac", wq, widths, Y_nodes, Y_nodes)
    return _Mesh(offsets, ends, Z, parts, Lt, Lt_inv, B, x, wq)


def _gram(mesh: _Mesh, Z_t: Array, window: Array, tau, history_weight) -> Array:
    V = mesh.Lt @ Z_t @ mesh.Lt_inv
    gram = V @ jnp.swapaxes(V, -1, -2) + (tau / history_weight) * window
    return 0.5 * (gram + jnp.swapaxes(gram, -1, -2))


def growth_grid(A0, A1, tau, Lt, history_weight, t_max, method: MethodOfSteps) -> GrowthGrid:
    """``G`` on the mesh grid of ``[0, (K + 1) tau)`` (``tau > 0``); see the module docstring."""
    J = _segment_count(method) + 1
    mesh = _mesh(A0, A1, tau, Lt, J, method)
    parts = mesh.parts
    cumulative = jnp.cumsum(parts, axis=1) - parts  # over [k tau, k tau + o_g]
    remaining = jnp.cumsum(parts[:, ::-1], axis=1)[:, ::-1]  # over [k tau + o_g, (k + 1) tau]
    previous = jnp.concatenate([jnp.zeros_like(remaining[:1]), remaining[:-1]])
    Z_t = jnp.swapaxes(mesh.Z, 0, 1)  # (J, P, n, n)
    gram = _gram(mesh, Z_t, cumulative + previous, tau, history_weight)
    ts = jnp.arange(J, dtype=A0.dtype)[:, None] * tau + mesh.offsets[None, :]
    return GrowthGrid(
        ts=ts,
        growth=jnp.linalg.eigvalsh(gram)[..., -1],
        gram=gram,
        V=mesh.Lt @ Z_t @ mesh.Lt_inv,
        Y=mesh.Lt @ Z_t @ mesh.B,
    )


def growth_at(A0, A1, tau, ts, Lt, history_weight, method: MethodOfSteps) -> Array:
    """``G`` at arbitrary times ``ts`` (``(T,)``, ``0 <= t``, ``tau > 0``), as on the grid; NaN
    at times the ``segments`` do not reach (``t >= (K + 1) tau``).

    The mesh interval holding ``t`` is split at ``t``; the two parts get Gauss nodes of their
    own, everything else is the grid's. Each time costs ``2 p + 1`` ladders.
    """
    K = _segment_count(method)
    mesh = _mesh(A0, A1, tau, Lt, K + 1, method)
    total, p = method.total_levels, method.gauss_points
    x, wq = mesh.nodes, mesh.node_weights
    P = mesh.offsets.shape[0]

    def one(t):
        k = jnp.clip(jnp.floor(t / tau).astype(int), 0, K)
        o = jnp.clip(t - k * tau, 0.0, tau)
        g = jnp.clip(jnp.searchsorted(mesh.offsets, o, side="right") - 1, 0, P - 1)
        w_left, w_right = o - mesh.offsets[g], mesh.ends[g] - o
        # one ladder each: to t, and to the Gauss nodes of [o_g, o] and [o, o_{g+1}]
        deltas = jnp.concatenate([w_left[None], x * w_left, x * w_right])
        D = jax.vmap(lambda d: _ladder(A0, A1, d * 2.0**-total, K + 1, total)[-1])(deltas)
        Z_o = _apply(D[0], mesh.Z[g])
        X_left = jax.vmap(_apply, (0, None))(D[1 : p + 1], mesh.Z[g])
        X_right = jax.vmap(_apply, (0, None))(D[p + 1 :], Z_o)
        Y_left, Y_right = mesh.Lt @ X_left @ mesh.B, mesh.Lt @ X_right @ mesh.B
        left = w_left * jnp.einsum("q,qkab,qkcb->kac", wq, Y_left, Y_left)  # [o_g, o]
        right = w_right * jnp.einsum("q,qkab,qkcb->kac", wq, Y_right, Y_right)  # [o, o_{g+1}]
        before = (jnp.arange(P) < g)[:, None, None]
        after = (jnp.arange(P) > g)[:, None, None]
        own = jnp.sum(jnp.where(before, mesh.parts[k], 0.0), axis=0) + left[k]
        km1 = jnp.maximum(k - 1, 0)
        prev = jnp.sum(jnp.where(after, mesh.parts[km1], 0.0), axis=0) + right[km1]
        window = own + jnp.where(k > 0, prev, 0.0)
        g_t = jnp.linalg.eigvalsh(_gram(mesh, Z_o[k], window, tau, history_weight))[-1]
        return jnp.where(t < (K + 1) * tau, g_t, jnp.nan)  # beyond the segments: NaN

    return jax.vmap(one)(jnp.asarray(ts, A0.dtype))


def maximiser(grid: GrowthGrid, index, tau, history_weight, Lt) -> tuple[Array, Array, Array]:
    """``(phi(0), s_nodes, phi_nodes)`` of the worst initial function at flat grid ``index``.

    With ``y`` the top eigenvector of ``grid.gram`` and ``sigma^2 = G``: ``phi(0) = L^{-1} V^T y /
    sigma`` and ``phi(s) = (tau / kappa) L^{-1} Y(t - s - tau)^T y / sigma`` on ``[-tau, 0)``, at
    the mesh nodes of the window (``s`` ascending, non-strictly: a repeated ``s`` is a jump;
    ``X = 0`` before ``t = 0``). ``||phi|| = 1``.
    """
    J, P = grid.growth.shape
    k, g = index // P, index % P
    Lt_inv = jnp.linalg.inv(Lt)
    lam, vec = jnp.linalg.eigh(grid.gram[k, g])
    y, sigma = vec[:, -1], jnp.sqrt(lam[-1])
    phi_zero = Lt_inv @ grid.V[k, g].T @ y / sigma
    scale = tau / history_weight / sigma
    offsets = grid.ts[0] - grid.ts[0, 0]
    o = offsets[g]
    gs = jnp.arange(P)[::-1]  # s ascending within each block
    # block k: u = k tau + o_j, j <= g  ->  s = o - o_j - tau in [-tau, o - tau]
    own = jnp.where((gs <= g)[:, None, None], grid.Y[k, gs], grid.Y[k, g][None])
    s_own = jnp.where(gs <= g, o - offsets[gs] - tau, -tau)
    # block k - 1: u = (k - 1) tau + o_j, j >= g  ->  s = o - o_j in (o - tau, 0]
    prev_Y = jnp.where(k > 0, grid.Y[jnp.maximum(k - 1, 0)], 0.0)
    prev = jnp.where((gs >= g)[:, None, None], prev_Y[gs], prev_Y[g][None])
    s_prev = jnp.where(gs >= g, o - offsets[gs], 0.0)
    # u = k tau from the left: X is continuous there except at 0 (X(0-) = 0), so the history
    # jumps at s = t - tau when t < tau; the node pair at that s keeps the jump
    left = jnp.where(k > 0, grid.Y[k, 0], 0.0)[None]
    Ys = jnp.concatenate([own, left, prev])
    phi = scale * jnp.einsum("ab,pcb,c->pa", Lt_inv, Ys, y)
    return phi_zero, jnp.concatenate([s_own, (o - tau)[None], s_prev]), phi
