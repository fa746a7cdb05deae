"""Safe starts and steps (issue 21, item 2): a non-finite loss is backtracked, never the end of a
run by itself; a start that is unstable at the design delay is moved to the largest stable
omega0 found by bisection, and says so; a run without a finite loss exits 3 and says so.

Truths: the minimiser of an analytic loss (x = 2); the stability bound of eq. (19)'s start on a
one-joint slide from the closed form of its characteristic equation (one crossing frequency,
the critical delay as a phase over a frequency), never from the library's spectrum."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from _plants import slide as one_joint_slide
from scipy.optimize import brentq

from jaxdelay.app import cli
from jaxdelay.app.commands import COMMANDS, common
from jaxdelay.app.config import ConfigError, parse_override, resolve
from jaxdelay.app.run_directory import RunDir
from jaxdelay.control import DelayedPD
from jaxdelay.design import DesignProblem, Tracking
from jaxdelay.optimize import checkpoint_info, minimize
from jaxdelay.reference import JointStep

# --- backtracking --------------------------------------------------------------------------


def _nan_beyond(p):
    """Minimum at x = 2 (log-parametrised: (log x - log 2)^2); undefined (NaN) for x > 2.3,
    where adam's momentum overshoots the minimum from x = 1 at learning rate 0.3."""
    x = p["x"]
    return jnp.where(x[0] < 2.3, jnp.sum((jnp.log(x) - jnp.log(2.0)) ** 2), jnp.nan)


KW = dict(learning_rate=0.3, max_steps=2000, patience=100, rtol=1e-12, progress=False)


def test_a_nan_region_is_backtracked_and_the_run_goes_on_to_the_minimiser():
    res = minimize(_nan_beyond, {"x": jnp.ones(1)}, **KW)
    losses = res.losses
    first_nan = int(np.argmax(~np.isfinite(losses)))
    assert res.skipped > 0 and not np.isfinite(losses[first_nan])  # it did step into the region
    assert np.isfinite(losses[first_nan + 1 :]).sum() > 20  # and went on well past it
    assert res.stopped == "converged" and res.finite, res.reason
    np.testing.assert_allclose(res.params["x"], 2.0, rtol=1e-6)  # the analytic minimiser


def test_a_non_finite_start_stops_at_once_with_no_result():
    res = minimize(lambda p: jnp.sum(p["x"]) * jnp.nan, {"x": jnp.ones(2)}, **KW)
    assert (res.steps, res.stopped, res.finite, res.best_loss) == (1, "non_finite", False, np.inf)
    assert "at the start is not finite" in res.reason
    np.testing.assert_array_equal(res.params["x"], [1.0, 1.0])  # the start, not a result


def test_a_step_still_non_finite_after_ten_halvings_stops_with_its_reason():
    # finite only at the start point itself: every retried step is NaN, however short
    def loss(p):
        return jnp.where(p["x"][0] == 1.0, jnp.sum((jnp.log(p["x"]) - 1.0) ** 2), jnp.nan)

    res = minimize(loss, {"x": jnp.ones(1)}, **KW)
    assert res.stopped == "non_finite" and res.finite  # a finite (the start's) loss was found
    assert res.steps == 1 + 1 + 10 and res.skipped == 11  # the step, then ten halvings of it
    assert "after halving the step from the last finite point 10 times" in res.reason


def test_a_run_resumed_in_the_middle_of_a_backtracking_is_bit_identical(tmp_path):
    whole = minimize(_nan_beyond, {"x": jnp.ones(1)}, **KW)
    cut = int(np.argmax(~np.isfinite(whole.losses))) + 1  # stop right after the first NaN
    ckpt = tmp_path / "opt.ckpt"
    minimize(_nan_beyond, {"x": jnp.ones(1)}, **{**KW, "max_steps": cut}, checkpoint=ckpt)
    info = checkpoint_info(ckpt)
    assert info["halvings"] == 1 and info["stopped"] == "max_steps"  # mid-backtracking
    resumed = minimize(_nan_beyond, {"x": jnp.ones(1)}, **KW, checkpoint=ckpt)
    assert (resumed.steps, resumed.stopped, resumed.skipped) == (
        whole.steps, whole.stopped, whole.skipped
    )  # fmt: skip
    np.testing.assert_array_equal(resumed.losses, whole.losses)
    np.testing.assert_array_equal(resumed.params["x"], whole.params["x"])


# --- the unstable start ---------------------------------------------------------------------

TD = 0.1  # optimize.td_init: the start's Kv = TD Kp


@pytest.fixture(scope="module")
def slide():
    plant = one_joint_slide()
    m = plant.motors
    const = {k: float(getattr(m, k)[0]) for k in ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m")}
    # the joint written out by hand (prismatic, 0.5 kg, no gravity, F = 0):
    #   a q'' + b q' = -(Kp q + Kv q')(t - tau),  a = J_eff R_R / (N_m C_M),  b = N_v C_E,
    # with J_eff = 0.5 + N_v N_m J_M; eq. (19): Kp = (omega0 / 2)^2 a
    a = (0.5 + const["N_v"] * const["N_m"] * const["J_M"]) * const["R_R"]
    a /= const["N_m"] * const["C_M"]
    return plant, a, const["N_v"] * const["C_E"] / a


def _critical_delay(omega0, c):
    """s^2 + c s + k (1 + TD s) e^{-s tau} = 0, k = omega0^2 / 4 (stable at tau = 0): at
    s = i w, |.|^2 gives w^4 + (c^2 - k^2 TD^2) w^2 - k^2 = 0 (one positive root w^2: every
    crossing is to the right, so the loop is stable below the first), and
    e^{-i w tau} = (w^2 - i c w) / (k (1 + i TD w)) the smallest delay."""
    k = omega0**2 / 4
    p = c * c - (k * TD) ** 2
    q = np.sqrt(p * p + 4 * k * k)
    w2 = np.where(p > 0, 2 * k * k / (p + q), (-p + q) / 2)  # no cancellation (c is 3e5 1/s)
    w = np.sqrt(w2)
    z = (w2 - 1j * c * w) / (1 + 1j * TD * w)
    return np.mod(-np.angle(z), 2 * np.pi) / w


def _stable_bound(tau, c):
    """The omega0 at which the start loses stability at ``tau`` (the closed form's root)."""
    return float(np.exp(brentq(lambda u: _critical_delay(np.exp(u), c) - tau, -5.0, 12.0)))


TAU = 0.05


def _design(plant):
    return DesignProblem(
        plant, JointStep([0.0], [0.01], 0.05), TAU, 0.2, 0.01, (Tracking(0.01),),
        x0=jnp.zeros(2), N=12,
    )  # fmt: skip


def _start_at(a):
    return lambda w: DelayedPD(
        jnp.asarray([(w / 2) ** 2 * a]), jnp.asarray([TD * (w / 2) ** 2 * a])
    )


def test_an_unstable_start_moves_to_the_closed_forms_stability_bound(slide):
    plant, a, c = slide
    bound = _stable_bound(TAU, c)
    grid = np.geomspace(bound / 30, bound * 30, 61)
    # the closed form's critical delay falls with omega0: omega0 < bound is stable, > unstable
    assert np.all(np.diff(_critical_delay(grid, c)) < 0)
    omega0 = 5 * bound
    s = common.safe_start(_design(plant), _start_at(a), omega0, "the start")
    assert s.configured_abscissa > 0 and s.abscissa < 0
    assert s.omega0 <= bound <= s.unstable_omega0 <= s.omega0 * common.BISECTION_RATIO
    assert s.abscissas <= 10  # cheap: one check, two divisions by 4, then bisection
    np.testing.assert_allclose(np.asarray(s.gains.Kp), (s.omega0 / 2) ** 2 * a, rtol=1e-12)
    assert f"the start at omega0 = {omega0:g} rad/s is unstable at tau = {TAU:g} s" in s.note
    assert f"starting from omega0 = {s.omega0:.4g} rad/s instead" in s.note
    # a stable start is kept as it is, at the cost of one abscissa
    kept = common.safe_start(_design(plant), _start_at(a), bound / 2, "the start")
    assert (kept.omega0, kept.note, kept.abscissas) == (bound / 2, "", 1)
    assert kept.abscissa < 0


def test_a_start_that_no_lower_omega0_stabilises_is_refused_with_advice(slide, monkeypatch):
    plant, a, _ = slide
    monkeypatch.setattr(common, "_loop_abscissa", lambda loop, tau, N: jnp.asarray(14.9))
    with pytest.raises(ConfigError, match=r"problem.omega0.*abscissa \+14.9 1/s.*down to 0.0244"):
        common.safe_start(_design(plant), _start_at(a), 100.0, "eq. (19)")


def test_the_optimize_stage_starts_stable_and_says_so(slide, tmp_path, capsys, monkeypatch):
    """learn_stage (optimize's and compare's) on the slide from omega0 = 20000; the training
    itself (tested above and in test_optimize.py) is replaced by three steps on a toy loss."""
    plant, a, c = slide
    seen = {}

    def fake_learn(design, start, parametrization, **kwargs):
        seen["start"] = start
        res = minimize(lambda p: jnp.sum(jnp.log(p["x"]) ** 2), {"x": jnp.ones(1)}, max_steps=3)
        return eqx.tree_at(lambda r: r.params, res, start)

    monkeypatch.setattr(common, "learn", fake_learn)
    overrides = ("optimize.steps=3", "problem.omega0=20000")
    config = resolve(None, [parse_override(s) for s in overrides])
    assert config.optimize.td_init == TD
    bound = _stable_bound(TAU, c)
    assert bound < 20000 / 4  # the configured start is unstable at TAU, and so is a quarter
    run = RunDir(tmp_path / "run", "optimize", config)
    formula = DelayedPD(jnp.asarray([1e4**2 * a]), jnp.zeros(1))  # eq. (19) at 20000 rad/s
    stage = common.learn_stage(run, common.Problem(config, None), _design(plant), formula)
    run.release()
    assert float(stage["start_omega0"]) <= bound < 1.02 * float(stage["start_omega0"])
    assert float(stage["start_abscissa"]) < 0 < float(stage["configured_abscissa"])
    assert bool(stage["finite"]) and int(stage["steps"]) == 3
    kp = (float(stage["start_omega0"]) / 2) ** 2 * a  # eq. (19) at the omega0 it started from
    np.testing.assert_allclose(np.asarray(seen["start"].Kp), [kp], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(seen["start"].Kv), [TD * kp], rtol=1e-12)
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if line.startswith("note: ")]
    assert len(notes) == 1 and "omega0 = 20000 rad/s is unstable at tau = 0.05 s" in notes[0]
    finding = common.training_finding(common.optimizer_summary(stage), "step")
    assert finding.startswith(
        "The optimiser's start (eq. (19)'s Kp, Kv = 0.1 s x Kp) at omega0 = 20000 rad/s is "
    )
    assert "the largest stable omega0 found by bisection" in finding


def test_a_run_without_a_finite_loss_exits_3_and_its_report_says_so(tmp_path, monkeypatch,
                                                                    capsys):  # fmt: skip
    res = minimize(lambda p: jnp.sum(p["x"]) * jnp.nan, {"x": jnp.ones(1)}, **KW)
    learned = {"Kp": res.params["x"], "Kv": res.params["x"], "losses": res.losses,
               "best_loss": res.best_loss, "steps": res.steps, "stopped": res.stopped,
               "seconds": res.seconds, "finite": res.finite, "reason": res.reason,
               "rejected": res.skipped}  # fmt: skip
    summary = {"optimizer": common.optimizer_summary(learned)}
    finding = common.training_finding(summary["optimizer"], "step")
    assert "found no finite loss" in finding and "this run has no design (exit code 3)" in finding
    assert "learned" in finding and "->" not in finding  # no "loss nan -> inf", nothing learned
    monkeypatch.setattr(COMMANDS["optimize"], "run", lambda *a, **k: summary)
    assert cli.main(["optimize", "--out", str(tmp_path / "run")]) == cli.NO_FINITE_RESULT == 3
    err = capsys.readouterr().err
    assert "optimize: no finite loss, no design: the loss or its gradient at the start" in err
