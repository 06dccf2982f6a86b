"""Digital twin of the cell in PyBullet: the only module that imports ``pybullet``.

The twin is an independent reference for the numpy kernels (FK, Jacobian, gravity torques),
the physics of the simulated test (:class:`PhysicsTwin`, used by :mod:`casp_twin.sim`) and the
``--engine pybullet`` capacity evaluation (:func:`with_engine`). Its *world frame* is the cell frame; each robot stands at
its base pose ``T_world_base`` (the pose of its URDF root link). Every query that takes a
robot name answers in that robot's *base frame*, like the kernels do.

PyBullet facts this module relies on, each checked by ``tests/test_twin_reference.py``
(pybullet 3.2.7):

- ``loadURDF(basePosition, baseOrientation)`` places the URDF root *link* frame, but
  PyBullet's base frame is the root link's *inertial* frame (``getBasePositionAndOrientation``
  and ``getDynamicsInfo(body, -1)[3:5]``).
- ``calculateJacobian`` returns its rows in the axes of that base inertial frame, not the
  world's; ``calculateInverseDynamics`` reads the world gravity vector as if it were given in
  that frame, i.e. it ignores the base orientation. Both are converted here.
- ``calculateJacobian``'s ``localPosition`` is measured from the URDF *link frame* origin,
  not from the link's centre of mass as the PyBullet quickstart guide says (the style note
  is right about that), but along the axes of the link's *inertial* frame (its
  ``<inertial><origin rpy>``), not the link frame's (which neither says). Measured on the
  KR 800 with ``tool0``'s inertial moved to xyz (0.1, -0.2, 0.3) and turned by rpy
  (0.4, 0.5, 0.6): ``localPosition=p`` gives the Jacobian of the point
  ``o_link + R_inertial p`` to 4e-15, and misses ``o_link + R_link p`` by 0.15 and
  ``com + R_inertial p`` by 0.33 (also ``link_3``, COM 0.25 m off its frame:
  ``localPosition=[0, 0, 0]`` is the link-frame origin, 0.23 off the COM's Jacobian). So the
  twin passes ``R_link_inertial^T tcp``; for the KUKA URDFs, whose frame links have identity
  inertial frames, that is ``tcp`` itself.
- ``getLinkState(..., computeForwardKinematics=True)``: the link frame ``[4], [5]`` is
  rounded to float precision (up to 4e-7 m / 5e-7 against the kernels, measured), the COM
  frame ``[0], [1]`` and the local inertial frame ``[2], [3]`` are double; composing those
  gives the link frame to 1e-14 (:meth:`Twin.tcp_pose` ``exact``).
- Joint positions etc. go to ``calculateJacobian`` / ``calculateInverseDynamics`` as Python
  lists of floats: numpy arrays crash the process.
- A link without ``<inertial>`` gets 1 kg (the kernels: 0 kg), so such links get a 1e-6 kg
  stand-in mass in a temporary copy of the URDF.

Size: the one PyBullet adapter (no other module imports ``pybullet``): loading the cell and
its bodies, the reference queries of the tests and the physics stepping of the simulation.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, ModelError
from ..models.robot import Payload, Robot, robot_for_placement
from ..models.urdf import make_transform, subtree_links


def _import_pybullet():
    """``import pybullet`` without its "pybullet build time: ..." banner, which the module's
    C initialisation writes to stderr (noise between a command's progress lines): stderr
    (fd 2) points to /dev/null while the module loads. An import error still raises."""
    import importlib
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no real stderr: import as is
        return importlib.import_module("pybullet")
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            return importlib.import_module("pybullet")
    finally:
        os.dup2(saved, 2)
        os.close(saved)


p = _import_pybullet()


GRAVITY_WORLD = (0.0, 0.0, -9.81)  # [m/s^2], cell frame z up
MASSLESS = 1e-6  # [kg], stands in for "no mass" (PyBullet gives a link without inertial 1 kg)
FIELD = "field"  # body name of the clamping field in closest_points
_PAYLOAD_LINK = "casp_payload"


@dataclass(frozen=True)
class ClosestPoint:
    """One closest-point pair between two bodies of the twin (world frame).

    ``distance`` [m] is negative for penetration; ``normal_on_b`` points from b to a.
    """

    body_a: str
    link_a: str
    body_b: str
    link_b: str
    position_on_a: np.ndarray  # (3,) [m]
    position_on_b: np.ndarray  # (3,) [m]
    normal_on_b: np.ndarray  # (3,)
    distance: float  # [m]


@dataclass
class _Entry:
    robot: Robot
    body: int
    T_world_base: np.ndarray  # (4, 4) root link frame in the world
    R_base_root: np.ndarray  # (3, 3) PyBullet's base (root inertial) axes in the robot base frame
    dof: tuple[int, ...]  # PyBullet joint index of each non-fixed joint, in DoF order
    chain_dof: tuple[int, ...]  # position of each chain joint in the DoF vector
    chain_joint: tuple[int, ...]  # PyBullet joint index of each chain joint
    link_index: dict[str, int]  # link name -> PyBullet link index (root: -1)
    tool_index: int
    R_tool_inertial: np.ndarray  # (3, 3) tool link's inertial axes in its link frame
    urdf: Path  # the file PyBullet loaded


def _quat(R: np.ndarray) -> list[float]:
    """Rotation matrix -> PyBullet quaternion (x, y, z, w)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = (
            0.25 * s,
            (R[2, 1] - R[1, 2]) / s,
            (R[0, 2] - R[2, 0]) / s,
            (R[1, 0] - R[0, 1]) / s,
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (
            (R[2, 1] - R[1, 2]) / s,
            0.25 * s,
            (R[0, 1] + R[1, 0]) / s,
            (R[0, 2] + R[2, 0]) / s,
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (
            (R[0, 2] - R[2, 0]) / s,
            (R[0, 1] + R[1, 0]) / s,
            0.25 * s,
            (R[1, 2] + R[2, 1]) / s,
        )
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (
            (R[1, 0] - R[0, 1]) / s,
            (R[0, 2] + R[2, 0]) / s,
            (R[1, 2] + R[2, 1]) / s,
            0.25 * s,
        )
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return [x / n, y / n, z / n, w / n]


def _rot(quat) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quat), dtype=float).reshape(3, 3)


def _pose(pos, quat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _rot(quat)
    T[:3, 3] = pos
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (exact transpose, no LU)."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _check_T(T, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{what} must be a finite 4x4 transform, got shape {list(T.shape)}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise InputError(f"{what}: rotation part must be a proper rotation (R R^T = I, det 1)")
    return T


def _set_inertial(link: ET.Element, mass: float, com, inertia: float) -> None:
    """Replace a URDF ``<link>``'s inertial by a point-like mass [kg] at ``com`` [m]."""
    for old in link.findall("inertial"):
        link.remove(old)
    ie = ET.Element("inertial")
    ET.SubElement(ie, "origin", xyz=" ".join(repr(float(c)) for c in com), rpy="0 0 0")
    ET.SubElement(ie, "mass", value=repr(float(mass)))
    i = repr(float(inertia))
    ET.SubElement(ie, "inertia", ixx=i, ixy="0", ixz="0", iyy=i, iyz="0", izz=i)
    link.insert(0, ie)


def _mass_of(link: ET.Element) -> float:
    ie = link.find("inertial")
    m = ie.find("mass") if ie is not None else None
    try:
        return float(m.get("value", "0")) if m is not None else 0.0
    except ValueError:
        return 0.0


def pybullet_urdf(robot: Robot, out_dir: Path) -> Path:
    """The URDF PyBullet must load so that it models what the kernels model.

    Returns ``robot.model.path`` itself when nothing needs changing; otherwise a copy in
    ``out_dir`` with absolute mesh paths where

    - links without mass (no ``<inertial>`` or mass 0) get :data:`MASSLESS`;
    - with a payload on a bundled robot (``tool_frame_link`` set): every link from
      ``tool_frame_link`` down gets :data:`MASSLESS`, then ``tool_frame_link`` gets the
      payload's mass at its COM (in the ``tool_frame_link`` frame);
    - with a payload on any other URDF: a fixed link ``casp_payload`` carrying the payload
      (COM in the ``tool_link`` frame) is added to ``robot.tool_link``.

    Inertia tensors of these masses are small spheres: the twin is used for statics only.
    """
    src = robot.model.path
    root = ET.parse(src).getroot()
    changed = False
    links = {el.get("name"): el for el in root.findall("link")}
    for el in links.values():
        if _mass_of(el) <= 0:
            _set_inertial(el, MASSLESS, (0.0, 0.0, 0.0), 1e-9)
            changed = True
    pl: Payload | None = robot.payload
    if pl is not None:
        changed = True
        mass = pl.mass if pl.mass > 0 else MASSLESS
        if robot.tool_frame_link is not None:
            if robot.tool_frame_link not in links:
                raise ModelError(
                    f"{src}: tool_frame_link {robot.tool_frame_link!r} is not a link of the URDF"
                )
            for name in subtree_links(robot.model, robot.tool_frame_link):
                _set_inertial(links[name], MASSLESS, (0.0, 0.0, 0.0), 1e-9)
            _set_inertial(links[robot.tool_frame_link], mass, pl.com, 1e-4 * mass)
        elif pl.mass > 0:
            name = _PAYLOAD_LINK
            while name in links:
                name += "_"
            link = ET.SubElement(root, "link", name=name)
            _set_inertial(link, mass, pl.com, 1e-4 * mass)
            joint = ET.SubElement(root, "joint", name=f"{robot.tool_link}-{name}", type="fixed")
            ET.SubElement(joint, "parent", link=robot.tool_link)
            ET.SubElement(joint, "child", link=name)
            ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    if not changed:
        return src
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn.startswith("file://"):
            fn = fn[len("file://") :]
        if fn:
            mesh.set("filename", str((src.parent / fn).resolve()))  # absolute stays absolute
    out_dir.mkdir(parents=True, exist_ok=True)
    k = len(list(out_dir.glob("*.urdf")))
    out = out_dir / f"{src.stem}.{k}.urdf"
    ET.ElementTree(root).write(out, encoding="utf-8", xml_declaration=True)
    return out


class Twin:
    """A PyBullet world (``p.DIRECT``, its own client) holding robots and a clamping field.

    Use as a context manager or call :meth:`close`. Gravity is :data:`GRAVITY_WORLD`.
    """

    def __init__(self) -> None:
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise RuntimeError("pybullet: cannot connect a DIRECT client")
        self._gravity = np.array(GRAVITY_WORLD)
        p.setGravity(*GRAVITY_WORLD, physicsClientId=self.cid)
        self._robots: dict[str, _Entry] = {}
        self._tmp: Path | None = None
        self.field_body: int | None = None
        self._static: dict[str, int] = {}  # fixtures, specimens: name -> body id

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Disconnect from PyBullet and remove temporary URDF copies (idempotent)."""
        if self.cid is not None and self.cid >= 0:
            try:
                p.disconnect(physicsClientId=self.cid)
            except p.error:
                pass
        self.cid = -1
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> Twin:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: modules may already be gone
            pass

    def _tmpdir(self) -> Path:
        if self._tmp is None:
            self._tmp = Path(tempfile.mkdtemp(prefix="casp_twin_"))
        return self._tmp

    # ------------------------------------------------------------------ building
    @property
    def robot_names(self) -> tuple[str, ...]:
        return tuple(self._robots)

    def robot(self, name: str) -> Robot:
        return self._entry(name).robot

    def body(self, name: str) -> int:
        """PyBullet body id of a robot, or of the field (:data:`FIELD`)."""
        if name == FIELD:
            if self.field_body is None:
                raise InputError("the twin has no clamping field; call load_cell first")
            return self.field_body
        if name in self._static:
            return self._static[name]
        return self._entry(name).body

    def _add_static(self, name: str, shape: int, T_world) -> str:
        if name in self._static or name in self._robots or name == FIELD:
            raise InputError(f"the twin already has a body named {name!r}")
        T = _check_T(T_world, f"{name} pose")
        self._static[name] = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=shape,
            basePosition=[float(v) for v in T[:3, 3]],
            baseOrientation=_quat(T[:3, :3]),
            physicsClientId=self.cid,
        )
        return name

    def add_box(self, name: str, center, size, yaw: float = 0.0) -> str:
        """A static box (e.g. a clamping fixture): ``center`` (3,) and ``size`` (3,) [m] in the
        world (cell) frame, turned by ``yaw`` [rad] about z; the same objects as
        :meth:`casp_twin.engines.collision.CollisionWorld.from_cell` takes, so the two stay in sync."""
        size = np.asarray(size, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size) & (size > 0)):
            raise InputError(f"{name}: box size must be 3 numbers > 0 m, got {size.tolist()}")
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[float(v) / 2 for v in size], physicsClientId=self.cid)
        T = np.eye(4)
        c, s_ = math.cos(yaw), math.sin(yaw)
        T[:3, :3] = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = np.asarray(center, dtype=float)
        return self._add_static(name, shape, T)

    def add_cylinder(self, name: str, p0, p1, radius: float) -> str:
        """A static cylinder from ``p0`` to ``p1`` (3,) [m], world (cell) frame (e.g. a specimen)."""
        p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
        axis = p1 - p0
        length = float(np.linalg.norm(axis))
        if not (length > 0 and math.isfinite(length) and radius > 0):
            raise InputError(f"{name}: cylinder needs two distinct points and a radius > 0 m, got length {length}, radius {radius}")
        z = axis / length
        x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T[:3, 3] = 0.5 * (p0 + p1)
        shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=float(radius), height=length, physicsClientId=self.cid)
        return self._add_static(name, shape, T)

    def add_body(self, name: str, kind: str, params, T_world) -> str:
        """A static body of a test set-up at the pose ``T_world (4, 4)`` (its centre, cell frame):
        ``kind`` ``box`` (params: size x, y, z [m]) or ``cylinder`` (params: radius, length [m],
        along its local z), as :class:`casp_twin.models.setup.Body` describes them."""
        v = [float(x) for x in params]
        if kind == "box" and len(v) == 3 and all(x > 0 and math.isfinite(x) for x in v):
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[x / 2 for x in v], physicsClientId=self.cid)
        elif kind == "cylinder" and len(v) == 2 and all(x > 0 and math.isfinite(x) for x in v):
            shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=v[0], height=v[1], physicsClientId=self.cid)
        else:
            raise InputError(f"{name}: body kind {kind!r} with params {v} (box: 3 sizes > 0 m; cylinder: radius, length > 0 m)")
        return self._add_static(name, shape, T_world)

    def move_body(self, name: str, T_world) -> None:
        """Put the static body ``name`` (fixture, specimen, yoke, ...) at the pose ``T_world (4, 4)``
        (a body that moves with a robot's TCP during the load: reset every step, no dynamics)."""
        if name not in self._static:
            raise InputError(f"the twin has no static body named {name!r}")
        T = np.asarray(T_world, dtype=float)
        p.resetBasePositionAndOrientation(self._static[name], [float(v) for v in T[:3, 3]], _quat(T[:3, :3]),
                                          physicsClientId=self.cid)

    def T_world_base(self, name: str) -> np.ndarray:
        """(4, 4) base pose of robot ``name`` in the world (cell) frame."""
        return self._entry(name).T_world_base.copy()

    def _entry(self, name: str) -> _Entry:
        try:
            return self._robots[name]
        except KeyError:
            raise InputError(
                f"robot {name!r} is not in the twin; robots: {', '.join(self._robots) or 'none'}"
            ) from None

    def add_robot(self, robot: Robot, base_T=None, name: str | None = None, q=None) -> str:
        """Load ``robot`` (fixed base) with its root link at ``base_T (4, 4)`` in the world.

        Args:
            robot: from :func:`~casp_twin.models.robot.load_robot`; its tool (TCP offset, payload)
                is modelled exactly as the kernels model it (see :func:`pybullet_urdf`).
            base_T: world <- robot base transform (default identity).
            name: unique name in the twin (default ``robot.name``).
            q: (6,) initial joint angles [rad] (default: zeros).

        Returns:
            The robot's name in the twin.
        """
        name = robot.name if name is None else str(name)
        if name in self._robots or name == FIELD:
            raise InputError(f"robot name {name!r} is already used in the twin")
        T_wb = _check_T(np.eye(4) if base_T is None else base_T, f"robot {name}: base_T")
        urdf = pybullet_urdf(robot, self._tmpdir())
        try:
            body = p.loadURDF(
                str(urdf),
                basePosition=[float(v) for v in T_wb[:3, 3]],
                baseOrientation=_quat(T_wb[:3, :3]),
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.cid,
            )
        except p.error as e:
            raise ModelError(f"{robot.model.path}: pybullet cannot load the URDF ({e})") from None
        joint_index: dict[str, int] = {}
        link_index = {p.getBodyInfo(body, physicsClientId=self.cid)[0].decode(): -1}
        dof = []
        for i in range(p.getNumJoints(body, physicsClientId=self.cid)):
            info = p.getJointInfo(body, i, physicsClientId=self.cid)
            joint_index[info[1].decode()] = i
            link_index[info[12].decode()] = i
            if info[2] != p.JOINT_FIXED:
                dof.append(i)
        missing = [j for j in robot.joint_names if j not in joint_index]
        if missing or robot.chain.tool_link not in link_index:
            raise ModelError(
                f"{urdf}: pybullet did not load joints {missing} / tool link {robot.chain.tool_link!r}"
            )
        chain_joint = tuple(joint_index[j] for j in robot.joint_names)
        # PyBullet's base frame is the root's inertial frame; its world pose after loading
        _, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
        R_base_root = T_wb[:3, :3].T @ _rot(orn)
        entry = _Entry(
            robot=robot,
            body=body,
            T_world_base=T_wb.copy(),
            R_base_root=R_base_root,
            dof=tuple(dof),
            chain_dof=tuple(dof.index(j) for j in chain_joint),
            chain_joint=chain_joint,
            link_index=link_index,
            tool_index=link_index[robot.chain.tool_link],
            R_tool_inertial=_rot(
                p.getDynamicsInfo(
                    body, link_index[robot.chain.tool_link], physicsClientId=self.cid
                )[4]
            ),
            urdf=urdf,
        )
        self._robots[name] = entry
        self.set_q(name, np.zeros(6) if q is None else q, check=q is not None)
        return name

    def load_cell(self, cell, robots: dict[str, Robot] | None = None) -> dict[str, Robot]:
        """Add a :class:`~casp_twin.models.cell.Cell`: the clamping field as a static box (top at
        ``field.surface_z``, ``field.thickness`` deep, spanning ``[0, length] x [0, width]``)
        and every robot at its base pose and home configuration.

        Args:
            cell: the cell.
            robots: optional placement name -> Robot to use instead of
                :func:`casp_twin.models.robot.robot_for_placement` (which needs a bundled model).

        Returns:
            placement name -> Robot as added.
        """
        f = cell.field
        if self.field_body is not None:
            raise InputError("the twin already holds a clamping field")
        half = [f.length / 2, f.width / 2, f.thickness / 2]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.cid)
        self.field_body = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=shape,
            basePosition=[f.length / 2, f.width / 2, f.surface_z - f.thickness / 2],
            physicsClientId=self.cid,
        )
        out = {}
        for pl in cell.robots:
            r = (robots or {}).get(pl.name) or robot_for_placement(pl)
            self.add_robot(r, cell.T_cell_base(pl.name), name=pl.name, q=pl.home_q)
            out[pl.name] = r
        return out

    # ------------------------------------------------------------------ queries
    def _q_lists(self, e: _Entry, q) -> list[float]:
        if len(e.chain_dof) == len(e.dof) and e.chain_dof == tuple(range(len(e.dof))):
            qf = np.asarray(q, dtype=float).ravel().tolist()  # the common case: the DoFs are the chain
            if len(qf) != len(e.dof):
                raise ValueError(f"expected {len(e.dof)} joint values, got {len(qf)}")
            return qf
        qf = [0.0] * len(e.dof)
        for k, v in zip(e.chain_dof, q, strict=True):
            qf[k] = float(v)
        return qf

    def set_q(self, name: str, q, check: bool = True) -> np.ndarray:
        """Set robot ``name``'s joints to ``q (6,)`` [rad] (validated against the limits)."""
        e = self._entry(name)
        q = np.asarray(q, dtype=float)
        if check:
            if q.ndim != 1:
                raise InputError(
                    f"q must be one configuration of 6 joint angles, got shape {list(q.shape)}"
                )
            q = e.robot.check_q(q)[0]
        for j, v in zip(e.chain_joint, q, strict=True):
            p.resetJointState(e.body, j, float(v), 0.0, physicsClientId=self.cid)
        return q

    def _link_pose_world(self, e: _Entry, link: int, exact: bool = True) -> np.ndarray:
        """World pose of a link frame. ``exact``: the COM frame composed with the inverse of
        the local inertial frame (double precision); otherwise getLinkState's own link frame."""
        if link < 0:
            pos, orn = p.getBasePositionAndOrientation(e.body, physicsClientId=self.cid)
            local = p.getDynamicsInfo(e.body, -1, physicsClientId=self.cid)
            return _pose(pos, orn) @ _inv(_pose(local[3], local[4]))
        s = p.getLinkState(e.body, link, computeForwardKinematics=True, physicsClientId=self.cid)
        if not exact:
            return _pose(s[4], s[5])
        return _pose(s[0], s[1]) @ self._inv_local(e, link, s)

    def _inv_local(self, e: _Entry, link: int, s) -> np.ndarray:
        """Inverse of a link's (constant) local inertial frame, cached."""
        cache = self.__dict__.setdefault("_local_inv", {})
        key = (e.body, link)
        if key not in cache:
            cache[key] = _inv(_pose(s[2], s[3]))
        return cache[key]

    def tcp_pose(self, name: str, q=None, exact: bool = True) -> np.ndarray:
        """TCP pose ``T_base_tcp (4, 4)`` of robot ``name`` in its base frame.

        Args:
            q: (6,) joint angles [rad] (default: the current joint state).
            exact: getLinkState's ``worldLinkFrame`` ([4], [5]) is rounded to float
                precision (errors up to 4e-7 m and 5e-7 in rotation entries, measured),
                while its COM frame ([0], [1]) and local inertial frame ([2], [3]) are
                double; True (default) composes the link frame from those (agrees with the
                kernels to 1e-14), False returns [4], [5] as they are.
        """
        e = self._entry(name)
        if q is not None:
            self.set_q(name, q)
        T_w_tool = self._link_pose_world(e, e.tool_index, exact)
        return _inv(e.T_world_base) @ T_w_tool @ make_transform(e.robot.tcp)

    def jacobian(self, name: str, q) -> np.ndarray:
        """Geometric Jacobian ``J_base (6, 6)`` at the TCP: rows (vx, vy, vz, wx, wy, wz) in
        base-frame axes, columns the six chain joints."""
        e = self._entry(name)
        q = self.set_q(name, q)
        qf = self._q_lists(e, q)
        # localPosition: from the tool link's frame origin, along its inertial axes (module doc)
        local = e.R_tool_inertial.T @ np.asarray(e.robot.tcp, dtype=float)
        return self._jacobian_local(e, qf, local)

    def _jacobian_local(self, e: _Entry, qf: list[float], local_position) -> np.ndarray:
        """PyBullet's Jacobian at ``localPosition`` (its own convention), base-frame axes."""
        zero = [0.0] * len(qf)
        lin, ang = p.calculateJacobian(
            e.body,
            e.tool_index,
            [float(v) for v in local_position],
            qf,
            zero,
            zero,
            physicsClientId=self.cid,
        )
        J_root = np.vstack([np.asarray(lin, dtype=float), np.asarray(ang, dtype=float)])[
            :, list(e.chain_dof)
        ]
        J = np.empty_like(J_root)
        J[:3] = e.R_base_root @ J_root[:3]
        J[3:] = e.R_base_root @ J_root[3:]
        return J

    def gravity_torque(self, name: str, q) -> np.ndarray:
        """Holding torques ``tau_gravity (6,)`` [N*m] at ``q (6,)`` [rad] (zero velocity and
        acceleration) under the world's gravity, whatever the base orientation."""
        e = self._entry(name)
        q = self.set_q(name, q)
        qf = self._q_lists(e, q)
        zero = [0.0] * len(qf)
        # inverse dynamics takes the gravity vector as given in PyBullet's base frame
        R_world_root = e.T_world_base[:3, :3] @ e.R_base_root
        g_root = R_world_root.T @ self._gravity
        p.setGravity(*(float(v) for v in g_root), physicsClientId=self.cid)
        try:
            tau = p.calculateInverseDynamics(e.body, qf, zero, zero, physicsClientId=self.cid)
        finally:
            p.setGravity(*(float(v) for v in self._gravity), physicsClientId=self.cid)
        return np.asarray(tau, dtype=float)[list(e.chain_dof)]

    def closest_points(self, a: str, b: str, distance: float) -> list[ClosestPoint]:
        """Closest points between bodies ``a`` and ``b`` (robot names or :data:`FIELD`)
        that are at most ``distance`` [m] apart, at the current joint states.

        Thin wrapper of ``getClosestPoints``; positions in the world frame.
        """
        if not (isinstance(distance, (int, float)) and math.isfinite(distance) and distance >= 0):
            raise InputError(f"distance must be a finite number >= 0 m, got {distance}")
        ba, bb = self.body(a), self.body(b)
        names = {FIELD: {-1: FIELD}, **{k: {-1: k} for k in self._static}}
        for n, e in self._robots.items():
            names[n] = {i: k for k, i in e.link_index.items()}
        pts = p.getClosestPoints(ba, bb, float(distance), physicsClientId=self.cid)
        return [
            ClosestPoint(
                a,
                names[a].get(c[3], str(c[3])),
                b,
                names[b].get(c[4], str(c[4])),
                np.array(c[5]),
                np.array(c[6]),
                np.array(c[7]),
                float(c[8]),
            )
            for c in pts
        ]


# ---------------------------------------------------------------------- physics (casp_twin.sim)
@dataclass(frozen=True)
class Contact:
    """One contact point of a simulated step: bodies and links by name, world position [m],
    ``distance`` [m] (negative: penetration) and normal force [N]."""

    body_a: str
    link_a: str
    body_b: str
    link_b: str
    position: tuple[float, float, float]
    distance: float
    normal_force: float


class PhysicsTwin(Twin):
    """The twin as a physics simulation (``stepSimulation`` in ``p.DIRECT``) for :mod:`casp_twin.sim`.

    One robot is *driven* (:meth:`drive`): PyBullet's default velocity motors are switched off
    (``VELOCITY_CONTROL`` with zero force) so that :meth:`step` applies exactly the given joint
    torques (``TORQUE_CONTROL``), and link damping is set to zero so the plant is the rigid-body
    model of eq. (1). Other robots are held at their configuration by PyBullet's position motors.

    PyBullet facts used here (checked by ``tests/test_sim_engine.py``):

    - ``calculateInverseDynamics`` and ``calculateMassMatrix`` take the world gravity as if
      given in the robot's root inertial frame (see :class:`Twin`); both are converted.
    - ``enableJointForceTorqueSensor`` on the fixed joint between flange and tool: ``getJointState``
      ``[2]`` is the wrench the parent side (flange) exerts on the child (tool), in the child
      link's inertial (COM) frame, moment about the COM (measured, see :meth:`sensor_wrench_world`).
    - ``applyExternalForce(..., flags=WORLD_FRAME)`` takes a world position and force and lasts
      one ``stepSimulation``.
    """

    def __init__(self, dt: float = 1e-3) -> None:
        super().__init__()
        self.set_time_step(dt)
        self._driven: dict[str, dict] = {}

    def set_time_step(self, dt: float) -> None:
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and 0 < dt <= 0.1):
            raise InputError(f"physics time step must be in (0, 0.1] s, got {dt}")
        self.dt = float(dt)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, physicsClientId=self.cid)

    def hold(self, name: str, q) -> None:
        """Hold robot ``name`` at ``q (6,)`` [rad] with PyBullet's position motors (parked robots)."""
        e = self._entry(name)
        q = self.set_q(name, q)
        eff = [float(max(v, 1.0) * 10.0) for v in e.robot.tau_max]
        p.setJointMotorControlArray(e.body, list(e.chain_joint), p.POSITION_CONTROL,
                                    targetPositions=[float(v) for v in q], forces=eff,
                                    physicsClientId=self.cid)

    def drive(self, name: str, q, qd=None, sensor_joint: str | None = None) -> None:
        """Make robot ``name`` torque-driven, starting at ``q``, ``qd`` (6,) [rad, rad/s].

        ``sensor_joint``: the joint whose force/torque sensor is enabled (the flange-tool joint).
        """
        e = self._entry(name)
        n = p.getNumJoints(e.body, physicsClientId=self.cid)
        p.setJointMotorControlArray(e.body, list(range(n)), p.VELOCITY_CONTROL,
                                    targetVelocities=[0.0] * n, forces=[0.0] * n, physicsClientId=self.cid)
        for link in range(-1, n):
            p.changeDynamics(e.body, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                             physicsClientId=self.cid)
        sj = None
        if sensor_joint is not None:
            names = {p.getJointInfo(e.body, i, physicsClientId=self.cid)[1].decode(): i for i in range(n)}
            if sensor_joint not in names:
                raise InputError(f"robot {name}: no joint {sensor_joint!r} for the F/T sensor; joints: {', '.join(names)}")
            sj = names[sensor_joint]
            p.enableJointForceTorqueSensor(e.body, sj, True, physicsClientId=self.cid)
        self._driven[name] = {"sensor": sj}
        self.set_state(name, q, qd)

    def set_state(self, name: str, q, qd=None) -> None:
        e = self._entry(name)
        qd = np.zeros(6) if qd is None else np.asarray(qd, float)
        for j, v, w in zip(e.chain_joint, np.asarray(q, float), qd, strict=True):
            p.resetJointState(e.body, j, float(v), float(w), physicsClientId=self.cid)

    def state(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities (6,), (6,) [rad, rad/s] of robot ``name``. (PyBullet
        reports no applied torque in ``TORQUE_CONTROL``: the caller knows what it applied.)"""
        e = self._entry(name)
        st = p.getJointStates(e.body, list(e.chain_joint), physicsClientId=self.cid)
        return np.array([s[0] for s in st]), np.array([s[1] for s in st])

    def _root_gravity(self, e: _Entry) -> np.ndarray:
        R_world_root = e.T_world_base[:3, :3] @ e.R_base_root
        return R_world_root.T @ self._gravity

    def inverse_dynamics(self, name: str, q, qd, qdd) -> np.ndarray:
        """PyBullet's ``calculateInverseDynamics`` (6,) [N*m] at one state, world gravity."""
        e = self._entry(name)
        cache = self.__dict__.setdefault("_id_gravity", {})
        if name not in cache:
            g = self._root_gravity(e)
            cache[name] = (g, bool(np.abs(g - self._gravity).max() > 1e-12))
        g, swap = cache[name]
        if swap:
            p.setGravity(*(float(v) for v in g), physicsClientId=self.cid)
        try:
            tau = p.calculateInverseDynamics(e.body, self._q_lists(e, q), self._q_lists(e, qd),
                                             self._q_lists(e, qdd), physicsClientId=self.cid)
        finally:
            if swap:
                p.setGravity(*(float(v) for v in self._gravity), physicsClientId=self.cid)
        return np.asarray(tau, float)[list(e.chain_dof)]

    def mass_matrix(self, name: str, q) -> np.ndarray:
        """Joint-space inertia matrix ``B(q)`` (6, 6) [kg*m^2] (``calculateMassMatrix``)."""
        e = self._entry(name)
        M = np.asarray(p.calculateMassMatrix(e.body, self._q_lists(e, q), physicsClientId=self.cid), float)
        idx = list(e.chain_dof)
        return M[np.ix_(idx, idx)]

    def tcp_jacobian(self, name: str, q=None) -> np.ndarray:
        """Geometric Jacobian (6, 6) at the TCP, base axes, at ``q`` (default: the current state)."""
        e = self._entry(name)
        q = self.state(name)[0] if q is None else q
        c = self._driven.setdefault(name, {})
        if "local_tcp" not in c:
            c["local_tcp"] = e.R_tool_inertial.T @ np.asarray(e.robot.tcp, dtype=float)
        return self._jacobian_local(e, self._q_lists(e, q), c["local_tcp"])

    def tcp_pose_now(self, name: str) -> np.ndarray:
        """TCP pose (4, 4) in the base frame at the current joint state."""
        e = self._entry(name)
        c = self._driven.get(name, {})
        if "T_base_world" not in c:
            c["T_base_world"] = _inv(e.T_world_base)
            c["T_tool_tcp"] = make_transform(e.robot.tcp)
        return c["T_base_world"] @ self._link_pose_world(e, e.tool_index) @ c["T_tool_tcp"]

    def apply_tcp_wrench(self, name: str, force_base, torque_base, T=None) -> None:
        """Apply an external force [N] at the TCP and a torque [N*m] on the TCP's link, both in
        the robot's base axes, for the next :meth:`step` (what the specimen exerts on the robot).
        ``T``: the current TCP pose in the base frame if the caller has it."""
        e = self._entry(name)
        Rw = e.T_world_base[:3, :3]
        T = e.T_world_base @ (self.tcp_pose_now(name) if T is None else T)
        f = Rw @ np.asarray(force_base, float)
        m = Rw @ np.asarray(torque_base, float)
        p.applyExternalForce(e.body, e.tool_index, [float(v) for v in f], [float(v) for v in T[:3, 3]],
                             p.WORLD_FRAME, physicsClientId=self.cid)
        p.applyExternalTorque(e.body, e.tool_index, [float(v) for v in m], p.WORLD_FRAME, physicsClientId=self.cid)

    def step(self, name: str, tau) -> None:
        """Apply joint torques ``tau (6,)`` [N*m] to the driven robot and advance one time step."""
        e = self._entry(name)
        p.setJointMotorControlArray(e.body, list(e.chain_joint), p.TORQUE_CONTROL,
                                    forces=[float(v) for v in tau], physicsClientId=self.cid)
        p.stepSimulation(physicsClientId=self.cid)

    def step_many(self, taus: dict) -> None:
        """Apply joint torques ``taus[name] (6,)`` [N*m] to every named driven robot, then advance
        the world by one time step (two robots on one clock: both act in the same step)."""
        for name, tau in taus.items():
            e = self._entry(name)
            p.setJointMotorControlArray(e.body, list(e.chain_joint), p.TORQUE_CONTROL,
                                        forces=[float(v) for v in tau], physicsClientId=self.cid)
        p.stepSimulation(physicsClientId=self.cid)

    def sensor_raw(self, name: str) -> np.ndarray:
        """The F/T sensor joint's ``jointReactionForces`` (6,) as PyBullet gives them."""
        e = self._entry(name)
        sj = self._driven[name]["sensor"]
        if sj is None:
            raise InputError(f"robot {name} has no F/T sensor enabled")
        return np.asarray(p.getJointState(e.body, sj, physicsClientId=self.cid)[2], float)

    def sensor_frame(self, name: str) -> np.ndarray:
        """World pose (4, 4) of the sensor joint's child link frame (the tool frame at the flange)."""
        e = self._entry(name)
        sj = self._driven[name]["sensor"]
        return self._link_pose_world(e, sj)

    def contacts(self, name: str) -> list[Contact]:
        """Every contact point of robot ``name`` after the last step (``getContactPoints``)."""
        e = self._entry(name)
        pts = p.getContactPoints(bodyA=e.body, physicsClientId=self.cid)
        if not pts:
            return []
        names = {self.field_body: (FIELD, {-1: FIELD})} if self.field_body is not None else {}
        for k, b in self._static.items():
            names[b] = (k, {-1: k})
        for n_, en in self._robots.items():
            names[en.body] = (n_, {i: k for k, i in en.link_index.items()})
        out = []
        for c in pts:
            na, la = names.get(c[1], (str(c[1]), {}))
            nb, lb = names.get(c[2], (str(c[2]), {}))
            out.append(Contact(na, la.get(c[3], str(c[3])), nb, lb.get(c[4], str(c[4])),
                               tuple(float(v) for v in c[5]), float(c[8]), float(c[9])))
        return out

    def sensor_wrench_world(self, name: str):
        """The F/T sensor's reading as world vectors: force the flange exerts on the tool [N], its
        moment about the tool's centre of mass [N*m], and that centre (3,) [m].

        PyBullet's ``jointReactionForces`` of the sensor joint are that wrench in the child link's
        inertial (COM) frame, moment about the COM: measured in ``tests/test_sim_engine.py`` against
        the statics of a held tool under a known external wrench (force and moment to 1e-6)."""
        e = self._entry(name)
        sj = self._driven[name]["sensor"]
        raw = np.asarray(p.getJointState(e.body, sj, physicsClientId=self.cid)[2], float)
        s = p.getLinkState(e.body, sj, computeForwardKinematics=True, physicsClientId=self.cid)
        R = _rot(s[1])
        return R @ raw[:3], R @ raw[3:], np.asarray(s[0], float)

    def sensor_child_mass(self, name: str) -> float:
        """Mass [kg] of the link behind the F/T sensor (what the sensor's gravity compensation takes off)."""
        e = self._entry(name)
        return float(p.getDynamicsInfo(e.body, self._driven[name]["sensor"], physicsClientId=self.cid)[0])

    def disable_collision(self, name: str, links, other: str) -> None:
        """No collision between the given links of robot ``name`` and the static body ``other``."""
        e = self._entry(name)
        ob = self.body(other)
        for ln in links:
            if ln in e.link_index:
                p.setCollisionFilterPair(e.body, ob, e.link_index[ln], -1, 0, physicsClientId=self.cid)


# ---------------------------------------------------------------------- the PyBullet engine
_ENGINE_TWINS: dict = {}  # (pid, id(robot)) -> (Twin, robot name, chain link indices)


def _engine_twin(robot: Robot):
    import os

    key = (os.getpid(), id(robot))
    got = _ENGINE_TWINS.get(key)
    if got is None:
        tw = Twin()
        tw.add_robot(robot, np.eye(4), name="engine")
        e = tw._entry("engine")
        got = (tw, e)
        _ENGINE_TWINS[key] = got
    return got


def engine_frames(robot: Robot, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """PyBullet's view of configurations ``q (N, 6)`` [rad], base frame: joint axes ``z (N, 6, 3)``
    (the Jacobian's angular columns), TCP offsets from the joint origins ``d (N, 6, 3)`` [m] (link
    frames of ``getLinkState``), holding torques ``g (N, 6)`` [N*m] with the counterbalance
    offset (``calculateInverseDynamics``), and the Jacobian ``J (N, 6, 6)`` (``calculateJacobian``)."""
    tw, e = _engine_twin(robot)
    q = np.atleast_2d(np.asarray(q, float))
    n = q.shape[0]
    z = np.empty((n, 6, 3))
    d = np.empty((n, 6, 3))
    g = np.empty((n, 6))
    J = np.empty((n, 6, 6))
    T_bw = _inv(e.T_world_base)
    for i in range(n):
        J[i] = tw.jacobian("engine", q[i])
        g[i] = tw.gravity_torque("engine", q[i])
        T_tcp = tw.tcp_pose("engine")
        for j, link in enumerate(e.chain_joint):
            o = (T_bw @ tw._link_pose_world(e, link))[:3, 3]
            d[i, j] = T_tcp[:3, 3] - o
        z[i] = J[i, 3:].T
    if robot.counterbalance is not None:
        g = g + robot.counterbalance.torque_offset(q)
    return z, d, g, J


def engine_capacity(robot: Robot, q):
    """:meth:`casp_twin.models.robot.Robot.capacity` with the Jacobian, holding torques and TCP poses from
    PyBullet instead of the numpy kernels (the statics stay the same formulas)."""

    q = np.atleast_2d(np.asarray(q, float))
    robot._need_efforts()
    _, _, g, J = engine_frames(robot, q)
    tw, _ = _engine_twin(robot)
    T = np.array([tw.tcp_pose("engine", qi) for qi in q]) if q.shape[0] else np.zeros((0, 4, 4))
    return robot.capacity_from(q, T, J, g)


def with_engine(robot: Robot, engine: str) -> Robot:
    """``robot`` itself for ``engine='numpy'``; for ``'pybullet'`` a copy whose capacity and slice
    evaluations use PyBullet (:func:`engine_capacity`, :func:`engine_frames`)."""
    if engine == "numpy":
        return robot
    if engine != "pybullet":
        raise InputError(f"--engine must be numpy or pybullet, got {engine!r}")
    from dataclasses import fields

    return PyBulletRobot(**{f.name: getattr(robot, f.name) for f in fields(robot)})


@dataclass(frozen=True)
class PyBulletRobot(Robot):
    """A :class:`Robot` whose ``capacity`` (force maps, ``casp capacity``) and slice frames
    (``casp map heatmap``) come from the PyBullet twin (``--engine pybullet``)."""

    def capacity(self, q, check: bool = True, chunk: int = 4096):
        q = self.check_q(q) if check else np.atleast_2d(np.asarray(q, dtype=float))
        return engine_capacity(self, q)

    def engine_frames(self, q):
        z, d, g, _ = engine_frames(self, q)
        return z, d, g
