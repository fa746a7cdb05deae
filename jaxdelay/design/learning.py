"""Learning a controller's gains by gradient descent through the delayed loop.

:func:`learn` minimises :meth:`DesignProblem.loss` over the design variables of a
parametrisation (:mod:`jaxdelay.design.parametrization`) with :func:`jaxdelay.optimize.minimize`
(adam on the log of each variable, gradient clipping, a NaN guard, early stopping, resumable
checkpoints); :func:`learn_scan` takes a fixed number of steps in one ``lax.scan``
(:func:`jaxdelay.optimize.minimize_scan`), so ``jax.vmap`` runs one optimisation per delay.
Both return the learned controller itself as ``result.params``.

The loss handed to the optimiser is an equinox Module (problem, start controller,
parametrisation), so the compiled step of :func:`minimize` is reused by a second :func:`learn` of
the same structure: another delay, other start gains, a resumed run.
"""

from __future__ import annotations

import equinox as eqx

from jaxdelay.control.base import AbstractController
from jaxdelay.design.parametrization import AbstractParametrization, DerivativeTime
from jaxdelay.design.problem import DesignProblem
from jaxdelay.optimize import OptimizeResult, ScanResult, minimize, minimize_scan

__all__ = ["learn", "learn_scan"]


def _check(problem, controller, parametrization):
    if not isinstance(problem, DesignProblem):
        raise ValueError(f"problem must be a DesignProblem; got {type(problem).__name__}")
    if not isinstance(controller, AbstractController):
        raise ValueError(
            f"controller must be a jaxdelay controller (AbstractController); got "
            f"{type(controller).__name__}"
        )
    if not isinstance(parametrization, AbstractParametrization):
        raise ValueError(
            "parametrization must be a jaxdelay.design parametrisation (Leaves(where=...), "
            f"DerivativeTime(), ...); got {parametrization!r}"
        )
    return parametrization.check(controller)


class _VariablesLoss(eqx.Module):
    """``problem.loss`` as a function of the design variables (a pytree: its arrays are traced,
    so the optimiser's jitted step does not recompile for new values)."""

    problem: DesignProblem
    controller: AbstractController
    parametrization: AbstractParametrization

    def __call__(self, variables):
        return self.problem.loss(self.parametrization.from_variables(self.controller, variables))


def learn(
    problem: DesignProblem,
    controller: AbstractController,
    parametrization: AbstractParametrization | None = None,
    **minimize_kwargs,
) -> OptimizeResult:
    """Minimise ``problem.loss`` from ``controller`` over the leaves ``parametrization`` selects.

    Args:
        problem: the design problem.  controller: the start (its other leaves stay fixed).
        parametrization: default :class:`DerivativeTime` (``Kp`` and ``Td = Kv / Kp``).
        **minimize_kwargs: passed to :func:`jaxdelay.optimize.minimize` (``learning_rate``,
            ``b1``, ``max_steps``, ``patience``, ``rtol``, ``clip_norm``, ``checkpoint``,
            ``progress``...).

    Returns:
        An :class:`~jaxdelay.optimize.OptimizeResult` whose ``params`` is the learned controller.
    """
    parametrization = DerivativeTime() if parametrization is None else parametrization
    start = _check(problem, controller, parametrization)
    res = minimize(_VariablesLoss(problem, controller, parametrization), start, **minimize_kwargs)
    learned = parametrization.from_variables(controller, res.params)
    return eqx.tree_at(lambda r: r.params, res, learned)


def learn_scan(
    problem: DesignProblem,
    controller: AbstractController,
    parametrization: AbstractParametrization | None = None,
    *,
    steps: int,
    learning_rate: float = 0.3,
    b1: float = 0.9,
    clip_norm: float = 1.0,
) -> ScanResult:
    """``steps`` adam steps in one ``lax.scan`` (traceable, vmappable over ``problem.tau``);
    ``result.params`` is the best controller."""
    parametrization = DerivativeTime() if parametrization is None else parametrization
    start = parametrization.to_variables(controller)
    res = minimize_scan(
        _VariablesLoss(problem, controller, parametrization),
        start,
        steps=steps,
        learning_rate=learning_rate,
        b1=b1,
        clip_norm=clip_norm,
    )
    return eqx.tree_at(
        lambda r: r.params, res, parametrization.from_variables(controller, res.params)
    )
