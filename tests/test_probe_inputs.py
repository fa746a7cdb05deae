"""What happens when... (the second probe's inputs): each value or file that passed the checks
and failed midway, or failed naming the wrong thing, one cheap case each; each a README row.

Every case states what the user sees (an exception type and the words of its message) and checks
it. None compiles a robot loop: the cases resolve a configuration, parse a URDF, build a
controller, or run the CLI on a command that fails before any computation (and must leave no
``config.toml`` behind). The ``id`` of each case is the README table's first column.
"""

from __future__ import annotations

import re
from pathlib import Path

import jax.numpy as jnp
import pytest

from jaxdelay.app import cli
from jaxdelay.app.config import ConfigError, parse_override, resolve
from jaxdelay.app.robot import build_robot
from jaxdelay.control import DelayedPD
from jaxdelay.model import load_urdf

ROOT = Path(__file__).parent.parent
#: every URDF the project ships: the plausibility checks must not refuse any of them
SHIPPED = [ROOT / "experiments" / "robots" / "arm6.urdf", *sorted((ROOT / "tests" / "data").glob(
    "*.urdf"))]  # fmt: skip
MOTORS = dict(R_R=0.573, J_M=1.81e-5, C_M=0.0404, C_E=0.0405, N_v=101.0, N_m=101.0)
INERTIA = 'ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"'
LIMIT = '<limit lower="-1" upper="1" effort="10" velocity="1"/>'


def _two_link(inertia: str = INERTIA, mass: str = "1", limit: str = LIMIT) -> str:
    """base -> a -> b with revolute joints j1, j2: the link 'a' and joint 'j1' carry the edits."""

    def link(name, m=mass, i=inertia):
        return f'<link name="{name}"><inertial><mass value="{m}"/><inertia {i}/></inertial></link>'

    def joint(name, parent, child, lim):
        return (
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child '
            f'link="{child}"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>{lim}</joint>'
        )

    links = link("base", "1", INERTIA) + link("a") + link("b", "1", INERTIA)
    joints = joint("j1", "base", "a", limit) + joint("j2", "a", "b", LIMIT)
    return f'<robot name="probe">{links}{joints}</robot>'


def _resolve(*sets):
    return lambda tmp: resolve(None, [parse_override(s) for s in sets])


def _urdf_file(text: str | bytes, name: str = "probe.urdf"):
    """load_urdf of a file holding ``text``."""

    def run(tmp):
        f = tmp / name
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        return load_urdf(f)

    return run


def _urdf_robot(path_of):
    """build_robot of a config whose robot.urdf is ``path_of(tmp)``, with complete motors."""

    def run(tmp):
        sets = [("robot", "urdf", str(path_of(tmp)))]
        sets += [("robot", f"motors.{k}", v) for k, v in MOTORS.items()]
        return build_robot(resolve(None, sets).robot)

    return run


def _inverted_limit_robot(tmp):
    f = tmp / "probe.urdf"
    f.write_text(_two_link(limit='<limit lower="1" upper="-1" effort="10" velocity="1"/>'))
    return _urdf_robot(lambda t: f)(tmp)


_TRIANGLE = 'ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="1.0"'
_HUGE = 'ixx="1e300" ixy="0" ixz="0" iyy="1e300" iyz="0" izz="1e300"'
_NOT_UTF8 = _two_link().replace('name="probe"', 'name="r\xe9"').encode("latin-1")

# (id, what the user sees, action(tmp), exception, message pattern)
RAISES = [
    ("config: optimize.b1 = 1.0 (adam's range is [0, 1))", "ConfigError naming the key and [0, 1)",
     _resolve("optimize.b1=1.0"), ConfigError, r"'optimize.b1': must be < 1 \(allowed: \[0, 1\)\)"),
    ("config: optimize.b1 = 5.0", "ConfigError naming the key and [0, 1)",
     _resolve("optimize.b1=5.0"), ConfigError, r"'optimize.b1': must be < 1 .*got 5.0"),
    ("config: robot.motors.C_E = 0 (no back-EMF)",
     "ConfigError naming the key, the range and why (gains in units of N_v C_E)",
     _resolve("robot.motors.C_E=0"), ConfigError,
     r"'robot.motors.C_E': must be > 0 \(allowed: \[1e-12, 1e\+09\]\), got 0.0; no back-EMF"),
    ("config: one joint's C_E = 0 in a list", "ConfigError naming the entry",
     _resolve("robot.motors.C_E=[2e-3, 0, 4e-4, 4e-4, 3e-3]"), ConfigError,
     r"'robot.motors.C_E\[1\]': must be > 0"),
    ("config: a motor constant of 1e-300 (J_M)", "ConfigError with the range",
     _resolve("robot.motors.J_M=1e-300"), ConfigError,
     r"'robot.motors.J_M': must be >= 1e-12 \(allowed: \[1e-12, 1e\+09\]\), got 1e-300"),
    ("config: a motor constant of 1e300 (R_R)", "ConfigError with the range",
     _resolve("robot.motors.R_R=1e300"), ConfigError, r"'robot.motors.R_R': must be <= 1e\+09"),
    ("config: optimize.steps = 1e9", "ConfigError with the range [1, 100000]",
     _resolve("optimize.steps=1000000000"), ConfigError,
     r"'optimize.steps': must be <= 100000 \(allowed: \[1, 100000\]\), got 1000000000"),
    ("config: sweep.num = 1e9", "ConfigError with the range [1, 100000]",
     _resolve("sweep.num=1e9"), ConfigError, r"'sweep.num': must be <= 100000 \(allowed"),
    ("config: compare.sweep_num = 1e9", "ConfigError with the range [1, 100000]",
     _resolve("compare.sweep_num=1e9"), ConfigError, r"'compare.sweep_num': must be <= 100000"),
    ("config: sweep.reoptimize_steps = 1e9", "ConfigError with the range",
     _resolve("sweep.reoptimize_steps=1e9"), ConfigError, r"'sweep.reoptimize_steps': must be <="),
    ("config: a weight of 1e300", "ConfigError with the range [0, 1e12]",
     _resolve("objective.tracking=1e300"), ConfigError,
     r"'objective.tracking': must be <= 1e\+12 \(allowed: \[0, 1e\+12\]\), got 1e\+300"),
    ("config: an FTS horizon of 1e6 s", "ConfigError with the range",
     _resolve("objective.fts_target=1e6"), ConfigError, r"'objective.fts_target': must be <= 100"),
    ("config: a learning rate of 1e300", "ConfigError with the range",
     _resolve("optimize.learning_rate=1e300"), ConfigError,
     r"'optimize.learning_rate': must be <= 10"),
    ("config: a grid entry of 1e300", "ConfigError naming the entry and the range",
     _resolve("sweep.map_kp=[1.0, 1e300]"), ConfigError, r"'sweep.map_kp\[1\]': must be <= 1e\+06"),
    ("config: robot.q0 = 1e300", "ConfigError with the range",
     _resolve("robot.q0=1e300"), ConfigError, r"'robot.q0': must be <= 1000 \(allowed: \[-1000"),
    ("config: robot.gravity = [0, 0]", "ConfigError naming the key and the 3 numbers expected",
     _resolve("robot.gravity=[0, 0]"), ConfigError,
     r"'robot.gravity': expected a list of 3 numbers \(x, y, z .*\), got 2: \[0, 0\]"),
    ("config: robot.gravity of 1e308", "ConfigError naming the key and |g| <= 1000 m/s^2",
     _resolve("robot.gravity=[0, 0, 1e308]"), ConfigError,
     r"'robot.gravity': its norm must be <= 1000 m/s\^2, got 1e\+308"),
    ("URDF: <mass value='inf'>", "ValueError naming the file, the link and the mass",
     _urdf_file(_two_link(mass="inf")), ValueError,
     r"probe.urdf: link 'a': <mass value> must be 0 or in \[1e-09, 1e\+06\] kg; got inf"),
    ("URDF: a mass of 1e-300", "ValueError naming the file, the link and the mass",
     _urdf_file(_two_link(mass="1e-300")), ValueError,
     r"probe.urdf: link 'a': <mass value> must be 0 or in .*got 1e-300"),
    ("URDF: ixx='inf'", "ValueError naming the file, the link and ixx",
     _urdf_file(_two_link(INERTIA.replace('ixx="0.01"', 'ixx="inf"'))), ValueError,
     r"probe.urdf: link 'a': <inertia ixx> must be finite, \|ixx\| <= 1e\+06 kg m\^2; got inf"),
    ("URDF: an inertia of 1e300", "ValueError naming the file, the link and the entry",
     _urdf_file(_two_link(_HUGE)), ValueError, r"link 'a': <inertia ixx> .*got 1e\+300"),
    ("URDF: principal moments (0.001, 0.001, 1) (triangle inequality)",
     "ValueError naming the file, the link and the moments",
     _urdf_file(_two_link(_TRIANGLE)), ValueError,
     r"probe.urdf: link 'a': <inertia> breaks the triangle inequality .*\[0.001, 0.001, 1.0\]"),
    ("URDF: a non-UTF-8 file", "ValueError naming the file and the byte",
     _urdf_file(_NOT_UTF8), ValueError, r"probe.urdf: not UTF-8 text \(byte \d+: "),
    ("URDF: inverted <limit> (lower > upper)", "ValueError naming the file, the joint and both",
     _urdf_file(_two_link(limit='<limit lower="1" upper="-1" effort="10" velocity="1"/>')),
     ValueError, r"probe.urdf: joint 'j1' <limit>: lower=1.0 is above upper=-1.0"),
    ("URDF: a negative effort limit", "ValueError naming the file and the joint",
     _urdf_file(_two_link(limit='<limit lower="-1" upper="1" effort="-10" velocity="1"/>')),
     ValueError, r"probe.urdf: joint 'j1' <limit>: effort=-10.0 must be >= 0"),
    ("URDF: an <origin xyz> of 1e300 m", "ValueError naming the file, the joint and the offset",
     _urdf_file(_two_link().replace('xyz="0 0 0.1"', 'xyz="0 0 1e300"', 1)), ValueError,
     r"probe.urdf: joint 'j1' <origin>: xyz=.* is beyond 10000 m"),
    ("URDF: a path that is a directory", "IsADirectoryError naming it",
     lambda tmp: load_urdf(tmp), IsADirectoryError, r"is a directory, not a file"),
    ("robot: robot.urdf a directory", "ConfigError 'robot.urdf': is a directory",
     _urdf_robot(lambda tmp: tmp), ConfigError, r"'robot.urdf': '.*' is a directory, not a URDF"),
    ("robot: robot.urdf not UTF-8", "ConfigError 'robot.urdf' naming the file and the byte",
     _urdf_robot(lambda tmp: (tmp / "r.urdf").write_bytes(_NOT_UTF8) and tmp / "r.urdf"),
     ConfigError, r"'robot.urdf': .*r.urdf: not UTF-8 text"),
    ("robot: inverted <limit> with robot.q0", "ConfigError 'robot.urdf' naming the joint, not q0",
     _inverted_limit_robot, ConfigError, r"'robot.urdf': .*joint 'j1' <limit>: lower=1.0"),
    ("DelayedPD: Kp of shape (2, 2) for 2 joints", "ValueError with the per-joint shape (2,)",
     lambda tmp: DelayedPD(jnp.ones((2, 2)), jnp.ones(2)), ValueError,
     r"Kp must be a scalar or one gain per joint, shape \(2,\); got shape \(2, 2\)"),
]  # fmt: skip


@pytest.mark.parametrize(
    "action, error, pattern", [c[2:] for c in RAISES], ids=[c[0] for c in RAISES]
)
def test_bad_input_is_refused_naming_the_culprit(tmp_path, action, error, pattern):
    with pytest.raises(error, match=pattern):
        action(tmp_path)


# (id, what the user sees, argv (TMP: the test's directory), exit code, message pattern)
CLI = [
    ("cli: stability with robot.motors.C_E = 0", "one line naming the key, exit 2, no output",
     ["stability", "--out", "TMP/run", "--set", "robot.motors.C_E=0"], 2,
     r"'robot.motors.C_E': must be > 0"),
    ("cli: optimize with optimize.b1 = 1", "one line naming the key, exit 2, no config.toml",
     ["optimize", "--out", "TMP/run", "--set", "optimize.b1=1.0"], 2,
     r"'optimize.b1': must be < 1"),
    ("cli: optimize --steps 1e9", "one line with the range, exit 2, no config.toml",
     ["optimize", "--out", "TMP/run", "--steps", "1000000000"], 2,
     r"'optimize.steps': must be <="),
    ("cli: sweep --num 1e9", "one line with the range, exit 2, no config.toml",
     ["sweep", "--out", "TMP/run", "--num", "1000000000"], 2, r"'sweep.num': must be <= 100000"),
    ("cli: every objective weight 0", "one line naming the weights, exit 2, no config.toml",
     ["optimize", "--out", "TMP/run", "--set", "objective.tracking=0"], 2,
     r"'objective': at least one of \['objective.tracking', .*must be > 0"),
    ("cli: robot.gravity = [0, 0]", "one line naming robot.gravity, exit 2, no config.toml",
     ["optimize", "--out", "TMP/run", "--set", "robot.gravity=[0, 0]"], 2,
     r"'robot.gravity': expected a list of 3"),
]  # fmt: skip


@pytest.mark.parametrize("argv, code, pattern", [c[2:] for c in CLI], ids=[c[0] for c in CLI])
def test_cli_refuses_before_any_work(tmp_path, capsys, argv, code, pattern):
    rc = cli.main([a.replace("TMP", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert re.search(pattern, err[0]), err
    assert not (tmp_path / "run" / "config.toml").exists()
    assert not (tmp_path / "run" / "figures").exists()


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_urdfs_pass_the_plausibility_checks(path):
    """The checks refuse implausible inertials, not real ones (the project's URDFs load; the
    gripper's tree, through one finger)."""
    tip = "finger_left" if path.name == "gripper_arm.urdf" else None
    assert load_urdf(path, tip=tip).chain.n >= 1


def test_point_masses_and_defaults_still_load(tmp_path):
    """A zero inertia tensor (a point mass: I1 + I2 >= I3 holds with equality), a thin rod, a
    flat plate rounded in the file, a zero-mass frame link, a URDF declaring another encoding,
    and every default stay accepted."""
    point = 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"'
    assert load_urdf(_two_link(point)).chain.n == 2
    rod = 'ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0"'  # a thin rod along z
    assert load_urdf(_two_link(rod)).chain.n == 2
    plate = 'ixx="0.00333" ixy="0" ixz="0" iyy="0.00666" iyz="0" izz="0.0100"'  # I3 = I1 + I2,
    assert load_urdf(_two_link(plate)).chain.n == 2  # rounded to 3 digits: within the slack
    frame = _two_link().replace('<mass value="1"/>', '<mass value="0"/>', 1)  # the base's
    assert load_urdf(frame).chain.n == 2
    latin = b'<?xml version="1.0" encoding="ISO-8859-1"?>' + _NOT_UTF8
    assert _urdf_file(latin)(tmp_path).joint_names == ("j1", "j2")
    config = resolve()
    assert config.optimize.b1 < 1 and config.robot.gravity == (0.0, 0.0, -9.81)
    assert resolve(None, [parse_override("optimize.b1=0.0")]).optimize.b1 == 0.0
    assert resolve(None, [parse_override("robot.motors.F=0")]).robot.motors.F == 0.0
