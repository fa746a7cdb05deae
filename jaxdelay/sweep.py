"""Vmapped, sharded sweeps of a :class:`jaxdelay.design.PDDesign` over delays and gains.

Every sweep is one jitted ``jax.vmap`` over its batch axis. :func:`delay_sweep` and
:func:`reoptimize_per_delay` also split that axis over all devices with :mod:`jax.sharding`: a
1-D mesh ``("batch",)``, the batch padded to a multiple of the device count (the padding is
dropped from the result), and ``jax.shard_map`` so that each device runs the vmapped function on
its own slice with no communication at all. The same call uses one CPU, several GPUs, or --
after ``jax.distributed.initialize()`` -- every device of several hosts.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxdelay.design import (
    PDDesign,
    from_design_variables,
    gain_arrays,
    to_design_variables,
    with_max_delay,
)
from jaxdelay.loop.linearization import linearize
from jaxdelay.optimize import ScanResult, minimize_scan
from jaxdelay.stability import critical_delay
from jaxdelay.stability.charts import GainChart, gain_chart
from jaxdelay.validate import check_grid

__all__ = [
    "batch_sharding",
    "batched",
    "critical_delays",
    "delay_sweep",
    "gain_map",
    "reoptimize_per_delay",
    "shard_batch",
    "to_host",
]


def batch_sharding(devices=None) -> NamedSharding:
    """Sharding of a leading batch axis over ``devices`` (default: all, ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    return NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))


def shard_batch(x, sharding: NamedSharding | None):
    """Pad the leading axis of ``x`` to a multiple of the device count (repeating the last entry)
    and place it with ``sharding``; ``(placed, original length)``. ``sharding=None``: no-op."""
    x = jnp.asarray(x)
    size = x.shape[0]
    if sharding is None:
        return x, size
    d = sharding.mesh.devices.size
    pad = (-size) % d
    if pad:
        x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)])
    return jax.device_put(x, sharding), size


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
    (``jax.shard_map``, no collectives)."""
    mapped = jax.vmap(fn)
    if sharding is None:
        return mapped
    spec = sharding.spec
    return jax.shard_map(mapped, mesh=sharding.mesh, in_specs=spec, out_specs=spec, check_vma=False)


@eqx.filter_jit
def _delay_metrics(design: PDDesign, gains, taus, dt, sharding):
    return batched(lambda tau: design.with_delay(tau).metrics(gains, dt), sharding)(taus)


def delay_sweep(design: PDDesign, gains, taus, *, dt=None, shard: bool = True) -> dict:
    """Every metric of :meth:`PDDesign.metrics` at every delay, in one jitted, vmapped call.

    Args:
        design: the problem (its own ``tau`` is ignored; the history buffer is sized for
            ``max(taus)``).  gains: ``{"Kp": (n,), "Kv": (n,)}``.
        taus: ``(T,)`` delays [s] >= 0.  dt: simulation step (default the design's).
        shard: split the delays over all devices (:func:`batch_sharding`).

    Returns:
        ``{"tau": (T,), metric: (T, ...)}`` as numpy arrays; ``stable`` is the exact test
        (abscissa < 0), ``theorem1_horizon`` the finite-time horizon of eq. (23).
    """
    t = _check_taus(taus)
    design = with_max_delay(design, float(t.max()))
    sharding = batch_sharding() if shard else None
    placed, size = shard_batch(t, sharding)
    out = _delay_metrics(design, gains, placed, dt, sharding)
    return {"tau": t, **to_host(out, size)}


def critical_delays(design: PDDesign, gain_sets) -> np.ndarray:
    """Critical delay [s] of the linearised loop for each of ``G`` gain sets.

    ``gain_sets``: ``{"Kp": (G, n), "Kv": (G, n)}``.

    ``inf``: stable for every delay; ``0``: unstable without delay (see
    :func:`jaxdelay.stability.critical_delay`, evaluated by the eigenvalue method on the host).
    """

    @jax.jit
    def run(gs):
        def one(g):
            lin = linearize(design.loop(g))
            return critical_delay(lin.A0, lin.A1)

        return jax.vmap(one)(gs)

    return np.asarray(run(gain_sets))


def reoptimize_per_delay(
    design: PDDesign,
    initial,
    taus,
    *,
    steps: int,
    learning_rate: float = 0.3,
    clip_norm: float = 1.0,
    parametrization: str = "derivative-time",
    shard: bool = True,
) -> ScanResult:
    """Minimise ``design.loss`` separately at every delay, in one vmapped optimisation.

    Each delay runs ``steps`` adam steps of :func:`jaxdelay.optimize.minimize_scan` from the same
    ``initial`` gains, in the ``parametrization`` of :func:`jaxdelay.design.learn_pd_gains`.
    Returns a :class:`~jaxdelay.optimize.ScanResult` batched over the delays: ``params["Kp"]``
    ``(T, n)`` (always gains), ``best_loss`` ``(T,)``, ``losses`` ``(T, steps)`` (numpy).
    """
    t = _check_taus(taus)
    design = with_max_delay(design, float(t.max()))
    start = to_design_variables(gain_arrays(initial, design.n), parametrization)
    sharding = batch_sharding() if shard else None
    placed, size = shard_batch(t, sharding)

    @jax.jit
    def run(ts):
        def one(tau):
            d = design.with_delay(tau)
            res = minimize_scan(
                lambda p: d.loss(from_design_variables(p, parametrization)),
                start,
                steps=steps,
                learning_rate=learning_rate,
                clip_norm=clip_norm,
            )
            return eqx.tree_at(
                lambda r: r.params, res, from_design_variables(res.params, parametrization)
            )

        return batched(one, sharding)(ts)

    return to_host(run(placed), size)


def gain_map(design: PDDesign, kp, kv, tau=None, *, unit=None) -> GainChart:
    """Spectral abscissa of the linearised loop over a ``(Kp, Kv)`` grid (:func:`gain_chart`).

    The gains of every joint scale together: ``Kp = kp * unit``, ``Kv = kv * unit`` with
    ``unit = N_v C_E`` [V s/rad] by default, so ``kp`` [rad/s] is the decoupled joint's
    bandwidth without delay and ``kv`` is dimensionless. ``abscissa`` has shape ``(len(kv),
    len(kp))``; ``tau`` defaults to the design's delay.
    """
    unit = design.plant.motors.back_emf_gain() if unit is None else jnp.asarray(unit, float)

    def system(p, v):
        lin = linearize(design.loop({"Kp": p * unit, "Kv": v * unit}))
        return lin.A0, lin.A1

    return gain_chart(system, kp, kv, design.tau if tau is None else tau, N=design.N)
