"""Which parameter change would explain a printed number that does not follow from the tables?

For quantities that are products of powers of the parameters (the actuator entries of eq. 7 with
F = 0 are), a change of parameter p by a factor k multiplies quantity e by k ** E[e, p], where
E[e, p] = d log|e| / d log p is the elasticity, obtained here by autodiff. A set S of at most two
parameters *explains* a joint's printed values when the least-squares log-changes of S, applied
exactly (not linearised), reproduce every printed value of that joint within ``rtol``. Required
values that coincide with another parameter of the same joint are flagged: they point to a
formula in which one symbol was written for another, rather than to a wrong table entry.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np


def _log_abs(fns, names):
    def f(log_p):
        p = dict(zip(names, jnp.exp(log_p)))
        return jnp.stack([jnp.log(jnp.abs(fn(p))) for fn in fns])

    return f


def explain(
    quantities: Mapping[str, Callable[[dict], jax.Array]],
    params: Mapping[str, float],
    printed: Mapping[str, float],
    rtol: float = 5e-3,
    max_changes: int = 2,
) -> list[dict]:
    """Minimal parameter changes that reproduce every printed quantity (magnitudes compared).

    Args:
        quantities: name -> function of a dict of scalar parameters.
        params: the parameter values as tabulated (positive).
        printed: name -> printed value, for the names in ``quantities``.
        rtol: relative tolerance for "reproduced" (printed values carry about 4 digits).
        max_changes: largest number of parameters changed at once.

    Returns:
        A list of candidate explanations, fewest changes first, each a dict with ``changes``
        (name -> {"printed": value, "required": value, "factor": value, "equals": other name or
        None}) and ``max_rel_error`` after applying them. Empty when the tabulated parameters
        already reproduce everything (or when nothing up to ``max_changes`` does).
    """
    names = list(params)
    qnames = list(quantities)
    fns = [quantities[q] for q in qnames]
    f = _log_abs(fns, names)
    log_p = jnp.log(jnp.asarray([params[n] for n in names], dtype=float))
    target = np.log(np.abs(np.asarray([printed[q] for q in qnames], dtype=float)))

    def max_err(lp):
        return float(np.max(np.abs(np.expm1(np.asarray(f(lp)) - target))))

    if max_err(log_p) <= rtol:
        return []
    residual = target - np.asarray(f(log_p))
    E = np.asarray(jax.jacfwd(f)(log_p))
    found = []
    for size in range(1, max_changes + 1):
        for subset in itertools.combinations(range(len(names)), size):
            Es = E[:, subset]
            if np.linalg.matrix_rank(Es) < size:
                continue
            delta, *_ = np.linalg.lstsq(Es, residual, rcond=None)
            lp = log_p.at[jnp.asarray(subset)].add(delta)
            err = max_err(lp)
            if err <= rtol:
                found.append(_describe(names, params, subset, np.exp(delta), err))
        if found:
            break
    return found


def _describe(names, params, subset, factors, err):
    changes = {}
    for i, k in zip(subset, factors):
        name = names[i]
        required = params[name] * k
        equals = [
            other
            for other in names
            if other != name and np.isclose(params[other], required, rtol=5e-3)
        ]
        changes[name] = {
            "printed": float(params[name]),
            "required": float(required),
            "factor": float(k),
            "equals": equals[0] if equals else None,
        }
    return {"changes": changes, "max_rel_error": err}
