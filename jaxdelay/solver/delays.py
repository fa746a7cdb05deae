r"""Typed, possibly time-varying delays ``tau(t)`` for :func:`~jaxdelay.solve_dde` (``tau=``).

A delay is an :class:`AbstractDelay`: an ``equinox.Module`` whose ``__call__(t)`` is ``tau(t)``,
bounded by ``[tau_min, max_delay]``, with the host-side description of where it is not smooth:

- :class:`ConstantDelay` ``tau(t) = tau``: solved exactly as the plain float (same numbers);
- :class:`SampleAndHold` ``tau(t) = tau0 + (t mod h)``: a controller sampling every ``h`` and
  acting ``tau0`` later; the delayed time ``t - tau(t) = k h - tau0`` is constant on each
  interval ``[k h, (k+1) h)``;
- :class:`PiecewiseConstantDelay`: constant between given switching times (packet delays);
  :meth:`PiecewiseConstantDelay.random_jitter` draws a seeded random schedule;
- :class:`SmoothDelay`: ``tau0 + amplitude sin(omega t + phase)`` or a user function.

The parameters are concrete host values (Python floats, NumPy arrays): the adaptive solver computes
the breakpoint schedule on the host before compiling (:func:`breakpoint_schedule`), so it works
also when ``solve_dde`` is called inside the user's ``jit`` (with the delay built there from
concrete values, not passed in as a traced argument). The compiled solve receives them as arrays
(:func:`as_traced`) and the schedule padded to a power of two, so a new delay of the same kind
(another seed, another ``tau0``) reuses the compiled program; ``max_delay`` and
``propagation_levels`` are static.

Breakpoints. Where ``tau`` jumps (a switching time, a sample time) the delayed argument jumps, so
``f`` jumps in ``t``: such a time is a *jump* (the step ending there takes the left limit). A
point ``s`` where the solution is not smooth (``t0``, a jump, a propagated point) makes the
integrand non-smooth at every ``t`` with ``t - tau(t) = s`` (:meth:`AbstractDelay.propagate`),
and so on, level after level (:func:`breakpoint_schedule`).
"""

from __future__ import annotations

import abc
import functools
import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "AbstractDelay",
    "ConstantDelay",
    "PiecewiseConstantDelay",
    "SampleAndHold",
    "SmoothDelay",
    "as_traced",
    "breakpoint_schedule",
]


def _finite(name: str, value, *, low: float | None = None, positive: bool = False) -> float:
    """``value`` as a Python float, refused (naming ``name``) unless finite and in range."""
    if isinstance(value, jax.core.Tracer):
        raise ValueError(
            f"{name} must be a concrete Python float (a delay's parameters are static: its "
            f"breakpoints are computed before compiling); got a traced value."
        )
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a real number; got {value!r}.") from err
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite; got {v}.")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be > 0; got {v}.")
    if low is not None and v < low:
        raise ValueError(f"{name} must be >= {low}; got {v}.")
    return v


def _levels(value) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"propagation_levels must be None or an integer >= 0; got {value!r}.")
    return int(value)


def _max_delay(max_delay, largest: float, what: str) -> float:
    """The bound ``max_delay`` (default: the largest delay ``largest``), checked ``>= largest``."""
    if max_delay is None:
        return largest
    bound = _finite("max_delay", max_delay, low=0.0)
    if bound < largest:
        raise ValueError(f"max_delay must be >= {largest} ({what}); got max_delay={bound}.")
    return bound


class AbstractDelay(eqx.Module):
    """A delay ``tau(t)`` in ``[tau_min, max_delay]``, with its non-smooth points on the host.

    Subclasses define ``tau_min``, ``max_delay`` and ``propagation_levels`` (attributes),
    :meth:`__call__`, :meth:`discontinuities` and :meth:`propagate`.

    ``propagation_levels``: how many times the breakpoints are propagated through
    ``t - tau(t) = s``; ``None`` (default): every level up to ``t1``, as the solver does for a
    constant delay (a delayed term that drives a stiff, algebraically slaved state carries a jump
    forward undamped). A small number (the method's order, 4) bounds the step count when a
    schedule has many switching times.
    """

    @abc.abstractmethod
    def __call__(self, t) -> jax.Array:
        """``tau(t)`` at a scalar (traced) time ``t``."""

    def delayed_time(self, t) -> jax.Array:
        """``t - tau(t)``: the time at which the delayed state is read."""
        return t - self(t)

    def discontinuities(self, t0: float, t1: float) -> np.ndarray:
        """The times in ``(t0, t1)`` where ``tau`` itself jumps (host side, sorted)."""
        del t0, t1
        return np.zeros(0)

    @abc.abstractmethod
    def propagate(self, s: np.ndarray, t1: float) -> np.ndarray:
        """Every ``t`` in ``(s, t1]`` with ``t - tau(t) = s``, for each ``s`` of ``s`` (host side;
        a flat array, unsorted). Only times where ``t -> x(t - tau(t))`` can lose smoothness at
        ``s`` count: where the delayed time is locally constant (sample-and-hold) it does not."""

    def check_span(self, t0: float, t1: float) -> None:
        """Raise ``ValueError`` if the delay is not valid on ``[t0, t1]`` (host side)."""
        del t0, t1


class ConstantDelay(AbstractDelay):
    """``tau(t) = tau`` for all ``t``: :func:`~jaxdelay.solve_dde` solves it exactly as the plain
    float ``tau`` (same code path and numbers); ``tau`` may be traced only with ``max_delay``.

    Args:
        tau: the delay, ``>= 0``.
        max_delay: static bound ``>= tau`` (default ``tau``).
    """

    tau: float | jax.Array
    tau_min: float  # a value (not static): a new lower bound does not recompile
    max_delay: float = eqx.field(static=True)
    propagation_levels: int | None = eqx.field(static=True)

    def __init__(self, tau, max_delay: float | None = None, propagation_levels=None):
        if isinstance(tau, jax.core.Tracer):
            if max_delay is None:
                raise ValueError("ConstantDelay: max_delay is required when tau is traced.")
            self.tau = tau
            self.tau_min = 0.0
        else:
            self.tau = _finite("tau", tau, low=0.0)
            self.tau_min = self.tau
        self.max_delay = _max_delay(max_delay, self.tau_min, "the delay tau")
        self.propagation_levels = _levels(propagation_levels)

    def __call__(self, t):
        return jnp.full(jnp.shape(t), self.tau, jnp.result_type(t, float))

    def propagate(self, s, t1):
        return np.asarray(s, float) + float(self.tau)


class SampleAndHold(AbstractDelay):
    """``tau(t) = tau0 + (t mod h)``: the state sampled at ``k h`` acts from ``k h + tau0`` on
    (a sampled controller: zero-order hold of the delayed measurement).

    The delayed time ``t - tau(t) = k h - tau0`` is constant on ``[k h, (k+1) h)``, so the
    delayed state holds the sample; the delay jumps at every sample time ``k h`` (where ``f``
    jumps) and nothing propagates (a constant delayed time does not see a kink of the solution).

    Args:
        tau0: latency after the sample, ``> 0`` for the adaptive solver (it bounds its steps).
        h: sampling period, ``> 0``; samples at ``t = k h``.
        max_delay: bound ``>= tau0 + h`` (default ``tau0 + h``).
    """

    tau0: float
    h: float
    tau_min: float  # a value (not static): a new lower bound does not recompile
    max_delay: float = eqx.field(static=True)
    propagation_levels: int | None = eqx.field(static=True)

    def __init__(self, tau0, h, max_delay=None, propagation_levels=None):
        self.tau0 = _finite("tau0", tau0, low=0.0)
        self.h = _finite("h", h, positive=True)
        self.tau_min = self.tau0
        self.max_delay = _max_delay(max_delay, self.tau0 + self.h, "tau0 + h, the largest delay")
        self.propagation_levels = _levels(propagation_levels)

    def sample_time(self, t) -> jax.Array:
        """``k h`` with ``k h <= t < (k+1) h``, the last sample at or before ``t``.

        ``k h`` is one rounded product, as on the host (:meth:`discontinuities`), and ``k`` is
        corrected where ``floor(t / h)`` rounded across a sample: at a sample time exactly the new
        sample counts, one ulp before it the old one (the solver's left limit at a jump).
        """
        t = jnp.asarray(t, jnp.result_type(t, float))
        k = jnp.floor(t / self.h)
        k = jnp.where(k * self.h > t, k - 1.0, k)
        k = jnp.where((k + 1.0) * self.h <= t, k + 1.0, k)
        return jax.lax.stop_gradient(k * self.h)

    def __call__(self, t):
        return self.tau0 + (t - self.sample_time(t))

    def delayed_time(self, t):
        # exact k h - tau0 (not t - tau(t), which rounds), constant in t
        return self.sample_time(t) - self.tau0

    def discontinuities(self, t0, t1):
        k = np.arange(math.floor(t0 / self.h), math.ceil(t1 / self.h) + 1, dtype=float)
        times = k * self.h
        return times[(times > t0) & (times < t1)]

    def propagate(self, s, t1):
        return np.zeros(0)


class PiecewiseConstantDelay(AbstractDelay):
    """``tau(t) = values[i]`` for ``times[i-1] <= t < times[i]`` (``values[0]`` before
    ``times[0]``, ``values[-1]`` from ``times[-1]`` on): packet delays switching at given times.

    Args:
        times: ``(K,)`` strictly increasing switching times.
        values: ``(K + 1,)`` delays, each in ``[0, max_delay]`` (``> 0`` for the adaptive solver).
        max_delay: bound ``>= max(values)`` (default ``max(values)``).
    """

    times: np.ndarray
    values: np.ndarray
    tau_min: float  # a value (not static): a new lower bound does not recompile
    max_delay: float = eqx.field(static=True)
    propagation_levels: int | None = eqx.field(static=True)

    def __init__(self, times, values, max_delay=None, propagation_levels=None):
        if any(isinstance(v, jax.core.Tracer) for v in (times, values)):
            raise ValueError("PiecewiseConstantDelay: times and values must be concrete (static).")
        times_a = np.asarray(times, dtype=float).reshape(-1)
        values_a = np.asarray(values, dtype=float).reshape(-1)
        if values_a.shape[0] != times_a.shape[0] + 1:
            raise ValueError(
                f"values must have len(times) + 1 = {times_a.shape[0] + 1} entries (one before "
                f"the first switching time and one after each); got {values_a.shape[0]}."
            )
        if not np.all(np.isfinite(times_a)):
            raise ValueError(f"times must be finite; got {times_a}.")
        if np.any(np.diff(times_a) <= 0.0):
            raise ValueError(f"times must be strictly increasing; got {times_a}.")
        if not np.all(np.isfinite(values_a)) or np.any(values_a < 0.0):
            raise ValueError(f"values must be finite delays >= 0; got {values_a}.")
        self.times = times_a
        self.values = values_a
        self.tau_min = float(values_a.min())
        self.max_delay = _max_delay(max_delay, float(values_a.max()), "max(values)")
        self.propagation_levels = _levels(propagation_levels)

    @classmethod
    def random_jitter(
        cls,
        tau0: float,
        jitter: float,
        period: float,
        t1: float,
        *,
        seed: int,
        t0: float = 0.0,
        propagation_levels: int | None = None,
    ) -> PiecewiseConstantDelay:
        """``tau0`` plus a uniform random jitter in ``[0, jitter)``, redrawn every ``period``.

        Switching times ``t0 + k period`` in ``(t0, t1)``; the ``K + 1`` delays are drawn by
        ``numpy.random.default_rng(seed)`` (the same seed gives the same schedule);
        ``max_delay = tau0 + jitter``.
        """
        tau0 = _finite("tau0", tau0, low=0.0)
        jitter = _finite("jitter", jitter, low=0.0)
        period = _finite("period", period, positive=True)
        t0 = _finite("t0", t0)
        t1 = _finite("t1", t1)
        if t1 <= t0:
            raise ValueError(f"t1 must be > t0 = {t0}; got t1={t1}.")
        times = t0 + period * np.arange(1, math.ceil((t1 - t0) / period))
        times = times[times < t1]
        rng = np.random.default_rng(seed)
        values = tau0 + jitter * rng.random(times.shape[0] + 1)
        return cls(times, values, max_delay=tau0 + jitter, propagation_levels=propagation_levels)

    def __call__(self, t):
        t = jnp.asarray(t, jnp.result_type(t, float))
        # side="right": at a switching time exactly the new value holds (one ulp before, the old)
        times = jnp.asarray(self.times, t.dtype)
        # compare_all: one vectorised comparison (the default binary search is a loop, which
        # XLA runs step by step: 7 lookups per Rodas4 step made it ~50 % of the step's cost)
        method = "compare_all" if times.shape[0] <= 4096 else "scan"
        i = jnp.searchsorted(times, jax.lax.stop_gradient(t), "right", method=method)
        return jnp.asarray(self.values, t.dtype)[i]

    def discontinuities(self, t0, t1):
        times = np.asarray(self.times, float)
        values = np.asarray(self.values, float)
        # a "switch" to the same value is no discontinuity
        jumps = times[values[1:] != values[:-1]]
        return jumps[(jumps > t0) & (jumps < t1)]

    def propagate(self, s, t1):
        s = np.asarray(s, float).reshape(-1, 1)
        times = np.asarray(self.times, float)
        lo = np.concatenate([[-np.inf], times])[None, :]
        hi = np.concatenate([times, [np.inf]])[None, :]
        # on piece i the delayed time is t - values[i]: t = s + values[i], if it lies on piece i
        t = s + np.asarray(self.values, float)[None, :]
        keep = (t >= lo) & (t < hi) & (t > s) & (t <= t1)
        return t[keep]


class SmoothDelay(AbstractDelay):
    """A smooth delay: ``tau0 + amplitude * sin(omega t + phase)``, or ``fn(t)`` if given.

    The delayed time ``t - tau(t)`` must increase (``tau' < 1``), so that each non-smooth point
    propagates to exactly one later time, found by bisection on the host.

    Args:
        tau0, amplitude, omega, phase: the sinusoid; requires ``|amplitude| <= tau0`` (delay
            ``>= 0``) and ``|amplitude omega| < 1`` (``tau' < 1``).
        fn: instead, a function ``t -> tau(t)`` in ``jax.numpy`` (also called on the host with
            NumPy arrays), with ``tau_min`` and ``max_delay`` its bounds (required); it is checked
            on a grid over the span (:meth:`check_span`) and clipped to them.
        tau_min, max_delay: bounds of the delay (default for the sinusoid
            ``tau0 -+ |amplitude|``).
    """

    tau0: float
    amplitude: float
    omega: float
    phase: float
    fn: Callable | None = eqx.field(static=True)
    tau_min: float  # a value (not static): a new lower bound does not recompile
    max_delay: float = eqx.field(static=True)
    propagation_levels: int | None = eqx.field(static=True)

    def __init__(
        self,
        tau0: float = 0.0,
        amplitude: float = 0.0,
        omega: float = 0.0,
        phase: float = 0.0,
        *,
        fn: Callable | None = None,
        tau_min: float | None = None,
        max_delay: float | None = None,
        propagation_levels: int | None = None,
    ):
        self.propagation_levels = _levels(propagation_levels)
        if fn is not None:
            if not callable(fn):
                raise ValueError(f"fn must be a callable t -> tau(t); got {fn!r}.")
            if tau_min is None or max_delay is None:
                raise ValueError("SmoothDelay(fn=...): give its bounds tau_min and max_delay.")
            self.fn = fn
            self.tau0 = self.amplitude = self.omega = self.phase = 0.0
            self.tau_min = _finite("tau_min", tau_min, low=0.0)
            self.max_delay = _finite("max_delay", max_delay, low=self.tau_min)
            return
        self.fn = None
        self.tau0 = _finite("tau0", tau0, low=0.0)
        self.amplitude = _finite("amplitude", amplitude)
        self.omega = _finite("omega", omega)
        self.phase = _finite("phase", phase)
        if abs(self.amplitude) > self.tau0:
            raise ValueError(
                f"amplitude must be in [-tau0, tau0] = [{-self.tau0}, {self.tau0}] (a delay "
                f">= 0); got {self.amplitude}."
            )
        if abs(self.amplitude * self.omega) >= 1.0:
            raise ValueError(
                f"|amplitude * omega| must be < 1 (tau' < 1: the delayed time increases); got "
                f"{abs(self.amplitude * self.omega)}."
            )
        low = self.tau0 - abs(self.amplitude)
        self.tau_min = low if tau_min is None else _finite("tau_min", tau_min, low=0.0)
        if self.tau_min > low:
            raise ValueError(f"tau_min must be <= tau0 - |amplitude| = {low}; got {self.tau_min}.")
        self.max_delay = _max_delay(max_delay, self.tau0 + abs(self.amplitude), "tau0 + |amp|")

    def _eval(self, t, xp):
        if self.fn is not None:
            return xp.clip(self.fn(t), self.tau_min, self.max_delay)
        return self.tau0 + self.amplitude * xp.sin(self.omega * t + self.phase)

    def __call__(self, t):
        return self._eval(t, jnp)

    def _host(self, t):
        return np.asarray(self._eval(np.asarray(t, float), np), float)

    def check_span(self, t0, t1):
        if self.fn is None:
            return
        grid = np.linspace(t0, t1, 4097)
        raw = np.asarray(self.fn(grid), float)
        if raw.shape != grid.shape or not np.all(np.isfinite(raw)):
            raise ValueError("SmoothDelay: fn(t) must return finite values of t's shape.")
        if raw.min() < self.tau_min or raw.max() > self.max_delay:
            raise ValueError(
                f"SmoothDelay: fn(t) must stay in [tau_min, max_delay] = [{self.tau_min}, "
                f"{self.max_delay}] on [t0, t1]; it ranges over [{raw.min()}, {raw.max()}]."
            )
        if np.any(np.diff(grid - raw) <= 0.0):
            raise ValueError("SmoothDelay: t - fn(t) must increase on [t0, t1] (fn' < 1).")

    def propagate(self, s, t1):
        s = np.asarray(s, float).reshape(-1)
        # g(t) = t - tau(t) increases, and g(s + tau_min) <= s <= g(s + max_delay): bisection
        lo, hi = s + self.tau_min, s + self.max_delay
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            # converged to adjacent floats: the midpoint rounds onto an end
            if np.all((mid == lo) | (mid == hi)):
                break
            below = mid - self._host(mid) < s
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        t = hi
        return t[(t > s) & (t <= t1)]


def as_traced(delay: AbstractDelay) -> AbstractDelay:
    """``delay`` with its numeric parameters (Python floats, NumPy arrays) as JAX arrays, so that
    a compiled solve takes them as inputs: a new value does not recompile."""
    dtype = jnp.result_type(float)

    def leaf(v):
        if isinstance(v, float | np.ndarray | np.floating):
            return jnp.asarray(v, dtype)
        return v

    return jax.tree_util.tree_map(leaf, delay)


def pad_schedule(times: np.ndarray, is_jump: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The schedule padded to the next power of two by repeating its last entry ``t1`` (not a
    jump): schedules of different lengths share a compiled solve (the lookup finds the first
    entry after ``t``, and the padding is never before ``t1``)."""
    size = 1 << max(int(times.shape[0]) - 1, 1).bit_length()
    pad = size - times.shape[0]
    return (
        np.concatenate([times, np.full(pad, times[-1])]),
        np.concatenate([is_jump, np.zeros(pad, bool)]),
    )


def breakpoint_schedule(
    delay: AbstractDelay, t0: float, t1: float, jump_times, max_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The adaptive solver's breakpoints (see :func:`_schedule`), cached: a delay is static and
    hashable, and repeated solves (a benchmark, an optimiser's loop) need not redo the host-side
    propagation (a smooth delay's bisections cost about a millisecond per level)."""
    key = (t0, t1, tuple(np.asarray(jump_times, float).reshape(-1).tolist()), max_count)
    try:
        times, is_jump = _cached_schedule(delay, *key)
    except TypeError:  # an unhashable delay (a user function field that is not hashable)
        times, is_jump = _schedule(delay, t0, t1, jump_times, max_count)
    return times.copy(), is_jump.copy()


@functools.lru_cache(maxsize=64)
def _cached_schedule(delay, t0, t1, jump_times, max_count):
    return _schedule(delay, t0, t1, jump_times, max_count)


def _schedule(
    delay: AbstractDelay, t0: float, t1: float, jump_times, max_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The adaptive solver's breakpoints in ``(t0, t1]`` for a time-varying delay (host side).

    Sources: ``t0``, the declared ``jump_times`` and the delay's own :meth:`discontinuities`
    (the latter two are *jumps* of ``f``); each level propagates the previous level's new points
    through ``t - tau(t) = s`` (:meth:`AbstractDelay.propagate`), ``delay.propagation_levels``
    times (``None``: until ``t1``; every level advances by at least ``tau_min > 0``). Points
    within ``1e-13`` relative of each other are merged (a jump's exact time is kept).

    Returns:
        ``(times, is_jump)``, sorted, ending with ``t1`` (not a jump).

    Raises:
        ValueError: more than ``max_count`` breakpoints (each is a step end, so ``max_steps``
            could not reach ``t1``), naming the count and what to change.
    """
    jumps = np.asarray(jump_times, float).reshape(-1)
    own = np.asarray(delay.discontinuities(t0, t1), float)
    sources = np.concatenate([jumps[(jumps > t0) & (jumps < t1)], own])
    times = [np.asarray([t0]), sources]
    flags = [np.zeros(1, bool), np.ones(sources.shape[0], bool)]
    frontier = np.concatenate([[t0], sources])
    level, count = 0, sources.shape[0]
    levels = delay.propagation_levels
    while frontier.size and (levels is None or level < levels):
        new = np.unique(np.asarray(delay.propagate(frontier, t1), float))
        new = new[new < t1]
        times.append(new)
        flags.append(np.zeros(new.shape[0], bool))
        count += new.shape[0]
        if count > max_count:
            raise ValueError(
                f"the delay gives more than {max_count} breakpoints in [t0, t1] = [{t0}, {t1}] "
                f"(its discontinuities, the jump times and their propagation by t - tau(t), "
                f"{level + 1} levels so far), and every breakpoint ends a step: raise max_steps "
                f"(now {max_count}) or bound the propagation (propagation_levels=4 on the delay)."
            )
        frontier, level = new, level + 1
    t_all = np.concatenate(times)
    j_all = np.concatenate(flags)
    # jumps first among equal times, so that the kept representative of a cluster is the jump
    order = np.lexsort((~j_all, t_all))
    t_all, j_all = t_all[order], j_all[order]
    keep_t, keep_j = [], []
    for t, j in zip(t_all.tolist(), j_all.tolist()):
        if keep_t and t - keep_t[-1] <= 1e-13 * max(abs(t), 1.0):
            if j and not keep_j[-1]:
                keep_t[-1] = t  # the jump's own time, where the left limit is taken
            keep_j[-1] = keep_j[-1] or j
            continue
        keep_t.append(t)
        keep_j.append(j)
    t_out = np.asarray(keep_t[1:] + [t1], float)  # t0 itself is the start, not a breakpoint
    j_out = np.asarray(keep_j[1:] + [False], bool)
    if t_out.shape[0] >= 2 and t1 - t_out[-2] <= 1e-13 * max(abs(t1), 1.0):
        t_out, j_out = np.delete(t_out, -2), np.delete(j_out, -2)
    return t_out, j_out
