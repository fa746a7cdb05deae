"""The memory of a DDE solve, estimated before anything is allocated, and the bound it must fit.

Why: the arrays of a solve grow with the input, and XLA only finds out that they do not fit when it
allocates them, after compiling, as a ``RESOURCE_EXHAUSTED`` traceback (``t1 = 1e6`` asked for
25.6 GB, ``tau = 1e9`` for 48 TB). The sizes are known on the host from static values alone, so
:func:`jaxdelay.solve_dde` (and the command line, for its batches) compares them with a bound first
and refuses with one line that names the parameters and the estimate.

What is counted (float64 words of ``itemsize`` bytes):

- **history**: fixed steps, the ring buffer of states and derivatives, ``2 M n`` with
  ``M = ceil(min(max_delay, t1 - t0) / h) + 3`` (a delay beyond the span reads only the initial
  history, so it needs no more than the span); adaptive steps, the record of every accepted step,
  ``max_steps (4 n + 2)``.
- **outputs**: the saved states and times, counted twice for fixed steps (the scan's stacked
  output and the trajectory concatenated from it both live at the end of the solve).
- **checkpoints** (reverse mode only, for callers that know they differentiate): the carries of
  the checkpointed segments, one segment of per-step residuals and the outputs' cotangents.

The bound: ``JAXDELAY_MEMORY_LIMIT`` (bytes, or a number with a suffix ``K``, ``M``, ``G``, ``T``:
powers of 1024; ``inf`` turns the check off), else half of the default device's memory where the
backend reports it (GPUs), else half of the physical memory
(``SC_PAGE_SIZE * SC_PHYS_PAGES``), else 8 GiB where neither is known. Half, because the
estimate counts only the arrays that grow with the input, not XLA's temporaries or the
process's other memory.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

__all__ = [
    "ENV_VAR",
    "MAX_FIXED_STEPS",
    "MemoryEstimate",
    "adaptive_estimate",
    "check_memory",
    "fixed_step_estimate",
    "fixed_step_grid",
    "format_bytes",
    "memory_limit",
    "ring_size",
]

#: environment variable that sets the memory bound (see the module docstring)
ENV_VAR = "JAXDELAY_MEMORY_LIMIT"
#: fraction of the device's (or the physical) memory a solve may take by default
DEFAULT_FRACTION = 0.5
#: the bound where the memory size cannot be found
FALLBACK_BYTES = 8 * 1024**3
#: most fixed steps a solve takes: the scan's step index is int32, and the last segment is
#: padded by up to one segment (<= the step count), so 2**30 steps keep every index < 2**31
MAX_FIXED_STEPS = 2**30

_SUFFIX = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def format_bytes(b: float) -> str:
    """``25.6 GB``: decimal units, three significant digits."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b:.0f} B"


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes of one solve (``history``, ``outputs``, ``checkpoints``) times ``batch``."""

    history: int
    outputs: int
    checkpoints: int = 0
    batch: int = 1

    @property
    def total(self) -> int:
        return self.batch * (self.history + self.outputs + self.checkpoints)

    def describe(self) -> str:
        parts = f"history {format_bytes(self.history)}, outputs {format_bytes(self.outputs)}"
        if self.checkpoints:
            parts += f", reverse-mode checkpoints {format_bytes(self.checkpoints)}"
        each = f" per run, x {self.batch} runs" if self.batch > 1 else ""
        return f"about {format_bytes(self.total)} ({parts}{each})"


def fixed_step_grid(t0: float, t1: float, dt: float) -> tuple[int, float]:
    """``(N, h)``: the number of fixed steps ``ceil((t1 - t0) / dt)`` and the step used."""
    n_steps = max(1, math.ceil((t1 - t0) / dt - 1e-9))
    return n_steps, (t1 - t0) / n_steps


def ring_size(max_delay: float, span: float, h: float) -> int:
    """Grid points of the fixed-step history: ``ceil(min(max_delay, span) / h) + 3``.

    A delay longer than the span ``t1 - t0`` reads only the initial history (every ``t - tau``
    is before ``t0``), so the buffer never needs more than the span's grid points.
    """
    return math.ceil(min(max_delay, span) / h - 1e-9) + 3


def fixed_step_estimate(
    n: int,
    n_steps: int,
    buffer_size: int,
    *,
    segment: int | None = None,
    batch: int = 1,
    reverse: bool = False,
    per_point: int = 0,
    per_step_residuals: int | None = None,
    itemsize: int = 8,
) -> MemoryEstimate:
    """Memory of a fixed-step solve of ``n`` states over ``n_steps`` steps.

    ``per_point``: further words saved per output time (a caller's post-processing, e.g. the
    voltages and references of :func:`jaxdelay.simulate`). ``reverse``: add the checkpoints of
    reverse mode, with ``per_step_residuals`` words per step (default ``16 n + 2 n^2``: the
    stages, the delayed reads and a Rosenbrock Jacobian).
    """
    points = n_steps + 1
    history = 2 * buffer_size * n * itemsize
    outputs = (2 * points * n + points + points * per_point) * itemsize
    checkpoints = 0
    if reverse:
        segment = segment or max(1, math.ceil(math.sqrt(n_steps * buffer_size)))
        segment = min(segment, n_steps)
        n_seg = -(-n_steps // segment)
        residuals = 16 * n + 2 * n * n if per_step_residuals is None else per_step_residuals
        carries = n_seg * (2 * buffer_size + 4) * n * itemsize
        checkpoints = carries + segment * residuals * itemsize + outputs
    return MemoryEstimate(history, outputs, checkpoints, batch)


def adaptive_estimate(
    n: int, max_steps: int, n_saved: int, *, batch: int = 1, per_point: int = 0, itemsize: int = 8
) -> MemoryEstimate:
    """Memory of an adaptive solve: the record of ``max_steps`` steps and ``n_saved`` outputs."""
    history = max_steps * (4 * n + 2) * itemsize
    outputs = n_saved * (n + 1 + per_point) * itemsize
    return MemoryEstimate(history, outputs, 0, batch)


def _parse_limit(text: str) -> float:
    m = re.fullmatch(r"\s*([0-9.eE+]+|inf)\s*([KMGT]?)i?B?\s*", text, flags=re.IGNORECASE)
    value = None
    if m:
        try:
            value = float(m.group(1)) * _SUFFIX[m.group(2).upper()]
        except ValueError:
            value = None
    if value is None or not value > 0:
        raise ValueError(
            f"{ENV_VAR}={text!r}: expected a number of bytes > 0, optionally with a suffix K, M, "
            "G or T (powers of 1024), e.g. 8G, or inf for no limit"
        )
    return value


def _device_memory() -> int | None:
    try:
        import jax

        stats = jax.devices()[0].memory_stats()
    except Exception:  # no backend, or one that reports nothing: fall back to the host's memory
        return None
    return int(stats["bytes_limit"]) if stats and stats.get("bytes_limit") else None


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # not POSIX, or the name is unknown
        return None


def memory_limit() -> tuple[float, str]:
    """``(bytes, where the bound comes from)`` (see the module docstring)."""
    text = os.environ.get(ENV_VAR)
    if text is not None and text.strip():
        return _parse_limit(text), f"{ENV_VAR}={text.strip()}"
    device = _device_memory()
    if device is not None:
        return DEFAULT_FRACTION * device, (
            f"half the device's {format_bytes(device)}; {ENV_VAR} sets it"
        )
    physical = _physical_memory()
    if physical:
        return DEFAULT_FRACTION * physical, (
            f"half the physical {format_bytes(physical)}; {ENV_VAR} sets it"
        )
    return float(FALLBACK_BYTES), f"memory size unknown; {ENV_VAR} sets it"


def check_memory(estimate: MemoryEstimate, what: str) -> None:
    """Raise a one-line ``ValueError`` ``"{what} needs about ...; the limit is ..."`` when the
    estimate exceeds :func:`memory_limit`."""
    limit, source = memory_limit()
    if estimate.total > limit:
        raise ValueError(
            f"{what} needs {estimate.describe()}, more than the memory limit "
            f"{format_bytes(limit)} ({source})"
        )
