"""Serial chains from URDF robot descriptions (links, joints, inertials) for :class:`OpenChain`.

URDF (the ROS Unified Robot Description Format) describes a robot as a tree: every ``<joint>``
has a parent and a child ``<link>``, an ``<origin xyz rpy>`` placing the joint frame in the
parent link's frame, and an ``<axis>`` in the joint frame; every ``<link>`` may carry an
``<inertial>`` with a mass, an ``<origin xyz rpy>`` of the centre-of-mass frame in the link frame
and the inertia tensor (``ixx ixy ixz iyy iyz izz``) about the centre of mass in that frame.
``rpy`` are fixed-axis roll, pitch, yaw: R = Rz(yaw) Ry(pitch) Rx(roll). Lengths in m, angles in
rad.

:class:`OpenChain` instead gives every vector in the base frame at q = 0, where all its link
frames share the base orientation. The conversion therefore places every link at q = 0 (the
product of the joint origins from the base down), and then, for joint i of the chain,

* ``axes[i]`` is the URDF axis rotated into the base frame;
* ``base`` is joint 1's origin, ``link_vectors[i]`` goes from joint i's origin to joint i+1's
  (the last one to the ``tip`` link's origin, the end effector);
* the moving body of joint i is its child link together with every link rigidly attached to it:
  links behind fixed joints and, when ``base``/``tip`` pick one chain out of a tree, the links of
  every joint off that chain, locked at its zero position. The body's mass is their total, its
  centre of mass their mass-weighted mean (``com[i]`` from joint i's origin), its inertia about
  that centre the sum of each link's ``R I R^T`` (rotated into the base frame) plus the
  parallel-axis term ``m (|d|^2 E - d d^T)``.

Links that do not move (the base, links fixed to it, links outside the base's subtree) carry no
dynamics and are dropped. URDF has no gravity: it is an argument, in the base link's frame.
Joint types: ``revolute`` and ``continuous`` become ``"R"``, ``prismatic`` ``"P"``; ``fixed``
joints are merged; ``floating`` and ``planar`` joints on the chain, mimic joints tied to it, and
xacro macros are rejected.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxdelay.model.chain import OpenChain

_MOVING = {"revolute": "R", "continuous": "R", "prismatic": "P"}
_KNOWN = set(_MOVING) | {"fixed", "floating", "planar"}

# Plausibility bounds of an <inertial>, far beyond any robot but tight enough that the dynamics
# stay in float64: an inertia of 1e300 made forward_dynamics return NaN, a mass of 1e-300 gave
# accelerations of 1e302. A mass of 0 stays allowed (a frame-only link, merged into its body).
#: smallest nonzero link mass [kg] (a 1 ug speck), and the largest [kg]
MASS_MIN, MASS_MAX = 1e-9, 1e6
#: largest |entry| of an inertia tensor [kg m^2] (1000 t at a 1 m radius of gyration)
INERTIA_MAX = 1e6
#: largest |coordinate| of an <origin xyz> [m]
LENGTH_MAX = 1e4
#: relative slack of the triangle inequality: a flat plate (I1 + I2 = I3 exactly) written with 3
#: or 4 significant digits can miss it by ~1e-4; the implausible tensors miss it by far more
_TRIANGLE_RTOL = 1e-3


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Limits of the chain's joints from their ``<limit>`` elements, each ``(n,)`` (SI units).

    ``lower``/``upper`` [rad or m] are -inf/+inf for continuous joints; ``velocity`` [rad/s or
    m/s] and ``effort`` [N m or N] are +inf where the URDF gives none.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True, eq=False)
class UrdfChain:
    """A serial chain read from a URDF, with what :class:`OpenChain` does not hold.

    Attributes:
        chain: the dynamics (joint i of ``chain`` is ``joint_names[i]``).
        joint_names: the URDF names of the chain's moving joints, base to tip.
        joint_types: their URDF types (``"revolute"``, ``"continuous"``, ``"prismatic"``).
        base: the link the chain is fixed to (its frame is the base frame).
        tip: the link whose origin is the end effector.
        limits: the joint limits.
        source: the file read, or ``"<URDF string>"``.
    """

    chain: OpenChain
    joint_names: tuple[str, ...]
    joint_types: tuple[str, ...]
    base: str
    tip: str
    limits: JointLimits
    source: str


@dataclass(frozen=True)
class _Inertial:
    mass: float
    com: np.ndarray  # (3,) in the link frame
    rotation: np.ndarray  # (3, 3) inertial frame -> link frame
    inertia: np.ndarray  # (3, 3) about the centre of mass, in the inertial frame


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) joint frame in the parent link's frame
    axis: np.ndarray  # (3,) unit, in the joint frame
    limits: tuple[float, float, float, float]  # lower, upper, velocity, effort
    mimic: str | None


def rpy_matrix(rpy) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw rotation, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, cp, cy = np.cos(rpy)
    sr, sp, sy = np.sin(rpy)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def load_urdf(
    urdf, *, base: str | None = None, tip: str | None = None, gravity=(0.0, 0.0, -9.81)
) -> UrdfChain:
    """The serial chain from link ``base`` to link ``tip`` of a URDF robot.

    Args:
        urdf: a path to a ``.urdf`` file, or the XML text itself (a string starting with ``<``).
        base: the link fixed to the world, whose frame is the base frame; default the tree's root.
        tip: the last link of the chain, whose origin is the end effector; must lie below
            ``base``. Default: follow the tree from ``base`` while it does not branch into more
            than one subtree with moving joints, then along fixed joints while there is one.
            Joints off the base -> tip path are locked at zero and their links merged (see the
            module docstring).
        gravity: ``(3,)`` gravitational acceleration in the base link's frame [m/s^2].

    Raises:
        ValueError: naming the file and the joint or link, for a tree that branches (when
            ``tip`` is not given), a ``floating``/``planar`` joint or a mimic joint on the chain,
            a moving link without mass (no ``<inertial>``), a ``base``/``tip`` that is not a link
            or a ``tip`` not below ``base``, malformed XML and a file that is not UTF-8 (nor in
            the encoding its XML declaration names). An ``<inertial>`` must be physically
            plausible: a mass of 0 or in [:data:`MASS_MIN`, :data:`MASS_MAX`] kg, inertia entries
            finite and at most :data:`INERTIA_MAX`, the tensor positive semi-definite and its
            principal moments obeying the triangle inequality I1 + I2 >= I3 (a zero tensor, a
            point mass, passes). A moving joint's ``<limit>`` needs ``lower <= upper`` and
            ``velocity``, ``effort`` >= 0; an ``<origin xyz>`` at most :data:`LENGTH_MAX` m.
        FileNotFoundError, IsADirectoryError: a path that is not a file.
    """
    text, source = _read(urdf)
    links, joints = _parse(text, source)
    child_joints, parent_joint, root = _tree(links, joints, source)
    base = root if base is None else _check_link(base, "base", links, source)
    if tip is None:
        path = _default_path(base, child_joints, source)
    else:
        path = _path_to(_check_link(tip, "tip", links, source), base, parent_joint, source)
    tip = path[-1].child if path else base
    chain_joints = [j for j in path if j.type != "fixed"]
    if not chain_joints:
        raise ValueError(f"{source}: no moving joint between base {base!r} and tip {tip!r}")
    for j in path:
        if j.type not in _MOVING and j.type != "fixed":
            raise ValueError(
                f"{source}: joint {j.name!r} is of type {j.type!r}, not supported; the chain's "
                "joints must be revolute, continuous, prismatic or fixed (a floating base: pass "
                "base= the link below it)"
            )
    chain_names = {j.name for j in chain_joints}
    for j in joints:
        if j.mimic is not None and (j.name in chain_names or j.mimic in chain_names):
            raise ValueError(
                f"{source}: joint {j.name!r} mimics joint {j.mimic!r}; mimic joints (coupled "
                "coordinates) are not supported in an OpenChain"
            )

    # every link below base at q = 0 (world = base frame), and the moving body it belongs to
    index = {j.name: k for k, j in enumerate(chain_joints)}
    pose = {base: np.eye(4)}
    body = {base: -1}
    stack = [base]
    while stack:
        link = stack.pop()
        for j in child_joints[link]:
            pose[j.child] = pose[link] @ j.origin
            body[j.child] = index.get(j.name, body[link])
            stack.append(j.child)

    n = len(chain_joints)
    origins = np.empty((n + 1, 3))
    axes = np.empty((n, 3))
    for k, j in enumerate(chain_joints):
        frame = pose[j.parent] @ j.origin
        origins[k], axes[k] = frame[:3, 3], frame[:3, :3] @ j.axis
    origins[n] = pose[tip][:3, 3]

    masses, coms, inertias, members = _merge_bodies(links, pose, body, n)
    for k, j in enumerate(chain_joints):
        if masses[k] <= 0:
            raise ValueError(
                f"{source}: joint {j.name!r} moves link(s) {members[k]}, none of which has "
                "an <inertial> with mass > 0; every moving link of an OpenChain needs a mass"
            )

    chain = OpenChain(
        tuple(_MOVING[j.type] for j in chain_joints),
        axes=axes,
        link_vectors=np.diff(origins, axis=0),
        com=coms - origins[:n],
        masses=masses,
        inertias=inertias,
        gravity=gravity,
        base=origins[0],
    )
    lims = np.array([j.limits for j in chain_joints], dtype=float)
    return UrdfChain(
        chain=chain,
        joint_names=tuple(j.name for j in chain_joints),
        joint_types=tuple(j.type for j in chain_joints),
        base=base,
        tip=tip,
        limits=JointLimits(*(lims[:, c].copy() for c in range(4))),
        source=source,
    )


def _tree(links, joints: list[_Joint], source: str):
    """Children and parent joint of every link, and the root; rejects forests and loops."""
    child_joints: dict[str, list[_Joint]] = {name: [] for name in links}
    parent_joint: dict[str, _Joint] = {}
    for j in joints:
        child_joints[j.parent].append(j)
        parent_joint[j.child] = j
    roots = [name for name in links if name not in parent_joint]
    if len(roots) != 1:
        raise ValueError(
            f"{source}: a URDF must be one tree with a single root link; roots found: {roots}"
        )
    reached, stack = {roots[0]}, [roots[0]]
    while stack:
        for j in child_joints[stack.pop()]:
            if j.child not in reached:
                reached.add(j.child)
                stack.append(j.child)
    if len(reached) != len(links):
        raise ValueError(
            f"{source}: links {sorted(set(links) - reached)} are not connected to the root link "
            f"{roots[0]!r} (their joints form a loop)"
        )
    return child_joints, parent_joint, roots[0]


def _merge_bodies(links, pose, body, n: int):
    """Mass, centre of mass and inertia about it (base frame) of each moving body, summed over
    its links: R I R^T rotated into the base frame plus the parallel-axis term m (|d|^2 E - dd^T).
    """
    masses, coms, inertias = np.zeros(n), np.zeros((n, 3)), np.zeros((n, 3, 3))
    members: list[list[str]] = [[] for _ in range(n)]
    parts = []  # (body, mass, centre of mass, inertia about it), in the base frame
    for link, k in body.items():
        if k < 0:  # the base and what is fixed to it do not move
            continue
        members[k].append(link)
        inertial = links[link]
        if inertial is None:
            continue
        rot = pose[link][:3, :3] @ inertial.rotation
        c = pose[link][:3, :3] @ inertial.com + pose[link][:3, 3]
        parts.append((k, inertial.mass, c, rot @ inertial.inertia @ rot.T))
    for k, m, c, _ in parts:
        masses[k] += m
        coms[k] += m * c
    coms /= np.where(masses > 0, masses, 1.0)[:, None]
    for k, m, c, inertia in parts:
        d = c - coms[k]
        inertias[k] += inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
    inertias = 0.5 * (inertias + np.swapaxes(inertias, 1, 2))  # exactly symmetric
    return masses, coms, inertias, [sorted(m) for m in members]


def _read(urdf) -> tuple[str, str]:
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        return urdf, "<URDF string>"
    if not isinstance(urdf, str | os.PathLike):
        raise ValueError(f"urdf must be a path or the URDF text; got {type(urdf).__name__}")
    path = Path(urdf)
    if path.is_dir():
        raise IsADirectoryError(f"URDF file {str(path)!r} is a directory, not a file")
    if not path.is_file():
        raise FileNotFoundError(f"URDF file {str(path)!r} does not exist")
    data = path.read_bytes()
    # XML is UTF-8 unless its declaration names another encoding, which the parser then applies
    declared = re.match(rb"\s*<\?xml[^>]*encoding\s*=\s*[\"']([A-Za-z0-9._-]+)", data)
    codec = "utf-8-sig" if declared is None else declared.group(1).decode("ascii")
    try:
        return data.decode(codec), str(path)
    except UnicodeDecodeError as e:
        raise ValueError(
            f"{path}: not {codec.removesuffix('-sig').upper()} text (byte {e.start}: {e.reason}); "
            "a URDF without an encoding declaration must be UTF-8"
        ) from None
    except LookupError:
        raise ValueError(
            f"{path}: its XML declaration names the unknown encoding {codec!r}"
        ) from None


def _parse(text: str, source: str) -> tuple[dict[str, _Inertial | None], list[_Joint]]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"{source}: not valid XML ({e})") from e
    if root.tag != "robot":
        raise ValueError(f"{source}: the root element is <{root.tag}>, not <robot>")
    if "xacro" in text and any("xacro" in el.tag for el in root.iter()):
        raise ValueError(f"{source}: contains xacro macros; expand it first (xacro file > urdf)")
    links: dict[str, _Inertial | None] = {}
    for el in root.findall("link"):
        name = _name(el, "link", source)
        if name in links:
            raise ValueError(f"{source}: link {name!r} is defined twice")
        links[name] = _inertial(el.find("inertial"), f"{source}: link {name!r}")
    joints, seen = [], set()
    for el in root.findall("joint"):
        name = _name(el, "joint", source)
        where = f"{source}: joint {name!r}"
        if name in seen:
            raise ValueError(f"{where} is defined twice")
        seen.add(name)
        jtype = el.get("type")
        if jtype not in _KNOWN:
            raise ValueError(f"{where} has type {jtype!r}; URDF types are {sorted(_KNOWN)}")
        ends = []
        for tag in ("parent", "child"):
            sub = el.find(tag)
            link = None if sub is None else sub.get("link")
            if link not in links:
                raise ValueError(f"{where}: <{tag} link={link!r}> is not a link of the robot")
            ends.append(link)
        if any(j.child == ends[1] for j in joints):
            raise ValueError(f"{where}: link {ends[1]!r} is the child of two joints")
        axis = _floats(el.find("axis"), "xyz", (1.0, 0.0, 0.0), f"{where} <axis>")
        norm = float(np.linalg.norm(axis))
        if jtype in _MOVING and not norm > 1e-12:
            raise ValueError(f"{where}: <axis xyz> must be a nonzero vector; got {axis.tolist()}")
        limit = el.find("limit")
        lower, upper, velocity, effort = (
            _float(limit, key, default, f"{where} <limit>")
            for key, default in (
                ("lower", 0.0),
                ("upper", 0.0),
                ("velocity", math.inf),
                ("effort", math.inf),
            )
        )
        if jtype == "continuous" or limit is None:
            lower, upper = -math.inf, math.inf
        elif jtype in _MOVING and not lower <= upper:  # no position is allowed: refused here,
            # not later blamed on the configuration that cannot satisfy it
            raise ValueError(
                f"{where} <limit>: lower={lower} is above upper={upper}; a joint's range must "
                "have lower <= upper"
            )
        for key, value in (("velocity", velocity), ("effort", effort)):
            if not value >= 0:
                raise ValueError(f"{where} <limit>: {key}={value} must be >= 0")
        mimic = el.find("mimic")
        joints.append(
            _Joint(
                name=name,
                type=jtype,
                parent=ends[0],
                child=ends[1],
                origin=_origin(el.find("origin"), f"{where} <origin>"),
                axis=axis / norm if norm > 0 else axis,
                limits=(lower, upper, velocity, effort),
                mimic=None if mimic is None else mimic.get("joint", "?"),
            )
        )
    if not links:
        raise ValueError(f"{source}: the robot has no <link>")
    return links, joints


def _inertial(el, where: str) -> _Inertial | None:
    if el is None:
        return None
    mass_el, inertia_el = el.find("mass"), el.find("inertia")
    if mass_el is None or inertia_el is None:
        raise ValueError(f"{where}: <inertial> needs both <mass> and <inertia>")
    mass = _float(mass_el, "value", None, f"{where} <mass>")
    if not (mass == 0 or MASS_MIN <= mass <= MASS_MAX):
        raise ValueError(
            f"{where}: <mass value> must be 0 or in [{MASS_MIN:g}, {MASS_MAX:g}] kg; got {mass}"
        )
    i = {
        k: _float(inertia_el, k, None, f"{where} <inertia>")
        for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    }
    for k, v in i.items():
        if not abs(v) <= INERTIA_MAX:  # also inf
            raise ValueError(
                f"{where}: <inertia {k}> must be finite, |{k}| <= {INERTIA_MAX:g} kg m^2; got {v}"
            )
    inertia = np.array(
        [
            [i["ixx"], i["ixy"], i["ixz"]],
            [i["ixy"], i["iyy"], i["iyz"]],
            [i["ixz"], i["iyz"], i["izz"]],
        ]
    )
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] < -1e-12 * max(1.0, abs(eig[-1])):
        raise ValueError(
            f"{where}: <inertia> must be positive semi-definite; its eigenvalues are {eig.tolist()}"
        )
    # a rigid body's principal moments obey I1 + I2 >= I3 (each is a sum of two of the three
    # second moments of its mass, all >= 0); (0.001, 0.001, 1) has no mass distribution. With
    # eig sorted only the largest can break it; a zero tensor (a point mass) satisfies it.
    if eig[0] + eig[1] < eig[2] * (1 - _TRIANGLE_RTOL):
        raise ValueError(
            f"{where}: <inertia> breaks the triangle inequality of a rigid body's principal "
            f"moments (I1 + I2 >= I3): its principal moments are {eig.tolist()} kg m^2"
        )
    origin = _origin(el.find("origin"), f"{where} <inertial><origin>")
    return _Inertial(mass, origin[:3, 3], origin[:3, :3], inertia)


def _origin(el, where: str) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3] = rpy_matrix(_floats(el, "rpy", (0.0, 0.0, 0.0), where))
    xyz = _floats(el, "xyz", (0.0, 0.0, 0.0), where)
    if np.max(np.abs(xyz)) > LENGTH_MAX:  # lengths squared enter the inertias: keep them sane
        raise ValueError(
            f"{where}: xyz={xyz.tolist()} is beyond {LENGTH_MAX:g} m from the parent frame"
        )
    transform[:3, 3] = xyz
    return transform


def _floats(el, key: str, default, where: str) -> np.ndarray:
    text = None if el is None else el.get(key)
    if text is None:
        return np.asarray(default, dtype=float)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        values = np.array([])
    if values.shape != (3,) or not np.all(np.isfinite(values)):
        raise ValueError(f"{where}: {key}={text!r} must be three finite numbers")
    return values


def _float(el, key: str, default, where: str) -> float:
    text = None if el is None else el.get(key)
    if text is None:
        if default is None:
            raise ValueError(f"{where}: attribute {key!r} is missing")
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if math.isnan(value):
        raise ValueError(f"{where}: {key}={text!r} is not a number")
    return value


def _name(el, tag: str, source: str) -> str:
    name = el.get("name")
    if not name:
        raise ValueError(f"{source}: a <{tag}> has no name")
    return name


def _check_link(name: str, what: str, links, source: str) -> str:
    if name not in links:
        raise ValueError(
            f"{source}: {what}={name!r} is not a link of the robot; links: {sorted(links)}"
        )
    return name


def _path_to(tip: str, base: str, parent_joint, source: str) -> list[_Joint]:
    path, link = [], tip
    while link != base:
        if link not in parent_joint:
            raise ValueError(f"{source}: tip {tip!r} is not below base {base!r} in the tree")
        path.append(parent_joint[link])
        link = parent_joint[link].parent
    return path[::-1]


def _default_path(base: str, child_joints, source: str) -> list[_Joint]:
    def moves(joint) -> bool:  # does this joint or any joint below it move?
        return joint.type != "fixed" or any(moves(j) for j in child_joints[joint.child])

    path, link = [], base
    while True:
        below = child_joints[link]
        moving = [j for j in below if moves(j)]
        if len(moving) > 1:
            leaves = sorted(_leaves(link, child_joints))
            raise ValueError(
                f"{source}: the tree branches at link {link!r} into joints "
                f"{[j.name for j in moving]}, each with moving joints below; pick one serial "
                f"chain with tip= (and base=), e.g. one of the leaf links {leaves}"
            )
        if moving:
            step = moving[0]
        elif len(below) == 1:  # only fixed joints from here on: follow a single one
            step = below[0]
        else:
            return path
        path.append(step)
        link = step.child


def _leaves(link: str, child_joints) -> list[str]:
    below = child_joints[link]
    if not below:
        return [link]
    return [leaf for j in below for leaf in _leaves(j.child, child_joints)]
