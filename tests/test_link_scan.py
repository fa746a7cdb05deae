"""Issue 21: the forward kinematics on stacked link arrays (``OpenChain._frames``) against the
former Python loop unrolled per link (``OpenChain._frames_unrolled``), and the command line's
compilation-cache folder."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
from jaxdelay.app import cli


class _Unrolled(jd.OpenChain):
    _frames = jd.OpenChain._frames_unrolled


def _chains(types, seed=3):
    n = len(types)
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, 3, 3)) * 0.1
    args = (
        types, rng.normal(size=(n, 3)), rng.uniform(-0.4, 0.4, (n, 3)),
        rng.uniform(-0.2, 0.2, (n, 3)), rng.uniform(0.5, 2.0, n),
        np.einsum("nij,nkj->nik", a, a) + 1e-3 * np.eye(3), (0.1, -0.3, -9.81), (0.2, 0.0, 0.5),
    )  # fmt: skip
    return jd.OpenChain(*args), _Unrolled(*args)


@pytest.mark.parametrize("types", ["RPRRPRR", "PP"])  # mixed (both branches), all prismatic
def test_stacked_link_algebra_equals_the_unrolled_loop(types):
    """Everything downstream (H, h, g, their derivatives) reads only these two; the
    URDF arms' Pinocchio tests (test_urdf.py) check the whole model on the new code."""
    new, old = _chains(types)
    q = jnp.asarray(np.random.default_rng(4).normal(size=len(types)))

    def everything(chain):
        (s_w, s_v), inertia = chain._spatial(q)
        return (*chain._frames(q), s_w, s_v, *inertia)

    for a, b in zip(jax.jit(everything)(new), jax.jit(everything)(old), strict=True):
        scale = max(1.0, float(jnp.max(jnp.abs(b))))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


def test_cli_cache_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv(cli.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == str(tmp_path / "jaxdelay" / "xla")
    monkeypatch.setenv(cli.CACHE_ENV, str(tmp_path / "mine"))
    assert cli.compilation_cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv(cli.CACHE_ENV, "off")
    assert cli.compilation_cache_dir() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # left to JAX
    monkeypatch.delenv(cli.CACHE_ENV)
    assert cli.compilation_cache_dir() is None
