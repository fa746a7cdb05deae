"""The sharded delay sweep on a forced four-device CPU mesh matches the single-device sweep.

Why it used to hang (found with gdb on a hung run, reproduced at will): jaxlib 0.10.2's batched
LAPACK kernels (here ``dgeev``, the eigenvalues behind the spectral abscissa) split a batch into
chunks with ``jax::ParallelBatchMap``, schedule the chunks on XLA:CPU's intra-op thread pool and
block the calling pool thread on a ``BlockingCounter`` until they are done. That pool has
``max(cores, devices)`` threads, so on a 2-core machine with 4 forced devices it has 4. When all
four devices reach the batched ``dgeev`` together, all four pool threads wait for chunks that
no thread is left to run: a deadlock (no CPU use, no error). Pinning the process to one core
does not help (the pool still has 4 threads). A batch of one is never split (ParallelBatchMap
runs it inline). A stress loop of the same sweep hung within a few calls with 2 or 3 delays per
device and ran 1000 calls with 1 per device, so on CPU devices the sweep maps each device's
slice one delay at a time (``jaxdelay.design.sweep.batched``); here 7 delays padded to 8 put two
on each device, which hung before that change.
"""

import os
import subprocess
import sys

import pytest

SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)  # before any array is made
assert len(jax.devices()) == 4, jax.devices()
from jaxdelay.control import DelayedPD
from jaxdelay.design import DesignProblem, Tracking
from jaxdelay.design.sweep import _delay_metrics, batch_sharding, delay_sweep, shard_batch
from jaxdelay.model import DCMotors, OpenChain, Plant
from jaxdelay.paper import paper_motors
from jaxdelay.reference import JointStep
chain = OpenChain("P", axes=[[1, 0, 0]], link_vectors=[[0.1, 0, 0]], com=[[0.05, 0, 0]],
                  masses=[0.5], gravity=(0, 0, 0))
m = paper_motors()
motor = DCMotors(**{k: getattr(m, k)[:1] for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")})
d = DesignProblem(Plant(chain, motor), JointStep([0.0], [0.01], 0.1), 0.05, 0.5, 4e-3,
                  (Tracking(0.01),), x0=jnp.zeros(2))
g = DelayedPD(30.0 * motor.back_emf_gain(), 0.02 * motor.back_emf_gain())
taus = np.linspace(0.0, 0.1, 7)  # padded to 8: two delays per device (see the module docstring)
a = delay_sweep(d, g, taus, shard=True).metrics.to_dict()
b = delay_sweep(d, g, taus, shard=False).metrics.to_dict()
for k in a:
    np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-15)
placed, size = shard_batch(taus, batch_sharding())
out = _delay_metrics(d, g, placed, None, batch_sharding())
assert size == 7 and out.abscissa.shape == (8,)
assert len(out.abscissa.sharding.device_set) == 4
print("SHARDED-OK")
"""

TIMEOUT_S = 300


@pytest.mark.slow  # a fresh process that compiles the sweep for four devices (30-90 s on 2 cores)
def test_sharded_sweep_matches_single_device_on_a_forced_four_device_mesh():
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
    }
    try:
        r = subprocess.run(
            [sys.executable, "-c", SCRIPT],
            env=env,
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(
            f"the four-device sweep did not finish in {TIMEOUT_S} s: most likely the jaxlib "
            "ParallelBatchMap deadlock described in this module's docstring (a batched "
            "eigenvalue call per device again, or a jaxlib that splits single-matrix batches)"
        )
    assert "SHARDED-OK" in r.stdout, r.stderr[-3000:]
