"""Which leaves of a controller a design optimises, and in which variables.

A parametrisation maps a controller (any :class:`jaxdelay.control.AbstractController`, an
equinox Module whose gains are pytree leaves) to the design variables that the optimiser moves,
and back:

    variables = parametrization.to_variables(controller)        # a tuple of arrays, each > 0
    controller = parametrization.from_variables(controller, variables)

The optimiser (:func:`jaxdelay.optimize.minimize`) works on ``log(variables)``, so every design
variable stays positive: that is the positivity-by-parametrisation of gains, which must be
>= 0 for the laws of this library and are then > 0 along the whole run. The leaves are chosen
the equinox way, by a selector as in :func:`equinox.tree_at`: ``where=lambda c: (c.Kp, c.Kv)``.

* :class:`Leaves`: the selected leaves themselves (optimised as log leaf).
* :class:`DerivativeTime`: ``Kp`` and the derivative time ``Td = Kv / Kp`` [s] instead of
  ``Kv``, plus any further leaves chosen by ``extra`` (e.g. a PID's ``Ki``). On the paper's robot
  optimising log Kv directly stops on the plateau Kv -> 0 (loss 0.053 at tau = 0.2 s) before the
  better optimum Kv ~ 0.5 N_v C_E (loss 0.035) is reached; with Td the velocity gain grows with
  Kp (see :func:`jaxdelay.design.learn_pd_gains`).

Subclass :class:`AbstractParametrization` for others. :func:`named_leaves` gives the selected
leaves by name (their pytree path), for reports.
"""

from __future__ import annotations

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "PARAMETRIZATIONS",
    "AbstractParametrization",
    "DerivativeTime",
    "Leaves",
    "leaf_names",
    "named_leaves",
    "parametrization_from_name",
]


class _Marker:
    """Stands in for leaf ``index`` of a tree while a selector runs (see :func:`leaf_names`)."""

    def __init__(self, index: int):
        self.index = index


def _as_tuple(selected) -> tuple:
    return tuple(selected) if isinstance(selected, tuple | list) else (selected,)


def leaf_names(tree, where: Callable) -> tuple[str, ...]:
    """The pytree paths (``"Kp"``, ``"gravity.model.chain.masses"``, ...) of the leaves that
    ``where`` selects from ``tree``; a ``ValueError`` if ``where`` selects anything but leaves."""
    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(tree)
    marked = jax.tree_util.tree_unflatten(treedef, [_Marker(i) for i in range(len(paths_leaves))])
    try:
        selected = _as_tuple(where(marked))
    except Exception as e:  # e.g. an attribute the controller does not have
        raise ValueError(
            f"where could not select from {type(tree).__name__}: {type(e).__name__}: {e}"
        ) from None
    if not selected:
        raise ValueError("where must select at least one leaf; it selected none")
    names = []
    for s in selected:
        if not isinstance(s, _Marker):
            raise ValueError(
                f"where must select array leaves of the {type(tree).__name__} (e.g. "
                f"lambda c: (c.Kp, c.Kv)); it selected a {type(s).__name__}"
            )
        names.append(jax.tree_util.keystr(paths_leaves[s.index][0]).lstrip("."))
    if len(set(names)) != len(names):
        raise ValueError(f"where selects a leaf more than once: {names}")
    return tuple(names)


def named_leaves(tree, where: Callable) -> dict:
    """``{path: leaf}`` of the leaves ``where`` selects (for reports and JSON)."""
    return dict(zip(leaf_names(tree, where), _as_tuple(where(tree)), strict=True))


def _check_positive_leaves(names, values) -> None:
    for name, v in zip(names, values, strict=True):
        a = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(a) & (a > 0)):
            raise ValueError(
                f"{name} must be finite and > 0 to be optimised (the design works on its "
                f"logarithm); got {a.tolist()}"
            )


class AbstractParametrization(eqx.Module):
    """Controller <-> design variables (a tuple of positive arrays; optimised in log space)."""

    @abc.abstractmethod
    def to_variables(self, controller) -> tuple:
        """The design variables of ``controller``."""

    @abc.abstractmethod
    def from_variables(self, controller, variables) -> object:
        """``controller`` with the leaves the ``variables`` stand for replaced (traceable)."""

    def check(self, controller) -> tuple:
        """``to_variables(controller)`` after checking the selection and that every variable is
        finite and > 0; the error names the leaf."""
        names = self.variable_names(controller)  # checks the selection first
        values = self.to_variables(controller)
        _check_positive_leaves(names, values)
        return values

    @abc.abstractmethod
    def variable_names(self, controller) -> tuple[str, ...]:
        """Names of the design variables, in order."""


class Leaves(AbstractParametrization):
    """The leaves ``where`` selects, each optimised as ``log(leaf)`` (they must be > 0).

    Args:
        where: a selector as in :func:`equinox.tree_at`, e.g. ``lambda c: (c.Kp, c.Kv)`` or
            ``lambda c: c.Kp``.
    """

    where: Callable = eqx.field(static=True)

    def __init__(self, where: Callable):
        if not callable(where):
            raise ValueError(f"where must be a callable selector; got {where!r}")
        self.where = where

    def variable_names(self, controller):
        return leaf_names(controller, self.where)

    def to_variables(self, controller):
        return tuple(jnp.asarray(v, float) for v in _as_tuple(self.where(controller)))

    def from_variables(self, controller, variables):
        selected = self.where(controller)
        new = tuple(variables) if isinstance(selected, tuple | list) else variables[0]
        return eqx.tree_at(self.where, controller, new)


def _pd_gains(c):
    return (c.Kp, c.Kv)


class DerivativeTime(AbstractParametrization):
    """``Kp``, the derivative time ``Td = Kv / Kp`` [s], then the leaves ``extra`` selects; each
    optimised as its log. For any controller with fields ``Kp`` and ``Kv`` (the delayed PD, PID,
    computed torque and a user's own law of that form).

    Args:
        extra: optional selector of further positive leaves (e.g. ``lambda c: c.Ki``).
    """

    extra: Callable | None = eqx.field(static=True, default=None)

    def _check(self, controller):
        if not (hasattr(controller, "Kp") and hasattr(controller, "Kv")):
            raise ValueError(
                f"DerivativeTime needs a controller with fields Kp and Kv; "
                f"{type(controller).__name__} has none (use Leaves(where=...))"
            )

    def variable_names(self, controller):
        self._check(controller)
        kp, kv = leaf_names(controller, _pd_gains)
        names = (kp, f"{kv}/{kp}")
        if self.extra is not None:
            names += leaf_names(controller, self.extra)
        return names

    def to_variables(self, controller):
        self._check(controller)
        Kp, Kv = (jnp.asarray(g, float) for g in _pd_gains(controller))
        out = (Kp, Kv / Kp)
        if self.extra is not None:
            out += tuple(jnp.asarray(v, float) for v in _as_tuple(self.extra(controller)))
        return out

    def from_variables(self, controller, variables):
        Kp, Td, *rest = variables
        controller = eqx.tree_at(_pd_gains, controller, (Kp, Kp * Td))
        if self.extra is not None:
            selected = self.extra(controller)
            new = tuple(rest) if isinstance(selected, tuple | list) else rest[0]
            controller = eqx.tree_at(self.extra, controller, new)
        return controller


#: the named parametrisations of the PD design (``learn_pd_gains(parametrization=...)``, configs)
PARAMETRIZATIONS = ("derivative-time", "gains")


def parametrization_from_name(name: str) -> AbstractParametrization:
    """``"derivative-time"`` -> :class:`DerivativeTime`, ``"gains"`` -> ``Leaves(Kp, Kv)``;
    any other name is a ``ValueError`` listing the allowed ones."""
    if name == "derivative-time":
        return DerivativeTime()
    if name == "gains":
        return Leaves(_pd_gains)
    raise ValueError(f"parametrization must be one of {list(PARAMETRIZATIONS)}; got {name!r}")
