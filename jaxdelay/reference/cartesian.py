"""A smooth Cartesian end-effector path and its joint-space image by inverse kinematics.

The paper's Fig. 4 (the desired Cartesian trajectories over 20 s) is not reproduced in its text,
so :class:`LoopPath` is a documented stand-in: a closed loop that starts and ends at rest at the
end-effector position of q0,

    p(t) = p0 + (A_x sin phi, A_y (1 - cos phi), A_z sin^2(phi / 2)),
    phi = 2 pi s(t / T),   s(u) = 10 u^3 - 15 u^4 + 6 u^5 (zero velocity and acceleration at ends).

:func:`inverse_kinematics` maps any path to joint space on a grid of knots (Gauss-Newton with the
minimum-norm step, a fixed number of iterations, warm-started from the previous knot: pure JAX,
differentiable), with knot velocities q' = J^+ p'; :class:`TabulatedReference` interpolates the
knots with cubic Hermite polynomials.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.model.chain import OpenChain
from jaxdelay.reference.base import AbstractReference
from jaxdelay.solver.history import hermite
from jaxdelay.validate import check_array, check_finite


class LoopPath(eqx.Module):
    """Closed smooth path p(t) ``(3,)`` [m] of duration ``period`` [s] (stand-in for Fig. 4)."""

    start: Array
    amplitude: Array
    period: float = eqx.field(static=True)

    def __init__(self, start, amplitude=(0.03, 0.02, 0.01), period=20.0):
        self.start = check_array("start", start, (3,))
        self.amplitude = check_array("amplitude", amplitude, (3,))
        check_finite("start", self.start)
        check_finite("amplitude", self.amplitude)
        if not period > 0:
            raise ValueError(f"period must be > 0 [s]; got {period}")
        self.period = float(period)

    def __call__(self, t):
        u = jnp.clip(t / self.period, 0.0, 1.0)
        phi = 2 * jnp.pi * (10 * u**3 - 15 * u**4 + 6 * u**5)
        ax, ay, az = self.amplitude
        return self.start + jnp.stack(
            [ax * jnp.sin(phi), ay * (1 - jnp.cos(phi)), az * jnp.sin(0.5 * phi) ** 2]
        )


def _pinv_solve(J, v):
    """Minimum-norm solution of J x = v for a full-row-rank J (3 x n)."""
    return J.T @ jnp.linalg.solve(J @ J.T, v)


def inverse_kinematics(chain: OpenChain, path, ts: Array, q_start: Array, iterations: int = 8):
    """Joint positions and velocities that put the end effector on ``path`` at times ``ts``.

    Args:
        chain: the open chain (needs at least 3 joints whose Jacobian has full row rank).
        path: callable t -> ``(3,)`` end-effector position [m].
        ts: ``(K,)`` increasing knot times [s].
        q_start: ``(n,)`` initial guess at ``ts[0]``.
        iterations: Gauss-Newton iterations per knot.

    Returns:
        ``(q, qd, residual)``: ``(K, n)``, ``(K, n)`` and the largest position error [m].
    """

    def solve_knot(q, t):
        target = path(t)
        for _ in range(iterations):
            J = jax.jacfwd(chain.end_effector)(q)
            q = q + _pinv_solve(J, target - chain.end_effector(q))
        _, p_dot = jax.jvp(path, (t,), (jnp.ones_like(t),))
        qd = _pinv_solve(jax.jacfwd(chain.end_effector)(q), p_dot)
        err = jnp.linalg.norm(chain.end_effector(q) - target)
        return q, (q, qd, err)

    _, (q, qd, err) = jax.lax.scan(solve_knot, jnp.asarray(q_start, float), ts)
    return q, qd, jnp.max(err)


class TabulatedReference(AbstractReference):
    """Cubic-Hermite interpolation of joint positions and velocities on uniform knots.

    Outside ``[ts[0], ts[-1]]`` the end values are held.
    """

    t_first: float = eqx.field(static=True)
    spacing: float = eqx.field(static=True)
    q: Array
    qd: Array

    def __init__(self, t_first, spacing, q, qd):
        self.t_first, self.spacing = float(t_first), float(spacing)
        self.q, self.qd = jnp.asarray(q), jnp.asarray(qd)

    @classmethod
    def from_path(
        cls, chain: OpenChain, path, t1: float, q_start, knots: int = 401, iterations: int = 8
    ):
        """Tabulate ``path`` on ``knots`` uniform knots of [0, t1] by :func:`inverse_kinematics`."""
        if knots < 2:
            raise ValueError(f"knots must be >= 2; got {knots}")
        ts = jnp.linspace(0.0, t1, knots)
        q, qd, _ = inverse_kinematics(chain, path, ts, q_start, iterations)
        return cls(0.0, t1 / (knots - 1), q, qd)

    def position(self, t):
        last = self.q.shape[0] - 1
        s = jnp.clip((t - self.t_first) / self.spacing, 0.0, float(last))
        k = jnp.clip(jnp.floor(s).astype(int), 0, last - 1)
        return hermite(s - k, self.q[k], self.qd[k], self.q[k + 1], self.qd[k + 1], self.spacing)
