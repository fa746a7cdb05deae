r"""Linearisation of the delayed closed loop by forward-mode autodiff: the paper's eqs. (12)-(13).

The loop of :class:`jaxdelay.ClosedLoop` is ``y'(t) = F(t, y(t), y(t - tau))`` with
``y = (x, z)``: the plant state ``x = (q_1, q_1', ..., q_n, q_n')`` of eq. (10) and the
controller's internal state ``z``. Around a nominal point ``(t*, y*, y_d*)`` the first-order
Taylor expansion is

.. math:: \delta y'(t) = A_{L0}\, \delta y(t) + A_{L1}\, \delta y(t - \tau) + r,
   \qquad A_{L0} = \partial F / \partial y, \quad A_{L1} = \partial F / \partial y_d,

with ``r = F(t*, y*, y_d*)`` (zero at an equilibrium), i.e. system (21) of the paper with
``A_L = (A_L0, A_L1)`` of eq. (13). The plant's input matrix ``B_L = df/du`` at the nominal
state and voltage is returned as well. Everything is one ``jax.jacfwd``; nothing is derived by
hand per robot or controller.

The paper obtains eq. (12) by a Taylor expansion of eq. (10) "around the nominal point" with the
deviation ``q(t) - q(t - tau)``; the matrices here are the exact Jacobians of the model the
library simulates (the nonlinear coupling of eq. 11 included), so they can be compared with the
printed ones (:func:`jaxdelay.paper.paper_matrices`) entry by entry.

**The nominal point** (``at``). By default (``at="equilibrium"``) the reference is held at its
value q_r(t) (velocity and acceleration zero) and the loop's true equilibrium y* is found by
Newton's method on

.. math:: G(y) = F(t, y, y) = 0, \qquad y_{k+1} = y_k - (A_{L0} + A_{L1})(y_k)^{-1} G(y_k),

started at rest on the reference (where gravity is absent or compensated, that start is already
the equilibrium and Newton does not move it). Under gravity a PD law without compensation
settles short of q_r (``Kp e = -d2 g(q_r - e) / b2``, :mod:`jaxdelay.control.gravity`), and a
PID's integrator holds ``z* != 0``: "at rest on the reference" is then not an equilibrium and
system (21) linearised there has a constant forcing r. ``at="rest"`` keeps that point (the
library's behaviour before equilibria were found), and an explicit ``y`` is taken as given.
A Python warning names the residual |r| whenever a concrete linearisation is off-equilibrium.

Newton runs a fixed number of iterations (jit-able, vmap-able); its convergence flag and the
residual norm are in the result. Gradients of y* reach the loop's parameters by the implicit
function theorem, dy*/dp = -(A_L0 + A_L1)^{-1} dG/dp (one Newton step with a stopped
Jacobian from the converged point), so ``jax.grad`` of a stability metric sees the equilibrium
move with the gains.

**Module name.** This module is ``jaxdelay.loop.linearization``; the package exports the function
as ``jaxdelay.linearize`` (a module of that name would be shadowed by the function).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.loop.closed_loop import ClosedLoop, rest_state
from jaxdelay.reference.base import AbstractReference
from jaxdelay.validate import check_finite, check_int, is_concrete

__all__ = [
    "POINTS",
    "Equilibrium",
    "Linearization",
    "equilibrium",
    "held_loop",
    "linearize",
    "nominal_state",
]

#: the nominal points :func:`linearize` can choose by itself (``at=``)
POINTS = ("equilibrium", "rest")


class Linearization(eqx.Module):
    """The loop linearised at one nominal point (eqs. 12-13), for system (21).

    Attributes:
        A0: ``(m, m)`` A_L0 = dF/dy(t) [1/s], m = 2n + (controller state size).
        A1: ``(m, m)`` A_L1 = dF/dy(t - tau) [1/s].
        B: ``(2n, n)`` B_L = df/du of the plant at the nominal state and voltage
            [(m/s^2 or rad/s^2) per V in the velocity rows].
        t: nominal time [s].  y: ``(m,)`` nominal y(t).  y_delayed: ``(m,)`` nominal y(t - tau).
        u: ``(n,)`` nominal voltages [V].
        residual: ``(m,)`` F(t, y, y_delayed) (with the reference held at q_r(t) when the point
            is the equilibrium); zero iff the nominal point is an equilibrium.
        converged: whether the point is an equilibrium: Newton converged (``at="equilibrium"``)
            or the residual norm is within the tolerance (a given point or ``at="rest"``).
        n: number of joints (static).
    """

    A0: Array
    A1: Array
    B: Array
    t: Array
    y: Array
    y_delayed: Array
    u: Array
    residual: Array
    converged: Array
    n: int = eqx.field(static=True)

    @property
    def size(self) -> int:
        """Length m of the loop state y = (x, z)."""
        return self.A0.shape[0]

    @property
    def residual_norm(self) -> Array:
        """||F(t, y, y_delayed)||_2 (same mixed units as y': m/s, rad/s, m/s^2, rad/s^2, ...)."""
        return jnp.linalg.norm(self.residual)

    @property
    def plant_block(self) -> tuple[Array, Array]:
        """The ``(2n, 2n)`` blocks of A0 and A1 acting on the plant state x (z held fixed)."""
        k = 2 * self.n
        return self.A0[:k, :k], self.A1[:k, :k]

    def joint_delays(self, groups) -> tuple[Array, Array]:
        """System (21) with a sensing delay per group of joints, ``x' = A0 x + sum_k A1[k] x(t -
        tau_k)``: returns ``(A0, A1)`` with ``A1`` ``(len(groups), m, m)``.

        ``groups``: sequences of 0-based joint indices, each joint in exactly one. ``A1[k]``
        holds the columns of A_L1 of group ``k``'s positions and velocities; the controller's
        own states (never measured, so their columns of A_L1 are zero) stay with group 0. The
        stacked matrices sum to A_L1, so equal delays give the one-delay system.
        """
        flat = [int(j) for g in groups for j in g]
        if sorted(flat) != list(range(self.n)):
            raise ValueError(
                f"groups must hold every joint 0..{self.n - 1} exactly once; got {list(groups)}"
            )
        m = self.size
        owner = [0] * m  # controller states (indices >= 2n) with group 0
        for k, g in enumerate(groups):
            for j in g:
                owner[2 * int(j)] = owner[2 * int(j) + 1] = k
        masks = jnp.asarray([[o == k for o in owner] for k in range(len(groups))], self.A1.dtype)
        return self.A0, masks[:, None, :] * self.A1[None]

    def sensing_and_actuation(self) -> tuple[Array, Array]:
        """System (21) with the measurement delayed by ``tau_s`` and the command by ``tau_a``
        (``u`` computed from ``y(t - tau_s)`` and applied at ``t + tau_a``): returns ``(A0, A1)``
        with ``A1`` ``(3, m, m)`` for the delays ``(tau_a, tau_s, tau_s + tau_a)``.

        The plant rows of A_L1 (through ``u``) see ``tau_s + tau_a``; the plant rows of A_L0 on
        the controller's states (``u`` from ``z``) see ``tau_a``; the controller's rows of A_L1
        (``z'`` from the measurement) see ``tau_s``. The equilibrium does not move with the
        delays. Every feedback path runs through both delays, so for a controller that is linear
        between its measurement and its command the characteristic equation depends on
        ``tau_s + tau_a`` only.
        """
        p = 2 * self.n
        A0 = self.A0.at[:p, p:].set(0.0)
        zero = jnp.zeros_like(self.A1)
        actuation = zero.at[:p, p:].set(self.A0[:p, p:])
        sensing = zero.at[p:].set(self.A1[p:])
        both = zero.at[:p].set(self.A1[:p])
        return A0, jnp.stack([actuation, sensing, both])


class Equilibrium(eqx.Module):
    """Result of :func:`equilibrium`: y* ``(m,)``, ``converged``, ``residual_norm`` ||G(y*)||,
    ``iterations`` (Newton steps taken before the test first passed; the fixed count if never)."""

    y: Array
    converged: Array
    residual_norm: Array
    iterations: Array


class _HeldReference(AbstractReference):
    """q_r(t) frozen at one value: the constant reference whose equilibrium is sought."""

    q: Array

    def position(self, t):
        return self.q + 0.0 * t


def held_loop(loop: ClosedLoop, t) -> ClosedLoop:
    """``loop`` with its reference held at q_r(t) (q_r' = q_r'' = 0)."""
    return ClosedLoop(loop.plant, loop.controller, _HeldReference(loop.reference(t).q))


def nominal_state(loop: ClosedLoop, t=0.0) -> Array:
    """y = (x, z) at rest on the reference at time ``t``: x = (q_r(t), 0), z = 0; ``(m,)``."""
    x = rest_state(loop.reference, t)
    return jnp.concatenate([x, jnp.zeros(loop.controller.state_size, dtype=x.dtype)])


def _tolerance(y, rtol, atol):
    return atol + rtol * jnp.max(jnp.abs(y))


def _newton(loop, t, y0, iterations, rtol, atol):
    """Fixed-count Newton on G(y) = F(t, y, y); a step that is not finite is not taken.

    Each iteration takes G(y) from the primal of the Jacobian's forward pass (one evaluation,
    not two), and the derivative of the root is :func:`_root`'s rule, so the compiled program
    holds the loop's Jacobian once: a smaller program to compile."""
    frozen = jax.lax.stop_gradient(loop)  # the iterations need no derivatives (see _root)

    def value(v):
        r = frozen(t, v, v)
        return r, r

    def body(_, carry):
        y, done, count = carry
        J, r = jax.jacfwd(value, has_aux=True)(y)
        ok = jnp.linalg.norm(r) <= _tolerance(y, rtol, atol)
        done = done | ok
        count = count + jnp.where(done, 0, 1)
        step = jnp.linalg.solve(J, r)
        step = jnp.where(jnp.all(jnp.isfinite(step)) & ~done, step, 0.0)
        return y - step, done, count

    start = (jax.lax.stop_gradient(y0), jnp.array(False), jnp.array(0))
    y, _, count = jax.lax.fori_loop(0, iterations, body, start)
    y = _root(loop, t, jax.lax.stop_gradient(y))
    r = jnp.linalg.norm(loop(t, y, y))
    return y, r <= _tolerance(y, rtol, atol), r, count


@eqx.filter_custom_jvp
def _root(loop, t, y):
    """The root ``y`` of G(y) = F(t, y, y), with the implicit-function derivative below."""
    return y


@_root.def_jvp
def _root_jvp(primals, tangents):
    """d y* = -J^{-1} dG/dp dp, J = dG/dy at the root (p: the loop's parameters and t); the
    same derivative as one Newton step from the stopped root with a stopped Jacobian."""
    loop, t, y = primals
    t_loop, t_t, _ = tangents
    has_loop = bool(jax.tree_util.tree_leaves(t_loop))
    if t_t is None and not has_loop:
        return y, jnp.zeros_like(y)
    if t_t is None:
        _, dG = eqx.filter_jvp(lambda lp: lp(t, y, y), (loop,), (t_loop,))
    elif not has_loop:
        _, dG = jax.jvp(lambda tt: loop(tt, y, y), (t,), (t_t,))
    else:
        _, dG = eqx.filter_jvp(lambda lp, tt: lp(tt, y, y), (loop, t), (t_loop, t_t))
    J = jax.jacfwd(lambda v: loop(t, v, v))(y)
    return y, -jnp.linalg.solve(J, dG)


def equilibrium(
    loop: ClosedLoop, t=0.0, y0=None, *, iterations: int = 20, rtol=1e-10, atol=1e-10
) -> Equilibrium:
    """The equilibrium y* of ``loop`` with its reference held at q_r(t): F(t, y*, y*) = 0.

    Newton's method (see the module docstring) from ``y0`` (default: at rest on the
    reference, :func:`nominal_state`) for a fixed number of ``iterations``; converged when
    ``||G(y)||_2 <= atol + rtol max|y|``. Works under ``jit``/``vmap``/``grad`` (gradients by
    the implicit-function theorem).
    """
    loop, t = _check_loop(loop, t)
    iterations = check_int("iterations", iterations, 1)
    held = held_loop(loop, t)
    y0 = nominal_state(loop, t) if y0 is None else _check_point("y0", y0, loop.size)
    y, ok, r, count = _newton_jit(held, t, y0, iterations, rtol, atol)
    return Equilibrium(y, ok, r, count)


def _check_loop(loop, t):
    if not isinstance(loop, ClosedLoop):
        raise ValueError(f"loop must be a jaxdelay.ClosedLoop; got {type(loop).__name__}")
    t = jnp.asarray(t, dtype=jnp.result_type(float))
    if t.shape != ():
        raise ValueError(f"t must be a scalar time [s]; got shape {t.shape}")
    return loop, t


def _check_point(name, value, m):
    arr = jnp.asarray(value, dtype=jnp.result_type(float))
    if arr.shape != (m,):
        raise ValueError(f"{name} must have shape ({m},) = the loop state (x, z); got {arr.shape}")
    return check_finite(name, arr)


_newton_jit = eqx.filter_jit(_newton)


@eqx.filter_jit
def _linearize(loop: ClosedLoop, t, y, y_delayed):
    A0, A1 = jax.jacfwd(loop, argnums=(1, 2))(t, y, y_delayed)
    u, _ = loop.inputs(t, y, y_delayed)
    x = y[: 2 * loop.plant.n]
    B = jax.jacfwd(loop.plant, argnums=1)(x, u)
    return A0, A1, B, u, loop(t, y, y_delayed)


def linearize(
    loop: ClosedLoop,
    t=0.0,
    y=None,
    y_delayed=None,
    *,
    at: str = "equilibrium",
    iterations: int = 20,
    rtol=1e-10,
    atol=1e-10,
    warn: bool = True,
) -> Linearization:
    """A_L0, A_L1, B_L of eqs. (12)-(13) at a nominal point, by ``jax.jacfwd``.

    Args:
        loop: the closed loop (plant + controller + reference), see :class:`jaxdelay.ClosedLoop`.
        t: nominal time [s] (the reference is evaluated there).
        y: ``(m,)`` nominal loop state y = (x, z), taken as given (``at`` is then not used);
            default: chosen by ``at``.
        y_delayed: ``(m,)`` nominal delayed state y(t - tau); default ``y`` (a steady point).
        at: the default point: ``"equilibrium"`` (default; Newton on F(t, y*, y*) = 0 with the
            reference held at q_r(t), see :func:`equilibrium`) or ``"rest"`` (at rest on the
            reference, :func:`nominal_state`; an equilibrium only where gravity is absent or
            compensated).
        iterations, rtol, atol: Newton's fixed iteration count and the test
            ``||F(t, y, y_delayed)||_2 <= atol + rtol max|y|`` that decides ``converged``.
        warn: issue a :class:`UserWarning` naming the residual when a concrete (not traced)
            linearisation is off-equilibrium.

    Returns:
        :class:`Linearization` with the residual and ``converged``. Works under
        ``jit``/``vmap``/``grad`` (the loop's gains are pytree leaves, so ``jax.grad`` of a
        function of ``A0, A1`` reaches them, through the equilibrium as well).
    """
    loop, t = _check_loop(loop, t)
    if at not in POINTS:
        raise ValueError(f"at must be one of {list(POINTS)}; got {at!r}")
    m = loop.size
    if y is not None:
        y, converged, hint = _check_point("y", y, m), None, "the given point"
    elif at == "rest":
        y, converged = nominal_state(loop, t), None
        hint = "at rest on the reference; at='equilibrium' finds the equilibrium"
    else:
        hint = "Newton did not converge: is there an equilibrium? raise iterations or give y"
        eq = equilibrium(loop, t, iterations=iterations, rtol=rtol, atol=atol)
        loop, y, converged = held_loop(loop, t), eq.y, eq.converged
    y_delayed = y if y_delayed is None else _check_point("y_delayed", y_delayed, m)
    A0, A1, B, u, r = _linearize(loop, t, y, y_delayed)
    if converged is None:
        converged = jnp.linalg.norm(r) <= _tolerance(y, rtol, atol)
    if warn and is_concrete((r, converged)) and not bool(converged):
        warnings.warn(
            f"linearize: the nominal point is not an equilibrium, residual ||F(t, y, y_d)|| = "
            f"{float(jnp.linalg.norm(r)):.3g} (F = {[float(v) for v in r]}); the linear "
            f"system (21) has a constant forcing there ({hint})",
            UserWarning,
            stacklevel=2,
        )
    return Linearization(A0, A1, B, t, y, y_delayed, u, r, converged, loop.plant.n)
