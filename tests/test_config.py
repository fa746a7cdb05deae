"""Run configurations: defaults, TOML files, overrides, and errors that name the key."""

import inspect

import pytest

from jaxdelay.app.config import Config, ConfigError, dumps, parse_override, resolve
from jaxdelay.design import AbscissaHinge, DesignProblem, Effort, Theorem1Margin, VoltageExcess
from jaxdelay.optimize import minimize


def test_defaults_round_trip_through_toml(tmp_path):
    config = resolve()
    assert config == Config()
    f = tmp_path / "c.toml"
    f.write_text(dumps(config))
    assert resolve(f) == config
    urdf = resolve(None, [("robot", "urdf", "experiments/robots/arm6.urdf"),
                          ("robot", "motors.N_v", [100.0] * 6),
                          *[("robot", f"motors.{k}", 1.0) for k in ("R_R", "J_M", "C_M", "C_E",
                                                                    "N_m")]])  # fmt: skip
    f.write_text(dumps(urdf))
    assert resolve(f) == urdf and urdf.robot.preset == "urdf"


def test_defaults_are_those_of_the_configured_functions():
    def default(f, name):
        return inspect.signature(f).parameters[name].default

    o = resolve().objective
    assert (o.u_scale, o.u_max) == (default(Effort, "u_scale"), default(VoltageExcess, "u_max"))
    assert (o.alpha, o.beta, o.t_final) == tuple(
        default(Theorem1Margin, k) for k in ("alpha", "beta", "t_final")
    )
    assert (o.abscissa_target, o.N) == (
        default(AbscissaHinge, "target"),
        default(DesignProblem, "N"),
    )
    assert resolve().optimize.steps == inspect.signature(minimize).parameters["max_steps"].default


def test_file_then_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[problem]\ntau = 0.1\nreference = "sinusoid"\n[sweep]\nnum = 8\n')
    config = resolve(f, [parse_override("sweep.num=16"), ("problem", "tau", 0.05)])
    assert config.problem.tau == 0.05
    assert config.problem.reference == "sinusoid"
    assert config.sweep.num == 16
    assert config.optimize.steps == Config().optimize.steps
    assert parse_override("compare.references=['step']") == ("compare", "references", ["step"])
    assert parse_override("problem.reference=step") == ("problem", "reference", "step")


@pytest.mark.parametrize(
    "overrides, match",
    [
        ([("problme", "tau", 0.1)], "'problme': unknown section"),
        ([("problem", "tua", 0.1)], "'problem.tua': unknown key"),
        ([("problem", "tau", -0.1)], "'problem.tau': must be >= 0"),
        ([("problem", "tau", "fast")], "'problem.tau': expected a number"),
        ([("problem", "dt", 0.0)], "'problem.dt': must be > 0"),
        ([("problem", "dt", 5.0)], "'problem.dt': must be <= problem.t1"),
        ([("optimize", "steps", 2.5)], "'optimize.steps': expected an integer"),
        ([("optimize", "steps", True)], "'optimize.steps': expected a number"),
        ([("sweep", "num", 0)], "'sweep.num': must be >= 1"),
        ([("sweep", "tau_max", 0.1), ("sweep", "tau_min", 0.2)], "'sweep.tau_max'"),
        ([("sweep", "map_kp", [])], "'sweep.map_kp': expected a non-empty list"),
        ([("sweep", "map_kv", [0.1, -1.0])], r"'sweep.map_kv\[1\]': must be >= 0"),
        ([("compare", "references", ["step", "circle"])], r"'compare.references\[1\]'"),
        ([("problem", "reference", "circle")], "'problem.reference': must be one of"),
        ([("objective", "tracking", float("nan"))], "'objective.tracking': must be finite"),
        ([("robot", "preset", "puma")], r"'robot.preset': must be one of \['paper', 'urdf'\]"),
        ([("robot", "motors.N_q", 1.0)], r"'robot.motors.N_q': unknown key; allowed: \['R_R'"),
        ([("robot", "motors.R_R", -1.0)], "'robot.motors.R_R': must be > 0"),
        ([("robot", "preset", "urdf")], "'robot.urdf': robot.preset = 'urdf' needs robot.urdf"),
        (
            [("robot", "urdf", "a.urdf"), ("robot", "preset", "paper")],
            "'robot.preset': give robot.preset or robot.urdf, not both",
        ),
        ([("robot", "urdf", "a.urdf")], r"'robot.motors.R_R': a URDF robot needs its DC motors"),
    ],
)
def test_bad_values_name_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        resolve(None, overrides)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        resolve(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[problem\ntau = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        resolve(bad)
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("tau=0.1")


def test_objective_weights_map_to_typed_terms():
    from jaxdelay.app.commands.common import TERMS, Problem
    from jaxdelay.design import AbstractTerm

    weights = {"tracking": 0.5, "effort": 0.1, "voltage": 0.2, "abscissa": 3.0, "theorem1": 0.0,
               "fts": 0.0, "delay_margin": 0.0}  # fmt: skip
    config = resolve(None, [("objective", k, v) for k, v in weights.items()])
    terms = Problem.of(config).design("step").terms
    assert all(isinstance(t, AbstractTerm) for t in terms)
    assert {k: t.weight for k, t in zip(TERMS, terms, strict=True)} == weights
    with pytest.raises(ConfigError, match="'objective': at least one of"):
        Problem.of(resolve(None, [("objective", "tracking", 0.0)])).design("step")
