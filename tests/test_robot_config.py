"""The ``[robot]`` section: the paper preset and URDF robots with their motors, and errors that
name the file, the joint and the key. Truths: the URDF chain and the motors built here directly
(``load_urdf``, ``DCMotors``), the paper plant of Tables 1-2."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import ConfigError, parse_override, resolve
from jaxdelay.app.robot import build_robot
from jaxdelay.design import Tracking
from jaxdelay.model import DCMotors, load_urdf
from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.paper.robot import paper_plant

ARM6 = str(Path(__file__).parent.parent / "experiments" / "robots" / "arm6.urdf")
MOTORS = dict(R_R=0.573, J_M=1.81e-5, C_M=0.0404, C_E=0.0405, N_v=101.0, N_m=101.0)
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def _arm6(tmp_path, extra: str = "", motors: str | None = None, name: str = "arm6.toml"):
    """A config file beside a copy of arm6.urdf, so that robot.urdf is relative to it."""
    (tmp_path / "robots").mkdir(exist_ok=True)
    (tmp_path / "robots" / "arm6.urdf").write_text(open(ARM6).read())
    if motors is None:
        motors = "\n".join(f"{k} = {v}" for k, v in MOTORS.items())
    f = tmp_path / name
    f.write_text(f'[robot]\nurdf = "robots/arm6.urdf"\n{extra}\n[robot.motors]\n{motors}\n')
    return f


def test_paper_preset_is_the_paper_plant():
    robot = build_robot(resolve().robot)
    q = jnp.asarray(PAPER_Q0)
    np.testing.assert_array_equal(robot.q0, q)
    np.testing.assert_array_equal(robot.amplitude, AMPLITUDE)
    np.testing.assert_allclose(
        robot.plant.chain.inertia_matrix(q), paper_plant().chain.inertia_matrix(q), rtol=1e-15
    )
    # a Table 2 row replaced from the config, broadcast to the five joints
    tuned = build_robot(resolve(None, [parse_override("robot.motors.N_v=200")]).robot)
    np.testing.assert_array_equal(tuned.plant.motors.N_v, np.full(5, 200.0))
    np.testing.assert_array_equal(tuned.plant.motors.R_R, paper_plant().motors.R_R)


def test_urdf_robot_from_a_config_relative_to_its_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path.parent)  # the URDF is found beside the config, not in the cwd
    f = _arm6(tmp_path, "gravity = [0.0, 0.0, 9.81]\nq0 = {elbow = 0.5}\namplitude = 0.05")
    robot = build_robot(resolve(f).robot)
    ref = load_urdf(ARM6, gravity=(0.0, 0.0, 9.81))
    assert robot.joint_names == JOINTS == ref.joint_names
    q = jnp.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(robot.q0, q)
    np.testing.assert_allclose(
        robot.plant.chain.bias_forces(q, jnp.zeros(6)), ref.chain.bias_forces(q, jnp.zeros(6)),
        rtol=1e-14,
    )  # fmt: skip
    expect = DCMotors(**MOTORS, n=6)
    for k in ("R_R", "J_M", "C_M", "C_E", "N_v", "N_m", "F"):
        np.testing.assert_array_equal(getattr(robot.plant.motors, k), getattr(expect, k), k)
    np.testing.assert_array_equal(robot.amplitude, np.full(6, 0.05))
    # a per-joint list and a table by joint name give the same motors
    listed = _arm6(tmp_path, motors="\n".join(
        [f"{k} = {v}" for k, v in MOTORS.items() if k != "N_v"]
        + ["N_v = [101.0, 101.0, 101.0, 50.0, 50.0, 50.0]"]), name="listed.toml")  # fmt: skip
    by_name = resolve(
        listed, [("robot", "motors.N_v", dict(zip(JOINTS, [101.0] * 3 + [50.0] * 3)))]
    )
    a, b = build_robot(resolve(listed).robot), build_robot(by_name.robot)
    np.testing.assert_array_equal(a.plant.motors.N_v, b.plant.motors.N_v)
    # the reference amplitudes reach the design's scale
    (tracking,) = [
        t for t in Problem.of(resolve(f)).design("step").terms if isinstance(t, Tracking)
    ]
    np.testing.assert_array_equal(tracking.scale, np.full(6, 0.05))


@pytest.mark.parametrize(
    "extra, motors, match",
    [
        ("", "R_R = [0.5, 0.5]", r"'robot.motors.R_R': 2 values for the 6 joints of arm6.urdf"),
        ("q0 = {elbw = 0.1}", None, r"'robot.q0.elbw': arm6.urdf has no joint 'elbw'; its joints"),
        (
            "",
            "R_R = {elbow = 1.0}",
            r"'robot.motors.R_R': no value for joint\(s\) \['shoulder_pan'",
        ),
        ("q0 = {elbow = 7.0}", None, r"'robot.q0': joint 'elbow' of arm6.urdf at 7.0 is outside"),
        ('tip = "nowhere"', None, r"'robot.urdf': .*arm6.urdf.*nowhere"),
        ("", "R_R = 1.0", r"'robot.motors.J_M': a URDF robot needs its DC motors"),
    ],
)
def test_bad_robots_name_the_key_the_file_and_the_joint(tmp_path, extra, motors, match):
    if motors is not None and not motors.startswith("R_R = 1.0"):
        motors = "\n".join([motors, *[f"{k} = {v}" for k, v in MOTORS.items() if k != "R_R"]])
    with pytest.raises(ConfigError, match=match):
        build_robot(resolve(_arm6(tmp_path, extra, motors)).robot)


def test_a_tree_is_not_a_serial_chain(tmp_path):
    link = '<link name="{0}"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" ' \
           'iyy="1" iyz="0" izz="1"/></inertial></link>'  # fmt: skip
    joint = (
        '<joint name="{0}" type="revolute"><parent link="{1}"/><child link="{2}"/>'
        '<axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
    )
    urdf = tmp_path / "fork.urdf"
    urdf.write_text(
        '<robot name="fork">' + link.format("base") + link.format("a") + link.format("b")
        + joint.format("left", "base", "a") + joint.format("right", "base", "b") + "</robot>"
    )  # fmt: skip
    f = tmp_path / "fork.toml"
    f.write_text('[robot]\nurdf = "fork.urdf"\n[robot.motors]\n'
                 + "\n".join(f"{k} = {v}" for k, v in MOTORS.items()))  # fmt: skip
    with pytest.raises(ConfigError, match=r"'robot.urdf': .*fork.urdf.*(branch|tip)"):
        build_robot(resolve(f).robot)
    with pytest.raises(ConfigError, match=r"'robot.urdf': file '.*missing.urdf' does not exist"):
        build_robot(
            resolve(
                None,
                [
                    ("robot", "urdf", str(tmp_path / "missing.urdf")),
                    *[("robot", f"motors.{k}", v) for k, v in MOTORS.items()],
                ],
            ).robot
        )
