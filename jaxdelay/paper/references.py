"""The references the paper's robot is tested on (Figs. 5-7) and a few it is not trained on.

All start at rest at ``q0`` and are normalised by the joint amplitudes :data:`AMPLITUDE`
(10 mm for prismatic, 0.1 rad for revolute joints).

=================  ============================================================  ===========
name               definition                                                    horizon [s]
=================  ============================================================  ===========
``step``           ``q0 -> q0 + amplitude`` at t = 0.1 s                          2
``sinusoid``       ``q0 + amplitude sin(2 pi 0.1 t)`` (Fig. 7)                    10
``cartesian``      the Cartesian loop of Fig. 4's stand-in through inverse kinematics 20
``step-reversed``  ``q0 -> q0 - 2 amplitude`` at t = 0.5 s (other size and sign)  3
``sinusoid-fast``  ``q0 + amplitude sin(2 pi 0.5 t)`` (5x faster)                 4
=================  ============================================================  ===========
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxdelay.model.plant import Plant
from jaxdelay.reference import JointSinusoid, JointStep, LoopPath, TabulatedReference

__all__ = ["AMPLITUDE", "HORIZON", "paper_reference"]

#: joint amplitudes of the step and sinusoid references: 10 mm (P) and 0.1 rad (R)
AMPLITUDE = (0.01, 0.01, 0.1, 0.01, 0.1)

#: evaluation horizon of each reference [s]
HORIZON = {
    "step": 2.0,
    "sinusoid": 10.0,
    "cartesian": 20.0,
    "step-reversed": 3.0,
    "sinusoid-fast": 4.0,
}


def paper_reference(name: str, plant: Plant, q0, amplitude=AMPLITUDE):
    """The reference ``name`` (see the module table) for ``plant`` starting at ``q0``, with joint
    amplitudes ``amplitude`` ``(n,)`` [m / rad] (default the paper robot's; any robot's else)."""
    q0 = jnp.asarray(q0, float)
    amp = jnp.asarray(amplitude, float)
    if name == "step":
        return JointStep(q0, q0 + amp, 0.1)
    if name == "sinusoid":
        return JointSinusoid(q0, amp, 0.1)
    if name == "step-reversed":
        return JointStep(q0, q0 - 2 * amp, 0.5)
    if name == "sinusoid-fast":
        return JointSinusoid(q0, amp, 0.5)
    if name == "cartesian":
        period = HORIZON["cartesian"]
        path = LoopPath(plant.chain.end_effector(q0), period=period)
        return TabulatedReference.from_path(
            plant.chain, path, period, q0, knots=int(period * 10) + 1
        )
    raise ValueError(f"reference must be one of {list(HORIZON)}; got {name!r}")
