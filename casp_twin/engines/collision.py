"""Collision world of the cell in python-fcl: the only module that imports ``fcl`` (and ``trimesh``).

The world frame is the cell frame (like :class:`casp_twin.engines.twin.Twin`). It holds

- every robot's link collision geometry from its URDF: ``box``, ``cylinder`` and ``sphere`` as
  FCL primitives, meshes loaded with trimesh into ``fcl.BVHModel`` (triangle soups, so mesh
  distances are to the surface, not to a convex hull);
- the floor the robots stand on (:meth:`CollisionWorld.from_cell`): a box whose top is the
  lowest robot base's height, 100 m x 100 m around the field; each robot's base (the links on
  its base body) stands on it and is allowed against it;
- the clamping field as a box (top at ``field.surface_z``, ``field.thickness`` deep, over
  ``[0, length] x [0, width]``);
- fixtures (boxes, centre and size in the cell frame, optional yaw) and specimens (cylinders
  between two cell points), given by the caller.

Names: a robot link is ``"<robot>/<link>"`` (e.g. ``robot_1/link_3``), the others are
``floor``, ``field``, ``fixture_<i>``, ``specimen_<i>``.

What :meth:`CollisionWorld.check` tests for robot ``name`` at ``q``: its links against the
floor, the field, the fixtures and specimens, every other robot at that robot's current
configuration (:meth:`CollisionWorld.set_q`), and its own links against each other except the
*allowed-collision list*. A pair violates the clearance when its distance is below
``margin`` (default 0.02 m); an overlap violates it at every margin, 0 included. Overlapping
pairs have distance -1: FCL's unsigned distance (its signed-distance mode aborted the process
on touching cylinders, fcl 0.7 / libccd), so there is no penetration depth.

Allowed-collision list of each robot (built in :meth:`CollisionWorld.add_robot`, readable as
:attr:`CollisionWorld.allowed`):

1. links on the same rigid body (joined by fixed joints, e.g. ``link_6``, ``flange``, ``tool``);
2. adjacent links: parent and child through one moving joint (the base and ``link_1``,
   ``link_1`` and ``link_2``, ...);
3. link pairs closer than the margin at the robot's home configuration (the cell's
   ``home_deg``): such envelopes overlap by design (a real arm's castings nest there), and
   home must be a valid start. Detected when the robot is added; the pairs found are in
   :attr:`CollisionWorld.home_allowed`. For the generated KR 1000 titan at HOME
   (0, -90, 90, 0, 0, 0) deg there are none: its closest non-adjacent pair at home is
   ``link_4``-``link_6`` at 0.045 m (a test asserts both).

How a query runs (the fast path, :mod:`casp_twin.kernels.collision_bounds`): for every pair that is
not allowed, a compiled kernel computes the configuration's frames and a lower bound of the
pair's distance from bounding spheres and from the separating axes of boxes that contain
each shape (two per cylinder, an octagonal prism), and proves overlaps with boxes inside the
shapes. FCL's exact distance is called only for the pairs the bounds leave undecided (within
the margin of contact) or, for reports and clearances, in the order of the bounds until no
bound is below the smallest distance found. The answers are FCL's own: a pair the bounds call
free is at least the margin apart, a proven overlap is an overlap. The tests compare every
query with FCL on every pair (:meth:`CollisionWorld.brute_force_valid`) on thousands of
seeded configurations, near contact included, and with PyBullet's closest points.

- :meth:`CollisionWorld.is_valid`: one configuration, yes/no (the planners' callback);
- :meth:`CollisionWorld.valid_many`: a batch of configurations (dense path checks, force-map
  filters);
- :meth:`CollisionWorld.check` / :meth:`~CollisionWorld.min_distance`: the pairs closer than
  the margin, the smallest distance and its pair (reports, clearances).

Size: the one FCL adapter (no other module imports ``fcl``): building the world from the
cell, robots and set-up bodies, the compiled-bounds fast path and every query the stages ask;
splitting it would spread the engine over several modules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import fcl
import numpy as np

from ..errors import InputError, ModelError
from ..kernels import collision_bounds as _cb
from ..kernels import kinematics as _kin

DEFAULT_MARGIN = 0.02  # [m] clearance every non-allowed pair must keep
FIELD = "field"
FLOOR = "floor"
FLOOR_SIZE = 100.0  # [m] side of the floor box (centred on the field)
FLOOR_THICKNESS = 1.0  # [m]


@dataclass(frozen=True)
class CollisionReport:
    """Result of :meth:`CollisionWorld.check`.

    Attributes:
        ok: True when every checked pair is at least ``margin`` apart (and none overlaps).
        pairs: the pairs closer than the margin, as sorted unique ``(a, b)`` names (link level).
        min_distance: smallest distance [m] over all checked pairs; ``-1`` when some pair
            overlaps (FCL's unsigned distance gives no depth); ``inf`` with nothing to check.
        closest: the names of the pair at ``min_distance``.
    """

    ok: bool
    pairs: list[tuple[str, str]]
    min_distance: float
    closest: tuple[str, str] | None = None


@dataclass
class _Shape:
    obj: fcl.CollisionObject
    geom: object
    owner: str  # robot name or "" for the environment
    link: str  # full name ("robot_1/link_3", "field", "fixture_0")
    body: int  # robot body index 0..5, -1 base, -2 environment
    T_body_shape: np.ndarray  # (4, 4) body (joint) frame -> shape frame (env: cell -> shape)
    kind: str
    shape_name: str
    sphere: tuple = (np.zeros(3), 0.0)  # bounding sphere (centre in the shape frame, radius)
    boxes: list = field(default_factory=list)  # collision_bounds.shape_boxes in the shape frame


@dataclass
class _RobotEntry:
    name: str
    robot: object
    T_cell_base: np.ndarray
    shapes: list[int]  # indices into world._shapes
    q: np.ndarray
    objs: list = field(repr=False, default_factory=list)
    link_body: dict[str, int] = field(default_factory=dict)
    fk: tuple = ()  # (O, OK, OK2) (6, 4, 4) each: joint origin and its products with the axis skews
    kin: tuple = field(repr=False, default=())  # arrays of the kernel (robot part), see _robot_arrays
    T_shapes: np.ndarray = field(repr=False, default=None)  # (S, 3, 4) current cell -> shape
    pushed: np.ndarray = field(repr=False, default=None)  # (S,) FCL object holds T_shapes[k]
    stale: bool = False  # some FCL objects lag behind T_shapes
    sL: np.ndarray = field(repr=False, default=None)  # (S, 3, 4) body -> shape
    pack0: tuple = field(repr=False, default=())  # packed kernel arrays without static shapes
    version: int = 0  # bumped whenever the robot moves (the other robots' static data key)


@dataclass
class _Fast:
    """The kernel's view of one robot's checks (rebuilt when the world changes)."""

    args: tuple  # (F, I): the packed kernel arrays (collision_bounds.pack)
    pair_i: np.ndarray  # (P,) world shape index of each pair's robot shape
    pair_j: np.ndarray  # (P,) world shape index of the other shape
    obj_a: list  # (P,) local robot shape index
    obj_b: list  # (P,) FCL object of the other shape, or None for a self pair (use local index)
    loc_b: list  # (P,) local index of the other shape for self pairs, else -1
    key: tuple  # the other robots' configurations it was built for
    lb: np.ndarray  # (P,) buffer: lower bounds of the pair distances [m]
    hit: np.ndarray  # (P,) buffer: proven overlaps


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


@lru_cache(maxsize=64)
def _mesh_arrays(path: str, scale: tuple[float, float, float]):
    import trimesh  # only here: meshes are optional

    try:
        m = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many types for unreadable files
        raise ModelError(f"{path}: cannot load collision mesh ({e})") from None
    v = np.asarray(m.vertices, dtype=float) * np.asarray(scale, dtype=float)
    f = np.asarray(m.faces, dtype=np.int64)
    if len(v) == 0 or len(f) == 0:
        raise ModelError(f"{path}: collision mesh has no triangles")
    return v, f


def _geometry(kind: str, params) -> object:
    if kind == "box":
        return fcl.Box(*(float(s) for s in params))
    if kind == "cylinder":
        return fcl.Cylinder(float(params[0]), float(params[1]))
    if kind == "sphere":
        return fcl.Sphere(float(params[0]))
    if kind == "mesh":
        v, f = _mesh_arrays(str(params[0]), tuple(float(s) for s in params[1]))
        g = fcl.BVHModel()
        g.beginModel(len(v), len(f))
        g.addSubModel(v, f)
        g.endModel()
        return g
    raise ModelError(f"unsupported collision geometry kind {kind!r}")


def _local_sphere(kind: str, params) -> tuple[np.ndarray, float]:
    """Bounding sphere (centre (3,) in the shape frame, radius) of a shape [m]."""
    if kind == "box":
        return np.zeros(3), 0.5 * float(np.linalg.norm(params))
    if kind == "cylinder":
        return np.zeros(3), math.hypot(float(params[0]), 0.5 * float(params[1]))
    if kind == "sphere":
        return np.zeros(3), float(params[0])
    v, _ = _mesh_arrays(str(params[0]), tuple(float(s) for s in params[1]))
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return c, float(np.linalg.norm(v - c, axis=1).max())


def _local_boxes(kind: str, params) -> list:
    mv = None
    if kind == "mesh":
        mv = _mesh_arrays(str(params[0]), tuple(float(s) for s in params[1]))[0]
    return _cb.shape_boxes(kind, params, np.eye(4), mv)


def _z_to(d: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``d``."""
    z = d / np.linalg.norm(d)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _vec(v, n: int, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be {n} finite numbers, got {np.asarray(v).tolist()}")
    return a


def _fk_arrays(kp: _kin.KinParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per joint j: ``O_j`` (4, 4) the joint origin, ``O_j K_j`` and ``O_j K_j^2`` with the axis
    skew in 4x4 form, so that origin @ rotation(q) = O + sin(q) OK + (1 - cos(q)) OK2."""
    Og = np.zeros((6, 4, 4))
    Og[:, :3, :3] = kp.R0
    Og[:, :3, 3] = kp.p0
    Og[:, 3, 3] = 1.0
    K4 = np.zeros((6, 4, 4))
    K4[:, :3, :3] = kp.K
    K24 = np.zeros((6, 4, 4))
    K24[:, :3, :3] = kp.K2
    return Og, Og @ K4, Og @ K24


def _body_frames(fk: tuple, T_cell_base: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(7, 4, 4) cell-frame poses of the base and the six joint (body) frames at one ``q (6,)``
    (numpy; the compiled kernel's frames are compared with it and with the FK kernel)."""
    Og, OK, OK2 = fk
    A = Og + np.sin(q)[:, None, None] * OK + (1.0 - np.cos(q))[:, None, None] * OK2
    out = np.empty((7, 4, 4))
    out[0] = T = T_cell_base
    for j in range(6):
        out[j + 1] = T = T @ A[j]
    return out


_REQ = fcl.DistanceRequest()
_EMPTY_STATIC = (
    np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3, 4)), np.zeros((0, 3)), np.zeros((0, 3)),
    np.zeros(1, dtype=np.int64), np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2), dtype=np.int64),
)


def _c34(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, dtype=float)[..., :3, :])


class CollisionWorld:
    """Robots, floor, field, fixtures and specimens as FCL objects (cell frame).

    Build with :meth:`from_cell`. Each robot keeps its own configuration (:meth:`set_q`);
    queries for one robot see the others where they are.
    """

    def __init__(self, margin: float = DEFAULT_MARGIN) -> None:
        self.margin = self._margin(margin)
        self._shapes: list[_Shape] = []
        self._robots: dict[str, _RobotEntry] = {}
        self._env_names: list[str] = []
        self._allowed_links: set[frozenset[str]] = set()
        self._allow: np.ndarray = np.zeros((0, 0), dtype=bool)
        #: link pairs put on the allowed list because they were closer than the margin at home
        self.home_allowed: list[tuple[str, str]] = []
        self._dirty = True
        self._fast: dict[str, _Fast] = {}
        self._moves = 0  # robot moves so far (sum of the robots' version counters)

    @staticmethod
    def _margin(margin) -> float:
        if isinstance(margin, bool) or not (
            isinstance(margin, (int, float, np.floating)) and math.isfinite(margin) and margin >= 0
        ):
            raise InputError(f"collision margin must be a finite number >= 0 m, got {margin}")
        return float(margin)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_cell(
        cls,
        cell,
        robots: dict | None = None,
        fixtures=(),
        specimens=(),
        margin: float = DEFAULT_MARGIN,
        allowed=(),
        floor: bool = True,
    ) -> CollisionWorld:
        """The cell's floor, field and robots (each at its home configuration) plus obstacles.

        Args:
            cell: a :class:`casp_twin.models.cell.Cell`.
            robots: placement name -> Robot (default: :func:`casp_twin.models.robot.robot_for_placement`
                of every robot in the cell).
            fixtures: ``(center_cell_xyz (3,), size_xyz (3,))`` boxes [m], optionally with a
                third entry ``yaw`` [rad] about cell z.
            specimens: ``(p0_cell (3,), p1_cell (3,), radius)`` cylinders [m].
            margin: clearance [m] every non-allowed pair must keep.
            allowed: extra ``(a, b)`` name pairs never to check, e.g.
                ``("robot_1/tool", "specimen_0")`` for a specimen held in the jaw.
            floor: add the floor (top at the lowest robot base, the links of each robot's
                base body allowed against it).
        """
        from ..models.robot import robot_for_placement

        w = cls(margin)
        f = cell.field
        if floor:
            zs = [float(cell.T_cell_base(pl.name)[2, 3]) for pl in cell.robots]
            top = min(zs) if zs else f.surface_z
            T = np.eye(4)
            T[:3, 3] = (f.length / 2, f.width / 2, top - FLOOR_THICKNESS / 2)
            w._add_env(FLOOR, "box", (FLOOR_SIZE, FLOOR_SIZE, FLOOR_THICKNESS), T)
        T = np.eye(4)
        T[:3, 3] = (f.length / 2, f.width / 2, f.surface_z - f.thickness / 2)
        w._add_env(FIELD, "box", (f.length, f.width, f.thickness), T)
        for k, fx in enumerate(fixtures):
            if len(fx) not in (2, 3):
                raise InputError(
                    f"fixtures[{k}] must be (center_xyz, size_xyz[, yaw]), got {len(fx)} entries"
                )
            c = _vec(fx[0], 3, f"fixtures[{k}].center")
            s = _vec(fx[1], 3, f"fixtures[{k}].size")
            if np.any(s <= 0):
                raise InputError(f"fixtures[{k}].size must be > 0 m, got {s.tolist()}")
            yaw = float(fx[2]) if len(fx) == 3 else 0.0
            T = np.eye(4)
            T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
            T[:3, 3] = c
            w._add_env(f"fixture_{k}", "box", tuple(s), T)
        for k, sp in enumerate(specimens):
            if len(sp) != 3:
                raise InputError(f"specimens[{k}] must be (p0_xyz, p1_xyz, radius), got {len(sp)} entries")
            p0 = _vec(sp[0], 3, f"specimens[{k}].p0")
            p1 = _vec(sp[1], 3, f"specimens[{k}].p1")
            r = float(sp[2])
            L = float(np.linalg.norm(p1 - p0))
            if not (math.isfinite(r) and r > 0) or L <= 0:
                raise InputError(
                    f"specimens[{k}] needs radius > 0 m and p0 != p1, got radius {r}, length {L}"
                )
            T = np.eye(4)
            T[:3, :3] = _z_to(p1 - p0)
            T[:3, 3] = (p0 + p1) / 2
            w._add_env(f"specimen_{k}", "cylinder", (r, L), T)
        for pl in cell.robots:
            r = (robots or {}).get(pl.name) or robot_for_placement(pl)
            w.add_robot(pl.name, r, cell.T_cell_base(pl.name), home=pl.home_q)
            if floor:
                e = w._robots[pl.name]
                for link, body in e.link_body.items():
                    if body < 0 and r.model.links[link].collisions:
                        w.allow(f"{pl.name}/{link}", FLOOR)
        for a, b in allowed:
            w.allow(a, b)
        return w

    def _register(self, shape: _Shape) -> int:
        i = len(self._shapes)
        self._shapes.append(shape)
        self._dirty = True
        self._fast = {}
        return i

    def _add_env(self, name: str, kind: str, params, T_cell_shape: np.ndarray) -> None:
        if name in self._env_names or name in self._robots:
            raise InputError(f"collision world: name {name!r} is already used")
        g = _geometry(kind, params)
        obj = fcl.CollisionObject(g, _transform(T_cell_shape))
        self._register(
            _Shape(obj, g, "", name, -2, np.asarray(T_cell_shape, dtype=float), kind, name,
                   _local_sphere(kind, params), _local_boxes(kind, params))
        )
        self._env_names.append(name)

    def add_body(self, name: str, kind: str, params, T_cell_shape) -> None:
        """A rigid environment body ``name``: a ``box`` (params: size x, y, z [m]) or a
        ``cylinder`` (params: radius, length [m], along its local z), centred at
        ``T_cell_shape (4, 4)`` (cell frame); checked against every robot like a fixture."""
        if kind not in ("box", "cylinder"):
            raise InputError(f"collision world: body {name!r} kind must be box or cylinder, got {kind!r}")
        par = tuple(float(v) for v in params)
        if len(par) != (3 if kind == "box" else 2) or not all(math.isfinite(v) and v > 0 for v in par):
            raise InputError(f"collision world: body {name!r} ({kind}) needs {'3 sizes' if kind == 'box' else 'radius and length'} > 0 m, got {list(params)}")
        T = np.asarray(T_cell_shape, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError(f"collision world: body {name!r} pose must be a finite (4, 4) matrix")
        self._add_env(name, kind, par, T)

    def set_body_pose(self, name: str, T_cell_shape) -> None:
        """Move environment body ``name`` (fixture, specimen, :meth:`add_body`) to
        ``T_cell_shape (4, 4)`` (e.g. a yoke carried by a robot's TCP along the load)."""
        T = np.asarray(T_cell_shape, dtype=float)
        hit = [s for s in self._shapes if s.owner == "" and s.link == name]
        if not hit:
            raise InputError(f"collision world: no environment body {name!r}; bodies: {', '.join(self._env_names)}")
        for s in hit:
            s.T_body_shape = T.copy()
            s.obj.setTransform(_transform(T))
        self._fast = {}  # the kernel's static arrays hold the old pose

    def disallow(self, a: str, b: str) -> None:
        """Undo :meth:`allow` for ``a``-``b`` (a robot name means all its links): the pair is
        checked again (the structural and home pairs of a robot stay allowed)."""
        la = [s.link for s in self._shapes if s.owner == a] if a in self._robots else [a]
        lb = [s.link for s in self._shapes if s.owner == b] if b in self._robots else [b]
        keep = {frozenset(p) for p in self.home_allowed}
        for x in la:
            for y in lb:
                pr = frozenset((x, y))
                if pr in keep or (x.split("/")[0] == y.split("/")[0] and x.split("/")[0] in self._robots):
                    continue
                self._allowed_links.discard(pr)
        self._rebuild_allow()

    def add_robot(self, name: str, robot, T_cell_base=None, home=None) -> None:
        """Add ``robot`` as ``name`` at ``T_cell_base (4, 4)``; its links' collision geometry
        from the URDF; the allowed-collision list from its structure and its ``home`` (6,) [rad]
        (default: ``robot.home`` or zeros), where it is left."""
        if name in self._robots or name in self._env_names:
            raise InputError(f"collision world: name {name!r} is already used")
        T_cb = np.eye(4) if T_cell_base is None else np.asarray(T_cell_base, dtype=float)
        ch = robot.chain
        idx: list[int] = []
        link_body: dict[str, int] = {}
        for link_name, (body, T_body_link) in ch.link_frames.items():
            link_body[link_name] = body
            for k, geo in enumerate(robot.model.links[link_name].collisions):
                g = _geometry(geo.kind, geo.params)
                obj = fcl.CollisionObject(g, fcl.Transform())
                i = self._register(
                    _Shape(obj, g, name, f"{name}/{link_name}", body, T_body_link @ geo.origin,
                           geo.kind, f"{link_name}#{k}", _local_sphere(geo.kind, geo.params),
                           _local_boxes(geo.kind, geo.params))
                )
                idx.append(i)
        if not idx:
            raise ModelError(f"{robot.model.path}: robot {name} has no collision geometry")
        q0 = np.asarray(home if home is not None else (robot.home or np.zeros(6)), dtype=float)
        e = _RobotEntry(name, robot, T_cb, idx, q0, objs=[self._shapes[i].obj for i in idx],
                        link_body=link_body)
        e.fk = _fk_arrays(robot.kin)
        e.kin = self._robot_arrays(e)
        e.pack0 = _cb.pack(*e.kin, *_EMPTY_STATIC, e.sL)
        e.pushed = np.zeros(len(idx), dtype=bool)
        self._robots[name] = e
        self._place(e, q0)
        links = list(link_body)
        for x in links:
            for y in links:
                if x < y and abs(link_body[x] - link_body[y]) <= 1:
                    self._allowed_links.add(frozenset((f"{name}/{x}", f"{name}/{y}")))
        self._rebuild_allow()
        # pairs closer than the margin at home overlap by design: allowed
        found = set()
        for i in idx:
            for j in idx:
                if j > i and not self._allow[i, j]:
                    d = fcl.distance(self._shapes[i].obj, self._shapes[j].obj, _REQ, fcl.DistanceResult())
                    if d < self.margin or (d < 0):
                        found.add(tuple(sorted((self._shapes[i].link, self._shapes[j].link))))
        for a, b in found:
            self._allowed_links.add(frozenset((a, b)))
        self.home_allowed = self.home_allowed + sorted(found)
        self._rebuild_allow()

    def _robot_arrays(self, e: _RobotEntry) -> tuple:
        """Robot part of the kernel's arguments: (Og, OK, OK2, T_cell_base (3, 4)) and per
        shape its body row (0 base, j + 1 joint j), bounding sphere (body frame) and boxes."""
        Og, OK, OK2 = e.fk
        sbody, sc, sr, bbody, bL, beo, bei, bstart = [], [], [], [], [], [], [], [0]
        for i in e.shapes:
            s = self._shapes[i]
            c, r = s.sphere
            sbody.append(s.body + 1)
            sc.append(s.T_body_shape[:3, :3] @ c + s.T_body_shape[:3, 3])
            sr.append(r)
            for T, ho, hi in s.boxes:
                bbody.append(s.body + 1)
                bL.append(s.T_body_shape @ T)
                beo.append(ho)
                bei.append(hi)
            bstart.append(len(bbody))
        f = np.ascontiguousarray
        e.sL = _c34(np.array([self._shapes[i].T_body_shape for i in e.shapes]))
        return (
            _c34(Og), _c34(OK), _c34(OK2), _c34(e.T_cell_base),
            np.array(sbody, dtype=np.int64), f(np.array(sc, dtype=float)), np.array(sr, dtype=float),
            np.array(bbody, dtype=np.int64), _c34(np.array(bL)), f(np.array(beo, dtype=float)),
            f(np.array(bei, dtype=float)), np.array(bstart, dtype=np.int64),
        )

    def allow(self, a: str, b: str) -> None:
        """Never check the pair ``a``-``b`` (link or object names; a robot name means all its links)."""
        names = self.names()
        for n in (a, b):
            if n not in names and n not in self._robots:
                raise InputError(f"collision world: unknown name {n!r}; names: {', '.join(sorted(names))}")
        la = [s.link for s in self._shapes if s.owner == a] if a in self._robots else [a]
        lb = [s.link for s in self._shapes if s.owner == b] if b in self._robots else [b]
        for x in la:
            for y in lb:
                if x != y:
                    self._allowed_links.add(frozenset((x, y)))
        self._rebuild_allow()

    def _rebuild_allow(self) -> None:
        n = len(self._shapes)
        links = [s.link for s in self._shapes]
        env = np.array([s.owner == "" for s in self._shapes], dtype=bool)
        A = np.zeros((n, n), dtype=bool)
        for i in range(n):
            for j in range(n):
                if links[i] == links[j] or frozenset((links[i], links[j])) in self._allowed_links:
                    A[i, j] = True
        A |= env[:, None] & env[None, :]  # the environment against itself
        self._allow = A
        self._dirty = False
        self._fast = {}

    # ------------------------------------------------------------------ state
    def names(self) -> list[str]:
        """Every object name: robot links (``robot/link``) and environment objects."""
        return list(dict.fromkeys(s.link for s in self._shapes))

    @property
    def robot_names(self) -> tuple[str, ...]:
        return tuple(self._robots)

    @property
    def allowed(self) -> list[tuple[str, str]]:
        """The allowed-collision list as sorted name pairs."""
        return sorted(tuple(sorted(p)) for p in self._allowed_links)

    def _entry(self, name: str) -> _RobotEntry:
        try:
            return self._robots[name]
        except KeyError:
            raise InputError(
                f"robot {name!r} is not in the collision world; robots: {', '.join(self._robots) or 'none'}"
            ) from None

    def _place(self, e: _RobotEntry, q: np.ndarray, sync: bool = True) -> None:
        """Move robot ``e`` to ``q``: the shapes' poses now, the FCL objects now (``sync``) or
        lazily (:meth:`_push`, :meth:`_sync`)."""
        q = np.ascontiguousarray(q, dtype=float)
        e.T_shapes = _cb.shape_poses(q, *e.pack0)
        e.q = q.copy()
        e.version += 1
        self._moves += 1
        e.pushed[:] = False
        e.stale = True
        if sync:
            self._sync(e)

    def _push(self, e: _RobotEntry, k: int) -> None:
        Tk = e.T_shapes[k]
        obj = e.objs[k]
        obj.setRotation(Tk[:, :3])
        obj.setTranslation(Tk[:, 3])
        e.pushed[k] = True

    def _sync(self, e: _RobotEntry) -> None:
        """Bring every FCL object of ``e`` to its current pose."""
        if not e.stale:
            return
        for k in np.nonzero(~e.pushed)[0]:
            self._push(e, int(k))
        e.stale = False

    def set_q(self, name: str, q) -> np.ndarray:
        """Put robot ``name`` at ``q (6,)`` [rad] (checked against its joint limits)."""
        e = self._entry(name)
        q = e.robot.check_q(np.asarray(q, dtype=float))
        if q.shape[0] != 1:
            raise InputError(f"q must be one configuration of 6 joint angles, got {q.shape[0]}")
        self._place(e, q[0])
        return q[0].copy()

    def q(self, name: str) -> np.ndarray:
        """The current configuration (6,) [rad] of robot ``name``."""
        return self._entry(name).q.copy()

    def link_poses(self, name: str) -> dict[str, np.ndarray]:
        """Current cell-frame pose (4, 4) of every collision shape of robot ``name``
        (key ``link#k``: the k-th collision element of the link)."""
        e = self._entry(name)
        self._sync(e)
        out = {}
        for i in e.shapes:
            s = self._shapes[i]
            T = np.eye(4)
            T[:3, :3] = s.obj.getRotation()
            T[:3, 3] = s.obj.getTranslation()
            out[s.shape_name] = T
        return out

    # ------------------------------------------------------------------ the fast path
    def _fast_for(self, e: _RobotEntry) -> _Fast:
        """The kernel's arrays for robot ``e``: its own shapes, the static shapes (environment
        and the other robots where they are now) and every pair that is not allowed."""
        if self._dirty:
            self._rebuild_allow()
        key = self._moves - e.version  # the other robots' moves (counters only grow)
        fd = self._fast.get(e.name)
        if fd is not None and fd.key == key:
            return fd
        A = self._allow
        gi = np.asarray(e.shapes)
        S = len(gi)
        si, sj = np.triu_indices(S, 1)
        keep = ~A[gi[si], gi[sj]]
        self_p = np.column_stack([si[keep], sj[keep]]).astype(np.int64).reshape(-1, 2)
        # static shapes: the environment, then the other robots' shapes at their poses
        st_idx, st_T = [], []
        for k, s in enumerate(self._shapes):
            if s.owner == "":
                st_idx.append(k)
                st_T.append(s.T_body_shape)
        for o in self._robots.values():
            if o is e:
                continue
            self._sync(o)
            for n, k in enumerate(o.shapes):
                T = np.eye(4)
                T[:3, :] = o.T_shapes[n]
                st_idx.append(k)
                st_T.append(T)
        stc, str_, stT, steo, stei, ststart = [], [], [], [], [], [0]
        for k, T in zip(st_idx, st_T, strict=True):
            s = self._shapes[k]
            c, r = s.sphere
            stc.append(T[:3, :3] @ c + T[:3, 3])
            str_.append(r)
            for Tb, ho, hi in s.boxes:
                stT.append(T @ Tb)
                steo.append(ho)
                stei.append(hi)
            ststart.append(len(stT))
        st_idx_a = np.asarray(st_idx, dtype=np.int64)
        if len(st_idx):
            M = ~A[np.ix_(gi, st_idx_a)]
            a, b = np.nonzero(M)
        else:
            a = b = np.zeros(0, dtype=np.int64)
        stat_p = np.column_stack([a, b]).astype(np.int64).reshape(-1, 2)
        args = _cb.pack(
            *e.kin, np.array(stc, dtype=float).reshape(-1, 3), np.array(str_, dtype=float),
            _c34(np.array(stT, dtype=float).reshape(-1, 4, 4)), np.array(steo, dtype=float).reshape(-1, 3),
            np.array(stei, dtype=float).reshape(-1, 3), np.array(ststart, dtype=np.int64), self_p, stat_p, e.sL,
        )
        pair_i = np.concatenate([gi[self_p[:, 0]], gi[stat_p[:, 0]]])
        pair_j = np.concatenate([gi[self_p[:, 1]], st_idx_a[stat_p[:, 1]]])
        obj_a = self_p[:, 0].tolist() + stat_p[:, 0].tolist()
        obj_b = [None] * len(self_p) + [self._shapes[int(k)].obj for k in st_idx_a[stat_p[:, 1]]]
        loc_b = self_p[:, 1].tolist() + [-1] * len(stat_p)
        P = len(pair_i)
        fd = _Fast(args, pair_i, pair_j, obj_a, obj_b, loc_b, key, np.empty(P), np.empty(P, dtype=bool))
        self._fast[e.name] = fd
        return fd

    def _bounds(self, e: _RobotEntry, q: np.ndarray, margin: float, full: bool):
        """Kernel pass for one configuration; leaves the robot's shapes posed at ``q``."""
        fd = self._fast.get(e.name)
        if fd is None or self._dirty or fd.key != self._moves - e.version:
            fd = self._fast_for(e)
        q = np.array(q, dtype=float)  # a copy: the caller may reuse its buffer
        # the shapes' poses in place: _fast_for copies what it keeps of them
        st = _cb.pair_bounds(q, fd.args[0], fd.args[1], margin, full, fd.lb, fd.hit, e.T_shapes)
        e.q = q
        e.version += 1
        self._moves += 1
        e.pushed.fill(False)
        e.stale = True
        return fd, st, fd.lb, fd.hit

    def _exact(self, e: _RobotEntry, fd: _Fast, p: int) -> float:
        """FCL's distance [m] of pair ``p`` (-1 when overlapping)."""
        a = fd.obj_a[p]
        if not e.pushed[a]:
            self._push(e, a)
        ob = fd.obj_b[p]
        if ob is None:
            b = fd.loc_b[p]
            if not e.pushed[b]:
                self._push(e, b)
            ob = e.objs[b]
        return fcl.distance(e.objs[a], ob, _REQ, fcl.DistanceResult())

    def is_valid(self, name: str, q=None, margin: float | None = None) -> bool:
        """True when robot ``name`` at ``q`` (default: where it is; the robot is moved there)
        keeps ``margin`` (default: the world's) to everything it is checked against; the
        planners' fast path, ``q`` not checked against the joint limits.

        The kernel decides the pairs it can (bounding volumes); FCL's exact distance the
        others, closest bound first, stopping at the first violation."""
        e = self._robots.get(name) or self._entry(name)
        m = self.margin if margin is None else self._margin(margin)
        fd, st, lb, hit = self._bounds(e, e.q if q is None else q, m, False)
        if st == _cb.FREE:
            return True
        if st == _cb.COLLIDES:
            return False
        near = np.flatnonzero(lb < m)
        for p in near[np.argsort(lb[near], kind="stable")]:
            if self._exact(e, fd, int(p)) < m:
                return False
        return True

    def valid_many(self, name: str, Q, margin: float | None = None) -> np.ndarray:
        """(N,) bool: :meth:`is_valid` of every configuration of ``Q (N, 6)`` [rad], batched
        (one compiled pass; FCL only for configurations near contact). The robot is left
        where it was."""
        e = self._entry(name)
        m = self.margin if margin is None else self._margin(margin)
        Q = np.ascontiguousarray(np.asarray(Q, dtype=float).reshape(-1, 6))
        fd = self._fast_for(e)
        st = _cb.classify(Q, *fd.args, m)
        out = st == _cb.FREE
        near = np.flatnonzero(st == _cb.NEAR)
        if near.size:
            q0 = e.q.copy()
            for n in near:
                out[n] = self.is_valid(name, Q[n], m)
            self._place(e, q0, sync=False)
        return out

    def brute_force_valid(self, name: str, q=None, margin: float | None = None) -> bool:
        """The plain FCL path: FCL's distance of every pair that is not allowed, no bounds, no
        broadphase (the reference the fast path is tested and benchmarked against)."""
        e = self._entry(name)
        m = self.margin if margin is None else self._margin(margin)
        if q is not None:
            self._place(e, np.asarray(q, dtype=float))
        fd = self._fast_for(e)
        self._sync(e)
        for p in range(len(fd.obj_a)):
            if self._exact(e, fd, p) < m:
                return False
        return True

    def check(self, name: str, q=None) -> CollisionReport:
        """Every pair of robot ``name`` (at ``q``, default: where it is; checked against the
        joint limits) closer than the margin, and its smallest distance to anything it is
        checked against."""
        e = self._entry(name)
        if q is not None:
            q = self.set_q(name, q)
        m = self.margin
        fd, st, lb, hit = self._bounds(e, e.q, m, True)
        hits, best, best_p = set(), math.inf, -1
        order = np.argsort(lb, kind="stable")
        for p in order:
            if lb[p] >= m and lb[p] >= best:
                break
            d = self._exact(e, fd, int(p))
            if d < m or hit[p]:
                hits.add(int(p))
            if d < best:
                best, best_p = d, int(p)
        pairs = sorted({self._pair_names(fd, p) for p in hits})
        closest = self._pair_names(fd, best_p) if best_p >= 0 else None
        return CollisionReport(not pairs, pairs, float(best), closest)

    def _pair_names(self, fd: _Fast, p: int) -> tuple[str, str]:
        return tuple(sorted((self._shapes[int(fd.pair_i[p])].link, self._shapes[int(fd.pair_j[p])].link)))

    def min_distance(self, name: str, q=None) -> float:
        """Smallest distance [m] from robot ``name`` (at ``q``) to anything it is checked
        against (allowed pairs excluded); -1 when something overlaps."""
        return self.check(name, q).min_distance

    def object_distances(self, name: str, objects: dict, q=None) -> dict[str, tuple[float, str | None]]:
        """Smallest distance [m] from robot ``name`` (at ``q``, default: where it is) to each
        body of ``objects`` (an environment object or another robot, name -> links of ``name``
        to leave out, e.g. the jaw holding the specimen) and the link of ``name`` there:
        ``{body: (distance, link)}``, -1 when overlapping, ``(inf, None)`` when nothing is
        checked against it. The fast path: the kernel's lower bounds order the pairs and FCL
        runs only for pairs whose bound is below the best distance so far, so the answer is
        FCL's own minimum over the pairs the world checks (allowed pairs are not distances
        that matter)."""
        e = self._entry(name)
        if q is not None:
            self.set_q(name, q)
        fd, _, lb, _ = self._bounds(e, e.q, self.margin, True)
        owner = {j: rn for rn, r in self._robots.items() for j in r.shapes}
        best = {o: (math.inf, None) for o in objects}
        worst = math.inf
        for p in np.argsort(lb, kind="stable"):
            if lb[p] >= worst:
                break
            if fd.obj_b[p] is None:  # a self pair
                continue
            j = int(fd.pair_j[p])
            o = owner.get(j, self._shapes[j].link)
            if o not in best or lb[p] >= best[o][0]:
                continue
            link = self._shapes[int(fd.pair_i[p])].link
            if link in objects[o]:
                continue
            d = float(self._exact(e, fd, int(p)))
            if d < best[o][0]:
                best[o] = (d, link)
                worst = max(v[0] for v in best.values())
        return best

    def link_distances(self, name: str, other: str, q=None) -> dict[str, float]:
        """Distance [m] from every link of robot ``name`` to object or robot ``other``
        (brute force over shape pairs, no bounds, allowed pairs included): the independent
        path the tests compare with the fast path and with PyBullet. The minimum per link of
        :meth:`link_pair_distances` (for self distances use that)."""
        if other == name:
            raise InputError(f"link_distances: {name!r} to itself: use link_pair_distances")
        out: dict[str, float] = {}
        for (a, _), d in self.link_pair_distances(name, other, q).items():
            out[a] = min(out.get(a, math.inf), d)
        return out

    def link_pair_distances(self, name: str, other: str, q=None) -> dict[tuple[str, str], float]:
        """Distance [m] of every (link of ``name``, link or object of ``other``) pair, brute
        force; ``other == name`` gives the self pairs (each once, allowed ones included)."""
        e = self._entry(name)
        if q is not None:
            self.set_q(name, q)
        for o in self._robots.values():
            self._sync(o)
        if other in self._robots:
            targets = self._robots[other].shapes
        else:
            targets = [i for i, s in enumerate(self._shapes) if s.link == other]
            if not targets:
                raise InputError(f"collision world: unknown name {other!r}")
        out: dict[tuple[str, str], float] = {}
        for i in e.shapes:
            si = self._shapes[i]
            for j in targets:
                sj = self._shapes[j]
                if other == name and (j <= i or si.link == sj.link):
                    continue
                d = float(fcl.distance(si.obj, sj.obj, _REQ, fcl.DistanceResult()))
                key = (si.link, sj.link) if other != name else tuple(sorted((si.link, sj.link)))
                out[key] = min(out.get(key, math.inf), d)
        return out


class ConfigFilter:
    """Drops robot configurations that are in collision in the project's collision model:
    the robot's own links (tool included; the allowed-collision list of
    :meth:`CollisionWorld.add_robot`), the floor it stands on and, with a cell, the clamping
    field, at clearance ``margin`` (default :data:`DEFAULT_MARGIN`, the dry run's). Used by
    slices, heatmaps, force-map builds and placement candidates.

    Without ``cell`` the robot stands at the origin of its base frame on a floor whose top is
    z = 0; with ``cell`` (and ``robot_name``, default its first robot) the robot stands where
    the cell puts it, on the cell's floor (:meth:`CollisionWorld.from_cell`), beside its field.
    """

    def __init__(self, robot, cell=None, robot_name: str | None = None, margin: float = DEFAULT_MARGIN):
        w = CollisionWorld(margin)
        if cell is not None:
            name = robot_name or cell.robots[0].name
            T_cb = cell.T_cell_base(name)
            pl = cell.robot(name)
            f = cell.field
            zs = [float(cell.T_cell_base(p.name)[2, 3]) for p in cell.robots]
            T = np.eye(4)
            T[:3, 3] = (f.length / 2, f.width / 2, min(zs) - FLOOR_THICKNESS / 2)
            w._add_env(FLOOR, "box", (FLOOR_SIZE, FLOOR_SIZE, FLOOR_THICKNESS), T)
            T = np.eye(4)
            T[:3, 3] = (f.length / 2, f.width / 2, f.surface_z - f.thickness / 2)
            w._add_env(FIELD, "box", (f.length, f.width, f.thickness), T)
            home = pl.home_q
        else:
            name, T_cb, home = "robot", np.eye(4), None
            T = np.eye(4)
            T[2, 3] = -FLOOR_THICKNESS / 2
            w._add_env(FLOOR, "box", (FLOOR_SIZE, FLOOR_SIZE, FLOOR_THICKNESS), T)
        w.add_robot(name, robot, T_cb, home=home)
        e = w._robots[name]
        for link, body in e.link_body.items():
            if body < 0 and robot.model.links[link].collisions:
                w.allow(f"{name}/{link}", FLOOR)
        self.world, self.name, self.margin = w, name, float(margin)

    def free(self, Q) -> np.ndarray:
        """(N,) bool: configuration ``Q (N, 6)`` [rad] keeps the margin to everything."""
        Q = np.asarray(Q, dtype=float).reshape(-1, 6)
        if len(Q) == 0:
            return np.zeros(0, dtype=bool)
        return self.world.valid_many(self.name, Q)

    def kernel_args(self):
        """``(F, Ia, margin)``: the compiled bounds' inputs
        (:func:`casp_twin.kernels.collision_bounds.classify`) for kernels that classify
        configurations themselves (the slice kernel); ``near_free`` decides those left near
        contact."""
        w = self.world
        fd = w._fast_for(w._entry(self.name))
        return fd.args[0], fd.args[1], self.margin

    def warm(self) -> None:
        """Load the compiled near-contact path (:meth:`CollisionWorld.is_valid`) once, e.g.
        before forking workers."""
        if not getattr(self, "_warm", False):
            self.near_free(self.world._entry(self.name).q[None])
            self._warm = True

    def near_free(self, Q) -> np.ndarray:
        """(N,) bool, FCL's answer (:meth:`CollisionWorld.is_valid`) for configurations
        ``Q (N, 6)`` [rad] that the bounds leave near contact."""
        Q = np.asarray(Q, dtype=float).reshape(-1, 6)
        w = self.world
        e = w._entry(self.name)
        q0 = e.q.copy()
        out = np.array([w.is_valid(self.name, q, self.margin) for q in Q], dtype=bool)
        w._place(e, q0, sync=False)
        return out

    def mask(self, qs: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """``ok (N, B)`` with the colliding ones of the IK solutions ``qs (N, B, 6)`` dropped."""
        out = np.array(ok, dtype=bool)
        i, b = np.nonzero(out)
        if i.size:
            out[i, b] = self.free(qs[i, b])
        return out
