"""URDF import: H(q), h(q, q') and forward dynamics against Pinocchio's own URDF parser and
algorithms (crba, rnea, aba); errors for what an OpenChain cannot hold."""

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdelay as jd
from jaxdelay.model import load_urdf

try:
    import pinocchio as pin
except ImportError:  # in the test extra; the tests that need no reference still run
    pin = None
needs_pinocchio = pytest.mark.skipif(pin is None, reason="needs pin (Pinocchio), the test extra")

DATA = Path(__file__).parent / "data"
ARM6 = DATA / "spatial_arm6.urdf"
GRIPPER = DATA / "gripper_arm.urdf"
ROBOTS = Path(__file__).parent.parent / "experiments" / "robots"
RNG = np.random.default_rng(7)


def _pin_q(model, q):
    """Pinocchio's configuration vector: continuous joints are (cos q, sin q)."""
    parts = []
    for joint, qi in zip(model.joints[1:], q):
        parts.append([np.cos(qi), np.sin(qi)] if joint.nq == 2 else [qi])
    return np.concatenate(parts)


def _compare_with_pinocchio(chain, model, states=4):
    """H, h (gravity included) and q'' at random states, relative to each quantity's size."""
    data = model.createData()
    q, qd, tau = RNG.uniform(-1.5, 1.5, (3, states, chain.n))
    ours = jax.jit(
        jax.vmap(
            lambda q, qd, tau: (
                chain.inertia_matrix(q),
                chain.bias_forces(q, qd),
                chain.forward_dynamics(q, qd, tau),
            )
        )
    )(*map(jnp.asarray, (q, qd, tau)))
    for s in range(states):
        pq = _pin_q(model, q[s])
        M = pin.crba(model, data, pq).copy()
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle
        h = pin.rnea(model, data, pq, qd[s], np.zeros(chain.n)).copy()
        qdd = pin.aba(model, data, pq, qd[s], tau[s]).copy()
        for name, got, want in zip(("H", "h", "q''"), ours, (M, h, qdd)):
            err = np.max(np.abs(np.asarray(got[s]) - want)) / np.max(np.abs(want))
            assert err < 1e-10, f"{name} at state {s}: relative error {err:.2e}"


@needs_pinocchio
def test_spatial_arm_matches_pinocchio():
    """6 DOF R-R-P-R-R-R, full inertias, rpy origins, oblique and non-unit axes, fixed links with
    mass mid-chain and after the last joint, a continuous joint."""
    robot = load_urdf(ARM6)
    assert robot.chain.joint_types == ("R", "R", "P", "R", "R", "R")
    assert robot.joint_names == ("j1", "j2", "j3", "j4", "j5", "j6")
    assert robot.base == "world" and robot.tip == "tcp"
    model = pin.buildModelFromUrdf(str(ARM6))
    _compare_with_pinocchio(robot.chain, model)
    # end effector: the tcp frame's origin, as Pinocchio places it
    q = RNG.uniform(-1.5, 1.5, 6)
    data = model.createData()
    pin.framesForwardKinematics(model, data, _pin_q(model, q))
    tcp = data.oMf[model.getFrameId("tcp")].translation
    np.testing.assert_allclose(robot.chain.end_effector(jnp.asarray(q)), tcp, atol=1e-14)


def test_limits_and_classmethod():
    robot = load_urdf(ARM6)
    np.testing.assert_array_equal(robot.limits.lower, [-3.0, -2.0, -0.05, -np.inf, -2.5, -3.1])
    np.testing.assert_array_equal(robot.limits.upper, [3.0, 2.0, 0.2, np.inf, 2.5, 3.1])
    np.testing.assert_array_equal(robot.limits.effort, [150, 150, 400, 40, 40, 20])
    np.testing.assert_array_equal(robot.limits.velocity, [2, 2, 0.5, 3, 3, 4])
    # the classmethod takes the XML text too, and gives the same chain
    chain = jd.OpenChain.from_urdf(ARM6.read_text(), gravity=(0.0, 0.0, -1.62))
    np.testing.assert_array_equal(chain.masses, robot.chain.masses)
    np.testing.assert_array_equal(chain.gravity, [0.0, 0.0, -1.62])


@needs_pinocchio
@pytest.mark.parametrize(
    "tip, locked",
    [
        ("finger_left", ["finger_right_joint"]),
        ("palm", ["finger_left_joint", "finger_right_joint"]),
    ],
)
def test_chain_picked_from_a_tree_matches_pinocchio_with_locked_joints(tip, locked):
    """Joints off base -> tip are locked at 0: Pinocchio's buildReducedModel does the same."""
    full = pin.buildModelFromUrdf(str(GRIPPER))
    reduced = pin.buildReducedModel(
        full, [full.getJointId(name) for name in locked], pin.neutral(full)
    )
    chain = jd.OpenChain.from_urdf(GRIPPER, tip=tip, base="base_link")
    assert chain.n == reduced.nv == 5 - len(locked)
    _compare_with_pinocchio(chain, reduced)


def test_arm6_loads_with_sane_gravity_torques():
    """The experiments' 6-DOF arm: gravity torques equal the static moments of the link weights
    (sum over distal links of (c_i - o_j) x m_i g, projected on axis j) and stay below the
    effort limits in every pose tried."""
    robot = load_urdf(ROBOTS / "arm6.urdf")
    chain = robot.chain
    assert chain.joint_types == ("R",) * 6
    total_mass = float(np.sum(chain.masses))
    assert 10.0 < total_mass < 40.0
    gravity_torque = jax.jit(lambda q: chain.bias_forces(q, jnp.zeros(6)))
    for q in [np.zeros(6), np.array([0.0, -np.pi / 2, 0.0, 0.0, 0.0, 0.0])]:
        q = np.asarray(q) + RNG.uniform(-0.3, 0.3, 6)
        kin = chain.forward_kinematics(jnp.asarray(q))
        com, origins = np.asarray(kin.com), np.asarray(kin.joint_origins)
        axes = [np.eye(3)] + list(np.asarray(kin.rotations))
        weights = np.asarray(chain.masses)[:, None] * np.asarray(chain.gravity)
        static = [
            -(axes[j] @ np.asarray(chain.axes[j]))
            @ np.sum(np.cross(com[j:] - origins[j], weights[j:]), axis=0)
            for j in range(6)
        ]
        g = np.asarray(gravity_torque(jnp.asarray(q)))
        np.testing.assert_allclose(g, static, rtol=1e-12, atol=1e-12)
        assert np.all(np.abs(g) < robot.limits.effort)
    # arm stretched horizontally: the shoulder carries the most
    g = np.asarray(gravity_torque(jnp.asarray([0.0, -np.pi / 2, 0.0, 0.0, 0.0, 0.0])))
    assert np.argmax(np.abs(g)) == 1 and abs(g[1]) > 20.0


def _urdf(*joints, links=("a", "b", "c")):
    inertial = (
        '<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" '
        'izz="0.01"/></inertial>'
    )
    body = "".join(f'<link name="{name}">{inertial}</link>' for name in links)
    return f'<robot name="t">{body}{"".join(joints)}</robot>'


def _joint(name, jtype, parent, child, extra=""):
    return (
        f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
        f'<axis xyz="0 0 1"/>{extra}</joint>'
    )


def test_errors_name_the_file_and_the_joint(tmp_path):
    tree = _urdf(
        _joint("ja", "revolute", "a", "b"), _joint("jb", "revolute", "a", "c"), links="abc"
    )
    with pytest.raises(ValueError, match=r"branches at link 'a' into joints \['ja', 'jb'\]"):
        load_urdf(tree)
    assert load_urdf(tree, tip="c").joint_names == ("jb",)
    with pytest.raises(
        ValueError,
        match=re.escape(str(GRIPPER)) + r": the tree branches at link 'palm' into joints "
        r"\['finger_left_joint', 'finger_right_joint'\]",
    ):
        load_urdf(GRIPPER)  # (the camera's fixed branch does not count)
    path = tmp_path / "planar.urdf"
    path.write_text(_urdf(_joint("slide", "planar", "a", "b"), links="ab"))
    with pytest.raises(ValueError, match=re.escape(f"{path}: joint 'slide' is of type 'planar'")):
        load_urdf(path)
    floating = _urdf(_joint("free", "floating", "a", "b"), _joint("j", "revolute", "b", "c"))
    with pytest.raises(ValueError, match="joint 'free' is of type 'floating'"):
        load_urdf(floating)
    assert load_urdf(floating, base="b").joint_names == ("j",)  # the chain below the free body
    mimic = _urdf(
        _joint("j1", "revolute", "a", "b"),
        _joint("j2", "revolute", "b", "c", '<mimic joint="j1" multiplier="2"/>'),
    )
    with pytest.raises(ValueError, match="joint 'j2' mimics joint 'j1'"):
        load_urdf(mimic)
    massless = _urdf(_joint("j", "prismatic", "a", "b"), links="a").replace(
        "</robot>", '<link name="b"/></robot>'
    )
    with pytest.raises(ValueError, match=r"joint 'j' moves link\(s\) \['b'\], none of which"):
        load_urdf(massless)
    chain = _urdf(_joint("j1", "revolute", "a", "b"), _joint("j2", "revolute", "b", "c"))
    with pytest.raises(ValueError, match="tip='hand' is not a link of the robot"):
        load_urdf(chain, tip="hand")
    with pytest.raises(ValueError, match="base='world' is not a link of the robot"):
        load_urdf(chain, base="world")
    with pytest.raises(ValueError, match="tip 'b' is not below base 'c'"):
        load_urdf(chain, base="c", tip="b")
    loop = _urdf(_joint("jb", "revolute", "b", "c"), _joint("jc", "revolute", "c", "b"))
    with pytest.raises(ValueError, match=r"links \['b', 'c'\] are not connected"):
        load_urdf(loop, tip="b")
    with pytest.raises(FileNotFoundError, match="no_such.urdf"):
        load_urdf(tmp_path / "no_such.urdf")
    with pytest.raises(ValueError, match="not valid XML"):
        load_urdf("<robot><link name='a'></robot>")
    bad_inertia = chain.replace('izz="0.01"', 'izz="-1"', 1)
    with pytest.raises(ValueError, match="link 'a': <inertia> must be positive semi-definite"):
        load_urdf(bad_inertia)
