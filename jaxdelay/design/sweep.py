"""Vmapped, sharded sweeps of a design problem over delays and gains, compiled once per bucket.

Every sweep is a module-level jitted function (``eqx.filter_jit``) of the problem, the
controller and the batch, so a repeated call with the same problem and batch size reuses its
compilation instead of tracing a new closure. The batch is padded (by repeating its last entry)
to the next power of two, and to a multiple of the device count: sweeps of 5, 6, 7 and 8 delays
share one compilation, and the padding is dropped from the result. The padding costs at most a
factor two in work for a first call; a fresh compile of the paper loop costs more than a sweep of
tens of delays, so the trade is worth it there.

:func:`delay_sweep` and :func:`reoptimize_per_delay` also split the batch over all devices with
:mod:`jax.sharding`: a 1-D mesh ``("batch",)`` and ``jax.shard_map``, so that each device runs
the vmapped function on its own slice with no communication at all. The same call uses one CPU,
several GPUs, or -- after ``jax.distributed.initialize()`` -- every device of several hosts.

Each function takes a :class:`~jaxdelay.design.DesignProblem` and a controller (typed API), or,
deprecated, a :class:`~jaxdelay.design.PDDesign` and ``{"Kp", "Kv"}`` gains (the old results:
dicts of metrics, gains as dicts).
"""

from __future__ import annotations

import collections
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxdelay.control.base import AbstractController
from jaxdelay.control.pd import DelayedPD
from jaxdelay.design.learning import learn_scan
from jaxdelay.design.metrics import DesignMetrics
from jaxdelay.design.parametrization import (
    AbstractParametrization,
    DerivativeTime,
    parametrization_from_name,
)
from jaxdelay.design.pd import PDDesign, gain_arrays
from jaxdelay.design.problem import DesignProblem, _metrics_jit
from jaxdelay.loop.linearization import linearize
from jaxdelay.optimize import ScanResult
from jaxdelay.stability import critical_delay, spectral_abscissa
from jaxdelay.stability.charts import GainChart
from jaxdelay.stability.root_continuation import continued_roots
from jaxdelay.stability.spectrum import one_lapack_thread
from jaxdelay.validate import check_chebyshev_degree, check_delay, check_grid, check_static_float

__all__ = [
    "DelaySweep",
    "batch_sharding",
    "batched",
    "bucket_size",
    "critical_delays",
    "delay_sweep",
    "gain_map",
    "reoptimize_per_delay",
    "shard_batch",
    "to_host",
]

#: how often each sweep function was traced (compiled) in this process; for tests and benchmarks
trace_counts: collections.Counter = collections.Counter()


def bucket_size(size: int, multiple: int = 1) -> int:
    """The padded batch length: the next power of two >= ``size``, rounded up to ``multiple``."""
    if size < 1:
        raise ValueError(f"size must be >= 1; got {size}")
    b = 1 << (int(size) - 1).bit_length()
    return -(-b // multiple) * multiple


def batch_sharding(devices=None) -> NamedSharding:
    """Sharding of a leading batch axis over ``devices`` (default: all, ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    return NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))


def shard_batch(x, sharding: NamedSharding | None, bucket: bool = True):
    """Pad the leading axis of ``x`` (repeating the last entry) to :func:`bucket_size` (``bucket``)
    or else to a multiple of the device count, and place it with ``sharding``;
    ``(placed, original length)``. ``x`` may be a pytree with a common leading axis."""
    size = jax.tree.leaves(x)[0].shape[0]
    d = 1 if sharding is None else sharding.mesh.devices.size
    target = bucket_size(size, d) if bucket else -(-size // d) * d
    pad = target - size

    def one(a):
        a = jnp.asarray(a)
        if pad:
            a = jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)])
        return a if sharding is None else jax.device_put(a, sharding)

    return jax.tree.map(one, x), size


def to_host(tree, size: int):
    """Numpy copy of a batched result, first ``size`` rows; on several hosts (after
    ``jax.distributed.initialize()``) every process gathers the whole batch."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:size], tree)


def _check_taus(taus) -> np.ndarray:
    return np.asarray(check_grid("taus", taus, nonnegative=True))


def batched(fn, sharding: NamedSharding | None):
    """``jax.vmap(fn)`` over a leading axis; with a sharding, each device maps its own slice
    (``jax.shard_map``, no collectives).

    On several CPU devices each device runs its slice one item at a time (``lax.map``): XLA:CPU's
    batched LAPACK kernels (the eigenvalues behind the spectrum, and the LU of the implicit
    steps) split a batch over the intra-op thread pool and block their caller until the chunks
    finish, and with as many devices as pool threads every thread can end up waiting (a
    deadlock; ``tests/test_sharded_sweep.py``). A batch of one runs inline. On one device the
    slice is vmapped: the eigenvalue solve is looped anyway
    (:func:`jaxdelay.stability.spectrum.eigvals_one_at_a_time`), and the batched simulation
    costs several times less per item than a loop of single ones (``benchmarks/README.md``).
    """
    if sharding is None:
        return jax.vmap(fn)
    devices = sharding.mesh.devices
    several_cpus = devices.size > 1 and all(d.platform == "cpu" for d in devices.flat)
    mapped = (lambda x: jax.lax.map(fn, x)) if several_cpus else jax.vmap(fn)
    spec = sharding.spec
    return jax.shard_map(mapped, mesh=sharding.mesh, in_specs=spec, out_specs=spec, check_vma=False)


def _typed(problem, controller):
    """``(DesignProblem, controller, legacy?)`` from the typed or the deprecated dict API."""
    if isinstance(problem, PDDesign):
        g = gain_arrays(controller, problem.n)
        return problem.problem, DelayedPD(g["Kp"], g["Kv"]), True
    if not isinstance(problem, DesignProblem):
        raise ValueError(
            f"problem must be a DesignProblem (or a deprecated PDDesign); got "
            f"{type(problem).__name__}"
        )
    if not isinstance(controller, AbstractController):
        raise ValueError(f"controller must be a controller; got {type(controller).__name__}")
    return problem, controller, False


class DelaySweep(eqx.Module):
    """Result of :func:`delay_sweep`: ``tau`` ``(T,)`` and every metric at every delay
    (``metrics`` a :class:`~jaxdelay.design.DesignMetrics` with a leading axis ``T``; numpy)."""

    tau: np.ndarray
    metrics: DesignMetrics


@eqx.filter_jit
def _delay_metrics(problem, controller, taus, dt, sharding, spectrum=True):
    trace_counts["delay_sweep"] += 1

    def one(tau):
        return _metrics_jit(problem.with_delay(tau), controller, dt, False, spectrum)[0]

    return batched(one, sharding)(taus)


@eqx.filter_jit
def _linearized(problem, controller):
    lin = linearize(problem.loop(controller), warn=False)
    return lin.A0, lin.A1


def _continued_abscissa(problem, controller, t: np.ndarray) -> np.ndarray:
    """Abscissa at every delay of ``t`` by continuation along the sorted delays
    (:func:`jaxdelay.stability.root_continuation.continued_roots`, global solves at degree
    ``problem.N``); NaN everywhere if the linearisation is not finite."""
    A0, A1 = (np.asarray(a) for a in _linearized(problem, controller))
    if not (np.all(np.isfinite(A0)) and np.all(np.isfinite(A1))):
        return np.full(t.shape, np.nan)
    return continued_roots(A0, A1, t, 1, N=problem.N).abscissa


def delay_sweep(
    problem,
    controller,
    taus,
    *,
    dt=None,
    N: int | None = None,
    shard: bool = True,
    continuation: bool = False,
):
    """Every metric of :meth:`DesignProblem.metrics` at every delay, in one jitted, vmapped call.

    Args:
        problem: the problem (its own ``tau`` is ignored; the history buffer is sized for
            ``max(taus)``).  controller: the controller (deprecated: a PDDesign and gains).
        taus: ``(T,)`` delays [s] >= 0.  dt: simulation step (default the problem's).
        N: Chebyshev degree (>= 4) of the abscissa's global solves; default the problem's
            ``N``. A smaller ``N`` is exact (every candidate is Newton-polished on the
            characteristic equation) as long as it resolves the rightmost roots,
            ``|s tau| <~ 0.8 N`` (:mod:`jaxdelay.stability.spectrum`): compare two ``N``.
        shard: split the delays over all devices (:func:`batch_sharding`).
        continuation: the abscissa along the sorted delays by root continuation (global
            solves only where a root could be missed,
            :mod:`jaxdelay.stability.root_continuation`), after the vmapped simulation,
            instead of a certified solve per delay inside the vmap. The same abscissae (to
            1e-14 on the paper loops); faster where the tracked roots are well separated (the
            eq. (19) PD loop away from tau = 0: 2600 against 44 delays/s for the stability
            part), slower where they form tight clusters that Newton cannot follow (the
            ``design.py`` loop: five near-equal pairs; ``benchmarks/README.md``), hence off by
            default.

    Returns:
        :class:`DelaySweep`; with a deprecated PDDesign the old dict ``{"tau": (T,), metric:
        (T, ...)}``. ``stable`` is the exact test (abscissa < 0), ``theorem1_horizon`` the
        finite-time horizon of eq. (23).
    """
    problem, controller, legacy = _typed(problem, controller)
    t = _check_taus(taus)
    problem = problem.with_max_delay(float(t.max()))
    if N is not None:
        problem = dataclasses.replace(problem, N=check_chebyshev_degree("N", N))
    if dt is not None:  # static in the compiled call, as in DesignProblem.metrics
        dt = check_static_float("dt", dt, positive=True)
    sharding = batch_sharding() if shard else None
    placed, size = shard_batch(t, sharding)
    with one_lapack_thread():
        metrics = _delay_metrics(problem, controller, placed, dt, sharding, not continuation)
        metrics = to_host(metrics, size)
        if continuation:
            sigma = _continued_abscissa(problem, controller, t)
            metrics = eqx.tree_at(lambda m: (m.abscissa, m.stable), metrics, (sigma, sigma < 0))
    return {"tau": t, **metrics.to_dict()} if legacy else DelaySweep(t, metrics)


@eqx.filter_jit
def _critical_delays(problem, controllers):
    trace_counts["critical_delays"] += 1

    def one(c):
        lin = problem.linearize(c)
        return critical_delay(lin.A0, lin.A1)

    return jax.vmap(one)(controllers)


def _stack(controllers):
    try:
        return jax.tree.map(lambda *xs: jnp.stack(xs), *controllers)
    except ValueError as e:
        raise ValueError(f"controllers must all have the same structure and shapes ({e})") from None


def critical_delays(problem, controllers) -> np.ndarray:
    """Critical delay [s] of the linearised loop for each of ``G`` controllers.

    ``controllers``: a sequence of controllers of one type and shape (deprecated: with a
    PDDesign, ``{"Kp": (G, n), "Kv": (G, n)}``). ``inf``: stable for every delay; ``0``:
    unstable without delay (:func:`jaxdelay.stability.critical_delay`, the eigenvalue method,
    evaluated on the host).
    """
    if isinstance(problem, PDDesign):
        Kp, Kv = jnp.atleast_2d(controllers["Kp"]), jnp.atleast_2d(controllers["Kv"])
        controllers = [DelayedPD(p, v) for p, v in zip(Kp, Kv, strict=True)]
        problem = problem.problem
    elif not isinstance(problem, DesignProblem):
        raise ValueError(f"problem must be a DesignProblem; got {type(problem).__name__}")
    controllers = list(controllers)
    if not controllers or not all(isinstance(c, AbstractController) for c in controllers):
        raise ValueError("controllers must be a non-empty sequence of controllers")
    placed, size = shard_batch(_stack(controllers), None)
    with one_lapack_thread():
        return np.asarray(_critical_delays(problem, placed))[:size]


@eqx.filter_jit
def _reoptimize(
    problem, controller, parametrization, taus, steps, learning_rate, clip_norm, sharding
):
    trace_counts["reoptimize_per_delay"] += 1

    def one(tau):
        return learn_scan(
            problem.with_delay(tau),
            controller,
            parametrization,
            steps=steps,
            learning_rate=learning_rate,
            clip_norm=clip_norm,
        )

    return batched(one, sharding)(taus)


def reoptimize_per_delay(
    problem,
    initial,
    taus,
    *,
    steps: int,
    learning_rate: float = 0.3,
    clip_norm: float = 1.0,
    parametrization: AbstractParametrization | str | None = None,
    shard: bool = True,
) -> ScanResult:
    """Minimise ``problem.loss`` separately at every delay, in one vmapped optimisation.

    Each delay runs ``steps`` adam steps of :func:`jaxdelay.design.learn_scan` from the same
    ``initial`` controller in ``parametrization`` (default :class:`DerivativeTime`; a name with a
    deprecated PDDesign). Returns a :class:`~jaxdelay.optimize.ScanResult` batched over the
    delays (numpy): ``params`` the controllers with leaves ``(T, ...)`` (with a PDDesign:
    ``{"Kp": (T, n), "Kv": (T, n)}``), ``best_loss`` ``(T,)``, ``losses`` ``(T, steps)``.
    The parametrisation is static: define a ``Leaves``/``DerivativeTime`` selector once (not a
    new lambda per call) so that a repeated call reuses the compilation.
    """
    problem, controller, legacy = _typed(problem, initial)
    if parametrization is None:
        parametrization = DerivativeTime()
    elif isinstance(parametrization, str):
        parametrization = parametrization_from_name(parametrization)
    parametrization.check(controller)
    t = _check_taus(taus)
    problem = problem.with_max_delay(float(t.max()))
    sharding = batch_sharding() if shard else None
    placed, size = shard_batch(t, sharding)
    res = _reoptimize(
        problem,
        controller,
        parametrization,
        placed,
        int(steps),
        float(learning_rate),
        float(clip_norm),
        sharding,
    )
    res = to_host(res, size)
    if legacy:
        res = eqx.tree_at(lambda r: r.params, res, {"Kp": res.params.Kp, "Kv": res.params.Kv})
    return res


@eqx.filter_jit
def _gain_abscissa(problem, controller, unit, Kp, Kv, tau):
    trace_counts["gain_map"] += 1

    def one(p, v):
        c = eqx.tree_at(lambda c: (c.Kp, c.Kv), controller, (p * unit, v * unit))
        lin = problem.linearize(c)
        return spectral_abscissa(lin.A0, lin.A1, tau, N=problem.N)

    return jax.vmap(lambda v: jax.vmap(lambda p: one(p, v))(Kp))(Kv)


def gain_map(problem, *args, tau=None, unit=None) -> GainChart:
    """Spectral abscissa of the linearised loop over a ``(Kp, Kv)`` grid.

    ``gain_map(problem, controller, kp, kv, tau=None, *, unit=None)`` for any controller with
    gains ``Kp`` and ``Kv`` (its other leaves fixed); deprecated: ``gain_map(design, kp, kv,
    tau=None, *, unit=None)`` with a PDDesign (a delayed PD). The gains of every joint scale
    together: ``Kp = kp * unit``, ``Kv = kv * unit`` with ``unit = N_v C_E`` [V s/rad] by
    default, so for the voltage PD ``kp`` [rad/s] is the decoupled joint's bandwidth without
    delay and ``kv`` is dimensionless (give ``unit=1`` for gains in their own units, e.g. the
    computed-torque law's 1/s^2 and 1/s). ``abscissa`` has shape ``(len(kv), len(kp))``;
    ``tau`` defaults to the problem's delay; at Chebyshev degree ``problem.N``.
    """
    if isinstance(problem, PDDesign):
        problem, controller = problem.problem, DelayedPD(jnp.ones(problem.n), jnp.ones(problem.n))
    else:
        controller, *args = args
        problem, controller, _ = _typed(problem, controller)
    if len(args) == 3 and tau is None:
        *args, tau = args
    if len(args) != 2:
        raise ValueError("gain_map takes the grids kp and kv (and optionally tau)")
    kp, kv = check_grid("kp", args[0]), check_grid("kv", args[1])
    if not (hasattr(controller, "Kp") and hasattr(controller, "Kv")):
        raise ValueError(
            f"gain_map needs a controller with Kp and Kv; got {type(controller).__name__}"
        )
    unit = problem.plant.motors.back_emf_gain() if unit is None else jnp.asarray(unit, float)
    unit = jnp.broadcast_to(unit, (problem.n,))
    tau = problem.tau if tau is None else check_delay("tau", tau)
    with one_lapack_thread():
        abscissa = jax.block_until_ready(_gain_abscissa(problem, controller, unit, kp, kv, tau))
    return GainChart(kp, kv, abscissa, tau, problem.N)
