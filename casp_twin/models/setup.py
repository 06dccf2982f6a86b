"""The set-up of a test as data: what a placement of any set-up (one robot on a fixture-clamped
specimen, or two robots in mode ``shared``, ``opposed`` or ``independent``;
``docs/two-robot.md``) hands to the stages after it. Once a placement is chosen the grip
procedure, the timing, the exports, the preview and the simulation take this one form:

- :class:`Body`: a rigid body of the test set-up in the collision world (fixture, specimen,
  yoke, clamped component, grip pin), its pose at the start of the load and how it moves
  during the load;
- :class:`Grip`: the cylinder a robot's jaw closes on (the specimen's end, a grip pin of the
  yoke or of the component), at the start of the load, cell frame;
- :class:`ArmLoad`: one robot's part of the load motion, as load-path components in its own
  base frame (empty: the robot holds still, e.g. the resisting robot of an ``opposed`` test);
- :class:`RobotPart`: one robot's placement (branch, start pose, joint path, margins and
  wrenches per step);
- :class:`SetupPlan`: the chosen placement: every robot's part, the bodies, the grips, the
  loads on one time base, the mode's own numbers;
- :class:`SyncPoint`: a point in the common time base where the robots' programs meet
  (KRL: named signals and comments; the cell's cooperation package does the real handshake).

Time base: the load motion of every robot runs on one motion time ``tau`` [s] (the slowest
load sets its length; a robot whose load is shorter holds its end pose, still loaded, until
the others finish). ``SetupPlan.tau`` gives the motion time of each placement step, so
per-step numbers (margins, wrenches) can be put on the trajectory clock.

Frames: cell frame unless a name says ``base``. Wrenches are what each robot exerts on the
part it grips at its TCP [N, N*m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .poses import pose_dict

__all__ = ["ArmLoad", "Body", "Grip", "RobotPart", "SetupPlan", "SyncPoint"]

ROBOTS = ("robot_1", "robot_2")


_WNAMES = ("fx", "fy", "fz", "ta", "tb", "tc")


def _fin(v):
    return float(v) if np.isfinite(v) else None


@dataclass(frozen=True)
class RobotPart:
    """One robot's part of a set-up's placement (any set-up: one robot, shared, opposed, independent).

    Attributes:
        robot: the cell's robot name. branch: IK branch label. T_base_start / T_cell_start:
            (4, 4) TCP at the start in its base frame / the cell frame. Q: (S, 6) joint path
            [rad]. margins: (S,) its margin for its share at each step. limiting: (S,) joint
            1..6 that limits it (0: none). w_cell: (S, 6) its wrench at its TCP, cell axes
            [N, N*m] (for the required load). R_cell_base: (3, 3).
    """

    robot: str
    branch: str
    T_base_start: np.ndarray
    T_cell_start: np.ndarray
    Q: np.ndarray
    margins: np.ndarray
    limiting: np.ndarray
    w_cell: np.ndarray
    R_cell_base: np.ndarray

    @property
    def q_start(self) -> np.ndarray:
        return self.Q[0]

    def w_base(self, k: int = 0) -> np.ndarray:
        return _block_rot(self.R_cell_base.T) @ self.w_cell[k]

    def to_json(self, with_path: bool = True) -> dict:
        k = int(np.argmin(self.margins))
        out = {
            "robot": self.robot,
            "branch": self.branch,
            "start_pose": pose_dict(self.T_base_start),
            "start_pose_cell": pose_dict(self.T_cell_start),
            "q_start": [float(v) for v in self.Q[0]],
            "q_start_deg": [math.degrees(float(v)) for v in self.Q[0]],
            "min_margin": _fin(self.margins[k]),
            "limiting_joint": int(self.limiting[k]) or None,
            "wrench_start_cell": {n: float(v) for n, v in zip(_WNAMES, self.w_cell[0], strict=True)},
            "wrench_start_base": {n: float(v) for n, v in zip(_WNAMES, self.w_base(0), strict=True)},
            "wrench_units": "N (fx, fy, fz), N*m (ta, tb, tc): what the robot exerts at its TCP",
        }
        if with_path:
            out["q_path"] = [[float(v) for v in q] for q in self.Q]
        return out


def _block_rot(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (6, 6) block-diagonal [[R, 0], [0, R]] (a wrench's frame change)."""
    B = np.zeros((6, 6))
    B[:3, :3] = B[3:, 3:] = np.asarray(R, dtype=float)
    return B


@dataclass(frozen=True)
class Body:
    """A rigid body of the test set-up.

    Attributes:
        name: its collision-world name, unique (``fixture_0``, ``specimen_0``, ``yoke_0``,
            ``component_0``, ``grip_robot_1``, ...).
        kind: ``box`` (params: size x, y, z [m]) or ``cylinder`` (params: radius, length [m],
            along its local z).
        params: see ``kind``.
        T_cell: (4, 4) pose of its centre at the start of the load, cell frame.
        role: ``fixture`` | ``specimen`` | ``yoke`` | ``component`` | ``grip``.
        moves_with: during the load the body stays put (None) or moves rigidly with a robot's
            TCP (that robot's name: the yoke with robot_1's TCP in mode shared, the specimen's
            end in a robot's jaw).
        gripped_by: robots whose jaw closes on this body: while that jaw is closed the pair
            jaw - body is allowed (it touches by design); every other link keeps the margin.
        note: where its numbers come from (ESTIMATE / ASSUMPTION), for the report.
    """

    name: str
    kind: str
    params: tuple
    T_cell: np.ndarray
    role: str
    moves_with: str | None = None
    gripped_by: tuple[str, ...] = ()
    note: str = ""

    def to_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "params": [float(v) for v in self.params],
                "T_cell": np.asarray(self.T_cell, dtype=float).tolist(), "role": self.role,
                "moves_with": self.moves_with, "gripped_by": list(self.gripped_by), "note": self.note}


@dataclass(frozen=True)
class Grip:
    """The cylinder robot ``robot``'s jaw closes on, at the start of the load (cell frame):
    from ``p0`` to ``p1`` [m] (p1 toward the robot: the end the jaw reaches first when it is
    inserted along its tool axis), radius ``radius`` [m], part of body ``body``."""

    robot: str
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float
    body: str

    def to_json(self) -> dict:
        return {"robot": self.robot, "p0": list(self.p0), "p1": list(self.p1), "radius_m": self.radius, "body": self.body}


@dataclass(frozen=True)
class ArmLoad:
    """One robot's load motion in its own base frame.

    ``components``: :class:`casp_twin.engines.timing.LoadComponent` (translations along, rotations
    about axes, at their test rates; empty: the robot holds its start pose through the load).
    ``pivot_base``: the point (3,) [m, base frame] the angular components turn about (a yoke
    turns about the load point, not about a grip), None: about the TCP, as in one-robot tests.
    """

    robot: str
    components: tuple = ()
    pivot_base: tuple[float, float, float] | None = None

    @property
    def duration(self) -> float:
        return max((c.duration for c in self.components), default=0.0)


@dataclass(frozen=True)
class SyncPoint:
    """A meeting point of the robots' programs on the common clock.

    ``name``: signal-style name (``SYNC_R1_CLAMPED``, ``SYNC_LOAD_START``, ...), ``t`` [s]
    on the dry run's clock, ``waits``: the robots that wait there for the other, ``text``: what
    has happened when it is passed (for the KRL comment and the report)."""

    name: str
    t: float
    waits: tuple[str, ...]
    text: str


@dataclass(frozen=True)
class SetupPlan:
    """A chosen placement of a set-up of one or more robots, whatever the mode.

    Attributes:
        mode: ``single`` (one robot, the specimen clamped in a fixture) | ``shared`` |
            ``opposed`` | ``independent``.
        parts: one :class:`RobotPart` per robot of the set-up, in the set-up's robot order
            (robot name, branch, start TCP base/cell, joint path ``Q (S, 6)`` at the placement
            steps, margin and limiting joint per step, wrench per step at its TCP in cell axes).
        margin: (S,) the set-up's margin (the smallest of its robots') per step.
        tau: (S,) motion time of each step [s] (0 at the start of the load).
        loads: one :class:`ArmLoad` per robot, on one time base.
        bodies: the set-up's rigid bodies (:class:`Body`).
        grips: one :class:`Grip` per robot.
        fixture: ``(center (3,), size (3,), yaw)`` [m, rad] of the fixture on the field, or
            None (``opposed``: the specimen hangs between the grippers).
        feasible: margins >= safety along the path and no collision at the checked steps.
        info: the mode's own numbers for reports (load point, split, yoke, ...; JSON-ready).
        specimen_law_axis: (3,) unit axis [cell] along which the specimen is stretched
            (the simulation's elongation direction), or None when the motion has no law.
    """

    mode: str
    parts: tuple
    margin: np.ndarray
    tau: np.ndarray
    loads: tuple[ArmLoad, ...]
    bodies: tuple[Body, ...]
    grips: tuple[Grip, ...]
    fixture: tuple | None = None
    feasible: bool = True
    info: dict[str, Any] = field(default_factory=dict)
    specimen_law_axis: tuple[float, float, float] | None = None

    @property
    def robots(self) -> tuple[str, ...]:
        return tuple(p.robot for p in self.parts)

    @property
    def min_margin(self) -> float:
        return float(np.min(self.margin))

    @property
    def duration(self) -> float:
        """The load's length on the common time base [s]."""
        return max(ld.duration for ld in self.loads)

    def part(self, robot: str):
        return self.parts[self.robots.index(robot)]

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    def role(self, robot: str) -> str:
        """What ``robot`` does in the test, read from the set-up's data: ``shares`` (mode
        shared: it carries its part of one load through the yoke), ``loads`` (it drives a load
        path of its own), ``resists`` (it holds still against another robot's load on the same
        body: the other robot of mode opposed) or ``holds`` (it holds still, no robot loads
        the body it grips)."""
        i = self.robots.index(robot)
        if self.mode == "shared":
            return "shares"
        if self.loads[i].components:
            return "loads"
        body = self.grips[i].body
        loaded = any(ld.components and g.body == body for ld, g in zip(self.loads, self.grips, strict=True))
        return "resists" if loaded else "holds"

    def grip_kind(self, robot: str) -> str:
        """What ``robot``'s jaw closes on: ``specimen`` (the specimen's end), ``yoke pin`` (a
        grip pin of the yoke), ``component pin`` (a grip pin on a clamped component) or
        ``component`` (the component itself)."""
        body = self.body(self.grips[self.robots.index(robot)].body)
        if body.role in ("specimen", "component"):
            return body.role
        roles = {b.role for b in self.bodies}
        return "yoke pin" if "yoke" in roles else "component pin" if "component" in roles else "pin"

    def to_json(self) -> dict:
        return {
            "mode": self.mode,
            "feasible": bool(self.feasible),
            "min_margin": float(self.min_margin),
            "robots": [p.to_json(with_path=False) | {"role": self.role(p.robot), "grip": self.grip_kind(p.robot)}
                       for p in self.parts],
            "bodies": [b.to_json() for b in self.bodies],
            "grips": [g.to_json() for g in self.grips],
            "fixture": None if self.fixture is None else {"center": list(map(float, self.fixture[0])),
                                                         "size": list(map(float, self.fixture[1])),
                                                         "yaw_deg": float(np.degrees(self.fixture[2]))},
            "load_duration_s": self.duration,
            "info": self.info,
        }
