"""Read a URDF into a serial chain of six revolute joints (numpy arrays, no engine).

The chain runs from the URDF's root link to a chosen tool link. Fixed joints are folded
into the neighbouring joint transforms, so the kernels in :mod:`casp_twin.kernels.kinematics`
only see six ``(origin, axis)`` pairs and six rigid bodies. A link's ``<inertial>`` is
assigned to the body of the moving joint it is rigidly attached to; links attached to the
root (the robot's base) carry no joint torque and are ignored for statics.

Frames: everything is expressed in the frame of the URDF's root link, called the robot's
*base frame*. For the KUKA models this is KUKA's ROBROOT (z up, x forward).
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ModelError


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes X, Y, Z) to a rotation matrix: Rz(y) Ry(p) Rx(r)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def make_transform(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 homogeneous transform from a URDF ``<origin>``."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(rpy)
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


@dataclass(frozen=True)
class Geometry:
    """A collision or visual shape of a link, in the link frame.

    kind: ``box`` (size [m]), ``cylinder`` (radius, length [m]), ``sphere`` (radius [m])
    or ``mesh`` (filename resolved to an absolute path, scale).
    """

    kind: str
    params: tuple
    origin: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class Inertial:
    """Mass [kg], centre of mass [m] and inertia about the COM in the link frame [kg*m^2]."""

    mass: float
    com: np.ndarray
    inertia: np.ndarray  # (3, 3) in the link frame


@dataclass(frozen=True)
class Link:
    name: str
    inertial: Inertial | None
    collisions: tuple[Geometry, ...]
    visuals: tuple[Geometry, ...]


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) parent link frame -> joint frame
    axis: np.ndarray  # (3,) unit vector in the joint frame
    lower: float
    upper: float
    effort: float | None
    velocity: float | None


@dataclass(frozen=True)
class URDFModel:
    """Links and joints of a URDF, as parsed."""

    name: str
    path: Path
    links: dict[str, Link]
    joints: dict[str, Joint]
    root: str
    sha256: str

    def child_joints(self, link: str) -> list[Joint]:
        return [j for j in self.joints.values() if j.parent == link]

    def parent_joint(self, link: str) -> Joint | None:
        for j in self.joints.values():
            if j.child == link:
                return j
        return None


def _floats(text: str | None, n: int, what: str, src: str) -> np.ndarray:
    if text is None:
        return np.zeros(n)
    try:
        vals = [float(t) for t in text.split()]
    except ValueError:
        raise ModelError(f"{src}: {what} must be {n} numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ModelError(f"{src}: {what} must be {n} finite numbers, got {text!r}")
    return np.array(vals)


def _origin(el: ET.Element | None, what: str, src: str) -> np.ndarray:
    if el is None:
        return np.eye(4)
    return make_transform(
        _floats(el.get("xyz"), 3, f"{what} origin xyz", src),
        _floats(el.get("rpy"), 3, f"{what} origin rpy", src),
    )


def _geometry(el: ET.Element, base_dir: Path, what: str, src: str) -> Geometry | None:
    g = el.find("geometry")
    if g is None or len(g) == 0:
        return None
    shape = g[0]
    origin = _origin(el.find("origin"), what, src)
    if shape.tag == "box":
        return Geometry("box", tuple(_floats(shape.get("size"), 3, f"{what} box size", src)), origin)
    if shape.tag == "cylinder":
        return Geometry(
            "cylinder",
            (float(shape.get("radius", "nan")), float(shape.get("length", "nan"))),
            origin,
        )
    if shape.tag == "sphere":
        return Geometry("sphere", (float(shape.get("radius", "nan")),), origin)
    if shape.tag == "mesh":
        fn = shape.get("filename", "")
        if fn.startswith("package://"):
            raise ModelError(f"{src}: {what} mesh {fn!r} uses package:// (resolve it to a relative path)")
        if fn.startswith("file://"):
            fn = fn[len("file://") :]
        p = Path(fn)
        if not p.is_absolute():
            p = (base_dir / p).resolve()
        scale = tuple(_floats(shape.get("scale"), 3, f"{what} mesh scale", src)) if shape.get("scale") else (1.0, 1.0, 1.0)
        return Geometry("mesh", (str(p), scale), origin)
    return None


def parse_urdf(path: str | Path) -> URDFModel:
    """Parse a URDF file.

    Raises:
        ModelError: the file is missing, not XML, or not a valid tree of links and joints.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise ModelError(f"{src}: URDF file not found")
    data = path.read_bytes()
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise ModelError(f"{src}: not well-formed XML ({e})") from None
    if root.tag != "robot":
        raise ModelError(f"{src}: root element must be <robot>, got <{root.tag}>")
    links: dict[str, Link] = {}
    for el in root.findall("link"):
        name = el.get("name")
        if not name:
            raise ModelError(f"{src}: a <link> has no name")
        inertial = None
        ie = el.find("inertial")
        if ie is not None:
            m_el = ie.find("mass")
            mass = float(m_el.get("value", "0")) if m_el is not None else 0.0
            o = _origin(ie.find("origin"), f"link {name} inertial", src)
            ii = ie.find("inertia")
            inertia = np.zeros((3, 3))
            if ii is not None:
                g = {k: float(ii.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
                inertia = np.array(
                    [[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]], [g["ixz"], g["iyz"], g["izz"]]]
                )
            if not math.isfinite(mass) or mass < 0:
                raise ModelError(f"{src}: link {name} mass must be a finite number >= 0 kg, got {mass}")
            R = o[:3, :3]
            inertial = Inertial(mass, o[:3, 3].copy(), R @ inertia @ R.T)
        cols = tuple(
            g for g in (_geometry(c, path.parent, f"link {name} collision", src) for c in el.findall("collision")) if g
        )
        vis = tuple(g for g in (_geometry(c, path.parent, f"link {name} visual", src) for c in el.findall("visual")) if g)
        links[name] = Link(name, inertial, cols, vis)
    joints: dict[str, Joint] = {}
    for el in root.findall("joint"):
        name = el.get("name")
        jtype = el.get("type")
        pe, ce = el.find("parent"), el.find("child")
        if not name or jtype is None or pe is None or ce is None:
            raise ModelError(f"{src}: joint {name!r} needs a name, a type, a <parent> and a <child>")
        parent, child = pe.get("link"), ce.get("link")
        if parent not in links or child not in links:
            raise ModelError(f"{src}: joint {name} connects unknown links {parent!r} -> {child!r}")
        axis = _floats(el.find("axis").get("xyz") if el.find("axis") is not None else "1 0 0", 3, f"joint {name} axis", src)
        if jtype in ("revolute", "continuous", "prismatic"):
            n = np.linalg.norm(axis)
            if n < 1e-12:
                raise ModelError(f"{src}: joint {name} axis must be non-zero, got {axis.tolist()}")
            axis = axis / n
        lim = el.find("limit")
        lower, upper, effort, velocity = -math.inf, math.inf, None, None
        if lim is not None:
            try:
                if jtype != "continuous":
                    lower = float(lim.get("lower", "0"))
                    upper = float(lim.get("upper", "0"))
                effort = float(lim.get("effort")) if lim.get("effort") is not None else None
                velocity = float(lim.get("velocity")) if lim.get("velocity") is not None else None
            except ValueError:
                raise ModelError(f"{src}: joint {name} <limit> attributes must be numbers") from None
        joints[name] = Joint(
            name, jtype, parent, child, _origin(el.find("origin"), f"joint {name}", src), axis, lower, upper, effort, velocity
        )
    children = {j.child for j in joints.values()}
    roots = [n for n in links if n not in children]
    if len(roots) != 1:
        raise ModelError(f"{src}: a URDF must have exactly one root link, found {roots}")
    return URDFModel(root.get("name", path.stem), path.resolve(), links, joints, roots[0], hashlib.sha256(data).hexdigest())


@dataclass(frozen=True)
class Chain:
    """A serial 6R chain in arrays, ready for the numpy kernels.

    Attributes:
        joint_names: the six moving joints, base to tool.
        origins: (6, 4, 4) transform from the previous moving joint's frame (after its
            rotation; the base frame for joint 1) to this joint's frame.
        axes: (6, 3) unit rotation axes in each joint's frame.
        T_last_tool: (4, 4) transform from joint 6's frame to the tool link frame.
        lower, upper: (6,) joint position limits [rad].
        effort: (6,) joint torque limits [N*m] (NaN where the URDF gives none).
        velocity: (6,) joint speed limits [rad/s] (NaN where the URDF gives none).
        body_links: per link with mass: (body index 0..5, link name, mass [kg],
            COM (3,) [m] in the body (joint) frame, inertia (3, 3) about the COM in the body frame).
        link_frames: link name -> (body index or -1 for the base, (4, 4) body frame -> link frame).
    """

    joint_names: tuple[str, ...]
    origins: np.ndarray
    axes: np.ndarray
    T_last_tool: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    velocity: np.ndarray
    body_links: tuple[tuple[int, str, float, np.ndarray, np.ndarray], ...]
    link_frames: dict[str, tuple[int, np.ndarray]]
    tool_link: str
    base_link: str


def default_tool_link(model: URDFModel) -> str:
    """The last link of the serial chain: follow joints from the root, taking the last declared child."""
    link = model.root
    while True:
        kids = model.child_joints(link)
        if not kids:
            return link
        # prefer a branch that still contains moving joints; otherwise the last declared child
        moving = [j for j in kids if _subtree_has_moving(model, j.child) or j.type != "fixed"]
        link = (moving or kids)[-1].child


def _subtree_has_moving(model: URDFModel, link: str) -> bool:
    for j in model.child_joints(link):
        if j.type != "fixed" or _subtree_has_moving(model, j.child):
            return True
    return False


def build_chain(model: URDFModel, tool_link: str | None = None) -> Chain:
    """Fold the URDF into a :class:`Chain` from its root to ``tool_link``.

    Raises:
        ModelError: the tool link does not exist, or the path is not six revolute joints.
    """
    src = str(model.path)
    if tool_link is None:
        tool_link = default_tool_link(model)
    if tool_link not in model.links:
        raise ModelError(
            f"{src}: tool link {tool_link!r} is not in the URDF; links are: {', '.join(model.links)}"
        )
    path: list[Joint] = []
    link = tool_link
    while link != model.root:
        j = model.parent_joint(link)
        assert j is not None  # every non-root link has a parent in a valid tree
        path.append(j)
        link = j.parent
    path.reverse()
    moving = [j for j in path if j.type != "fixed"]
    bad = [j for j in moving if j.type not in ("revolute", "continuous")]
    if bad:
        raise ModelError(f"{src}: joint {bad[0].name} is {bad[0].type}; only revolute joints are supported")
    if len(moving) != 6:
        raise ModelError(
            f"{src}: the chain from {model.root!r} to tool link {tool_link!r} has {len(moving)} moving joints, need 6"
        )
    origins = []
    acc = np.eye(4)
    for j in path:
        acc = acc @ j.origin
        if j.type != "fixed":
            origins.append(acc)
            acc = np.eye(4)
    T_last_tool = acc
    # body assignment: walk the whole tree; a link belongs to the body of the nearest moving
    # ancestor joint in the chain (moving joints outside the chain are treated as fixed at 0).
    chain_idx = {j.name: i for i, j in enumerate(moving)}
    link_frames: dict[str, tuple[int, np.ndarray]] = {}

    def walk(link_name: str, body: int, T_body_link: np.ndarray) -> None:
        link_frames[link_name] = (body, T_body_link)
        for j in model.child_joints(link_name):
            if j.name in chain_idx:
                walk(j.child, chain_idx[j.name], np.eye(4))
            else:
                walk(j.child, body, T_body_link @ j.origin)

    walk(model.root, -1, np.eye(4))
    bodies = []
    for name, (body, T) in link_frames.items():
        lk = model.links[name]
        if body < 0 or lk.inertial is None or lk.inertial.mass <= 0:
            continue
        R = T[:3, :3]
        com = R @ lk.inertial.com + T[:3, 3]
        bodies.append((body, name, lk.inertial.mass, com, R @ lk.inertial.inertia @ R.T))
    nan = float("nan")
    return Chain(
        joint_names=tuple(j.name for j in moving),
        origins=np.array(origins),
        axes=np.array([j.axis for j in moving]),
        T_last_tool=T_last_tool,
        lower=np.array([j.lower for j in moving], dtype=float),
        upper=np.array([j.upper for j in moving], dtype=float),
        effort=np.array([j.effort if j.effort is not None else nan for j in moving], dtype=float),
        velocity=np.array([j.velocity if j.velocity is not None else nan for j in moving], dtype=float),
        body_links=tuple(bodies),
        link_frames=link_frames,
        tool_link=tool_link,
        base_link=model.root,
    )


def subtree_links(model: URDFModel, link: str) -> list[str]:
    """``link`` and every link below it."""
    out = [link]
    for j in model.child_joints(link):
        out.extend(subtree_links(model, j.child))
    return out
