r"""Rodas4: the stiffly accurate, L-stable Rosenbrock pair of order 4(3) with a dense output.

Hairer & Wanner, *Solving Ordinary Differential Equations II* (2nd ed., 1996), Section IV.7,
in the transformed form of their code RODAS. With ``W = I / (gamma h) - J`` and
``J = df/dx`` at ``(t, x)``, six stages

.. math::
    W U_i = f\bigl(t + c_i h,\; x + \textstyle\sum_{j<i} a_{ij} U_j\bigr)
            + \textstyle\sum_{j<i} \frac{C_{ij}}{h} U_j + d_i h\, f_t,

give ``x_new = x + sum_{j<6} a_6j U_j + U_6`` (order 4); the embedded order-3 solution is
``x_new - U_6``, so ``U_6`` is the error estimate. Both are stiffly accurate (the last stage
is the solution), hence L-stable: ``R(-inf) = 0``, and stiff components are damped in one step,
which is what stiff actuator poles (the paper's: 1e5 to 4e7 1/s) need. The continuous extension of
order 3, ``x(t + theta h) = (1 - theta) x + theta (x_new + (1 - theta)(k_1 + theta k_2))`` with
``k_m = sum_j H_mj U_j``, is the dense output that the delay solver stores as the history.

For a delay equation the stage vector fields read the delayed state from that history at
``t + c_i h - tau``; the solver keeps ``h <= tau`` so every such query lies in a completed
step. The delayed state's time dependence enters through ``f_t``, the total time derivative of
``t -> f(t, x, x(t - tau))`` at fixed ``x`` (a Jacobian-vector product through the history),
which the order conditions of a Rosenbrock method for non-autonomous systems require.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

__all__ = ["RODAS4", "RosenbrockTableau", "rosenbrock_step", "stage_times"]


@dataclasses.dataclass(frozen=True, eq=False)
class RosenbrockTableau:
    """Coefficients of a stiffly accurate Rosenbrock method in the transformed (RODAS) form.

    ``a``, ``C``: ``(s, s)`` strictly lower triangular; ``c``, ``d``: ``(s,)``; ``H``: ``(2, s)``
    dense-output weights; ``order`` of the solution and ``error_order`` of the embedded one.
    """

    gamma: float
    a: np.ndarray
    C: np.ndarray
    c: np.ndarray
    d: np.ndarray
    H: np.ndarray
    order: int
    error_order: int


# Published constants of RODAS (Hairer & Wanner, rodas.f, METH = 1); row 6 of ``a`` equals row 5
# plus U_5, and the solution is row 6 plus U_6 (stiff accuracy).
_A = np.zeros((6, 6))
_A[1, 0] = 1.544
_A[2, :2] = (0.9466785280815826, 0.2557011698983284)
_A[3, :3] = (3.314825187068521, 2.896124015972201, 0.9986419139977817)
_A[4, :4] = (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895)
_A[5, :5] = (*_A[4, :4], 1.0)
_C = np.zeros((6, 6))
_C[1, 0] = -5.6688
_C[2, :2] = (-2.430093356833875, -0.2063599157091915)
_C[3, :3] = (-0.1073529058151375, -9.594562251023355, -20.47028614809616)
_C[4, :4] = (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616)
_C[5, :5] = (
    8.083246795921522,
    -7.981132988064893,
    -31.52159432874371,
    16.31930543123136,
    -6.058818238834054,
)
_H = np.array(
    [
        [10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823,
         1.025137723295662, 0.0],
        [-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386,
         -6.594389125716872, 0.0],
    ]
)  # fmt: skip

RODAS4 = RosenbrockTableau(
    gamma=0.25,
    a=_A,
    C=_C,
    c=np.array([0.0, 0.386, 0.21, 0.63, 1.0, 1.0]),
    d=np.array([0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0]),
    H=_H,
    order=4,
    error_order=3,
)


class StepResult(eqx.Module):
    """One attempted step: the new state, the error estimate and the dense-output vectors."""

    x_new: jax.Array
    error: jax.Array
    k1: jax.Array
    k2: jax.Array


def dense_output(theta, x0, x1, k1, k2):
    """Rodas4's continuous extension at ``t + theta h`` (``theta`` in ``[0, 1]``)."""
    om = 1.0 - theta
    return om * x0 + theta * (x1 + om * (k1 + theta * k2))


def stage_times(tableau: RosenbrockTableau, t, h, end_time=None) -> jax.Array:
    """``(s,)`` the stage times ``t + c_i h``; ``end_time`` (if given) for the stages with
    ``c_i = 1`` (the left limit of a jump time that the step ends on)."""
    times = t + jnp.asarray(tableau.c, jnp.result_type(t)) * h
    if end_time is None:
        return times
    return jnp.where(jnp.asarray(tableau.c) == 1.0, end_time, times)


def rosenbrock_step(
    tableau: RosenbrockTableau,
    stage_field: Callable[[jax.Array, jax.Array], jax.Array],
    t: jax.Array,
    x: jax.Array,
    h: jax.Array,
    jac: jax.Array,
    f0: jax.Array,
    f_t: jax.Array,
    end_time: jax.Array | None = None,
) -> StepResult:
    """One step of a Rosenbrock method in the transformed form (see the module docstring).

    Args:
        tableau: the method's coefficients.
        stage_field: ``(i, t_stage, x_stage) -> f`` for stage ``i`` (the delayed state is read
            inside).
        t, x, h: step start, state ``(n,)`` and step size.
        jac: ``(n, n)`` Jacobian ``df/dx`` at ``(t, x)``.
        f0: ``f(t, x)`` (the first stage's vector field, computed by the caller).
        f_t: ``(n,)`` time derivative of the vector field at ``(t, x)``.
        end_time: the time used for stages with ``c_i = 1``; the caller passes the left limit
            of a jump time when the step ends on a discontinuity of ``f`` in ``t``.

    The stages 2..s run in a ``lax.fori_loop`` so that ``stage_field`` is traced once (the
    compile time of a robot model's vector field dominates otherwise).
    """
    n = x.shape[0]
    s = tableau.c.shape[0]
    dtype = x.dtype
    lu = jsl.lu_factor(jnp.eye(n, dtype=dtype) / (tableau.gamma * h) - jac)
    a = jnp.asarray(tableau.a, dtype)
    c_over_h = jnp.asarray(tableau.C, dtype) / h
    d_h = jnp.asarray(tableau.d, dtype) * h
    times = stage_times(tableau, t, h, end_time)
    us = jnp.zeros((s, n), dtype).at[0].set(jsl.lu_solve(lu, f0 + d_h[0] * f_t))

    def stage(i, us):
        fi = stage_field(i, times[i], x + a[i] @ us)
        return us.at[i].set(jsl.lu_solve(lu, fi + c_over_h[i] @ us + d_h[i] * f_t))

    us = jax.lax.fori_loop(1, s, stage, us)
    x_new = x + a[s - 1] @ us + us[s - 1]
    k = jnp.asarray(tableau.H, dtype) @ us
    return StepResult(x_new=x_new, error=us[s - 1], k1=k[0], k2=k[1])
