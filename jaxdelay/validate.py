"""Input checks for the whole library: one rule per quantity, clear errors before tracing.

Every check is called ``check_<quantity>(name, value, ...)``: the parameter's name first (it
goes into the message), then the value. A check raises ``ValueError`` naming the parameter and
the allowed range, and returns the value converted (a float array, a Python float or int).
Values that are traced (inside ``jit``/``vmap``/``grad``) are checked for shape only: their
values are unknown until run time.

This module is the bottom layer: it imports only jax and numpy.
"""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "CHEBYSHEV_DEGREE_MAX",
    "CHEBYSHEV_DEGREE_MIN",
    "check_array",
    "check_chebyshev_degree",
    "check_delay",
    "check_finite",
    "check_grid",
    "check_int",
    "check_positive",
    "check_static_float",
    "check_system",
    "check_vector",
    "concrete_value",
    "float_dtype",
    "is_concrete",
    "warn_if_float32",
]

#: smallest Chebyshev degree N accepted (see :func:`check_chebyshev_degree`)
CHEBYSHEV_DEGREE_MIN = 4
#: largest Chebyshev degree N accepted (see :func:`check_chebyshev_degree`)
CHEBYSHEV_DEGREE_MAX = 200


def is_concrete(x) -> bool:
    """True when every leaf of the pytree ``x`` holds a value now (none is a JAX tracer)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def concrete_value(x) -> np.ndarray | None:
    """``x`` as a NumPy array if its value is known now, else ``None`` (a tracer)."""
    if not is_concrete(x):
        return None
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def float_dtype():
    """The default floating dtype (float64 when ``jax_enable_x64`` is on)."""
    return jnp.result_type(float)


def warn_if_float32(where: str) -> None:
    """Warn when float64 is off: stiff actuator poles (~1e7 1/s) beside slow motions need it."""
    if float_dtype() != jnp.float64:
        warnings.warn(
            f"{where}: float64 is disabled, so computations run in float32 (about 7 digits), "
            "which cannot resolve stiff time constants (~1e-7 s) beside motions of seconds; "
            "enable it with jax.config.update('jax_enable_x64', True) before creating arrays.",
            stacklevel=3,
        )


def _fmt(shape: tuple) -> str:
    inner = ", ".join("n" if s is None else str(s) for s in shape)
    return f"({inner}{',' if len(shape) == 1 else ''})"


def check_array(name: str, value, shape: tuple) -> jax.Array:
    """A real float array of ``shape`` (``None`` in ``shape`` matches any size)."""
    if jnp.iscomplexobj(value):
        raise ValueError(f"{name} must be real, of shape {_fmt(shape)}; got a complex array")
    try:
        arr = jnp.asarray(value, dtype=float_dtype())
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"{name} must be a real array of shape {_fmt(shape)}; got {value!r}"
        ) from e
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape))
    if not ok:
        raise ValueError(f"{name} must have shape {_fmt(shape)}; got shape {tuple(arr.shape)}")
    return arr


def check_vector(name: str, value, n: int | None = None) -> jax.Array:
    """A 1-D float array of length ``n`` (any length >= 1 when ``n`` is None)."""
    arr = check_array(name, value, (n,))
    if arr.shape[0] == 0:
        raise ValueError(f"{name} must not be empty")
    return arr


def check_finite(name: str, value) -> jax.Array:
    """A float array whose entries, when concrete, are all finite (no NaN, no inf)."""
    arr = jnp.asarray(value, dtype=float_dtype())
    v = concrete_value(arr)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite; got {v.tolist()}")
    return arr


def check_positive(name: str, value, *, strict: bool = True, shape: tuple | None = None):
    """A float array, finite and ``> 0`` everywhere (``strict=False``: ``>= 0``).

    Args:
        name: the parameter's name, for the message.
        value: scalar or array.
        strict: ``> 0`` (True) or ``>= 0`` (False).
        shape: required shape (``()`` for a scalar, ``None`` in it for any size); default: any.
    """
    arr = check_array(name, value, shape) if shape is not None else check_finite(name, value)
    rel = "> 0" if strict else ">= 0"
    v = concrete_value(arr)
    if v is not None:
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite and {rel}; got {v.tolist()}")
        if np.any(v <= 0 if strict else v < 0):
            raise ValueError(f"{name} must be {rel} everywhere; got {v.tolist()}")
    return arr


def check_static_float(name: str, value, *, positive: bool = False) -> float:
    """A concrete, finite Python float (it fixes array sizes or a step count); ``> 0`` if
    ``positive``."""
    if not is_concrete(value):
        raise ValueError(
            f"{name} must be a concrete number (it is fixed at compile time); got a traced "
            "value. Pass it as a Python float, or mark it static under jit."
        )
    arr = np.asarray(value)
    if arr.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}.")
    if np.iscomplexobj(arr):
        raise ValueError(f"{name} must be real, got {value!r}.")
    out = float(arr)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}.")
    if positive and not out > 0:
        raise ValueError(f"{name} must be > 0, got {out}.")
    return out


def check_delay(name: str, value) -> jax.Array:
    """A delay in seconds: a real scalar, finite and ``>= 0`` (may be traced)."""
    if np.ndim(value) != 0:
        raise ValueError(
            f"{name} must be a scalar delay (seconds) >= 0; got shape {np.shape(value)} "
            "(use jax.vmap for many delays)."
        )
    if jnp.iscomplexobj(value):
        raise ValueError(f"{name} must be a real delay >= 0; got a complex value.")
    v = concrete_value(value)
    if v is not None:
        if not np.isfinite(v):
            raise ValueError(f"{name} must be finite and >= 0 (a delay in seconds); got {v}.")
        if v < 0:
            raise ValueError(f"{name} must be >= 0 (a delay in seconds); got {v}.")
    return jnp.asarray(value, dtype=float_dtype())


def check_delayed_system(A0, A1, tau) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``x' = A0 x(t) + sum_k A1[k] x(t - tau[k])``: one delay (``A1`` ``(n, n)``, ``tau`` a
    scalar: :func:`check_system`, :func:`check_delay`) or several (``A1`` ``(m, n, n)`` stacked,
    ``tau`` ``(m,)``, each delay finite and ``>= 0``). Returns float arrays."""
    if np.ndim(A1) != 3:
        A0, A1 = check_system(A0, A1)
        return A0, A1, check_delay("tau", tau)
    m = np.shape(A1)[0]
    if m < 1:
        raise ValueError("A1 must hold at least one delayed matrix; got shape (0, n, n).")
    A0, _ = check_system(A0, A1[0])
    for k in range(m):
        check_system(A0, A1[k])
    if np.shape(tau) != (m,):
        raise ValueError(
            f"tau must have one delay per matrix of A1, shape ({m},); got shape {np.shape(tau)}"
        )
    for k in range(m):
        check_delay(f"tau[{k}]", tau[k])
    return A0, jnp.asarray(A1, dtype=float_dtype()), jnp.asarray(tau, dtype=float_dtype())


def check_int(name: str, value, low: int, high: int | None = None) -> int:
    """A Python (or NumPy) integer in ``[low, high]`` (``high=None``: no upper bound).

    Floats are refused even when integral (``2.0``): an integer here counts something (steps,
    roots, nodes) and a float usually means a mixed-up argument.
    """
    rng = f">= {low}" if high is None else f"in [{low}, {high}]"
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be {rng} (an integer); got {value!r}")
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be {rng} (an integer); got {value}")
    return int(value)


def check_chebyshev_degree(name: str, value) -> int:
    """The Chebyshev degree ``N`` of a delay discretisation: an integer, 4 <= N <= 200.

    ``N`` fixes the ``N + 1`` Chebyshev extremal nodes on ``[-tau, 0]`` that carry the history
    in the generator discretisation (:mod:`jaxdelay.stability.spectrum`) and in the
    solution-operator norm (:mod:`jaxdelay.stability.exact_fts`); it is static (it sets array
    shapes). Why these bounds:

    - ``N >= 4``: a floor below which the discretisation is meaningless, not a convergence
      guarantee (compare ``N`` with ``2 N``). The collocation gives accurate candidates for
      roots with ``|s tau| <~ 0.8 N`` (:mod:`jaxdelay.stability.spectrum`), and the first root
      of a delay-induced chain sits at ``|Im s| tau ~ pi``, so ``N < 4`` leaves even that root
      to Newton's luck (on ``x' = -50 x - 49 x(t - 1)`` N = 1 finds no root; N = 2 and 3 happen
      to). The solution-operator norm holds histories as polynomials of degree ``N`` and
      converges only algebraically: the worst-case growth of ``x' = -x + 0.5 x(t - 1)`` at
      t = 0.3 is 0.41, 0.50, 0.57, 0.58 at N = 1..4 against 0.605 at N = 64.
    - ``N <= 200``: the generator is ``n (N + 1)`` square (its ``eig`` and ``expm`` cost
      ``O(n^3 N^3)``) and its derivative block has entries ``O(N^2)``, so rounding grows like
      ``N^2 eps``; 200 already resolves ``|s tau| <~ 160``, and a larger N buys no accuracy in
      float64, only time.
    """
    return check_int(name, value, CHEBYSHEV_DEGREE_MIN, CHEBYSHEV_DEGREE_MAX)


def check_grid(name: str, values, *, nonnegative: bool = False) -> jax.Array:
    """A non-empty 1-D grid of finite values (``nonnegative``: delays, all ``>= 0``)."""
    arr = jnp.asarray(values, dtype=float_dtype())
    if arr.ndim != 1 or arr.shape[0] < 1:
        raise ValueError(f"{name} must be a non-empty 1-D grid; got shape {arr.shape}")
    v = concrete_value(arr)
    if v is not None:
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must have only finite entries")
        if nonnegative and np.any(v < 0):
            raise ValueError(
                f"{name} must be >= 0 everywhere (delays in seconds); got min {v.min()}"
            )
    return arr


def check_system(A0, A1) -> tuple[jax.Array, jax.Array]:
    """The matrices of ``x' = A0 x(t) + A1 x(t - tau)``: real, square ``(n, n)``, n >= 1, finite.

    Returns them as float arrays. (Two values with fixed names, so no ``name`` argument.)
    """
    for name, a in (("A0", A0), ("A1", A1)):
        shape = np.shape(a)
        if len(shape) != 2 or shape[0] != shape[1] or shape[0] < 1:
            raise ValueError(
                f"{name} must be a square (n, n) matrix with n >= 1; got shape {shape}."
            )
        if jnp.iscomplexobj(a):
            raise ValueError(f"{name} must be real; got a complex array.")
    if np.shape(A0) != np.shape(A1):
        raise ValueError(
            f"A0 and A1 must have the same shape (n, n); got {np.shape(A0)} and {np.shape(A1)}."
        )
    for name, a in (("A0", A0), ("A1", A1)):
        v = concrete_value(a)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must have only finite entries (got NaN or inf).")
    warn_if_float32("stability (spectral abscissa, Theorem 1, critical delay)")
    return jnp.asarray(A0, dtype=float_dtype()), jnp.asarray(A1, dtype=float_dtype())
