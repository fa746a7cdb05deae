r"""The fundamental matrix of eq. (21), segment by segment: Radau IIA collocation on a graded mesh.

``X' = A0 X(t) + A1 X(t - tau)``, ``X(0) = I``, ``X = 0`` before 0. On segment ``k``
(``t = k tau + s``, ``0 <= s <= tau``) ``X_k`` solves the ODE ``X_k' = A0 X_k + A1 X_{k-1}(s)``
forced by the segment before. Every segment carries the **same mesh** of ``[0, tau]``, graded
geometrically towards its start (offsets ``h 2^{-l/d}``, ``l = 1 .. d L``; ``h = tau / m``),
where stiff rows (``a ~ -4e7 1/s``) answer the kink of ``X`` at every ``k tau`` with boundary
layers of width ``1 / |a|``, and uniform (``h``) after it.

On each mesh interval ``[o, o + w]`` the ``s`` Radau IIA stages (nodes ``c_i``, matrix ``A``)
of segment ``k`` are forced by the stages of segment ``k - 1`` **at the same nodes** (the
constrained mesh of Bellen and Zennaro). That is the Radau IIA method applied to the stacked
linear ODE of all segments, so it keeps the method's properties there: order ``2 s - 1`` at
the mesh points, stage order ``s``, L-stability (any stiffness), and the collocation
polynomial of degree ``s`` through ``(o, X(o))`` and the stages as dense output. The stage
equations are linear with constant coefficients,

.. math:: U_{k} = T\, X_k(o) + H\, U_{k-1}, \qquad T = S (1_s \otimes I), \quad
   H = w S (A \otimes A_1), \quad S = (I - w A \otimes A_0)^{-1},

with ``T``, ``H`` fixed per interval width and shared by every segment. In the eigenbasis of
the Radau matrix (``A = V diag(lam) V^-1``; ``ceil(s / 2)`` eigenvalues up to conjugation) the
stages decouple, ``U~_i = nu_i D_i X(o) + w lam_i D_i A1 U~_i[k - 1]`` with ``D_i = (I - w lam_i
A0)^-1``, the way Radau codes solve their stage systems: per interval ``ceil(s / 2)`` complex
``n x n`` inverses once, and per segment one complex product per eigen-stage and a scan of real
``n x n`` products along the mesh. The cost is **linear in the horizon** (about ``16 K P
ceil(s / 2) n^3`` flops for ``K`` segments of ``P`` intervals), unlike the stacked
block-Toeplitz exponential of :mod:`jaxdelay.stability.fundamental_gramian` (``K^2``).

Accuracy, measured against that exact exponential on the learned paper loop (|a22| = 4.2e7
1/s, tau = 0.2 s, 5 segments): 2e-7 relative with one geometric offset per octave (``d = 1``,
``s = 6``), 1.3e-11 at the defaults ``d = 3, s = 6`` (rounding in the eigenbasis, cond 330,
sets that floor). ``RadauSteps.refined()`` is the check.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.validate import concrete_value

__all__ = [
    "FundamentalMatrix",
    "PartialStep",
    "RadauSteps",
    "check_resolution",
    "fundamental_matrix",
    "partial_step",
    "radau_iia",
]


@functools.cache
def radau_iia(s: int) -> tuple[np.ndarray, np.ndarray]:
    """Radau IIA nodes ``c`` (``(s,)``, ``c_s = 1``) and matrix ``A`` (``(s, s)``) on ``[0, 1]``.

    ``c`` are the roots of ``P_s(2x - 1) - P_{s-1}(2x - 1)`` (Legendre); ``A_ij = int_0^{c_i}
    l_j``, the Lagrange basis on ``c``, integrated by Gauss-Legendre (exact: degree ``s - 1``).
    """
    leg = np.polynomial.legendre
    coef = np.zeros(s + 1)
    coef[s], coef[s - 1] = 1.0, -1.0
    c = np.sort((np.real(leg.legroots(coef)) + 1.0) / 2.0)
    c[-1] = 1.0
    x, wq = leg.leggauss(s + 1)
    A = np.zeros((s, s))
    for i in range(s):
        xs, ws = (x + 1.0) / 2.0 * c[i], wq / 2.0 * c[i]
        for j in range(s):
            basis = np.prod([(xs - c[m]) / (c[j] - c[m]) for m in range(s) if m != j], axis=0)
            A[i, j] = np.sum(ws * basis)
    return c, A


class RadauSteps(eqx.Module):
    """Settings of the segment-by-segment fundamental matrix (all static).

    Attributes:
        steps_per_delay: uniform mesh intervals per delay ``m`` (a power of two, ``h = tau / m``).
        layer_levels: octaves ``L`` of the geometric mesh below ``h`` at each segment start (the
            finest offset is ``tau 2^-(log2 m + L)``).
        sublevels: geometric offsets per octave ``d`` (ratio ``2^{-1/d}``): the boundary layers
            of stiff rows need ``d >= 3`` for 1e-11.
        stages: Radau IIA stages ``s`` per interval (order ``2 s - 1`` at the mesh points), at
            most 8: the eigenbasis of the Radau matrix that decouples the stages has condition
            number 330 at ``s = 6``, 1200 at 7, 4200 at 8 (rounding: 1e-11 at 6 and 7, 1e-9 at 8).
        segments: delay intervals ``K`` computed (``None``: ``ceil(t_max / tau)``, needs a
            concrete ``tau``); ``X`` covers ``[0, K tau]``; cost grows like ``K``.
    """

    steps_per_delay: int = eqx.field(static=True, default=32)
    layer_levels: int = eqx.field(static=True, default=32)
    sublevels: int = eqx.field(static=True, default=3)
    stages: int = eqx.field(static=True, default=6)
    segments: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        m = self.steps_per_delay
        if isinstance(m, bool) or not isinstance(m, int) or m < 1 or m & (m - 1):
            raise ValueError(f"steps_per_delay must be a power of two >= 1; got {m!r}")
        for name, low, high in (
            ("layer_levels", 1, 200),
            ("sublevels", 1, 8),
            ("stages", 2, 8),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValueError(f"{name} must be an integer in [{low}, {high}]; got {v!r}")
        k = self.segments
        if k is not None and (
            isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 100_000
        ):
            raise ValueError(f"segments must be None or an integer in [1, 100000]; got {k!r}")

    def offsets(self) -> np.ndarray:
        """Interval starts in a segment, in units of ``tau``: 0, the geometric levels, ``i h``."""
        m, L, d = self.steps_per_delay, self.layer_levels, self.sublevels
        r = m.bit_length() - 1
        geometric = 2.0 ** -(np.arange((r + L) * d, r * d, -1) / d)
        return np.concatenate([[0.0], geometric, np.arange(1, m) / m])

    def widths(self) -> np.ndarray:
        """Interval widths in units of ``tau`` (``(P,)``)."""
        o = self.offsets()
        return np.append(o[1:], 1.0) - o

    def refined(self) -> RadauSteps:
        """Twice the uniform steps, one more sublevel and one more stage (the refinement check)."""
        return RadauSteps(
            2 * self.steps_per_delay,
            self.layer_levels,
            self.sublevels + 1,
            self.stages + 1,
            self.segments,
        )


def check_resolution(A0, tau, method: RadauSteps) -> None:
    """Refuse (when the values are known) rows too stiff for the finest mesh interval:
    ``||A0||_1 tau 2^-(log2 m + L) <= 0.01`` (the layer must start inside the geometric mesh)."""
    a0 = concrete_value(A0)
    t = None if tau is None else concrete_value(tau)
    if a0 is None or t is None:
        return
    finest = float(t) * method.offsets()[1]
    norm = float(np.abs(a0).sum(axis=0).max())
    if not norm * finest <= 0.01:
        raise ValueError(
            f"||A0||_1 = {norm:.3g} 1/s is too stiff for RadauSteps(layer_levels="
            f"{method.layer_levels}) at tau = {float(t)} s (finest interval {finest:.2e} s "
            f"must be <= 0.01 / ||A0||_1): raise layer_levels"
        )


class FundamentalMatrix(eqx.Module):
    """``X`` on the ``K`` segments of the mesh (``P`` intervals, ``s`` stages each).

    Attributes:
        start: ``(K, P, n, n)`` ``X(k tau + o_g)`` at every interval start.
        stages: ``(K, s, P, n, n)`` ``X`` at the Radau nodes ``k tau + o_g + c_i w_g`` (node-major,
            as the reductions read them).
        end: ``(n, n)`` ``X(K tau)``.
        offsets: ``(P,)`` interval starts [s] in a segment.  widths: ``(P,)`` [s].
    """

    start: Array
    stages: Array
    end: Array
    offsets: Array
    widths: Array


@functools.cache
def _eigen_stages(s: int):
    """The Radau matrix diagonalised, ``A = V diag(lam) V^-1``, one eigenvalue per conjugate pair.

    Returns ``(lam, nu, last, rows)``: the ``m = ceil(s / 2)`` eigenvalues kept (``Im >= 0``),
    ``nu = V^-1 1`` on them, and the real combinations ``U_q = Re sum_i rows[q, i] U~_i``
    (``rows = mult V``, ``mult`` 2 for a pair, 1 for a real eigenvalue; ``last = rows[-1]``).
    """
    _, A = radau_iia(s)
    lam_all, vec = np.linalg.eig(A)
    keep = np.flatnonzero(lam_all.imag > 1e-12)
    real = np.flatnonzero(np.abs(lam_all.imag) <= 1e-12)
    lam = np.concatenate([lam_all[real].real.astype(complex), lam_all[keep]])
    V_kept = np.concatenate([vec[:, real].real.astype(complex), vec[:, keep]], axis=1)
    V = np.concatenate([V_kept, np.conj(vec[:, keep])], axis=1)  # conjugate columns exactly
    nu = np.linalg.solve(V, np.ones(s))[: lam.size]
    mult = np.concatenate([np.ones(real.size), 2.0 * np.ones(keep.size)])
    rows = V_kept * mult[None, :]
    return lam, nu, rows[-1], rows


def _stage_operators(A0, A1, w, s: int):
    """``(D, DA)``: ``D_i = (I - w lam_i A0)^-1`` and ``w lam_i D_i A1`` (``(m, n, n)``, complex)
    for width ``w``. In the eigenbasis of the Radau matrix the stage equations decouple:
    ``U~_i = nu_i D_i X(o) + w lam_i D_i A1 U~_i[previous segment]``."""
    lam, _, _, _ = _eigen_stages(s)
    n = A0.shape[0]
    ctype = jnp.result_type(A0.dtype, jnp.complex64)
    lam = jnp.asarray(lam, ctype)
    eye = jnp.eye(n, dtype=ctype)
    M = eye[None] - (w * lam)[:, None, None] * A0.astype(ctype)[None]
    D = jax.lax.map(jnp.linalg.inv, M)  # one LU at a time: see fundamental_matrix
    DA = (w * lam)[:, None, None] * (D @ A1.astype(ctype))
    return D, DA


def _real_stages(Ut: Array, s: int, layout: str = "qi,...iab->...qab") -> Array:
    """Stage values ``(..., s, n, n)`` (or another ``layout`` of the einsum) from the
    eigen-stages ``(..., m, n, n)``."""
    _, _, _, rows = _eigen_stages(s)
    rows = jnp.asarray(rows)
    # real parts only: Re(r u) = Re r Re u - Im r Im u
    return jnp.einsum(layout, rows.real, Ut.real) - jnp.einsum(layout, rows.imag, Ut.imag)


def fundamental_matrix(
    A0: Array, A1: Array, tau, method: RadauSteps, reduce=None
) -> tuple[FundamentalMatrix, object]:
    """``X`` on ``[0, K tau]`` (``K = method.segments``) by Radau IIA collocation, segment by
    segment (``tau > 0``).

    ``reduce(start, stages)`` (``(P, n, n)``, ``(s, P, n, n)``: one segment), if given, is
    evaluated inside the segment loop, where the segment's values are still in cache; its
    outputs come back stacked over the segments (``None`` without it).
    """
    if method.segments is None:  # the public functions fill it in (jaxdelay.stability.fts)
        raise ValueError("RadauSteps.segments must be set here")
    n, s = A0.shape[0], method.stages
    dtype = A0.dtype
    _, nu, last, _ = _eigen_stages(s)
    offsets = jnp.asarray(method.offsets(), dtype) * tau
    widths = jnp.asarray(method.widths(), dtype) * tau
    # one LAPACK LU at a time (lax.map, not vmap): XLA:CPU's batched kernel splits its batch over
    # the intra-op pool and blocks a pool thread until the chunks finish, which deadlocked
    # benchmarks/fts.py now and then (gdb: lapack_zgetrf_ffi -> ParallelBatchMap ->
    # BlockingCounter::Wait, every other thread idle), as the batched geev did in sharded sweeps
    D, DA = jax.lax.map(lambda w: _stage_operators(A0, A1, w, s), widths)  # (P, m, n, n)
    ctype = D.dtype
    nuD = jnp.asarray(nu, ctype)[None, :, None, None] * D
    # X at the interval end (the last stage): T_end X(o) + Re sum_i last_i forced_i
    T_end = jnp.real(jnp.einsum("i,giab->gab", jnp.asarray(last, ctype), nuD))
    last = jnp.asarray(last, ctype)
    P, m = widths.shape[0], nu.shape[0]
    # nu_i D_i X(o) with a real X(o): two real products instead of one complex one
    nuD_re, nuD_im = jnp.real(nuD), jnp.imag(nuD)

    def segment(carry, _):
        x0, previous = carry  # X at the segment start; the eigen-stages of the segment before
        forced = jnp.einsum("giab,gibc->giac", DA, previous)
        forced_end = jnp.real(jnp.einsum("i,giab->gab", last, forced))

        def interval(x, g):
            return T_end[g] @ x + forced_end[g], x

        x_end, starts = jax.lax.scan(interval, x0, jnp.arange(P))
        from_start = jax.lax.complex(
            jnp.einsum("giab,gbc->giac", nuD_re, starts),
            jnp.einsum("giab,gbc->giac", nuD_im, starts),
        )
        eigen = from_start + forced
        stages = _real_stages(eigen, s, "qi,giab->qgab")
        out = None if reduce is None else reduce(starts, stages)
        return (x_end, eigen), (starts, stages, out)

    init = (jnp.eye(n, dtype=dtype), jnp.zeros((P, m, n, n), ctype))
    (end, _), (start, stages, reduced) = jax.lax.scan(segment, init, None, method.segments)
    return FundamentalMatrix(start, stages, end, offsets, widths), reduced


class PartialStep(eqx.Module):
    """One collocation step of width ``delta`` from the start of mesh interval ``g``, on every
    segment ``k = 0 .. K - 1``: ``start`` (``(K, n, n)``, ``X(k tau + o_g)``) and ``stages``
    (``(K, s, n, n)``, ``X`` at ``k tau + o_g + c_i delta``; the last is ``X(k tau + o_g +
    delta)``)."""

    start: Array
    stages: Array


def partial_step(A0, A1, fm: FundamentalMatrix, g, delta, s: int) -> PartialStep:
    """Collocation from ``k tau + o_g`` over ``delta`` (``0 <= delta <= w_g``), ``k = 0 .. K - 1``.

    Segment ``k``'s stages are forced by segment ``k - 1``'s stages of the same step, as on the
    mesh, so ``X(t)`` at any ``t`` costs ``K`` stage solves and keeps the mesh's accuracy.
    """
    _, nu, _, _ = _eigen_stages(s)
    D, DA = _stage_operators(A0, A1, delta, s)
    nuD = jnp.asarray(nu, D.dtype)[:, None, None] * D
    start = fm.start[:, g]

    def segment(previous, x0):
        eigen = jnp.einsum("iab,bc->iac", nuD, x0.astype(D.dtype))
        eigen = eigen + jnp.einsum("iab,ibc->iac", DA, previous)
        return eigen, eigen

    _, eigen = jax.lax.scan(segment, jnp.zeros(D.shape, D.dtype), start)
    return PartialStep(start, _real_stages(eigen, s))
