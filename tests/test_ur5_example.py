"""The UR5 example of ``experiments/`` (a real arm description, copied from example-robot-data):
the URDF loads as the 6-joint chain the configurations assume, its dynamics agree with
Pinocchio's own parse of the same file, its provenance and licence travel with it, and both
configurations validate. Cheap: no simulation, no optimisation (the end-to-end runs are the
README's commands)."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app.commands.common import Problem
from jaxdelay.app.config import resolve
from jaxdelay.model import load_urdf

try:
    import pinocchio as pin
except ImportError:  # in the test extra; the tests that need no reference still run
    pin = None

EXPERIMENTS = Path(__file__).parent.parent / "experiments"
UR5 = EXPERIMENTS / "robots" / "ur5_robot.urdf"
LICENSE = EXPERIMENTS / "robots" / "LICENSE-example-robot-data"
JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)


def test_ur5_urdf_loads_as_six_revolute_joints():
    robot = load_urdf(UR5)
    assert robot.joint_names == JOINTS
    assert robot.chain.joint_types == ("R",) * 6
    assert robot.base == "world" and robot.tip == "wrist_3_link"
    # the UR5's data sheet values, as the URDF states them
    np.testing.assert_array_equal(robot.limits.effort, [150.0] * 3 + [28.0] * 3)
    # moving links' masses (base_link's 4 kg is fixed to the world and not in the chain)
    links = [3.7, 8.393, 2.275, 1.219, 1.219, 0.1879]
    np.testing.assert_allclose(robot.chain.masses, links, rtol=1e-15)


def test_ur5_source_and_licence_are_stated():
    """Redistribution of the copied file keeps the package's licence text (its condition 1) and
    says where the file comes from."""
    head = UR5.read_text(encoding="utf-8")[:1500]
    assert "example-robot-data 6.0.0" in head and "LICENSE-example-robot-data" in head
    text = LICENSE.read_text(encoding="utf-8")
    assert "Redistribution and use in source and binary forms" in text
    assert "LAAS-CNRS" in text


@pytest.mark.skipif(pin is None, reason="needs pin (Pinocchio), the test extra")
def test_ur5_mass_matrix_and_gravity_match_pinocchio():
    """H(q) and g(q) at random states against Pinocchio's crba and rnea on the same file
    (Pinocchio parses the URDF itself; gravity -9.81 z in both)."""
    robot = load_urdf(UR5)
    model = pin.buildModelFromUrdf(str(UR5))
    assert tuple(model.names[1:]) == JOINTS
    data = model.createData()
    q = np.random.default_rng(5).uniform(-3.0, 3.0, (5, 6))
    H, g = jax.jit(
        jax.vmap(lambda q: (robot.chain.inertia_matrix(q), robot.chain.bias_forces(q, 0 * q)))
    )(jnp.asarray(q))
    for s in range(q.shape[0]):
        M = pin.crba(model, data, q[s]).copy()
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        G = pin.rnea(model, data, q[s], np.zeros(6), np.zeros(6)).copy()
        assert np.max(np.abs(np.asarray(H[s]) - M)) <= 1e-10 * np.max(np.abs(M))
        assert np.max(np.abs(np.asarray(g[s]) - G)) <= 1e-10 * np.max(np.abs(G))


@pytest.mark.parametrize("name", ["ur5_compare.toml", "ur5_sweep.toml"])
def test_ur5_configs_validate(name):
    config = resolve(EXPERIMENTS / name)
    assert config.robot.urdf_path == UR5.resolve()
    assert config.controller.kind == "pid" and config.controller.gravity == "reference"
    assert config.problem.tau == 0.1
    problem = Problem.of(config)
    assert problem.robot.joint_names == JOINTS
    if name == "ur5_compare.toml":
        # the learned design keeps a delay margin
        assert config.objective.delay_margin > 0
