"""The autodiff Lagrangian of an open chain: the reference that the recursive algorithms are tested
against (and the model of jaxdelay before the composite-rigid-body / Newton-Euler rewrite).

Eq. (4) of the paper, written as eq. (8), ``H(q) q'' + h(q, q') = tau_gen``, derived by automatic
differentiation of the forward kinematics and nothing else:

    H(q)     = d^2 T / dq'^2 = sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i,
    h(q, q') = (d/dq (H(q) q')) q' - dT/dq + dV/dq,

with ``Jv_i, Jw_i`` the kinematic Jacobians of link i (``jax.jacfwd`` of
:meth:`OpenChain.forward_kinematics`) and T, V the chain's kinetic and potential energies. It
shares no code with :mod:`jaxdelay.model.chain`'s recursions beyond the forward kinematics, so
agreement of the two is a real check. It is slow (issue 9 measured 26 us per plant evaluation,
180-290 us per plant Jacobian on 2 CPU cores, 2.4 s / 5.4 s to compile): use it to check, not to
simulate.

``LagrangianChain`` (from :func:`lagrangian_reference`) is an :class:`OpenChain` whose
``inertia_matrix``, ``bias_forces``, ``gravity_forces`` and ``inverse_dynamics`` use these
formulas; :func:`lagrangian_plant` is the plant exactly as jaxdelay computed it before (that chain,
and autodiff through the linear solve of eqs. 10-11), the baseline the benchmarks measure.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jaxdelay.model.chain import OpenChain
from jaxdelay.model.plant import Plant, solve_coupled


def lagrangian_inertia_matrix(chain: OpenChain, q: Array) -> Array:
    """H(q) ``(n, n)`` as the Hessian of T in q', assembled from the kinematic Jacobians."""
    kin = chain.forward_kinematics(q)
    jac = jax.jacfwd(chain.forward_kinematics)(q)
    jv = jac.com  # (links, 3, n)
    # body-frame angular-velocity Jacobian: hat(w_b) = R^T dR/dq
    w_hat = jnp.einsum("lji,ljkn->likn", kin.rotations, jac.rotations)
    jw = jnp.stack([w_hat[:, 2, 1], w_hat[:, 0, 2], w_hat[:, 1, 0]], axis=1)  # (links, 3, n)
    translational = jnp.einsum("l,lin,lim->nm", chain.masses, jv, jv)
    rotational = jnp.einsum("lin,lij,ljm->nm", jw, chain.inertias, jw)
    return translational + rotational


def lagrangian_bias_forces(chain: OpenChain, q: Array, qd: Array) -> Array:
    """h(q, q') ``(n,)`` = (d/dq (H q')) q' - dT/dq + dV/dq, all by autodiff."""
    _, dHqd = jax.jvp(lambda qq: lagrangian_inertia_matrix(chain, qq) @ qd, (q,), (qd,))
    dT_dq = jax.grad(chain.kinetic_energy, argnums=0)(q, qd)
    dV_dq = jax.grad(chain.potential_energy)(q)
    return dHqd - dT_dq + dV_dq


class LagrangianChain(OpenChain):
    """An :class:`OpenChain` whose dynamics come from the autodiff Lagrangian (the reference)."""

    def inertia_matrix(self, q: Array) -> Array:
        """H(q) of eq. (8) by autodiff of the kinetic energy (reference formulation)."""
        self._check_q(q)
        return lagrangian_inertia_matrix(self, q)

    def bias_forces(self, q: Array, qd: Array) -> Array:
        """h(q, q') of eq. (8) by autodiff of the Lagrangian (reference formulation)."""
        self._check_q(q)
        return lagrangian_bias_forces(self, q, qd)

    def gravity_forces(self, q: Array) -> Array:
        """g(q) = dV/dq by autodiff of the potential energy (reference formulation)."""
        self._check_q(q)
        return jax.grad(self.potential_energy)(q)

    def dynamics_terms(self, q: Array, qd: Array) -> tuple[Array, Array]:
        """``(H(q), h(q, q'))`` by the reference formulation."""
        return self.inertia_matrix(q), self.bias_forces(q, qd)

    def inverse_dynamics(self, q: Array, qd: Array, qdd: Array) -> Array:
        """H(q) q'' + h(q, q') by the reference formulation."""
        return self.inertia_matrix(q) @ qdd + self.bias_forces(q, qd)

    def inverse_dynamics_derivatives(self, q, qd, qdd):
        """``(d tau / d q, d tau / d q')`` by ``jax.jacfwd`` of the reference."""
        return jax.jacfwd(self.inverse_dynamics, argnums=(0, 1))(q, qd, qdd)


def lagrangian_reference(chain: OpenChain) -> LagrangianChain:
    """The same chain (same parameters), with its dynamics from the autodiff Lagrangian."""
    return LagrangianChain(
        chain.joint_types,
        chain.axes,
        chain.link_vectors,
        chain.com_offsets,
        chain.masses,
        chain.inertias,
        chain.gravity,
        chain.base,
    )


class LagrangianPlant(Plant):
    """A :class:`Plant` computed as jaxdelay did before the recursive model: the autodiff
    Lagrangian chain and plain autodiff through the linear solve of eqs. (10)-(11)."""

    def accelerations(self, q: Array, qd: Array, u: Array) -> Array:
        """q'' by :func:`solve_coupled` over the chain's own H and h, no custom derivative."""
        return solve_coupled(self, q, qd, u)


def lagrangian_plant(plant: Plant) -> LagrangianPlant:
    """The same plant (same parameters), computed by the autodiff Lagrangian (the reference)."""
    return LagrangianPlant(lagrangian_reference(plant.chain), plant.motors, plant.transfer)
