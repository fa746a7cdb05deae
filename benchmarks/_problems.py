"""The paper's closed loop as a benchmark problem (shared by the closed-loop scripts).

PID on voltages of the paper's simulation section (:func:`jaxdelay.paper.controllers.paper_pid`,
bandwidth 5 rad/s: Kp = 5 N_v C_E, Ki = 5 Kp / 4, Kv = 0), a step of (10 mm, 10 mm, 0.1 rad,
10 mm, 0.1 rad) at t = 1 s from q0 = PAPER_Q0, at rest, constant history;
loop state y = (x, z), 15 states.
"""

from __future__ import annotations

import _common  # noqa: F401  (x64 on)
import equinox as eqx
import jax
import jax.numpy as jnp

import jaxdelay as jd
from jaxdelay.loop.closed_loop import ClosedLoop, rest_state
from jaxdelay.paper.controllers import paper_pid

AMPLITUDE = (0.01, 0.01, 0.1, 0.01, 0.1)


def paper_loop(gain_scale=1.0):
    """``(loop, y0)``: the ClosedLoop vector field with Kp scaled by ``gain_scale``, and y(0)."""
    plant = jd.paper_plant()
    q0 = jnp.asarray(jd.paper.PAPER_Q0)
    pid = paper_pid(plant, bandwidth=5.0)
    pid = eqx.tree_at(lambda p: p.Kp, pid, gain_scale * pid.Kp)
    ref = jd.reference.JointStep(q0, q0 + jnp.asarray(AMPLITUDE), 1.0)
    loop = ClosedLoop(plant, pid, ref)
    y0 = jnp.concatenate([rest_state(ref), jnp.zeros(pid.state_size)])
    return loop, y0


def tracking_loss(loop, ts, ys):
    """Integral of the squared joint tracking error, ``sum_k |q_ref(t_k) - q(t_k)|^2 dt``."""
    q = ys[:, 0:10:2]
    q_ref = jax.vmap(lambda t: loop.reference(t).q)(ts)
    return jnp.sum((q_ref - q) ** 2) * (ts[1] - ts[0])
