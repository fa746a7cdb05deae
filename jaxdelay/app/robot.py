"""The robot of a configuration's ``[robot]`` section: the paper preset or a URDF chain with motors.

:func:`build_robot` turns a :class:`~jaxdelay.app.config.RobotConfig` into a :class:`Robot`
(plant, rest configuration ``q0``, reference amplitudes, joint names). Every error is a
:class:`~jaxdelay.app.config.ConfigError` naming the key, and the file and the joint where there
is one: a missing or unreadable URDF, a tree that is not a serial chain, a joint name the robot
does not have, a per-joint value of the wrong length.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxdelay.app.config import MOTOR_KEYS, ConfigError, RobotConfig
from jaxdelay.model.actuator import DCMotors
from jaxdelay.model.plant import Plant
from jaxdelay.model.urdf import load_urdf
from jaxdelay.paper.printed import PAPER_Q0
from jaxdelay.paper.references import AMPLITUDE
from jaxdelay.paper.robot import paper_motors, paper_plant

__all__ = ["Robot", "build_robot", "default_amplitude", "per_joint_values"]

#: the paper's joints have no names; configs address them as q1..q5
PAPER_JOINTS = tuple(f"q{i + 1}" for i in range(len(PAPER_Q0)))


@dataclass(frozen=True, eq=False)
class Robot:
    """A configured robot. ``name``: ``"paper"`` or the URDF file's name."""

    name: str
    plant: Plant
    q0: jnp.ndarray
    amplitude: np.ndarray
    joint_names: tuple[str, ...]

    @property
    def n(self) -> int:
        return self.plant.n


def default_amplitude(joint_types) -> np.ndarray:
    """The paper's rule for reference amplitudes: 10 mm for prismatic, 0.1 rad for revolute."""
    return np.array([0.01 if t == "P" else 0.1 for t in joint_types])


def _per_joint(where: str, value, names: tuple[str, ...], source: str, missing=None):
    """``(n,)`` values from a number, a list of n numbers or a table joint name -> number.

    ``missing``: the value of a joint a table leaves out (None: every joint must be given).
    """
    n = len(names)
    if isinstance(value, dict):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise ConfigError(
                f"config key '{where}.{unknown[0]}': {source} has no joint {unknown[0]!r}; its "
                f"joints: {list(names)}"
            )
        absent = [k for k in names if k not in value]
        if absent and missing is None:
            raise ConfigError(
                f"config key '{where}': no value for joint(s) {absent} of {source} (give every "
                "joint, a single number or a list)"
            )
        return np.array([value.get(k, missing) for k in names], float)
    if isinstance(value, tuple):
        if len(value) != n:
            raise ConfigError(
                f"config key '{where}': {len(value)} values for the {n} joints of {source} "
                f"{list(names)}"
            )
        return np.array(value, float)
    return np.full(n, float(value))


def per_joint_values(where: str, value, robot: Robot) -> np.ndarray:
    """``(n,)`` values of a per-joint config key ``where`` (a number, a list of n numbers or a
    table joint name -> number) for ``robot``'s joints; errors name the key and the joints."""
    source = "the paper robot" if robot.name == "paper" else robot.name
    return _per_joint(where, value, tuple(robot.joint_names), source)


def _paper(rc: RobotConfig) -> Robot:
    plant = paper_plant(gravity=tuple(rc.gravity))
    names, source = PAPER_JOINTS, "the paper robot"
    rows = {
        k: _per_joint(f"robot.motors.{k}", getattr(rc.motors, k), names, source)
        for k in MOTOR_KEYS
        if getattr(rc.motors, k) != ()
    }
    if rows:  # replace whole rows of Table 2 (F is not in it: the friction argument)
        friction = rows.pop("F", None)
        plant = Plant(plant.chain, paper_motors(friction, **rows), plant.transfer)
    q0 = PAPER_Q0 if rc.q0 == () else _per_joint("robot.q0", rc.q0, names, source, 0.0)
    amp = AMPLITUDE if rc.amplitude == () else _per_joint("robot.amplitude", rc.amplitude,
                                                           names, source)  # fmt: skip
    return Robot("paper", plant, jnp.asarray(q0, float), np.asarray(amp, float), names)


def _urdf(rc: RobotConfig) -> Robot:
    path = Path(rc.urdf_path)  # robot.urdf as written, from the config file's directory
    if path.is_dir():
        raise ConfigError(f"config key 'robot.urdf': {str(path)!r} is a directory, not a URDF file")
    if not path.is_file():
        raise ConfigError(f"config key 'robot.urdf': file {str(path)!r} does not exist")
    try:
        robot = load_urdf(
            str(path), base=rc.base or None, tip=rc.tip or None, gravity=tuple(rc.gravity)
        )
    except ValueError as e:  # the message names the file and the joint or link
        raise ConfigError(f"config key 'robot.urdf': {e}") from None
    except OSError as e:  # still an OSError: a file that cannot be read (exit code 1)
        raise type(e)(e.errno, f"config key 'robot.urdf': cannot read {str(path)!r}: "
                      f"{e.strerror or e}") from None  # fmt: skip
    names, source = robot.joint_names, path.name
    rows = {}
    for k in MOTOR_KEYS:
        v = getattr(rc.motors, k)
        rows[k] = 0.0 if v == () else _per_joint(f"robot.motors.{k}", v, names, source)
    try:
        motors = DCMotors(**rows, n=len(names))
    except ValueError as e:
        raise ConfigError(f"config key 'robot.motors': {e}") from None
    q0 = np.zeros(len(names)) if rc.q0 == () else _per_joint("robot.q0", rc.q0, names, source,
                                                             0.0)  # fmt: skip
    lo, hi = robot.limits.lower, robot.limits.upper
    outside = [(nm, float(q), float(a), float(b)) for nm, q, a, b in zip(names, q0, lo, hi)
               if not a <= q <= b]  # fmt: skip
    if outside:
        nm, q, a, b = outside[0]
        raise ConfigError(
            f"config key 'robot.q0': joint {nm!r} of {source} at {q} is outside its URDF limits "
            f"[{a}, {b}]"
        )
    amp = (default_amplitude(robot.chain.joint_types) if rc.amplitude == ()
           else _per_joint("robot.amplitude", rc.amplitude, names, source))  # fmt: skip
    return Robot(source, Plant(robot.chain, motors), jnp.asarray(q0, float), amp, names)


def build_robot(rc: RobotConfig) -> Robot:
    """The robot a ``[robot]`` section describes (checked; errors name the key)."""
    return _urdf(rc) if rc.preset == "urdf" else _paper(rc)
