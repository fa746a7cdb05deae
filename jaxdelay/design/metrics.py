"""The metrics of one controller on a design problem, as a typed object."""

from __future__ import annotations

import equinox as eqx
from jax import Array

__all__ = ["DesignMetrics"]


class DesignMetrics(eqx.Module):
    """What :meth:`jaxdelay.design.DesignProblem.metrics` reports (an equinox Module: it batches
    under ``jax.vmap``; a field is ``None`` when the problem has no term that defines it).

    Attributes:
        failed: the simulation did not finish or its tracking error is not finite (bool).
        abscissa: spectral abscissa [1/s] of the loop linearised at its equilibrium (system 21).
        stable: ``abscissa < 0`` (exact stability of the linearised loop).
        tracking, effort, voltage: ``(n,)`` per joint, the :class:`~jaxdelay.design.Tracking`,
            :class:`~jaxdelay.design.Effort` and :class:`~jaxdelay.design.VoltageExcess` terms
            before the mean over joints (``None`` without such a term in the problem).
        theorem1_lambda_max [1/s], theorem1_margin, theorem1_horizon [s]: Theorem 1 (eq. 23) on
            the linearised loop with the :class:`~jaxdelay.design.Theorem1Margin` term's alpha,
            beta, t_final (``None`` without that term).
        ts, q, q_ref: the trajectory (``metrics(..., trajectory=True)`` only).
    """

    failed: Array
    abscissa: Array
    stable: Array
    tracking: Array | None = None
    effort: Array | None = None
    voltage: Array | None = None
    theorem1_lambda_max: Array | None = None
    theorem1_margin: Array | None = None
    theorem1_horizon: Array | None = None
    ts: Array | None = None
    q: Array | None = None
    q_ref: Array | None = None

    def to_dict(self) -> dict:
        """``{field: value}`` of the fields that are not ``None`` (for JSON and tables)."""
        return {k: v for k, v in vars(self).items() if v is not None}
