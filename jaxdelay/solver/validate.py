"""Host-side input checks for :func:`jaxdelay.solver.solve_dde` (run before compiling)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .stepper import AbstractStepper

__all__ = ["check_adaptive_options", "check_divergence_bound", "check_inputs", "is_concrete"]


def is_concrete(x) -> bool:
    """True when ``x`` holds a value on the host (not a JAX tracer)."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(x))


def _static_float(value, name: str) -> float:
    if not is_concrete(value):
        raise ValueError(
            f"{name} must be a concrete number (it fixes the number of steps); got a traced "
            "value. Pass it as a Python float, or mark it static under jit."
        )
    arr = np.asarray(value)
    if arr.shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {arr.shape}.")
    out = float(arr)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}.")
    return out


def check_divergence_bound(bound) -> float:
    """``None`` (no bound: only non-finite states count as divergence) or a float > 0."""
    if bound is None:
        return math.inf
    bound = _static_float(bound, "divergence_bound")
    if not bound > 0:
        raise ValueError(f"divergence_bound must be > 0 (or None), got {bound}.")
    return bound


def check_inputs(
    vector_field: Callable,
    history,
    tau,
    t1,
    dt,
    args,
    method: str,
    t0,
    max_delay,
    methods,
):
    """Validate the arguments; return ``(t0, t1, dt, max_delay, n, dtype)`` as host values.

    Raises:
        ValueError: naming the offending argument (see :func:`solve_dde`).
    """
    adaptive = dt is None
    if adaptive:
        if method not in (None, "rodas4"):
            raise ValueError(
                f"method={method!r} is a fixed-step method: give dt, or leave method=None "
                "(adaptive Rodas4, error-controlled by rtol and atol)."
            )
    elif method is not None and not isinstance(method, AbstractStepper) and method not in methods:
        raise ValueError(
            f"method must be one of {sorted(methods)} or a stepper instance, got {method!r}."
        )
    if not callable(vector_field):
        raise ValueError("vector_field must be callable f(t, x, x_delayed, args).")
    t0 = _static_float(t0, "t0")
    t1 = _static_float(t1, "t1")
    if not adaptive:
        dt = _static_float(dt, "dt")
        if dt <= 0.0:
            raise ValueError(f"dt must be > 0, got {dt}.")
    if t1 <= t0:
        raise ValueError(f"t1 must be > t0 (t0={t0}), got t1={t1}.")
    # the rule: dt may shrink to fit the span (h = (t1 - t0) / ceil((t1 - t0) / dt)), but a dt
    # larger than the span would silently become a single step of another size
    if not adaptive and dt > (t1 - t0) * (1 + 1e-12):
        raise ValueError(
            f"dt must be <= t1 - t0 = {t1 - t0} (at least one whole step in the span), got dt={dt}."
        )
    if jnp.result_type(float) != jnp.float64:
        warnings.warn(
            "solve_dde: float64 is disabled, so the solve runs in float32 (about 7 digits; the "
            "paper's stiff actuators need float64); enable it with "
            "jax.config.update('jax_enable_x64', True) before creating arrays.",
            stacklevel=3,
        )

    # --- tau and max_delay -----------------------------------------------------------
    if jnp.shape(tau) != ():
        raise ValueError(
            f"tau must be a scalar, got shape {jnp.shape(tau)}; use jax.vmap for many delays."
        )
    tau_concrete = is_concrete(tau)
    if tau_concrete:
        tau_val = float(np.asarray(tau))
        if not math.isfinite(tau_val):
            raise ValueError(f"tau must be finite, got {tau_val}.")
        if tau_val < 0.0:
            raise ValueError(f"tau must be >= 0, got {tau_val}.")
    if max_delay is None and adaptive:
        pass  # the adaptive history is sized in steps (history_steps), not by the delay
    elif max_delay is None:
        if not tau_concrete:
            raise ValueError(
                "max_delay is required when tau is traced (under jit/vmap/grad): it fixes "
                "the history buffer size. Pass max_delay=<Python float >= every tau>."
            )
        max_delay = tau_val
    else:
        max_delay = _static_float(max_delay, "max_delay")
        if max_delay < 0.0:
            raise ValueError(f"max_delay must be >= 0, got {max_delay}.")
        if tau_concrete and tau_val > max_delay:
            raise ValueError(f"tau={tau_val} exceeds max_delay={max_delay}.")

    # --- history ---------------------------------------------------------------------
    if callable(history):
        try:
            out = jax.eval_shape(history, jnp.asarray(t0, float))
        except Exception as err:
            raise ValueError(f"history(t) could not be evaluated: {err}") from err
        if not hasattr(out, "shape") or len(out.shape) != 1:
            raise ValueError(
                f"history(t) must return shape (n,), got {getattr(out, 'shape', type(out))}."
            )
        n = out.shape[0]
        dtype = jnp.result_type(out.dtype, float)
        probe = []
        for s in (t0, t0 - (max_delay or 0.0)):
            value = history(jnp.asarray(s, float))
            if is_concrete(value):
                probe.append((s, np.asarray(value)))
        for s, value in probe:
            if not np.all(np.isfinite(value)):
                raise ValueError(f"history has non-finite values at t={s}: {value}.")
    else:
        shape = jnp.shape(history)
        if len(shape) != 1:
            raise ValueError(
                f"history must be an array of shape (n,) (constant past) or a callable "
                f"t -> (n,), got shape {shape}."
            )
        n = shape[0]
        dtype = jnp.result_type(jnp.asarray(history).dtype, float)
        if is_concrete(history) and not np.all(np.isfinite(np.asarray(history))):
            raise ValueError(f"history has non-finite values: {np.asarray(history)}.")
    if n == 0:
        raise ValueError("history must have at least one component (n >= 1).")

    # --- vector field ----------------------------------------------------------------
    x_struct = jax.ShapeDtypeStruct((n,), dtype)
    t_struct = jax.ShapeDtypeStruct((), dtype)
    out = jax.eval_shape(vector_field, t_struct, x_struct, x_struct, args)
    if not hasattr(out, "shape") or tuple(out.shape) != (n,):
        raise ValueError(
            f"vector_field must return shape ({n},) (the state's shape), got "
            f"{getattr(out, 'shape', type(out))}."
        )
    return t0, t1, dt, max_delay, n, dtype


def check_adaptive_options(rtol, atol, saveat, jump_times, max_steps, history_steps, dt0, t0, t1):
    """Validate the adaptive-step options of :func:`solve_dde`; return ``(rtol, atol)``."""
    rtol = 1e-6 if rtol is None else rtol
    atol = 1e-9 if atol is None else atol
    for name, value in (("rtol", rtol), ("atol", atol)):
        if is_concrete(value):
            arr = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}.")
            if name == "rtol" and arr.shape != ():
                raise ValueError(f"rtol must be a scalar, got shape {arr.shape}.")
    if is_concrete(rtol) and is_concrete(atol):
        if float(np.asarray(rtol)) == 0.0 and np.any(np.asarray(atol) == 0.0):
            raise ValueError("rtol and atol cannot both be 0 (no error would be accepted).")
    for name, value, low in (("max_steps", max_steps, 1), ("history_steps", history_steps, 2)):
        if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}.")
    if dt0 is not None:
        value = _static_float(dt0, "dt0")
        if value <= 0.0:
            raise ValueError(f"dt0 must be > 0, got {value}.")
    if saveat is not None:
        if jnp.ndim(saveat) != 1 or jnp.shape(saveat)[0] < 1:
            raise ValueError(f"saveat must be a 1-D array of times, got shape {jnp.shape(saveat)}.")
        if is_concrete(saveat):
            ts = np.asarray(saveat, dtype=float)
            if ts.min() < t0 or ts.max() > t1 or not np.all(np.isfinite(ts)):
                raise ValueError(f"saveat times must lie in [t0, t1] = [{t0}, {t1}].")
    if np.ndim(jump_times) > 1:
        raise ValueError(f"jump_times must be a 1-D array, got shape {np.shape(jump_times)}.")
    return rtol, atol
