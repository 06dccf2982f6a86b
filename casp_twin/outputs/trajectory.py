"""Trajectory files of a dry run, one pair per robot of the set-up, all on one clock.

* CSV: one row per exported sample, header with units ``t_s,phase,q1_rad,...,q6_rad,x_m,y_m,z_m,
  a_deg,b_deg,c_deg``: time [s], phase (:data:`casp_twin.engines.timing.PHASES`), joints [rad], TCP
  position [m] and KUKA A, B, C [deg] in the robot's base frame. A, B, C are *unwrapped*: the
  triple at each sample is the one of the two equivalent KUKA triples (B in [-90, 90], or
  A + 180, 180 - B, C + 180) that continues the previous sample, and whole turns are added so no
  angle jumps by 360 deg; so A, B, C may leave [-180, 180] (the rotation is the same).
* Decimation: every phase is written at the timing period (12 ms) except the load phase, which
  is written every ``load_period`` seconds (a whole multiple of the period; default
  :data:`LOAD_EXPORT_PERIOD`) plus its last sample; ``load_period=None`` writes every sample.
  With several robots every file holds the same rows (:func:`common_rows`): row ``k`` of one
  robot's file and row ``k`` of another's are the same instant.
* JSON: the same samples as column arrays plus the metadata (robot, period, phase spans with
  their sample counts, jaw state, and for Cartesian phases their start/end TCP poses and speed).
* Names (:func:`write_trajectories`): ``trajectory.csv/.json`` for a set-up of one robot,
  ``trajectory_robot_1.csv/.json``, ``trajectory_robot_2.csv/.json``, ... for several
  (:func:`casp_twin.outputs.files.robot_file`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..models.poses import matrix_to_abc, pose_dict
from .files import atomic_open, atomic_write_text, robot_file
from .text import csv_field

CSV_COLUMNS = ("t_s", "phase", "q1_rad", "q2_rad", "q3_rad", "q4_rad", "q5_rad", "q6_rad",
               "x_m", "y_m", "z_m", "a_deg", "b_deg", "c_deg")
#: the header before units were added (still read back)
CSV_COLUMNS_V1 = ("t", "phase", "q1", "q2", "q3", "q4", "q5", "q6", "x", "y", "z", "a", "b", "c")
#: default export period of the load phase [s]: 10 KUKA interpolation cycles; a 20-minute
#: test writes about 10,000 load rows (about 1.6 MB of CSV) instead of 100,000
LOAD_EXPORT_PERIOD = 0.12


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
            row = "%.3f," + csv_field(ph[a]).replace("%", "%%") + "," + num + "\n"  # a label is user text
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



def common_rows(trajs: dict, load_period: float | None) -> np.ndarray:
    """Indices (M,) of the samples every robot's trajectory file holds: the union of each robot's
    :func:`export_rows` (every sample except the decimated load phase), so the files' rows line
    up in time (one robot: its :func:`export_rows`)."""
    rows = [export_rows(tr, load_period) for tr in trajs.values()]
    return rows[0] if len(rows) == 1 else np.unique(np.concatenate(rows))


class _JawPhase:
    """A phase with its jaw state from the procedure (a ``wait`` is ``closed`` between the robot's
    clamp and its release: it holds the part), everything else from the phase itself."""

    def __init__(self, ph, jaw: str):
        self._ph, self.jaw = ph, jaw

    def __getattr__(self, k):
        return getattr(self._ph, k)


def with_jaw(traj):
    """``traj`` with each phase's jaw state as the robot's jaw really is (closed from its clamp
    to its release), for the trajectory JSON."""
    closed, phases = False, []
    for ph in traj.phases:
        if ph.phase == "clamp":
            closed = True
        elif ph.phase == "release":
            closed = False
        phases.append(_JawPhase(ph, "closed" if closed else "open"))
    return dataclasses.replace(traj, phases=phases)


def write_trajectories(out_dir, robots: dict, plan, trajs: dict, meta: dict, load_period: float | None = LOAD_EXPORT_PERIOD,
                       rows=None) -> dict[str, Path]:
    """Every robot's trajectory CSV and JSON (module doc) into ``out_dir``; returns file name -> path.

    Args:
        robots: robot name -> :class:`casp_twin.models.robot.Robot` (FK of each robot's TCP).
        plan: the :class:`casp_twin.models.setup.SetupPlan` (its robots, in order, name the files).
        trajs: robot name -> :class:`casp_twin.engines.timing.DryRunTrajectory`, on one clock.
        meta: robot name -> the JSON file's ``meta`` (None: none).
        rows: the sample indices to write (default :func:`common_rows` with ``load_period``).
    """
    out = Path(out_dir)
    names = list(plan.robots)
    if rows is None:
        rows = common_rows({n: trajs[n] for n in names}, load_period)
    files: dict[str, Path] = {}
    for i, n in enumerate(names):
        csv_name, json_name = robot_file("trajectory", len(names), i, ".csv"), robot_file("trajectory", len(names), i, ".json")
        files[csv_name] = write_trajectory_csv(out / csv_name, robots[n], trajs[n], rows=rows)
        files[json_name] = write_trajectory_json(out / json_name, robots[n], with_jaw(trajs[n]), meta=meta.get(n), rows=rows)
    return files
