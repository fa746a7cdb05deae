"""Run configurations: defaults, TOML files, overrides, and errors that name the key."""

import tomllib

import pytest

from jaxdelay.app.config import SCHEMA, ConfigError, dumps, parse_override, resolve


def test_defaults_cover_the_schema_and_round_trip_through_toml(tmp_path):
    config = resolve()
    assert set(config) == set(SCHEMA)
    assert all(set(config[s]) == set(SCHEMA[s]) for s in SCHEMA)
    assert tomllib.loads(dumps(config)) == config


def test_file_then_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[problem]\ntau = 0.1\nreference = "sinusoid"\n[sweep]\nnum = 8\n')
    config = resolve(f, [parse_override("sweep.num=16"), ("problem", "tau", 0.05)])
    assert config["problem"]["tau"] == 0.05
    assert config["problem"]["reference"] == "sinusoid"
    assert config["sweep"]["num"] == 16
    assert config["optimize"]["steps"] == SCHEMA["optimize"]["steps"].default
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
