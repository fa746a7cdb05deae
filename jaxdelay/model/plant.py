"""The manipulator coupled with its DC-motor actuators: eqs. (10)-(11).

State ``x = (q_1, q_1', ..., q_n, q_n')`` (interleaved, as in the paper) and input
``u = (U_1, ..., U_n)`` motor voltages [V]. Each actuator obeys eq. (6),
``theta_i'' = a22_i theta_i' + b2_i U_i + d2_i M_i``, with ``theta_i = t_i q_i`` and the actuator
load ``M_i = tau_gen,i`` (the paper's coupling), and the chain obeys eq. (8),
``H q'' + h = tau_gen``. Eliminating tau_gen gives

    (T - D H(q)) q'' = a T q' + b U + D h(q, q'),          T = diag(t), D = diag(d2), ...

which is eq. (10)-(11) solved for q''. Eq. (11) as printed, ``A + F (I - H T F)^{-1} H T A``, is
the same expression for ``q_i = t_i theta_i`` (the push-through identity
``F (I - H F)^{-1} = (I - F H)^{-1} F`` turns one into the other); the text states
``theta_i = t_i q_i``. The two readings agree for the default ``t_i = 1``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.model.actuator import DCMotors
from jaxdelay.model.chain import OpenChain
from jaxdelay.validate import check_finite, check_vector, is_concrete


def split_state(x: Array) -> tuple[Array, Array]:
    """``x = (q_1, q_1', ..., q_n, q_n')`` -> ``(q, q')``, each ``(..., n)``."""
    pairs = x.reshape(*x.shape[:-1], -1, 2)
    return pairs[..., 0], pairs[..., 1]


def join_state(q: Array, qd: Array) -> Array:
    """``(q, q')`` -> interleaved state ``(q_1, q_1', ..., q_n, q_n')``."""
    return jnp.stack([q, qd], axis=-1).reshape(*q.shape[:-1], -1)


class Plant(eqx.Module):
    """Robot plus actuators, x' = f(x, u) of eq. (10).

    Args:
        chain: the open kinematic chain (n joints).
        motors: one DC motor per joint.
        transfer: ``(n,)`` transfer coefficients t_i with theta_i = t_i q_i [rad per m or
            rad per rad], nonzero; default 1 (the motor angle equals the joint coordinate,
            which is what the reflected inertia N_v N_m J_M of eq. 19 assumes).
    """

    chain: OpenChain
    motors: DCMotors
    transfer: Array

    def __init__(self, chain: OpenChain, motors: DCMotors, transfer=None):
        if not isinstance(chain, OpenChain):
            raise ValueError(f"chain must be an OpenChain; got {type(chain).__name__}")
        if not isinstance(motors, DCMotors):
            raise ValueError(f"motors must be DCMotors; got {type(motors).__name__}")
        if motors.n != chain.n:
            raise ValueError(
                f"motors has {motors.n} actuators but chain has {chain.n} joints; "
                "one motor per joint is required"
            )
        self.chain = chain
        self.motors = motors
        if transfer is None:
            self.transfer = jnp.ones(chain.n)
        else:
            self.transfer = check_vector("transfer", transfer, chain.n)
            check_finite("transfer", self.transfer)
            if is_concrete(self.transfer) and bool(jnp.any(self.transfer == 0)):
                raise ValueError(f"transfer must be nonzero; got {self.transfer.tolist()}")

    @property
    def n(self) -> int:
        """Number of joints; the state has 2n entries."""
        return self.chain.n

    def accelerations(self, q: Array, qd: Array, u: Array) -> Array:
        """q'' ``(n,)`` of the coupled robot-actuator system for voltages ``u`` ``(n,)``.

        Its derivatives (``jax.jvp``, ``jax.jacfwd``, and reverse mode through them) use the
        implicit function theorem instead of differentiating the linear solve; see
        :func:`_coupled_accelerations`.
        """
        return _coupled_accelerations(self, q, qd, u)

    def joint_torques(self, q: Array, qd: Array, u: Array) -> Array:
        """tau_gen ``(n,)`` that the actuators deliver to the chain (eq. 8's right-hand side)."""
        return self.chain.inverse_dynamics(q, qd, self.accelerations(q, qd, u))

    def __call__(self, x: Array, u: Array) -> Array:
        """x' = f(x, u), eq. (10); ``x`` ``(2n,)``, ``u`` ``(n,)`` -> ``(2n,)``."""
        if jnp.shape(x) != (2 * self.n,):
            raise ValueError(
                f"x must have shape ({2 * self.n},) = (q1, q1', ..., q{self.n}, "
                f"q{self.n}'); got shape {jnp.shape(x)}"
            )
        if jnp.shape(u) != (self.n,):
            raise ValueError(
                f"u must have shape ({self.n},) (one voltage per joint); got shape {jnp.shape(u)}"
            )
        q, qd = split_state(x)
        return join_state(qd, self.accelerations(q, qd, u))


def _coupled_matrix(plant: Plant, q: Array, qd: Array) -> tuple[Array, Array]:
    """``(T - D H(q), D h(q, q'))``: the left-hand matrix of eq. (10)-(11) solved for q''."""
    d = plant.motors.d2()
    H, h = plant.chain.dynamics_terms(q, qd)
    return jnp.diag(plant.transfer) - d[:, None] * H, d * h


def _residual(plant: Plant, q: Array, qd: Array, u: Array, qdd: Array) -> Array:
    """R = T q'' - a T q' - b U - D (H q'' + h), zero at the coupled accelerations."""
    t, m = plant.transfer, plant.motors
    tau = plant.chain.inverse_dynamics(q, qd, qdd)
    return t * qdd - m.a22() * t * qd - m.b2() * u - m.d2() * tau


def solve_coupled(plant: Plant, q: Array, qd: Array, u: Array) -> Array:
    """Solve ``(T - D H) q'' = a T q' + b U + D h`` (eqs. 10-11) for q''.

    Plain autodiff differentiates this through the linear solve; :meth:`Plant.accelerations`
    is the same function with the cheaper implicit-function derivative rule.
    """
    lhs, dh = _coupled_matrix(plant, q, qd)
    m = plant.motors
    return jnp.linalg.solve(lhs, m.a22() * plant.transfer * qd + m.b2() * u + dh)


_coupled_accelerations = eqx.filter_custom_jvp(solve_coupled)


@_coupled_accelerations.def_jvp
def _coupled_accelerations_jvp(primals, tangents):
    """d q'' = -(T - D H)^{-1} dR, with dR the derivative of :func:`_residual` at fixed q''.

    The implicit function theorem on R(theta, q'') = 0 (theta: state, input, model parameters).
    The state part of dR is ``-a T dq' - b dU - D (dtau/dq dq + dtau/dq' dq')`` with the
    Newton-Euler derivatives in closed form (:meth:`OpenChain.inverse_dynamics_derivatives`);
    parameter tangents, when there are any, go through ``jax.jvp`` of the residual. One solve
    gives q'' and (T - D H)^{-1}, which serves every tangent (``jax.jacfwd`` batches them): several
    times cheaper than differentiating the linear solve and the recursions.
    """
    plant, q, qd, u = primals
    t_plant, t_q, t_qd, t_u = tangents
    m = plant.motors
    lhs, dh = _coupled_matrix(plant, q, qd)
    n = q.shape[0]
    # one solve gives q'' and (T - D H)^{-1}, which then maps every tangent with a matvec
    rhs = m.a22() * plant.transfer * qd + m.b2() * u + dh
    sol = jnp.linalg.solve(lhs, jnp.concatenate([rhs[:, None], jnp.eye(n, dtype=rhs.dtype)], 1))
    qdd, lhs_inv = sol[:, 0], sol[:, 1:]
    d = m.d2()
    minus_dr = jnp.zeros_like(qdd)
    if t_q is not None or t_qd is not None:  # d/du alone needs no Newton-Euler derivatives
        dtau_dq, dtau_dqd = plant.chain.inverse_dynamics_derivatives(q, qd, qdd)
    if t_q is not None:
        minus_dr = minus_dr + d * (dtau_dq @ t_q)
    if t_qd is not None:
        minus_dr = minus_dr + d * (dtau_dqd @ t_qd) + m.a22() * plant.transfer * t_qd
    if t_u is not None:
        minus_dr = minus_dr + m.b2() * t_u
    if jax.tree_util.tree_leaves(t_plant):
        _, dr_params = eqx.filter_jvp(lambda p: _residual(p, q, qd, u, qdd), (plant,), (t_plant,))
        minus_dr = minus_dr - dr_params
    return qdd, lhs_inv @ minus_dr
