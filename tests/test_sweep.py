"""Vmapped and sharded sweeps: against one-at-a-time evaluation, against the independent
critical-delay (eigenvalue) method, and across a forced multi-device CPU mesh."""

import os
import subprocess
import sys
import textwrap
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.design import (
    from_design_variables,
    pd_design,
    to_design_variables,
    with_max_delay,
)
from jaxdelay.optimize import minimize_scan
from jaxdelay.reference import JointStep
from jaxdelay.sweep import critical_delays, delay_sweep, gain_map, reoptimize_per_delay

SLIDE = """
from jaxdelay.model import DCMotors, OpenChain, Plant
from jaxdelay.paper import paper_motors
chain = OpenChain("P", axes=[[1, 0, 0]], link_vectors=[[0.1, 0, 0]], com=[[0.05, 0, 0]],
                  masses=[0.5], gravity=(0, 0, 0))
m = paper_motors()
motor = DCMotors(**{k: getattr(m, k)[:1] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
plant = Plant(chain, motor)
"""


@pytest.fixture(scope="module")
def design():
    ns = {}
    exec(SLIDE, ns)
    return pd_design(
        ns["plant"], JointStep([0.0], [0.01], 0.1), 0.05, 1.0, 4e-3, 0.01, x0=jnp.zeros(2)
    )


def _gains(design, bandwidth, kv=0.02):
    unit = design.plant.motors.back_emf_gain()
    return {"Kp": bandwidth * unit, "Kv": kv * unit}


def test_delay_sweep_equals_one_at_a_time_and_stability_flips_at_the_critical_delay(design):
    gains = _gains(design, 30.0)
    tc = float(critical_delays(design, jax.tree_util.tree_map(lambda a: a[None], gains))[0])
    assert 0.01 < tc < 0.2  # a 30 rad/s loop loses stability at a delay of order 1/30 s
    taus = np.linspace(0.0, 2 * tc, 10)  # no grid point at tc itself
    out = delay_sweep(design, gains, taus)
    long = with_max_delay(design, taus[-1])
    for i in (0, 4, 9):
        one = long.with_delay(taus[i]).metrics(gains)
        np.testing.assert_allclose(out["tracking"][i], one["tracking"], rtol=1e-10)
        np.testing.assert_allclose(out["abscissa"][i], one["abscissa"], rtol=1e-10, atol=1e-12)
    # the Chebyshev spectrum and the eigenvalue-method critical delay are independent algorithms
    np.testing.assert_array_equal(out["stable"], taus < tc)
    assert np.all(np.isfinite(out["theorem1_horizon"]) | np.isinf(out["theorem1_horizon"]))


def test_gain_map_stable_region_matches_critical_delays(design):
    kp, kv = np.asarray([5.0, 30.0, 120.0]), np.asarray([0.0, 0.05])
    chart = gain_map(design, kp, kv, 0.05)
    unit = design.plant.motors.back_emf_gain()
    sets = {
        "Kp": jnp.asarray([[p] for v in kv for p in kp]) * unit,
        "Kv": jnp.asarray([[v] for v in kv for p in kp]) * unit,
    }
    tc = critical_delays(design, sets).reshape(len(kv), len(kp))
    np.testing.assert_array_equal(np.asarray(chart.stable), tc > 0.05)
    assert np.asarray(chart.stable).any() and not np.asarray(chart.stable).all()


def test_minimize_scan_reaches_a_known_minimum():
    target = jnp.asarray([0.3, 7.0])
    res = minimize_scan(
        lambda p: jnp.sum(jnp.log(p["k"] / target) ** 2),
        {"k": jnp.ones(2)},
        steps=300,
        learning_rate=0.05,
    )
    np.testing.assert_allclose(res.params["k"], target, rtol=1e-3)
    assert res.losses.shape == (300,) and int(res.skipped) == 0


def test_reoptimised_bandwidth_falls_with_the_delay(design):
    """The optimum of a delayed loop's bandwidth decreases as the delay grows."""
    taus = [0.02, 0.08]
    res = reoptimize_per_delay(design, _gains(design, 10.0, 1e-3), taus, steps=40)
    vmapped = np.asarray(res.params["Kp"][:, 0])
    assert vmapped[0] > 1.3 * vmapped[1]
    assert np.all(res.best_loss < res.losses[:, 0])
    # the same optimisation alone, in the derivative-time variables (Kp, Td = Kv / Kp)
    d = with_max_delay(design, 0.08).with_delay(0.08)
    serial = minimize_scan(
        lambda p: d.loss(from_design_variables(p)),
        to_design_variables(_gains(design, 10.0, 1e-3)),
        steps=40,
        learning_rate=0.3,
    )
    np.testing.assert_allclose(vmapped[1], serial.params["Kp"][0], rtol=1e-8)
    np.testing.assert_allclose(
        res.params["Kv"][1, 0], serial.params["Kp"][0] * serial.params["Td"][0], rtol=1e-8
    )


def test_bad_sweep_input_names_the_parameter(design):
    gains = _gains(design, 30.0)
    with pytest.raises(ValueError, match="taus"):
        delay_sweep(design, gains, [])
    with pytest.raises(ValueError, match="taus"):
        delay_sweep(design, gains, [0.1, -0.2])


@pytest.mark.slow  # quarantined: it still hung (twice 150 s) in one CI run, see the docstring
def test_sharded_sweep_matches_single_device_on_a_forced_four_device_mesh():
    """Four forced CPU devices (run with ``-m slow``). In a fresh-clone CI run on 2 cores both
    tries timed out at 150 s even single-threaded, so the test is out of the default run until
    the cause is found. XLA's multi-device CPU runtime hung (no progress, no error) once
    in about six runs on a loaded 2-core machine, and always with 2 forced devices, although the
    program has no collectives; it now runs on one thread pinned to one core (see below), and a
    run that exceeds its timeout is still retried once, so the test ends within 5 minutes."""
    script = SLIDE + textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        jax.config.update("jax_enable_x64", True)
        assert len(jax.devices()) == 4, jax.devices()
        from jaxdelay.design import pd_design
        from jaxdelay.reference import JointStep
        from jaxdelay.sweep import _delay_metrics, batch_sharding, delay_sweep, shard_batch
        d = pd_design(plant, JointStep([0.0], [0.01], 0.1), 0.05, 0.5, 4e-3, 0.01,
                      x0=jnp.zeros(2))
        g = {"Kp": 30.0 * motor.back_emf_gain(), "Kv": 0.02 * motor.back_emf_gain()}
        taus = np.linspace(0.0, 0.1, 7)           # 7 delays: padded to 8 over 4 devices
        a = delay_sweep(d, g, taus, shard=True)
        b = delay_sweep(d, g, taus, shard=False)
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-15)
        placed, size = shard_batch(taus, batch_sharding())
        out = _delay_metrics(d, g, placed, None, batch_sharding())
        assert size == 7 and len(out["abscissa"].sharding.device_set) == 4
        print("SHARDED-OK")
    """)
    # The stall looks like XLA:CPU's shared thread pool wedging when several forced devices
    # run work that itself asks the pool for threads (as reported for vmapped graphs in
    # PyAutoLabs/PyAutoFit#1530: a pool of one never hung). So: no multi-threaded Eigen, one
    # intra-op thread, and the process pinned to one core (XLA sizes its pools by affinity).
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4 "
        "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
        "JAX_PLATFORMS": "cpu",
    }
    # pinned in the child before JAX starts (a preexec_fn would fork this threaded process)
    pin = f"import os; os.sched_setaffinity(0, {{{min(os.sched_getaffinity(0))}}})\n"
    for attempt in range(2):
        try:
            r = subprocess.run(
                [sys.executable, "-c", pin + script],
                env=env,
                capture_output=True,
                text=True,
                timeout=150,
            )
            break
        except subprocess.TimeoutExpired:
            if attempt == 1:
                raise
            warnings.warn("sharded-sweep subprocess timed out after 150 s; retrying", stacklevel=1)
    assert "SHARDED-OK" in r.stdout, r.stderr[-3000:]
