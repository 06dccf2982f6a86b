"""What every two-robot mode hands to the two-robot dry run (``docs/two-robot.md``).

The three modes (``shared``, ``opposed``, ``independent``) differ in how their placement is
searched; once a placement is chosen the dry run, the timing, the exports, the preview and the
simulation treat them alike. This module is that common interface:

- :class:`Body`: a rigid body of the test set-up in the collision world (fixture, specimen,
  yoke, clamped component, grip pin), its pose at the start of the load and how it moves
  during the load;
- :class:`Grip`: the cylinder a robot's jaw closes on (the specimen's end, a grip pin of the
  yoke or of the component), at the start of the load, cell frame;
- :class:`ArmLoad`: one robot's part of the load motion, as load-path components in its own
  base frame (empty: the robot holds still, e.g. the resisting robot of an ``opposed`` test);
- :class:`TwoRobotPlacement`: the chosen placement: both robots' parts
  (:class:`casp_twin.placement.shared.RobotPart`: branch, start pose, joint path, margins, wrenches
  per step), the bodies, the grips, the loads on one time base, the mode's own numbers;
- :class:`SyncPoint`: a point in the common time base where both robots' programs meet
  (KRL: named signals and comments; the cell's cooperation package does the real handshake).

Time base: the load motion of both robots runs on one motion time ``tau`` [s] (the slower of
the two loads sets its length; a robot whose load is shorter holds its end pose, still
loaded, until the other finishes). ``TwoRobotPlacement.tau`` gives the motion time of each
placement step, so per-step numbers (margins, wrenches) can be put on the trajectory clock.

Frames: cell frame unless a name says ``base``. Wrenches are what each robot exerts on the
part it grips at its TCP [N, N*m].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ArmLoad", "Body", "Grip", "SyncPoint", "TwoRobotPlacement"]

ROBOTS = ("robot_1", "robot_2")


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
    """A meeting point of both robots' programs on the common clock.

    ``name``: signal-style name (``SYNC_R1_CLAMPED``, ``SYNC_LOAD_START``, ...), ``t`` [s]
    on the dry run's clock, ``waits``: the robots that wait there for the other, ``text``: what
    has happened when it is passed (for the KRL comment and the report)."""

    name: str
    t: float
    waits: tuple[str, ...]
    text: str


@dataclass(frozen=True)
class TwoRobotPlacement:
    """A chosen two-robot placement, whatever the mode.

    Attributes:
        mode: ``shared`` | ``opposed`` | ``independent``.
        parts: (robot_1's, robot_2's) :class:`casp_twin.placement.shared.RobotPart` (robot name,
            branch, start TCP base/cell, joint path ``Q (S, 6)`` at the placement steps, margin
            and limiting joint per step, wrench per step at its TCP in cell axes).
        margin: (S,) the two-robot margin (the smaller of the two robots') per step.
        tau: (S,) motion time of each step [s] (0 at the start of the load).
        loads: (robot_1's, robot_2's) :class:`ArmLoad` on one time base.
        bodies: the set-up's rigid bodies (:class:`Body`).
        grips: (robot_1's, robot_2's) :class:`Grip`.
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
    loads: tuple[ArmLoad, ArmLoad]
    bodies: tuple[Body, ...]
    grips: tuple[Grip, Grip]
    fixture: tuple | None = None
    feasible: bool = True
    info: dict[str, Any] = field(default_factory=dict)
    specimen_law_axis: tuple[float, float, float] | None = None

    @property
    def robots(self) -> tuple[str, str]:
        return (self.parts[0].robot, self.parts[1].robot)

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

    def to_json(self) -> dict:
        return {
            "mode": self.mode,
            "feasible": bool(self.feasible),
            "min_margin": float(self.min_margin),
            "robots": [p.to_json(with_path=False) for p in self.parts],
            "bodies": [b.to_json() for b in self.bodies],
            "grips": [g.to_json() for g in self.grips],
            "fixture": None if self.fixture is None else {"center": list(map(float, self.fixture[0])),
                                                         "size": list(map(float, self.fixture[1])),
                                                         "yaw_deg": float(np.degrees(self.fixture[2]))},
            "load_duration_s": self.duration,
            "info": self.info,
        }
