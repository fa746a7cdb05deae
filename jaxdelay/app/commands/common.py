"""Pieces the commands share: the design problem of a configuration (its ``[objective]`` mapped to
the typed loss terms of :mod:`jaxdelay.design`), the controller of ``[controller]`` and ``[gains]``
(:meth:`Problem.controller`, the one place a command builds one), the learning and evaluation
stages, gain sets by name (each a controller of the configured kind), and the tables every
report has."""

from __future__ import annotations

import collections
import math
import time
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxdelay.app.config import (
    CONTROLLER_GAINS,
    Config,
    ConfigError,
    ControllerConfig,
    ObjectiveConfig,
)
from jaxdelay.app.report import delay_text
from jaxdelay.app.robot import Robot, build_robot, per_joint_values
from jaxdelay.app.run_directory import RunDir, log
from jaxdelay.control import (
    AbstractController,
    DelayedComputedTorque,
    DelayedPD,
    DelayedPID,
    GravityCompensation,
    GravitySource,
    eq19_gains,
)
from jaxdelay.design import (
    FTS_BANDWIDTH,
    AbscissaHinge,
    DelayMargin,
    DerivativeTime,
    DesignProblem,
    Effort,
    FTSMargin,
    Leaves,
    Theorem1Margin,
    Tracking,
    VoltageExcess,
    learn,
    parametrization_from_name,
)
from jaxdelay.design.sweep import bucket_size, delay_sweep
from jaxdelay.document import Table
from jaxdelay.io import DamagedFileError, read_npz
from jaxdelay.loop.linearization import linearize
from jaxdelay.optimize.adam import verify_checkpoint
from jaxdelay.paper.controllers import paper_pid
from jaxdelay.paper.model_stability_section import gains_table, gravity_term
from jaxdelay.paper.references import HORIZON, paper_reference
from jaxdelay.solver.memory import (
    MAX_FIXED_STEPS,
    fixed_step_estimate,
    fixed_step_grid,
    memory_limit,
    ring_size,
)
from jaxdelay.solver.memory import check_memory as check_solve_memory
from jaxdelay.stability import M2, SupNorm, spectral_abscissa, state_weight

#: per-joint metrics of :meth:`PDDesign.metrics` ((n,) each) and loop-wide ones (scalars)
PER_JOINT = ("tracking", "effort", "voltage")
LOOP_WIDE = ("abscissa", "theorem1_lambda_max", "theorem1_margin", "theorem1_horizon")
#: the names of the two gain sets every command compares: the baseline (eq. (19) for the PD,
#: KIND_FORMULA for the PID and computed torque, GIVEN for [gains]) and the learned one
FORMULA, LEARNED = "eq. (19)", "learned"
KIND_FORMULA, GIVEN = "formula", "given"

#: ``[objective]`` weight key -> its typed loss term (the one place where config names meet the
#: design layer; the config refuses any other key). Every term is in the problem, weight 0
#: where unused, so that the metrics (Theorem 1's alpha, beta) do not depend on the weights.
#: Each builder takes the section, the reference amplitudes ``(n,)`` and the voltage limit
#: (a number or ``(n,)``, ``objective.u_max`` resolved for the robot's joints).
TERMS = {
    "tracking": lambda o, amp, u_max: Tracking(amp, o.tracking),
    "effort": lambda o, amp, u_max: Effort(o.u_scale, o.effort),
    "voltage": lambda o, amp, u_max: VoltageExcess(u_max, o.voltage),
    "abscissa": lambda o, amp, u_max: AbscissaHinge(o.abscissa_target, o.abscissa, o.N),
    "theorem1": lambda o, amp, u_max: Theorem1Margin(o.alpha, o.beta, o.t_final, o.theorem1),
    "fts": lambda o, amp, u_max: FTSMargin(
        o.alpha,
        o.beta,
        o.fts_target,
        state_weight(jnp.asarray(amp), FTS_BANDWIDTH),
        o.fts,
        norm=SupNorm() if o.fts_norm == "sup" else M2(),
        sharpness=o.fts_sharpness or None,
    ),
    "delay_margin": lambda o, amp, u_max: DelayMargin(o.delay_margin_target, o.delay_margin),
}


def objective_terms(o: ObjectiveConfig, amplitude, u_max=None) -> tuple:
    """The loss terms of ``[objective]`` (see :data:`TERMS`); ``u_max``: the voltage limit
    resolved per joint (default ``o.u_max``, which must then be a number)."""
    if not any(getattr(o, name) > 0 for name in TERMS):
        raise ConfigError(
            f"config key 'objective': at least one of {['objective.' + t for t in TERMS]} must "
            "be > 0"
        )
    u_max = o.u_max if u_max is None else u_max
    amp = np.asarray(amplitude, float)
    return tuple(build(o, amp, u_max) for build in TERMS.values())


#: ``controller.kind`` -> the word the reports use for the law
KIND_WORDS = {
    "pd": "delayed PD on the motor voltages (eq. 18)",
    "pid": "delayed PID on the motor voltages (back-calculation anti-windup)",
    "computed_torque": "delayed computed torque (eqs. 17+20, exact model)",
}
#: ``controller.kind`` -> its short name in a table row
KIND_SHORT = {"pd": "delayed PD", "pid": "PID",
              "computed_torque": "delayed computed torque (eqs. 17+20)"}  # fmt: skip
#: ``controller.gravity`` -> :class:`~jaxdelay.control.GravitySource` (None: no gravity term)
GRAVITY = {
    "none": None,
    "reference": GravitySource.REFERENCE,
    "delayed": GravitySource.DELAYED_MEASUREMENT,
}


def gravity_source(kind: str, setting: str) -> GravitySource | None:
    """Where the ``kind`` law evaluates its gravity term under ``controller.gravity = setting``
    (``"default"``: none for the PD and PID, the delayed measurement for the computed torque,
    eq. 17); None: no gravity term."""
    if setting == "default":
        setting = "delayed" if kind == "computed_torque" else "none"
    return GRAVITY[setting]


def _pid_gains(c):
    return (c.Kp, c.Ki, c.Kv)


def _integral_gain(c):
    return c.Ki


#: the design variables of each kind for ``optimize.parametrization`` (module-level selectors,
#: so that a second run reuses the compiled step)
PARAMETRIZATION_OF = {
    ("pid", "derivative-time"): DerivativeTime(extra=_integral_gain),
    ("pid", "gains"): Leaves(_pid_gains),
}


@dataclass(frozen=True, eq=False)
class Problem:
    """A configuration with its robot built (and checked) before any output is written."""

    config: Config
    robot: Robot

    @classmethod
    def of(cls, config: Config) -> Problem:
        return cls(config, build_robot(config.robot))

    def reference(self, name: str):
        return paper_reference(name, self.robot.plant, self.robot.q0, self.robot.amplitude)

    def design(
        self, reference: str, t1=None, dt=None, max_delay=None, robust: bool = True
    ) -> DesignProblem:
        """The design problem of ``[problem]`` and ``[objective]`` on ``reference``: over the
        delay set of a robust ``[problem]`` (``tau = [lo, hi]`` or ``taus``, with its
        aggregation) unless ``robust=False``, which gives the problem at the one delay
        ``tau_max`` (the evaluations and critical delays read that one)."""
        p, o = self.config.problem, self.config.objective
        delays = p.delay_set() if robust else None
        return DesignProblem(
            self.robot.plant,
            self.reference(reference),
            p.tau_max if delays is None else delays,
            p.t1 if t1 is None else t1,
            p.dt if dt is None else dt,
            objective_terms(o, self.robot.amplitude, self.u_max()),
            N=o.N,
            max_delay=max_delay,
            aggregation=None if delays is None else p.aggregation_term(),
        )

    # -- the controller of [controller] and [gains] ------------------------------------------

    @property
    def kind(self) -> str:
        """``controller.kind``: ``"pd"``, ``"pid"`` or ``"computed_torque"``."""
        return self.config.controller.kind

    def u_max(self):
        """``objective.u_max`` for the robot's joints: a number, or ``(n,)`` [V]."""
        u = self.config.objective.u_max
        if isinstance(u, int | float):
            return float(u)
        return per_joint_values("objective.u_max", u, self.robot)

    def given_gains(self) -> dict[str, np.ndarray] | None:
        """``[gains]`` for the robot's joints (``{gain: (n,)}``), or None when none is given."""
        given = self.config.gains.given()
        if not given:
            return None
        return {k: per_joint_values(f"gains.{k}", v, self.robot) for k, v in given.items()}

    def controller(self, gains: dict | None = None, kind: str | None = None, at=None):
        """The configured law (``controller.kind``, or ``kind``) with ``gains`` ``{name: (n,)}``
        (its :data:`~jaxdelay.app.config.CONTROLLER_GAINS`), by default the library's formula
        gains at ``at`` (``problem.omega0`` for the PD, ``controller.bandwidth`` for the PID
        and the computed torque: :func:`jaxdelay.control.eq19_gains` at ``q0`` with Kv clipped
        at 0, :func:`jaxdelay.paper.controllers.paper_pid`,
        :meth:`jaxdelay.control.DelayedComputedTorque.critically_damped`), its gravity term
        from ``controller.gravity`` (the robot's own plant as the controller's model) and, with
        ``controller.saturate``, the voltage limit ``objective.u_max``."""
        kind = self.kind if kind is None else kind
        cc, plant = self.config.controller, self.robot.plant
        source = gravity_source(kind, cc.gravity)
        u_max = self.u_max() if cc.saturate else None
        if gains is None:
            gains = self._formula(kind, at)
        g = {k: jnp.asarray(gains[k], float) for k in CONTROLLER_GAINS[kind]}
        if kind == "computed_torque":
            return DelayedComputedTorque(
                plant, g["Kp"], g["Kv"], u_max, gravity=source is not None,
                gravity_source=source or GravitySource.DELAYED_MEASUREMENT,
            )  # fmt: skip
        comp = None if source is None else GravityCompensation(plant, source)
        if kind == "pid":
            return DelayedPID(g["Kp"], g["Ki"], g["Kv"], u_max, gravity=comp)
        return DelayedPD(g["Kp"], g["Kv"], u_max, gravity=comp)

    def _formula(self, kind: str, at=None) -> dict:
        plant = self.robot.plant
        if kind == "pd":
            H = plant.chain.inertia_matrix(self.robot.q0)
            omega0 = self.config.problem.omega0 if at is None else at
            Kp, Kv = eq19_gains(jnp.diag(H), plant.motors, omega0)
            return {"Kp": Kp, "Kv": Kv}
        lam = self.config.controller.bandwidth if at is None else at
        if kind == "pid":
            pid = paper_pid(plant, lam)
            return {"Kp": pid.Kp, "Ki": pid.Ki, "Kv": pid.Kv}
        ct = DelayedComputedTorque.critically_damped(plant, lam)
        return {"Kp": ct.Kp, "Kv": ct.Kv}

    def formula_gains(self, at=None):
        """The configured law with its formula gains (for the PD: eq. (19) at ``q0``, H_ii of
        the robot there, ``problem.omega0``; Kv clipped at 0); ``at``: another omega0 or
        bandwidth."""
        return self.controller(at=at)

    def baseline(self):
        """The gains every command starts from and compares with: ``[gains]`` when given, else
        the formula's."""
        return self.controller(self.given_gains())

    @property
    def baseline_name(self) -> str:
        """The baseline gain set's name: ``"given"`` ([gains]), ``"eq. (19)"`` (the PD's
        formula) or ``"formula"`` (the PID's and computed torque's)."""
        if self.config.gains.given():
            return GIVEN
        return FORMULA if self.kind == "pd" else KIND_FORMULA

    def start_gains(self, baseline):
        """The optimiser's start: the given gains as they are; the formula's with
        Kv = td_init Kp for the PD and PID (their formula Kv is 0, and the design variables
        are logarithms), as it is for the computed torque (Kv = 2 lambda > 0)."""
        if self.config.gains.given() or self.kind == "computed_torque":
            return baseline
        return eqx.tree_at(lambda c: c.Kv, baseline, self.config.optimize.td_init * baseline.Kp)

    def parametrization(self):
        """The design variables of ``optimize.parametrization`` for this kind (the PID's
        include Ki)."""
        name = self.config.optimize.parametrization
        special = PARAMETRIZATION_OF.get((self.kind, name))
        return parametrization_from_name(name) if special is None else special

    def from_stage(self, stage) -> AbstractController:
        """The configured law with the gains of a stage (``{"Kp", "Kv"[, "Ki"]}``)."""
        return self.controller({k: np.asarray(stage[k]) for k in CONTROLLER_GAINS[self.kind]})

    def check_start(self) -> None:
        """Refuse, before a run directory is made, given gains the optimiser cannot start from
        (it moves the logarithms of the gains, so each must be > 0)."""
        given = self.given_gains()
        for k, v in (given or {}).items():
            if not np.all(v > 0):
                raise ConfigError(
                    f"config key 'gains.{k}': the optimiser starts from the given gains and "
                    f"works on their logarithms, so each must be > 0; got {v.tolist()}"
                )

    def controller_text(self, ctrl=None, kind: str | None = None) -> str:
        """The analysed or designed law in words, from the controller itself: its kind, its
        gravity term, its saturation and where its gains come from (``ctrl``: default the
        baseline; ``kind``: its kind, default ``controller.kind``)."""
        kind = self.kind if kind is None else kind
        ctrl = self.baseline() if ctrl is None else ctrl
        cc = self.config.controller
        if self.config.gains.given() and kind == self.kind:
            origin = "gains from [gains]"
        elif kind == "pd":
            origin = f"formula gains eq. (19) at omega0 = {self.config.problem.omega0:g} rad/s"
        elif kind == "pid":
            origin = (f"formula gains Kp = {cc.bandwidth:g} N_v C_E, Ki = {cc.bandwidth:g} Kp / 4,"
                      " Kv = 0")  # fmt: skip
        else:
            origin = (f"formula gains Kp = {cc.bandwidth:g}^2 1/s^2, Kv = 2 x {cc.bandwidth:g} "
                      "1/s")  # fmt: skip
        u = getattr(ctrl, "u_max", None)
        sat = (
            "voltages not saturated"
            if u is None
            else "voltages clipped at u_max = ["
            + ", ".join(f"{float(x):.4g}" for x in np.asarray(u).ravel())
            + "] V"
        )
        gravity = gravity_term(ctrl).removesuffix("; its integrator")
        gravity = gravity.removesuffix(" and its integrator")  # (the equilibrium notes' words)
        return f"{KIND_WORDS[kind]}; {gravity}; {sat}; {origin}"

    def controller_label(self, ctrl, kind: str) -> str:
        """A short row label of the ``kind`` law ``ctrl`` (its gains' origin, gravity term and
        saturation), e.g. ``"PID, given gains, gravity at the reference"``."""
        cc = self.config.controller
        if self.config.gains.given() and kind == self.kind:
            origin = "given gains"
        elif kind == "pd":
            origin = "eq. (19) gains"
        else:
            origin = f"{cc.bandwidth:g} rad/s bandwidth"
        source = (
            (ctrl.gravity_source if ctrl.gravity else None)
            if isinstance(ctrl, DelayedComputedTorque)
            else getattr(getattr(ctrl, "gravity", None), "source", None)
        )
        where = {
            None: "no gravity term",
            GravitySource.REFERENCE: "gravity at the reference",
            GravitySource.DELAYED_MEASUREMENT: "gravity at the delayed measurement",
        }
        sat = ", saturated at u_max" if getattr(ctrl, "u_max", None) is not None else ""
        return f"{KIND_SHORT[kind]}, {origin}, {where[source]}{sat}"


def _simulations(config: Config, command: str) -> list[tuple]:
    """The fixed-step simulations ``command`` runs, the largest batch of each:
    ``(what, keys, t1, t1 key, dt, dt key, max_delay, batch, reverse mode)``."""
    p, s, c = config.problem, config.sweep, config.compare
    devices = len(jax.devices())
    # a robust design simulates every delay of its set at once (one vmapped batch)
    n_set = (p.n_delays if isinstance(p.tau, tuple) else len(p.taus)) if p.robust else 1

    def per_device(size):  # the sweeps pad a batch to a power of two and split it over devices
        return bucket_size(size, devices) // devices

    train = ("problem.t1", p.t1, "problem.dt", p.dt)
    if command == "optimize":
        return [
            ("training simulation", ["problem.tau"], *train, p.tau_max, n_set, True),
            ("evaluation", ["problem.tau"], "problem.t1", p.t1, "problem.eval_dt", p.eval_dt,
             p.tau_max, max(2, n_set), False),
        ]  # fmt: skip
    if command == "compare":
        delay = max(p.tau_max, c.sweep_tau_max)
        sims = [
            ("training simulation", ["problem.tau", "compare.sweep_tau_max"], *train, delay,
             n_set, True),
            ("delay sweep", ["compare.sweep_num", "compare.sweep_tau_max"], *train, delay,
             per_device(c.sweep_num), False),
        ]  # fmt: skip
        for ref in c.references:
            horizon = f"the {ref!r} horizon"
            sims.append((f"evaluation on {ref!r}", ["compare.references", "problem.tau"], horizon,
                         HORIZON[ref], "problem.eval_dt", p.eval_dt, p.tau_max, 2,
                         False))  # fmt: skip
        return sims
    if command == "sweep":
        sweep = ("sweep.t1", s.t1, "sweep.dt", s.dt, max(s.tau_max, p.tau_max))
        sims = [("delay sweep", ["sweep.chunk", "sweep.tau_max"], *sweep,
                 per_device(min(s.chunk, s.num)), False)]  # fmt: skip
        if s.reoptimize:
            sims.append(("re-optimisation", ["sweep.reoptimize", "sweep.tau_max"], *sweep,
                         per_device(s.reoptimize), True))  # fmt: skip
        return sims
    return []


def check_memory(problem: Problem, command: str) -> None:
    """Refuse, before the run directory is made, a run whose step count overflows or whose largest
    simulation would not fit in memory (:mod:`jaxdelay.solver.memory`: the bound and how to set
    it), naming the config keys and the estimate. The library checks each solve too, but only
    one at a time: the batches of a vmapped sweep are counted here."""
    one_delay_only(problem.config, command)
    memory_limit()  # a malformed JAXDELAY_MEMORY_LIMIT is reported as itself
    nj = problem.robot.n
    # the loop state: the plant's 2n, and the PID's integrators (the PD and CT have no state)
    ny = 2 * nj + (nj if problem.kind == "pid" else 0)
    for what, keys, t1_key, t1, dt_key, dt, delay, batch, reverse in _simulations(
        problem.config, command
    ):
        n_steps, h = fixed_step_grid(0.0, t1, dt)
        if n_steps > MAX_FIXED_STEPS:
            raise ConfigError(
                f"config key {dt_key!r}: {dt:g} s gives {n_steps} steps over {t1_key} = {t1:g} s; "
                f"at most {MAX_FIXED_STEPS} steps fit the solver's int32 step index"
            )
        # words per saved time beyond the solver's, checked against XLA's memory analysis of
        # the paper robot's programs at 1e6 and 4e6 steps: an evaluation keeps the Simulation
        # and the metrics' per-joint series (69 words per time in all, estimate 71); training
        # fuses them away (33 words per step, estimate 42 with the reverse-mode checkpoints)
        per_point = 0 if reverse else ny + 8 * nj
        m = ring_size(delay, t1, h)
        estimate = fixed_step_estimate(
            ny, n_steps, m, batch=batch, reverse=reverse, per_point=per_point
        )
        names = ", ".join(repr(k) for k in dict.fromkeys([t1_key, dt_key, *keys]) if "." in k)
        mode = ", reverse mode" if reverse else ""
        try:
            check_solve_memory(
                estimate,
                f"the {what} ({n_steps} steps of {h:g} s over {t1:g} s, state size {ny}{mode})",
            )
        except ValueError as e:
            raise ConfigError(f"config keys {names}: {e}") from None


#: the commands that design over a set of delays (``problem.tau = [lo, hi]`` or ``problem.taus``)
ROBUST_COMMANDS = ("optimize", "compare")


def one_delay_only(config: Config, command: str) -> None:
    """Refuse a robust ``[problem]`` (a delay range or set) for a command that analyses one
    delay (``sweep``, ``stability``), naming the key."""
    p = config.problem
    if p.robust and command not in ROBUST_COMMANDS:
        key = "problem.taus" if p.taus else "problem.tau"
        raise ConfigError(
            f"config key '{key}': `jaxdelay {command}` analyses one delay; a range or set of "
            f"delays ({p.tau_text()}) is for {' and '.join(ROBUST_COMMANDS)}; give problem.tau "
            "as a number"
        )


def robust_stage(run: RunDir, problem: Problem, reference: str, sets: dict) -> dict | None:
    """A robust design's evaluation (a stage; None for one delay): each gain set's tracking at
    every delay of the set on ``reference`` at ``problem.eval_dt`` (``{name}/tracking``,
    ``(n_delays, n)``) and its exact certificate on ``[0, hi]``
    (:meth:`jaxdelay.design.DesignProblem.certificate`: stable at tau = 0 and critical delay
    >= hi, from the crossing frequencies)."""
    p = problem.config.problem
    if not p.robust:
        return None

    def compute():
        design = problem.design(reference, dt=p.eval_dt)
        out = {"taus": np.asarray(design.delays.taus), "weights": np.asarray(design.delays.weights)}
        for name, c in sets.items():
            m = design.metrics(c, p.eval_dt)
            cert = design.certificate(c)
            out[f"{name}/tracking"] = np.asarray(m.tracking)
            out[f"{name}/failed"] = np.asarray(m.failed)
            out[f"{name}/critical_delay"] = np.asarray(cert.critical_delay)
            out[f"{name}/crossing_frequency"] = np.asarray(cert.crossing_frequency)
            out[f"{name}/stable_at_zero"] = np.asarray(cert.stable_at_zero)
            out[f"{name}/holds"] = np.asarray(cert.holds)
        return out

    return run.stage("robust", compute)


def robust_summary(stage: dict | None, names, hi: float) -> dict | None:
    """metrics.json's ``robust``: per gain set the certificate and the tracking over the set
    (mean over joints at each delay; its worst case, where, and the weighted mean)."""
    if stage is None:
        return None
    taus, w = np.asarray(stage["taus"]), np.asarray(stage["weights"])
    out = {"taus": taus.tolist(), "weights": w.tolist(), "hi": hi}
    for s in names:
        per = np.asarray(stage[f"{s}/tracking"], float).mean(axis=1)
        worst = int(np.nanargmax(per)) if np.isfinite(per).any() else 0
        out[s] = {
            "certificate_holds": bool(stage[f"{s}/holds"]),
            "stable_at_zero": bool(stage[f"{s}/stable_at_zero"]),
            "critical_delay": float(stage[f"{s}/critical_delay"]),
            "crossing_frequency": float(stage[f"{s}/crossing_frequency"]),
            "tracking_per_delay": per.tolist(),
            "tracking_worst": float(per[worst]),
            "tau_worst": float(taus[worst]),
            "tracking_weighted_mean": float(np.sum(w * per)),
            "failed_delays": taus[np.asarray(stage[f"{s}/failed"], bool)].tolist(),
        }
    return out


def robust_table(summary: dict, what: str) -> Table:
    """The certificate and the worst-case tracking of each gain set over the delay set."""
    hi = summary["hi"]
    rows = []
    for s, r in summary.items():
        if not isinstance(r, dict):
            continue
        rows.append([s, "yes" if r["certificate_holds"] else "no", r["critical_delay"],
                     r["tracking_worst"], r["tau_worst"], r["tracking_weighted_mean"]])  # fmt: skip
    return Table(
        f"Robust design over {what}: the certificate (asymptotically stable for every tau in "
        f"[0, {hi:g}] s: stable at tau = 0 and critical delay tau_c >= {hi:g} s, exact from the "
        "crossing frequencies) and the mean normalised ISE over the delays (worst case, where, "
        "weighted mean)",
        ["gains", "certified", "critical_delay", "tracking_worst", "tau_worst",
         "tracking_mean"],
        rows,
    )  # fmt: skip


def robust_finding(summary: dict, what: str) -> str:
    """The certificate and worst-case tracking of each gain set in a sentence."""
    hi = summary["hi"]
    parts = []
    for s, r in summary.items():
        if not isinstance(r, dict):
            continue
        verdict = "certified" if r["certificate_holds"] else "not certified"
        parts.append(
            f"{s}: {verdict} on [0, {hi:g}] s (critical delay {delay_text(r['critical_delay'])}),"
            f" worst-case ISE {r['tracking_worst']:.4g} at tau = {r['tau_worst']:.4g} s"
        )
    return f"Robust design over {what}: " + "; ".join(parts) + "."


#: the search for a stable start: omega0 divided by SEARCH_FACTOR up to SEARCH_TRIES times (down
#: to 1/4096 of the configured one) until the loop is stable, then bisection on log omega0 until
#: the bracket [stable, unstable] is narrower than BISECTION_RATIO: about 9 abscissas in all
SEARCH_FACTOR, SEARCH_TRIES, BISECTION_RATIO = 4.0, 6, 1.02


@dataclass(frozen=True, eq=False)
class SafeStart:
    """The optimiser's start (:func:`safe_start`).

    Attributes:
        gains: the start controller.  omega0: its omega0 [rad/s].  abscissa: its loop's
            spectral abscissa at the design delay [1/s] (< 0).
        configured_omega0, configured_abscissa: the same for the configured omega0.
        unstable_omega0: the smallest omega0 found unstable (the bisection's upper end; ``inf``
            when the configured start is stable).
        abscissas: how many abscissas the check computed.  note: a sentence when the start was
            moved, else ``""``.
    """

    gains: object
    omega0: float
    abscissa: float
    configured_omega0: float
    configured_abscissa: float
    unstable_omega0: float
    abscissas: int
    note: str


@eqx.filter_jit
def _loop_abscissa(loop, tau, N: int):
    # module level: every omega0 of the search (and a second run) reuses the compiled program
    trace_counts["start_abscissa"] += 1
    lin = linearize(loop, warn=False)
    return spectral_abscissa(lin.A0, lin.A1, tau, N=N)


def safe_start(
    design: DesignProblem,
    start_at,
    omega0: float,
    what: str,
    abscissa_of=None,
    *,
    key: str = "problem.omega0",
    symbol: str = "omega0",
) -> SafeStart:
    """A start whose linearised loop is stable at ``design.tau``: ``start_at(omega0)`` if its
    spectral abscissa (Chebyshev degree ``design.N``) is < 0, else ``start_at(w)`` at the largest
    stable ``w`` found by bisection below ``omega0``, with a note saying so (``what`` names the
    start in it). A NaN abscissa (no root converged) counts as unstable. A
    :class:`~jaxdelay.app.config.ConfigError` with advice when no omega0 down to
    ``omega0 / 4096`` is stable. ``abscissa_of(controller) -> float``: how to compute the
    abscissa (default: the linearised loop of ``design`` alone, one compiled program).
    ``key``, ``symbol``: the config key and the name of the scaled parameter in the messages
    (``controller.bandwidth``, ``bandwidth`` for the PID and computed-torque formulas)."""
    tau = float(design.tau)
    count = 0
    if abscissa_of is None:
        abscissa_of = lambda c: _loop_abscissa(design.loop(c), design.tau, design.N)  # noqa: E731

    def abscissa(w: float) -> float:
        nonlocal count
        count += 1
        return float(abscissa_of(start_at(w)))

    s0 = abscissa(omega0)
    if s0 < 0:
        return SafeStart(start_at(omega0), omega0, s0, omega0, s0, math.inf, count, "")
    unstable = (
        f"{what} at {symbol} = {omega0:g} rad/s is unstable at tau = {tau:g} s (spectral "
        f"abscissa {s0:+.3g} 1/s at N = {design.N})"
    )
    hi, lo = omega0, None
    for _ in range(SEARCH_TRIES):
        w = hi / SEARCH_FACTOR
        s = abscissa(w)
        if s < 0:
            lo, s_lo = w, s
            break
        hi = w
    if lo is None:
        raise ConfigError(
            f"config key '{key}': {unstable}, and so is every {symbol} tried down to "
            f"{hi:.3g} rad/s: the loop cannot be stabilised by lowering the gains; check "
            "problem.tau, the [robot] and its motors"
        )
    while hi / lo > BISECTION_RATIO:
        mid = math.sqrt(lo * hi)
        s = abscissa(mid)
        if s < 0:
            lo, s_lo = mid, s
        else:
            hi = mid
    note = (
        f"{unstable}; starting from {symbol} = {lo:.4g} rad/s instead, the largest stable "
        f"{symbol} found by bisection (abscissa {s_lo:+.3g} 1/s; {hi:.4g} rad/s is unstable). "
        f"Set {key} to choose the start."
    )
    return SafeStart(start_at(lo), lo, s_lo, omega0, s0, hi, count, note)


def given_start(design: DesignProblem, gains, what: str, abscissa_of=None) -> SafeStart:
    """The given gains as the start, after checking that their loop is stable at
    ``design.tau``; a :class:`~jaxdelay.app.config.ConfigError` with advice if it is not (the
    optimiser cannot start from an unstable loop: its loss is not finite)."""
    if abscissa_of is None:
        abscissa_of = lambda c: _loop_abscissa(design.loop(c), design.tau, design.N)  # noqa: E731
    s0 = float(abscissa_of(gains))
    if not s0 < 0:
        raise ConfigError(
            f"config key 'gains': {what} is unstable at tau = {float(design.tau):g} s (spectral "
            f"abscissa {s0:+.3g} 1/s at N = {design.N}); give gains that are stable at "
            "problem.tau (`jaxdelay stability` analyses them), or leave [gains] out to start "
            "from the formula gains"
        )
    return SafeStart(gains, math.nan, s0, math.nan, s0, math.inf, 1, "")


def learn_stage(
    run: RunDir, problem: Problem, design: DesignProblem, formula: DelayedPD, evaluation=None
) -> dict:
    """The optimisation stage: learned gains, loss history, wall time, why it stopped and the
    start (:func:`safe_start`: moved to a stable omega0 if the configured one is unstable)
    (resumable).

    ``evaluation``: ``(design, dt)`` of an :func:`evaluate` the command runs later on the
    training reference at the same delay and Chebyshev degree: the start's abscissa is read
    from that compiled program (which the command compiles anyway) instead of compiling one of
    its own; each check then costs one evaluation run."""
    o, kind = problem.config.optimize, problem.config.controller.kind
    given = bool(problem.config.gains.given())
    if kind == "pd":
        omega0, key, symbol = problem.config.problem.omega0, "problem.omega0", "omega0"
        what = f"the optimiser's start (eq. (19)'s Kp, Kv = {o.td_init:g} s x Kp)"
    else:
        omega0, key, symbol = problem.config.controller.bandwidth, "controller.bandwidth", (
            "bandwidth")  # fmt: skip
        what = (
            f"the optimiser's start (the PID formula's Kp and Ki, Kv = {o.td_init:g} s x Kp)"
            if kind == "pid"
            else "the optimiser's start (the computed-torque formula, Kp = bandwidth^2, "
            "Kv = 2 bandwidth)"
        )
    if given:
        what = "the optimiser's start (the gains of [gains])"
    abscissa_of = None
    if evaluation is not None:
        ev_design, ev_dt = evaluation
        if float(ev_design.tau) != float(design.tau) or ev_design.N != design.N:
            raise ValueError("learn_stage: the evaluation is at another delay or degree")

        def abscissa_of(c):
            metrics = _metrics_of_sets(ev_design, stack({FORMULA: c, LEARNED: c}), ev_dt)
            return metrics["abscissa"][0]

    def start_at(w):
        if given or w == omega0:  # the configured start itself
            return problem.start_gains(formula)
        if kind == "pd":  # eq. (19)'s Kp scales as omega0^2
            scale = (w / omega0) ** 2
            return problem.start_gains(eqx.tree_at(lambda c: c.Kp, formula, formula.Kp * scale))
        return problem.start_gains(problem.formula_gains(at=w))

    def compute():
        checkpoint = run.path / "optimizer.ckpt"
        if checkpoint.exists():  # a damaged one is refused before the start is checked
            verify_checkpoint(checkpoint)
        if given:  # the user's gains are not moved: refused with advice when unstable
            start = given_start(design, start_at(omega0), what, abscissa_of)
        else:
            start = safe_start(design, start_at, omega0, what, abscissa_of, key=key,
                               symbol=symbol)  # fmt: skip
        if start.note:
            log(f"note: {start.note}")
        names = ", ".join(CONTROLLER_GAINS.get(kind, ("Kp", "Kv")))
        log(f"optimising {names} at tau = {float(design.tau)} s (adam, {o.steps} steps max)")
        res = learn(
            design,
            start.gains,
            problem.parametrization(),
            learning_rate=o.learning_rate,
            b1=o.b1,
            max_steps=o.steps,
            patience=o.patience,
            rtol=o.rtol,
            clip_norm=o.clip_norm,
            checkpoint=checkpoint,
            checkpoint_every=o.checkpoint_every,
            progress=True,
        )
        return {
            **{k: getattr(res.params, k) for k in CONTROLLER_GAINS.get(kind, ("Kp", "Kv"))},
            "losses": res.losses,
            "best_loss": res.best_loss,
            "steps": res.steps,
            "stopped": res.stopped,
            "seconds": res.seconds,  # summed over the sessions of a resumed run
            "finite": res.finite,  # false: no loss was finite, the "learned" gains are the start
            "reason": res.reason,
            "rejected": res.skipped,  # steps rejected for a non-finite loss (retried, halved)
            "start_omega0": start.omega0,
            "start_abscissa": start.abscissa,
            "configured_abscissa": start.configured_abscissa,
            "start_note": start.note,
        }

    return run.stage("optimize", compute)


def gains_of(stage) -> DelayedPD:
    """The delayed PD of a stage's ``Kp``, ``Kv`` (:meth:`Problem.from_stage`: any kind)."""
    return DelayedPD(jnp.asarray(stage["Kp"]), jnp.asarray(stage["Kv"]))


def stack(gain_sets: dict[str, DelayedPD]) -> DelayedPD:
    """One controller whose leaves have a leading axis over the gain sets (for vmap)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *gain_sets.values())


def by_name(batched: dict, names) -> dict[str, dict]:
    """Arrays batched over gain sets (leading axis) -> ``{name: {key: array}}``."""
    return {s: {k: np.asarray(v[i]) for k, v in batched.items()} for i, s in enumerate(names)}


def flatten_by_name(by_set: dict[str, dict], prefix: str = "") -> dict:
    """``{name: {key: array}}`` -> ``{"prefix/name/key": array}`` (for arrays.npz)."""
    return {f"{prefix}{s}/{k}": v for s, m in by_set.items() for k, v in m.items()}


def unflatten_by_name(flat: dict, names, prefix: str = "") -> dict[str, dict]:
    """Inverse of :func:`flatten_by_name` (a stage file holds the flat form)."""
    out = {s: {} for s in names}
    for key, v in flat.items():
        s, _, k = key.removeprefix(prefix).rpartition("/")
        out[s][k] = v
    return out


#: how often each jitted function of this module was traced (a repeated call must not retrace)
trace_counts: collections.Counter = collections.Counter()


@eqx.filter_jit
def _metrics_of_sets(design: DesignProblem, controllers: DelayedPD, dt: float) -> dict:
    # module level: a second call with the same shapes reuses the compiled function
    trace_counts["evaluate"] += 1
    return jax.vmap(lambda c: design.metrics(c, dt, trajectory=True).to_dict())(controllers)


def evaluate(design: DesignProblem, gain_sets: dict[str, DelayedPD], dt: float) -> dict:
    """Every metric of each gain set (vmapped), with the joint trajectories, flat by name."""
    return flatten_by_name(by_name(_metrics_of_sets(design, stack(gain_sets), dt), gain_sets))


def gain_leaves(c) -> dict:
    """``{"Kp"[, "Ki"], "Kv"}`` arrays of a PD, PID or computed-torque controller."""
    return {k: getattr(c, k) for k in ("Kp", "Ki", "Kv") if hasattr(c, k)}


def json_gains(c) -> dict:
    """The gains of a PD, PID or computed-torque controller (``Kp``[, ``Ki``], ``Kv``)."""
    return {k: np.asarray(getattr(c, k), float).tolist() for k in ("Kp", "Ki", "Kv")
            if hasattr(c, k)}  # fmt: skip


def optimizer_summary(learned: dict) -> dict:
    """metrics.json's ``optimizer``: steps, why it stopped, losses, whether any was finite, the
    steps rejected for a non-finite loss and the start (its omega0, abscissa, and the note when
    it was moved to a stable omega0). A stage of an older jaxdelay lacks the last ones."""
    get = lambda k, default: learned[k] if k in learned else default  # noqa: E731
    best = float(learned["best_loss"])
    return {
        "steps": int(learned["steps"]),
        "stopped": str(learned["stopped"]),
        "reason": str(get("reason", "")),
        "seconds": float(learned["seconds"]),
        "initial_loss": float(learned["losses"][0]),
        "best_loss": best,
        "finite": bool(get("finite", np.isfinite(best))),
        "rejected_steps": int(get("rejected", 0)),
        "start": {
            "omega0": float(get("start_omega0", np.nan)),
            "abscissa": float(get("start_abscissa", np.nan)),
            "configured_abscissa": float(get("configured_abscissa", np.nan)),
            "note": str(get("start_note", "")),
        },
    }


def training_finding(opt: dict, reference: str) -> str:
    """The optimisation in sentences: the start when it was moved, then the training; a run
    without a finite loss says that it has no design."""
    note = opt.get("start", {}).get("note", "")
    moved = f"{note[:1].upper()}{note[1:]} " if note else ""
    if not opt.get("finite", True):
        return moved + (
            f"Training on '{reference}' found no finite loss in {opt['steps']} adam steps: "
            f"{opt.get('reason') or opt['stopped']}. The gains labelled '{LEARNED}' are the start "
            "gains, unchanged: this run has no design (exit code 3)."
        )
    why = f": {opt['reason']}" if opt["stopped"] == "non_finite" and opt.get("reason") else ""
    rejected = opt.get("rejected_steps", 0)
    retried = (
        f"; {rejected} step{'s' if rejected > 1 else ''} with a non-finite loss "
        f"{'were' if rejected > 1 else 'was'} rejected and retried at half the length"
        if rejected
        else ""
    )
    return moved + (
        f"Training on '{reference}': loss {opt['initial_loss']:.4g} -> {opt['best_loss']:.4g} "
        f"in {opt['steps']} adam steps ({opt['stopped']}{why}, {opt['seconds']:.1f} s"
        f"{retried})."
    )


def step_check(config: Config, design: DesignProblem, metrics: dict | None, reference: str) -> str:
    """A sentence comparing the training loss (step ``dt``) with the evaluation (``eval_dt``)."""
    o, p = config.objective, config.problem
    only_tracking = all(getattr(o, t) == 0 for t in TERMS if t != "tracking")
    if metrics is None or not only_tracking or HORIZON.get(reference) != design.t1:
        return ""
    ev = float(np.mean(metrics["tracking"])) * o.tracking
    return (
        f" Re-evaluated at dt = {p.eval_dt} s instead of {p.dt} s, the learned gains' loss "
        f"is {ev:.4g}."
    )


def per_joint_table(caption, metrics_by_set: dict, joint_names) -> Table:
    cols = ["metric", "gains", *joint_names, "mean"]
    rows = []
    for m in PER_JOINT:
        for s, values in metrics_by_set.items():
            v = np.asarray(values[m], float)
            rows.append([m, s, *[float(x) for x in v], float(v.mean())])
    return Table(caption, cols, rows)


def loop_table(
    by_set: dict, robot: Robot | None = None, critical: dict | None = None, tau=None
) -> Table:
    """Each gain set's loop-wide metrics; with ``robot``, the caption says what was linearised
    and where (the robot, the controller of each row, its equilibrium near q0). ``critical``
    ``{set: tau_c [s]}`` and the design delay ``tau``: the critical delay and the delay margin
    ``tau_c / tau - 1`` beside the abscissa."""
    q0 = "" if robot is None else ", ".join(f"{x:.4g}" for x in np.asarray(robot.q0, float))
    where = (
        ""
        if robot is None
        else f" of {robot.name} under each row's gains, at the loop's equilibrium near "
        f"q0 = [{q0}] (the reference at t = 0)"
    )
    if critical is None:
        return Table(
            f"Loop-wide stability of the linearised loop{where} (spectral abscissa [1/s], "
            "Theorem 1)",
            ["gains", *LOOP_WIDE],
            [[s, *[float(m[k]) for k in LOOP_WIDE]] for s, m in by_set.items()],
        )
    rows = []
    for s, m in by_set.items():
        tc = float(critical[s])
        margin = tc / float(tau) - 1.0 if tau else math.inf
        rows.append([s, float(m["abscissa"]), tc, margin,
                     *[float(m[k]) for k in LOOP_WIDE if k != "abscissa"]])  # fmt: skip
    return Table(
        f"Loop-wide stability of the linearised loop{where} (spectral abscissa [1/s] at tau = "
        f"{float(tau):g} s, critical delay tau_c [s], delay margin tau_c / tau - 1, Theorem 1)",
        ["gains", "abscissa", "critical_delay", "delay_margin",
         *[k for k in LOOP_WIDE if k != "abscissa"]],
        rows,
    )  # fmt: skip


def margin_finding(critical: dict, metrics: dict, tau: float, config: Config) -> str:
    """The delay margin of each gain set in a sentence, with what the objective asked for."""
    o = config.objective
    parts = []
    for s, tc in critical.items():
        tc = float(tc)
        margin = f"margin {tc / tau - 1:+.3g}" if tau > 0 and math.isfinite(tc) else "no margin"
        if math.isinf(tc):
            margin = "stable at every delay"
        elif tc == 0:
            margin = "unstable without delay"
        parts.append(f"{s}: abscissa {float(metrics[s]['abscissa']):.4g} 1/s, critical delay "
                     f"{tc:.4g} s ({margin})")  # fmt: skip
    asked = (
        f"objective.delay_margin = {o.delay_margin:g} asks for tau_c >= (1 + "
        f"{o.delay_margin_target:g}) tau = {(1 + o.delay_margin_target) * tau:.4g} s"
        if o.delay_margin > 0
        else "the objective has no delay-margin term (objective.delay_margin = 0)"
    )
    return f"Delay margin at tau = {tau:g} s: " + "; ".join(parts) + f"; {asked}."


def learned_from(path: str, n: int, problem: Problem | None = None):
    """The learned gains of a finished ``optimize`` or ``compare`` run directory (of n joints):
    a delayed PD, or with ``problem`` its configured law, after checking that the run learned
    that kind (``controller.kind`` of its ``config.toml``)."""
    f = Path(path) / "stages" / "optimize.npz"
    if not f.is_file():
        raise ConfigError(
            f"sweep.learned: {path!r} is not a finished `jaxdelay optimize` run directory (no {f})"
        )
    try:  # an older jaxdelay's file has no SHA-256: its zip CRCs are all that can be checked
        stage = read_npz(f, require_checksum=False)
    except DamagedFileError as e:
        raise DamagedFileError(
            f"sweep.learned: stage file {e}; rerun that optimize run (with --restart)"
        ) from None
    kp = np.asarray(stage["Kp"])
    if kp.shape != (n,):
        raise ConfigError(
            f"sweep.learned: the gains in {str(f)!r} are for {kp.shape[0]} joints; this "
            f"robot has {n} (a run of another robot?)"
        )
    if problem is None:
        return gains_of(stage)
    theirs, mine = _run_controller(Path(path)), problem.config.controller
    for key in ("kind", "gravity", "saturate"):  # the law the gains belong to
        if theirs.get(key, getattr(ControllerConfig(), key)) != getattr(mine, key):
            raise ConfigError(
                f"sweep.learned: {path!r} learned its gains with controller.{key} = "
                f"{theirs.get(key, getattr(ControllerConfig(), key))!r}; this run has "
                f"controller.{key} = {getattr(mine, key)!r}"
            )
    return problem.from_stage(stage)


def _run_controller(path: Path) -> dict:
    """``[controller]`` of a run directory's ``config.toml`` (empty before the section existed,
    or without the file: the defaults)."""
    import tomllib

    try:
        data = tomllib.loads((path / "config.toml").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    section = data.get("controller", {})
    return section if isinstance(section, dict) else {}


def chunked_sweep(run: RunDir, design, controller, taus, chunk: int, name: str) -> dict:
    """:func:`jaxdelay.sweep.delay_sweep` in chunks of ``chunk`` delays, each a stage."""
    parts = []
    n_chunks = -(-len(taus) // chunk)
    for c in range(n_chunks):
        sl = taus[c * chunk : (c + 1) * chunk]

        def compute(sl=sl, c=c):
            t = time.perf_counter()
            r = delay_sweep(design, controller, sl)
            out = {"tau": r.tau, **r.metrics.to_dict()}
            log(
                f"  sweep {name}: chunk {c + 1}/{n_chunks} ({len(sl)} delays, "
                f"{time.perf_counter() - t:.1f} s)"
            )
            return out

        parts.append(run.stage(f"sweep_{name}_{c:03d}", compute))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def slug(s: str) -> str:
    """``"eq. (19)"`` -> ``"eq_19"``: a file-name-safe label."""
    return "_".join("".join(ch if ch.isalnum() else " " for ch in s).split())


def sweep_summary(taus, sw: dict, tau_c: float) -> dict:
    """Summary of one gain set's sweep. The tracking range is taken over the delays whose
    simulation finished only (a failed one has no meaningful error); the failed ones are counted
    and listed. Stability figures (linearised loop, no simulation) skip non-finite values."""
    stable = np.asarray(sw["stable"], bool)
    failed = np.asarray(sw["failed"], bool)
    first_unstable = taus[~stable][0] if (~stable).any() else np.inf
    tracking = np.asarray(sw["tracking"], float).mean(axis=1)[~failed]
    finite_max = lambda x: float(np.max(x[np.isfinite(x)])) if np.isfinite(x).any() else np.nan  # noqa: E731
    return {
        "critical_delay": tau_c,
        "first_unstable_grid_delay": float(first_unstable),
        "tracking_mean_min": float(np.min(tracking)) if tracking.size else np.nan,
        "tracking_mean_max": float(np.max(tracking)) if tracking.size else np.nan,
        "abscissa_max": finite_max(np.asarray(sw["abscissa"], float)),
        "theorem1_horizon_max": finite_max(np.asarray(sw["theorem1_horizon"], float)),
        "failed_simulations": int(np.sum(failed)),
        "failed_delays": np.asarray(taus)[failed].tolist(),
    }


def sweep_finding(name: str, m: dict, num: int, grid: tuple[float, float] | None = None) -> str:
    """One gain set's sweep in a sentence; ``grid``: the swept delays' range [s]."""
    ok = num - m["failed_simulations"]
    if ok:
        ise = (
            f"mean ISE {m['tracking_mean_min']:.4g} to {m['tracking_mean_max']:.4g} over the "
            f"{ok} of {num} delays whose simulation finished"
        )
    else:
        ise = f"no simulation of the {num} delays finished (no tracking error)"
    failed = (
        f"; {m['failed_simulations']} failed simulations (tau = "
        f"{np.round(m['failed_delays'], 4).tolist()} s; rerun with a smaller dt)"
        if m["failed_simulations"]
        else "; no failed simulation"
    )
    tc, first = m["critical_delay"], m["first_unstable_grid_delay"]
    on = "" if grid is None else f" [{grid[0]:.4g}, {grid[1]:.4g}] s"
    unstable = (
        f"first unstable grid delay {first:.4g} s"
        if np.isfinite(first)
        else f"no unstable delay on the grid{on}"
    )
    critical = (
        f"critical delay {tc:.4g} s"
        if np.isfinite(tc)
        else "stable at every delay (no critical delay)"
        if tc == np.inf
        else "no critical delay found"
    )
    return (
        f"{name}: {critical} ({unstable}); {ise}; Theorem 1 horizon at most "
        f"{m['theorem1_horizon_max']:.3g} s{failed}."
    )


def robot_gains_table(title: str, gains, robot):
    """The gains table of a command's report (:func:`gains_table`) for the robot at hand: its
    joint names, types and back-EMF gains N_v C_E."""
    return gains_table(
        title,
        gains,
        robot.joint_names,
        robot.plant.motors.back_emf_gain(),
        robot.plant.chain.joint_types,
    )
