r"""Rightmost characteristic roots of eq. (21) from a small generator, certified, else dense.

The dense method of :mod:`jaxdelay.stability.spectrum` (:class:`DenseGenerator`) computes every
eigenvalue of the degree-``N`` generator, ``n (N + 1)`` of them (250 for the paper robot at the
default ``N = 24``: one 250 x 250 ``geev``, about 20 ms CPU), and Newton-polishes the rightmost
on the exact characteristic equation ``det(s I - A0 - A1 e^{-s tau}) = 0``. The rightmost roots
of the paper loops have ``|s tau| <= 2.4`` at ``tau = 0.2 s``, far inside what a degree of 6
resolves (about ``0.8 N``); the large degree only buys safety. :class:`PolishedGenerator` buys
the same safety with a certificate instead:

1. **Small solve.** The generator of degree ``N_small`` (default 6; 70 x 70 for ``n = 10``), its
   rightmost candidates Newton-polished on the exact equation (the n x n problem of
   :func:`~jaxdelay.stability.spectrum.newton_step`, stopping once the step is at rounding
   level, at most ``max_iters`` steps) and checked exactly as the dense method checks them
   (:func:`~jaxdelay.stability.spectrum.polish_candidates`: backward error, step size,
   duplicates).
2. **Certificate.** The same at a second degree ``check_N`` (default ``2 N_small``). Polished
   roots are exact to rounding whatever the degree that seeded them, so the two answers can
   differ only in *which* roots they found. The certificate holds when both converged on all
   ``k`` requested roots, found as many converged roots, the two sets agree (up to complex
   conjugation, to ``rtol`` relative) and so do the abscissae: doubling the degree doubles the
   resolved disc ``|s tau| <~ 0.8 N`` and found no further root to the right.
3. **Fallback.** Where the certificate fails (a root found at one degree but not at the other,
   nothing converged, a cluster split differently), the dense method at the caller's ``N``
   runs: the answer is then today's, bit for bit. Under ``vmap`` the fallback stays a per-item
   conditional (:func:`cond_per_item`), so a chart pays the dense solve only at its failing
   points.

What the certificate does not prove: that no root lies outside the disc resolved at
``check_N`` and to the right of the abscissa. Neither does the dense method at its ``N``; both
rest on the same observation (:mod:`jaxdelay.stability.spectrum`, "Choice of N"): the roots a
retarded system has far from the origin lie on chains that go left like
``Re s ~ -log|s| / tau``. A caller who needs more takes a larger ``N`` (which leaves the small
solve and the certificate as they are; the fallback gets larger) or compares two ``N`` as the
paper sections do.

Derivatives: the answer is a set of polished simple roots of the exact equation, whichever
branch produced it, so the implicit-function-theorem tangents of
:mod:`jaxdelay.stability.spectrum` apply unchanged (its ``custom_jvp`` wraps either method; no
eigen-solver and no branch is differentiated). ``jit``, ``vmap`` and ``grad`` work.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jaxdelay.stability.spectrum import (
    dense_roots,
    generator_eigenvalues,
    newton_step,
    polish_candidates,
)

__all__ = ["PolishedGenerator", "cond_per_item", "polish_adaptive", "polished_roots"]


def polish_adaptive(s0, A0, A1, tau, max_iters: int):
    """Newton on ``det M(s) = 0`` from ``s0`` until the step is at rounding level.

    Stops after ``max_iters`` steps, or once ``|step| <= 1e-14 (|s| + 1)``, or once a step of
    at least 0.9 times the previous one follows a step below ``1e-8 (|s| + 1)`` (the rounding
    plateau of a stiff system, where ``1e-14`` is out of reach; the linear convergence at a
    multiple root, ratio ``1 - 1/multiplicity``, goes on), or after ``max_iters // 2`` steps
    with the step still above ``1e-6 (|s| + 1)`` (a spurious candidate that will not converge
    in the budget). Returns ``(s, last_step)`` as
    :func:`~jaxdelay.stability.spectrum.polish_root`; under ``vmap`` the loop runs until every
    candidate has stopped, the stopped ones frozen.
    """
    s0 = jnp.asarray(s0, dtype=jnp.result_type(s0, 1j))

    def cond(c):
        i, s, step, prev = c
        a, scale = jnp.abs(step), jnp.abs(s) + 1.0
        plateau = (prev <= 1e-8 * scale) & (a >= 0.9 * prev)
        hopeless = (i >= max_iters // 2) & (a > 1e-6 * scale)
        done = (a <= 1e-14 * scale) | plateau | hopeless
        return (i < max_iters) & ~(done & (i > 1))

    def body(c):
        i, s, step, _ = c
        new = newton_step(s, A0, A1, tau)
        new = jnp.where(jnp.isfinite(new), new, 0.0)
        return i + 1, s - new, new, jnp.abs(step)

    inf = jnp.asarray(jnp.inf, dtype=s0.real.dtype)
    _, s, step, _ = jax.lax.while_loop(cond, body, (0, s0, jnp.zeros_like(s0), inf))
    return s, step


def cond_per_item(pred, true_fn, false_fn, *operands):
    """``lax.cond(pred, true_fn, false_fn, *operands)`` that stays a conditional under ``vmap``.

    ``jax.vmap`` of a ``lax.cond`` with a batched predicate evaluates both branches for every
    item; here the batch is looped (``lax.map``) with one unbatched ``cond`` per item, so the
    expensive branch runs only where it is taken. The branches must be pure functions of the
    operands (close over nothing that may be batched).
    """

    @jax.custom_batching.custom_vmap
    def f(pred, *ops):
        return jax.lax.cond(pred, true_fn, false_fn, *ops)

    @f.def_vmap
    def _rule(axis_size, in_batched, pred, *ops):
        def bcast(x, batched):
            return x if batched else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))

        args = jax.tree.map(bcast, (pred, *ops), tuple(in_batched))
        out = jax.lax.map(lambda a: f(*a), args)
        return out, jax.tree.map(lambda _: True, out)

    return f(pred, *operands)


def _same_roots(a, b, k, rtol):
    """The certificate: both solves (outputs of :func:`polish_candidates`) converged on their
    ``k`` rightmost roots, found the same number of converged roots, the two sets agree up to
    conjugation, and so do the abscissae."""
    ra, ca, rb, cb = a["roots"], a["converged"], b["roots"], b["converged"]
    dist = jnp.minimum(
        jnp.abs(ra[:, None] - rb[None, :]), jnp.abs(ra[:, None] - jnp.conj(rb)[None, :])
    )
    close = dist <= rtol * (jnp.abs(ra)[:, None] + 1.0)
    close = jnp.where(jnp.isfinite(dist), close, False)
    a_in_b = jnp.all(~ca | jnp.any(close & cb[None, :], axis=1))
    b_in_a = jnp.all(~cb | jnp.any(close & ca[:, None], axis=0))
    alpha, beta = a["abscissa"], b["abscissa"]
    same_alpha = jnp.abs(alpha - beta) <= rtol * (jnp.abs(alpha) + 1.0)
    count = jnp.sum(ca) == jnp.sum(cb)
    return jnp.all(ca[:k]) & jnp.all(cb[:k]) & count & a_in_b & b_in_a & same_alpha


def _solve(A0, A1, tau, k, N, max_iters, extra=None):
    cands = generator_eigenvalues(A0, A1, tau, N)
    m = None if extra is None else k + extra
    return polish_candidates(
        cands, A0, A1, tau, k, lambda c: polish_adaptive(c, A0, A1, tau, max_iters), m
    )


def polished_roots(A0, A1, tau, k, N, iters, method: PolishedGenerator, certify=None) -> dict:
    """The primal computation of :class:`PolishedGenerator` (no input checks): the dict of
    :func:`~jaxdelay.stability.spectrum.polish_candidates`, plus ``dense`` (bool: the dense
    degree-``N`` solve ran). ``N``, ``iters``: the dense fallback's degree and Newton steps.
    ``certify``: how many of the ``k`` roots must have converged (default all ``k``; the
    continuation of :mod:`jaxdelay.stability.root_continuation` tracks more roots than it
    reports and certifies only the reported ones)."""
    n = A0.shape[0]
    small = _solve(A0, A1, tau, k, method.N, method.max_iters, method.extra)
    check = _solve(A0, A1, tau, k, method.check_N, method.max_iters, method.extra)
    ok = _same_roots(small, check, k if certify is None else certify, method.rtol)
    total = n * (N + 1)
    pad = jnp.full((total - small["candidates"].shape[0],), jnp.nan + 0j, small["candidates"].dtype)
    # certified: flag a possible underestimate only where both degrees left a candidate
    # unconverged to the right of the (common) abscissa; spurious eigenvalues of a small
    # degree alone say nothing about it
    small = dict(
        small,
        candidates=jnp.concatenate([small["candidates"], pad]),
        unconverged_right=small["unconverged_right"] & check["unconverged_right"],
    )
    small["dense"] = jnp.asarray(False)

    def dense(_small, A0, A1, tau):
        return dict(dense_roots(A0, A1, tau, k, N, iters), dense=jnp.asarray(True))

    return cond_per_item(ok, lambda s, *_: s, dense, small, A0, A1, tau)


@dataclasses.dataclass(frozen=True)
class PolishedGenerator:
    """Small-degree generator + Newton on the exact equation + certificate, else dense.

    The method of this module (``method=PolishedGenerator()`` in
    :func:`~jaxdelay.stability.rightmost_roots_info` and the functions built on it). The
    caller's ``N`` is the dense fallback's degree: the answer is the dense answer at ``N``
    wherever the certificate fails, and the certified small-degree answer (the same roots,
    polished on the same equation) where it holds. For ``N <= check_N``, or more roots than
    the small degree has eigenvalues (``k > n (N_small + 1)``), the dense solve runs directly.

    Attributes:
        N: degree of the small solve (>= 4).  check_N: degree of the certificate (> N).
        max_iters: Newton steps per candidate at most.  rtol: relative agreement of the
            certificate's roots and abscissae.  extra: candidates polished beyond the ``k``
            requested (default ``max(2 n, 8)``, as the dense method).
    """

    N: int = 6
    check_N: int = 12
    max_iters: int = 30
    rtol: float = 1e-8
    extra: int | None = None

    def __post_init__(self):
        from jaxdelay.validate import check_chebyshev_degree, check_int

        check_chebyshev_degree("PolishedGenerator.N", self.N)
        check_chebyshev_degree("PolishedGenerator.check_N", self.check_N)
        if self.check_N <= self.N:
            raise ValueError(
                f"PolishedGenerator.check_N must exceed N; got N = {self.N}, "
                f"check_N = {self.check_N}"
            )
        check_int("PolishedGenerator.max_iters", self.max_iters, 1)
        if not 0.0 < float(self.rtol) < 1e-2:
            raise ValueError(f"PolishedGenerator.rtol must be in (0, 1e-2); got {self.rtol}")

    def compute(self, A0, A1, tau, k, N, iters, certify=None) -> dict:
        if N <= self.check_N or k > A0.shape[0] * (self.N + 1):
            return dict(dense_roots(A0, A1, tau, k, N, iters), dense=jnp.asarray(True))
        return polished_roots(A0, A1, tau, k, N, iters, self, certify)
