"""A design problem over any controller: the loop, the simulation settings and the loss terms.

A :class:`DesignProblem` fixes everything but the controller: the plant, a reference, the delay,
the simulation horizon and step, and a tuple of loss terms (:mod:`jaxdelay.design.terms`). Its
:meth:`~DesignProblem.loss` of a controller is ``sum_k term_k.weight * term_k(...)``, a
differentiable scalar of the controller's pytree leaves (``jax.grad(problem.loss)(controller)``
gives a controller-shaped gradient); terms of weight 0 are not computed.
:meth:`~DesignProblem.metrics` reports every term of the problem (weight 0 included) as a
:class:`~jaxdelay.design.DesignMetrics`.

:meth:`~DesignProblem.loss`, :meth:`~DesignProblem.term_values` and
:meth:`~DesignProblem.metrics` each run as one compiled program (module-level ``eqx.filter_jit``
functions of the problem and the controller): a first call compiles one program (a user's eager
``jax.grad(problem.loss)`` two: the linearised forward and its transpose), not one per
primitive, and a new problem or controller of the same structure (another delay, other gains)
reuses it. The checks that need values are made on the host before the compiled call (the delay
against ``max_delay``) or after it (the warning when the linearisation's Newton did not converge).

**Robust design over a set of delays.** ``tau`` may be a delay set instead of a number
(:class:`~jaxdelay.design.DelayRange` ``(lo, hi, n)`` or :class:`~jaxdelay.design.DelaySet`
``(taus, weights)``, :mod:`jaxdelay.design.delays`): the loss is then
``aggregation([L(tau_1), ..., L(tau_n)], weights)`` with ``L(tau_i)`` the weighted sum of the terms
at delay ``tau_i`` (``jax.vmap`` over :meth:`~DesignProblem.with_delay`, one compiled program),
combined by :class:`~jaxdelay.design.WeightedMean` (default) or
:class:`~jaxdelay.design.SmoothWorstCase`. The exception is :class:`~jaxdelay.design.DelayMargin`:
its shortfall grows with the delay and the linearised loop does not depend on it, so it is
evaluated once, at the set's largest delay ``hi`` (``margin=0``: the critical delay at least
``hi``, the training term of the certificate :meth:`~DesignProblem.certificate`). ``tau`` (the
attribute) is then ``hi``, ``max_delay`` defaults to ``hi``, and :meth:`~DesignProblem.simulate`,
:meth:`~DesignProblem.fts` read the loop at ``hi``; :meth:`~DesignProblem.metrics` reports every
delay (a leading axis over the set). A number ``tau`` is the single-delay problem, unchanged.

The simulation terms read :func:`jaxdelay.simulate` at fixed steps ``dt`` with ``method``
(default ``"ros2-frozen"``: the loop's Jacobian frozen at the initial state, so a gradient costs
a few forward runs). The linearisation terms read :func:`jaxdelay.linearize` at the loop's
equilibrium with the reference held at q_r(0) (eqs. 12-13; Newton on F(y*, y*) = 0, whose
gradient reaches the gains by the implicit-function theorem: under gravity y* moves with Kp).
"""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.control.base import AbstractController
from jaxdelay.design.delays import (
    AbstractAggregation,
    AbstractDelays,
    RobustCertificate,
    WeightedMean,
    robust_certificate,
)
from jaxdelay.design.metrics import DesignMetrics
from jaxdelay.design.terms import (
    AbstractLinearizationTerm,
    AbstractSimulationTerm,
    AbstractTerm,
    DelayMargin,
    Effort,
    FTSMargin,
    Theorem1Margin,
    Tracking,
    VoltageExcess,
)
from jaxdelay.loop.closed_loop import ClosedLoop, Simulation, rest_state, simulate
from jaxdelay.loop.linearization import Linearization, linearize
from jaxdelay.model.plant import Plant
from jaxdelay.reference.base import AbstractReference
from jaxdelay.solver import METHODS
from jaxdelay.stability import spectral_abscissa
from jaxdelay.validate import (
    check_chebyshev_degree,
    check_delay,
    check_positive,
    check_static_float,
    concrete_value,
    is_concrete,
)

__all__ = ["FIXED_STEP_METHODS", "DesignProblem"]

#: the fixed-step methods a design problem simulates with (see :func:`jaxdelay.simulate`)
FIXED_STEP_METHODS = tuple(METHODS)  # the solver's names: "rk4", "ros2", "ros2-frozen"


def _first(terms, kind):
    return next((t for t in terms if isinstance(t, kind)), None)


class DesignProblem(eqx.Module):
    """The loss and metrics of any controller on one delayed loop.

    Args:
        plant, reference: the loop's plant and reference.
        tau: delay [s] >= 0 (a leaf: vmap over :meth:`with_delay`), or a delay set
            (:class:`~jaxdelay.design.DelayRange`, :class:`~jaxdelay.design.DelaySet`): a robust
            problem (see the module).
        t1: horizon [s] > 0.  dt: fixed step [s], 0 < dt <= t1.
        terms: a tuple of loss terms (:mod:`jaxdelay.design.terms`), at least one of weight > 0.
        x0: ``(2n,)`` initial (and history) plant state; default at rest on the reference at 0.
        N: Chebyshev degree (>= 4) of the abscissa that :meth:`metrics` reports.
        max_delay: static bound [s] >= tau on the delays the problem is evaluated at (the history
            buffer's length); default ``tau`` (a delay set's largest delay).
        method: one of :data:`FIXED_STEP_METHODS`.
        aggregation: how a robust problem combines the per-delay losses
            (:class:`~jaxdelay.design.WeightedMean` by default,
            :class:`~jaxdelay.design.SmoothWorstCase`); only with a delay set as ``tau``.
        delays: the delay set again, with ``tau`` its largest delay: how
            ``dataclasses.replace`` rebuilds a robust problem (give the set as ``tau``).
    """

    plant: Plant
    reference: AbstractReference
    tau: Array
    x0: Array
    terms: tuple
    delays: AbstractDelays | None
    aggregation: AbstractAggregation | None
    t1: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    N: int = eqx.field(static=True)
    max_delay: float = eqx.field(static=True)
    method: str = eqx.field(static=True)

    def __init__(
        self,
        plant: Plant,
        reference: AbstractReference,
        tau,
        t1: float,
        dt: float,
        terms,
        *,
        x0=None,
        N: int = 24,
        max_delay: float | None = None,
        method: str = "ros2-frozen",
        aggregation: AbstractAggregation | None = None,
        delays: AbstractDelays | None = None,
    ):
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a jaxdelay.Plant; got {type(plant).__name__}")
        if not isinstance(reference, AbstractReference):
            raise ValueError(
                f"reference must be a jaxdelay reference; got {type(reference).__name__}"
            )
        n = plant.n
        tau, delays, aggregation = _delay_arguments(tau, delays, aggregation)
        tau_value = float(check_delay("tau", tau))
        t1 = float(check_positive("t1", t1, shape=()))
        dt = float(check_positive("dt", dt, shape=()))
        if dt > t1:
            raise ValueError(f"dt must be <= t1; got dt = {dt}, t1 = {t1}")
        terms = tuple(terms) if isinstance(terms, tuple | list) else (terms,)
        bad = [type(t).__name__ for t in terms if not isinstance(t, AbstractTerm)]
        if not terms or bad:
            raise ValueError(
                "terms must be a non-empty tuple of loss terms (jaxdelay.design.Tracking, ...); "
                f"got {bad or 'none'}"
            )
        if not any(t.weight > 0 for t in terms):
            raise ValueError(
                f"at least one term weight must be > 0; got {[t.weight for t in terms]}"
            )
        for t in terms:
            if isinstance(t, Tracking) and t.scale.shape not in ((), (1,), (n,)):
                raise ValueError(
                    f"Tracking.scale must be a number or shape ({n},) for {n} joints; got "
                    f"{t.scale.shape}"
                )
            if isinstance(t, VoltageExcess) and t.u_max.shape not in ((), (1,), (n,)):
                raise ValueError(
                    f"VoltageExcess.u_max must be a number or shape ({n},) for {n} joints; got "
                    f"{t.u_max.shape}"
                )
        max_delay = tau_value if max_delay is None else float(max_delay)
        if not (np.isfinite(max_delay) and max_delay >= tau_value):
            raise ValueError(
                f"max_delay must be finite and >= tau = {tau_value}; got {max_delay!r}"
            )
        if method not in FIXED_STEP_METHODS:
            raise ValueError(f"method must be one of {list(FIXED_STEP_METHODS)}; got {method!r}")
        if x0 is None:
            x0 = rest_state(reference)
        x0 = jnp.asarray(x0, float)
        if x0.shape != (2 * n,):
            raise ValueError(f"x0 must have shape ({2 * n},); got {x0.shape}")
        self.plant, self.reference = plant, reference
        self.tau = jnp.asarray(tau, float)
        self.x0 = x0
        # a term's delay-dependent sizes (FTSMargin's segments) are fixed at the smallest positive
        # delay it is evaluated at: enough segments for every larger one
        positive = tau_value if delays is None else _smallest_positive(delays, tau_value)
        self.terms = tuple(
            t.at_delay(positive) if isinstance(t, AbstractLinearizationTerm) else t for t in terms
        )
        self.delays, self.aggregation = delays, aggregation
        self.t1, self.dt, self.N = t1, dt, check_chebyshev_degree("N", N)
        self.max_delay, self.method = max_delay, method

    @property
    def n(self) -> int:
        return self.plant.n

    @property
    def robust(self) -> bool:
        """Whether the problem is over a delay set (``tau`` given as one)."""
        return self.delays is not None

    def with_delay(self, tau) -> DesignProblem:
        """The same problem at the one delay ``tau`` (traceable; must stay <= ``max_delay``); a
        robust problem's delay set is dropped (this is how its loss is vmapped)."""
        single = eqx.tree_at(lambda p: p.tau, self, jnp.asarray(tau, float))
        if self.delays is None:
            return single
        return _without_set(single)

    def with_max_delay(self, max_delay: float) -> DesignProblem:
        """The same problem with a history buffer for delays up to ``max_delay`` [s]."""
        return dataclasses.replace(self, max_delay=max(float(max_delay), self.max_delay))

    def loop(self, controller: AbstractController) -> ClosedLoop:
        return ClosedLoop(self.plant, controller, self.reference)

    def simulate(
        self, controller: AbstractController, dt: float | None = None, *, throw: bool = True
    ) -> Simulation:
        """The delayed closed loop with ``controller`` (``dt`` overrides the problem's step).

        ``throw``: as :func:`jaxdelay.simulate`'s (a failure raises by default); the loss and
        the metrics pass ``False`` and report a failure themselves (a NaN loss, ``failed``)."""
        return simulate(
            self.plant,
            controller,
            self.reference,
            self.tau,
            self.t1,
            self.dt if dt is None else dt,
            x0=self.x0,
            method=self.method,
            max_delay=self.max_delay,
            throw=throw,
        )

    def linearize(self, controller: AbstractController) -> Linearization:
        """The loop linearised at its equilibrium, reference held at q_r(0) (eqs. 12-13)."""
        return linearize(self.loop(controller))

    def term_values(self, controller: AbstractController) -> tuple:
        """Each term's value (a scalar), in the order of :attr:`terms`; ``None`` for weight 0.
        Robust problem: ``(n_delays,)`` per term, one value per delay of the set, except a
        :class:`~jaxdelay.design.DelayMargin` (a scalar, at the largest delay)."""
        return _term_values_jit(self._checked(), controller)

    def loss(self, controller: AbstractController) -> Array:
        """``sum_k weight_k * term_k``: the differentiable design objective (one compiled
        program; ``jax.grad(problem.loss)`` differentiates through it). Robust problem:
        ``aggregation([sum_k weight_k term_k(tau_i)]_i, weights)`` plus the delay-margin term at
        the largest delay (see the module)."""
        return _loss_jit(self._checked(), controller)

    def losses_per_delay(self, controller: AbstractController) -> Array:
        """Robust problem: ``(n_delays,)`` the loss ``sum_k weight_k term_k(tau_i)`` at each delay
        of the set, before the aggregation (the delay-margin term left out)."""
        if self.delays is None:
            raise ValueError("losses_per_delay needs a robust problem (tau given as a delay set)")
        return _per_delay_jit(self._checked(), controller)

    def certificate(self, controller: AbstractController) -> RobustCertificate:
        """Exact asymptotic stability of the linearised loop at every delay of ``[0, hi]``
        (``hi``: the set's largest delay, or ``tau``): stable at ``tau = 0`` and critical delay
        ``>= hi``, from the crossing frequencies (:func:`jaxdelay.design.robust_certificate`;
        host NumPy, not traceable). Local stability of the equilibrium the loop is linearised at
        (reference held at q_r(0))."""
        lin = _linearize_jit(self, controller)
        return robust_certificate(np.asarray(lin.A0), np.asarray(lin.A1), float(self.tau))

    def __call__(self, controller: AbstractController) -> Array:
        return self.loss(controller)

    def metrics(
        self, controller: AbstractController, dt: float | None = None, trajectory: bool = False
    ) -> DesignMetrics:
        """Every metric of ``controller`` (one compiled program; traceable: vmap over
        controllers or delays).

        The simulation terms of the problem per joint (any weight), ``failed``, the abscissa at
        Chebyshev degree :attr:`N` and, with a :class:`~jaxdelay.design.Theorem1Margin` term,
        Theorem 1 on the linearised loop; see :class:`~jaxdelay.design.DesignMetrics`. Robust
        problem: every field with a leading axis over the set's delays (``problem.delays.taus``;
        the worst case is the maximum over that axis). The exact FTS growth is not included (it
        costs block-Toeplitz matrix exponentials per delay
        interval): :meth:`fts`. A
        :class:`UserWarning` names the residual when the equilibrium's Newton did not converge
        (when the result is concrete, i.e. not under ``jit``/``vmap``).
        """
        if dt is not None:  # a Python float: static in the compiled call (a new dt compiles anew)
            dt = check_static_float("dt", dt, positive=True)
        if self.delays is None:
            metrics, converged, residual = _metrics_jit(self._checked(), controller, dt, trajectory)
        else:
            metrics, converged, residual = _robust_metrics_jit(
                self._checked(), controller, dt, trajectory
            )
            converged, residual = jnp.all(converged), jnp.max(residual)
        if is_concrete(converged) and not bool(converged):
            warnings.warn(
                "DesignProblem.metrics: the loop's equilibrium (reference held at q_r(0)) was not "
                f"found, Newton's residual ||F|| = {float(residual):.3g}; the abscissa and "
                "Theorem 1 are of the loop linearised off-equilibrium",
                UserWarning,
                stacklevel=2,
            )
        return metrics

    def _checked(self) -> DesignProblem:
        """``self`` after the host-side check of a concrete delay (inside the compiled call the
        delay is traced and :func:`jaxdelay.solve_dde` can no longer check it)."""
        taus = None if self.delays is None else concrete_value(self.delays.taus)
        if taus is not None and float(np.max(taus)) > self.max_delay:
            raise ValueError(
                f"the delay set's largest delay {float(np.max(taus))} exceeds the problem's "
                f"max_delay = {self.max_delay}: use problem.with_max_delay(...)"
            )
        tau = concrete_value(self.tau)
        if tau is not None:
            check_delay("tau", tau)
            if float(tau) > self.max_delay:
                raise ValueError(
                    f"tau = {float(tau)} exceeds the problem's max_delay = {self.max_delay} (the "
                    "history buffer's bound): build the problem with a larger max_delay, or use "
                    "problem.with_max_delay(...)"
                )
        return self

    def fts(self, controller: AbstractController):
        """Exact FTS (:func:`jaxdelay.stability.fts`) of the linearised loop with the settings of
        the problem's :class:`~jaxdelay.design.FTSMargin` term (an error without one)."""
        term = _first(self.terms, FTSMargin)
        if term is None:
            raise ValueError("the problem has no FTSMargin term; add one (weight 0 to only report)")
        return term.result(self.linearize(controller), self.tau)


# The compiled entry points: module-level functions of (problem, controller), so that
# ``eqx.filter_jit`` caches one program per structure (arrays traced, static fields hashed).


def _delay_arguments(tau, delays, aggregation):
    """``(scalar tau, delay set or None, aggregation or None)`` of the constructor's arguments."""
    if isinstance(tau, AbstractDelays):
        if delays is not None:
            raise ValueError("give the delay set once, as tau (not also as delays=)")
        delays, tau = tau, tau.hi
    elif delays is not None:  # dataclasses.replace of a robust problem: tau is the set's hi
        if not isinstance(delays, AbstractDelays):
            raise ValueError(
                f"delays must be a DelayRange or DelaySet; got {type(delays).__name__}"
            )
        if float(check_delay("tau", tau)) != delays.hi:
            raise ValueError(
                f"with delays=, tau must be the set's largest delay {delays.hi}; got {float(tau)} "
                "(give the delay set as tau instead)"
            )
    if delays is None:
        if aggregation is not None:
            raise ValueError(
                "aggregation combines the losses of a delay set: give tau as a DelayRange or "
                "DelaySet, or leave aggregation out"
            )
        return tau, None, None
    aggregation = WeightedMean() if aggregation is None else aggregation
    if not isinstance(aggregation, AbstractAggregation):
        raise ValueError(
            "aggregation must be jaxdelay.design.WeightedMean() or SmoothWorstCase(temperature); "
            f"got {aggregation!r}"
        )
    return tau, delays, aggregation


def _smallest_positive(delays: AbstractDelays, default: float) -> float:
    t = np.asarray(delays.taus)
    t = t[t > 0]
    return float(t.min()) if t.size else default


def _without_set(problem: DesignProblem) -> DesignProblem:
    """``problem`` with its delay set and aggregation dropped (a single-delay problem)."""
    return eqx.tree_at(
        lambda p: (p.delays, p.aggregation), problem, (None, None), is_leaf=lambda x: x is None
    )


def _per_delay_term(t) -> bool:
    """Whether a term of a robust problem is vmapped over the delays (all but DelayMargin)."""
    return not isinstance(t, DelayMargin)


def _term_values(problem: DesignProblem, controller: AbstractController, which=None) -> tuple:
    """Each term's value at ``problem.tau``; ``None`` for weight 0 or where ``which(term)`` is
    false."""
    active = [t.weight > 0 and (which is None or which(t)) for t in problem.terms]
    sim = lin = None
    if any(a and isinstance(t, AbstractSimulationTerm) for a, t in zip(active, problem.terms)):
        sim = problem.simulate(controller, throw=False)
    if any(a and isinstance(t, AbstractLinearizationTerm) for a, t in zip(active, problem.terms)):
        lin = linearize(problem.loop(controller), warn=False)
    out = []
    for a, t in zip(active, problem.terms, strict=True):
        if not a:
            out.append(None)
        elif isinstance(t, AbstractSimulationTerm):
            out.append(t(sim))
        elif isinstance(t, AbstractLinearizationTerm):
            out.append(t(lin, problem.tau))
        else:
            raise ValueError(f"{type(t).__name__} is neither a simulation nor a linearisation term")
    return tuple(out)


def _weighted(problem, values) -> Array:
    return sum(t.weight * v for t, v in zip(problem.terms, values, strict=True) if v is not None)


def _per_delay_values(problem: DesignProblem, controller) -> tuple:
    """The vmapped terms' values at each delay of the set, ``(n_delays,)`` each (None: not
    vmapped or weight 0). The linearisation does not depend on the delay, so under ``vmap`` it
    stays unbatched (computed once)."""
    single = _without_set(problem)

    def at(tau):
        return _term_values(single.with_delay(tau), controller, _per_delay_term)

    return jax.vmap(at)(problem.delays.taus)


def _once_values(problem: DesignProblem, controller) -> tuple:
    """The terms of a robust problem evaluated once, at its largest delay (DelayMargin)."""
    return _term_values(_without_set(problem), controller, lambda t: not _per_delay_term(t))


def _robust_term_values(problem, controller) -> tuple:
    per, once = _per_delay_values(problem, controller), _once_values(problem, controller)
    return tuple(o if p is None else p for p, o in zip(per, once, strict=True))


@eqx.filter_jit
def _term_values_jit(problem: DesignProblem, controller: AbstractController) -> tuple:
    if problem.delays is not None:
        return _robust_term_values(problem, controller)
    return _term_values(problem, controller)


@eqx.filter_jit
def _per_delay_jit(problem: DesignProblem, controller) -> Array:
    per = _weighted(problem, _per_delay_values(problem, controller))
    return jnp.zeros(problem.delays.n) + per  # all-once terms: zeros


@eqx.filter_jit
def _loss_jit(problem: DesignProblem, controller: AbstractController) -> Array:
    if problem.delays is None:
        return _weighted(problem, _term_values(problem, controller))
    total = 0.0
    if any(t.weight > 0 and _per_delay_term(t) for t in problem.terms):
        per = _weighted(problem, _per_delay_values(problem, controller))
        total = problem.aggregation(per, problem.delays.weights)
    return total + _weighted(problem, _once_values(problem, controller))


@eqx.filter_jit
def _linearize_jit(problem: DesignProblem, controller) -> Linearization:
    return linearize(problem.loop(controller), warn=False)


@eqx.filter_jit
def _robust_metrics_jit(problem: DesignProblem, controller, dt, trajectory):
    """:func:`_metrics_jit` at each delay of the set (leading axis)."""
    single = _without_set(problem)
    return jax.vmap(lambda tau: _metrics_jit(single.with_delay(tau), controller, dt, trajectory))(
        problem.delays.taus
    )


@eqx.filter_jit
def _metrics_jit(problem: DesignProblem, controller, dt, trajectory, spectrum=True):
    """``(DesignMetrics, Newton converged, Newton residual norm)``; with ``spectrum=False`` the
    abscissa is left NaN (``delay_sweep`` computes it for all delays at once, by continuation)."""
    sim = problem.simulate(controller, dt, throw=False)
    per_joint = {}
    for name, kind in (("tracking", Tracking), ("effort", Effort), ("voltage", VoltageExcess)):
        term = _first(problem.terms, kind)
        per_joint[name] = None if term is None else term.per_joint(sim)
    checked = sim.q if per_joint["tracking"] is None else per_joint["tracking"]
    finite = jnp.all(jnp.isfinite(checked))
    lin = linearize(problem.loop(controller), warn=False)
    if spectrum:
        sigma = spectral_abscissa(lin.A0, lin.A1, problem.tau, N=problem.N)
    else:
        sigma = jnp.full((), jnp.nan, dtype=lin.A0.dtype)
    th = _first(problem.terms, Theorem1Margin)
    th = None if th is None else th.result(lin, problem.tau)
    metrics = DesignMetrics(
        failed=(sim.result != 0) | ~finite,
        abscissa=sigma,
        stable=sigma < 0,
        **per_joint,
        theorem1_lambda_max=None if th is None else th.lambda_max,
        theorem1_margin=None if th is None else th.margin,
        theorem1_horizon=None if th is None else th.horizon,
        ts=sim.ts if trajectory else None,
        q=sim.q if trajectory else None,
        q_ref=sim.q_ref if trajectory else None,
    )
    return metrics, lin.converged, jnp.linalg.norm(lin.residual)
