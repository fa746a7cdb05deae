"""Gain design over the delayed closed loop, for any controller.

* :class:`DesignProblem` (``problem.py``): plant, reference, delay, simulation settings and a
  tuple of typed loss terms; ``loss(controller)``; ``metrics(controller)`` ->
  :class:`DesignMetrics`.
* delay sets (``delays.py``): :class:`DelayRange`, :class:`DelaySet` (``DesignProblem(tau=...)``
  over many delays), :class:`WeightedMean`, :class:`SmoothWorstCase`; the exact certificate
  :class:`RobustCertificate` (:func:`robust_certificate`, :meth:`DesignProblem.certificate`).
* loss terms (``terms.py``): :class:`Tracking`, :class:`Effort`, :class:`VoltageExcess`,
  :class:`AbscissaHinge`, :class:`Theorem1Margin`, :class:`FTSMargin`, :class:`DelayMargin`,
  each with its weight.
* parametrisations (``parametrization.py``): :class:`Leaves` (``where=lambda c: (c.Kp, c.Kv)``),
  :class:`DerivativeTime`; :func:`named_leaves` for reports.
* learning (``learning.py``): :func:`learn`, :func:`learn_scan`.
* sweeps (``sweep.py``): :func:`delay_sweep`, :func:`critical_delays`, :func:`gain_map`,
  :func:`reoptimize_per_delay`.
* objectives (``objectives.py``): the per-joint time averages the simulation terms use.
* deprecated dict API (``pd.py``): :func:`pd_design`, :class:`PDDesign`, :func:`learn_pd_gains`,
  :func:`formula_gains`, :func:`gain_arrays`, :func:`to_design_variables`,
  :func:`from_design_variables`, :func:`with_max_delay`.
"""

from jaxdelay.design.delays import (
    AbstractAggregation,
    AbstractDelays,
    DelayRange,
    DelaySet,
    RobustCertificate,
    SmoothWorstCase,
    WeightedMean,
    robust_certificate,
)
from jaxdelay.design.learning import learn, learn_scan
from jaxdelay.design.metrics import DesignMetrics
from jaxdelay.design.objectives import control_effort, tracking_error, voltage_excess
from jaxdelay.design.parametrization import (
    PARAMETRIZATIONS,
    AbstractParametrization,
    DerivativeTime,
    Leaves,
    leaf_names,
    named_leaves,
    parametrization_from_name,
)
from jaxdelay.design.pd import (
    FTS_BANDWIDTH,
    LOSS_TERMS,
    PDDesign,
    formula_gains,
    from_design_variables,
    gain_arrays,
    learn_pd_gains,
    pd_design,
    to_design_variables,
    with_max_delay,
)
from jaxdelay.design.problem import FIXED_STEP_METHODS, DesignProblem
from jaxdelay.design.sweep import (
    DelaySweep,
    critical_delays,
    delay_sweep,
    gain_map,
    reoptimize_per_delay,
)
from jaxdelay.design.terms import (
    AbscissaHinge,
    AbstractLinearizationTerm,
    AbstractSimulationTerm,
    AbstractTerm,
    DelayMargin,
    Effort,
    FTSMargin,
    Theorem1Margin,
    Tracking,
    VoltageExcess,
    critical_delay_with_gradient,
)

__all__ = [
    "FIXED_STEP_METHODS",
    "FTS_BANDWIDTH",
    "LOSS_TERMS",
    "PARAMETRIZATIONS",
    "AbscissaHinge",
    "AbstractAggregation",
    "AbstractDelays",
    "AbstractLinearizationTerm",
    "AbstractParametrization",
    "AbstractSimulationTerm",
    "AbstractTerm",
    "DelayMargin",
    "DelayRange",
    "DelaySet",
    "DelaySweep",
    "DerivativeTime",
    "DesignMetrics",
    "DesignProblem",
    "Effort",
    "FTSMargin",
    "Leaves",
    "PDDesign",
    "RobustCertificate",
    "SmoothWorstCase",
    "Theorem1Margin",
    "Tracking",
    "VoltageExcess",
    "WeightedMean",
    "control_effort",
    "critical_delay_with_gradient",
    "critical_delays",
    "delay_sweep",
    "formula_gains",
    "gain_map",
    "from_design_variables",
    "gain_arrays",
    "leaf_names",
    "learn",
    "learn_pd_gains",
    "learn_scan",
    "named_leaves",
    "parametrization_from_name",
    "pd_design",
    "reoptimize_per_delay",
    "robust_certificate",
    "to_design_variables",
    "tracking_error",
    "voltage_excess",
    "with_max_delay",
]
