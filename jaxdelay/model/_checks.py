"""Input validation shared by the model constructors: clear errors before anything is traced."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    """True when ``x`` holds values (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def float_dtype():
    """The default floating dtype (float64 when ``jax_enable_x64`` is on)."""
    return jnp.result_type(float)


def warn_if_float32(where: str) -> None:
    """Warn when float64 is off: the paper's actuator poles (~1e7 1/s) need it."""
    if float_dtype() != jnp.float64:
        warnings.warn(
            f"{where}: float64 is disabled, so computations run in float32, which cannot "
            "resolve the actuator time constants (~1e-7 s) beside 20 s motions; enable it with "
            "jax.config.update('jax_enable_x64', True) before creating arrays.",
            stacklevel=3,
        )


def check_array(name: str, value, shape: tuple) -> jax.Array:
    """Convert to a float array and check its shape; ``None`` in ``shape`` matches any size."""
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


def check_finite(name: str, arr) -> None:
    """Raise if a concrete array has NaN or infinite entries."""
    if is_concrete(arr) and not np.all(np.isfinite(np.asarray(arr))):
        raise ValueError(f"{name} must be finite; got {np.asarray(arr).tolist()}")


def check_positive(name: str, arr, strict: bool = True) -> None:
    """Raise if a concrete array has entries <= 0 (strict) or < 0."""
    if not is_concrete(arr):
        return
    a = np.asarray(arr)
    bad = a <= 0 if strict else a < 0
    if np.any(bad):
        rel = "> 0" if strict else ">= 0"
        raise ValueError(f"{name} must be {rel} everywhere; got {a.tolist()}")


def _fmt(shape: tuple) -> str:
    return (
        "("
        + ", ".join("n" if s is None else str(s) for s in shape)
        + ("," if len(shape) == 1 else "")
        + ")"
    )
