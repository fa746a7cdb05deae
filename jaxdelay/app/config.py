"""Run configurations for ``jaxdelay optimize | sweep | compare | stability``: TOML plus overrides.

A configuration is a :class:`Config` of frozen dataclasses, one per TOML section
(:class:`RobotConfig` with its :class:`MotorsConfig`, :class:`ProblemConfig`,
:class:`ControllerConfig`, :class:`GainsConfig`, :class:`ObjectiveConfig`, :class:`OptimizeConfig`,
:class:`SweepConfig`, :class:`CompareConfig`).
Each field's type annotation is its type; its ``metadata`` holds a one-line meaning and the
allowed range (``lo``/``hi`` inclusive, ``below``: exclusive, ``positive``: > 0, ``choices``;
for a list ``length`` and ``norm_hi``). Every number is finite, and every one that could hang a
run, exhaust memory or overflow float64 when huge (counts, weights, motor constants) has an upper
bound too. Defaults of the settings that configure a library function are read from that
function's signature (:func:`_default_of`), not copied.

:func:`resolve` merges the defaults, a TOML file (read with :mod:`tomllib`) and
``section.key=value`` overrides, and checks everything before any output is written: an unknown
section or key, a value of the wrong type or one out of range raises :class:`ConfigError` naming
the key and what is allowed. :func:`dumps` writes the resolved configuration back as TOML (with
``tomli_w``; stored in each run directory and compared on a rerun to decide whether to resume).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from jaxdelay.design import (
    PARAMETRIZATIONS,
    AbscissaHinge,
    DelayMargin,
    DelayRange,
    DelaySet,
    DesignProblem,
    Effort,
    FTSMargin,
    SmoothWorstCase,
    Theorem1Margin,
    VoltageExcess,
    WeightedMean,
    learn_scan,
)
from jaxdelay.optimize import minimize
from jaxdelay.paper.controllers import paper_pid

__all__ = [
    "MOTOR_KEYS",
    "PRESETS",
    "REFERENCES",
    "CONTROLLER_KINDS",
    "GRAVITY_SOURCES",
    "CompareConfig",
    "Config",
    "ConfigError",
    "ControllerConfig",
    "GainsConfig",
    "MotorsConfig",
    "ObjectiveConfig",
    "OptimizeConfig",
    "ProblemConfig",
    "RobotConfig",
    "SweepConfig",
    "dumps",
    "parse_override",
    "resolve",
]

#: reference names (see :func:`jaxdelay.paper.references.paper_reference`)
REFERENCES = ("step", "sinusoid", "cartesian", "step-reversed", "sinusoid-fast")
#: built-in robots of ``robot.preset``
PRESETS = ("paper",)
#: the DC-motor parameters of ``[robot.motors]`` (:class:`jaxdelay.DCMotors`)
MOTOR_KEYS = ("R_R", "J_M", "N_v", "C_M", "C_E", "N_m", "F")
#: ``controller.kind``: the delayed PD (eq. 18), the PID, the delayed computed torque (eqs. 17+20)
CONTROLLER_KINDS = ("pd", "pid", "computed_torque")
#: ``controller.gravity``: where the gravity term is evaluated (``jaxdelay.control.GravitySource``)
GRAVITY_SOURCES = ("default", "none", "reference", "delayed")
#: the gains of each controller kind (``[gains]`` keys, the controllers' field names)
CONTROLLER_GAINS = {"pd": ("Kp", "Kv"), "pid": ("Kp", "Ki", "Kv"),
                    "computed_torque": ("Kp", "Kv")}  # fmt: skip

#: fewest simulation steps a horizon may be cut into (problem.dt, problem.eval_dt, sweep.dt)
MIN_STEPS = 10

# Upper bounds of the keys that would otherwise only be "finite": a huge value there hangs a run
# (a step or delay count), exhausts memory or overflows float64 in the model (a weight or a
# motor constant of 1e300). Each is far beyond any real use.
#: largest count of steps, delays or chunks (optimize.steps, sweep.num, compare.sweep_num, ...)
COUNT_MAX = 100_000
#: largest loss weight (objective.*) and bound (alpha, beta, clip_norm)
WEIGHT_MAX = 1e12
#: range of the DC-motor constants of [robot.motors] (the paper's span 9e-9 .. 7.4e4)
MOTOR_MIN, MOTOR_MAX = 1e-12, 1e9
MOTOR_RANGE = dict(positive=True, lo=MOTOR_MIN, hi=MOTOR_MAX)
#: largest |q0| and reference amplitude [m or rad]: no arm travels 1 km or 160 turns
JOINT_MAX = 1e3
#: largest |gravity| [m/s^2] (about 100 g)
GRAVITY_MAX = 1e3
#: largest voltage [V] of the effort and voltage terms
VOLTAGE_MAX = 1e6
#: largest gain of [gains] (V/rad and 1/s^2 alike; the paper's eq. (19) Kp is about 1e3 V/rad)
GAIN_MAX = 1e9


class ConfigError(ValueError):
    """A configuration that cannot be run; the message names the key."""


def _default_of(function, name: str):
    """The default of parameter ``name`` of ``function`` (the one place it is stated)."""
    return inspect.signature(function).parameters[name].default


def _key(default, help: str, **rules):
    """A dataclass field with its meaning and range (``lo``, ``hi``, ``below``, ``positive``,
    ``choices``, ``why_lo``; lists: ``length``, ``norm_hi``; see :func:`_check_number`)."""
    if isinstance(default, list):
        return field(default_factory=lambda: tuple(default), metadata={"help": help, **rules})
    return field(default=default, metadata={"help": help, **rules})


#: a value given as one number for every joint, one per joint, or a table joint name -> number
PerJoint = float | tuple[float, ...] | dict
#: ``problem.tau``: one delay [s], or a range ``[lo, hi]`` of delays for a robust design
DelaySpec = float | tuple[float, ...]
#: ``problem.aggregation`` -> how the per-delay losses of a robust design are combined
AGGREGATIONS = ("mean", "worst")
#: fewest and most delays of a robust design (problem.n_delays, problem.taus)
DELAYS_MIN, DELAYS_MAX = 2, 4096


@dataclass(frozen=True)
class MotorsConfig:
    """``[robot.motors]``: the DC motors (eqs. 5-7); each entry a number (every joint), a list
    (one per joint) or a table ``joint name -> number``. Empty: the preset's motors (an URDF robot
    needs them all but F)."""

    R_R: PerJoint = _key((), "armature resistance [ohm]", **MOTOR_RANGE)
    J_M: PerJoint = _key((), "rotor inertia [kg m^2]", **MOTOR_RANGE)
    N_v: PerJoint = _key((), "velocity reduction N_v [-]", **MOTOR_RANGE)
    C_M: PerJoint = _key((), "torque constant [N m / A]", **MOTOR_RANGE)
    # C_E = 0 (no back-EMF) is a valid DCMotors model, but the commands measure gains in units
    # of the back-EMF gain N_v C_E (the PID baseline of `stability`, the (Kp, Kv) map, the
    # reports), which are then all 0 or 0/0: refused here rather than crashing midway
    C_E: PerJoint = _key(
        (), "counter-EMF coefficient [V s / rad]", **MOTOR_RANGE,
        why_lo="no back-EMF (C_E = 0) is refused, since gains are measured in units of the "
        "back-EMF gain N_v C_E (the PID baseline, the (Kp, Kv) map)",
    )  # fmt: skip
    N_m: PerJoint = _key((), "torque reduction N_m [-]", **MOTOR_RANGE)
    F: PerJoint = _key((), "viscous friction [N m s / rad] (default 0)", lo=0.0, hi=MOTOR_MAX)


@dataclass(frozen=True)
class RobotConfig:
    """``[robot]``: a built-in preset, or a serial chain from a URDF file with its motors."""

    preset: str = _key(
        "paper", "built-in robot, or 'urdf' (set by robot.urdf)", choices=(*PRESETS, "urdf")
    )
    urdf: str = _key("", "URDF file of a serial chain, relative to the config file (kept as "
                     "written; see urdf_dir)")  # fmt: skip
    base: str = _key("", "URDF link fixed to the world ('': the tree's root)")
    tip: str = _key("", "URDF link at the end effector ('': follow the chain)")
    q0: PerJoint = _key((), "rest configuration [m / rad] ((): the preset's, or zeros)",
                        lo=-JOINT_MAX, hi=JOINT_MAX)  # fmt: skip
    gravity: tuple[float, ...] = _key(
        [0.0, 0.0, -9.81], "gravity in the base frame [m/s^2]", length=3,
        what=" (x, y, z in the base frame [m/s^2])", norm_hi=GRAVITY_MAX, unit=" m/s^2",
    )  # fmt: skip
    amplitude: PerJoint = _key(
        (), "reference amplitudes [m / rad] ((): 10 mm prismatic, 0.1 rad revolute)", positive=True,
        hi=JOINT_MAX,
    )  # fmt: skip
    motors: MotorsConfig = field(default_factory=MotorsConfig)
    #: the directory a relative ``urdf`` is found from: the config file's, or the working
    #: directory for an override (set by :func:`resolve`). Not a key: :func:`dumps` leaves it
    #: out and equality ignores it, so that a run directory records the path as the user wrote
    #: it and identifies the file by its content (``jaxdelay.app.run_directory``), wherever the
    #: project lies.
    urdf_dir: str = field(default="", compare=False, repr=False, metadata={"internal": True})

    @property
    def urdf_path(self) -> Path:
        """The URDF file: ``urdf`` as written, from ``urdf_dir`` (an absolute ``urdf`` as is)."""
        return Path(self.urdf_dir, self.urdf)


@dataclass(frozen=True)
class ProblemConfig:
    """``[problem]``: the delay, the training reference and the simulation steps.

    A robust design (:mod:`jaxdelay.design.delays`): ``tau = [lo, hi]`` trains over
    ``n_delays`` Gauss-Lobatto nodes of the range, or ``taus = [...]`` (with optional
    ``weights``) over explicit delays (``tau`` is then their largest, and may be left out);
    ``aggregation`` combines the per-delay losses. ``optimize`` and ``compare`` then report the
    exact certificate (stable at every delay of ``[0, hi]``) and the worst-case tracking."""

    tau: DelaySpec = _key(0.2, "delay of the measured state [s], or a range [lo, hi] of delays "
                          "for a robust design (0 <= lo < hi)", lo=0.0)  # fmt: skip
    n_delays: int = _key(16, "robust design over tau = [lo, hi]: number of delays (Gauss-Lobatto "
                         "nodes, both ends included)", lo=DELAYS_MIN, hi=DELAYS_MAX)  # fmt: skip
    taus: tuple[float, ...] = _key(
        [], "robust design over explicit delays [s] (each >= 0, distinct; problem.tau is then "
        "their largest)", lo=0.0, optional=True,
    )  # fmt: skip
    weights: tuple[float, ...] = _key(
        [], "weights of problem.taus (each > 0; default equal; normalised to sum 1)",
        positive=True, hi=WEIGHT_MAX, optional=True,
    )  # fmt: skip
    aggregation: str = _key(
        "mean", "robust design: 'mean' (weighted mean of the per-delay losses) or 'worst' "
        "(smooth worst case, log-sum-exp at problem.temperature)", choices=AGGREGATIONS,
    )  # fmt: skip
    temperature: float = _key(
        1e-3, "robust design, aggregation = 'worst': log-sum-exp temperature, in loss units (at "
        "most temperature x ln n_delays above the maximum)", positive=True, hi=WEIGHT_MAX,
    )  # fmt: skip
    reference: str = _key("step", "training reference", choices=REFERENCES)
    t1: float = _key(2.0, "training horizon [s]", positive=True)
    dt: float = _key(0.004, "training step [s]", positive=True)
    eval_dt: float = _key(0.001, "step of the evaluation runs [s]", positive=True)
    omega0: float = _key(100.0, "omega0 of the eq. (19) formula gains [rad/s]", positive=True,
                         hi=1e6)  # fmt: skip

    @property
    def robust(self) -> bool:
        """Whether the design is over a set of delays (``tau = [lo, hi]`` or ``taus``)."""
        return isinstance(self.tau, tuple) or bool(self.taus)

    @property
    def tau_max(self) -> float:
        """The largest delay [s]: ``tau`` itself, or the range's or set's largest."""
        return float(self.tau[-1]) if isinstance(self.tau, tuple) else float(self.tau)

    def delay_set(self):
        """The :class:`~jaxdelay.design.DelayRange` or :class:`~jaxdelay.design.DelaySet` of a
        robust design, or None (one delay)."""
        if isinstance(self.tau, tuple):
            return DelayRange(self.tau[0], self.tau[1], self.n_delays)
        if self.taus:
            return DelaySet(self.taus, self.weights or None)
        return None

    def aggregation_term(self):
        """:class:`~jaxdelay.design.WeightedMean` or :class:`~jaxdelay.design.SmoothWorstCase`
        of ``aggregation`` (None for one delay)."""
        if not self.robust:
            return None
        return WeightedMean() if self.aggregation == "mean" else SmoothWorstCase(self.temperature)

    def tau_text(self) -> str:
        """The delay in words: ``0.2 s``, ``[0.05, 0.3] s (16 delays)``."""
        if isinstance(self.tau, tuple):
            return f"[{self.tau[0]:g}, {self.tau[1]:g}] s ({self.n_delays} delays)"
        if self.taus:
            return f"{{{', '.join(f'{t:g}' for t in self.taus)}}} s"
        return f"{self.tau:g} s"


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``: the feedback law every command designs or analyses, built by
    ``jaxdelay.app.commands.common.Problem.controller`` from the library's classes and formula
    gains (:class:`jaxdelay.control.DelayedPD` with eq. (19),
    :class:`~jaxdelay.control.DelayedPID` with :func:`jaxdelay.paper.controllers.paper_pid`,
    :class:`~jaxdelay.control.DelayedComputedTorque` with
    :func:`jaxdelay.paper.controllers.paper_computed_torque`), or from ``[gains]``."""

    kind: str = _key(
        "pd", "the law: 'pd' (delayed PD on voltages, eq. 18; formula gains eq. (19) at "
        "problem.omega0), 'pid' (PID on voltages with back-calculation anti-windup; formula "
        "Kp = bandwidth N_v C_E, Ki = bandwidth Kp / 4, Kv = 0), 'computed_torque' (delayed "
        "computed torque of eqs. 17+20 with the exact model; formula Kp = bandwidth^2, "
        "Kv = 2 bandwidth)", choices=CONTROLLER_KINDS,
    )  # fmt: skip
    gravity: str = _key(
        "default", "gravity term U_g = -d2 g(q) / b2 from the controller's (exact) model of the "
        "plant (jaxdelay.control.GravitySource): 'none' (no gravity term: the pd settles short "
        "of the reference, by e with Kp e = U_g; the pid's integrator removes the offset "
        "slowly), 'reference' (feed-forward U_g(q_r(t)), no delay in it), 'delayed' (from the "
        "delayed measurement, U_g(q(t - tau))); 'default': 'none' for pd and pid, 'delayed' "
        "for computed_torque (eq. 17's G^(q(t - tau)))", choices=GRAVITY_SOURCES,
    )  # fmt: skip
    bandwidth: float = _key(
        _default_of(paper_pid, "bandwidth"), "bandwidth lambda [rad/s] of the pid and "
        "computed_torque formula gains (without delay); the optimiser's start moves to a lower "
        "one when it is unstable at problem.tau", positive=True, hi=1e6,
    )  # fmt: skip
    saturate: bool = _key(
        False, "clip the controller's voltages at objective.u_max (the controllers' u_max; false: "
        "no saturation, objective.voltage only penalises the excess)",
    )  # fmt: skip


@dataclass(frozen=True)
class GainsConfig:
    """``[gains]``: the user's own gains of the ``controller.kind`` law, each a number (every
    joint), a list (one per joint) or a table ``joint name -> number``. Given, they replace the
    formula gains: ``stability`` analyses them, ``optimize`` and ``compare`` start from them
    (and compare against them), ``sweep`` sweeps them. Empty: the formula gains."""

    Kp: PerJoint = _key((), "proportional gain: V/rad (V/m on a prismatic joint) for pd and "
                        "pid, 1/s^2 for computed_torque", lo=0.0, hi=GAIN_MAX)  # fmt: skip
    Kv: PerJoint = _key((), "velocity gain: V s/rad (V s/m) for pd and pid, 1/s for "
                        "computed_torque", lo=0.0, hi=GAIN_MAX)  # fmt: skip
    Ki: PerJoint = _key((), "integral gain of the pid: V/(rad s) (V/(m s))", lo=0.0,
                        hi=GAIN_MAX)  # fmt: skip

    def given(self) -> dict:
        """``{gain: value}`` of the gains given (empty: the formula's)."""
        return {k: getattr(self, k) for k in ("Kp", "Ki", "Kv") if getattr(self, k) != ()}


@dataclass(frozen=True)
class ObjectiveConfig:
    """``[objective]``: the weight of each loss term and the terms' settings; each weight key
    maps to one typed term of :mod:`jaxdelay.design` (``jaxdelay.app.commands.common.TERMS``)
    and each setting's default is that term's."""

    tracking: float = _key(1.0, "weight of the normalised ISE", lo=0.0, hi=WEIGHT_MAX)
    effort: float = _key(0.0, "weight of the mean squared voltage", lo=0.0, hi=WEIGHT_MAX)
    voltage: float = _key(0.0, "weight of the voltage-limit excess", lo=0.0, hi=WEIGHT_MAX)
    abscissa: float = _key(0.0, "weight of the spectral-abscissa hinge [s]", lo=0.0,
                           hi=WEIGHT_MAX)  # fmt: skip
    theorem1: float = _key(0.0, "weight of the Theorem-1 margin hinge", lo=0.0, hi=WEIGHT_MAX)
    fts: float = _key(0.0, "weight of the exact-FTS margin hinge", lo=0.0, hi=WEIGHT_MAX)
    # the exact FTS norm steps through ceil(horizon / tau) delay segments: 100 s is 500 of them
    # at the paper's tau = 0.2 s, where 1e6 s would hang
    fts_target: float = _key(
        _default_of(FTSMargin, "horizon"), "exact FTS: horizon the fts term asks for [s]",
        positive=True, hi=100.0,
    )  # fmt: skip
    fts_norm: str = _key(
        "sup", "exact FTS: norm of the initial function, 'sup' (the paper's Definition 3: "
        "alpha, beta bound norms) or 'm2' (L2 history: alpha, beta bound squared norms)",
        choices=("sup", "m2"),
    )  # fmt: skip
    fts_sharpness: float = _key(
        _default_of(FTSMargin, "sharpness"), "exact FTS: sharpness p of the smooth hinge "
        "(0: the exact hinge)", lo=0.0, hi=1e4,
    )  # fmt: skip
    u_scale: float = _key(
        _default_of(Effort, "u_scale"), "voltage scale of the effort term [V]", positive=True,
        hi=VOLTAGE_MAX,
    )  # fmt: skip
    u_max: PerJoint = _key(
        _default_of(VoltageExcess, "u_max"), "voltage limit [V]: a number (every joint), one "
        "per joint or a table joint = limit; the voltage term's limit, and the controller's "
        "saturation with controller.saturate", positive=True, hi=VOLTAGE_MAX,
    )  # fmt: skip
    alpha: float = _key(
        _default_of(Theorem1Margin, "alpha"), "Theorem 1 and FTS: bound on the initial function "
        "(Theorem 1 and fts_norm = 'm2': its squared norm)", positive=True, hi=WEIGHT_MAX,
    )  # fmt: skip
    beta: float = _key(
        _default_of(Theorem1Margin, "beta"), "Theorem 1 and FTS: bound on the state "
        "(Theorem 1 and fts_norm = 'm2': its squared norm)", positive=True, hi=WEIGHT_MAX,
    )  # fmt: skip
    t_final: float = _key(
        _default_of(Theorem1Margin, "t_final"), "Theorem 1: time of the margin [s]", lo=0.0,
        hi=1e6,
    )  # fmt: skip
    delay_margin: float = _key(
        0.0, "weight of the delay-margin hinge: the critical delay of the learned loop at least "
        "(1 + delay_margin_target) problem.tau (0: off, as before this term)", lo=0.0,
        hi=WEIGHT_MAX,
    )  # fmt: skip
    delay_margin_target: float = _key(
        _default_of(DelayMargin, "margin"), "delay margin m the delay_margin term asks for: "
        "critical delay >= (1 + m) problem.tau", lo=0.0, hi=100.0,
    )  # fmt: skip
    abscissa_target: float = _key(
        _default_of(AbscissaHinge, "target"), "decay rate the abscissa term asks for [1/s]",
        lo=0.0, hi=1e6,
    )  # fmt: skip
    N: int = _key(_default_of(DesignProblem, "N"), "Chebyshev degree of the spectrum", lo=4,
                  hi=200)  # fmt: skip


@dataclass(frozen=True)
class OptimizeConfig:
    """``[optimize]``: adam (:func:`jaxdelay.design.learn`, :func:`jaxdelay.optimize.minimize`) on
    the log of the design variables.

    ``learning_rate``, ``patience`` and ``rtol`` are this command's own defaults, not
    ``minimize``'s (0.05, 20, 1e-4, made for any loss): on the paper robot they converge from
    eq. (19) in about 110 steps (README, "Learning the gains")."""

    steps: int = _key(_default_of(minimize, "max_steps"), "adam step budget", lo=1, hi=COUNT_MAX)
    # a step of adam moves each log-gain by about the learning rate: 10 is a factor e^10 a step
    learning_rate: float = _key(
        _default_of(learn_scan, "learning_rate"), "adam learning rate (log-gains)", positive=True,
        hi=10.0,
    )  # fmt: skip
    b1: float = _key(
        _default_of(minimize, "b1"),
        "adam momentum (first-moment decay; 0.5 halves the steps)",
        lo=0.0,
        below=1.0,  # minimize's range: b1 = 1 never forgets the first gradient
    )
    patience: int = _key(15, "early stop after this many steps without progress", lo=1,
                         hi=COUNT_MAX)  # fmt: skip
    rtol: float = _key(1e-3, "relative improvement that counts as progress", lo=0.0, hi=1.0)
    clip_norm: float = _key(
        _default_of(minimize, "clip_norm"), "gradient clipping (global norm)", positive=True,
        hi=WEIGHT_MAX,
    )  # fmt: skip
    checkpoint_every: int = _key(
        _default_of(minimize, "checkpoint_every"), "steps between optimizer.ckpt checkpoints", lo=1,
        hi=COUNT_MAX,
    )  # fmt: skip
    td_init: float = _key(0.1, "initial derivative time Kv / Kp [s] of the pd and pid start "
                          "(their formula Kv is 0; not with [gains], nor for computed_torque)",
                          positive=True, hi=1e3)  # fmt: skip
    parametrization: str = _key(
        PARAMETRIZATIONS[0],  # the name of learn's default, DerivativeTime
        "optimised variables: log(Kp, Kv/Kp) or log(Kp, Kv)",
        choices=PARAMETRIZATIONS,
    )


@dataclass(frozen=True)
class SweepConfig:
    """``[sweep]``: the delay grid, learned gains to sweep, a (Kp, Kv) map, re-optimisation."""

    tau_min: float = _key(0.0, "smallest delay [s]", lo=0.0)
    tau_max: float = _key(0.4, "largest delay [s]", lo=0.0)
    num: int = _key(256, "number of delays", lo=1, hi=COUNT_MAX)
    chunk: int = _key(64, "delays per saved chunk (resume granularity)", lo=1, hi=COUNT_MAX)
    t1: float = _key(2.0, "horizon of the swept simulations [s]", positive=True)
    dt: float = _key(0.002, "step of the swept simulations [s]", positive=True)
    learned: str = _key("", "optimize/compare run directory whose gains are swept too ('': none)")
    # each re-optimisation is an adam run of its own: 1000 of them is already hours
    reoptimize: int = _key(0, "delays at which the gains are re-optimised (0: skip)", lo=0,
                           hi=1000)  # fmt: skip
    reoptimize_steps: int = _key(60, "adam steps of each re-optimisation", lo=1, hi=COUNT_MAX)
    map_kp: tuple[float, ...] = _key([1.0, 2.0, 4.0, 8.0, 16.0], "Kp / (N_v C_E) grid [rad/s]",
                                     lo=0.0, hi=1e6)  # fmt: skip
    map_kv: tuple[float, ...] = _key([0.0, 0.1, 0.3, 1.0], "Kv / (N_v C_E) grid", lo=0.0,
                                     hi=1e6)  # fmt: skip


@dataclass(frozen=True)
class CompareConfig:
    """``[compare]``: the references both gain sets are evaluated on, and their delay sweep."""

    references: tuple[str, ...] = _key(list(REFERENCES), "references evaluated", choices=REFERENCES)
    sweep_num: int = _key(32, "delays in the robustness sweep of both gain sets", lo=1,
                          hi=COUNT_MAX)  # fmt: skip
    sweep_tau_max: float = _key(0.4, "largest delay of that sweep [s]", lo=0.0)


@dataclass(frozen=True)
class Config:
    """A resolved configuration: one frozen dataclass per TOML section."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    gains: GainsConfig = field(default_factory=GainsConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    optimize: OptimizeConfig = field(default_factory=OptimizeConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    compare: CompareConfig = field(default_factory=CompareConfig)

    def to_dict(self) -> dict:
        """``{section: {key: value}}`` (nested tables as dicts, tuples as lists) for TOML/JSON."""
        return _plain(dataclasses.asdict(self))

    def replace(self, section: str, **changes) -> Config:
        """A copy with keys of one section changed (checked as :func:`resolve` checks them)."""
        data = self.to_dict()
        data[section].update(changes)
        return _build(Config, data, "")


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def _fail(where: str, msg: str):
    raise ConfigError(f"config key '{where}': {msg}")


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _allowed(rules: dict) -> str:
    """The range of a number as an interval, e.g. ``[1, 100000]``, ``(0, 1e+06]``, ``[0, 1)``."""
    lo = "(0" if rules.get("positive") and rules.get("lo") is None else (
        f"[{_num(rules['lo'])}" if rules.get("lo") is not None else "(-inf")  # fmt: skip
    if rules.get("below") is not None:
        return f"{lo}, {_num(rules['below'])})"
    return f"{lo}, {_num(rules['hi'])}]" if rules.get("hi") is not None else f"{lo}, inf)"


def _out_of_range(where: str, rules: dict, relation: str, v, why: str | None = None):
    """``must be <relation> (allowed: <interval>), got v[; why]``; the interval where the key has
    bounds on both sides (one side alone is the relation itself)."""
    upper = rules.get("hi") is not None or rules.get("below") is not None
    lower = rules.get("positive") or rules.get("lo") is not None
    span = f" (allowed: {_allowed(rules)})" if upper and lower else ""
    _fail(where, f"must be {relation}{span}, got {v!r}{'; ' + why if why else ''}")


def _check_number(where: str, kind: type, rules: dict, v):
    """A finite number within the key's range: ``positive`` (> 0), ``lo`` (>=), ``hi`` (<=),
    ``below`` (<); ``why_lo``, where given, says why the lower bound is what it is."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        _fail(where, f"expected a number, got {type(v).__name__} {v!r}")
    if kind is int:
        if isinstance(v, float) and not v.is_integer():
            _fail(where, f"expected an integer, got {v!r}")
        v = int(v)
    else:
        v = float(v)
    if not math.isfinite(v):
        _fail(where, f"must be finite, got {v!r}")
    if rules.get("positive") and not v > 0:
        _out_of_range(where, rules, "> 0", v, rules.get("why_lo"))
    if rules.get("lo") is not None and v < rules["lo"]:
        _out_of_range(where, rules, f">= {_num(rules['lo'])}", v, rules.get("why_lo"))
    if rules.get("hi") is not None and v > rules["hi"]:
        _out_of_range(where, rules, f"<= {_num(rules['hi'])}", v)
    if rules.get("below") is not None and not v < rules["below"]:
        _out_of_range(where, rules, f"< {_num(rules['below'])}", v)
    return v


def _check_str(where: str, rules: dict, v):
    if not isinstance(v, str):
        _fail(where, f"expected a string, got {type(v).__name__} {v!r}")
    if rules.get("choices") and v not in rules["choices"]:
        _fail(where, f"must be one of {list(rules['choices'])}, got {v!r}")
    return v


def _check_list(where: str, item: type, rules: dict, v):
    """A non-empty list (``optional``: or empty, for "none"), each entry checked; ``length``:
    exactly that many entries, ``norm_hi``: a bound on the Euclidean norm (with ``unit``, for the
    message)."""
    if isinstance(v, list | tuple) and not v and rules.get("optional"):
        return ()
    if not isinstance(v, list | tuple) or not v:
        _fail(where, f"expected a non-empty list, got {v!r}")
    if rules.get("length") is not None and len(v) != rules["length"]:
        _fail(where, f"expected a list of {rules['length']} numbers{rules.get('what', '')}, got "
                     f"{len(v)}: {list(v)!r}")  # fmt: skip
    check = _check_str if item is str else lambda w, r, x: _check_number(w, item, r, x)
    values = tuple(check(f"{where}[{i}]", rules, x) for i, x in enumerate(v))
    if rules.get("norm_hi") is not None:
        norm = math.hypot(*values)  # inf where the squares overflow: also refused
        if not norm <= rules["norm_hi"]:
            _fail(where, f"its norm must be <= {_num(rules['norm_hi'])}{rules.get('unit', '')}, "
                         f"got {norm:g} ({list(values)!r})")  # fmt: skip
    return values


def _check_per_joint(where: str, rules: dict, v):
    """A number, a list of numbers or a table ``joint -> number`` (joints checked later)."""
    if isinstance(v, dict):
        if not v:
            _fail(where, "expected a number, a list or a table joint = number; got {}")
        return {str(k): _check_number(f"{where}.{k}", float, rules, x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return () if not v else _check_list(where, float, rules, v)
    return _check_number(where, float, rules, v)


def _check_bool(where: str, v):
    if not isinstance(v, bool):
        _fail(where, f"expected true or false, got {type(v).__name__} {v!r}")
    return v


def _check_delay_spec(where: str, rules: dict, v):
    """A delay (a number >= 0) or a range ``[lo, hi]`` with ``0 <= lo < hi``."""
    if isinstance(v, list | tuple):
        if len(v) != 2:
            _fail(where, f"expected a delay [s] or a range [lo, hi] of two delays, got {list(v)!r} "
                         "(explicit delays: problem.taus)")  # fmt: skip
        lo, hi = (_check_number(f"{where}[{i}]", float, rules, x) for i, x in enumerate(v))
        if not lo < hi:
            _fail(where, f"a range [lo, hi] needs 0 <= lo < hi, got [{lo:g}, {hi:g}]")
        return (lo, hi)
    if isinstance(v, bool) or not isinstance(v, int | float):
        _fail(where, f"expected a number (a delay [s]) or a range [lo, hi], got "
                     f"{type(v).__name__} {v!r}")  # fmt: skip
    return _check_number(where, float, rules, v)


def _check_value(where: str, kind, rules: dict, v):
    if kind is DelaySpec:
        return _check_delay_spec(where, rules, v)
    if kind is bool:
        return _check_bool(where, v)
    if kind is PerJoint:
        return _check_per_joint(where, rules, v)
    if kind in (int, float):
        return _check_number(where, kind, rules, v)
    if kind is str:
        return _check_str(where, rules, v)
    if typing.get_origin(kind) is tuple:  # tuple[T, ...]
        return _check_list(where, typing.get_args(kind)[0], rules, v)
    raise TypeError(f"{where}: no check for type {kind}")  # a field added without one


def _build(cls, given: dict, where: str):
    """``cls(**given)`` with every key checked; nested dataclass fields are subsections."""
    if not isinstance(given, dict):
        _fail(where, "must be a table [section]")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in given:
        if key not in names:
            if not where:
                _fail(key, f"unknown section; allowed: {names}")
            keys = [f.name for f in dataclasses.fields(cls) if not f.metadata.get("internal")]
            _fail(f"{where}.{key}", f"unknown key; allowed: {keys}")
    values = {}
    for f in dataclasses.fields(cls):
        name = f"{where}.{f.name}" if where else f.name
        kind = hints[f.name]
        if dataclasses.is_dataclass(kind):
            values[f.name] = _build(kind, given.get(f.name, {}), name)
        elif f.name in given:
            values[f.name] = _check_value(name, kind, dict(f.metadata), given[f.name])
    return cls(**values)


def parse_override(text: str) -> tuple[str, str, object]:
    """``"section.key=value"`` (value in TOML syntax; a bare word is a string). ``key`` may be
    dotted for a subsection: ``robot.motors.N_v=[100, 100]``."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    name, raw = text.split("=", 1)
    section, key = name.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from e
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"config file {str(path)!r} is not UTF-8 text (byte {e.start}: {e.reason}); "
            "TOML files are UTF-8"
        ) from e


def resolve(path: str | Path | None = None, overrides=()) -> Config:
    """Defaults, then the TOML file ``path``, then ``overrides`` ``[(section, key, value)]``.

    ``robot.urdf`` is kept as written; it is relative to the config file (or to the working
    directory for an override or no file), which goes into ``robot.urdf_dir``. A run directory
    records the path as written and identifies the file by its SHA-256.
    """
    given: dict = {}
    base_dir = Path.cwd()
    if path is not None:
        path = Path(path)
        given = _read_toml(path)
        base_dir = path.resolve().parent
    urdf_in_file = isinstance(given.get("robot"), dict) and "urdf" in given["robot"]
    for section, key, value in overrides:
        table = given.setdefault(section, {})
        *parents, leaf = key.split(".")
        for i, p in enumerate(parents):
            if not isinstance(table, dict):
                _fail(".".join([section, *parents[:i]]), "must be a table")
            table = table.setdefault(p, {})
        if not isinstance(table, dict):
            _fail(".".join([section, *parents]), "must be a table")
        table[leaf] = value
        if (section, key) == ("robot", "urdf"):
            urdf_in_file = False
    robot = given.get("robot")
    if isinstance(robot, dict) and "urdf_dir" in robot:  # set below, never given
        _fail("robot.urdf_dir", "unknown key (robot.urdf is relative to the config file)")
    if isinstance(robot, dict) and robot.get("urdf"):
        if robot.get("preset", "urdf") != "urdf":
            _fail("robot.preset", f"give robot.preset or robot.urdf, not both (urdf = "
                                  f"{robot['urdf']!r}, preset = {robot['preset']!r})")  # fmt: skip
        robot["preset"] = "urdf"
        if isinstance(robot["urdf"], str):  # kept as written, found from urdf_dir
            robot["urdf_dir"] = str(base_dir if urdf_in_file else Path.cwd())
    elif isinstance(robot, dict) and robot.get("preset") == "urdf":
        _fail("robot.urdf", "robot.preset = 'urdf' needs robot.urdf = \"path/to/robot.urdf\"")
    problem = given.get("problem")
    if isinstance(problem, dict) and problem.get("taus"):
        # explicit delays: problem.tau is their largest (left out, or given as that number)
        taus = problem["taus"]
        numbers = isinstance(taus, list) and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in taus
        )
        top = max(taus) if numbers else None
        if "tau" not in problem and top is not None:
            problem["tau"] = float(top)
        elif top is not None and problem["tau"] != top:
            _fail("problem.tau", f"with problem.taus, problem.tau is their largest delay {top:g} "
                  f"(leave it out), got {problem['tau']!r}")  # fmt: skip
    config = _build(Config, given, "")
    _check_relations(config)
    return config


def _check_relations(c: Config) -> None:
    """Rules between keys."""
    if c.robot.preset == "urdf":  # an URDF robot: its motors are not in the file
        missing = [k for k in MOTOR_KEYS if k != "F" and getattr(c.robot.motors, k) == ()]
        if missing:
            keys = ["robot.motors." + k for k in missing]
            _fail(keys[0], f"a URDF robot needs its DC motors: give {keys} (a number or one per "
                  "joint)")  # fmt: skip
    # a loss of all-zero weights has nothing to learn: refused here, before a run directory's
    # config.toml is written (the design's own check, in commands.common, comes after it)
    weights = [f.name for f in dataclasses.fields(ObjectiveConfig)
               if f.metadata["help"].startswith("weight of")]  # fmt: skip
    if not any(getattr(c.objective, w) > 0 for w in weights):
        _fail("objective", f"at least one of {['objective.' + w for w in weights]} must be > 0")
    if c.objective.u_max == ():
        _fail("objective.u_max", "expected a number, one per joint or a table joint = limit; "
              "got []")  # fmt: skip
    kind, given = c.controller.kind, c.gains.given()
    if given:
        needed = CONTROLLER_GAINS[kind]
        extra = [k for k in given if k not in needed]
        if extra:
            _fail(f"gains.{extra[0]}", f"controller.kind = {kind!r} has no {extra[0]}; its "
                  f"gains: {['gains.' + k for k in needed]}")  # fmt: skip
        missing = [k for k in needed if k not in given]
        if missing:
            _fail(f"gains.{missing[0]}", f"give every gain of controller.kind = {kind!r} "
                  f"({['gains.' + k for k in needed]}) or none (the formula gains)")  # fmt: skip
    p = c.problem
    if p.weights and not p.taus:
        _fail("problem.weights", "weights go with explicit delays problem.taus = [...]")
    if p.taus:
        if not DELAYS_MIN <= len(p.taus) <= DELAYS_MAX:
            _fail("problem.taus", f"expected {DELAYS_MIN} to {DELAYS_MAX} delays, got "
                  f"{len(p.taus)}: {list(p.taus)!r} (one delay: problem.tau = number)")  # fmt: skip
        if len(set(p.taus)) != len(p.taus):
            _fail("problem.taus", f"the delays must be distinct, got {list(p.taus)!r}")
        if p.weights and len(p.weights) != len(p.taus):
            _fail("problem.weights", f"expected one weight per delay of problem.taus "
                  f"({len(p.taus)}), got {len(p.weights)}")  # fmt: skip
    sw = c.sweep
    if sw.tau_max < sw.tau_min:
        _fail("sweep.tau_max", f"must be >= sweep.tau_min = {sw.tau_min}, got {sw.tau_max}")
    for section, t1, dt in (
        ("problem", "t1", "dt"),
        ("problem", "t1", "eval_dt"),
        ("sweep", "t1", "dt"),
    ):
        # at least MIN_STEPS steps per horizon: fewer would train or evaluate on a trajectory
        # of a handful of points (dt = t1 once gave a single step and a loss of 3e-10)
        s = getattr(c, section)
        h, span = getattr(s, dt), getattr(s, t1)
        if h > span / MIN_STEPS * (1 + 1e-12):
            _fail(
                f"{section}.{dt}",
                f"must be <= {section}.{t1} / {MIN_STEPS} = {span / MIN_STEPS:g} "
                f"(at least {MIN_STEPS} steps over the horizon), got {h!r}",
            )


def _drop_empty(d: dict) -> dict:
    """TOML has no empty list of "nothing given": a key at ``()`` (use the default) is left out."""
    return {
        k: _drop_empty(v) if isinstance(v, dict) else v
        for k, v in d.items()
        if not (isinstance(v, list) and not v)
    }


def dumps(config: Config) -> str:
    """TOML text of a resolved configuration (``resolve`` of it gives ``config`` back)."""
    data = config.to_dict()
    data["robot"].pop("urdf_dir", None)  # where the URDF was found is not a key
    return tomli_w.dumps(_drop_empty(data))
