r"""The rightmost characteristic roots of eq. (21) along a delay sweep, by continuation.

A sweep over delays ``tau_0 < tau_1 < ...`` asks the same question at nearby points. Instead of
a global eigenvalue solve per delay (:func:`~jaxdelay.stability.rightmost_roots_info`, a dense
``n (N + 1)`` ``geev``), the roots at ``tau_j`` seed Newton on the exact characteristic
equation ``det(s I - A0 - A1 e^{-s tau_{j+1}}) = 0`` at the next delay (n x n problems), all
tracked roots at once (:func:`aberth`, so that the near-multiple clusters of a robot loop do not
collapse onto one root), after the predictor ``s + (ds/dtau) (tau_{j+1} - tau_j)``: the
implicit-function derivative ``ds/dtau = -s e^{-s tau} w^H A1 v / w^H M'(s) v``
(:mod:`jaxdelay.stability.spectrum`) after a global solve, the secant slope after a tracking
step. ``m = k + buffer`` roots are tracked: the ``k`` reported and a buffer below them. A
tracked root counts when its last Newton step is below ``1e-8 (|s| + 1)``; the full checks
(backward error, duplicates) are those of every global solve.

A global solve (``method``'s, at degree ``N``) runs

* at the first delay, at ``tau = 0`` and at the first delay after it (the roots that exist for
  ``tau > 0`` only come in from ``Re s = -inf``);
* at the first grid delay at or after every **crossing delay** (below);
* where continuation **lost a root**: a tracked root failed Newton's checks, or two tracked roots
  merged (a duplicate);
* where the **band** could have been entered: after a global solve the untracked roots lie
  left of the band edge ``c`` (the real part of the leftmost tracked root). The far members of
  a retarded system's delay chains have ``Re(s) tau = log(|b| tau / (2 pi j)) + o(1)`` (the
  scalar case: Lambert W, ``W_j(z) ~ log z - log(2 pi i j)``), so ``Re(s) tau`` grows by
  ``log(tau_{j+1} / tau_j)`` per step; the bound ``c`` is moved so
  (``c tau <- c tau + log(tau_{j+1} / tau_j)``) and raised to any tracked root that is lost,
  and a global solve runs once it reaches the ``k``-th tracked root. Near ``tau = 0``, where the
  relative steps are large, this means a global solve at every delay;
* every ``refresh`` delays if ``refresh`` is given.

**Why no root is missed for the stability question.** For ``tau > 0`` the roots of a retarded
system depend continuously on ``tau``, and no root comes from infinity except at
``Re s = -inf``. The number of roots in the closed right half plane therefore changes only
where a root is on the imaginary axis, i.e. at the crossing delays ``tau_0 + 2 pi j / omega``
of the crossing formula (:func:`~jaxdelay.stability.delay_margin.crossing_delays`: the
unit-modulus eigenvalues of the ``n^2`` quadratic Kronecker problem). Between two crossing
delays the right-half-plane roots are those of the last global solve, each followed by
continuation; so wherever the abscissa is ``>= 0`` it is the rightmost tracked root, and
wherever no tracked root is in the right half plane none is. (Without the crossings, for a
singular Kronecker pencil, every delay gets a global solve.)

**The value of a negative abscissa** has no such guarantee (roots may overtake in the left
half plane), hence the band rule above, and a check: at every global solve after the first,
the continued roots are compared with the global ones; where the global solve finds a root
among the top ``k`` that continuation did not have, the delays since the previous global solve
are recomputed globally (``redone`` in the result). A root that enters the band and leaves it
again between two global solves is what can escape.

Critical delays come from the crossing formula (:func:`~jaxdelay.stability.critical_delay`),
not from the sweep's grid.
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.stability.delay_margin import crossing_delays
from jaxdelay.stability.spectrum import (
    DEFAULT_N,
    DEFAULT_NEWTON_ITERS,
    STEP_RTOL,
    DenseGenerator,
    _method,
    newton_step,
)
from jaxdelay.validate import check_chebyshev_degree, check_grid, check_int, check_system

__all__ = ["SweepRoots", "aberth", "continued_roots"]

#: at most this many Newton steps per tracked root and delay
TRACK_ITERS = 12


class SweepRoots(eqx.Module):
    """Result of :func:`continued_roots` (NumPy arrays, in the order of the given delays).

    Attributes:
        taus: ``(T,)`` delays [s].  roots: ``(T, k)`` the ``k`` rightmost roots [1/s], sorted by
            real part, NaN where none converged.  abscissa: ``(T,)`` max Re s [1/s].
        global_solve: ``(T,)`` bool, a global solve ran at this delay (in the scan).
        redone: ``(T,)`` bool, recomputed globally after a check found a missed root.
        crossings: ``(C,)`` crossing delays in the sweep's range (NaN-free; empty when none,
            None when unknown).
    """

    taus: np.ndarray
    roots: np.ndarray
    abscissa: np.ndarray
    global_solve: np.ndarray
    redone: np.ndarray
    crossings: np.ndarray | None

    @property
    def stable(self) -> np.ndarray:
        return self.abscissa < 0


def aberth(seeds, A0, A1, tau, max_iters: int = TRACK_ITERS):
    """All roots of ``det M(s)`` near ``seeds`` at once (Aberth-Ehrlich iteration).

    Each root's Newton step ``N_i = 1 / tr(M^{-1} M')`` (:func:`newton_step`) is corrected for
    the others: ``s_i <- s_i - N_i / (1 - N_i sum_{j != i} 1 / (s_i - s_j))``, which is Newton
    on ``det M(s) / prod_{j != i} (s - s_j)``. The iterates repel one another, so two seeds do
    not converge onto one root: the clusters of a robot loop (one root per joint, ``1e-5``
    apart on the paper PID loop) stay resolved where independent Newton runs merge. NaN seeds
    are ignored. Stops when every step is at rounding level (as
    :func:`~jaxdelay.stability.polished_abscissa.polish_adaptive`) or after ``max_iters``.
    Returns ``(s, last_step)``.
    """
    seeds = jnp.asarray(seeds, dtype=jnp.result_type(seeds, 1j))
    valid = jnp.isfinite(seeds)
    m = seeds.shape[0]
    off = ~jnp.eye(m, dtype=bool) & valid[None, :]

    def cond(c):
        i, s, step, prev = c
        a, scale = jnp.abs(step), jnp.abs(s) + 1.0
        done = (a <= 1e-14 * scale) | ((prev <= 1e-8 * scale) & (a >= 0.5 * prev))
        return (i < max_iters) & ((i <= 1) | ~jnp.all(done | ~valid))

    def body(c):
        i, s, step, _ = c
        nstep = jax.vmap(lambda z: newton_step(z, A0, A1, tau))(s)
        diff = jnp.where(off, s[:, None] - s[None, :], 1.0)
        rep = jnp.sum(jnp.where(off, 1.0 / diff, 0.0), axis=1)
        new = nstep / (1.0 - nstep * rep)
        new = jnp.where(valid & jnp.isfinite(new), new, 0.0)
        return i + 1, s - new, new, jnp.abs(step)

    inf = jnp.full(seeds.shape, jnp.inf, dtype=seeds.real.dtype)
    _, s, step, _ = jax.lax.while_loop(cond, body, (0, seeds, jnp.zeros_like(seeds), inf))
    return s, step


def _dsdtau(out, A1, tau):
    """``ds/dtau`` of each root of a global solve's result (implicit-function
    theorem); 0 where not converged."""
    s, v, w, den = out["roots"], out["v"], out["w"], out["den"]
    e = jnp.exp(-s * tau)
    num = jax.vmap(lambda v_, w_: jnp.vdot(w_, A1 @ v_))(v, w)
    d = -s * e * num / den
    return jnp.where(out["converged"] & jnp.isfinite(d), d, 0.0)


def _edge(roots, valid):
    """The band edge: the real part of the leftmost valid tracked root (``+inf`` if none, so
    that the next delay solves globally)."""
    return jnp.min(jnp.where(valid, roots.real, jnp.inf))


def _top(roots, valid, k):
    """The ``k`` rightmost valid roots (sorted by real part), their validity, the abscissa."""
    key = jnp.where(valid, roots.real, -jnp.inf)
    order = jnp.argsort(-key)[:k]
    absc = jnp.where(jnp.any(valid), jnp.max(key), jnp.nan)
    return roots[order], valid[order], absc


def _found(top, ok, absc, roots, valid, absc2, rtol=1e-8):
    """The valid ``top`` roots are among the valid ``roots`` (up to conjugation) and the
    abscissae agree: the check of a global solve against continuation."""
    dist = jnp.minimum(
        jnp.abs(top[:, None] - roots[None, :]), jnp.abs(top[:, None] - jnp.conj(roots)[None, :])
    )
    close = jnp.where(jnp.isfinite(dist), dist <= rtol * (jnp.abs(top)[:, None] + 1.0), False)
    found = jnp.all(~ok | jnp.any(close & valid[None, :], axis=1))
    same = jnp.abs(absc - absc2) <= rtol * (jnp.abs(absc) + 1.0)
    return found & (same | (jnp.isnan(absc) & jnp.isnan(absc2)))


@partial(jax.jit, static_argnums=(4, 5, 6, 7, 8, 9))
def _scan(A0, A1, taus, crossings, k, m, N, iters, method, refresh):
    """Continuation over sorted ``taus``; ``crossings`` sorted (``inf``-padded; all ``-inf``
    when unknown: a global solve everywhere).

    The carry holds the ``m`` tracked roots in a fixed order (Aberth keeps each seed's slot),
    their validity and ``ds/dtau`` (implicit-function derivative after a global solve, the
    secant slope after a tracking step)."""

    def global_solve(t):
        out = method.compute(A0, A1, t, m, N, iters)
        return out["roots"], out["converged"], _dsdtau(out, A1, t)

    def track(roots, valid, dsdtau, tau, t):
        seeds = jnp.where(valid, roots + dsdtau * (t - tau), jnp.nan)
        s, step = aberth(seeds, A0, A1, t)
        ok = valid & jnp.isfinite(s) & (jnp.abs(step) <= STEP_RTOL * (jnp.abs(s) + 1.0))
        # Aberth keeps the iterates apart; a collapse onto one root would still be caught here
        same = jnp.abs(s[:, None] - s[None, :]) <= 1e-6 * jnp.abs(s)[:, None] + 1e-10
        earlier = same & ok[None, :] & jnp.tri(m, k=-1, dtype=bool)
        ok = ok & ~jnp.any(earlier, axis=1)
        slope = jnp.where(ok, (s - roots) / (t - tau), 0.0)
        return jnp.where(ok, s, jnp.nan), ok, slope

    r0, v0, d0 = global_solve(taus[0])
    init = dict(roots=r0, valid=v0, dsdtau=d0, tau=taus[0], edge=_edge(r0, v0), since=0)

    def step(c, t):
        roots, valid, slope = track(c["roots"], c["valid"], c["dsdtau"], c["tau"], t)
        # the untracked roots' bound moves as a delay chain's far members do:
        # Re(s) tau = log(|b| tau / (2 pi j)) + O(1) grows by log(tau_{j+1} / tau_j)
        edge = (c["edge"] * c["tau"] + jnp.log(t / c["tau"])) / t
        # a tracked root that failed the checks is untracked from now on: it bounds them too
        lost = c["valid"] & ~valid
        pred = c["roots"] + c["dsdtau"] * (t - c["tau"])
        edge = jnp.maximum(edge, jnp.max(jnp.where(lost, pred.real, -jnp.inf)))
        top, ok_top, absc = _top(roots, valid, k)
        too_few = ~jnp.all(ok_top)
        entered = ~(edge < top[k - 1].real)
        crossed = jnp.any((crossings > c["tau"]) & (crossings <= t)) | jnp.any(
            jnp.isneginf(crossings)
        )
        from_zero = c["tau"] <= 0
        overdue = (c["since"] + 1 >= refresh) if refresh else False
        need = too_few | crossed | entered | from_zero | (t <= 0) | overdue
        g_roots, g_valid, g_slope = jax.lax.cond(
            need, global_solve, lambda _t: (roots, valid, slope), t
        )
        g_top, g_ok, g_absc = _top(g_roots, g_valid, k)
        agree = _found(g_top, g_ok, g_absc, roots, valid, absc)
        missed = need & ~from_zero & (t > 0) & ~too_few & ~agree
        new = dict(
            roots=g_roots,
            valid=g_valid,
            dsdtau=g_slope,
            tau=t,
            edge=jnp.where(need, _edge(g_roots, g_valid), edge),
            since=jnp.where(need, 0, c["since"] + 1),
        )
        return new, (jnp.where(g_ok, g_top, jnp.nan + 1j * jnp.nan), g_absc, need, missed)

    _, (roots, absc, need, missed) = jax.lax.scan(step, init, taus[1:])
    t0, ok0, a0 = _top(r0, v0, k)
    roots = jnp.concatenate([jnp.where(ok0, t0, jnp.nan + 1j * jnp.nan)[None], roots])
    absc = jnp.concatenate([a0[None], absc])
    need = jnp.concatenate([jnp.asarray([True]), need])
    missed = jnp.concatenate([jnp.asarray([False]), missed])
    return roots, absc, need, missed


@partial(jax.jit, static_argnums=(3, 4, 5, 6))
def _global_many(A0, A1, taus, k, N, iters, method):
    def one(t):
        out = method.compute(A0, A1, t, k, N, iters)
        top, ok, absc = _top(out["roots"], out["converged"], k)
        return jnp.where(ok, top, jnp.nan + 1j * jnp.nan), absc

    return jax.vmap(one)(taus)


def continued_roots(
    A0,
    A1,
    taus,
    k: int = 1,
    *,
    N: int = DEFAULT_N,
    method=None,
    buffer: int | None = None,
    refresh: int | None = None,
    newton_iters: int = DEFAULT_NEWTON_ITERS,
) -> SweepRoots:
    """The ``k`` rightmost roots of eq. (21) at every delay of ``taus``, by continuation.

    Args:
        A0, A1: ``(n, n)`` real matrices (1/s).  taus: ``(T,)`` delays [s] >= 0, any order.
        k: roots reported per delay.  N, method, newton_iters: the global solve's
            (:func:`~jaxdelay.stability.rightmost_roots_info`); the default method here is
            :class:`~jaxdelay.stability.spectrum.DenseGenerator`: a global solve tracks
            ``k + buffer`` roots, more than the small degrees of a
            :class:`~jaxdelay.stability.polished_abscissa.PolishedGenerator` usually certify,
            so that its certificate fails there and it costs the dense solve plus its own.
        buffer: roots tracked below the ``k`` reported ones (default ``n``: the rightmost
            roots of a robot loop come in clusters, one member per joint, which overtake one
            another).
        refresh: at most this many delays between global solves (default: no limit; the
            rules of the module docstring decide).

    Returns:
        :class:`SweepRoots`. The roots and abscissae are those of the global solve at every
        delay where it would find the same rightmost roots (both are Newton-polished on the
        same equation; they agree to rounding, about 1e-12 relative).
    """
    A0, A1 = check_system(A0, A1)
    t = np.asarray(check_grid("taus", taus, nonnegative=True), float)
    N = check_chebyshev_degree("N", N)
    k = check_int("k", k, 1, A0.shape[0] * (N + 1))
    buffer = A0.shape[0] if buffer is None else check_int("buffer", buffer, 1)
    refresh = None if refresh is None else check_int("refresh", refresh, 1)
    method = DenseGenerator() if method is None else _method(method)
    order = np.argsort(t, kind="stable")
    ts = t[order]
    cross = crossing_delays(np.asarray(A0), np.asarray(A1), float(ts[-1]))
    padded = np.full(max(1, 0 if cross is None else cross.size), np.inf)
    if cross is None:
        padded[:] = -np.inf
    else:
        padded[: cross.size] = cross
    m = k + buffer
    roots, absc, need, missed = _scan(
        A0, A1, jnp.asarray(ts), jnp.asarray(padded), k, m, N, newton_iters, method, refresh
    )
    roots, absc = np.array(roots), np.array(absc)
    need, missed = np.asarray(need), np.asarray(missed)
    redone = np.zeros(ts.size, bool)
    glob_idx = np.flatnonzero(need)
    for j in np.flatnonzero(missed):
        start = glob_idx[glob_idx < j].max() + 1
        redone[start:j] = True
    if redone.any():
        idx = np.flatnonzero(redone)
        size = 1 << int(idx.size - 1).bit_length()  # pad to a power of two: fewer compiles
        pick = np.concatenate([idx, np.repeat(idx[-1:], size - idx.size)])
        r, a = _global_many(A0, A1, jnp.asarray(ts[pick]), k, N, newton_iters, method)
        roots[idx], absc[idx] = np.asarray(r)[: idx.size], np.asarray(a)[: idx.size]
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    return SweepRoots(
        taus=t,
        roots=roots[inv],
        abscissa=absc[inv],
        global_solve=need[inv],
        redone=redone[inv],
        crossings=cross,
    )
