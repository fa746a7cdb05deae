r"""Characteristic roots of the linear delay system (21): ``x'(t) = A0 x(t) + A1 x(t - tau)``.

The roots are the solutions ``s`` of ``det M(s) = 0`` with the characteristic matrix

.. math:: M(s) = s I - A_0 - A_1 e^{-s\tau}.

Method
------
1. **Generator discretisation** (Breda, Maset & Vermiglio, SIAM J. Sci. Comput. 27 (2005);
   "TRACE-DDE"). The infinitesimal generator of the solution semigroup acts on functions on
   ``[-tau, 0]``. Time is scaled by ``tau`` (``theta = tau * th``, ``th`` in ``[-1, 0]``, and
   ``s~ = s * tau``) and the generator is collocated at the ``N + 1`` Chebyshev extremal points
   (``th_j = (cos(j pi / N) - 1) / 2``, so ``th_0 = 0`` and ``th_N = -1``). Rows ``1..N`` are the
   scaled spectral derivative ``2 D``; row block 0 is the splicing condition
   ``u'(0) = tau A0 u(0) + tau A1 u(-1)``. The eigenvalues of this ``n (N + 1)`` square matrix,
   divided by ``tau``, approximate the characteristic roots. Scaling by ``tau`` makes the matrix
   independent of the delay's units and keeps the derivative block ``O(N^2)``.
2. **Newton polish** of the rightmost candidates on ``det M(s) = 0`` with the trace formula
   ``s <- s - 1 / tr(M(s)^{-1} M'(s))``, ``M'(s) = I + tau A1 e^{-s tau}`` (quadratic for a simple
   root; it does not jump between roots the way singular-vector updates do when an (almost)
   singular direction of ``M`` belongs to another, nearby root).
3. **Checks** on each polished root: the relative backward error
   ``sigma_min(M(s)) / (|s| + ||A0||_2 + ||A1||_2 |e^{-s tau}|)`` and the size of the last Newton
   step. A root that fails either test is flagged ``converged = False``; a polish that landed on
   a root already found (from a spurious candidate) is flagged ``duplicate = True``. Neither is
   ever reported by :func:`rightmost_roots` or :func:`spectral_abscissa` as a root.
4. **Derivatives** of a simple root by the implicit-function theorem. With right/left null
   vectors ``v``, ``w`` of ``M(s)`` (``M v = 0``, ``w^H M = 0``), differentiating
   ``w^H M(s(p), p) v = 0`` gives

   .. math:: ds = \frac{w^H\,(dA_0 + e^{-s\tau} dA_1 - s e^{-s\tau} A_1\, d\tau)\, v}
                        {w^H\,(I + \tau e^{-s\tau} A_1)\, v},

   since ``dM/dA0 = -dA0``, ``dM/dA1 = -e^{-s tau} dA1``, ``dM/dtau = s e^{-s tau} A1``.
   These are installed with ``jax.custom_jvp`` (so ``jvp``, ``grad``, ``jit`` and ``vmap`` all
   work); the eigen-solver is never differentiated. Non-simple roots get NaN tangents.

Choice of ``N`` (stiff systems)
-------------------------------
In scaled time the collocation resolves roots with ``|s tau| <~ N`` (empirically
``|s tau| <~ 0.8 N`` to 1e-9 backward error before polishing); beyond that the matrix has
spurious eigenvalues, typically a pair at the top of the resolved range, which may even lie
slightly to the right of the true roots. They are harmless here because every candidate is
polished and checked on the exact characteristic equation: Newton either moves a spurious
candidate onto a true root (reported once) or it fails the checks.

Stiff systems (``|a tau| >> N`` for eigenvalues ``a`` of ``A0``): the fast modes' root chains
satisfy ``|s - a| = |b| e^{-Re(s) tau}`` and lie far to the left, so they need not be resolved
for the abscissa; ``N`` must resolve only the rightmost roots, whose ``|s tau|`` is usually
small. The large entries enter only the single splicing block row; LAPACK's balancing in
``geev`` copes with the resulting scale spread (no shift or further scaling was needed in
tests). :mod:`jaxdelay.paper.printed_matrices` says what this means for the paper's printed
system.

``tau = 0`` reduces to ``eig(A0 + A1)`` (polished on ``det(sI - A0 - A1) = 0``).

Methods (``method=``, static)
-----------------------------
:class:`DenseGenerator` is steps 1-3 at the caller's ``N``: one ``geev`` of size ``n (N + 1)``
(20 ms for the paper robot at ``N = 24``). The default,
:class:`~jaxdelay.stability.polished_abscissa.PolishedGenerator`, runs the same steps at
degrees 6 and 12, accepts the answer where the two agree on the ``k`` rightmost roots (a
certificate) and otherwise runs :class:`DenseGenerator` at ``N``: the same abscissae on the
paper loops to 2e-11 at about a third of the cost (``benchmarks/README.md``). Sweeps over many
delays: :mod:`jaxdelay.stability.root_continuation`.
"""

from __future__ import annotations

import contextlib
import dataclasses
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.validate import (
    check_chebyshev_degree,
    check_delayed_system,
    check_int,
)

__all__ = [
    "DenseGenerator",
    "RootsResult",
    "chebyshev_interpolation_row",
    "chebyshev_nodes",
    "eigvals_one_at_a_time",
    "one_lapack_thread",
    "characteristic_matrix",
    "dense_roots",
    "generator_matrix",
    "generator_eigenvalues",
    "newton_step",
    "polish_candidates",
    "polish_root",
    "root_diagnostics",
    "rightmost_roots",
    "rightmost_roots_info",
    "spectral_abscissa",
]

DEFAULT_N = 24
#: the method of :func:`rightmost_roots_info` and the functions built on it when none is given;
#: ``None`` means ``PolishedGenerator()`` (:mod:`jaxdelay.stability.polished_abscissa`, which
#: imports this module); a ``DenseGenerator()`` here restores the dense solve everywhere
DEFAULT_METHOD = None
DEFAULT_NEWTON_ITERS = 30
BACKWARD_TOL = 1e-12
STEP_RTOL = 1e-8


def chebyshev_nodes(N: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev extremal points ``x_j = cos(j pi / N)`` and the differentiation matrix ``D``.

    Returns ``(x, D)`` with shapes ``(N + 1,)`` and ``(N + 1, N + 1)`` (NumPy, float64): the
    standard spectral differentiation matrix on ``[-1, 1]`` (negative-sum trick on the diagonal).
    """
    N = check_chebyshev_degree("N", N)
    j = np.arange(N + 1)
    x = np.cos(np.pi * j / N)
    c = np.ones(N + 1)
    c[0] = c[-1] = 2.0
    c = c * (-1.0) ** j
    dx = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dx + np.eye(N + 1))
    D = D - np.diag(D.sum(axis=1))
    return x, D


def chebyshev_interpolation_row(theta: Array, N: int) -> Array:
    """Weights ``l_j(theta)`` (``(N + 1,)``) of the degree-``N`` interpolant on the nodes ``th_j
    = (cos(j pi / N) - 1) / 2`` of ``[-1, 0]`` at ``theta`` in ``[-1, 0]``: the Lagrange basis
    ``l_j = prod_{m != j} (theta - th_m) / (th_j - th_m)``, exact at a node.

    (The barycentric formula's exact-node branch, a select on ``theta == th_j``, came out wrong
    under ``jit(vmap(...))`` on XLA:CPU with jaxlib 0.10.2: the delayed block of the generator
    was dropped for ``theta = -1``. The product has no branch.)"""
    x, _ = chebyshev_nodes(N)
    th = (x - 1.0) / 2.0
    off = ~np.eye(N + 1, dtype=bool)
    denominators = np.prod(np.where(off, th[:, None] - th[None, :], 1.0), axis=1)
    diff = theta - jnp.asarray(th, dtype=jnp.result_type(theta, float))
    numerators = jnp.prod(jnp.where(off, diff[None, :], 1.0), axis=1)
    return numerators / jnp.asarray(denominators, numerators.dtype)


def generator_matrix(A0: Array, A1: Array, tau: Array, N: int = DEFAULT_N) -> Array:
    """Scaled pseudospectral generator matrix, shape ``(n (N + 1), n (N + 1))``.

    Its eigenvalues are ``s * tau`` for the approximate characteristic roots ``s`` of eq. (21).
    The state is ordered node-major (``u[j * n + i]`` = component ``i`` at node ``th_j``).
    Several delays (``A1`` ``(m, n, n)``, ``tau`` ``(m,)``): time is scaled by the largest,
    ``tau_max``, the eigenvalues are ``s * tau_max``, and the splicing row reads ``u(-tau_k /
    tau_max)`` by Chebyshev interpolation (Breda, Maset & Vermiglio 2005 treat several delays
    the same way).

    Args:
        A0, A1: ``(n, n)`` matrices of eq. (21) (units 1/s); ``A1`` may be ``(m, n, n)``.
        tau: delay in seconds (scalar, or ``(m,)``; > 0 for a meaningful result).
        N: Chebyshev degree (static).
    """
    n = A0.shape[0]
    _, D = chebyshev_nodes(N)
    eye = jnp.eye(n, dtype=A0.dtype)
    G = jnp.kron(jnp.asarray(2.0 * D, dtype=A0.dtype), eye)
    if A1.ndim == 3:
        scale = jnp.max(tau)
        rows = jax.vmap(lambda t: chebyshev_interpolation_row(-t / scale, N))(tau)  # (m, N + 1)
        top = scale * jnp.einsum("kj,kab->ajb", rows, A1).reshape(n, n * (N + 1))
        top = top.at[:, :n].add(scale * A0)
        return G.at[:n, :].set(top)
    top = jnp.zeros((n, n * (N + 1)), dtype=A0.dtype)
    top = top.at[:, :n].set(tau * A0).at[:, n * N :].set(tau * A1)
    return G.at[:n, :].set(top)


@contextlib.contextmanager
def one_lapack_thread():
    """Run the enclosed (blocking) computation with one BLAS/LAPACK thread.

    JAX's CPU eigenvalue solver calls the OpenBLAS bundled with SciPy/NumPy, which by default
    starts one thread per core for a ``geev`` of the generator's size. On a machine whose cores
    are already busy those threads wait on each other: a 250 x 250 ``eig`` (the paper robot's
    generator at N = 24) took 0.2-1 s wall instead of 0.05 s with one thread (one process, 2
    cores at a load of 7; ``benchmarks/README.md``).
    Uses ``threadpoolctl`` (a no-op without it); the limit is process-wide while it lasts, so
    wrap only calls that block until their result is on the host.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency; be lenient
        yield
        return
    # threadpoolctl limits only the libraries already loaded, and JAX loads the OpenBLAS behind
    # its LAPACK kernels (SciPy's) at its first LAPACK call: without this import, the first
    # compiled call inside a fresh process ran with every BLAS thread (2.8 s instead of 60 ms
    # for the 250 x 250 generator at a load of 5; benchmarks/README.md)
    import scipy.linalg.cython_lapack  # noqa: F401

    with threadpool_limits(1, user_api="blas"):
        yield


@jax.custom_batching.custom_vmap
def eigvals_one_at_a_time(M: Array) -> Array:
    """``jnp.linalg.eigvals(M)``; under ``vmap``, one matrix at a time (``lax.map``).

    XLA:CPU's batched LAPACK ``geev`` kernel splits a batch over the intra-op thread pool and
    blocks its caller until the chunks finish, which can deadlock when every pool thread is a
    caller (several CPU devices, ``tests/test_sharded_sweep.py``); a batch of one runs inline.
    Looping costs the same as the batched kernel (one ``geev`` per matrix either way: 20 ms CPU
    per 250 x 250 matrix both ways, one BLAS thread) and lets the rest of a vmapped sweep (the
    simulation) stay batched. Eigenvalues only: ``geev`` without eigenvectors costs 26 % less
    at N = 24 (18.5 vs 24.9 ms CPU for the paper robot's generator) and 37 % less at N = 8.
    Not differentiable (the roots get their derivatives from the characteristic equation, see
    :func:`rightmost_roots_info`).
    """
    return jnp.linalg.eigvals(M)


@eigvals_one_at_a_time.def_vmap
def _eigvals_vmap(axis_size, in_batched, M):
    (batched,) = in_batched
    if not batched:
        return eigvals_one_at_a_time(M), False
    return jax.lax.map(eigvals_one_at_a_time, M), True


def generator_eigenvalues(A0: Array, A1: Array, tau: Array, N: int = DEFAULT_N) -> Array:
    """Candidate roots ``s`` (complex, ``(n (N + 1),)``, unsorted) from the discretised generator.

    For ``tau == 0`` (every delay 0) the first ``n`` entries are ``eig(A0 + sum A1)`` and the
    rest NaN.
    """
    n = A0.shape[0]
    several = A1.ndim == 3
    largest = jnp.max(tau) if several else tau
    pos = largest > 0
    scale = jnp.where(pos, largest, 1.0)
    ev = eigvals_one_at_a_time(generator_matrix(A0, A1, jnp.where(pos, tau, 1.0), N)) / scale
    ev0 = jnp.linalg.eig(A0 + (jnp.sum(A1, axis=0) if several else A1))[0]
    pad = jnp.full((n * N,), jnp.nan, dtype=ev0.dtype)
    return jnp.where(pos, ev, jnp.concatenate([ev0, pad]))


# The three pieces below are written against an array module ``xp``: ``jax.numpy`` (traced,
# here) or ``numpy`` (host code: the critical-delay search of
# :mod:`jaxdelay.stability.delay_margin` runs them in NumPy inside a ``pure_callback``), so that
# the characteristic matrix, the Newton step and the root diagnostics exist once.


def characteristic_matrix(s, A0, A1, tau, xp=jnp) -> tuple[Array, Array]:
    """``M(s) = s I - A0 - A1 e^{-s tau}`` and ``M'(s) = I + tau A1 e^{-s tau}``.

    Both ``(n, n)`` complex; ``s`` in 1/s, ``tau`` in s; ``xp`` is ``jax.numpy`` or ``numpy``.
    Several delays (``A1`` ``(m, n, n)``, ``tau`` ``(m,)``): the sums over ``k`` of ``A1[k]
    e^{-s tau_k}`` and ``tau_k A1[k] e^{-s tau_k}``.
    """
    n = A0.shape[0]
    e = xp.exp(-s * tau)
    eye = xp.eye(n, dtype=xp.asarray(s).dtype)
    if A1.ndim == 3:
        delayed = xp.tensordot(e, A1, axes=1)
        return s * eye - A0 - delayed, eye + xp.tensordot(tau * e, A1, axes=1)
    return s * eye - A0 - A1 * e, eye + tau * A1 * e


def newton_step(s, A0, A1, tau, xp=jnp):
    """The Newton step ``1 / tr(M(s)^{-1} M'(s))`` on ``det M(s) = 0`` (``s <- s - step``).

    ``tr(M^{-1} M') = (det M)' / det M``, so this is Newton on ``det M`` without forming the
    determinant. Quadratic for a simple root; it does not jump between roots the way
    singular-vector updates do. Non-finite where ``M(s)`` is exactly singular (with ``numpy``,
    ``LinAlgError``): ``s`` is then a root to working precision.
    """
    M, dM = characteristic_matrix(s, A0, A1, tau, xp)
    return 1.0 / xp.trace(xp.linalg.solve(M, dM))


def root_diagnostics(s, A0, A1, tau, norm_A0, norm_A1, xp=jnp):
    """At a (near-)root ``s``: ``(rel_sv, v, w, den)``.

    ``rel_sv``: the singular values of ``M(s)`` over ``|s| + ||A0||_2 + ||A1||_2 |e^{-s tau}|``
    (the last one is the relative backward error); ``v``, ``w``: right and left null vectors
    (``M v ~ 0``, ``w^H M ~ 0``); ``den = w^H M'(s) v``, the denominator of the
    implicit-function derivative of a simple root. ``norm_A0``, ``norm_A1``: the 2-norms.
    """
    M, dM = characteristic_matrix(s, A0, A1, tau, xp)
    U, sv, Vh = xp.linalg.svd(M)
    scale = xp.abs(s) + norm_A0 + xp.sum(norm_A1 * xp.abs(xp.exp(-s * tau)))
    v = xp.conj(Vh[-1])  # right null vector: M v = sv[-1] U[:, -1]
    w = U[:, -1]  # left null vector: w^H M = sv[-1] Vh[-1]
    den = xp.vdot(w, dM @ v)
    return sv / scale, v, w, den


def _norm2(A: Array) -> Array:
    """The 2-norm of ``A`` (``(n, n)``), or of each stacked matrix (``(m, n, n)`` -> ``(m,)``)."""
    return jnp.linalg.norm(A, ord=2, axis=(-2, -1))


def polish_root(
    s0: Array, A0: Array, A1: Array, tau: Array, iters: int = DEFAULT_NEWTON_ITERS
) -> tuple[Array, Array]:
    """Newton polish of one candidate ``s0`` on ``det M(s) = 0`` (:func:`newton_step`).

    Returns ``(s, last_step)`` (complex scalars), after ``iters`` steps (traced: no early
    exit); a non-finite step (``M`` exactly singular) counts as 0.
    """

    def body(_, carry):
        s, _step = carry
        step = newton_step(s, A0, A1, tau)
        step = jnp.where(jnp.isfinite(step), step, 0.0)
        return s - step, step

    s0 = jnp.asarray(s0, dtype=jnp.result_type(s0, 1j))
    return jax.lax.fori_loop(0, iters, body, (s0, jnp.zeros_like(s0)))


class RootsResult(eqx.Module):
    """Polished rightmost characteristic roots of eq. (21).

    Attributes:
        roots: ``(k,)`` complex, 1/s. Converged, non-duplicate roots first, sorted by real part
            descending; the remaining slots hold the best unconverged iterates (flagged).
        converged: ``(k,)`` bool; True where the root passed both checks and is not a duplicate.
        residuals: ``(k,)`` relative backward error ``sigma_min(M(s)) / (|s| + ||A0|| +
            ||A1|| |e^{-s tau}|)``.
        last_step: ``(k,)`` modulus of the final Newton step (an estimate of the error).
        simple: ``(k,)`` bool; True where ``M(s)`` has a one-dimensional null space with a
            clear singular-value gap (the IFT derivative is then valid).
        abscissa: scalar, the real part of the rightmost converged root (NaN if none).
        unconverged_right: scalar bool, True if some polished candidate that failed the checks
            lies to the right of ``abscissa`` (then ``abscissa`` may be an underestimate).
        candidates: ``(n (N + 1),)`` raw generator eigenvalues (unpolished), 1/s; with a
            certified :class:`~jaxdelay.stability.polished_abscissa.PolishedGenerator` answer,
            those of its small degree, padded with NaN.
        N: Chebyshev degree of the dense method (static).
        dense: scalar bool, True where the dense degree-``N`` solve produced the answer (always
            with :class:`DenseGenerator`; with a ``PolishedGenerator`` where its certificate
            failed).
    """

    roots: Array
    converged: Array
    residuals: Array
    last_step: Array
    simple: Array
    abscissa: Array
    unconverged_right: Array
    candidates: Array
    N: int = eqx.field(static=True)
    dense: Array | None = None


def _n_polish(k: int, n: int, total: int) -> int:
    return min(total, k + max(2 * n, 8))


def dense_roots(A0, A1, tau, k, N, iters):
    """The dense method's primal computation (no input checks): every eigenvalue of the
    degree-``N`` generator, the rightmost polished with ``iters`` Newton steps; the dict of
    :func:`polish_candidates`."""
    cands = generator_eigenvalues(A0, A1, tau, N)
    return polish_candidates(cands, A0, A1, tau, k, lambda c: polish_root(c, A0, A1, tau, iters))


_compute = dense_roots


@dataclasses.dataclass(frozen=True)
class DenseGenerator:
    """The dense method: all ``n (N + 1)`` eigenvalues of the degree-``N`` generator (one
    ``geev``), the rightmost Newton-polished on the exact equation (steps 1-3 above). The
    typed alternative is :class:`jaxdelay.stability.polished_abscissa.PolishedGenerator`."""

    def compute(self, A0, A1, tau, k, N, iters, certify=None) -> dict:
        return dict(dense_roots(A0, A1, tau, k, N, iters), dense=jnp.asarray(True))


def _method(method):
    """``method`` checked; ``None`` is :data:`DEFAULT_METHOD`."""
    from jaxdelay.stability.polished_abscissa import PolishedGenerator

    if method is None:
        return DEFAULT_METHOD if DEFAULT_METHOD is not None else PolishedGenerator()
    if not isinstance(method, DenseGenerator | PolishedGenerator):
        raise ValueError(
            "method must be a DenseGenerator() or a PolishedGenerator(...); got "
            f"{type(method).__name__}"
        )
    return method


def polish_candidates(cands, A0, A1, tau, k, polish, m=None):
    """Polish the ``m`` rightmost of ``cands`` with ``polish(c) -> (s, last_step)``, check,
    de-duplicate and sort them (steps 2-3 of the module docstring).

    ``m`` defaults to ``k + max(2 n, 8)`` (at most ``len(cands)``). Returns the dict of
    :func:`rightmost_roots_info`'s fields plus ``v``, ``w``, ``den`` (null vectors and IFT
    denominator of each returned root). Shared by the dense solve here and
    :mod:`jaxdelay.stability.polished_abscissa`.
    """
    n = A0.shape[0]
    total = cands.shape[0]
    m = _n_polish(k, n, total) if m is None else min(m, total)
    key = jnp.where(jnp.isnan(cands.real), -jnp.inf, cands.real)
    idx = jnp.argsort(-key)[:m]
    start = cands[idx]
    s, step = jax.vmap(polish)(start)
    nA0, nA1 = _norm2(A0), _norm2(A1)
    rel_sv, v, w, den = jax.vmap(lambda z: root_diagnostics(z, A0, A1, tau, nA0, nA1))(s)
    resid = rel_sv[:, -1]
    astep = jnp.abs(step)
    finite = jnp.isfinite(s) & jnp.isfinite(resid)
    ok = finite & (resid <= BACKWARD_TOL) & (astep <= STEP_RTOL * (jnp.abs(s) + 1.0))
    eps = jnp.finfo(A0.dtype).eps
    if n > 1:
        floor = 10.0 * eps
        tiny = rel_sv <= (1e2 * rel_sv[:, -1:] + floor)
        mult = jnp.sum(tiny, axis=1)  # numerical geometric multiplicity
        simple = mult == 1
    else:
        mult = jnp.ones(m, dtype=int)
        simple = jnp.ones(m, dtype=bool)
    # duplicates: two polished candidates on the same root; keep the one that moved least,
    # allowing as many copies as the numerical geometric multiplicity.
    moved = jnp.abs(s - start)
    moved = jnp.where(jnp.isfinite(moved), moved, jnp.inf)
    order = jnp.lexsort((jnp.arange(m), moved))
    rank = jnp.empty(m, dtype=int).at[order].set(jnp.arange(m))
    same = jnp.abs(s[:, None] - s[None, :]) <= 1e-6 * jnp.abs(s[:, None]) + 1e-10
    earlier = same & ok[None, :] & (rank[None, :] < rank[:, None])
    duplicate = jnp.sum(earlier, axis=1) >= jnp.maximum(mult, 1)
    conv = ok & ~duplicate
    # sort: converged first by real part desc, then the rest by real part desc
    sortkey = jnp.where(conv, s.real, -jnp.inf)
    rest = jnp.where(finite & ~duplicate, s.real, -jnp.inf)
    order = jnp.lexsort((-rest, -sortkey))[:k]
    abscissa = jnp.where(jnp.any(conv), jnp.max(sortkey), jnp.nan)
    unconv_right = jnp.any(~ok & finite & (s.real > jnp.where(jnp.any(conv), abscissa, -jnp.inf)))
    return dict(
        roots=s[order],
        converged=conv[order],
        residuals=resid[order],
        last_step=astep[order],
        simple=simple[order],
        abscissa=abscissa,
        unconverged_right=unconv_right,
        candidates=cands,
        v=v[order],
        w=w[order],
        den=den[order],
    )


def _root_tangent(s, v, w, den, A1, tau, dA0, dA1, dtau):
    """``ds`` of a simple root (step 4 of the module docstring); summed over the delays when
    there are several."""
    e = jnp.exp(-s * tau)
    wv = lambda A: jnp.einsum("a,...ab,b->...", jnp.conj(w), A, v)  # noqa: E731
    num = wv(dA0) + jnp.sum(e * wv(dA1)) - s * jnp.sum(e * dtau * wv(A1))
    return num / den


@partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5, 6))
def _roots_core(A0, A1, tau, k, N, iters, method):
    out = method.compute(A0, A1, tau, k, N, iters)
    return out["roots"], _aux(out)


def _aux(out):
    return (
        out["converged"],
        out["residuals"],
        out["last_step"],
        out["simple"],
        out["abscissa"],
        out["unconverged_right"],
        out["candidates"],
        out["dense"],
    )


@_roots_core.defjvp
def _roots_core_jvp(k, N, iters, method, primals, tangents):
    A0, A1, tau = primals
    dA0, dA1, dtau = tangents
    out = method.compute(A0, A1, tau, k, N, iters)
    ds = jax.vmap(lambda s, v, w, den: _root_tangent(s, v, w, den, A1, tau, dA0, dA1, dtau))(
        out["roots"], out["v"], out["w"], out["den"]
    )
    ds = jnp.where(out["simple"] & out["converged"], ds, jnp.nan)
    aux = _aux(out)
    aux_t = jax.tree.map(_zero_tangent, aux)
    return (out["roots"], aux), (ds, aux_t)


_roots_jit = jax.jit(_roots_core, static_argnums=(3, 4, 5, 6))


def _zero_tangent(x):
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(x.shape, dtype=jax.dtypes.float0)


def rightmost_roots_info(
    A0: Array,
    A1: Array,
    tau: float | Array,
    k: int = 6,
    *,
    N: int = DEFAULT_N,
    newton_iters: int = DEFAULT_NEWTON_ITERS,
    method=None,
) -> RootsResult:
    """The ``k`` rightmost characteristic roots of eq. (21) with residuals and flags.

    Args:
        A0, A1: ``(n, n)`` real matrices (1/s); several delays: ``A1`` ``(m, n, n)`` stacked,
            ``x' = A0 x + sum_k A1[k] x(t - tau[k])``.
        tau: delay (s), scalar >= 0, or ``(m,)`` with several delays.
        k: number of roots (static), ``1 <= k <= n (N + 1)``.
        N: Chebyshev degree of the generator discretisation (static).
        newton_iters: Newton iterations per candidate of the dense solve (static).
        method: :class:`DenseGenerator` or
            :class:`~jaxdelay.stability.polished_abscissa.PolishedGenerator` (static; default
            :data:`DEFAULT_METHOD`).

    Returns:
        :class:`RootsResult`. ``roots`` are differentiable (implicit-function theorem).
    """
    A0, A1, tau = check_delayed_system(A0, A1, tau)
    N = check_chebyshev_degree("N", N)
    n = A0.shape[0]
    k = check_int("k", k, 1, n * (N + 1))
    newton_iters = check_int("newton_iters", newton_iters, 0)
    roots, aux = _roots_jit(A0, A1, tau, k, N, newton_iters, _method(method))
    conv, resid, step, simple, absc, unc, cands, dense = aux
    return RootsResult(
        roots=roots,
        converged=conv,
        residuals=resid,
        last_step=step,
        simple=simple,
        abscissa=absc,
        unconverged_right=unc,
        candidates=cands,
        N=N,
        dense=dense,
    )


def rightmost_roots(
    A0: Array, A1: Array, tau: float | Array, k: int = 6, *, N: int = DEFAULT_N, method=None
) -> Array:
    """The ``k`` rightmost characteristic roots of eq. (21), ``(k,)`` complex (1/s).

    Sorted by real part, descending. Slots for which no converged root was found hold
    ``nan + nan j``; use :func:`rightmost_roots_info` for residuals and convergence flags.
    Differentiable with respect to ``A0``, ``A1`` and ``tau`` (simple roots).
    """
    info = rightmost_roots_info(A0, A1, tau, k, N=N, method=method)
    return jnp.where(info.converged, info.roots, jnp.nan + 1j * jnp.nan)


def spectral_abscissa(
    A0: Array, A1: Array, tau: float | Array, *, N: int = DEFAULT_N, method=None
) -> Array:
    """Spectral abscissa ``max Re s`` over the characteristic roots of eq. (21) (1/s).

    Computed as the real part of the rightmost converged polished root; NaN if no candidate
    converged. ``method``: :class:`DenseGenerator` or
    :class:`~jaxdelay.stability.polished_abscissa.PolishedGenerator` (default; see
    :func:`rightmost_roots_info`). The system is exponentially stable iff the result is < 0.
    Differentiable with respect to ``A0``, ``A1`` and ``tau`` through the implicit-function
    theorem wherever the rightmost root is simple (a complex pair is fine: both members have the
    same real part and the same real-part derivative); at a multiple rightmost root the
    derivative is NaN.
    """
    info = rightmost_roots_info(A0, A1, tau, 1, N=N, method=method)
    return jnp.where(info.converged[0], info.roots[0].real, jnp.nan)
