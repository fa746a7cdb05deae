r"""Critical delay of system (21), ``x'(t) = A0 x(t) + A1 x(t - tau)``.

The critical delay is the smallest ``tau >= 0`` at which a characteristic root has
``Re s >= 0``: ``0`` if the system is not exponentially stable at ``tau = 0`` (i.e.
``eig(A0 + A1)`` has a root with ``Re >= 0``), ``inf`` if it is stable for every delay.

Method (eigenvalue method of Chen, Gu & Nett, 1995; Louisell, 2001; Jarlebring, 2008)
-------------------------------------------------------------------------------------
A root ``s = i omega`` at delay ``tau`` means ``i omega`` is an eigenvalue of ``A0 + A1 z`` with
``z = e^{-i omega tau}`` on the unit circle; for real matrices ``-i omega`` is then an eigenvalue
of ``A0 + A1 conj(z) = A0 + A1 / z``. Hence ``(A0 + A1 z) (+) (A0 + A1 / z)`` (Kronecker sum) is
singular, and multiplying by ``z`` gives the quadratic eigenproblem (size ``n^2``)

.. math:: \big[z^2 (A_1 \otimes I) + z (A_0 \otimes I + I \otimes A_0) + I \otimes A_1\big] u = 0.

Its unit-modulus eigenvalues ``z`` give the candidate crossing frequencies (purely imaginary
eigenvalues ``i omega`` of ``A0 + A1 z``) and delays ``tau = (-arg z mod 2 pi) / omega``. Each
candidate is refined by Newton on ``Re s(tau) = 0`` (``s`` polished on ``det M(s) = 0``,
``ds/dtau`` by the implicit-function theorem) and kept only if the refined root is a genuine
root (small backward error) on the imaginary axis. The smallest is the critical delay.

The quadratic problem is linearised after the substitution ``z = z0 + 1/mu`` (generic ``z0``), so
that only a standard eigenproblem is needed (``A1`` may be singular; NumPy has no generalised
nonsymmetric eigensolver, JAX neither).

Structural zeros: if ``A0`` and ``A1`` share a right (or left) null space (e.g. zero columns, as
in the paper's printed matrices), ``s = 0`` is a root for every delay and the Kronecker problem is
singular. Those directions are deflated first (orthogonal change of basis) and counted in
``structural_zeros``; they never cross the axis. The critical delay is then that of the
deflated system (whose own stability at ``tau = 0`` still decides the ``0`` case). A system with
structural zeros is at best marginally stable, which the result reports.

The data-dependent steps (rank decisions, variable numbers of crossings) do not trace, so
:func:`critical_delay` wraps the NumPy routine in ``jax.pure_callback`` (sequential under
``vmap``); it is not differentiable (use :func:`jaxdelay.stability.spectral_abscissa` for
gradients).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.stability.spectrum import newton_step, root_diagnostics
from jaxdelay.validate import check_system

__all__ = ["CriticalDelayResult", "critical_delay", "critical_delay_info", "crossing_delays"]

_Z0 = 0.3141592653 + 0.2718281828j  # generic shift for the Moebius substitution


@dataclasses.dataclass(frozen=True)
class CriticalDelayResult:
    """Result of :func:`critical_delay_info` (plain Python / NumPy data).

    Attributes:
        tau: critical delay (s); ``0.0`` if not stable at ``tau = 0``; ``inf`` if never lost;
            ``nan`` if the computation failed (see ``status``).
        omega: crossing frequency (rad/s) at ``tau`` (``nan`` if none).
        stable_at_zero: whether the (deflated) system is exponentially stable at ``tau = 0``.
        abscissa_at_zero: ``max Re eig(A0 + A1)`` of the deflated system.
        structural_zeros: number of deflated roots at ``s = 0`` present for every delay.
        crossings: all verified crossings ``(tau_0, omega, direction)`` with ``tau_0`` the
            smallest crossing delay for that ``omega`` (further crossings at
            ``tau_0 + 2 pi j / omega``) and ``direction = sign Re ds/dtau`` (+1 destabilising).
        status: ``"ok"``, ``"unstable_at_zero"``, ``"delay_independent"``, ``"all_structural"``
            or ``"singular_pencil"``.
    """

    tau: float
    omega: float
    stable_at_zero: bool
    abscissa_at_zero: float
    structural_zeros: int
    crossings: tuple[tuple[float, float, int], ...]
    status: str


def _null_space(M: np.ndarray, scale: float) -> np.ndarray:
    """Orthonormal basis of the numerical null space of ``M`` (columns)."""
    _, sv, Vh = np.linalg.svd(M)
    tol = max(M.shape) * np.finfo(float).eps * max(scale, 1e-300)
    rank = int(np.sum(sv > tol))
    return Vh[rank:].conj().T


def _complement(V: np.ndarray, n: int) -> np.ndarray:
    Q, _ = np.linalg.qr(np.hstack([V, np.eye(n)]))
    return Q[:, V.shape[1] : n]


def deflate_structural_zeros(A0: np.ndarray, A1: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove common right/left null spaces of ``(A0, A1)``; returns ``(B0, B1, count)``."""
    count = 0
    B0, B1 = np.array(A0, float), np.array(A1, float)
    scale = max(np.linalg.norm(B0, 2), np.linalg.norm(B1, 2), 1.0)
    while B0.shape[0] > 0:
        n = B0.shape[0]
        V = _null_space(np.vstack([B0, B1]), scale)
        if V.shape[1] == 0:
            V = _null_space(np.vstack([B0.T, B1.T]), scale)
        if V.shape[1] == 0:
            break
        W = _complement(V, n)
        B0, B1 = W.T @ B0 @ W, W.T @ B1 @ W
        count += V.shape[1]
    return B0, B1, count


def _polish(s, B0, B1, tau, iters=40):
    """Newton on ``det M(s) = 0`` (:func:`~jaxdelay.stability.spectrum.newton_step` in NumPy),
    stopping early once the step is at rounding level."""
    for _ in range(iters):
        try:
            step = newton_step(s, B0, B1, tau, xp=np)
        except np.linalg.LinAlgError:
            break
        if not np.isfinite(step):
            break
        s = s - step
        if abs(step) <= 1e-15 * (abs(s) + 1.0):
            break
    return s


def _root_info(s, B0, B1, tau):
    """Backward error and ``ds/dtau`` at a root ``s`` (implicit-function theorem, as in
    :mod:`jaxdelay.stability.spectrum`: ``ds/dtau = -s e^{-s tau} w^H A1 v / w^H M' v``)."""
    rel_sv, v, w, den = root_diagnostics(
        s, B0, B1, tau, np.linalg.norm(B0, 2), np.linalg.norm(B1, 2), xp=np
    )
    dsdtau = -s * np.exp(-s * tau) * np.vdot(w, B1 @ v) / den
    return rel_sv[-1], dsdtau


def _unit_circle_z(B0: np.ndarray, B1: np.ndarray) -> np.ndarray | None:
    n = B0.shape[0]
    eye = np.eye(n)
    Q2 = np.kron(B1, eye)
    Q1 = np.kron(B0, eye) + np.kron(eye, B0)
    Q0 = np.kron(eye, B1)
    for z0 in (_Z0, -0.5 * _Z0.conjugate() + 0.1j):
        P = Q2 * z0**2 + Q1 * z0 + Q0
        dP = 2 * z0 * Q2 + Q1
        if np.linalg.cond(P) > 1e14:
            continue
        m = n * n
        C1 = np.linalg.solve(P, dP)
        C0 = np.linalg.solve(P, Q2.astype(complex))
        comp = np.zeros((2 * m, 2 * m), dtype=complex)
        comp[:m, m:] = np.eye(m)
        comp[m:, :m] = -C0
        comp[m:, m:] = -C1
        mu = np.linalg.eigvals(comp)
        mu = mu[np.abs(mu) > 1e-300]
        z = z0 + 1.0 / mu
        return z[np.abs(np.abs(z) - 1.0) < 1e-3]
    return None


def critical_delay_info(A0, A1) -> CriticalDelayResult:
    """Critical delay of eq. (21) with diagnostics (NumPy; not traceable).

    Args:
        A0, A1: ``(n, n)`` real matrices (1/s).
    """
    A0, A1 = check_system(A0, A1)
    A0, A1 = np.asarray(A0, float), np.asarray(A1, float)
    B0, B1, nz = deflate_structural_zeros(A0, A1)
    if B0.shape[0] == 0:
        return CriticalDelayResult(np.inf, np.nan, False, 0.0, nz, (), "all_structural")
    scale = np.linalg.norm(B0, 2) + np.linalg.norm(B1, 2)
    eig0 = np.linalg.eigvals(B0 + B1)
    absc0 = float(np.max(eig0.real))
    if absc0 >= -1e3 * np.finfo(float).eps * scale:
        return CriticalDelayResult(0.0, np.nan, False, absc0, nz, (), "unstable_at_zero")
    crossings = _crossings(B0, B1, scale)
    if crossings is None:
        return CriticalDelayResult(np.nan, np.nan, True, absc0, nz, (), "singular_pencil")
    if not crossings:
        return CriticalDelayResult(np.inf, np.nan, True, absc0, nz, (), "delay_independent")
    tau_c, om_c, _ = crossings[0]
    return CriticalDelayResult(float(tau_c), float(om_c), True, absc0, nz, tuple(crossings), "ok")


def _crossings(B0, B1, scale):
    """Verified imaginary-axis crossings ``[(tau_0, omega, direction)]`` of the deflated system,
    sorted; ``None`` if the Kronecker pencil is singular."""
    zs = _unit_circle_z(B0, B1)
    if zs is None:
        return None
    crossings = []
    for z in zs:
        z = z / abs(z)
        lam = np.linalg.eigvals(B0 + B1 * z)
        for lm in lam:
            omega = lm.imag
            if omega <= 0 or abs(lm.real) > 1e-4 * (abs(lm) + 1e-8 * scale):
                continue
            tau = np.mod(-np.angle(z), 2 * np.pi) / omega
            s = 1j * omega
            ok = False
            for _ in range(30):  # Newton on Re s(tau) = 0
                s = _polish(s, B0, B1, tau)
                bwd, dsdtau = _root_info(s, B0, B1, tau)
                if not (np.isfinite(s) and np.isfinite(dsdtau)) or dsdtau.real == 0:
                    break
                dtau = -s.real / dsdtau.real
                tau = tau + dtau
                if abs(dtau) <= 1e-14 * max(tau, 1e-300) or abs(s.real) < 1e-15 * abs(s):
                    ok = True
                    break
            if not ok or not np.isfinite(tau) or tau <= 0:
                continue
            s = _polish(s, B0, B1, tau)
            bwd, dsdtau = _root_info(s, B0, B1, tau)
            if bwd > 1e-10 or abs(s.real) > 1e-8 * (abs(s) + 1.0):
                continue
            w = abs(s.imag)
            tau0 = np.mod(tau, 2 * np.pi / w) if w > 0 else tau
            if tau0 <= 0:
                tau0 = tau
            crossings.append((float(tau0), float(w), int(np.sign(dsdtau.real))))
    unique: list[tuple[float, float, int]] = []
    for c in sorted(crossings):
        if not any(
            abs(c[0] - u[0]) <= 1e-9 * u[0] and abs(c[1] - u[1]) <= 1e-9 * u[1] for u in unique
        ):
            unique.append(c)
    return unique


def crossing_delays(A0, A1, tau_max: float, max_count: int = 4096) -> np.ndarray | None:
    """Every delay in ``(0, tau_max]`` at which a root of eq. (21) is on the imaginary axis.

    The crossing formula above: for each verified crossing ``(tau_0, omega)`` the delays
    ``tau_0 + 2 pi j / omega``, ``j >= 0``; sorted, at most ``max_count`` (the smallest). Also
    for systems unstable at ``tau = 0`` (whose :func:`critical_delay_info` is 0 and lists no
    crossings). ``None`` if the Kronecker pencil is singular (the crossings are then unknown).
    Roots at ``s = 0`` for every delay (structural zeros) are not crossings. NumPy, host only.
    """
    A0, A1 = check_system(A0, A1)
    B0, B1, _ = deflate_structural_zeros(np.asarray(A0, float), np.asarray(A1, float))
    if B0.shape[0] == 0:
        return np.zeros(0)
    crossings = _crossings(B0, B1, np.linalg.norm(B0, 2) + np.linalg.norm(B1, 2))
    if crossings is None:
        return None
    out = []
    for tau0, omega, _ in crossings:
        j = np.arange(max_count)
        t = tau0 + 2 * np.pi * j / omega
        out.append(t[t <= tau_max])
    out = np.sort(np.concatenate(out)) if out else np.zeros(0)
    return out[:max_count]


def _critical_delay_np(A0, A1):
    return np.asarray(critical_delay_info(A0, A1).tau, dtype=np.float64)


def critical_delay(A0: Array, A1: Array) -> Array:
    """Smallest delay ``tau >= 0`` (s) at which system (21) loses exponential stability.

    ``0`` if unstable (or marginal) at ``tau = 0``; ``inf`` if stable for every delay; ``nan``
    if the eigenvalue method failed. Works under ``jit`` and ``vmap`` (via ``pure_callback``,
    sequential over a batch); not differentiable. See :func:`critical_delay_info` for the
    crossing frequency and diagnostics.

    Args:
        A0, A1: ``(n, n)`` real matrices (1/s).
    """
    A0, A1 = check_system(A0, A1)
    out = jax.ShapeDtypeStruct((), jnp.float64 if jax.config.x64_enabled else jnp.float32)
    return jax.pure_callback(
        lambda a, b: _critical_delay_np(a, b).astype(out.dtype),
        out,
        A0,
        A1,
        vmap_method="sequential",
    )
