"""Open kinematic chains of prismatic and revolute joints; dynamics by autodiff of the Lagrangian.

Implements the manipulator part of the paper: the Lagrange-Euler equations (4), written as eq. (8),

    H(q) q'' + h(q, q') = tau_gen,

with H the inertia matrix and h the Coriolis/centrifugal and gravity terms. Nothing is derived by
hand per robot: H is the Hessian of the kinetic energy with respect to q', and

    h(q, q') = (d/dq (H(q) q')) q' - dT/dq + dV/dq,

both obtained with JAX autodiff from forward kinematics.

Kinematic convention (all vectors given in the base frame at the zero configuration q = 0):

* joint i sits at the origin ``o_i`` (``o_1 = base``); its axis is the unit vector ``axes[i]``
  expressed in the frame of link i-1;
* a prismatic joint translates link i by ``q_i * axes[i]``; a revolute joint rotates link i by
  ``q_i`` (right-handed) about ``axes[i]``;
* ``link_vectors[i]`` goes from joint i to joint i+1 and ``com[i]`` from joint i to the centre of
  mass of link i, both fixed in link i's frame; ``o_{n+1}`` is the end effector;
* ``inertias[i]`` is link i's inertia tensor about its centre of mass, in link i's frame.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.model._checks import (
    check_array,
    check_finite,
    check_positive,
    check_vector,
    is_concrete,
    warn_if_float32,
)

PRISMATIC = "P"
REVOLUTE = "R"
_JOINT_NAMES = {
    "P": PRISMATIC,
    "prismatic": PRISMATIC,
    "R": REVOLUTE,
    "revolute": REVOLUTE,
}


def rotation(axis: Array, angle: Array) -> Array:
    """Rotation matrix about the unit vector ``axis`` by ``angle`` [rad] (Rodrigues' formula)."""
    k = jnp.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=axis.dtype,
    )
    return jnp.eye(3, dtype=axis.dtype) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


class Kinematics(eqx.Module):
    """Forward kinematics of an open chain at one configuration.

    Attributes:
        joint_origins: ``(n + 1, 3)`` positions of joints 1..n and of the end effector [m].
        rotations: ``(n, 3, 3)`` orientation of each link frame in the base frame.
        com: ``(n, 3)`` positions of the links' centres of mass [m].
    """

    joint_origins: Array
    rotations: Array
    com: Array

    @property
    def end_effector(self) -> Array:
        """Position of the end effector, ``(3,)`` [m]."""
        return self.joint_origins[-1]


class OpenChain(eqx.Module):
    """A serial chain of n prismatic/revolute joints with rigid links (SI units).

    Args:
        joint_types: sequence of ``"P"``/``"R"`` (or ``"prismatic"``/``"revolute"``), length n.
        axes: ``(n, 3)`` joint axes, nonzero (normalised here).
        link_vectors: ``(n, 3)`` joint i -> joint i+1 in link i's frame [m].
        com: ``(n, 3)`` joint i -> centre of mass of link i in link i's frame [m].
        masses: ``(n,)`` link masses [kg], > 0.
        inertias: ``(n, 3, 3)`` symmetric positive semi-definite inertia tensors about the centres
            of mass [kg m^2]; ``None`` for point masses.
        gravity: ``(3,)`` gravitational acceleration in the base frame [m/s^2].
        base: ``(3,)`` position of joint 1 [m].
    """

    joint_types: tuple[str, ...] = eqx.field(static=True)
    axes: Array
    link_vectors: Array
    com_offsets: Array
    masses: Array
    inertias: Array
    gravity: Array
    base: Array

    def __init__(
        self,
        joint_types,
        axes,
        link_vectors,
        com,
        masses,
        inertias=None,
        gravity=(0.0, 0.0, -9.81),
        base=(0.0, 0.0, 0.0),
    ):
        warn_if_float32("OpenChain")
        if isinstance(joint_types, str):
            joint_types = tuple(joint_types)
        types = []
        for i, jt in enumerate(joint_types):
            if jt not in _JOINT_NAMES:
                raise ValueError(
                    f"joint_types[{i}] = {jt!r} is not a known joint type; allowed: "
                    "'P'/'prismatic' or 'R'/'revolute'"
                )
            types.append(_JOINT_NAMES[jt])
        n = len(types)
        if n == 0:
            raise ValueError("joint_types must name at least one joint")
        self.joint_types = tuple(types)
        axes = check_array("axes", axes, (n, 3))
        self.link_vectors = check_array("link_vectors", link_vectors, (n, 3))
        self.com_offsets = check_array("com", com, (n, 3))
        self.masses = check_vector("masses", masses, n)
        self.inertias = (
            jnp.zeros((n, 3, 3))
            if inertias is None
            else check_array("inertias", inertias, (n, 3, 3))
        )
        self.gravity = check_array("gravity", gravity, (3,))
        self.base = check_array("base", base, (3,))
        for name, attr in (
            ("link_vectors", "link_vectors"),
            ("com", "com_offsets"),
            ("masses", "masses"),
            ("inertias", "inertias"),
            ("gravity", "gravity"),
            ("base", "base"),
        ):
            check_finite(name, getattr(self, attr))
        check_finite("axes", axes)
        check_positive("masses", self.masses)
        if is_concrete(axes):
            norms = np.linalg.norm(np.asarray(axes), axis=1)
            if np.any(norms < 1e-12):
                raise ValueError(f"axes must be nonzero vectors; got norms {norms.tolist()}")
        if is_concrete(self.inertias):
            _check_inertias(np.asarray(self.inertias))
        self.axes = axes / jnp.linalg.norm(axes, axis=1, keepdims=True)

    @classmethod
    def from_urdf(cls, urdf, *, base=None, tip=None, gravity=(0.0, 0.0, -9.81)) -> OpenChain:
        """The serial chain from link ``base`` to link ``tip`` of a URDF robot (a path or the XML).

        Fixed joints are merged into their parent link and joints off the chain locked at zero;
        see :func:`jaxdelay.model.urdf.load_urdf`, which also returns the joint names and limits.
        """
        from jaxdelay.model.urdf import load_urdf  # urdf.py builds on this module

        return load_urdf(urdf, base=base, tip=tip, gravity=gravity).chain

    @property
    def n(self) -> int:
        """Number of joints (degrees of freedom)."""
        return len(self.joint_types)

    def forward_kinematics(self, q: Array) -> Kinematics:
        """Positions and orientations of every link frame at configuration ``q`` ``(n,)``."""
        if jnp.shape(q) != (self.n,):
            raise ValueError(f"q must have shape ({self.n},); got shape {jnp.shape(q)}")
        origin = self.base
        rot = jnp.eye(3, dtype=self.base.dtype)
        origins, rotations, coms = [origin], [], []
        for i, jt in enumerate(self.joint_types):
            axis_world = rot @ self.axes[i]
            if jt == PRISMATIC:
                link_base = origin + q[i] * axis_world
            else:
                link_base = origin
                rot = rot @ rotation(self.axes[i], q[i])
            coms.append(link_base + rot @ self.com_offsets[i])
            origin = link_base + rot @ self.link_vectors[i]
            origins.append(origin)
            rotations.append(rot)
        return Kinematics(jnp.stack(origins), jnp.stack(rotations), jnp.stack(coms))

    def end_effector(self, q: Array) -> Array:
        """End-effector position ``(3,)`` [m] at configuration ``q``."""
        return self.forward_kinematics(q).end_effector

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        """T(q, q') [J]: translational energy of each centre of mass plus rotational energy."""
        kin, dkin = jax.jvp(self.forward_kinematics, (q,), (qd,))
        v = dkin.com
        # body-frame angular velocity: hat(w_b) = R^T R'
        w_hat = jnp.einsum("nji,njk->nik", kin.rotations, dkin.rotations)
        w = jnp.stack([w_hat[:, 2, 1], w_hat[:, 0, 2], w_hat[:, 1, 0]], axis=-1)
        translational = 0.5 * jnp.sum(self.masses * jnp.sum(v * v, axis=-1))
        rotational = 0.5 * jnp.einsum("ni,nij,nj->", w, self.inertias, w)
        return translational + rotational

    def potential_energy(self, q: Array) -> Array:
        """V(q) [J] of the links in the gravity field (zero at the base height)."""
        com = self.forward_kinematics(q).com
        return -jnp.sum(self.masses * (com @ self.gravity))

    def inertia_matrix(self, q: Array) -> Array:
        """H(q) of eq. (8), ``(n, n)`` [kg or kg m^2]: the Hessian of T with respect to q'.

        Computed from the kinematic Jacobians (autodiff of the forward kinematics),
        H = sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i, which is that Hessian term by term and
        compiles faster than differentiating T twice.
        """
        kin = self.forward_kinematics(q)
        jac = jax.jacfwd(self.forward_kinematics)(q)
        jv = jac.com  # (links, 3, n)
        w_hat = jnp.einsum("lji,ljkn->likn", kin.rotations, jac.rotations)
        jw = jnp.stack([w_hat[:, 2, 1], w_hat[:, 0, 2], w_hat[:, 1, 0]], axis=1)  # (links, 3, n)
        translational = jnp.einsum("l,lin,lim->nm", self.masses, jv, jv)
        rotational = jnp.einsum("lin,lij,ljm->nm", jw, self.inertias, jw)
        return translational + rotational

    def bias_forces(self, q: Array, qd: Array) -> Array:
        """h(q, q') of eq. (8), ``(n,)`` [N or N m]: Coriolis/centrifugal plus gravity terms."""
        _, dHqd = jax.jvp(lambda qq: self.inertia_matrix(qq) @ qd, (q,), (qd,))
        dT_dq = jax.grad(self.kinetic_energy, argnums=0)(q, qd)
        dV_dq = jax.grad(self.potential_energy)(q)
        return dHqd - dT_dq + dV_dq

    def forward_dynamics(self, q: Array, qd: Array, tau: Array) -> Array:
        """q'' from eq. (8) for generalized forces ``tau`` ``(n,)``."""
        return jnp.linalg.solve(self.inertia_matrix(q), tau - self.bias_forces(q, qd))

    def energy(self, q: Array, qd: Array) -> Array:
        """Total mechanical energy T + V [J]."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)


def _check_inertias(inertias: np.ndarray) -> None:
    for i, inertia in enumerate(inertias):
        if not np.allclose(inertia, inertia.T, rtol=1e-10, atol=1e-14):
            raise ValueError(f"inertias[{i}] must be symmetric; got {inertia.tolist()}")
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] < -1e-12 * max(1.0, abs(eig[-1])):
            raise ValueError(
                f"inertias[{i}] must be positive semi-definite; its eigenvalues are {eig.tolist()}"
            )
