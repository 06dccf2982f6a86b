"""Collision world of the cell in python-fcl: the only module that imports ``fcl`` (and ``trimesh``).

The world frame is the cell frame (like :class:`casp_twin.twin.Twin`). It holds

- every robot's link collision geometry from its URDF: ``box``, ``cylinder`` and ``sphere`` as
  FCL primitives, meshes loaded with trimesh into ``fcl.BVHModel`` (triangle soups, so mesh
  distances are to the surface, not to a convex hull);
- the clamping field as a box (top at ``field.surface_z``, ``field.thickness`` deep, over
  ``[0, length] x [0, width]``);
- fixtures (boxes, centre and size in the cell frame, optional yaw) and specimens (cylinders
  between two cell points), given by the caller.

Names: a robot link is ``"<robot>/<link>"`` (e.g. ``robot_1/link_3``), the others are
``field``, ``fixture_<i>``, ``specimen_<i>``.

What :meth:`CollisionWorld.check` tests for robot ``name`` at ``q``: its links against the
field, the fixtures and specimens, every other robot at that robot's current configuration
(:meth:`CollisionWorld.set_q`), and its own links against each other except the
*allowed-collision list*. A pair violates the clearance when its distance is below
``margin`` (default 0.02 m). Overlapping pairs have distance -1: FCL's unsigned distance
(its signed-distance mode aborted the process on touching cylinders, fcl 0.7 / libccd), so
there is no penetration depth.

Allowed-collision list of each robot (built in :meth:`CollisionWorld.from_cell`, readable as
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

Two query paths, compared with each other and with a brute-force loop in the tests:

- :meth:`CollisionWorld.check` / :meth:`~CollisionWorld.min_distance` (reports): FCL's
  broadphase, one ``fcl.DynamicAABBTreeCollisionManager`` per robot body (so same-body and
  adjacent pairs are never even visited) and one for the environment. Margin queries use the
  managers' distance traversal with the running bound held at ``margin``, so every pair whose
  AABBs are closer than the margin reaches the narrow phase. FCL's callbacks hand over copies
  of the collision objects, so each object owns its own geometry and an
  ``id(geometry) -> index`` map names what was hit.
- :meth:`CollisionWorld.is_valid` (the planners' yes/no): bounding spheres of every shape,
  one numpy pass over all candidate pairs, then FCL's exact distance only for the pairs that
  may be within the margin, closest first, stopping at the first violation; FCL objects are
  moved lazily, only when a pair needs them. Measured 2-4x faster than the managers here
  (about 21 shapes per titan; the Python callback per visited pair dominates the managers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import fcl
import numpy as np

from . import kinematics as _kin
from .errors import InputError, ModelError

DEFAULT_MARGIN = 0.02  # [m] clearance every non-allowed pair must keep
FIELD = "field"


@dataclass(frozen=True)
class CollisionReport:
    """Result of :meth:`CollisionWorld.check`.

    Attributes:
        ok: True when every checked pair is at least ``margin`` apart.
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


@dataclass
class _RobotEntry:
    name: str
    robot: object
    T_cell_base: np.ndarray
    shapes: list[int]  # indices into world._shapes
    body_managers: dict[int, fcl.DynamicAABBTreeCollisionManager]  # body -> its shapes
    self_pairs: list[tuple[int, int]]  # body pairs checked for self-collision
    q: np.ndarray
    T_bs: np.ndarray = field(repr=False, default=None)  # (S, 4, 4) body -> shape, per shape
    body_of: np.ndarray = field(repr=False, default=None)  # (S,) body index + 1 per shape
    objs: list = field(repr=False, default_factory=list)
    link_body: dict[str, int] = field(default_factory=dict)
    body_list: list = field(default_factory=list)  # bodies with shapes, sorted
    sphere_c: np.ndarray = field(repr=False, default=None)  # (B, 3) sphere centres, body frames
    sphere_r: np.ndarray = field(repr=False, default=None)  # (B,) radii [m]
    centers: np.ndarray = field(repr=False, default=None)  # (B, 3) current centres, cell frame
    body_pos: dict = field(default_factory=dict)  # body -> row in sphere_c
    self_pos: tuple = ((), ())  # rows in sphere_c of each self pair
    fk: tuple = ()  # (O, OK, OK2) (6, 4, 4) each: joint origin and its products with the axis skews
    c_local: np.ndarray = field(repr=False, default=None)  # (S, 3) shape sphere centres, shape frames
    r_shape: np.ndarray = field(repr=False, default=None)  # (S,) shape sphere radii [m]
    T_shapes: np.ndarray = field(repr=False, default=None)  # (S, 4, 4) current cell -> shape
    C_shape: np.ndarray = field(repr=False, default=None)  # (S, 3) current sphere centres, cell
    pushed: np.ndarray = field(repr=False, default=None)  # (S,) FCL object holds T_shapes[k]
    stale: bool = False  # some FCL objects / managers lag behind T_shapes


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


def _local_sphere(kind: str, params, geom) -> tuple[np.ndarray, float]:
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
    """(7, 4, 4) cell-frame poses of the base and the six joint (body) frames at one ``q (6,)``.

    The recursion of :func:`casp_twin.kinematics.joint_frames` for a single configuration
    without its batch overhead (the planner's hot path); a test compares it with the kernel."""
    Og, OK, OK2 = fk
    A = Og + np.sin(q)[:, None, None] * OK + (1.0 - np.cos(q))[:, None, None] * OK2
    out = np.empty((7, 4, 4))
    out[0] = T = T_cell_base
    for j in range(6):
        out[j + 1] = T = T @ A[j]
    return out


_EYE3 = np.eye(3)
_REQ = fcl.DistanceRequest()


class _Query:
    """State of one broadphase traversal (passed through FCL's callback)."""

    __slots__ = ("world", "margin", "stop_first", "hits", "best", "best_pair", "req")

    def __init__(self, world, margin, stop_first):
        self.world = world
        self.margin = margin
        self.stop_first = stop_first
        self.hits: list[tuple[int, int, float]] = []
        self.best = math.inf
        self.best_pair: tuple[int, int] | None = None
        self.req = fcl.DistanceRequest()


def _margin_cb(o1, o2, qd: _Query):
    w = qd.world
    res = fcl.DistanceResult()
    d = fcl.distance(o1, o2, qd.req, res)
    i, j = w._index[id(res.o1)], w._index[id(res.o2)]
    if w._skip(i, j):
        return False, qd.margin
    if d < qd.margin:
        qd.hits.append((i, j, d))
        if d < qd.best:
            qd.best, qd.best_pair = d, (i, j)
        return qd.stop_first, qd.margin
    return False, qd.margin


def _min_cb(o1, o2, qd: _Query):
    w = qd.world
    res = fcl.DistanceResult()
    d = fcl.distance(o1, o2, qd.req, res)
    i, j = w._index[id(res.o1)], w._index[id(res.o2)]
    if not w._skip(i, j) and d < qd.best:
        qd.best, qd.best_pair = d, (i, j)
    return False, qd.best


class CollisionWorld:
    """Robots, field, fixtures and specimens as FCL objects (cell frame).

    Build with :meth:`from_cell`. Each robot keeps its own configuration (:meth:`set_q`);
    queries for one robot see the others where they are.
    """

    def __init__(self, margin: float = DEFAULT_MARGIN) -> None:
        if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0):
            raise InputError(f"collision margin must be a finite number >= 0 m, got {margin}")
        self.margin = float(margin)
        self._shapes: list[_Shape] = []
        self._index: dict[int, int] = {}
        self._robots: dict[str, _RobotEntry] = {}
        self._env = fcl.DynamicAABBTreeCollisionManager()
        self._env_names: list[str] = []
        # per environment object: (object, T_cell_shape, box half extents or None, centre,
        # radius, shape index)
        self._env_bounds: list = []
        self._allowed_links: set[frozenset[str]] = set()
        self._allow: np.ndarray = np.zeros((0, 0), dtype=bool)
        #: link pairs put on the allowed list because they were closer than the margin at home
        self.home_allowed: list[tuple[str, str]] = []
        self._dirty = True
        self._fast: dict = {}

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
    ) -> CollisionWorld:
        """The cell's field and robots (each at its home configuration) plus obstacles.

        Args:
            cell: a :class:`casp_twin.cell.Cell`.
            robots: placement name -> Robot (default: :func:`casp_twin.robot.robot_for_placement`
                of every robot in the cell).
            fixtures: ``(center_cell_xyz (3,), size_xyz (3,))`` boxes [m], optionally with a
                third entry ``yaw`` [rad] about cell z.
            specimens: ``(p0_cell (3,), p1_cell (3,), radius)`` cylinders [m].
            margin: clearance [m] every non-allowed pair must keep.
            allowed: extra ``(a, b)`` name pairs never to check, e.g.
                ``("robot_1/tool", "specimen_0")`` for a specimen held in the jaw.
        """
        from .robot import robot_for_placement

        w = cls(margin)
        f = cell.field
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
        for a, b in allowed:
            w.allow(a, b)
        return w

    def _register(self, shape: _Shape) -> int:
        self._fast = {}
        i = len(self._shapes)
        self._shapes.append(shape)
        self._index[id(shape.geom)] = i
        self._dirty = True
        return i

    def _add_env(self, name: str, kind: str, params, T_cell_shape: np.ndarray) -> None:
        g = _geometry(kind, params)
        obj = fcl.CollisionObject(g, _transform(T_cell_shape))
        gidx = self._register(_Shape(obj, g, "", name, -2, T_cell_shape, kind, name))
        self._env.registerObject(obj)
        self._env.setup()
        self._env_names.append(name)
        half = np.asarray(params, dtype=float) / 2 if kind == "box" else None
        c, r = _local_sphere(kind, params, g)
        self._env_bounds.append(
            (obj, T_cell_shape, half, T_cell_shape[:3, :3] @ c + T_cell_shape[:3, 3], r, gidx)
        )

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
                T_bs = T_body_link @ geo.origin
                obj = fcl.CollisionObject(g, fcl.Transform())
                i = self._register(
                    _Shape(
                        obj,
                        g,
                        name,
                        f"{name}/{link_name}",
                        body,
                        T_bs,
                        geo.kind,
                        f"{link_name}#{k}",
                        _local_sphere(geo.kind, geo.params, g),
                    )
                )
                idx.append(i)
        if not idx:
            raise ModelError(f"{robot.model.path}: robot {name} has no collision geometry")
        body_mgr: dict[int, fcl.DynamicAABBTreeCollisionManager] = {}
        for i in idx:
            b = self._shapes[i].body
            body_mgr.setdefault(b, fcl.DynamicAABBTreeCollisionManager()).registerObject(
                self._shapes[i].obj
            )
        bodies = sorted(body_mgr)
        # same body and adjacent bodies (one joint apart) are never checked
        self_pairs = [(x, y) for x in bodies for y in bodies if y - x >= 2]
        q0 = np.asarray(home if home is not None else (robot.home or np.zeros(6)), dtype=float)
        e = _RobotEntry(
            name,
            robot,
            T_cb,
            idx,
            body_mgr,
            self_pairs,
            q0,
            T_bs=np.array([self._shapes[i].T_body_shape for i in idx]),
            body_of=np.array([self._shapes[i].body + 1 for i in idx]),
            objs=[self._shapes[i].obj for i in idx],
            link_body=link_body,
        )
        e.body_list = bodies
        e.fk = _fk_arrays(robot.kin)
        e.c_local = np.array([self._shapes[i].sphere[0] for i in idx], dtype=float)
        e.r_shape = np.array([self._shapes[i].sphere[1] for i in idx], dtype=float)
        e.pushed = np.zeros(len(idx), dtype=bool)
        sc, sr = [], []
        for b in bodies:
            cs, rs = [], []
            for i in idx:
                s = self._shapes[i]
                if s.body != b:
                    continue
                geo_c, geo_r = s.sphere
                cs.append(s.T_body_shape[:3, :3] @ geo_c + s.T_body_shape[:3, 3])
                rs.append(geo_r)
            cs = np.array(cs)
            c = 0.5 * (cs.min(axis=0) + cs.max(axis=0))
            sc.append(c)
            sr.append(float(np.max(np.linalg.norm(cs - c, axis=1) + np.array(rs))))
        e.sphere_c, e.sphere_r = np.array(sc), np.array(sr)
        e.body_pos = {b: k for k, b in enumerate(bodies)}
        e.self_pos = (
            np.array([e.body_pos[x] for x, _ in self_pairs], dtype=int),
            np.array([e.body_pos[y] for _, y in self_pairs], dtype=int),
        )
        self._robots[name] = e
        self._place(e, q0)
        for m in body_mgr.values():
            m.setup()
        links = list(link_body)
        for x in links:
            for y in links:
                if x < y and abs(link_body[x] - link_body[y]) <= 1:
                    self._allowed_links.add(frozenset((f"{name}/{x}", f"{name}/{y}")))
        self._rebuild_allow()
        # pairs closer than the margin at home overlap by design: allowed
        qd = _Query(self, self.margin, False)
        self._run_self(e, qd, _margin_cb)
        for i, j, _ in qd.hits:
            self._allowed_links.add(frozenset((self._shapes[i].link, self._shapes[j].link)))
        self.home_allowed = self.home_allowed + sorted(
            {tuple(sorted((self._shapes[i].link, self._shapes[j].link))) for i, j, _ in qd.hits}
        )
        self._rebuild_allow()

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
        A = np.zeros((n, n), dtype=bool)
        for i, si in enumerate(self._shapes):
            for j, sj in enumerate(self._shapes):
                if si.link == sj.link or frozenset((si.link, sj.link)) in self._allowed_links:
                    A[i, j] = True
                elif si.owner == "" and sj.owner == "":  # environment against itself
                    A[i, j] = True
        self._allow = A
        self._allow_list = A.tolist()  # Python lists: faster lookups in the callbacks
        self._dirty = False
        self._fast = {}  # candidate pair arrays of the fast path, rebuilt on demand

    def _skip(self, i: int, j: int) -> bool:
        if self._dirty:
            self._rebuild_allow()
        return self._allow_list[i][j]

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
        """Move robot ``e`` to ``q``: numpy poses always; the FCL objects now (``sync``) or
        lazily (:meth:`_push`, :meth:`_sync`)."""
        bodies = _body_frames(e.fk, e.T_cell_base, q)
        T = bodies[e.body_of] @ e.T_bs  # (S, 4, 4) cell -> shape
        e.T_shapes = T
        e.C_shape = np.einsum("sij,sj->si", T[:, :3, :3], e.c_local) + T[:, :3, 3]
        Tb = bodies[np.asarray(e.body_list) + 1]
        e.centers = np.einsum("bij,bj->bi", Tb[:, :3, :3], e.sphere_c) + Tb[:, :3, 3]
        e.q = q
        e.pushed[:] = False
        e.stale = True
        if sync:
            self._sync(e)

    def _push(self, e: _RobotEntry, k: int) -> None:
        Tk = e.T_shapes[k]
        obj = e.objs[k]
        obj.setRotation(Tk[:3, :3])
        obj.setTranslation(Tk[:3, 3])
        e.pushed[k] = True

    def _sync(self, e: _RobotEntry) -> None:
        """Bring every FCL object and manager of ``e`` to its current pose."""
        if not e.stale:
            return
        for k in np.nonzero(~e.pushed)[0]:
            self._push(e, int(k))
        for m in e.body_managers.values():
            m.update()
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

    # ------------------------------------------------------------------ queries
    def _env_arrays(self):
        """Environment bounds as arrays: rotations (E, 3, 3), centres (E, 3), box half extents
        (E, 3) (zero for non-boxes) and extra radii (E,) (bounding sphere of non-boxes)."""
        if getattr(self, "_env_cache", None) is None or len(self._env_cache[0]) != len(self._env_bounds):
            objs, Rs, ts, hs, rs = [], [], [], [], []
            for obj, T, half, ec, er, _g in self._env_bounds:
                objs.append(obj)
                if half is not None:
                    Rs.append(T[:3, :3])
                    ts.append(T[:3, 3])
                    hs.append(half)
                    rs.append(0.0)
                else:
                    Rs.append(np.eye(3))
                    ts.append(ec)
                    hs.append(np.zeros(3))
                    rs.append(er)
            self._env_cache = (objs, np.array(Rs), np.array(ts), np.array(hs), np.array(rs))
        return self._env_cache

    def _run(self, e: _RobotEntry, qd: _Query, cb) -> None:
        """Every pair of robot ``e`` against the environment, the other robots and itself.

        A bounding-sphere test (one numpy pass) drops body pairs farther apart than the
        margin before FCL's broadphase sees them; min-distance queries visit every pair."""
        lim = qd.margin if cb is _margin_cb else math.inf
        for o in self._robots.values():
            self._sync(o)
        c, r = e.centers, e.sphere_r
        stop = qd.stop_first
        objs, Rs, ts, hs, rs = self._env_arrays()
        loc = np.einsum("eji,bej->bei", Rs, c[:, None, :] - ts[None])  # (B, E, 3)
        gap = np.sqrt((np.maximum(np.abs(loc) - hs, 0.0) ** 2).sum(-1)) - r[:, None] - rs
        for k, kk in zip(*np.nonzero(gap < lim), strict=True):
            e.body_managers[e.body_list[k]].distance(objs[kk], qd, cb)
            if stop and qd.hits:
                return
        for o in self._robots.values():
            if o is e:
                continue
            d = np.sqrt(((c[:, None, :] - o.centers[None]) ** 2).sum(-1)) - r[:, None] - o.sphere_r
            for k, kk in zip(*np.nonzero(d < lim), strict=True):
                e.body_managers[e.body_list[k]].distance(o.body_managers[o.body_list[kk]], qd, cb)
                if stop and qd.hits:
                    return
        if e.self_pairs:
            pi, pj = e.self_pos
            d = np.sqrt(((c[pi] - c[pj]) ** 2).sum(-1)) - r[pi] - r[pj]
            bm = e.body_managers
            for n in np.nonzero(d < lim)[0]:
                x, y = e.self_pairs[n]
                bm[x].distance(bm[y], qd, cb)
                if stop and qd.hits:
                    return

    def _run_self(self, e: _RobotEntry, qd: _Query, cb) -> None:
        bm = e.body_managers
        for x, y in e.self_pairs:
            bm[x].distance(bm[y], qd, cb)

    def _fast_pairs(self, e: _RobotEntry):
        """Candidate shape pairs of robot ``e`` for :meth:`is_valid`, allowed pairs removed:
        self (non-adjacent bodies), environment boxes, environment spheres, other robots."""
        if e.name in self._fast:
            return self._fast[e.name]
        if self._dirty:
            self._rebuild_allow()
        A = self._allow
        gi = np.asarray(e.shapes)
        S = len(gi)
        body = np.array([self._shapes[i].body for i in gi])
        si, sj = np.triu_indices(S, 1)
        keep = (np.abs(body[si] - body[sj]) >= 2) & ~A[gi[si], gi[sj]]
        self_ij = (si[keep], sj[keep])
        boxes, spheres = [], []
        for k, (obj, T, half, ec, er, g) in enumerate(self._env_bounds):
            rows = np.nonzero(~A[gi, g])[0]
            (boxes if half is not None else spheres).append((k, obj, T, half, ec, er, rows))
        others = []
        for o in self._robots.values():
            if o is not e:
                M = ~A[np.ix_(gi, np.asarray(o.shapes))]
                others.append((o, M))
        out = (self_ij, boxes, spheres, others)
        self._fast[e.name] = out
        return out

    def is_valid(self, name: str, q=None) -> bool:
        """True when robot ``name`` at ``q`` (default: where it is) keeps the margin to
        everything; the planners' fast path, ``q`` not checked against the joint limits.

        Bounding spheres of every shape (one numpy pass over all candidate pairs) select the
        pairs that may be closer than the margin; only those get FCL's exact distance, closest
        first, stopping at the first violation. :meth:`check` answers the same question through
        FCL's broadphase managers; a test compares the two on thousands of configurations."""
        e = self._entry(name)
        if q is not None:
            self._place(e, np.asarray(q, dtype=float), sync=False)
        (pi, pj), boxes, spheres, others = self._fast_pairs(e)
        m = self.margin
        C, r = e.C_shape, e.r_shape
        cand = []  # (gap, kind, a, b)
        d = np.sqrt(((C[pi] - C[pj]) ** 2).sum(-1)) - r[pi] - r[pj]
        for n in np.nonzero(d < m)[0]:
            cand.append((d[n], 0, int(pi[n]), int(pj[n])))
        for _k, obj, T, half, _ec, _er, rows in boxes:
            loc = (C[rows] - T[:3, 3]) @ T[:3, :3]
            g = np.sqrt((np.maximum(np.abs(loc) - half, 0.0) ** 2).sum(-1)) - r[rows]
            for n in np.nonzero(g < m)[0]:
                cand.append((g[n], 1, int(rows[n]), obj))
        for _k, obj, _T, _half, ec, er, rows in spheres:
            g = np.sqrt(((C[rows] - ec) ** 2).sum(-1)) - r[rows] - er
            for n in np.nonzero(g < m)[0]:
                cand.append((g[n], 1, int(rows[n]), obj))
        for o, M in others:
            self._sync(o)
            D = np.sqrt(((C[:, None, :] - o.C_shape[None]) ** 2).sum(-1)) - r[:, None] - o.r_shape
            for a, b in zip(*np.nonzero((D < m) & M), strict=True):
                cand.append((D[a, b], 1, int(a), o.objs[b]))
        if not cand:
            return True
        cand.sort(key=lambda c: c[0])
        req = _REQ
        pushed, objs = e.pushed, e.objs
        for _, kind, a, b in cand:
            if not pushed[a]:
                self._push(e, a)
            if kind == 0:
                if not pushed[b]:
                    self._push(e, b)
                ob = objs[b]
            else:
                ob = b
            if fcl.distance(objs[a], ob, req, fcl.DistanceResult()) < m:
                return False
        return True

    def check(self, name: str, q=None) -> CollisionReport:
        """Every pair of robot ``name`` (at ``q``, default: where it is) closer than the
        margin, and its smallest distance to anything it is checked against."""
        e = self._entry(name)
        if q is not None:
            self.set_q(name, q)
        qd = _Query(self, self.margin, False)
        self._run(e, qd, _margin_cb)
        pairs = sorted(
            {tuple(sorted((self._shapes[i].link, self._shapes[j].link))) for i, j, _ in qd.hits}
        )
        d, pair = self._min(e)
        return CollisionReport(not pairs, pairs, d, pair)

    def _min(self, e: _RobotEntry) -> tuple[float, tuple[str, str] | None]:
        qd = _Query(self, self.margin, False)
        self._run(e, qd, _min_cb)
        if qd.best_pair is None:
            return math.inf, None
        i, j = qd.best_pair
        return float(qd.best), tuple(sorted((self._shapes[i].link, self._shapes[j].link)))

    def min_distance(self, name: str, q=None) -> float:
        """Smallest distance [m] from robot ``name`` (at ``q``) to anything it is checked
        against (allowed pairs excluded); -1 when something overlaps."""
        e = self._entry(name)
        if q is not None:
            self.set_q(name, q)
        return self._min(e)[0]

    def link_distances(self, name: str, other: str, q=None) -> dict[str, float]:
        """Distance [m] from every link of robot ``name`` to object or robot ``other``
        (brute force over shape pairs, no broadphase, allowed pairs included): the
        independent path the tests compare with the broadphase and with PyBullet. The
        minimum per link of :meth:`link_pair_distances` (for self distances use that)."""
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
        req = fcl.DistanceRequest()
        out: dict[tuple[str, str], float] = {}
        for i in e.shapes:
            si = self._shapes[i]
            for j in targets:
                sj = self._shapes[j]
                if other == name and (j <= i or si.link == sj.link):
                    continue
                d = float(fcl.distance(si.obj, sj.obj, req, fcl.DistanceResult()))
                key = (si.link, sj.link) if other != name else tuple(sorted((si.link, sj.link)))
                out[key] = min(out.get(key, math.inf), d)
        return out
