"""Gradient-based design: an optax loop with positivity by log-parametrisation, a NaN guard,
early stopping, a progress line and resumable checkpoints.

The loop minimises ``loss(params)`` over a pytree of positive parameters (gains), optimising
``log(params)`` so that every iterate stays positive. One jit-compiled step computes the loss and
its gradient, clips the gradient norm, skips the update when the loss or gradient is not finite
(the NaN guard) and applies the optax update. Everything is deterministic: no randomness is used.

A non-finite loss (or gradient) rejects the step that led there and retries it with half the
length, from the last point whose loss was finite (backtracking: ``anchor + (p - anchor) / 2``,
the optimiser state as after that point's update), up to ``max_halvings`` times in a row; only
then does the run stop (``stopped == "non_finite"``, the reason in ``OptimizeResult.reason``).
A non-finite loss at the start, with no finite point to step back to, stops the run at once:
its ``best_loss`` is ``inf`` and ``OptimizeResult.finite`` is false (no result at all).
The step is a module-level ``eqx.filter_jit`` function of the optimiser, the loss and the state:
the default optimiser is built once per setting, so a second :func:`minimize` of a loss that is
an equinox Module of the same structure (e.g. :func:`jaxdelay.design.learn` at another delay or
from other gains) reuses the compiled step; a plain Python closure as the loss compiles anew.

Checkpoints (``checkpoint`` path) hold everything the loop carries: the parameters, the optimiser
state, the best parameters and loss, the last finite point and the halvings of the step retried
from it (backtracking), the step count, the loss history, the early-stopping counter, the
NaN-guard count, the wall time so far and, once the loop has ended, why it ended. They are
written atomically every ``checkpoint_every`` steps and at the end, with a SHA-256 over the
header's counters and the arrays, checked on load: a checkpoint that is truncated, altered (one
flipped bit in an array once went unnoticed and changed 19 metrics of a run) or written by an
older jaxdelay (no SHA-256) raises :class:`~jaxdelay.io.DamagedFileError` naming the file, an
``OSError`` (exit code 1 on the command line) that is also a ``ValueError``. It is refused
rather than restarted from the first step, since it may hold hours of work that the user may
rather recover (an older copy, a backup) than lose; deleting it starts afresh.

A run given an existing checkpoint resumes from it and takes exactly the steps the uninterrupted
run would have taken (the same parameters, losses and stopping step, bit for bit); a checkpoint
of a run that converged or gave up on non-finite losses is returned as it is, without further
steps (one that ran out of steps goes on when given a larger ``max_steps``).
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from jaxdelay.io import DamagedFileError, atomic_open
from jaxdelay.validate import check_int, check_static_float


class OptimizeResult(eqx.Module):
    """Outcome of :func:`minimize`.

    Attributes:
        params: the best parameters found (same pytree as the initial ones); the start when no
            loss was finite (``finite`` false).
        losses: ``(steps,)`` loss at each step (before its update), each retry included.
        best_loss: loss of ``params`` (``inf`` when no loss was finite).
        steps: steps taken in total (including resumed ones and retries).
        stopped: why the loop ended: ``"converged"``, ``"max_steps"`` or ``"non_finite"`` (the
            start's loss not finite, or a step still non-finite after ``max_halvings`` halvings).
        skipped: number of steps whose loss or gradient was not finite (each step rejected and
            retried at half the length).
        seconds: wall time of the loop [s], summed over the sessions of a resumed run.
        reason: why the loop ended, in a sentence.
    """

    params: object
    losses: np.ndarray
    best_loss: float
    steps: int = eqx.field(static=True)
    stopped: str = eqx.field(static=True)
    skipped: int = eqx.field(static=True)
    seconds: float = eqx.field(static=True, default=0.0)
    reason: str = eqx.field(static=True, default="")

    @property
    def finite(self) -> bool:
        """Whether any loss was finite, i.e. whether ``params`` is a result at all."""
        return bool(np.isfinite(self.best_loss))


def _check_positive_tree(params):
    leaves = jax.tree_util.tree_leaves(params)
    if not leaves:
        raise ValueError("params must contain at least one array")
    for leaf in leaves:
        a = np.asarray(leaf, dtype=float)
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise ValueError(
                f"params must be finite and > 0 (they are optimised in log space); got {a.tolist()}"
            )


def minimize(
    loss: Callable,
    params,
    *,
    optimizer: optax.GradientTransformation | None = None,
    learning_rate: float = 0.05,
    b1: float = 0.9,
    max_steps: int = 200,
    clip_norm: float = 1.0,
    patience: int = 20,
    rtol: float = 1e-4,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 10,
    progress: bool = False,
    max_halvings: int = 10,
) -> OptimizeResult:
    """Minimise ``loss(params)`` over positive ``params`` with optax (adam by default).

    Args:
        loss: differentiable scalar function of the params pytree.
        params: pytree of positive arrays (initial gains).
        optimizer: an optax transformation; default ``adam(learning_rate, b1=b1)``. Gradients
            are taken with respect to ``log(params)`` and clipped to global norm ``clip_norm``
            first.
        b1: the default adam's first-moment decay (its momentum), in [0, 1); optax's default
            0.9. Less momentum overshoots less where the loss is a narrow valley: on the paper
            robot b1 = 0.5 converges from eq. (19) in about half the steps of 0.9
            (``benchmarks/README.md``, "Gain design").
        max_steps: step budget (including steps of a resumed run).
        patience, rtol: stop when the best loss has not improved by a relative ``rtol`` for
            ``patience`` steps.
        checkpoint: file to write (atomically) and to resume from.
        progress: print a progress line to stderr (off by default: a library function has no
            side effects unless asked; the command line turns it on).
        max_halvings: how many times in a row a step whose loss is not finite is halved and
            retried (backtracking towards the last finite point) before the run stops.
    """
    check_int("max_steps", max_steps, 1)
    check_int("patience", patience, 1)
    check_int("max_halvings", max_halvings, 0)
    check_static_float("clip_norm", clip_norm, positive=True)
    _check_positive_tree(params)
    opt = _chain(optimizer, learning_rate, b1, clip_norm)
    log_params = jax.tree_util.tree_map(lambda p: jnp.log(jnp.asarray(p, float)), params)
    opt_state = opt.init(log_params)
    step0, losses, best, best_loss, skipped = 0, [], log_params, np.inf, 0
    since_best, seconds0, stopped, reason = 0, 0.0, None, ""
    # backtracking: the last point whose loss was finite (the next step is taken from it) and
    # how many times the step from it has been halved since
    anchor, halvings = log_params, 0
    if checkpoint is not None and Path(checkpoint).exists():
        log_params, opt_state, best, anchor, meta = _load(checkpoint, log_params, opt_state)
        step0, losses = meta["step"], meta["losses"]
        best_loss, skipped = meta["best_loss"], meta["skipped"]
        since_best, seconds0, stopped = meta["since_best"], meta["seconds"], meta["stopped"]
        halvings, reason = meta["halvings"], meta["reason"]
    # a run that converged or gave up is finished; one that ran out of steps goes on if given
    # a larger max_steps, as if its budget had been larger from the start
    if stopped in ("converged", "non_finite"):
        return _result(best, losses, best_loss, stopped, skipped, seconds0, reason)

    stopped, t_start = "max_steps", time.perf_counter()
    reason = f"the step budget (max_steps = {max_steps}) ran out"

    def save(step, stopped=None, seconds=None):
        if seconds is None:
            seconds = seconds0 + time.perf_counter() - t_start
        state = _LoopState(
            step, losses, best_loss, skipped, since_best, seconds, stopped, halvings,
            reason if stopped else "",
        )  # fmt: skip
        _save(checkpoint, log_params, opt_state, best, anchor, state)

    for k in range(step0, max_steps):
        new_lp, new_state, value, finite = _step(opt, loss, log_params, opt_state)
        value, finite = float(value), bool(finite)
        losses.append(value)
        if not finite:
            skipped += 1
            if not np.isfinite(best_loss):  # no loss was finite yet: nothing to step back to
                stopped = "non_finite"
                reason = (
                    f"the loss or its gradient at the start is not finite (loss {value}), so "
                    "there is no finite point to step back to"
                )
                break
            if halvings >= max_halvings:
                stopped = "non_finite"
                reason = (
                    f"the loss or its gradient stayed non-finite after halving the step from "
                    f"the last finite point {max_halvings} times (steps {k + 1 - max_halvings}"
                    f"-{k + 1})"
                )
                break
            # reject the step: retry it at half the length; the optimiser state stays that of
            # the step from the anchor (the guard left it unchanged)
            halvings += 1
            log_params = _halfway(anchor, log_params)
        else:
            anchor, halvings = log_params, 0
            if value < best_loss * (1 - rtol):
                best, best_loss, since_best = log_params, value, 0
            else:
                since_best += 1
            log_params, opt_state = new_lp, new_state
        if progress:
            rate = (k + 1 - step0) / max(time.perf_counter() - t_start, 1e-9)
            retry = f"  (step rejected, halved {halvings}x)" if halvings else ""
            print(
                f"\r  step {k + 1}/{max_steps}  loss {value:.6g}  best {best_loss:.6g}  "
                f"({rate:.2f} steps/s){retry}",
                end="",
                file=sys.stderr,
                flush=True,
            )
        if since_best >= patience:
            stopped = "converged"
            reason = f"the best loss did not improve by a relative {rtol:g} in {patience} steps"
            break
        # the checkpoint is taken after the stopping test, so that it holds the counter the
        # next step starts from: a run resumed from it takes the uninterrupted run's steps
        if checkpoint is not None and (k + 1) % checkpoint_every == 0:
            save(k + 1)
    if progress and len(losses) > step0:
        print(file=sys.stderr)
    seconds = seconds0 + time.perf_counter() - t_start
    if checkpoint is not None:
        save(len(losses), stopped, seconds)
    return _result(best, losses, best_loss, stopped, skipped, seconds, reason)


def _halfway(anchor, lp):
    """The point half-way from ``anchor`` to ``lp`` (a rejected step retried at half length)."""
    return jax.tree_util.tree_map(lambda a, p: a + 0.5 * (p - a), anchor, lp)


def _result(best, losses, best_loss, stopped, skipped, seconds, reason) -> OptimizeResult:
    return OptimizeResult(
        params=jax.tree_util.tree_map(jnp.exp, best),
        losses=np.asarray(losses),
        best_loss=float(best_loss),
        steps=len(losses),
        stopped=stopped,
        skipped=skipped,
        seconds=float(seconds),
        reason=str(reason),
    )


def _chain(optimizer, learning_rate, b1, clip_norm):
    """Gradient clipping to global norm ``clip_norm``, then ``optimizer`` (default adam)."""
    if optimizer is None:
        return _default_chain(float(learning_rate), _check_b1(b1), float(clip_norm))
    return optax.chain(optax.clip_by_global_norm(clip_norm), optimizer)


def _check_b1(b1) -> float:
    """adam's first-moment decay: a number in [0, 1)."""
    b1 = check_static_float("b1", b1)
    if not 0.0 <= b1 < 1.0:
        raise ValueError(f"b1 must be in [0, 1) (adam's first-moment decay); got {b1}")
    return b1


@functools.lru_cache(maxsize=32)
def _default_chain(learning_rate: float, b1: float, clip_norm: float):
    # one object per setting: the jitted step hashes the optimiser's functions, so a new
    # optax.adam(...) on every call would compile the step anew
    return optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(learning_rate, b1=b1))


def _log_loss(loss):
    return lambda lp: loss(jax.tree_util.tree_map(jnp.exp, lp))


@eqx.filter_jit
def _step(opt, loss, lp, state):
    """:func:`_guarded_step` on ``loss`` of ``exp(lp)``, compiled once per (optimiser, loss
    structure); a loss that is an equinox Module is traced with its arrays as arguments."""
    return _guarded_step(opt, _log_loss(loss), lp, state)


def _guarded_step(opt, log_loss, lp, state):
    """One optax step on ``log_loss`` with the NaN guard: a non-finite loss or gradient leaves
    the parameters and optimiser state unchanged. ``(lp, state, loss, finite)``."""
    value, grad = jax.value_and_grad(log_loss)(lp)
    finite = jnp.isfinite(value) & jnp.all(
        jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grad)])
    )
    grad = jax.tree_util.tree_map(lambda g: jnp.where(finite, g, 0.0), grad)
    updates, new_state = opt.update(grad, state, lp)
    new_lp = optax.apply_updates(lp, updates)
    keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
    return (
        jax.tree_util.tree_map(keep, new_lp, lp),
        jax.tree_util.tree_map(keep, new_state, state),
        value,
        finite,
    )


class _LoopState(NamedTuple):
    """The loop's host-side counters, stored in a checkpoint's JSON header."""

    step: int
    losses: list
    best_loss: float
    skipped: int
    since_best: int
    seconds: float
    stopped: str | None  # None while the loop has not ended
    halvings: int  # backtracking: halvings of the step from the last finite point so far
    reason: str  # why the loop ended ("" while it has not)


def checkpoint_info(path: str | os.PathLike) -> dict:
    """The JSON header of a checkpoint written by :func:`minimize`: ``step``, ``losses``,
    ``best_loss``, ``skipped``, ``since_best`` (early-stopping counter), ``seconds``,
    ``stopped`` (``None`` while the run is not finished), ``halvings`` (of the step being
    retried), ``reason`` and ``sha256`` (checked on load, not here)."""
    with open(path, "rb") as f:
        return _read_header(f, path)


def _read_header(f, path) -> dict:
    raw = f.read(8)
    size = int.from_bytes(raw, "little")
    try:
        if len(raw) < 8 or size > 1 << 31:
            raise ValueError("no header")
        meta = json.loads(f.read(size))
        if not isinstance(meta, dict):
            raise ValueError("the header is not a table")
        missing = [k for k in (*_LoopState._fields, "sha256") if k not in meta]
        if missing:
            raise ValueError(f"the header lacks {missing}: written by an older jaxdelay?")
    except (ValueError, UnicodeDecodeError) as e:
        raise DamagedFileError(
            f"checkpoint {str(path)!r} is truncated or not a jaxdelay checkpoint ({e}); "
            "delete it to start the optimisation afresh"
        ) from e
    return meta


def _digest(meta: dict, arrays: bytes) -> str:
    """SHA-256 of a checkpoint: its counters (the header but the hash, as sorted JSON, which
    round-trips exactly) and its serialised arrays."""
    counters = {k: v for k, v in meta.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(counters, sort_keys=True).encode() + arrays).hexdigest()


def _save(path, log_params, opt_state, best, anchor, state: _LoopState):
    meta = state._replace(
        losses=[float(v) for v in state.losses], best_loss=float(state.best_loss)
    )._asdict()
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, (log_params, opt_state, best, anchor))
    arrays = buf.getvalue()
    meta["sha256"] = _digest(meta, arrays)
    with atomic_open(path, "wb") as f:
        header = json.dumps(meta).encode()
        f.write(len(header).to_bytes(8, "little") + header)
        f.write(arrays)


def verify_checkpoint(path: str | os.PathLike) -> dict:
    """The header of the checkpoint ``path`` once its SHA-256 is checked, as :func:`minimize`
    checks it (:class:`~jaxdelay.io.DamagedFileError` naming the file otherwise); no array is
    deserialised, so a caller can refuse a damaged checkpoint before any other work."""
    return _verified(path)[0]


def _verified(path) -> tuple[dict, bytes]:
    with open(path, "rb") as f:
        meta = _read_header(f, path)
        arrays = f.read()
    actual = _digest(meta, arrays)
    if actual != meta["sha256"]:
        raise DamagedFileError(
            f"checkpoint {str(path)!r} is truncated or damaged (sha256 mismatch: "
            f"{str(meta['sha256'])[:12]}.. recorded, {actual[:12]}.. read); delete it to start "
            "the optimisation afresh"
        )
    return meta, arrays


def _load(path, log_params, opt_state):
    meta, arrays = _verified(path)
    try:
        lp, state, best, anchor = eqx.tree_deserialise_leaves(
            io.BytesIO(arrays), (log_params, opt_state, log_params, log_params)
        )
    except Exception as e:  # intact, but of other shapes or another optimiser
        raise ValueError(
            f"checkpoint {str(path)!r} does not match these params/optimiser "
            f"({type(e).__name__}: {e}); delete it to start afresh"
        ) from e
    return lp, state, best, anchor, meta


class ScanResult(eqx.Module):
    """Outcome of :func:`minimize_scan` (arrays only, so it batches under ``vmap``).

    Attributes:
        params: best parameters found.  best_loss: their loss.
        losses: ``(steps,)`` loss at each step.  skipped: steps whose loss was not finite (each
            retried at half the length).
    """

    params: object
    best_loss: Array
    losses: Array
    skipped: Array


def minimize_scan(
    loss: Callable,
    params,
    *,
    steps: int,
    learning_rate: float = 0.05,
    b1: float = 0.9,
    clip_norm: float = 1.0,
    optimizer: optax.GradientTransformation | None = None,
) -> ScanResult:
    """A fixed number of optax steps in one ``lax.scan``: pure, jittable and vmappable.

    The same update as :func:`minimize` (log-parametrised positive params, clipped gradient, NaN
    guard, a non-finite step retried at half the length from the last finite point), without
    early stopping, checkpoints, a limit on the halvings or printing, so that ``jax.vmap`` can
    run one optimisation per problem (e.g. per delay) in a single compiled call.
    """
    steps = check_int("steps", steps, 1)
    check_static_float("clip_norm", clip_norm, positive=True)
    opt = _chain(optimizer, learning_rate, b1, clip_norm)
    lp0 = jax.tree_util.tree_map(lambda p: jnp.log(jnp.asarray(p, float)), params)
    log_loss = _log_loss(loss)

    def body(carry, _):
        lp, state, best_lp, best, skipped, anchor = carry
        new_lp, new_state, value, finite = _guarded_step(opt, log_loss, lp, state)
        better = finite & (value < best)
        pick = lambda c: lambda a, b: jnp.where(c, a, b)  # noqa: E731
        best_lp = jax.tree_util.tree_map(pick(better), lp, best_lp)
        best = jnp.where(better, value, best)
        # backtracking: a non-finite step is retried at half the length from the anchor
        new_lp = jax.tree_util.tree_map(pick(finite), new_lp, _halfway(anchor, lp))
        anchor = jax.tree_util.tree_map(pick(finite), lp, anchor)
        skipped = skipped + (~finite).astype(jnp.int32)
        return (new_lp, new_state, best_lp, best, skipped, anchor), value

    init = (lp0, opt.init(lp0), lp0, jnp.asarray(jnp.inf), jnp.asarray(0, jnp.int32), lp0)
    (_, _, best_lp, best, skipped, _), losses = jax.lax.scan(body, init, None, length=int(steps))
    return ScanResult(jax.tree_util.tree_map(jnp.exp, best_lp), best, losses, skipped)
