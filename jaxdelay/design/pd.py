"""The delayed-PD design with gains as ``{"Kp", "Kv"}`` dicts (deprecated: use the typed layer).

Deprecated, kept so that existing code runs unchanged: :func:`pd_design` builds a
:class:`PDDesign`, a thin wrapper over a :class:`~jaxdelay.design.DesignProblem` whose terms are
the six typed terms of :mod:`jaxdelay.design.terms`, named here by :data:`LOSS_TERMS`:

================  =====================================================================  ========
name              typed term (:mod:`jaxdelay.design.terms`)                              unit
================  =====================================================================  ========
``tracking``      :class:`~jaxdelay.design.Tracking` (``scale``)                         1
``effort``        :class:`~jaxdelay.design.Effort` (``u_scale``)                         1
``voltage``       :class:`~jaxdelay.design.VoltageExcess` (``u_max``)                    1
``abscissa``      :class:`~jaxdelay.design.AbscissaHinge` (``abscissa_target``, ``N``)   1/s
``theorem1``      :class:`~jaxdelay.design.Theorem1Margin` (``alpha, beta, t_final``)    1
``fts``           :class:`~jaxdelay.design.FTSMargin` (``alpha, beta, fts_target``,        1
                  state weight of the joint amplitudes and :data:`FTS_BANDWIDTH`)
================  =====================================================================  ========

The same problem in the typed API::

    problem = DesignProblem(plant, reference, tau, t1, dt, (Tracking(scale),), x0=x0)
    problem.loss(DelayedPD(Kp, Kv))
    learn(problem, DelayedPD(Kp, Kv), DerivativeTime())
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxdelay.control.gains import eq19_gains
from jaxdelay.control.pd import DelayedPD
from jaxdelay.design.learning import learn
from jaxdelay.design.parametrization import PARAMETRIZATIONS, parametrization_from_name
from jaxdelay.design.problem import DesignProblem
from jaxdelay.design.terms import (
    AbscissaHinge,
    Effort,
    FTSMargin,
    Theorem1Margin,
    Tracking,
    VoltageExcess,
    check_weight,
)
from jaxdelay.model.plant import Plant
from jaxdelay.optimize import OptimizeResult
from jaxdelay.reference.base import AbstractReference
from jaxdelay.stability import state_weight
from jaxdelay.validate import check_delay

__all__ = [
    "FTS_BANDWIDTH",
    "LOSS_TERMS",
    "PARAMETRIZATIONS",
    "PDDesign",
    "formula_gains",
    "from_design_variables",
    "gain_arrays",
    "learn_pd_gains",
    "pd_design",
    "to_design_variables",
    "with_max_delay",
]

#: names of the loss terms, in the order of the table above (and of ``PDDesign.problem.terms``)
LOSS_TERMS = ("tracking", "effort", "voltage", "abscissa", "theorem1", "fts")
#: bandwidth [rad/s] of the velocity weight of the ``fts`` term
FTS_BANDWIDTH = 10.0


def _check_gain_keys(gains) -> None:
    keys = list(gains) if isinstance(gains, dict) else []
    missing = sorted({"Kp", "Kv"} - set(keys))
    if missing:
        raise ValueError(
            "gains must be a dict with keys 'Kp' and 'Kv' (each (n,) or a number); missing "
            f"{missing} (got {type(gains).__name__} with keys {keys})"
        )


def _pd(gains) -> DelayedPD:
    _check_gain_keys(gains)
    return DelayedPD(gains["Kp"], gains["Kv"])


class PDDesign(eqx.Module):
    """Deprecated, use :class:`~jaxdelay.design.DesignProblem` with a
    :class:`~jaxdelay.control.DelayedPD`: the same problem with gains as ``{"Kp", "Kv"}`` dicts
    and metrics as a dict. Build it with :func:`pd_design`.

    Attributes:
        problem: the typed problem; its ``terms`` are the six terms of :data:`LOSS_TERMS`, in
            that order (weight 0 where the design does not use a term).
    """

    problem: DesignProblem

    # the problem's settings under their old names
    plant = property(lambda self: self.problem.plant)
    reference = property(lambda self: self.problem.reference)
    tau = property(lambda self: self.problem.tau)
    x0 = property(lambda self: self.problem.x0)
    t1 = property(lambda self: self.problem.t1)
    dt = property(lambda self: self.problem.dt)
    N = property(lambda self: self.problem.N)
    max_delay = property(lambda self: self.problem.max_delay)
    n = property(lambda self: self.problem.n)
    scale = property(lambda self: self._term("tracking").scale)
    u_scale = property(lambda self: self._term("effort").u_scale)
    u_max = property(lambda self: self._term("voltage").u_max)
    abscissa_target = property(lambda self: self._term("abscissa").target)
    alpha = property(lambda self: self._term("theorem1").alpha)
    beta = property(lambda self: self._term("theorem1").beta)
    t_final = property(lambda self: self._term("theorem1").t_final)
    fts_target = property(lambda self: self._term("fts").horizon)

    def _term(self, name: str):
        return self.problem.terms[LOSS_TERMS.index(name)]

    @property
    def weights(self) -> tuple:
        """``((name, weight), ...)`` of the terms with weight > 0, sorted by name."""
        return tuple(
            sorted((k, t.weight) for k, t in zip(LOSS_TERMS, self.problem.terms) if t.weight)
        )

    def weight(self, term: str) -> float:
        return self._term(term).weight if term in LOSS_TERMS else 0.0

    def with_delay(self, tau) -> PDDesign:
        """The same problem at delay ``tau`` (traceable; must stay <= ``max_delay``)."""
        return PDDesign(self.problem.with_delay(tau))

    def loop(self, gains):
        return self.problem.loop(_pd(gains))

    def simulate(self, gains, dt: float | None = None):
        """The delayed closed loop with these gains (``dt`` overrides the design's step)."""
        return self.problem.simulate(_pd(gains), dt)

    def fts(self, gains):
        """Exact FTS (:func:`jaxdelay.stability.fts`) of the linearised loop on [0, fts_target]."""
        term = self._term("fts")
        return term.result(self.problem.linearize(_pd(gains)), self.problem.tau)

    def metrics(self, gains, dt: float | None = None, trajectory: bool = False) -> dict:
        """Deprecated, use :meth:`DesignProblem.metrics` (a typed
        :class:`~jaxdelay.design.DesignMetrics`); this is its ``to_dict()``: ``tracking``,
        ``effort``, ``voltage`` ``(n,)``; ``failed``; ``abscissa`` [1/s], ``stable``;
        ``theorem1_lambda_max`` [1/s], ``theorem1_margin``, ``theorem1_horizon`` [s]; with
        ``trajectory`` also ``ts``, ``q``, ``q_ref``."""
        return self.problem.metrics(_pd(gains), dt, trajectory).to_dict()

    def terms(self, gains) -> dict:
        """``{name: value}`` of the loss terms with nonzero weight."""
        values = self.problem.term_values(_pd(gains))
        return {k: v for k, v in zip(LOSS_TERMS, values, strict=True) if v is not None}

    def loss(self, gains):
        """``sum_k weight_k * term_k``: the differentiable design objective."""
        return self.problem.loss(_pd(gains))

    def __call__(self, gains):
        return self.loss(gains)


def pd_design(
    plant: Plant,
    reference: AbstractReference,
    tau: float,
    t1: float,
    dt: float,
    scale,
    *,
    x0=None,
    weights: dict | None = None,
    u_scale: float = 1.0,
    u_max: float = 24.0,
    alpha: float = 1.0,
    beta: float = 2.0,
    t_final: float = 0.0,
    abscissa_target: float = 0.0,
    N: int = 24,
    max_delay: float | None = None,
    fts_target: float = 1.0,
) -> PDDesign:
    """Deprecated, use :class:`~jaxdelay.design.DesignProblem` with typed terms. Build and check
    a :class:`PDDesign`.

    Args:
        plant, reference: the loop's parts.  tau: delay [s] >= 0.  t1 > 0, dt > 0: horizon, step.
        scale: ``(n,)`` or scalar joint amplitudes [m or rad], > 0.
        x0: ``(2n,)`` initial plant state; default at rest on the reference at t = 0.
        weights: ``{term: weight >= 0}`` over :data:`LOSS_TERMS`; default ``{"tracking": 1}``.
        u_scale, u_max: voltage scales [V] > 0.  alpha, beta: Theorem 1 bounds > 0.
        t_final: [s] >= 0.  abscissa_target: [1/s] >= 0.  N: Chebyshev degree >= 4.
        max_delay: bound on the delays this design will be evaluated at [s]; default ``tau``.
        fts_target: horizon [s] > 0 of the ``fts`` term.
    """
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a jaxdelay.Plant; got {type(plant).__name__}")
    n = plant.n
    check_delay("tau", tau)
    try:
        scale = np.broadcast_to(np.asarray(scale, float), (n,)).copy()
    except (TypeError, ValueError):
        raise ValueError(
            f"scale must be a number or one amplitude per joint, shape ({n},); got "
            f"{np.shape(scale) if not isinstance(scale, str) else repr(scale)}"
        ) from None
    if not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError(f"scale must be finite and > 0 for every joint; got {scale.tolist()}")
    weights = {"tracking": 1.0} if weights is None else dict(weights)
    unknown = set(weights) - set(LOSS_TERMS)
    if unknown:
        raise ValueError(f"unknown loss terms {sorted(unknown)}; allowed: {list(LOSS_TERMS)}")
    w = {k: check_weight(weights.get(k, 0.0), f"weights[{k!r}]") for k in LOSS_TERMS}
    if not any(v > 0 for v in w.values()):
        raise ValueError(f"at least one weight must be > 0; got {weights}")
    terms = (
        Tracking(scale, w["tracking"]),
        Effort(u_scale, w["effort"]),
        VoltageExcess(u_max, w["voltage"]),
        AbscissaHinge(abscissa_target, w["abscissa"], N),
        Theorem1Margin(alpha, beta, t_final, w["theorem1"]),
        FTSMargin(
            alpha, beta, fts_target, state_weight(jnp.asarray(scale), FTS_BANDWIDTH), w["fts"]
        ),
    )
    return PDDesign(
        DesignProblem(plant, reference, tau, t1, dt, terms, x0=x0, N=N, max_delay=max_delay)
    )


def with_max_delay(design: PDDesign, max_delay: float) -> PDDesign:
    """Deprecated, use :meth:`DesignProblem.with_max_delay`: the same design with a longer
    history buffer (for sweeps over larger delays)."""
    return PDDesign(design.problem.with_max_delay(max_delay))


def formula_gains(plant: Plant, q0, omega0: float) -> dict:
    """Eq. (19) gains at ``q0``: Kp of eq. (19), Kv of critical damping clipped at 0
    (:func:`jaxdelay.control.eq19_gains` with H_ii at ``q0``), as ``{"Kp", "Kv"}``."""
    Kp, Kv = eq19_gains(
        jnp.diag(plant.chain.inertia_matrix(jnp.asarray(q0, float))), plant.motors, omega0
    )
    return {"Kp": jnp.asarray(Kp), "Kv": jnp.asarray(Kv)}


def gain_arrays(gains, n: int) -> dict:
    """``{"Kp": (n,), "Kv": (n,)}`` float arrays from scalars or per-joint values."""
    missing = {"Kp", "Kv"} - set(gains)
    if missing:
        raise ValueError(f"gains must have keys 'Kp' and 'Kv'; missing {sorted(missing)}")
    return {k: jnp.broadcast_to(jnp.asarray(gains[k], float), (n,)) for k in ("Kp", "Kv")}


def to_design_variables(gains, parametrization: str = "derivative-time") -> dict:
    """Deprecated, use :meth:`DerivativeTime.to_variables`. ``{"Kp", "Kv"}`` -> ``{"Kp", "Td"}``
    with ``Td = Kv / Kp`` [s] (``"derivative-time"``), or the gains themselves (``"gains"``)."""
    parametrization_from_name(parametrization)  # unknown names are errors
    if parametrization == "gains":
        return {"Kp": gains["Kp"], "Kv": gains["Kv"]}
    return {"Kp": gains["Kp"], "Td": gains["Kv"] / gains["Kp"]}


def from_design_variables(p, parametrization: str = "derivative-time") -> dict:
    """Deprecated, use :meth:`DerivativeTime.from_variables`. Inverse of
    :func:`to_design_variables`."""
    parametrization_from_name(parametrization)
    if parametrization == "gains":
        return {"Kp": p["Kp"], "Kv": p["Kv"]}
    return {"Kp": p["Kp"], "Kv": p["Kp"] * p["Td"]}


def learn_pd_gains(
    design: PDDesign, initial: dict, parametrization: str = "derivative-time", **minimize_kwargs
) -> OptimizeResult:
    """Deprecated, use :func:`~jaxdelay.design.learn` with a
    :class:`~jaxdelay.control.DelayedPD` and a parametrisation object. Minimise ``design.loss``
    from ``initial`` gains with :func:`jaxdelay.optimize.minimize`.

    ``parametrization="derivative-time"`` (default) optimises ``log Kp`` and ``log Td``,
    ``Td = Kv / Kp``; ``"gains"`` optimises ``log Kp`` and ``log Kv``. On the paper's robot the
    second is trapped: while Kp climbs from the eq. (19) value (1e-2 N_v C_E) the loss prefers a
    small Kv, log Kv falls, and adam stops on the plateau Kv -> 0 (loss 0.053 at tau = 0.2 s)
    before the better optimum Kv ~ 0.5 N_v C_E (loss 0.035) is reached; with Td the velocity
    gain grows with Kp and the run reaches the latter. ``result.params`` are ``{"Kp", "Kv"}``.
    """
    param = parametrization_from_name(parametrization)
    g = gain_arrays(initial, design.n)
    res = learn(design.problem, DelayedPD(g["Kp"], g["Kv"]), param, **minimize_kwargs)
    return eqx.tree_at(lambda r: r.params, res, {"Kp": res.params.Kp, "Kv": res.params.Kv})
