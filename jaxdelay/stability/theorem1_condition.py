r"""Theorem 1 of the paper: a finite-time bound for system (21), ``x' = A0 x + A1 x(t - tau)``.

What the theorem and its proof say
----------------------------------
With ``V = x^T x + int_{t-tau}^t x^T x`` (eq. 24), eq. (25) gives
``V' = x^T (A0^T + A0 + I) x + 2 x^T A1 y - y^T y`` with ``y = x(t - tau)``. The footnote
inequality ``2 u^T v <= u^T G^{-1} u + v^T G v`` with ``u = A1^T x``, ``v = y``, ``G = I`` gives
``2 x^T A1 y <= x^T A1 A1^T x + y^T y``, hence

.. math:: V' \le x^T (A_0^T + A_0 + A_1 A_1^T + I)\, x,

which is the matrix of the proof's eq. (27) (``variant="proof"``, the one that follows). The
theorem statement prints ``A1^T A1`` instead (``variant="theorem"``); that bound is false in
general (``A1 = [[0, 1], [0, 0]]``, ``x = e1``, ``y = e2``: ``2 x^T A1 y = 2`` but
``x^T A1^T A1 x + y^T y = 1``); it coincides with the proof's only for normal ``A1``.

The rest of the proof (eqs. 28-34): ``V' <= lambda_max(Pi) x^T x <= lambda_max(Pi) V`` needs
``lambda_max >= 0`` (the integral term is added with the factor ``lambda_max``); Gronwall gives
``V(t) <= V(0) e^{lambda_max t}``, and ``V(0) <= alpha (1 + tau)`` (eq. 31) if
``||phi(theta)||^2 <= alpha`` on ``[-tau, 0]``. So ``||x(t)||^2 < beta`` on ``[0, T)`` whenever

.. math:: (1 + \tau)\, e^{\lambda^+ t} < \beta / \alpha \quad (\text{eq. 23}),
   \qquad \lambda^+ = \max(\lambda_{\max}(\Pi), 0).

Remarks on the conditions:

* ``alpha`` and ``beta`` bound **squared** Euclidean norms: ``sup ||phi||^2 < alpha`` implies
  ``||x(t)||^2 < beta`` (the proof works with ``x^T x``, Definition 1 is written with norms).
  ``1 + tau`` adds a number to a time: the bound is only meaningful with ``tau`` in the units in
  which the weight of the integral term in (24) is 1 (seconds here).
* The hypothesis ``Pi > 0`` is never used by the proof, except through ``lambda_max > 0``; with
  ``lambda_max > 0`` the bound *grows* exponentially, so the result is a finite-time bound, not
  asymptotic stability. The useful case is ``Pi < 0`` (then ``V`` decreases, the bound holds for
  all ``t`` and ``x -> 0``); requiring positive definiteness is backwards. The horizon computed
  here uses ``lambda^+`` and so is valid for any sign of ``Pi``.
* At ``t = 0`` the condition needs ``beta / alpha > 1 + tau``. If ``beta / alpha <= 1 + tau``
  there is no horizon at all: ``horizon = 0`` and ``holds_at_zero = False``.

Horizon: ``T = ln(beta / (alpha (1 + tau))) / lambda_max`` if ``lambda_max > 0``, ``inf`` if
``lambda_max <= 0`` (both when ``beta / alpha > 1 + tau``); the strict inequality holds on
``[0, T)``.

Margin (differentiable): ``margin = ln(beta / (alpha (1 + tau))) - lambda^+ * t_final``; the
condition (23) holds on ``[0, t_final]`` iff ``margin > 0``. With ``t_final = 0`` (default) it
is the log-ratio of eq. (23) at ``t = 0``.
"""

from __future__ import annotations

from typing import Literal

import equinox as eqx
import jax.numpy as jnp
from jax import Array

from jaxdelay.validate import check_delay, check_positive, check_system

__all__ = ["Theorem1Result", "pi_matrix", "theorem1"]

Variant = Literal["theorem", "proof"]


def pi_matrix(A0: Array, A1: Array, variant: Variant = "theorem") -> Array:
    """``Pi`` of Theorem 1, ``(n, n)``.

    ``variant="theorem"``: ``A0^T + A0 + A1^T A1 + I`` (as the theorem prints it);
    ``variant="proof"``: ``A0^T + A0 + A1 A1^T + I`` (eq. 27; what the footnote inequality gives).
    """
    n = A0.shape[0]
    if variant == "theorem":
        quad = A1.T @ A1
    elif variant == "proof":
        quad = A1 @ A1.T
    else:
        raise ValueError(f"variant must be 'theorem' or 'proof'; got {variant!r}.")
    return A0.T + A0 + quad + jnp.eye(n, dtype=A0.dtype)


class Theorem1Result(eqx.Module):
    """Theorem 1 (eq. 23) evaluated for one system.

    Attributes:
        pi: ``(n, n)`` symmetric matrix Pi.
        pi_eigenvalues: ``(n,)`` eigenvalues of Pi, ascending.
        positive_definite: bool, ``min eig(Pi) > 0`` (the theorem's hypothesis).
        lambda_max: ``max eig(Pi)`` (1/s).
        log_ratio: ``ln(beta / (alpha (1 + tau)))``; condition (23) holds at ``t = 0`` iff > 0.
        holds_at_zero: bool, ``log_ratio > 0``.
        horizon: largest ``T`` (s) such that (23) holds on ``[0, T)``: ``log_ratio / lambda_max``,
            ``inf`` when ``lambda_max <= 0``, ``0`` when ``log_ratio <= 0``.
        margin: ``log_ratio - max(lambda_max, 0) * t_final`` (differentiable).
        variant: ``"theorem"`` or ``"proof"`` (static).
    """

    pi: Array
    pi_eigenvalues: Array
    positive_definite: Array
    lambda_max: Array
    log_ratio: Array
    holds_at_zero: Array
    horizon: Array
    margin: Array
    variant: str = eqx.field(static=True)


def theorem1(
    A0: Array,
    A1: Array,
    tau: float | Array,
    alpha: float | Array,
    beta: float | Array,
    *,
    variant: Variant = "theorem",
    t_final: float | Array = 0.0,
) -> Theorem1Result:
    """Evaluate Theorem 1 / eq. (23) for system (21).

    Args:
        A0, A1: ``(n, n)`` matrices A_L0, A_L1 of eq. (21) (1/s).
        tau: delay (s), >= 0.
        alpha: bound on the squared norm of the initial function (22), > 0.
        beta: bound on the squared norm of the state to be guaranteed, > 0.
        variant: ``"theorem"`` (``A1^T A1``, as printed) or ``"proof"`` (``A1 A1^T``, eq. 27).
        t_final: time (s) at which ``margin`` is evaluated.

    Returns:
        :class:`Theorem1Result`; jit/vmap/grad compatible (``margin`` and ``horizon`` are
        differentiable where finite).
    """
    A0, A1 = check_system(A0, A1)
    tau = check_delay("tau", tau)
    alpha = check_positive("alpha", alpha, shape=())
    beta = check_positive("beta", beta, shape=())
    Pi = pi_matrix(A0, A1, variant)
    Pi = 0.5 * (Pi + Pi.T)
    ev = jnp.linalg.eigvalsh(Pi)
    lam = ev[-1]
    log_ratio = jnp.log(beta / (alpha * (1.0 + tau)))
    holds = log_ratio > 0
    lam_pos = jnp.maximum(lam, 0.0)
    safe_lam = jnp.where(lam > 0, lam, 1.0)
    horizon = jnp.where(holds, jnp.where(lam > 0, log_ratio / safe_lam, jnp.inf), 0.0)
    margin = log_ratio - lam_pos * t_final
    return Theorem1Result(
        pi=Pi,
        pi_eigenvalues=ev,
        positive_definite=ev[0] > 0,
        lambda_max=lam,
        log_ratio=log_ratio,
        holds_at_zero=holds,
        horizon=horizon,
        margin=margin,
        variant=variant,
    )
