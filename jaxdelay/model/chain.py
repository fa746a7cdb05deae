"""Open kinematic chains of prismatic and revolute joints; recursive rigid-body dynamics.

Implements the manipulator part of the paper: the Lagrange-Euler equations (4), written as eq. (8),

    H(q) q'' + h(q, q') = tau_gen,

with H the inertia matrix and h the Coriolis/centrifugal and gravity terms. Nothing is derived by
hand per robot: H comes from the composite-rigid-body algorithm, h (and g(q) = h(q, 0), and
H q'' + h) from the recursive Newton-Euler algorithm, both in spatial (Pluecker) vectors about
the base origin, so that moving a quantity between links needs no transform: subtree sums are
plain sums. They equal the Lagrangian's ``H = d^2 T / dq'^2`` and
``h = (d/dq (H q')) q' - dT/dq + dV/dq``; :mod:`jaxdelay.model.lagrangian` keeps that autodiff
formulation as the reference they are tested against (to 1e-12). T and V here are still
computed from the forward kinematics, independently of the recursions.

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

from jaxdelay.validate import (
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
    eye = jnp.eye(3, dtype=axis.dtype)
    return eye + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * _matmul(k, k)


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

    def _check_q(self, q: Array) -> None:
        if jnp.shape(q) != (self.n,):
            raise ValueError(f"q must have shape ({self.n},); got shape {jnp.shape(q)}")

    def _frames(self, q: Array):
        """Per link i: orientation R_i, link origin p_i, joint point o_i and world joint axis a_i.

        ``p_i`` is where link i's vectors start (``o_i`` moved by ``q_i a_i`` for a prismatic
        joint); ``a_i = R_{i-1} axes[i]`` (the axis is fixed in link i-1). Returns ``(n, 3, 3)``,
        ``(n, 3)``, ``(n, 3)``, ``(n, 3)`` stacks and the end effector ``(3,)``.

        Link algebra on stacked arrays: every link's joint rotation at once, then the
        running product ``R_i = R_{i-1} Rot(axes[i], q_i)`` (the one sequential step, one small
        product per link), then axes, offsets and origins at once. The traced program grows by a
        few operations per link instead of a Python loop body's ~100, so XLA's compile time
        hardly grows with n; the same operations in the same order as :meth:`_frames_unrolled`,
        the former loop, to which it agrees to rounding.
        """
        self._check_q(q)
        prismatic = np.array([jt == PRISMATIC for jt in self.joint_types])
        eye = jnp.eye(3, dtype=self.base.dtype)
        if prismatic.all():
            local = jnp.broadcast_to(eye, (self.n, 3, 3))
        else:
            local = jax.vmap(rotation)(self.axes, q)
            if prismatic.any():  # a prismatic joint does not turn its link
                local = jnp.where(prismatic[:, None, None], eye, local)
        rot, rots = eye, []
        for i in range(self.n):  # R_i = R_{i-1} Rot_i, unrolled: one fused product per link
            rot = rot if prismatic[i] else _matmul(rot, local[i])
            rots.append(rot)
        rots = jnp.stack(rots)
        parents = jnp.concatenate([eye[None], rots[:-1]])  # R_{i-1}
        world_axes = _matvec(parents, self.axes)
        # joint i+1 = joint i + [prismatic] q_i a_i + R_i link_vectors[i]
        slide = jnp.where(prismatic[:, None], q[:, None] * world_axes, 0.0)
        reach = _matvec(rots, self.link_vectors)
        origin, joint_points, link_origins = self.base, [], []
        for i in range(self.n):  # running sum, in the former loop's order
            joint_points.append(origin)
            link_origin = origin + slide[i] if prismatic[i] else origin
            link_origins.append(link_origin)
            origin = link_origin + reach[i]
        return rots, jnp.stack(link_origins), jnp.stack(joint_points), world_axes, origin

    def _frames_unrolled(self, q: Array):
        """:meth:`_frames` as one Python loop body per link, unrolled at trace time (compile time
        grows with n), kept as the reference it is tested against and the benchmarks'
        baseline. (A ``lax.scan`` over the links compiled a little faster still, but ran the
        plant Jacobian up to 30% slower at n = 12 on CPU: XLA's loop overhead per link.)"""
        self._check_q(q)
        origin = self.base
        rot = jnp.eye(3, dtype=self.base.dtype)
        rots, link_origins, joint_points, world_axes = [], [], [], []
        for i, jt in enumerate(self.joint_types):
            axis_world = _matvec(rot, self.axes[i])
            if jt == PRISMATIC:
                link_origin = origin + q[i] * axis_world
            else:
                link_origin = origin
                rot = _matmul(rot, rotation(self.axes[i], q[i]))
            rots.append(rot)
            link_origins.append(link_origin)
            joint_points.append(origin)
            world_axes.append(axis_world)
            origin = link_origin + _matvec(rot, self.link_vectors[i])
        stack = jnp.stack
        return stack(rots), stack(link_origins), stack(joint_points), stack(world_axes), origin

    def forward_kinematics(self, q: Array) -> Kinematics:
        """Positions and orientations of every link frame at configuration ``q`` ``(n,)``."""
        rotations, link_origins, joint_points, _, end = self._frames(q)
        com = link_origins + _matvec(rotations, self.com_offsets)
        return Kinematics(jnp.concatenate([joint_points, end[None]]), rotations, com)

    def end_effector(self, q: Array) -> Array:
        """End-effector position ``(3,)`` [m] at configuration ``q``."""
        return self.forward_kinematics(q).end_effector

    def kinetic_energy(self, q: Array, qd: Array) -> Array:
        """T(q, q') [J]: translational energy of each centre of mass plus rotational energy.

        Computed from the forward kinematics by a JVP (not from the recursions below), so that
        it stays an independent check of them.
        """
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

    def _spatial(self, q: Array):
        """Joint axes and link inertias as spatial quantities about the base origin.

        Returns ``(S, inertia)``: ``S = (S_w, S_v)``, each ``(n, 3)``, joint i's motion axis
        (Pluecker coordinates at the base origin: ``(a_i, o_i x a_i)`` revolute, ``(0, a_i)``
        prismatic); ``inertia = (m, m c, J_o)``, each link's mass ``(n,)``, first moment
        ``(n, 3)`` and rotational inertia about the base origin ``(n, 3, 3)``.
        """
        R, link_origins, o, a, _ = self._frames(q)
        prismatic = np.array([jt == PRISMATIC for jt in self.joint_types])[:, None]
        s_w = jnp.where(prismatic, jnp.zeros_like(a), a)
        s_v = jnp.where(prismatic, a, jnp.cross(o, a))
        c = link_origins + _matvec(R, self.com_offsets)
        m = self.masses
        # J_o = R I R^T + m ([c]^T [c]) = R I R^T + m (|c|^2 E - c c^T)   (parallel axes)
        inertia_c = _matmul(_matmul(R, self.inertias), jnp.swapaxes(R, -1, -2))
        cc = jnp.sum(c * c, axis=-1)
        j_o = inertia_c + m[:, None, None] * (
            cc[:, None, None] * jnp.eye(3) - c[:, :, None] * c[:, None, :]
        )
        return (s_w, s_v), (m, m[:, None] * c, j_o)

    def inertia_matrix(self, q: Array) -> Array:
        """H(q) of eq. (8), ``(n, n)`` [kg or kg m^2], by the composite-rigid-body algorithm.

        ``H_ij = S_i . (I^c_j S_j)`` for i <= j, with ``I^c_j`` the spatial inertia of links
        j..n together (a plain sum, as every quantity is about the base origin). Equal to the
        Hessian of the kinetic energy in q' (tested against the autodiff Lagrangian,
        :mod:`jaxdelay.model.lagrangian`, to 1e-12).
        """
        return _composite_rigid_body(*self._spatial(q))

    def bias_forces(self, q: Array, qd: Array) -> Array:
        """h(q, q') of eq. (8), ``(n,)`` [N or N m]: Coriolis/centrifugal plus gravity terms.

        Recursive Newton-Euler at q'' = 0 (tested against the autodiff Lagrangian to 1e-12).
        """
        return _newton_euler(*self._spatial(q), qd, self.gravity)

    def inverse_dynamics(self, q: Array, qd: Array, qdd: Array) -> Array:
        """tau_gen = H(q) q'' + h(q, q') of eq. (8), ``(n,)``, by recursive Newton-Euler."""
        return _newton_euler(*self._spatial(q), qd, self.gravity, qdd)

    def inverse_dynamics_derivatives(self, q: Array, qd: Array, qdd: Array) -> tuple[Array, Array]:
        """``(d tau / d q, d tau / d q')``, each ``(n, n)``, of :meth:`inverse_dynamics`.

        Analytic (one pass over joint-link pairs), not autodiff; ``d tau / d q'' = H(q)``.
        """
        return _newton_euler_derivatives(*self._spatial(q), qd, self.gravity, qdd)

    def gravity_forces(self, q: Array) -> Array:
        """g(q) = dV/dq = h(q, 0), ``(n,)`` [N or N m]: the generalized gravity forces."""
        return _newton_euler(*self._spatial(q), None, self.gravity)

    def dynamics_terms(self, q: Array, qd: Array) -> tuple[Array, Array]:
        """``(H(q), h(q, q'))`` in one call, from one evaluation of the kinematics."""
        spatial = self._spatial(q)
        return _composite_rigid_body(*spatial), _newton_euler(*spatial, qd, self.gravity)

    def forward_dynamics(self, q: Array, qd: Array, tau: Array) -> Array:
        """q'' from eq. (8) for generalized forces ``tau`` ``(n,)``."""
        H, h = self.dynamics_terms(q, qd)
        return jnp.linalg.solve(H, tau - h)

    def energy(self, q: Array, qd: Array) -> Array:
        """Total mechanical energy T + V [J]."""
        return self.kinetic_energy(q, qd) + self.potential_energy(q)


# Tiny fixed-size linear algebra as broadcast-multiply-sum: XLA fuses these into a few loops,
# whereas a dot of 3x3 or 5x5 operands is a separate kernel call each (several times slower
# here, and slower to compile).
def _matvec(a: Array, x: Array) -> Array:
    """``a @ x`` over the last two / last axes, batched over leading axes."""
    return jnp.sum(a * x[..., None, :], axis=-1)


def _matmul(a: Array, b: Array) -> Array:
    """``a @ b`` for stacks of small matrices (3x3, 6x6)."""
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _materialized(x: Array) -> Array:
    """``x``, computed once: without the barrier XLA fuses x's producers into the masked sum
    below and recomputes them for every output entry (n times over), the main cost here."""
    return jax.lax.optimization_barrier(x)


def _prefix_sum(x: Array) -> Array:
    """``y_i = sum_{j <= i} x_j`` over the leading (link) axis."""
    n = x.shape[0]
    mask = np.tril(np.ones((n, n))).reshape(n, n, *([1] * (x.ndim - 1)))
    return jnp.sum(mask * _materialized(x)[None], axis=1)


def _suffix_sum(x: Array) -> Array:
    """``y_i = sum_{l >= i} x_l`` over the leading (link) axis."""
    n = x.shape[0]
    mask = np.triu(np.ones((n, n))).reshape(n, n, *([1] * (x.ndim - 1)))
    return jnp.sum(mask * _materialized(x)[None], axis=1)


def _composite_rigid_body(axes, inertia) -> Array:
    """Composite-rigid-body algorithm: ``H_ij = S_i . (I^c_j S_j)`` for i <= j.

    ``I^c_j`` is the spatial inertia of links j..n together, a plain sum since every quantity is
    about the base origin; ``axes``, ``inertia`` as returned by ``OpenChain._spatial``.
    """
    (s_w, s_v), (m, mc, j_o) = axes, inertia
    n = m.shape[0]
    m_c, mc_c, j_c = _suffix_sum(m), _suffix_sum(mc), _suffix_sum(j_o)
    # F_j = I^c_j S_j: linear momentum p = M v + w x (m c), angular L = J_o w + (m c) x v
    f_p = m_c[:, None] * s_v + jnp.cross(s_w, mc_c)
    f_l = _matvec(j_c, s_w) + jnp.cross(mc_c, s_v)
    # g[i, j] = S_i . F_j, the entry H_ij for i <= j
    g = jnp.sum(s_w[:, None, :] * f_l[None, :, :] + s_v[:, None, :] * f_p[None, :, :], axis=-1)
    return jnp.where(np.triu(np.ones((n, n), dtype=bool)), g, g.T)


# Spatial (Pluecker) vectors at the base origin, as pairs of 3-vectors: a motion (w, v) is an
# angular velocity and the linear velocity of the body point at the origin; a force (n, f) is a
# moment about the origin and a force.
def _cross_motion(m1, m2):
    """``m1 x m2`` for motion vectors (the derivative of m2 moved rigidly with twist m1)."""
    (w1, v1), (w2, v2) = m1, m2
    return jnp.cross(w1, w2), jnp.cross(w1, v2) + jnp.cross(v1, w2)


def _cross_force(m, f):
    """``m x* f`` of a motion m and a force f."""
    (w, v), (n, lin) = m, f
    return jnp.cross(w, n) + jnp.cross(v, lin), jnp.cross(w, lin)


def _apply_inertia(inertia, m):
    """Spatial inertia ``(mass, m c, J_o)`` times a motion (w, v): the momentum
    ``(J_o w + m c x v, mass v + w x m c)``."""
    (mass, mc, j_o), (w, v) = inertia, m
    return _matvec(j_o, w) + jnp.cross(mc, v), mass[..., None] * v + jnp.cross(w, mc)


def _pair(op, a, b):
    return op(a[0], b[0]), op(a[1], b[1])


def _power(m, f):
    """``m . f`` of a motion and a force (the power), summed over the last axis."""
    return jnp.sum(m[0] * f[0] + m[1] * f[1], axis=-1)


def _newton_euler_pass(axes, inertia, qd, gravity, qdd=None):
    """Forward and backward pass of the recursive Newton-Euler algorithm.

    Returns per link i ``(v_i, a_i, F_i)``: spatial velocity ``sum_{j<=i} S_j q'_j``, spatial
    acceleration ``(0, -gravity) + sum_{j<=i} (S_j q''_j + v_j x S_j q'_j)`` (the base's
    fictitious upward acceleration carries gravity), and the force joint i transmits,
    ``F_i = sum_{l>=i} f_l`` with ``f_l = I_l a_l + v_l x* (I_l v_l)``.
    """
    sq = (axes[0] * qd[:, None], axes[1] * qd[:, None])
    v = (_prefix_sum(sq[0]), _prefix_sum(sq[1]))
    d = _cross_motion(v, sq)
    if qdd is not None:
        d = (d[0] + axes[0] * qdd[:, None], d[1] + axes[1] * qdd[:, None])
    a = (_prefix_sum(d[0]), _prefix_sum(d[1]) - gravity)
    f = _pair(jnp.add, _apply_inertia(inertia, a), _cross_force(v, _apply_inertia(inertia, v)))
    return v, a, (_suffix_sum(f[0]), _suffix_sum(f[1]))


def _newton_euler(axes, inertia, qd, gravity, qdd=None) -> Array:
    """Recursive Newton-Euler inverse dynamics: ``H q'' + h(q, q')``; h for ``qdd=None``; g(q)
    for ``qd=None`` (no velocity, no acceleration: only the links' weights)."""
    if qd is None:
        mass, mc, _ = inertia
        # I_l (0, -gravity) = (m c x (-gravity), -m gravity)
        f = (jnp.cross(mc, -gravity), -mass[:, None] * gravity)
        return _power(axes, (_suffix_sum(f[0]), _suffix_sum(f[1])))
    _, _, forces = _newton_euler_pass(axes, inertia, qd, gravity, qdd)
    return _power(axes, forces)


def _skew(x: Array) -> Array:
    """``[x]`` with ``[x] y = x cross y``, ``(..., 3) -> (..., 3, 3)``."""
    z = jnp.zeros_like(x[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -x[..., 2], x[..., 1]], -1),
            jnp.stack([x[..., 2], z, -x[..., 0]], -1),
            jnp.stack([-x[..., 1], x[..., 0], z], -1),
        ],
        -2,
    )


def _blocks(a, b, c, d) -> Array:
    """The 6x6 matrix ``[[a, b], [c, d]]`` from 3x3 blocks (batched)."""
    return jnp.concatenate([jnp.concatenate([a, b], -1), jnp.concatenate([c, d], -1)], -2)


def _motion_cross_matrix(m: Array) -> Array:
    """``m x`` as a 6x6 matrix for 6-vectors ``m = (w, v)``: ``[[w], 0; [v], [w]]``."""
    w, v = _skew(m[..., :3]), _skew(m[..., 3:])
    return _blocks(w, jnp.zeros_like(w), v, w)


def _newton_euler_derivatives(axes, inertia, qd, gravity, qdd):
    """``(d tau / d q, d tau / d q')`` ``(n, n)`` of ``tau = H(q) q'' + h(q, q')``, analytically.

    Moving q_k moves links k..n rigidly with the twist S_k, so their motions change by
    ``S_k x``, their forces and inertias by ``S_k x*``, except what they inherit from the
    parent's velocity v_{k-1} and acceleration a_{k-1}, which do not move. The rigid part
    cancels in ``S_i . F_i`` for i >= k. With ``u_k = S_k x v_{k-1}``, ``c_k = S_k x a_{k-1}``,
    ``w_k = u_k x v_{k-1}`` and the subtree sums (over links l >= j) ``I^c_j = sum I_l``,
    ``B_j = sum I_l (v_l x)``, ``D_j = sum (v_l x*) I_l``, ``h^c_j = sum I_l v_l``:

        d tau_i / d q_k  = S_i . ([i < k] S_k x* F_k + Q_{max(i,k), k}),
        Q_jk  = -I^c_j c_k + (B_j - D_j) u_k + I^c_j w_k - u_k x* h^c_j,
        d tau_i / d q'_k = S_i . P_{max(i,k), k},
        P_jk  = (D_j - B_j) S_k - 2 I^c_j u_k + S_k x* h^c_j,

    from ``d v_l / d q'_k = S_k`` and ``d a_l / d q'_k = S_k x v_l - 2 u_k`` (l >= k). Every
    pair term is a subtree matrix times a joint vector, as in the composite-rigid-body
    algorithm. Tested against ``jax.jacfwd`` of :func:`_newton_euler`.
    """
    v, a, forces = _newton_euler_pass(axes, inertia, qd, gravity, qdd)
    n = qd.shape[0]
    cat = lambda pair: jnp.concatenate(pair, -1)  # noqa: E731  ((w, v) -> 6-vector)
    s, v6, f6 = cat(axes), cat(v), cat(forces)
    zero = jnp.zeros((1, 6), dtype=qd.dtype)
    v_parent = jnp.concatenate([zero, v6[:-1]])
    a_parent = jnp.concatenate([jnp.concatenate([zero[:, :3], -gravity[None]], -1), cat(a)[:-1]])
    mass, mc, j_o = inertia
    x = _skew(mc)
    eye = jnp.eye(3, dtype=qd.dtype)
    inertia6 = _blocks(j_o, x, -x, mass[:, None, None] * eye)  # (n, 6, 6)
    crm_v = _motion_cross_matrix(v6)
    crf_v = -jnp.swapaxes(crm_v, -1, -2)
    momentum = _matvec(inertia6, v6)
    composite = _suffix_sum(inertia6)
    b_minus_d = _suffix_sum(_matmul(inertia6, crm_v) - _matmul(crf_v, inertia6))
    h_c = _suffix_sum(momentum)
    u = _matvec(_motion_cross_matrix(s), v_parent)
    c = _matvec(_motion_cross_matrix(s), a_parent)
    w = _matvec(_motion_cross_matrix(u), v_parent)

    # pairs (j, k): subtree j on axis 0, joint k on axis 1
    def apply(mat, vec):
        return _matvec(mat[:, None], vec[None])

    cross_f = lambda m, f: _matvec(-jnp.swapaxes(_motion_cross_matrix(m), -1, -2), f)  # noqa: E731
    q_pairs = apply(composite, w - c) + apply(b_minus_d, u) - cross_f(u[None], h_c[:, None])
    qd_pairs = -apply(b_minus_d, s) - 2.0 * apply(composite, u) + cross_f(s[None], h_c[:, None])
    jmax = np.maximum.outer(np.arange(n), np.arange(n))  # (i, k) -> max(i, k)
    kk = np.broadcast_to(np.arange(n)[None], (n, n))
    rigid = cross_f(s, f6)  # S_k x* F_k
    before = np.tril(np.ones((n, n)), -1).T[:, :, None]  # (i, k): i < k
    dtau_dq = jnp.sum(s[:, None] * (q_pairs[jmax, kk] + before * rigid[None]), axis=-1)
    dtau_dqd = jnp.sum(s[:, None] * qd_pairs[jmax, kk], axis=-1)
    return dtau_dq, dtau_dqd


def _check_inertias(inertias: np.ndarray) -> None:
    for i, inertia in enumerate(inertias):
        if not np.allclose(inertia, inertia.T, rtol=1e-10, atol=1e-14):
            raise ValueError(f"inertias[{i}] must be symmetric; got {inertia.tolist()}")
        eig = np.linalg.eigvalsh(inertia)
        if eig[0] < -1e-12 * max(1.0, abs(eig[-1])):
            raise ValueError(
                f"inertias[{i}] must be positive semi-definite; its eigenvalues are {eig.tolist()}"
            )
