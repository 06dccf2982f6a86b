"""Exports of a dry run: the sampled trajectory (CSV, JSON) and a KUKA KRL program for review.

* CSV: one row per exported sample, header with units ``t_s,phase,q1_rad,...,q6_rad,x_m,y_m,z_m,
  a_deg,b_deg,c_deg``: time [s], phase (:data:`casp_twin.engines.timing.PHASES`), joints [rad], TCP
  position [m] and KUKA A, B, C [deg] in the robot's base frame. A, B, C are *unwrapped*: the
  triple at each sample is the one of the two equivalent KUKA triples (B in [-90, 90], or
  A + 180, 180 - B, C + 180) that continues the previous sample, and whole turns are added so no
  angle jumps by 360 deg; so A, B, C may leave [-180, 180] (the rotation is the same).
* Decimation: every phase is written at the timing period (12 ms) except the load phase, which
  is written every ``load_period`` seconds (a whole multiple of the period; default
  :data:`LOAD_EXPORT_PERIOD`) plus its last sample; ``load_period=None`` writes every sample.
* JSON: the same samples as column arrays plus the metadata (robot, period, phase spans with
  their sample counts, jaw state, and for Cartesian phases their start/end TCP poses and speed).
* KRL: ``NAME.src`` (``DEF NAME( ) ... END``) and ``NAME.dat`` (``DEFDAT NAME ... ENDDAT``):
  the approach through its joint waypoints (``PTP`` to ``E6AXIS`` points, exact stops, as
  timed), the load path as one ``LIN`` at the test velocity (``$VEL.CP`` [m/s]; rotations use
  ``$VEL.ORI1`` [deg/s]), and the retreat through its joint waypoints. KRL positions are in mm
  and deg. The header marks the program as a dry-run export for review: nobody should run it
  on a robot before a programmer has checked tool, base, speeds and the cell.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..models.poses import matrix_to_abc, pose_dict
from .files import atomic_open, atomic_write_text

CSV_COLUMNS = ("t_s", "phase", "q1_rad", "q2_rad", "q3_rad", "q4_rad", "q5_rad", "q6_rad",
               "x_m", "y_m", "z_m", "a_deg", "b_deg", "c_deg")
#: the header before units were added (still read back)
CSV_COLUMNS_V1 = ("t", "phase", "q1", "q2", "q3", "q4", "q5", "q6", "x", "y", "z", "a", "b", "c")
#: default export period of the load phase [s]: 10 KUKA interpolation cycles; a 20-minute
#: test writes about 10,000 load rows (about 1.6 MB of CSV) instead of 100,000
LOAD_EXPORT_PERIOD = 0.12
_KRL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,23}$")


def unwrap_abc(abc_deg) -> np.ndarray:
    """Continuous KUKA A, B, C [deg] along a sequence ``(K, 3)`` of principal triples
    (B in [-90, 90], A and C in (-180, 180], as :func:`casp_twin.models.poses.matrix_to_abc` gives).

    Where the sequence passes B = +-90 deg the principal triple flips to its twin (A and C
    jump by 180 deg together while B turns back); from there on the twin
    ``(A + 180, 180 - B, C + 180)`` is used, which continues the motion. Then whole turns
    are added so no angle jumps by more than 180 deg between samples. Every output triple
    describes the same rotation as its input."""
    P = np.asarray(abc_deg, dtype=float).reshape(-1, 3)
    if P.shape[0] < 2:
        return P.copy()

    def wrapped(d):
        return (d + 180.0) % 360.0 - 180.0

    P = _fill_gimbal_lock(P)
    dA = np.abs(wrapped(np.diff(P[:, 0])))
    dC = np.abs(wrapped(np.diff(P[:, 2])))
    flip = (dA > 90.0) & (dC > 90.0)  # both jump by about 180 deg: the B = +-90 reflection
    twin = np.concatenate([[0], np.cumsum(flip) % 2]).astype(bool)
    out = P.copy()
    out[twin, 0] += 180.0
    out[twin, 1] = 180.0 - P[twin, 1]
    out[twin, 2] += 180.0
    return np.unwrap(out, period=360.0, axis=0)


def _fill_gimbal_lock(P: np.ndarray, tol_deg: float = 1e-6) -> np.ndarray:
    """At B = +-90 deg only A - C (B = +90) or A + C (B = -90) is defined and the principal
    triple puts C = 0; give such samples the A of the nearest sample before (else after)
    that is not locked and the C that keeps the rotation, so A and C do not jump there."""
    lock = np.abs(np.abs(P[:, 1]) - 90.0) <= tol_deg
    if not lock.any() or lock.all():
        return P
    K = P.shape[0]
    i = np.arange(K)
    prev = np.maximum.accumulate(np.where(~lock, i, -1))
    nxt = np.minimum.accumulate(np.where(~lock, i, K)[::-1])[::-1]
    src = np.where(prev >= 0, prev, nxt)[lock]
    out = P.copy()
    A_new = P[src, 0]
    s = np.sign(P[lock, 1])  # +1: R depends on A - C; -1: on A + C
    out[lock, 2] = np.where(s > 0, A_new - (P[lock, 0] - P[lock, 2]), (P[lock, 0] + P[lock, 2]) - A_new)
    out[lock, 0] = A_new
    return out


def tcp_table(robot, q, unwrap: bool = True) -> np.ndarray:
    """(K, 6) TCP pose columns x, y, z [m] and A, B, C [deg] (base frame) for ``q (K, 6)``;
    A, B, C continuous along the samples (:func:`unwrap_abc`) unless ``unwrap`` is False."""
    T = robot.fk(np.asarray(q, dtype=float), check=False)
    abc = matrix_to_abc(T[:, :3, :3])
    return np.column_stack([T[:, :3, 3], unwrap_abc(abc) if unwrap else abc])


def export_rows(traj, load_period: float | None = LOAD_EXPORT_PERIOD) -> np.ndarray:
    """Indices (M,) of the samples of ``traj`` (a :class:`casp_twin.engines.timing.DryRunTrajectory`)
    that the trajectory files hold: every sample, except that the load phase keeps one every
    ``load_period`` [s] (rounded to whole timing periods) and its last one. None: all."""
    K = traj.t.size
    if load_period is None or K < 2:
        return np.arange(K)
    if not (math.isfinite(load_period) and load_period > 0):
        raise InputError(f"load export period must be a number > 0 s, got {load_period}")
    dt = float(traj.t[1] - traj.t[0])
    step = max(1, int(round(load_period / dt)))
    keep = np.ones(K, dtype=bool)
    load = np.flatnonzero(traj.phase == "load")
    if load.size and step > 1:
        keep[load] = False
        keep[load[::step]] = True
        keep[load[-1]] = True
    return np.flatnonzero(keep)


def _rows(robot, traj, rows=None):
    rows = np.arange(traj.t.size) if rows is None else np.asarray(rows)
    q = traj.q[rows]
    return traj.t[rows], traj.phase[rows], q, tcp_table(robot, q)


def write_trajectory_csv(path, robot, traj, load_period: float | None = None, rows=None) -> Path:
    """Write ``traj`` (a :class:`casp_twin.engines.timing.DryRunTrajectory`) as CSV (see module doc):
    the rows ``rows`` (default: :func:`export_rows` with ``load_period``; None writes all)."""
    if rows is None:
        rows = export_rows(traj, load_period)
    t, phase, q, tcp = _rows(robot, traj, rows)
    path = Path(path)
    # 1e-9 rad / m resolution: the load path moves 1 um per 12 ms sample at 5 mm/min
    num = ",".join(["%.9f"] * 9 + ["%.6f"] * 3)
    with atomic_open(path, "w", newline="") as fh:
        fh.write(",".join(CSV_COLUMNS) + "\n")
        # one block per run of equal phase labels, formatted by one % operation each
        ph = np.asarray(phase, dtype=object)
        cut = np.flatnonzero(ph[1:] != ph[:-1]) + 1 if ph.size else np.zeros(0, dtype=int)
        for a, b in zip(np.concatenate([[0], cut]), np.concatenate([cut, [ph.size]]), strict=True):
            if b <= a:
                continue
            block = np.column_stack([t[a:b], q[a:b], tcp[a:b]])
            row = "%.3f," + str(ph[a]).replace("%", "%%") + "," + num + "\n"
            fh.write((row * (b - a)) % tuple(block.ravel().tolist()))  # one % over the block
    return path


def read_trajectory_csv(path) -> dict:
    """Read a trajectory CSV back: ``t (K,)``, ``phase (K,)``, ``q (K, 6)``, ``tcp (K, 6)``."""
    with Path(path).open(newline="") as fh:
        rd = csv.reader(fh)
        head = next(rd, [])
        if tuple(head) not in (CSV_COLUMNS, CSV_COLUMNS_V1):
            raise InputError(f"{path}: header must be {','.join(CSV_COLUMNS)}, got {','.join(head)}")
        rows = list(rd)
    if not rows:
        z = np.zeros((0, 6))
        return {"t": np.zeros(0), "phase": np.zeros(0, dtype=object), "q": z, "tcp": z.copy()}
    cols = list(zip(*rows, strict=True))
    t = np.asarray(cols[0], dtype=float)
    ph = np.asarray(cols[1], dtype=object)
    num = np.asarray(cols[2:], dtype=float).T
    return {"t": t, "phase": ph, "q": num[:, :6], "tcp": num[:, 6:]}


def _num_list(a: np.ndarray, nd: int) -> str:
    """A JSON array text of ``a`` (1-D or 2-D) with ``nd`` decimals, formatted in one
    ``%`` operation over all values (no Python lists of lists through json: the slow part
    for 100k samples)."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return "[]"
    f = f"%.{nd}f"
    if a.ndim == 1:
        return "[" + ",".join([f] * a.size) % tuple(a.tolist()) + "]"
    row = ",".join([f] * a.shape[1])
    return "[[" + "],[".join([row] * a.shape[0]) % tuple(a.ravel().tolist()) + "]]"


def _phase_span(ph, idx: np.ndarray, t: np.ndarray, timed: int) -> dict:
    span = {
        "phase": ph.phase,
        "start_s": float(t[idx[0]]) if idx.size else None,
        "duration_s": ph.duration,
        "samples": int(idx.size),
        "samples_timed": int(timed),
        "kind": getattr(ph, "kind", "joint"),
        "jaw": getattr(ph, "jaw", "open"),
    }
    if getattr(ph, "T_start", None) is not None:
        span["start_pose"] = pose_dict(ph.T_start)
        span["end_pose"] = pose_dict(ph.T_end)
    for k in ("speed", "angular_speed"):
        v = getattr(ph, k, None)
        if v is not None:
            span[f"{k}_{'m_s' if k == 'speed' else 'rad_s'}"] = float(v)
    if getattr(ph, "kind", "joint") == "joint":
        span["waypoint_index"] = [int(v) for v in ph.waypoint_index]
    return span


def _phase_ranges(traj) -> list[tuple[int, int]] | None:
    """Sample index range ``[a, b)`` of each phase of ``traj`` as
    :meth:`casp_twin.engines.timing.DryRunTrajectory.concat` lays them out (a later phase drops its
    first sample, the previous phase's last); None when the counts do not add up."""
    out, a = [], 0
    for i, ph in enumerate(traj.phases):
        n = int(np.asarray(ph.t).size) - (1 if i > 0 else 0)
        out.append((a, a + max(n, 0)))
        a += max(n, 0)
    if a != int(traj.t.size) or any(b > a0 and not np.all(traj.phase[a0:b] == ph.phase)
                                    for (a0, b), ph in zip(out, traj.phases, strict=True)):
        return None
    return out


def trajectory_dict(robot, traj, meta: dict | None = None, load_period: float | None = None, rows=None) -> dict:
    """JSON-ready dict of a dry-run trajectory (column arrays, rounded like the CSV)."""
    return json.loads(_trajectory_text(robot, traj, meta, load_period, rows))


def _trajectory_text(robot, traj, meta, load_period, rows) -> str:
    if rows is None:
        rows = export_rows(traj, load_period)
    t, phase, q, tcp = _rows(robot, traj, rows)
    spans = []
    ranges = _phase_ranges(traj)
    rows_a = np.asarray(rows)
    for i, ph in enumerate(traj.phases):
        if ranges is None:  # not made by DryRunTrajectory.concat: by label
            idx = np.flatnonzero(phase == ph.phase)
            timed = int(np.count_nonzero(traj.phase == ph.phase))
        else:  # phases by position: a label (``wait``) may come more than once
            a, b = ranges[i]
            idx = np.flatnonzero((rows_a >= a) & (rows_a < b))
            timed = b - a
        spans.append(_phase_span(ph, idx, t, int(timed)))
    period = float(traj.t[1] - traj.t[0]) if traj.t.size > 1 else None
    load_t = t[phase == "load"]
    head = {
        "robot": robot.name,
        "joint_names": list(robot.joint_names),
        "units": {"t": "s", "q": "rad", "xyz": "m", "abc": "deg (KUKA A, B, C; base frame; unwrapped: continuous, may leave [-180, 180])"},
        "period_s": period,
        "load_export_period_s": round(float(np.median(np.diff(load_t))), 6) if load_t.size > 2 else period,
        "samples": int(t.size),
        "samples_timed": int(traj.t.size),
        "phases": spans,
        "columns": list(CSV_COLUMNS),
    }
    parts = [json.dumps(head, separators=(",", ":"))[:-1]]
    parts.append('"t":' + _num_list(t, 3))
    parts.append('"phase":' + json.dumps([str(p) for p in phase]))
    parts.append('"q":' + _num_list(q, 9))
    parts.append('"xyz":' + _num_list(tcp[:, :3], 9))
    parts.append('"abc_deg":' + _num_list(tcp[:, 3:], 6))
    if meta:
        parts.append('"meta":' + json.dumps(meta, separators=(",", ":")))
    return ",".join(parts) + "}"


def write_trajectory_json(path, robot, traj, meta: dict | None = None, load_period: float | None = None, rows=None) -> Path:
    """Write ``traj`` as JSON (see module doc); the same rows as :func:`write_trajectory_csv`."""
    path = Path(path)
    atomic_write_text(path, _trajectory_text(robot, traj, meta, load_period, rows))
    return path


# --------------------------------------------------------------------------- KRL
#
# The KRL writer takes an engine-free description of the test procedure: a list of steps
# (:class:`KrlMove`, :class:`KrlSignal`, :class:`KrlWait`, :class:`KrlHalt`) with the tool,
# load and base data (:class:`KrlProgram`). :func:`krl_program` builds it from the dry run's
# phases; :func:`render_krl` turns it into the text of NAME.src / NAME.dat; docs/dryrun.md
# ("The KRL program") describes the structure.

PHASE_ORDER = ("approach", "insert", "clamp", "load", "release", "depart", "retreat")
JOINT_PHASES = ("approach", "retreat")
LINE_PHASES = ("insert", "depart")
DEFAULT_LINE_SPEED = 0.1  # [m/s] insertion and departure (issue 8: slow straight move)
DEFAULT_TOOL_NO = 16  # TOOL_DATA[16]: the last of the 16 tools, least likely to be in use
DEFAULT_BASE_NO = 32  # BASE_DATA[32]: the last of the 32 bases
_MOVE_KINDS = ("PTP", "LIN", "CIRC")
_APPROX = (None, "C_PTP", "C_DIS", "C_ORI")
_SIGNAL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,23}$")


@dataclass(frozen=True)
class KrlLoad:
    """The load path for KRL: TCP poses (4, 4) in the base frame [m] from the start through
    any intermediate poses to the end, passed with ``LIN`` moves (one per pair; a rotation
    needs intermediate poses when it exceeds 180 deg, KRL interpolates the shorter way), at
    the test velocity ``velocity`` [m/s] (``$VEL.CP``) and/or ``angular_velocity`` [rad/s]
    (``$VEL.ORI1``, ``$VEL.ORI2``)."""

    poses: tuple
    velocity: float | None = None
    angular_velocity: float | None = None
    acceleration: float = 0.5  # [m/s^2], $ACC.CP

    @classmethod
    def line(cls, T_start, T_end, velocity: float, acceleration: float = 0.5) -> KrlLoad:
        return cls((np.asarray(T_start, float), np.asarray(T_end, float)), velocity=velocity, acceleration=acceleration)

    def check(self) -> None:
        P = [np.asarray(T, dtype=float) for T in self.poses]
        if len(P) < 2 or any(T.shape != (4, 4) or not np.isfinite(T).all() for T in P):
            raise InputError(f"load path needs at least 2 finite (4, 4) poses, got {len(P)}")
        if self.velocity is None and self.angular_velocity is None:
            raise InputError("load velocity must be > 0, got neither a velocity nor an angular velocity")
        for what, v in (("load velocity", self.velocity), ("load angular velocity", self.angular_velocity)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"{what} must be > 0, got {v}")
        for k in range(len(P) - 1):
            ang = _rot_angle_deg(P[k], P[k + 1])
            if ang >= 179.0:
                raise InputError(f"load path poses {k} and {k + 1} are {ang:.1f} deg apart; a LIN needs < 179 deg (add intermediate poses)")


@dataclass(frozen=True)
class KrlTool:
    """Tool and load data of the program (``TOOL_DATA[n]``, ``LOAD_DATA[n]``).

    Attributes:
        T_flange_tcp: (4, 4) the TCP in KUKA's FLANGE frame [m] (``$TOOL``).
        mass: tool mass [kg] (``LOAD.M``).
        T_flange_cm: (4, 4) centre of mass and principal axes of inertia in the FLANGE frame
            [m] (``LOAD.CM``).
        inertia: (3,) principal moments of inertia about the ``T_flange_cm`` axes [kg*m^2]
            (``LOAD.J``).
        name: the tool's name; source: where the numbers come from (comment lines).
    """

    T_flange_tcp: np.ndarray
    mass: float
    T_flange_cm: np.ndarray
    inertia: tuple
    name: str = "tool"
    source: tuple = ()

    def __post_init__(self):
        for what in ("T_flange_tcp", "T_flange_cm"):
            T = np.asarray(getattr(self, what), dtype=float)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise InputError(f"KrlTool.{what} must be a finite (4, 4) transform, got shape {list(T.shape)}")
            object.__setattr__(self, what, T)
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise InputError(f"KrlTool.mass must be a finite number >= 0 kg, got {self.mass}")
        J = tuple(float(v) for v in self.inertia)
        if len(J) != 3 or not all(math.isfinite(v) and v >= 0 for v in J):
            raise InputError(f"KrlTool.inertia must be 3 finite numbers >= 0 kg*m^2, got {list(self.inertia)}")
        object.__setattr__(self, "inertia", J)


@dataclass(frozen=True)
class KrlMove:
    """One motion statement.

    Attributes:
        kind: ``PTP`` (target (6,) joints [rad], an ``E6AXIS`` point), ``LIN`` or ``CIRC``
            (target (4, 4) TCP pose in the program's base frame [m], a ``FRAME`` point).
        phase: the dry-run phase it belongs to (``approach``, ``insert``, ...).
        speed: ``LIN``/``CIRC``: TCP speed [m/s] (``$VEL.CP``); ``PTP``: axis speed as a
            fraction of the maximum (``$VEL_AXIS[i]`` [%]); None: keep the current one.
        angular_speed: orientation speed [rad/s] (``$VEL.ORI1``, ``$VEL.ORI2``) or None.
        approx: None (exact stop), ``C_PTP`` (with ``approx_value`` = ``$APO.CPTP`` [%]),
            ``C_DIS`` (``$APO.CDIS`` [mm]) or ``C_ORI`` (``$APO.CORI`` [deg]).
        aux: ``CIRC`` only: the auxiliary (4, 4) pose on the arc [m].
        comment: a comment printed after the statement.
    """

    kind: str
    target: np.ndarray
    phase: str
    speed: float | None = None
    angular_speed: float | None = None
    approx: str | None = None
    approx_value: float | None = None
    aux: np.ndarray | None = None
    comment: str = ""

    def __post_init__(self):
        if self.kind not in _MOVE_KINDS:
            raise InputError(f"KRL move kind must be one of {', '.join(_MOVE_KINDS)}, got {self.kind!r}")
        T = np.asarray(self.target, dtype=float)
        want = (6,) if self.kind == "PTP" else (4, 4)
        if T.shape != want or not np.isfinite(T).all():
            raise InputError(f"{self.kind} target ({self.phase}) must be finite with shape {list(want)}, got {list(T.shape)}")
        object.__setattr__(self, "target", T)
        if self.approx not in _APPROX:
            raise InputError(f"KRL approximation must be one of C_PTP, C_DIS, C_ORI or None, got {self.approx!r}")
        if self.approx is not None and not (self.approx_value is not None and math.isfinite(self.approx_value) and self.approx_value > 0):
            raise InputError(f"{self.kind} {self.approx} ({self.phase}) needs an approximation value > 0, got {self.approx_value}")
        if self.approx == "C_PTP" and self.kind != "PTP":
            raise InputError(f"C_PTP approximates PTP moves only, got {self.kind}")
        for what, v in (("speed", self.speed), ("angular_speed", self.angular_speed)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"{self.kind} {what} ({self.phase}) must be > 0, got {v}")
        if self.kind == "PTP" and self.speed is not None and self.speed > 1:
            raise InputError(f"PTP speed ({self.phase}) is a fraction of the axis speed in (0, 1], got {self.speed}")
        if self.kind == "CIRC":
            A = None if self.aux is None else np.asarray(self.aux, dtype=float)
            if A is None or A.shape != (4, 4) or not np.isfinite(A).all():
                raise InputError(f"CIRC ({self.phase}) needs a finite (4, 4) auxiliary pose")
            object.__setattr__(self, "aux", A)


@dataclass(frozen=True)
class KrlSignal:
    """Set the named output ``signal`` to ``value`` (a ``SIGNAL`` of :class:`KrlIO`)."""

    signal: str
    value: bool
    phase: str
    comment: str = ""


@dataclass(frozen=True)
class KrlWait:
    """Wait for the named input ``signal`` to be TRUE (``value`` False: to be FALSE,
    ``WAIT FOR NOT``), and/or for ``seconds`` [s]."""

    phase: str
    signal: str | None = None
    seconds: float | None = None
    comment: str = ""
    value: bool = True

    def __post_init__(self):
        if self.signal is None and self.seconds is None:
            raise InputError(f"KRL wait ({self.phase}) needs a signal or a time")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds >= 0):
            raise InputError(f"KRL wait ({self.phase}) seconds must be >= 0, got {self.seconds}")


@dataclass(frozen=True)
class KrlComment:
    """A comment line in the program (``; text``), e.g. a synchronisation point's name."""

    phase: str
    text: str


@dataclass(frozen=True)
class KrlHalt:
    """``HALT`` after an acknowledgement message on the smartPAD (``Set_KrlMsg(#QUIT, ...)``,
    KSS 8 user messages; at most 80 characters)."""

    phase: str
    message: str


@dataclass(frozen=True)
class KrlIO:
    """Digital I/O of the jaw: output numbers (``$OUT[n]``) that open and close the upper
    jaw and input numbers (``$IN[n]``) that report it open or closed. THE CELL'S TO FILL IN:
    the defaults are not the cell's numbers, and every declaration in the program says so."""

    jaw_close_out: int = 17
    jaw_open_out: int = 18
    jaw_closed_in: int = 17
    jaw_open_in: int = 18

    def __post_init__(self):
        for k in ("jaw_close_out", "jaw_open_out", "jaw_closed_in", "jaw_open_in"):
            v = getattr(self, k)
            if not (isinstance(v, int) and 1 <= v <= 8192):
                raise InputError(f"KRL I/O {k} must be an integer in 1..8192, got {v!r}")
        if self.jaw_close_out == self.jaw_open_out:
            raise InputError(f"KRL I/O jaw_close_out and jaw_open_out must differ, both are {self.jaw_close_out}")
        if self.jaw_closed_in == self.jaw_open_in:
            raise InputError(f"KRL I/O jaw_closed_in and jaw_open_in must differ, both are {self.jaw_closed_in}")

    def signals(self) -> dict:
        """Signal name -> (``$OUT`` or ``$IN``, number, what it does)."""
        return {
            "JAW_CLOSE": ("$OUT", self.jaw_close_out, "output: close the upper jaw"),
            "JAW_OPEN": ("$OUT", self.jaw_open_out, "output: open the upper jaw"),
            "JAW_IS_CLOSED": ("$IN", self.jaw_closed_in, "input: the upper jaw is closed"),
            "JAW_IS_OPEN": ("$IN", self.jaw_open_in, "input: the upper jaw is open"),
        }


@dataclass(frozen=True)
class KrlProgram:
    """Everything the KRL writer needs (no engine, no robot model).

    Attributes:
        name: program name (letter or _, then letters, digits, _; at most 24 characters).
        robot: the robot's name (comment).
        steps: the procedure, in order: :class:`KrlMove`, :class:`KrlSignal`,
            :class:`KrlWait`, :class:`KrlHalt`.
        tool: :class:`KrlTool`; tool_no: ``TOOL_DATA``/``LOAD_DATA`` index (1..16).
        T_robroot_base: (4, 4) the program's base in the robot's ROBROOT frame [m]
            (``BASE_DATA[base_no]``, valid when ``$WORLD = $ROBROOT``); base_no: 1..32.
        base_name: what the base is (comment), e.g. ``cell frame (clamping field corner)``.
        io: :class:`KrlIO`. monitoring: the force/torque monitoring the cell must run (text).
        header: extra comment lines (placement, margins) for the reviewer.
        acc_cp: path acceleration [m/s^2] (``$ACC.CP``).
        sync_signals: further named signals, declared in ``NAME.dat`` (``SIGNAL``; two-robot
            programs: the synchronisation outputs and inputs, :mod:`casp_twin.outputs.two_robot`):
            ``((name, "$OUT" or "$IN", number, what), ...)``.
        abc_reference: A, B, C [deg] (in the base) of the TCP where the first LIN starts: the
            written A and C continue from it without a +-360 deg jump.
    """

    name: str
    robot: str
    steps: tuple
    tool: KrlTool
    T_robroot_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    base_name: str = "robot base (ROBROOT)"
    tool_no: int = DEFAULT_TOOL_NO
    base_no: int = DEFAULT_BASE_NO
    io: KrlIO = field(default_factory=KrlIO)
    monitoring: tuple = ()
    header: tuple = ()
    acc_cp: float = 0.5
    abc_reference: tuple | None = None  # A, B, C [deg] of the TCP before the first Cartesian point
    sync_signals: tuple = ()  # ((name, "$OUT" | "$IN", number, what), ...): declared in the .dat

    def signals(self) -> dict:
        """Every signal the program may use: name -> (``$OUT`` or ``$IN``, number, what)."""
        out = dict(self.io.signals())
        for name, kind, num, what in self.sync_signals:
            out[name] = (kind, num, what)
        return out

    def __post_init__(self):
        if not _KRL_NAME.match(self.name or ""):
            raise InputError(
                f"KRL program name must start with a letter or _ and have at most 24 letters, digits or _, got {self.name!r}"
            )
        if not (isinstance(self.tool_no, int) and 1 <= self.tool_no <= 16):
            raise InputError(f"KRL tool number must be an integer in 1..16 (TOOL_DATA[1..16]), got {self.tool_no!r}")
        if not (isinstance(self.base_no, int) and 1 <= self.base_no <= 32):
            raise InputError(f"KRL base number must be an integer in 1..32 (BASE_DATA[1..32]), got {self.base_no!r}")
        T = np.asarray(self.T_robroot_base, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError(f"KrlProgram.T_robroot_base must be a finite (4, 4) transform, got shape {list(T.shape)}")
        object.__setattr__(self, "T_robroot_base", T)
        object.__setattr__(self, "steps", tuple(self.steps))
        if not any(isinstance(s, KrlMove) for s in self.steps):
            raise InputError("a KRL program needs at least one move")
        object.__setattr__(self, "sync_signals", tuple(tuple(x) for x in self.sync_signals))
        for name, kind, num, _ in self.sync_signals:
            if not _SIGNAL_NAME.match(name) or name in self.io.signals():
                raise InputError(f"KRL signal name must be a KRL name of at most 24 characters, not a jaw signal, got {name!r}")
            if kind not in ("$OUT", "$IN") or not (isinstance(num, int) and 1 <= num <= 8192):
                raise InputError(f"KRL signal {name}: must be $OUT or $IN with a number in 1..8192, got {kind}[{num!r}]")
        sig = self.signals()
        for s in self.steps:
            name = s.signal if isinstance(s, (KrlSignal, KrlWait)) else None
            if name is not None and name not in sig:
                raise InputError(f"KRL signal {name!r} ({s.phase}) is not one of {', '.join(sig)}")
            if isinstance(s, KrlSignal) and sig[name][0] != "$OUT":
                raise InputError(f"KRL signal {name} is an input; only outputs can be set")
            if isinstance(s, KrlWait) and name is not None and sig[name][0] != "$IN":
                raise InputError(f"KRL wait for {name}: waits are for inputs")


# ----------------------------------------------------------------- building the program
def _rot_angle_deg(Ta, Tb) -> float:
    c = (np.trace(np.asarray(Tb)[:3, :3] @ np.asarray(Ta)[:3, :3].T) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def flange_to_tcp(robot) -> np.ndarray:
    """(4, 4) TCP in KUKA's FLANGE frame (x out of the flange): what ``$TOOL`` holds."""
    return _T_flange(robot) @ robot.T_last_tcp


def _T_flange(robot) -> np.ndarray:
    """(4, 4) joint 6's body frame in the FLANGE frame."""
    body, T_body_flange = robot.chain.link_frames.get("flange", (5, np.eye(4)))
    if body != 5:
        T_body_flange = np.eye(4)
    return np.linalg.inv(T_body_flange)


def krl_tool(robot, name: str | None = None) -> KrlTool:
    """Tool and load data of ``robot``'s tool in the FLANGE frame.

    Mass and centre of mass: the robot's payload (a cell file's tool block: ``mass_kg``,
    ``com_m`` in the tool frame), else the URDF tool link's ``<inertial>``. Inertia: the URDF
    tool link's inertia about its COM, scaled by the payload's mass over the URDF mass (the
    same shape, another mass); rotated into the FLANGE frame and diagonalised (principal
    axes in ``LOAD.CM``'s A, B, C).
    """
    frame = robot.tool_frame_link or robot.tool_link
    body, T_body_frame = robot.chain.link_frames[frame]
    T_fl_frame = _T_flange(robot) @ (T_body_frame if body == 5 else np.eye(4))
    lk = robot.model.links.get(frame)
    inert = lk.inertial if lk is not None else None
    src = []
    if robot.payload is not None:
        mass, com = float(robot.payload.mass), np.asarray(robot.payload.com, dtype=float)
        src.append(f"mass {mass:g} kg and centre of mass {tuple(round(float(v), 4) for v in com)} m (frame {frame}): the cell file's tool block")
    elif inert is not None:
        mass, com = float(inert.mass), np.asarray(inert.com, dtype=float)
        src.append(f"mass {mass:g} kg and centre of mass: the URDF link {frame}")
    else:
        mass, com = 0.0, np.zeros(3)
        src.append("no tool mass known: mass 0 kg")
    if inert is not None and inert.mass > 0:
        I_frame = np.asarray(inert.inertia, dtype=float) * (mass / float(inert.mass))
        src.append(f"inertia: the URDF link {frame}'s inertia about its COM, scaled by {mass:g}/{float(inert.mass):g} kg")
    else:
        I_frame = np.zeros((3, 3))
        src.append("inertia: unknown, 0")
    R = T_fl_frame[:3, :3]
    I_fl = R @ I_frame @ R.T
    off = I_fl - np.diag(np.diag(I_fl))
    if np.abs(off).max() <= 1e-9 * max(1.0, np.abs(I_fl).max()):
        R_cm, J = np.eye(3), np.diag(I_fl)  # already principal in the FLANGE axes
    else:
        J, R_cm = np.linalg.eigh(I_fl)
        if np.linalg.det(R_cm) < 0:
            R_cm[:, 2] *= -1
    T_cm = np.eye(4)
    T_cm[:3, :3] = R_cm
    T_cm[:3, 3] = T_fl_frame[:3, :3] @ com + T_fl_frame[:3, 3]
    tool_name = name or (getattr(robot, "tool_name", None) or frame)
    return KrlTool(flange_to_tcp(robot), mass, T_cm, tuple(float(v) for v in J), tool_name, tuple(src))


def _reach_bound(robot) -> float:
    """An upper bound [m] on how far any point of the robot and its tool lies from any joint
    axis: the joint origins' chain length out to the TCP (at q = 0; lengths do not depend on
    q) plus 0.5 m for link geometry around the chain."""
    from ..kernels import kinematics as _kin

    _, p, _ = _kin.joint_frames(robot.kin, np.zeros((1, 6)))
    tcp = robot.fk(np.zeros(6), check=False)[0][:3, 3]
    pts = np.vstack([p[0], tcp[None]])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) + 0.5


def ptp_approximation(q_prev, q, q_next, clearance: float | None, margin: float, reach: float,
                      cptp_max: float = 50.0) -> float | None:
    """``$APO.CPTP`` [%] at the joint waypoint ``q`` between ``q_prev`` and ``q_next``, or None
    (exact stop).

    KSS 8: C_PTP starts approximating at most ``CPTP`` % of half the distance to the point
    (100 %: half the segment). The blended path stays inside that zone, so no joint leaves
    its straight segment by more than ``CPTP/100 * 0.5 * max(|dq_in|, |dq_out|)`` and no point
    of the robot moves by more than the sum of those times ``reach`` [m]. Approximation is
    used only where that bound keeps ``clearance`` [m] (the smallest distance along the two
    segments) above ``margin`` [m]; without a clearance it is not used.
    """
    if clearance is None or not math.isfinite(clearance):
        return None
    dq = np.maximum(np.abs(np.asarray(q) - np.asarray(q_prev)), np.abs(np.asarray(q_next) - np.asarray(q)))
    per_pct = 0.005 * float(dq.sum()) * reach  # [m] per % of CPTP
    room = clearance - margin
    if room <= 0 or per_pct <= 0:
        return None
    pct = min(cptp_max, math.floor(room / per_pct))
    return float(pct) if pct >= 1 else None


def load_segments(T_start, components, max_angle: float = math.radians(90.0), pieces_multi_rot: int = 20):
    """The load path of (superimposed) ``components`` (:class:`casp_twin.engines.timing.LoadComponent`
    or the same fields) as LIN segments: ``[(T_end (4, 4), velocity [m/s] or None,
    angular_velocity [rad/s] or None), ...]``.

    Segments end where a component ends (so each segment's translation and rotation take
    the same time at their test rates, and KRL's LIN keeps both), are at most ``max_angle``
    of rotation long, and a motion with more than one rotation (about different axes; KRL
    interpolates one fixed axis per LIN) is cut into at least ``pieces_multi_rot`` pieces.
    """
    from ..engines.timing import motion_poses

    comps = list(components)
    if not comps:
        raise InputError("load path: no load components")
    ends = sorted({float(c.amount / c.rate) for c in comps})
    total = ends[-1]
    n_rot = sum(1 for c in comps if c.angular)
    out = []
    t0 = 0.0
    for t1 in ends:
        if t1 <= t0 + 1e-12:
            continue
        active = [c for c in comps if c.amount / c.rate > t0 + 1e-12]
        ang = sum(c.rate for c in active if c.angular) * (t1 - t0)
        n = max(1, int(math.ceil(ang / max_angle - 1e-9)))
        if n_rot > 1:
            n = max(n, int(math.ceil(pieces_multi_rot * (t1 - t0) / total - 1e-9)))
        lin = sum((c.rate * np.asarray(c.axis, dtype=float) for c in active if not c.angular), np.zeros(3))
        rot = sum((c.rate * np.asarray(c.axis, dtype=float) for c in active if c.angular), np.zeros(3))
        v = float(np.linalg.norm(lin)) or None
        w = float(np.linalg.norm(rot)) or None
        taus = t0 + (t1 - t0) * np.arange(1, n + 1) / n
        for T in motion_poses(T_start, comps, taus):
            out.append((T, v, w))
        t0 = t1
    return out


def _segment_approx(T_a, T_b, T_c, fraction: float = 0.25):
    """C_DIS [mm] (or C_ORI [deg] for a pure rotation) at ``T_b`` between two LIN segments:
    ``fraction`` of the shorter segment (KRL limits approximation to half a segment)."""
    d = min(float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), float(np.linalg.norm(T_c[:3, 3] - T_b[:3, 3])))
    if d > 1e-6:
        return "C_DIS", round(1000.0 * fraction * d, 3)
    a = min(_rot_angle_deg(T_a, T_b), _rot_angle_deg(T_b, T_c))
    return ("C_ORI", round(fraction * a, 3)) if a > 1e-6 else (None, None)


class _Builder:
    """Collects the steps of a program; ``T_base_robroot`` maps base-frame poses from the
    robot's base into the program's base."""

    def __init__(self, T_base_robroot, ptp_speed: float, reach: float, margin: float, clearance: dict | None):
        self.steps = []
        self.T = np.asarray(T_base_robroot, dtype=float)
        self.ptp_speed = ptp_speed
        self.reach = reach
        self.margin = margin
        self.clearance = clearance or {}
        self.jaw = None  # last commanded jaw state
        self.ref = None  # (4, 4) TCP pose in the base where the first Cartesian move starts

    def reference(self, T_robot) -> None:
        if self.ref is None:
            self.ref = self.T @ np.asarray(T_robot, dtype=float)

    def ptp_path(self, phase: str, Q, skip_first: bool) -> None:
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        seg = self.clearance.get(phase)
        seg = None if seg is None else np.asarray(seg, dtype=float)
        if seg is not None and seg.shape != (max(Q.shape[0] - 1, 0),):
            raise InputError(f"{phase}: clearance must have one value per segment ({Q.shape[0] - 1}), got {list(seg.shape)}")
        for k in range(1 if skip_first else 0, Q.shape[0]):
            approx = val = None
            if 0 < k < Q.shape[0] - 1 and seg is not None:
                val = ptp_approximation(Q[k - 1], Q[k], Q[k + 1], float(min(seg[k - 1], seg[k])), self.margin, self.reach)
                approx = "C_PTP" if val is not None else None
            cm = "home" if (phase in ("approach", "wait") and k == 0) else ""
            self.steps.append(KrlMove("PTP", Q[k], phase, speed=self.ptp_speed, approx=approx, approx_value=val, comment=cm))

    def lin(self, phase: str, T_robot, speed: float, comment: str = "") -> None:
        self.steps.append(KrlMove("LIN", self.T @ np.asarray(T_robot, dtype=float), phase, speed=speed, comment=comment))

    def jaw_cmd(self, phase: str, close: bool, dwell: float | None = None) -> None:
        on, off = ("JAW_CLOSE", "JAW_OPEN") if close else ("JAW_OPEN", "JAW_CLOSE")
        what = "close" if close else "open"
        # WAIT SEC 0 stops the advance run: the jaw acts when the robot stands at the point,
        # not when the advance pointer (up to $ADVANCE motions ahead) reaches the output
        self.steps += [KrlWait(phase, seconds=0.0, comment="advance-run stop: the robot is at the point"),
                       KrlSignal(off, False, phase), KrlSignal(on, True, phase, f"{what} the upper jaw"),
                       KrlWait(phase, signal="JAW_IS_CLOSED" if close else "JAW_IS_OPEN", comment=f"jaw reported {what + ('d' if close else '')}")]
        if dwell:
            self.steps.append(KrlWait(phase, seconds=round(float(dwell), 3), comment="dwell as in the dry run"))
        self.jaw = close

    def load(self, phase: str, T_start_robot, segments, halt_message: str, events=None) -> None:
        self.steps += [KrlWait(phase, seconds=0.0, comment="advance-run stop: the message when the robot stands"),
                       KrlHalt(phase, halt_message)]
        if events is not None:  # two robots: the synchronised start after the operator's START
            events()
        P = [self.T @ np.asarray(T_start_robot, dtype=float)] + [self.T @ np.asarray(s[0], dtype=float) for s in segments]
        for i, (_, v, w) in enumerate(segments):
            approx = val = None
            if i < len(segments) - 1:
                approx, val = _segment_approx(P[i], P[i + 1], P[i + 2])
            self.steps.append(KrlMove("LIN", P[i + 1], phase, speed=v, angular_speed=w, approx=approx, approx_value=val))


def _cruise_speed(robot, ph) -> float | None:
    """The largest TCP speed [m/s] of a sampled phase (its cruise speed), or None."""
    t = np.asarray(getattr(ph, "t", ()), dtype=float)
    q = np.atleast_2d(np.asarray(ph.q, dtype=float))
    if t.size < 2 or q.shape[0] != t.size:
        return None
    p = robot.fk(q, check=False)[:, :3, 3]
    dt = np.diff(t)
    ok = dt > 0
    if not ok.any():
        return None
    v = float((np.linalg.norm(np.diff(p, axis=0), axis=1)[ok] / dt[ok]).max())
    return round(v, 6) if v > 0 else None


def monitoring_lines(motion) -> list[str]:
    """The force/torque monitoring and termination the cell must run, as text, from a
    :class:`casp_twin.models.motion.Motion`'s termination criteria (sets: AND inside, OR across)."""

    def one(c) -> str:
        if c.type == "force":
            return f"force {c.component} reaches {c.value / 1e3:g} kN"
        if c.type == "torque":
            return f"torque {c.component} reaches {c.value / 1e3:g} kN*m"
        if c.type == "distance":
            return f"travel reaches {1000 * c.value:g} mm"
        if c.type == "angle":
            return f"rotation reaches {math.degrees(c.value):g} deg"
        if c.type == "time":
            return f"test time reaches {c.value:g} s"
        if c.type == "fracture":
            after = f" after exceeding {c.min_force / 1e3:g} kN" if c.min_force else ""
            return f"fracture: the force drops by {100 * c.force_drop_ratio:g} % within {c.window:g} s{after}"
        return c.type

    out = []
    for i, lp in enumerate(motion.load_paths):
        w = np.asarray(lp.wrench, dtype=float)
        f, t = np.linalg.norm(w[:3]), np.linalg.norm(w[3:])
        nominal = ", ".join(x for x in (f"{f / 1e3:g} kN" if f else "", f"{t / 1e3:g} kN*m" if t else "") if x)
        out.append(f"load path {lp.name or i}: nominal {nominal or 'no load'} (load frame, F/T sensor); stop the test when")
        for s in lp.termination:
            out.append("  - " + " AND ".join(one(c) for c in s))
        if not lp.termination:
            out.append("  - (no termination criterion given: the cell must define one)")
    return out


def krl_program(
    robot,
    phases,
    name: str = "casp_dryrun",
    *,
    T_robroot_base=None,
    base_name: str = "robot base (ROBROOT)",
    tool: KrlTool | None = None,
    tool_no: int = DEFAULT_TOOL_NO,
    base_no: int = DEFAULT_BASE_NO,
    io: KrlIO | None = None,
    velocity_scale: float = 1.0,
    line_speed: float = DEFAULT_LINE_SPEED,
    clearance: dict | None = None,
    margin: float = 0.02,
    monitoring=(),
    header=(),
    load=None,
    events: dict | None = None,
    sync_signals=(),
) -> KrlProgram:
    """The KRL program of a dry run's phases.

    Args:
        robot: the :class:`casp_twin.models.robot.Robot` doing the test (FK, tool data).
        phases: the timed phases in order (:class:`casp_twin.engines.timing.TimedPhase`, or a
            :class:`casp_twin.engines.timing.DryRunTrajectory`: its ``phases``), named from
            ``approach``, ``insert``, ``clamp``, ``load``, ``release``, ``depart``, ``retreat``:
            approach and retreat: PTP through the joint waypoints (``waypoint_index``);
            insert, depart: one LIN to the phase's last pose at its ``velocity`` (else its
            sampled cruise speed, else ``line_speed`` [m/s]); clamp, release: close/open the jaw, wait for its input and
            dwell for the phase's duration; load: a HALT with a message, then the load path
            as LIN segments at the test speeds (``load_segments`` of its ``components``, or
            ``load`` (:class:`KrlLoad`) when given), approximated between segments.
        T_robroot_base: (4, 4) the program's base in the robot base frame [m] (None: the
            robot base); LIN targets are written in it.
        velocity_scale: PTP axis speed as a fraction of the maximum.
        clearance: phase -> (W-1,) smallest distance along each joint segment [m]; C_PTP
            approximation is used only where :func:`ptp_approximation` finds it safe.
        margin: the clearance the approximation must keep [m].
        monitoring: lines for the header (see :func:`monitoring_lines`).
        events: two-robot programs (:mod:`casp_twin.outputs.two_robot`): boundary index ``b`` ->
            steps (:class:`KrlComment`, :class:`KrlSignal`, :class:`KrlWait`,
            :class:`KrlHalt`) written at the boundary before phase ``b`` (``len(phases)``: at
            the end): inside a ``wait`` phase that ends there, else at the start of phase ``b``
            (a load phase: after its HALT, right before the load path). With events, phases
            may also be ``wait`` (the robot stands still: no motion; the events say for what;
            a wait without events at its end is a timed ``WAIT SEC``, a trailing one nothing),
            and a load phase that does not move (the robot holds its pose through the load) has
            no LIN. sync_signals: see :class:`KrlProgram`.
    """
    phases = list(getattr(phases, "phases", phases))
    names = [p.phase for p in phases]
    two = events is not None
    events = dict(events or {})
    for n in names:
        if n == "wait" and two:
            continue
        if n not in PHASE_ORDER:
            raise InputError(f"KRL export: unknown phase {n!r}; phases are {', '.join(PHASE_ORDER)}")
    if names.count("load") != 1:
        raise InputError(f"KRL export needs exactly one load phase, got {names.count('load')}")
    if not (math.isfinite(velocity_scale) and 0 < velocity_scale <= 1):
        raise InputError(f"velocity_scale must be in (0, 1], got {velocity_scale}")
    if not (math.isfinite(line_speed) and line_speed > 0):
        raise InputError(f"line_speed must be > 0 m/s, got {line_speed}")
    T_rb = np.eye(4) if T_robroot_base is None else np.asarray(T_robroot_base, dtype=float)
    b = _Builder(np.linalg.inv(T_rb), velocity_scale, _reach_bound(robot), margin, clearance)
    first_motion = next((i for i, n in enumerate(names) if n != "wait"), len(names))
    last_motion = max((i for i, n in enumerate(names) if n != "wait"), default=-1)

    def boundary(k: int, label: str) -> None:
        b.steps += [dataclasses.replace(s, phase=label) for s in events.pop(k, ())]

    for i, ph in enumerate(phases):
        q = np.atleast_2d(np.asarray(ph.q, dtype=float))
        if ph.phase == "wait" and i == 0:  # a program starts with a PTP (BCO run): to where it waits
            if "clamp" in names:
                b.jaw_cmd("wait", close=False)
            b.ptp_path("wait", q[:1], skip_first=False)
        if two and ph.phase != "load":  # a load phase takes its events after its HALT
            boundary(i, ph.phase)
        if ph.phase == "wait":
            b.steps.append(KrlComment("wait", f"the robot stands still here ({ph.duration:.3f} s in the dry run)"))
            if i + 1 not in events and i < last_motion:
                b.steps.append(KrlWait("wait", seconds=round(float(ph.duration), 3), comment="timed hold as in the dry run"))
            if i + 1 < len(phases) and names[i + 1] != "load":
                boundary(i + 1, "wait")
            continue
        if ph.phase in JOINT_PHASES:
            wi = np.asarray(getattr(ph, "waypoint_index", ()), dtype=int)
            idx = wi if wi.size >= 2 else np.array([0, q.shape[0] - 1])
            if ph.phase == "approach" and i == first_motion and i == 0 and "clamp" in names:
                b.jaw_cmd("approach", close=False)  # approach with the jaw open
            b.ptp_path(ph.phase, q[idx], skip_first=i > 0)
        elif ph.phase in LINE_PHASES:
            v = getattr(ph, "velocity", None) or _cruise_speed(robot, ph) or line_speed
            b.reference(robot.fk(q[0], check=False)[0])
            T_end = robot.fk(q[-1], check=False)[0]
            b.lin(ph.phase, T_end, float(v), comment=f"{ph.phase} along the specimen axis")
        elif ph.phase == "clamp":
            b.jaw_cmd("clamp", close=True, dwell=ph.duration)
        elif ph.phase == "release":
            b.jaw_cmd("release", close=False, dwell=ph.duration)
        else:  # load
            T0 = robot.fk(q[0], check=False)[0]
            if two and load is None and not getattr(ph, "components", None) and np.abs(q - q[0]).max() < 1e-9:
                # this robot holds its pose through the load (it resists; the other one moves)
                b.steps += [KrlWait("load", seconds=0.0, comment="advance-run stop: the message when the robot stands"),
                            KrlHalt("load", "CASP: destructive load next (this robot holds) - check F/T, jaws, area, START")]
                boundary(i, "load")
                b.steps.append(KrlComment("load", f"the robot holds this pose through the load ({ph.duration:.3f} s in the dry run)"))
                continue
            if load is not None:
                load.check()
                P = [np.asarray(T, dtype=float) for T in load.poses]
                segs = [(T, load.velocity, load.angular_velocity) for T in P[1:]]
                T0 = P[0]
            elif getattr(ph, "components", None):
                segs = load_segments(T0, ph.components)
            else:
                T1 = robot.fk(q[-1], check=False)[0]
                v = getattr(ph, "velocity", None)
                if v is None:
                    raise InputError("load phase: no components and no velocity to export")
                segs = [(T1, None, v) if getattr(ph, "angular", False) else (T1, v, None)]
            b.reference(T0)
            b.load("load", T0, segs, "CASP: destructive load path next - check F/T monitoring, jaws, area, then START",
                   events=(lambda i=i: boundary(i, "load")) if two else None)
    if two:
        boundary(len(phases), b.steps[-1].phase)
        if events:
            raise InputError(f"KRL export: events at boundaries {sorted(events)} of {len(phases)} phases")
    tool = tool or krl_tool(robot)
    ref = None if b.ref is None else tuple(float(v) for v in matrix_to_abc(b.ref[:3, :3]))
    return KrlProgram(name, robot.name, tuple(b.steps), tool, T_rb, base_name, tool_no, base_no,
                      io or KrlIO(), tuple(monitoring), tuple(header),
                      acc_cp=float(load.acceleration) if load is not None else 0.5, abc_reference=ref,
                      sync_signals=tuple(sync_signals))


# ------------------------------------------------------------------ rendering the text
def _num(v: float, nd: int = 4) -> str:
    s = f"{v:.{nd}f}"
    return "0.0" if float(s) == 0 else s


def _e6axis(q) -> str:
    d = [math.degrees(float(v)) for v in q]
    ax = ",".join(f"A{i + 1} {_num(v)}" for i, v in enumerate(d))
    return "{" + ax + ",E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0}"


def _abc_continuous(T_list, reference=None) -> list[np.ndarray]:
    """KUKA A, B, C [deg] of each pose, A and C unwrapped along the list (whole turns added
    so no angle jumps by more than 180 deg from its predecessor, the first from
    ``reference`` (A, B, C [deg]) when given; KRL takes any real angle)."""
    out, prev = [], (None if reference is None else np.asarray(reference, dtype=float))
    for T in T_list:
        abc = matrix_to_abc(np.asarray(T, dtype=float)[:3, :3]).astype(float)
        if prev is None:  # -180 and +180 are the same angle: the first point says +180
            for i in (0, 2):
                if abc[i] < -180.0 + 1e-6:
                    abc[i] += 360.0
        else:
            for i in (0, 2):
                abc[i] = prev[i] + ((abc[i] - prev[i] + 180.0) % 360.0 - 180.0)
        out.append(abc)
        prev = abc
    return out


def _frame(T, abc=None) -> str:
    T = np.asarray(T, dtype=float)
    x, y, z = (1000.0 * T[:3, 3]).tolist()
    a, b, c = (matrix_to_abc(T[:3, :3]) if abc is None else abc).tolist()
    return "{" + f"X {_num(x)},Y {_num(y)},Z {_num(z)},A {_num(a)},B {_num(b)},C {_num(c)}" + "}"


def _load_data(tool: KrlTool) -> str:
    J = tool.inertia
    return ("{M " + _num(tool.mass, 3) + ",CM " + _frame(tool.T_flange_cm)
            + ",J {X " + _num(J[0], 4) + ",Y " + _num(J[1], 4) + ",Z " + _num(J[2], 4) + "}}")


_PHASE_TEXT = {
    "approach": "approach: PTP through the planned joint waypoints (collision-checked in the dry run)",
    "insert": "insert: LIN along the specimen axis into the open jaw",
    "clamp": "clamp: close the upper jaw on the specimen",
    "load": "load: the destructive test path at the test speed, without stopping",
    "release": "release: open the upper jaw",
    "depart": "depart: LIN back along the specimen axis",
    "retreat": "retreat: PTP through the planned joint waypoints",
    "wait": "wait: no motion; the robot waits for the other robot (synchronisation below)",
}


def render_krl(prog: KrlProgram) -> tuple[str, str]:
    """The text of ``NAME.src`` and ``NAME.dat`` (LF line ends; :func:`write_krl_program`
    writes CRLF). Structure: docs/dryrun.md, "The KRL program"."""
    t, n = prog.tool, prog.name
    frames = [s for s in prog.steps if isinstance(s, KrlMove) and s.kind != "PTP"]
    abc = _abc_continuous([s.target for s in frames], prog.abc_reference)
    abc_of = {id(s): a for s, a in zip(frames, abc, strict=True)}
    sig = prog.io.signals()
    used = [k for k in sig if any(getattr(s, "signal", None) == k for s in prog.steps)]
    sig = prog.signals()
    info = [
        "=====================================================================",
        "CASP DRY-RUN EXPORT - FOR REVIEW ONLY, NOT RELEASED FOR PRODUCTION",
        "Generated by casp-twin from a simulated dry run. A robot programmer must",
        "check tool, load, base, every position, the speeds, the I/O and the cell",
        "(collision zones, second robot) before this runs on a robot; run it first",
        "in T1 at reduced override.",
        f"Robot: {prog.robot}. Tool: TOOL_DATA[{prog.tool_no}] + LOAD_DATA[{prog.tool_no}] ({t.name});",
        f"base: BASE_DATA[{prog.base_no}] = {prog.base_name}.",
        "BASE_DATA assumes $WORLD = $ROBROOT; replace it by the measured base if not.",
        "Cartesian points in mm and deg (KUKA A, B, C), axis points in deg.",
        "Axis and path accelerations: BAS (#INITMOV) defaults and $ACC.CP below;",
        "the dry run's timing assumed each axis at full speed in 0.5 s (ASSUMPTION).",
        "=====================================================================",
    ]
    mon = ["FORCE/TORQUE MONITORING THE CELL MUST RUN (not in this program):",
           *(prog.monitoring or ["(no termination criteria given: define them before the test)"]),
           "The program moves the load path at the test speed; it does not read the",
           "F/T sensor. The cell's monitoring must stop the robot on these criteria."]
    src = ["&ACCESS RVP", "&REL 1", f"DEF {n}( )"]
    src += [f"  ; {line}" if line else "  ;" for line in info + [""] + mon + [""] + list(prog.header)]
    if used:  # only what the program uses is declared
        src += ["", "  ;FOLD DECLARATIONS"]
        for k in used:
            kind, num, what = sig[k]
            src.append(f"  SIGNAL {k} {kind}[{num}]  ; {what}; CELL TO FILL IN: {num} is a default, not this cell's number")
        src.append("  ;ENDFOLD (DECLARATIONS)")
    src += ["", "  ;FOLD INI",
            "    ;FOLD BASISTECH INI",
            "      GLOBAL INTERRUPT DECL 3 WHEN $STOPMESS==TRUE DO IR_STOPM ( )",
            "      INTERRUPT ON 3",
            "      BAS (#INITMOV,0 )",
            "    ;ENDFOLD (BASISTECH INI)",
            "    ;FOLD USER INI",
            f"      ; writes tool {prog.tool_no} and base {prog.base_no} of $config.dat: pick numbers free on this controller",
            f"      TOOL_DATA[{prog.tool_no}] = TOOL_CASP",
            f"      LOAD_DATA[{prog.tool_no}] = LOAD_CASP",
            f"      BASE_DATA[{prog.base_no}] = BASE_CASP",
            "    ;ENDFOLD (USER INI)",
            "  ;ENDFOLD (INI)", "",
            f"  BAS (#TOOL,{prog.tool_no} )  ; $TOOL = TOOL_DATA[{prog.tool_no}], $LOAD = LOAD_DATA[{prog.tool_no}]",
            f"  BAS (#BASE,{prog.base_no} )  ; $BASE = BASE_DATA[{prog.base_no}]",
            "  $ACC.CP = " + _num(prog.acc_cp, 4)]
    names: list[tuple[str, str]] = []  # (point name, .dat declaration)
    halts: list[str] = []  # the HALT messages, in order
    counters: dict[str, int] = {}
    cur = {"axis": None, "cp": None, "ori": None, "cptp": None, "cdis": None, "cori": None}
    phase = None
    last_load = max((i for i, s in enumerate(prog.steps) if isinstance(s, KrlMove) and s.phase == "load"), default=-1)
    prefix = {"approach": "XAP", "insert": "XIN", "load": "XLOAD", "depart": "XDP", "retreat": "XRT", "wait": "XWT"}
    for i_step, s in enumerate(prog.steps):
        if s.phase != phase:
            if phase is not None:
                src += [f"  ;ENDFOLD ({phase.upper()})"]
            phase = s.phase
            src += ["", f"  ;FOLD {phase.upper()}", f"    ; {_PHASE_TEXT.get(phase, phase)}"]
            if phase == "load":
                src.append("    $ORI_TYPE = #VAR")
        if isinstance(s, KrlSignal):
            src.append(f"    {s.signal} = {'TRUE' if s.value else 'FALSE'}" + (f"  ; {s.comment}" if s.comment else ""))
        elif isinstance(s, KrlComment):
            src.append(f"    ; {s.text}")
        elif isinstance(s, KrlWait):
            if s.signal is not None:
                src.append(f"    WAIT FOR {'' if s.value else 'NOT '}{s.signal}" + (f"  ; {s.comment}" if s.comment else ""))
            else:
                src.append(f"    WAIT SEC {_num(s.seconds, 3)}" + (f"  ; {s.comment}" if s.comment else ""))
        elif isinstance(s, KrlHalt):
            # an acknowledgement message (Set_KrlMsg, KSS 8 user messages), then HALT
            halts.append(s.message.replace('"', "'").replace(";", ",")[:80])  # no quote, no comment start
            k = len(halts)
            src += [f"    ; {halts[-1]}",
                    f"    CASP_MSG_H{k} = Set_KrlMsg(#QUIT, CASP_MSG{k}, CASP_PAR{k}[], CASP_OPT)  ; message to acknowledge",
                    "    HALT"]
        else:
            pre = prefix.get(s.phase, "XP")
            counters[pre] = counters.get(pre, 0) + 1
            pname = "XLOAD_END" if i_step == last_load else f"{pre}{counters[pre]}"
            if s.kind == "PTP":
                names.append((pname, f"DECL E6AXIS {pname}={_e6axis(s.target)}"))
                if s.speed is not None:
                    pct = max(1, int(round(100.0 * s.speed)))
                    if pct != cur["axis"]:
                        src += [f"    $VEL_AXIS[{i}] = {pct}" for i in range(1, 7)]
                        cur["axis"] = pct
            else:
                names.append((pname, f"DECL FRAME {pname}={_frame(s.target, abc_of[id(s)])}"))
                if s.kind == "CIRC":
                    names.append((pname + "_AUX", f"DECL FRAME {pname}_AUX={_frame(s.aux)}"))
                if s.speed is not None and s.speed != cur["cp"]:
                    src += [f"    ; TCP speed {s.speed * 60000:.6g} mm/min = {s.speed:.6g} m/s", f"    $VEL.CP = {_num(s.speed, 10)}"]
                    cur["cp"] = s.speed
                if s.angular_speed is not None and s.angular_speed != cur["ori"]:
                    d = math.degrees(s.angular_speed)
                    src += [f"    ; orientation speed {d * 60:.6g} deg/min = {d:.6g} deg/s",
                            f"    $VEL.ORI1 = {_num(d, 8)}", f"    $VEL.ORI2 = {_num(d, 8)}"]
                    cur["ori"] = s.angular_speed
            suffix = ""
            if s.approx is not None:
                key = {"C_PTP": "cptp", "C_DIS": "cdis", "C_ORI": "cori"}[s.approx]
                val = int(s.approx_value) if s.approx == "C_PTP" else s.approx_value
                if cur[key] != val:
                    src.append(f"    $APO.{key.upper()} = {val if s.approx == 'C_PTP' else _num(val, 3)}")
                    cur[key] = val
                suffix = " " + s.approx
            target = f"{pname}_AUX, {pname}" if s.kind == "CIRC" else pname
            src.append(f"    {s.kind} {target}{suffix}" + (f"  ; {s.comment}" if s.comment else ""))
    src += [f"  ;ENDFOLD ({phase.upper()})", "END", ""]

    dat = ["&ACCESS RVP", "&REL 1", f"DEFDAT {n}"]
    dat += [f"  ; {line}" if line else "  ;" for line in info]
    dat += [f"  ; tool {t.name}: " + "; ".join(t.source)] if t.source else []
    if prog.sync_signals:
        dat += ["  ; synchronisation signals (the cell's cooperation package or PLC wires each robot's",
                "  ; output to the other robot's input of the same name stem)"]
        dat += [f"  SIGNAL {k} {kind}[{num}]  ; {what}; CELL TO FILL IN: {num} is a default, not this cell's number"
                for k, kind, num, what in prog.sync_signals]
    dat += [f"  DECL FRAME TOOL_CASP={_frame(t.T_flange_tcp)}",
            f"  DECL LOAD LOAD_CASP={_load_data(t)}",
            f"  DECL FRAME BASE_CASP={_frame(prog.T_robroot_base)}"]
    dat += [f"  {d}" for _, d in names]
    for k, msg in enumerate(halts, start=1):
        dat += [f'  DECL KrlMsg_T CASP_MSG{k}={{Modul[] "CASP",Nr {k},Msg_Txt[] "{msg}"}}',
                f"  DECL KrlMsgPar_T CASP_PAR{k}[3]",
                *[f"  CASP_PAR{k}[{i}]={{Par_Type #EMPTY}}" for i in (1, 2, 3)],
                f"  DECL INT CASP_MSG_H{k}=0"]
    if halts:
        dat.append("  DECL KrlMsgOpt_T CASP_OPT={VL_Stop TRUE,Clear_P_Reset TRUE,Log_To_DB FALSE}")
    dat += ["ENDDAT", ""]
    return "\n".join(src), "\n".join(dat)


def write_krl_program(out_dir, prog: KrlProgram):
    """Write ``NAME.src`` and ``NAME.dat`` (CRLF, as on the controller); returns both paths."""
    src, dat = render_krl(prog)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src_path, dat_path = out / f"{prog.name}.src", out / f"{prog.name}.dat"
    atomic_write_text(src_path, src, newline="\r\n")
    atomic_write_text(dat_path, dat, newline="\r\n")
    return src_path, dat_path


def write_krl(
    out_dir,
    name: str,
    robot,
    approach,
    load: KrlLoad,
    retreat,
    header: list[str] | None = None,
    velocity_scale: float = 1.0,
    **program_kw,
):
    """Write ``NAME.src`` and ``NAME.dat`` for an approach -> load -> retreat procedure (no
    jaw phases); returns both paths. For a dry run's phases use :func:`krl_program` and
    :func:`write_krl_program`.

    Args:
        name: KRL program name (letter or _, then letters, digits, _; at most 24 characters).
        approach, retreat: (K, 6) joint waypoints [rad]; approach ends at the load start,
            retreat starts at the load end.
        load: the load path (:class:`KrlLoad`).
        header: extra comment lines (placement, margins) for the reviewer.
        velocity_scale: axis speed in PTP moves, as a fraction of the maximum ($VEL_AXIS [%]).
        program_kw: further :func:`krl_program` keywords (``T_robroot_base``, ``tool_no``,
            ``base_no``, ``monitoring``, ...).
    """
    if not _KRL_NAME.match(name or ""):
        raise InputError(
            f"KRL program name must start with a letter or _ and have at most 24 letters, digits or _, got {name!r}"
        )
    A = np.atleast_2d(np.asarray(approach, dtype=float))
    R = np.atleast_2d(np.asarray(retreat, dtype=float))
    for what, P in (("approach", A), ("retreat", R)):
        if P.ndim != 2 or P.shape[1] != 6 or P.shape[0] < 1:
            raise InputError(f"{what} waypoints must have shape (K, 6), got {list(P.shape)}")
    load.check()

    class _Ph:  # the minimal phase interface krl_program reads
        def __init__(self, phase, q):
            self.phase, self.q = phase, q
            self.waypoint_index = np.arange(q.shape[0])
            self.duration = 0.0

    q_load = np.array([A[-1], R[0]])
    phases = [_Ph("approach", A), _Ph("load", q_load), _Ph("retreat", R)]
    prog = krl_program(robot, phases, name, velocity_scale=velocity_scale, header=header or (), load=load, **program_kw)
    return write_krl_program(out_dir, prog)


_E6AXIS_RE = re.compile(r"DECL\s+E6AXIS\s+(\w+)\s*=\s*\{([^}]*)\}", re.I)
_FRAME_RE = re.compile(r"DECL\s+FRAME\s+(\w+)\s*=\s*\{([^}]*)\}", re.I)


def parse_krl_dat(path) -> dict:
    """Read the ``E6AXIS`` and ``FRAME`` declarations of a .dat back: name -> {component: value}."""
    text = Path(path).read_text()
    out = {}
    for rx in (_E6AXIS_RE, _FRAME_RE):
        for m in rx.finditer(text):
            comps = {}
            for part in m.group(2).split(","):
                k, v = part.strip().split()
                comps[k.upper()] = float(v)
            out[m.group(1)] = comps
    return out
