"""Design problems for the voltage PD of eq. (18): metrics, a weighted loss, and learning.

A :class:`PDDesign` fixes everything but the gains ``{"Kp": (n,), "Kv": (n,)}``: the plant, a
reference, the delay, the simulation horizon and the weights of the loss terms. Its
:meth:`~PDDesign.metrics` returns every design metric of a gain set (per joint where that makes
sense), and :meth:`~PDDesign.loss` their weighted combination, a differentiable scalar:

================  =====================================================================  ========
term              definition                                                             unit
================  =====================================================================  ========
``tracking``      mean_i (1/T) int ((q_ref,i - q_i) / scale_i)^2 dt (normalised ISE)       1
``effort``        mean_i (1/T) int (u_i / u_scale)^2 dt                                    1
``voltage``       mean_i (1/T) int max(|u_i| - u_max, 0)^2 dt / u_max^2                    1
``abscissa``      max(sigma + abscissa_target, 0), sigma = spectral abscissa of eq. (21)   1/s
``theorem1``      max(-margin, 0), margin of Theorem 1 / eq. (23) at ``t_final``            1
``fts``           max(ln max_{t <= fts_target} G(t) - ln(beta / alpha), 0), exact FTS      1
================  =====================================================================  ========

``fts`` uses :func:`jaxdelay.stability.fts` (worst-case growth ``G`` in the M2 norm, weight
:func:`~jaxdelay.stability.state_weight` with the joint amplitudes ``scale`` and
:data:`FTS_BANDWIDTH`); it is zero iff the loop is finite-time stable on ``[0, fts_target]``
for ``||phi||^2 <= alpha``, ``|x|_R^2 < beta`` (on a 51-point grid at Chebyshev degree ``N``;
on stiff loops with delayed velocity feedback ``G_N`` is not converged in ``N``, see the README).

The tracking terms come from :func:`jaxdelay.simulate` with the loop's Jacobian frozen
(``"ros2-frozen"``), so a gradient costs a few forward runs. The stability terms linearise the
loop by autodiff at its equilibrium with the reference held at q_r(0) (:func:`jaxdelay.linearize`,
eqs. 12-13; Newton on F(y*, y*) = 0, whose gradient reaches the gains by the implicit-function
theorem: under gravity y* moves with Kp) and
evaluate :func:`jaxdelay.stability.spectral_abscissa` (implicit-function gradients) and
:func:`jaxdelay.stability.theorem1` on (A_L0, A_L1). Terms with weight 0 are not computed.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax import Array

from jaxdelay.control.gains import eq19_gains
from jaxdelay.control.pd import DelayedPD
from jaxdelay.loop.closed_loop import ClosedLoop, simulate
from jaxdelay.loop.linearization import linearize
from jaxdelay.model.plant import Plant, join_state
from jaxdelay.objectives import control_effort, tracking_error, voltage_excess
from jaxdelay.optimize import OptimizeResult, minimize
from jaxdelay.reference.base import AbstractReference
from jaxdelay.stability import fts, fts_hinge, spectral_abscissa, state_weight, theorem1
from jaxdelay.validate import check_delay, check_positive

__all__ = [
    "LOSS_TERMS",
    "PARAMETRIZATIONS",
    "PDDesign",
    "formula_gains",
    "gain_arrays",
    "learn_pd_gains",
    "pd_design",
    "from_design_variables",
    "to_design_variables",
    "with_max_delay",
]

#: names of the loss terms, in the order of the table above
LOSS_TERMS = ("tracking", "effort", "voltage", "abscissa", "theorem1", "fts")
#: bandwidth [rad/s] of the velocity weight of the ``fts`` term
FTS_BANDWIDTH = 10.0


class PDDesign(eqx.Module):
    """A delayed-PD design problem; build it with :func:`pd_design` (which checks the input).

    Attributes:
        plant, reference: the loop's plant and reference.  scale: ``(n,)`` joint amplitudes
            [m or rad] that normalise the tracking error.  tau: delay [s] (a leaf: vmap over it).
        x0: ``(2n,)`` initial (and history) plant state.  u_scale [V], u_max [V]: voltage scales.
        alpha, beta: Theorem 1 bounds on squared norms.  t_final: where its margin is taken [s].
        abscissa_target: decay rate [1/s] below which the ``abscissa`` term starts to count.
        t1, dt: horizon and step [s].  weights: ``((term, weight), ...)``.  N: Chebyshev degree.
        max_delay: static bound on ``tau`` [s] (the history buffer's length).
        fts_target: horizon [s] the ``fts`` term asks for (static).
    """

    plant: Plant
    reference: AbstractReference
    scale: Array
    tau: Array
    x0: Array
    u_scale: Array
    u_max: Array
    alpha: Array
    beta: Array
    t_final: Array
    abscissa_target: Array
    t1: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    weights: tuple = eqx.field(static=True)
    N: int = eqx.field(static=True)
    max_delay: float = eqx.field(static=True)
    fts_target: float = eqx.field(static=True, default=1.0)

    @property
    def n(self) -> int:
        return self.plant.n

    def weight(self, term: str) -> float:
        return dict(self.weights).get(term, 0.0)

    def with_delay(self, tau) -> PDDesign:
        """The same problem at delay ``tau`` (traceable; must stay <= ``max_delay``)."""
        return eqx.tree_at(lambda d: d.tau, self, jnp.asarray(tau, float))

    def loop(self, gains) -> ClosedLoop:
        _check_gain_keys(gains)
        return ClosedLoop(self.plant, DelayedPD(gains["Kp"], gains["Kv"]), self.reference)

    def simulate(self, gains, dt: float | None = None):
        """The delayed closed loop with these gains (``dt`` overrides the design's step)."""
        _check_gain_keys(gains)
        return simulate(
            self.plant,
            DelayedPD(gains["Kp"], gains["Kv"]),
            self.reference,
            self.tau,
            self.t1,
            self.dt if dt is None else dt,
            x0=self.x0,
            method="ros2-frozen",
            max_delay=self.max_delay,
        )

    def _tracking_metrics(self, gains, dt=None, trajectory=False) -> dict:
        sim = self.simulate(gains, dt)
        tracking = tracking_error(sim, self.scale)
        out = {
            "tracking": tracking,
            "effort": control_effort(sim, self.u_scale),
            "voltage": voltage_excess(sim, self.u_max) / self.u_max**2,
            "failed": (sim.result != 0) | ~jnp.all(jnp.isfinite(tracking)),
        }
        if trajectory:
            out.update(ts=sim.ts, q=sim.q, q_ref=sim.q_ref)
        return out

    def _stability_metrics(self, gains, spectrum: bool = True, bound: bool = True) -> dict:
        """Spectral abscissa (``spectrum``) and Theorem 1 (``bound``) of the linearised loop."""
        lin = linearize(self.loop(gains))
        out = {}
        if spectrum:
            sigma = spectral_abscissa(lin.A0, lin.A1, self.tau, N=self.N)
            out.update(abscissa=sigma, stable=sigma < 0)
        if bound:
            th = theorem1(lin.A0, lin.A1, self.tau, self.alpha, self.beta, t_final=self.t_final)
            out.update(
                theorem1_lambda_max=th.lambda_max,
                theorem1_margin=th.margin,
                theorem1_horizon=th.horizon,
            )
        return out

    def fts(self, gains, n_times: int = 51):
        """Exact FTS (:func:`jaxdelay.stability.fts`) of the linearised loop on [0, fts_target]."""
        lin = linearize(self.loop(gains))
        R = state_weight(self.scale, FTS_BANDWIDTH)
        return fts(
            lin.A0,
            lin.A1,
            self.tau,
            self.alpha,
            self.beta,
            weight=R,
            t_max=self.fts_target,
            n_times=n_times,
            N=self.N,
        )

    def metrics(self, gains, dt: float | None = None, trajectory: bool = False) -> dict:
        """Every metric of a gain set (traceable; vmap over gains or over :meth:`with_delay`).

        Returns a dict: ``tracking``, ``effort``, ``voltage`` ``(n,)`` per joint (the terms of
        the table in the module docstring before the mean over joints); ``failed`` (the
        simulation did not finish or its error is not finite); ``abscissa`` [1/s], ``stable``;
        ``theorem1_lambda_max`` [1/s], ``theorem1_margin``, ``theorem1_horizon`` [s] (Theorem 1
        on the linearised loop). With ``trajectory``: also ``ts``, ``q``, ``q_ref``.
        """
        return {**self._tracking_metrics(gains, dt, trajectory), **self._stability_metrics(gains)}

    def terms(self, gains) -> dict:
        """The loss terms with nonzero weight, each a scalar (see the module docstring)."""
        out = {}
        if any(self.weight(t) for t in ("tracking", "effort", "voltage")):
            m = self._tracking_metrics(gains)
            for t in ("tracking", "effort", "voltage"):
                if self.weight(t):
                    out[t] = jnp.mean(m[t])
        spectrum, bound = bool(self.weight("abscissa")), bool(self.weight("theorem1"))
        if spectrum or bound:
            m = self._stability_metrics(gains, spectrum, bound)
            if spectrum:
                out["abscissa"] = jnp.maximum(m["abscissa"] + self.abscissa_target, 0.0)
            if bound:
                out["theorem1"] = jnp.maximum(-m["theorem1_margin"], 0.0)
        if self.weight("fts"):
            r = self.fts(gains)
            out["fts"] = fts_hinge(r.growth, r.ts, self.alpha, self.beta, self.fts_target)
        return out

    def loss(self, gains) -> Array:
        """``sum_k weight_k * term_k``: the differentiable design objective."""
        return sum(self.weight(t) * v for t, v in self.terms(gains).items())

    def __call__(self, gains) -> Array:
        return self.loss(gains)


def _check_gain_keys(gains) -> None:
    keys = list(gains) if isinstance(gains, dict) else []
    missing = sorted({"Kp", "Kv"} - set(keys))
    if missing:
        raise ValueError(
            "gains must be a dict with keys 'Kp' and 'Kv' (each (n,) or a number); missing "
            f"{missing} (got {type(gains).__name__} with keys {keys})"
        )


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
    """Build and check a :class:`PDDesign`.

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
    if not isinstance(reference, AbstractReference):
        raise ValueError(f"reference must be a jaxdelay reference; got {type(reference).__name__}")
    n = plant.n
    tau = float(check_delay("tau", tau))
    t1, dt = float(check_positive("t1", t1, shape=())), float(check_positive("dt", dt, shape=()))
    if dt > t1:
        raise ValueError(f"dt must be <= t1; got dt = {dt}, t1 = {t1}")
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
    for k, w in weights.items():
        if isinstance(w, bool) or not isinstance(w, int | float | np.number | np.ndarray):
            raise ValueError(f"weights[{k!r}] must be a finite number >= 0; got {w!r}")
        if np.ndim(w) != 0 or not (np.isfinite(float(w)) and float(w) >= 0):
            raise ValueError(f"weights[{k!r}] must be a finite number >= 0; got {w!r}")
    if not any(float(w) > 0 for w in weights.values()):
        raise ValueError(f"at least one weight must be > 0; got {weights}")
    check_delay("t_final", t_final)
    check_delay("abscissa_target", abscissa_target)
    if isinstance(N, bool) or not isinstance(N, int | np.integer) or N < 4:
        raise ValueError(f"N must be an integer >= 4; got {N!r}")
    max_delay = tau if max_delay is None else float(max_delay)
    if not (np.isfinite(max_delay) and max_delay >= tau):
        raise ValueError(f"max_delay must be finite and >= tau = {tau}; got {max_delay!r}")
    if x0 is None:
        x0 = join_state(reference(0.0).q, jnp.zeros(n))
    x0 = jnp.asarray(x0, float)
    if x0.shape != (2 * n,):
        raise ValueError(f"x0 must have shape ({2 * n},); got {x0.shape}")
    return PDDesign(
        plant=plant,
        reference=reference,
        scale=jnp.asarray(scale),
        tau=jnp.asarray(tau),
        x0=x0,
        u_scale=check_positive("u_scale", u_scale, shape=()),
        u_max=check_positive("u_max", u_max, shape=()),
        alpha=check_positive("alpha", alpha, shape=()),
        beta=check_positive("beta", beta, shape=()),
        t_final=jnp.asarray(float(t_final)),
        abscissa_target=jnp.asarray(float(abscissa_target)),
        t1=t1,
        dt=dt,
        weights=tuple(sorted((k, float(w)) for k, w in weights.items() if float(w) > 0)),
        N=int(N),
        max_delay=max_delay,
        fts_target=float(check_positive("fts_target", fts_target, shape=())),
    )


def with_max_delay(design: PDDesign, max_delay: float) -> PDDesign:
    """The same design with a longer history buffer (for sweeps over larger delays)."""
    return dataclasses.replace(design, max_delay=max(float(max_delay), design.max_delay))


def formula_gains(plant: Plant, q0, omega0: float) -> dict:
    """Eq. (19) gains at ``q0``: Kp of eq. (19), Kv of critical damping clipped at 0
    (:func:`jaxdelay.control.eq19_gains` with H_ii at ``q0``)."""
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


#: how :func:`learn_pd_gains` parametrises the gains (both keep them positive through logs)
PARAMETRIZATIONS = ("derivative-time", "gains")


def to_design_variables(gains, parametrization: str = "derivative-time") -> dict:
    """``{"Kp", "Kv"}`` -> the optimised variables: ``{"Kp", "Td"}`` with ``Td = Kv / Kp`` [s]
    (``"derivative-time"``), or the gains themselves (``"gains"``)."""
    if parametrization == "gains":
        return dict(gains)
    if parametrization == "derivative-time":
        return {"Kp": gains["Kp"], "Td": gains["Kv"] / gains["Kp"]}
    raise ValueError(
        f"parametrization must be one of {list(PARAMETRIZATIONS)}; got {parametrization!r}"
    )


def from_design_variables(p, parametrization: str = "derivative-time") -> dict:
    """Inverse of :func:`to_design_variables`."""
    if parametrization == "gains":
        return {"Kp": p["Kp"], "Kv": p["Kv"]}
    return {"Kp": p["Kp"], "Kv": p["Kp"] * p["Td"]}


def learn_pd_gains(
    design: PDDesign, initial: dict, parametrization: str = "derivative-time", **minimize_kwargs
) -> OptimizeResult:
    """Minimise ``design.loss`` from ``initial`` gains with :func:`jaxdelay.optimize.minimize`.

    ``parametrization="derivative-time"`` (default) optimises ``log Kp`` and ``log Td``,
    ``Td = Kv / Kp``; ``"gains"`` optimises ``log Kp`` and ``log Kv``. On the paper's robot the
    second is trapped: while Kp climbs from the eq. (19) value (1e-2 N_v C_E) the loss prefers a
    small Kv, log Kv falls, and adam stops on the plateau Kv -> 0 (loss 0.053 at tau = 0.2 s)
    before the better optimum Kv ~ 0.5 N_v C_E (loss 0.035) is reached; with Td the velocity
    gain grows with Kp and the run reaches the latter. ``result.params`` are always
    ``{"Kp", "Kv"}``.
    """
    start = to_design_variables(gain_arrays(initial, design.n), parametrization)
    res = minimize(
        lambda p: design.loss(from_design_variables(p, parametrization)), start, **minimize_kwargs
    )
    return eqx.tree_at(lambda r: r.params, res, from_design_variables(res.params, parametrization))
