"""Input checks for the stability layer.

Every check runs on concrete (non-traced) values only and raises ``ValueError`` naming the
argument and what is allowed. Traced values (inside ``jit``/``vmap``/``grad``) are checked for
shape only, since their values are unknown at trace time.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.model._checks import warn_if_float32

__all__ = ["check_delay", "check_k", "check_positive", "check_system", "concrete_value"]


def concrete_value(x) -> np.ndarray | None:
    """Return ``x`` as a NumPy array if its value is known now, else ``None`` (a tracer)."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _check_finite(name: str, x) -> None:
    value = concrete_value(x)
    if value is not None and not np.all(np.isfinite(value)):
        raise ValueError(f"{name} must have only finite entries (got NaN or inf).")


def check_system(A0, A1) -> tuple[jax.Array, jax.Array]:
    """Check ``A0``, ``A1`` are real square ``(n, n)`` matrices of the same shape, finite.

    Returns them as float64 (float32 under disabled x64) JAX arrays.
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
    _check_finite("A0", A0)
    _check_finite("A1", A1)
    warn_if_float32("stability (spectral abscissa, Theorem 1, critical delay)")
    dtype = jnp.result_type(float)
    return jnp.asarray(A0, dtype=dtype), jnp.asarray(A1, dtype=dtype)


def check_delay(tau, name: str = "tau") -> jax.Array:
    """Check a delay is a real scalar, finite and >= 0 (seconds)."""
    if np.ndim(tau) != 0:
        raise ValueError(f"{name} must be a scalar delay (seconds); got shape {np.shape(tau)}.")
    if jnp.iscomplexobj(tau):
        raise ValueError(f"{name} must be real; got a complex value.")
    value = concrete_value(tau)
    if value is not None:
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite and >= 0; got {value}.")
        if value < 0:
            raise ValueError(f"{name} must be >= 0 (a delay in seconds); got {value}.")
    return jnp.asarray(tau, dtype=jnp.result_type(float))


def check_grid(name: str, values, nonnegative: bool = False) -> jax.Array:
    """Check a non-empty 1-D grid of finite values (``nonnegative``: delays, all >= 0)."""
    arr = jnp.asarray(values, dtype=jnp.result_type(float))
    if arr.ndim != 1 or arr.shape[0] < 1:
        raise ValueError(f"{name} must be a non-empty 1-D grid; got shape {arr.shape}")
    a = np.asarray(arr)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must have only finite entries")
    if nonnegative and np.any(a < 0):
        raise ValueError(f"{name} must be >= 0 everywhere (delays in seconds); got min {a.min()}")
    return arr


def check_positive(x, name: str) -> jax.Array:
    """Check a real scalar is finite and > 0."""
    if np.ndim(x) != 0:
        raise ValueError(f"{name} must be a scalar; got shape {np.shape(x)}.")
    value = concrete_value(x)
    if value is not None and not (np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and > 0; got {value}.")
    return jnp.asarray(x, dtype=jnp.result_type(float))


def check_k(k, limit: int | None = None, name: str = "k") -> int:
    """Check ``k`` is a Python int >= 1 (and <= ``limit`` when given)."""
    if isinstance(k, bool) or not isinstance(k, int | np.integer):
        raise ValueError(f"{name} must be a Python int >= 1; got {k!r}.")
    if k < 1:
        raise ValueError(f"{name} must be >= 1; got {k}.")
    if limit is not None and k > limit:
        raise ValueError(f"{name} must be <= {limit} for this discretisation; got {k}.")
    return int(k)
