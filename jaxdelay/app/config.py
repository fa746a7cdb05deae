"""Run configurations for ``jaxdelay optimize | sweep | compare | stability``: TOML plus overrides.

A configuration is a :class:`Config` of frozen dataclasses, one per TOML section
(:class:`RobotConfig` with its :class:`MotorsConfig`, :class:`ProblemConfig`,
:class:`ObjectiveConfig`, :class:`OptimizeConfig`, :class:`SweepConfig`, :class:`CompareConfig`).
Each field's type annotation is its type; its ``metadata`` holds a one-line meaning and the
allowed range (``lo``/``hi`` inclusive, ``positive``: > 0, ``choices``). Defaults of the
settings that configure a library function are read from that function's signature
(:func:`_default_of`), not copied.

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
    DesignProblem,
    Effort,
    FTSMargin,
    Theorem1Margin,
    VoltageExcess,
    learn_scan,
)
from jaxdelay.optimize import minimize

__all__ = [
    "MOTOR_KEYS",
    "PRESETS",
    "REFERENCES",
    "CompareConfig",
    "Config",
    "ConfigError",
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

#: fewest simulation steps a horizon may be cut into (problem.dt, problem.eval_dt, sweep.dt)
MIN_STEPS = 10


class ConfigError(ValueError):
    """A configuration that cannot be run; the message names the key."""


def _default_of(function, name: str):
    """The default of parameter ``name`` of ``function`` (the one place it is stated)."""
    return inspect.signature(function).parameters[name].default


def _key(default, help: str, **rules):
    """A dataclass field with its meaning and range (``lo``, ``hi``, ``positive``, ``choices``)."""
    if isinstance(default, list):
        return field(default_factory=lambda: tuple(default), metadata={"help": help, **rules})
    return field(default=default, metadata={"help": help, **rules})


#: a value given as one number for every joint, one per joint, or a table joint name -> number
PerJoint = float | tuple[float, ...] | dict


@dataclass(frozen=True)
class MotorsConfig:
    """``[robot.motors]``: the DC motors (eqs. 5-7); each entry a number (every joint), a list
    (one per joint) or a table ``joint name -> number``. Empty: the preset's motors (an URDF robot
    needs them all but F)."""

    R_R: PerJoint = _key((), "armature resistance [ohm]", positive=True)
    J_M: PerJoint = _key((), "rotor inertia [kg m^2]", positive=True)
    N_v: PerJoint = _key((), "velocity reduction N_v [-]", positive=True)
    C_M: PerJoint = _key((), "torque constant [N m / A]", positive=True)
    C_E: PerJoint = _key((), "counter-EMF coefficient [V s / rad]", lo=0.0)
    N_m: PerJoint = _key((), "torque reduction N_m [-]", positive=True)
    F: PerJoint = _key((), "viscous friction [N m s / rad] (default 0)", lo=0.0)


@dataclass(frozen=True)
class RobotConfig:
    """``[robot]``: a built-in preset, or a serial chain from a URDF file with its motors."""

    preset: str = _key(
        "paper", "built-in robot, or 'urdf' (set by robot.urdf)", choices=(*PRESETS, "urdf")
    )
    urdf: str = _key("", "URDF file of a serial chain, relative to the config file")
    base: str = _key("", "URDF link fixed to the world ('': the tree's root)")
    tip: str = _key("", "URDF link at the end effector ('': follow the chain)")
    q0: PerJoint = _key((), "rest configuration [m / rad] ((): the preset's, or zeros)")
    gravity: tuple[float, ...] = _key([0.0, 0.0, -9.81], "gravity in the base frame [m/s^2]")
    amplitude: PerJoint = _key(
        (), "reference amplitudes [m / rad] ((): 10 mm prismatic, 0.1 rad revolute)", positive=True
    )
    motors: MotorsConfig = field(default_factory=MotorsConfig)


@dataclass(frozen=True)
class ProblemConfig:
    """``[problem]``: the delay, the training reference and the simulation steps."""

    tau: float = _key(0.2, "delay of the measured state [s]", lo=0.0)
    reference: str = _key("step", "training reference", choices=REFERENCES)
    t1: float = _key(2.0, "training horizon [s]", positive=True)
    dt: float = _key(0.004, "training step [s]", positive=True)
    eval_dt: float = _key(0.001, "step of the evaluation runs [s]", positive=True)
    omega0: float = _key(100.0, "omega0 of the eq. (19) formula gains [rad/s]", positive=True)


@dataclass(frozen=True)
class ObjectiveConfig:
    """``[objective]``: the weight of each loss term and the terms' settings; each weight key
    maps to one typed term of :mod:`jaxdelay.design` (``jaxdelay.app.commands.common.TERMS``)
    and each setting's default is that term's."""

    tracking: float = _key(1.0, "weight of the normalised ISE", lo=0.0)
    effort: float = _key(0.0, "weight of the mean squared voltage", lo=0.0)
    voltage: float = _key(0.0, "weight of the voltage-limit excess", lo=0.0)
    abscissa: float = _key(0.0, "weight of the spectral-abscissa hinge [s]", lo=0.0)
    theorem1: float = _key(0.0, "weight of the Theorem-1 margin hinge", lo=0.0)
    fts: float = _key(0.0, "weight of the exact-FTS margin hinge", lo=0.0)
    fts_target: float = _key(
        _default_of(FTSMargin, "horizon"), "exact FTS: horizon the fts term asks for [s]",
        positive=True,
    )  # fmt: skip
    fts_norm: str = _key(
        "sup", "exact FTS: norm of the initial function, 'sup' (the paper's Definition 3: "
        "alpha, beta bound norms) or 'm2' (L2 history: alpha, beta bound squared norms)",
        choices=("sup", "m2"),
    )  # fmt: skip
    fts_sharpness: float = _key(
        _default_of(FTSMargin, "sharpness"), "exact FTS: sharpness p of the smooth hinge "
        "(0: the exact hinge)", lo=0.0,
    )  # fmt: skip
    u_scale: float = _key(
        _default_of(Effort, "u_scale"), "voltage scale of the effort term [V]", positive=True
    )
    u_max: float = _key(_default_of(VoltageExcess, "u_max"), "voltage limit [V]", positive=True)
    alpha: float = _key(
        _default_of(Theorem1Margin, "alpha"), "Theorem 1 and FTS: bound on the initial function "
        "(Theorem 1 and fts_norm = 'm2': its squared norm)", positive=True,
    )  # fmt: skip
    beta: float = _key(
        _default_of(Theorem1Margin, "beta"), "Theorem 1 and FTS: bound on the state "
        "(Theorem 1 and fts_norm = 'm2': its squared norm)", positive=True,
    )  # fmt: skip
    t_final: float = _key(
        _default_of(Theorem1Margin, "t_final"), "Theorem 1: time of the margin [s]", lo=0.0
    )
    abscissa_target: float = _key(
        _default_of(AbscissaHinge, "target"), "decay rate the abscissa term asks for [1/s]",
        lo=0.0,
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

    steps: int = _key(_default_of(minimize, "max_steps"), "adam step budget", lo=1)
    learning_rate: float = _key(
        _default_of(learn_scan, "learning_rate"), "adam learning rate (log-gains)", positive=True
    )
    b1: float = _key(
        _default_of(minimize, "b1"),
        "adam momentum (first-moment decay; 0.5 halves the steps)",
        lo=0.0,
    )
    patience: int = _key(15, "early stop after this many steps without progress", lo=1)
    rtol: float = _key(1e-3, "relative improvement that counts as progress", lo=0.0)
    clip_norm: float = _key(
        _default_of(minimize, "clip_norm"), "gradient clipping (global norm)", positive=True
    )
    checkpoint_every: int = _key(
        _default_of(minimize, "checkpoint_every"), "steps between optimizer.ckpt checkpoints", lo=1
    )
    td_init: float = _key(0.1, "initial derivative time Kv / Kp [s]", positive=True)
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
    num: int = _key(256, "number of delays", lo=1)
    chunk: int = _key(64, "delays per saved chunk (resume granularity)", lo=1)
    t1: float = _key(2.0, "horizon of the swept simulations [s]", positive=True)
    dt: float = _key(0.002, "step of the swept simulations [s]", positive=True)
    learned: str = _key("", "optimize/compare run directory whose gains are swept too ('': none)")
    reoptimize: int = _key(0, "delays at which the gains are re-optimised (0: skip)", lo=0)
    reoptimize_steps: int = _key(60, "adam steps of each re-optimisation", lo=1)
    map_kp: tuple[float, ...] = _key([1.0, 2.0, 4.0, 8.0, 16.0], "Kp / (N_v C_E) grid [rad/s]",
                                     lo=0.0)  # fmt: skip
    map_kv: tuple[float, ...] = _key([0.0, 0.1, 0.3, 1.0], "Kv / (N_v C_E) grid", lo=0.0)


@dataclass(frozen=True)
class CompareConfig:
    """``[compare]``: the references both gain sets are evaluated on, and their delay sweep."""

    references: tuple[str, ...] = _key(list(REFERENCES), "references evaluated", choices=REFERENCES)
    sweep_num: int = _key(32, "delays in the robustness sweep of both gain sets", lo=1)
    sweep_tau_max: float = _key(0.4, "largest delay of that sweep [s]", lo=0.0)


@dataclass(frozen=True)
class Config:
    """A resolved configuration: one frozen dataclass per TOML section."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    problem: ProblemConfig = field(default_factory=ProblemConfig)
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


def _check_number(where: str, kind: type, rules: dict, v):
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
        _fail(where, f"must be > 0, got {v!r}")
    if rules.get("lo") is not None and v < rules["lo"]:
        _fail(where, f"must be >= {rules['lo']}, got {v!r}")
    if rules.get("hi") is not None and v > rules["hi"]:
        _fail(where, f"must be <= {rules['hi']}, got {v!r}")
    return v


def _check_str(where: str, rules: dict, v):
    if not isinstance(v, str):
        _fail(where, f"expected a string, got {type(v).__name__} {v!r}")
    if rules.get("choices") and v not in rules["choices"]:
        _fail(where, f"must be one of {list(rules['choices'])}, got {v!r}")
    return v


def _check_list(where: str, item: type, rules: dict, v):
    if not isinstance(v, list | tuple) or not v:
        _fail(where, f"expected a non-empty list, got {v!r}")
    check = _check_str if item is str else lambda w, r, x: _check_number(w, item, r, x)
    return tuple(check(f"{where}[{i}]", rules, x) for i, x in enumerate(v))


def _check_per_joint(where: str, rules: dict, v):
    """A number, a list of numbers or a table ``joint -> number`` (joints checked later)."""
    if isinstance(v, dict):
        if not v:
            _fail(where, "expected a number, a list or a table joint = number; got {}")
        return {str(k): _check_number(f"{where}.{k}", float, rules, x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return () if not v else _check_list(where, float, rules, v)
    return _check_number(where, float, rules, v)


def _check_value(where: str, kind, rules: dict, v):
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
            _fail(f"{where}.{key}", f"unknown key; allowed: {names}")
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

    ``robot.urdf`` is made absolute here, relative to the config file (or to the working
    directory for an override or no file), so that a run directory records which file it used.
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
    if isinstance(robot, dict) and robot.get("urdf"):
        if robot.get("preset", "urdf") != "urdf":
            _fail("robot.preset", f"give robot.preset or robot.urdf, not both (urdf = "
                                  f"{robot['urdf']!r}, preset = {robot['preset']!r})")  # fmt: skip
        robot["preset"] = "urdf"
        if isinstance(robot["urdf"], str):
            urdf = Path(robot["urdf"])
            robot["urdf"] = str(urdf if urdf.is_absolute() else (
                base_dir if urdf_in_file else Path.cwd()) / urdf)  # fmt: skip
    elif isinstance(robot, dict) and robot.get("preset") == "urdf":
        _fail("robot.urdf", "robot.preset = 'urdf' needs robot.urdf = \"path/to/robot.urdf\"")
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
    return tomli_w.dumps(_drop_empty(config.to_dict()))
