"""The optax loop: convergence to a known minimum, exact resume, NaN guard, bad input."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.optimize import minimize


def _loss(p):
    return jnp.sum((p["kp"] - jnp.asarray([3.0, 0.2])) ** 2) + (p["kv"] - 0.5) ** 2


P0 = {"kp": jnp.asarray([1.0, 1.0]), "kv": jnp.asarray(2.0)}


def test_converges_to_known_minimum():
    res = minimize(
        _loss, P0, learning_rate=0.05, max_steps=2000, patience=50, rtol=1e-6, progress=False
    )
    np.testing.assert_allclose(res.params["kp"], [3.0, 0.2], rtol=1e-3)
    np.testing.assert_allclose(res.params["kv"], 0.5, rtol=1e-3)
    assert res.stopped == "converged" and res.best_loss < 1e-6


def test_resume_reproduces_uninterrupted_run(tmp_path):
    full = minimize(_loss, P0, max_steps=60, progress=False, patience=1000)
    ck = tmp_path / "opt.ckpt"
    minimize(
        _loss, P0, max_steps=25, checkpoint=ck, checkpoint_every=5, progress=False, patience=1000
    )
    resumed = minimize(_loss, P0, max_steps=60, checkpoint=ck, progress=False, patience=1000)
    assert resumed.steps == 60
    np.testing.assert_array_equal(resumed.losses, full.losses)
    np.testing.assert_array_equal(resumed.params["kp"], full.params["kp"])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_nan_guard_skips_bad_steps():
    def loss(p):  # undefined (NaN) beyond kp = 2: the guard must keep the iterate finite
        return jnp.where(p["kp"][0] < 2.0, _loss(p), jnp.nan)

    res = minimize(loss, P0, learning_rate=0.3, max_steps=100, progress=False, patience=200)
    assert res.skipped > 0
    assert np.isfinite(res.best_loss) and float(res.params["kp"][0]) < 2.0


def test_bad_input():
    with pytest.raises(ValueError, match="params must be finite and > 0"):
        minimize(_loss, {"kp": jnp.asarray([-1.0, 1.0]), "kv": 1.0}, progress=False)
    with pytest.raises(ValueError, match="max_steps must be >= 1"):
        minimize(_loss, P0, max_steps=0)
