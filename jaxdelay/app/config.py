"""Run configurations for ``jaxdelay optimize | sweep | compare``: a TOML file plus overrides.

A configuration is a table of sections (:data:`SCHEMA`); every key has a type, a default and an
allowed range. :func:`resolve` merges the defaults, a TOML file and ``section.key=value``
overrides, and checks everything before any output is written: an unknown section or key, a
value of the wrong type or one out of range raises :class:`ConfigError` naming the key.
:func:`dumps` writes the resolved configuration back as TOML (stored in each run directory, and
compared on a rerun to decide whether to resume).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["REFERENCES", "SCHEMA", "ConfigError", "Key", "dumps", "parse_override", "resolve"]

#: reference names (see :func:`jaxdelay.paper.references.paper_reference`)
REFERENCES = ("step", "sinusoid", "cartesian", "step-reversed", "sinusoid-fast")


#: fewest simulation steps a horizon may be cut into (problem.dt, problem.eval_dt, sweep.dt)
MIN_STEPS = 10


class ConfigError(ValueError):
    """A configuration that cannot be run; the message names the key."""


@dataclass(frozen=True)
class Key:
    """One configuration key: type (``float``, ``int``, ``str``, ``bool``, ``list[float]``,
    ``list[str]``), default, and range (``lo``/``hi`` inclusive bounds, ``positive``: > 0,
    ``choices``), with a one-line meaning."""

    type: str
    default: object
    help: str
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    choices: tuple | None = None


SCHEMA: dict[str, dict[str, Key]] = {
    "problem": {
        "preset": Key("str", "paper", "robot preset", choices=("paper",)),
        "tau": Key("float", 0.2, "delay of the measured state [s]", lo=0.0),
        "reference": Key("str", "step", "training reference", choices=REFERENCES),
        "t1": Key("float", 2.0, "training horizon [s]", positive=True),
        "dt": Key("float", 0.004, "training step [s]", positive=True),
        "eval_dt": Key("float", 0.001, "step of the evaluation runs [s]", positive=True),
        "omega0": Key(
            "float", 100.0, "omega0 of the eq. (19) formula gains [rad/s]", positive=True
        ),
    },
    "objective": {
        "tracking": Key("float", 1.0, "weight of the normalised ISE", lo=0.0),
        "effort": Key("float", 0.0, "weight of the mean squared voltage", lo=0.0),
        "voltage": Key("float", 0.0, "weight of the voltage-limit excess", lo=0.0),
        "abscissa": Key("float", 0.0, "weight of the spectral-abscissa hinge [s]", lo=0.0),
        "theorem1": Key("float", 0.0, "weight of the Theorem-1 margin hinge", lo=0.0),
        "fts": Key("float", 0.0, "weight of the exact-FTS margin hinge", lo=0.0),
        "fts_target": Key(
            "float", 1.0, "exact FTS: horizon the fts term asks for [s]", positive=True
        ),
        "u_scale": Key("float", 1.0, "voltage scale of the effort term [V]", positive=True),
        "u_max": Key("float", 24.0, "voltage limit [V]", positive=True),
        "alpha": Key("float", 1.0, "Theorem 1: bound on the initial squared norm", positive=True),
        "beta": Key("float", 2.0, "Theorem 1: bound on the state's squared norm", positive=True),
        "t_final": Key("float", 0.0, "Theorem 1: time of the margin [s]", lo=0.0),
        "abscissa_target": Key("float", 0.0, "decay rate the abscissa term asks for [1/s]", lo=0),
        "N": Key("int", 24, "Chebyshev degree of the spectrum", lo=4, hi=200),
    },
    "optimize": {
        "steps": Key("int", 200, "adam step budget", lo=1),
        "learning_rate": Key("float", 0.3, "adam learning rate (log-gains)", positive=True),
        "patience": Key("int", 15, "early stop after this many steps without progress", lo=1),
        "rtol": Key("float", 1e-3, "relative improvement that counts as progress", lo=0.0),
        "clip_norm": Key("float", 1.0, "gradient clipping (global norm)", positive=True),
        "checkpoint_every": Key("int", 10, "steps between optimizer.ckpt checkpoints", lo=1),
        "td_init": Key("float", 0.1, "initial derivative time Kv / Kp [s]", positive=True),
        "parametrization": Key(
            "str",
            "derivative-time",
            "optimised variables: log(Kp, Kv/Kp) or log(Kp, Kv)",
            choices=("derivative-time", "gains"),
        ),
    },
    "sweep": {
        "tau_min": Key("float", 0.0, "smallest delay [s]", lo=0.0),
        "tau_max": Key("float", 0.4, "largest delay [s]", lo=0.0),
        "num": Key("int", 256, "number of delays", lo=1),
        "chunk": Key("int", 64, "delays per saved chunk (resume granularity)", lo=1),
        "t1": Key("float", 2.0, "horizon of the swept simulations [s]", positive=True),
        "dt": Key("float", 0.002, "step of the swept simulations [s]", positive=True),
        "learned": Key("str", "", "optimize run directory whose gains are swept too ('': none)"),
        "reoptimize": Key("int", 0, "delays at which the gains are re-optimised (0: skip)", lo=0),
        "reoptimize_steps": Key("int", 60, "adam steps of each re-optimisation", lo=1),
        "map_kp": Key("list[float]", [1.0, 2.0, 4.0, 8.0, 16.0], "Kp / (N_v C_E) grid [rad/s]"),
        "map_kv": Key("list[float]", [0.0, 0.1, 0.3, 1.0], "Kv / (N_v C_E) grid"),
    },
    "compare": {
        "references": Key(
            "list[str]", list(REFERENCES), "references evaluated", choices=REFERENCES
        ),
        "sweep_num": Key("int", 32, "delays in the robustness sweep of both gain sets", lo=1),
        "sweep_tau_max": Key("float", 0.4, "largest delay of that sweep [s]", lo=0.0),
    },
}


def _fail(where: str, msg: str):
    raise ConfigError(f"config key '{where}': {msg}")


def _check_number(where: str, key: Key, v):
    if isinstance(v, bool) or not isinstance(v, int | float):
        _fail(where, f"expected a number, got {type(v).__name__} {v!r}")
    if key.type == "int":
        if isinstance(v, float) and not v.is_integer():
            _fail(where, f"expected an integer, got {v!r}")
        v = int(v)
    else:
        v = float(v)
    if not math.isfinite(v):
        _fail(where, f"must be finite, got {v!r}")
    if key.positive and not v > 0:
        _fail(where, f"must be > 0, got {v!r}")
    if key.lo is not None and v < key.lo:
        _fail(where, f"must be >= {key.lo}, got {v!r}")
    if key.hi is not None and v > key.hi:
        _fail(where, f"must be <= {key.hi}, got {v!r}")
    return v


def _check_value(where: str, key: Key, v):
    if key.type in ("float", "int"):
        return _check_number(where, key, v)
    if key.type == "str":
        if not isinstance(v, str):
            _fail(where, f"expected a string, got {type(v).__name__} {v!r}")
        if key.choices and v not in key.choices:
            _fail(where, f"must be one of {list(key.choices)}, got {v!r}")
        return v
    if key.type == "bool":
        if not isinstance(v, bool):
            _fail(where, f"expected true or false, got {v!r}")
        return v
    if not isinstance(v, list) or not v:
        _fail(where, f"expected a non-empty list, got {v!r}")
    item = Key(key.type[5:-1], None, "", lo=key.lo, hi=key.hi, choices=key.choices)
    if item.type == "float" and item.lo is None:
        item = Key("float", None, "", lo=0.0)
    return [_check_value(f"{where}[{i}]", item, x) for i, x in enumerate(v)]


def parse_override(text: str) -> tuple[str, str, object]:
    """``"section.key=value"`` (value in TOML syntax; a bare word is a string)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    name, raw = text.split("=", 1)
    section, key = name.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return section, key, value


def resolve(path: str | Path | None = None, overrides=()) -> dict:
    """Defaults, then the TOML file ``path``, then ``overrides`` ``[(section, key, value)]``.

    Returns ``{section: {key: value}}`` with every key of :data:`SCHEMA`, checked.
    """
    given: dict = {}
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            given = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from e
        except UnicodeDecodeError as e:
            raise ConfigError(
                f"config file {str(path)!r} is not UTF-8 text (byte {e.start}: {e.reason}); "
                "TOML files are UTF-8"
            ) from e
    given = {s: dict(v) if isinstance(v, dict) else v for s, v in given.items()}
    for section, key, value in overrides:
        given.setdefault(section, {})
        if not isinstance(given[section], dict):
            _fail(section, "must be a table")
        given[section][key] = value
    out = {}
    for section, table in given.items():
        if section not in SCHEMA:
            _fail(section, f"unknown section; allowed: {list(SCHEMA)}")
        if not isinstance(table, dict):
            _fail(section, "must be a table [section]")
        for key in table:
            if key not in SCHEMA[section]:
                _fail(f"{section}.{key}", f"unknown key; allowed: {list(SCHEMA[section])}")
    for section, keys in SCHEMA.items():
        out[section] = {}
        for name, key in keys.items():
            where = f"{section}.{name}"
            value = given.get(section, {}).get(name, key.default)
            out[section][name] = _check_value(where, key, value)
    sw = out["sweep"]
    if sw["tau_max"] < sw["tau_min"]:
        _fail("sweep.tau_max", f"must be >= sweep.tau_min = {sw['tau_min']}, got {sw['tau_max']}")
    for section, t1, dt in (
        ("problem", "t1", "dt"),
        ("problem", "t1", "eval_dt"),
        ("sweep", "t1", "dt"),
    ):
        # at least MIN_STEPS steps per horizon: fewer would train or evaluate on a trajectory
        # of a handful of points (dt = t1 once gave a single step and a loss of 3e-10)
        if out[section][dt] > out[section][t1] / MIN_STEPS * (1 + 1e-12):
            _fail(
                f"{section}.{dt}",
                f"must be <= {section}.{t1} / {MIN_STEPS} = {out[section][t1] / MIN_STEPS:g} "
                f"(at least {MIN_STEPS} steps over the horizon), got {out[section][dt]!r}",
            )
    return out


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def dumps(config: dict) -> str:
    """TOML text of a resolved configuration (``tomllib.loads(dumps(c)) == c``)."""
    lines = []
    for section, table in config.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)
