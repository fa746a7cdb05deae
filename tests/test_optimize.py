"""The optax loop: convergence to a known minimum, exact resume, NaN guard, bad input."""

import equinox as eqx
import jax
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


class _Shifted(eqx.Module):
    """A loss with its minimum at ``target`` (a leaf): its trace count is kept in ``TRACES``."""

    target: jax.Array

    def __call__(self, p):
        TRACES.append(1)
        return jnp.sum((jnp.log(p["x"]) - jnp.log(self.target)) ** 2)


TRACES = []


def test_a_second_run_of_a_module_loss_reuses_the_compiled_step():
    kw = dict(learning_rate=0.05, max_steps=1000, patience=50, rtol=1e-6, progress=False)
    first = minimize(_Shifted(jnp.asarray([2.0, 0.5])), {"x": jnp.ones(2)}, **kw)
    traced = len(TRACES)
    assert traced == 1 and first.steps > 100  # traced once, not once per step
    second = minimize(_Shifted(jnp.asarray([3.0, 0.25])), {"x": jnp.ones(2)}, **kw)
    assert len(TRACES) == traced  # the new target is an argument of the same program
    np.testing.assert_allclose(first.params["x"], [2.0, 0.5], rtol=1e-2)
    np.testing.assert_allclose(second.params["x"], [3.0, 0.25], rtol=1e-2)


def test_b1_is_adams_first_moment_decay():
    # two steps of adam written out (clipping to global norm 1, bias correction) with b1 = 0.5
    b1, b2, lr, eps = 0.5, 0.999, 0.1, 1e-8
    tree_map = jax.tree_util.tree_map

    def log_loss(q):
        return _loss(tree_map(jnp.exp, q))

    lp = tree_map(jnp.log, P0)
    m = v = tree_map(jnp.zeros_like, lp)
    for t in (1, 2):
        g = jax.grad(log_loss)(lp)
        clip = jnp.minimum(1.0, 1.0 / jnp.sqrt(sum(jnp.sum(x**2) for x in g.values())))
        m = {k: b1 * m[k] + (1 - b1) * clip * g[k] for k in lp}
        v = {k: b2 * v[k] + (1 - b2) * (clip * g[k]) ** 2 for k in lp}
        lp = {
            k: lp[k] - lr * (m[k] / (1 - b1**t)) / (jnp.sqrt(v[k] / (1 - b2**t)) + eps) for k in lp
        }
    res = minimize(_loss, P0, learning_rate=lr, b1=b1, max_steps=3, progress=False)
    np.testing.assert_allclose(res.losses[2], log_loss(lp), rtol=1e-12)
    with pytest.raises(ValueError, match=r"b1 must be in \[0, 1\)"):
        minimize(_loss, P0, b1=1.0, progress=False)
