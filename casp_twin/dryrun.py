"""The full-cell dry run (``casp dryrun``): placement, heatmap, the grip as a procedure,
collision-aware approach and retreat, timing, exports, 3-D preview and a go/no-go report.

Steps (each reported through ``progress``):

1. placement (:func:`casp_twin.placement.search.place`, or a ``placement.json`` of ``casp place``):
   robot, start pose, branch, capacity margins; the fixture point on the field's slot grid by
   default;
2. the collision world (:mod:`casp_twin.procedure.fixture_world`): the cell, the other robots parked at
   their home configurations, the fixture, the specimen (from the fixture top into the upper
   jaw) and the upper jaw's open/closed geometry (:class:`casp_twin.procedure.fixture_world.JawModel`);
3. the grip as the lab runs it, phase by phase (:data:`casp_twin.engines.timing.PHASES`):
   ``approach`` home -> the pre-position on the specimen's axis (joint space, planned with the
   specimen and the fixture as obstacles, jaw open; the jaw's mouth ``clear_distance`` beyond
   the specimen's end), ``insert`` (a straight TCP line along the axis at ``insert_speed`` to
   the clamping pose: the open jaw may pass around the specimen only inside its opening),
   ``clamp`` (the jaw closes: a dwell of ``clamp_s``), ``load`` (the load path at the test
   velocity), ``release`` (the jaw opens: a dwell of ``release_s``), ``depart`` (the straight
   line back out along the axis) and ``retreat`` -> home (joint space, planned);
4. timing (:mod:`casp_twin.engines.timing`) and its checks: joint limits, TCP speed within 1 %;
5. clearances along every phase (densified to at most 1 deg per joint between checks);
6. exports: ``placement.json``, ``trajectory.csv``, ``trajectory.json`` (the load phase
   decimated to ``export_period``), ``NAME.src`` / ``NAME.dat`` (KRL), ``preview.html``,
   ``heatmap.png``, ``setup.png`` / ``setup.pdf`` (the set-up sheet), ``report.md``.

The run is ``ok`` (GO) only when the placement is feasible, every phase is collision-free and
every timing check holds; otherwise ``reason`` says why (NO-GO; the CLI exits 1).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InfeasibleError, InputError
from .models.poses import matrix_to_abc, pose_dict
from .outputs.files import atomic_write_text, dumps_strict, md_escape
from .procedure.fixture_world import SPECIMEN_DIAMETER  # noqa: F401 (re-exported: the dry run's default diameter)

DEFAULT_PROGRAM = "casp_dryrun"
OUTPUT_FILES = ("placement.json", "trajectory.csv", "trajectory.json", "preview.html", "heatmap.png", "report.md",
                "setup.png", "setup.pdf")
#: ASSUMPTION (no cell data published): a hydraulic wedge grip closes and builds its clamping
#: force in about 2 s; opening takes about 1 s
CLAMP_S = 2.0
RELEASE_S = 1.0
#: the pre-position: the jaw's mouth this far beyond the specimen's end along its axis [m]
CLEAR_DISTANCE = 0.10
#: the insertion and departure speed along the specimen's axis [m/s]
INSERT_SPEED = 0.10
#: README Limitations: the titan's capacities are estimates, +-10 % until a lab calibrates them
CAPACITY_UNCERTAINTY = 0.10


@dataclass
class DryRunOptions:
    """Settings of a dry run.

    Attributes:
        seed: planner seed (same seed, same paths). time_limit: per planning query [s].
        planner: OMPL planner name. margin: collision clearance [m].
        velocity_scale: fraction of the datasheet joint speeds for approach and retreat.
        period: timing period [s] (KUKA's 12 ms). heatmap_step: grid step of the heatmap [m].
        robot: restrict the placement to this robot (None: any robot of the cell).
        program: KRL program name. load_preview_s: preview seconds for the load phase.
        force: write into a non-empty directory that no dry run wrote (only the dry run's own
            files are replaced).
        safety: required capacity margin (the robot's capacity over the required wrench) at
            every load-path step, as ``casp place --safety`` (default 1.0).
        prefer: rank placements by distance to this (x, y) [m, cell frame] (None: by margin).
        snap: fixture point on the field's slot crossings (``--no-snap``: anywhere).
        placement_file: a ``placement.json`` of ``casp place --json`` to use instead of
            searching (its start pose and branch are re-verified for this motion).
        clear_distance: the pre-position's clearance along the axis [m].
        insert_speed: TCP speed of the insertion and the departure [m/s].
        clamp_s, release_s: the jaw's closing and opening dwell [s].
        export_period: load-phase period of the trajectory files [s] (None: every sample).
        krl_tool_no, krl_base_no, krl_io: the KRL program's tool/base numbers and jaw I/O
            (:class:`casp_twin.outputs.export.KrlIO` order: close out, open out, closed in, open in).
        krl_sync_io: two-robot programs (:mod:`casp_twin.outputs.two_robot`): the first ``$OUT`` and
            the first ``$IN`` number of the synchronisation signals (one of each per sync point,
            consecutive, in the order of the sync points).
    """

    seed: int = 0
    time_limit: float = 5.0
    planner: str = "RRTConnect"
    margin: float = 0.02
    velocity_scale: float = 1.0
    period: float = 0.012
    heatmap_step: float = 0.02
    robot: str | None = None
    program: str = DEFAULT_PROGRAM
    load_preview_s: float = 6.0
    force: bool = False
    safety: float = 1.0
    prefer: tuple | None = None
    snap: bool = True
    placement_file: str | None = None
    clear_distance: float = CLEAR_DISTANCE
    insert_speed: float = INSERT_SPEED
    clamp_s: float = CLAMP_S
    release_s: float = RELEASE_S
    export_period: float | None = 0.12
    krl_tool_no: int = 16  # TOOL_DATA/LOAD_DATA index the KRL program writes and selects
    krl_base_no: int = 32  # BASE_DATA index
    krl_io: tuple = (17, 18, 17, 18)  # jaw $OUT close, open; $IN closed, open (defaults, not the cell's numbers)
    krl_sync_io: tuple = (101, 101)  # two-robot programs: first sync $OUT, first sync $IN, one each per sync point (defaults, not the cell's)
    concurrent_approach: bool = False  # two robots: let robot_2 approach while robot_1 still moves (timing study only, see docs/two-robot.md)
    simulate: bool = True  # the PyBullet physics replay (casp_twin.sim) after the exports
    sim: object = None  # casp_twin.sim.SimOptions (None: defaults)

    def __post_init__(self):
        for name, gt0 in (("clear_distance", False), ("insert_speed", True), ("clamp_s", True), ("release_s", True), ("safety", True)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and (v > 0 if gt0 else v >= 0)):
                raise InputError(f"dry run option {name} must be a finite number {'>' if gt0 else '>='} 0, got {v!r}")
        if self.export_period is not None and not (math.isfinite(self.export_period) and self.export_period >= self.period):
            raise InputError(f"dry run option export_period must be >= the {self.period:g} s timing period (or None: every sample), got {self.export_period!r}")


@dataclass
class DryRunResult:
    """What a dry run produced: ``ok``, ``reason`` (why not), ``numbers`` (the report's
    values, JSON-ready), ``files`` (name -> path) and the intermediate objects."""

    ok: bool
    reason: str
    out_dir: Path
    numbers: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)
    placement: object = None
    trajectory: object = None
    meta: dict | None = None  # the ``meta`` block of trajectory.json


def _say(progress, msg: str) -> None:
    if progress is not None:
        progress(msg)


def _deg(q) -> list[float]:
    return [round(math.degrees(float(v)), 4) for v in q]


def densify(path, max_step: float = math.radians(1.0)) -> np.ndarray:
    """Joint path (K, 6) with points inserted so no joint moves more than ``max_step`` [rad]."""
    P = np.asarray(path, dtype=float)
    out = [P[:1]]
    for a, b in zip(P[:-1], P[1:], strict=True):
        n = max(1, int(math.ceil(np.abs(b - a).max() / max_step)))
        s = np.arange(1, n + 1) / n
        out.append(a + s[:, None] * (b - a))
    return np.concatenate(out)


def segment_clearances(world, name: str, path, max_step: float = math.radians(1.0)) -> list[float] | None:
    """Smallest distance [m] along each joint segment of ``path (W, 6)`` (densified), for the
    KRL export's C_PTP decision; None when the path has no intermediate waypoint."""
    P = np.asarray(path, dtype=float)
    if P.shape[0] < 3:
        return None
    return [min(world.check(name, q).min_distance for q in densify(P[k : k + 2], max_step)) for k in range(P.shape[0] - 1)]


def _clearance(world, name: str, Q, objects: dict | None = None, n_objects: int = 60) -> dict:
    """Every configuration of ``Q`` checked against the world's clearance (self pairs included;
    the fast yes/no path, the full report only where it fails), and the closest approaches.

    ``violations``: up to 5 ``(index, pairs)`` closer than the margin; ``per_object_m``: the
    smallest distance from the moving robot to each other body of ``objects`` (name -> links
    to leave out, e.g. the jaw while it holds the specimen), measured on ``n_objects``
    configurations spread over ``Q`` (``per_object_link``: the robot's link there);
    ``min_distance_m`` / ``closest``: the smallest of those and its pair."""
    bad = []
    Q = np.asarray(Q, dtype=float).reshape(-1, 6)
    for k in np.flatnonzero(~world.valid_many(name, Q)):  # one batched pass
        k = int(k)
        rep = world.check(name, Q[k])
        if not rep.ok and len(bad) < 5:
            bad.append((k, rep.pairs[:3]))
    per, per_link = {}, {}
    idx = np.zeros(0, dtype=int)
    if objects:
        idx = np.unique(np.round(np.linspace(0, len(Q) - 1, min(n_objects, len(Q)))).astype(int))
        best = {obj: (math.inf, None) for obj in objects}
        for k in idx:  # the fast path: bounds first, FCL only below the best so far
            for obj, (v, lk) in world.object_distances(name, objects, Q[k]).items():
                if v < best[obj][0]:
                    best[obj] = (v, lk)
        for obj, (m, where) in best.items():
            per[obj] = m if math.isfinite(m) else None
            per_link[obj] = where
    best = min(((v, o) for o, v in per.items() if v is not None), default=(None, None))
    return {"min_distance_m": best[0], "closest": [per_link[best[1]], best[1]] if best[1] else None,
            "violations": bad, "checks": len(Q), "per_object_m": per, "per_object_link": per_link,
            "per_object_samples": int(idx.size)}


def _component(required) -> str:
    w = np.asarray(required, dtype=float)
    f, t = w[:3], w[3:]
    if np.abs(f).max() > 0:
        i = int(np.argmax(np.abs(f)))
        return f"f{'xyz'[i]}{'+' if f[i] > 0 else '-'}"
    i = int(np.argmax(np.abs(t)))
    return f"t{'abc'[i]}{'+' if t[i] >= 0 else '-'}"


def write_heatmap(path, robot, cand, cell, step: float = 0.02) -> dict:
    """The capacity slice at the start height and orientation (the placement's branch, the
    dominant component of the required wrench) with the start point marked."""
    from .forcemap.heatmap import render_heatmap
    from .forcemap.slices import compute_slice

    comp = _component(cand.path[0].required) if cand.path else "fz+"
    abc = tuple(float(v) for v in matrix_to_abc(cand.T_base_start[:3, :3]))
    sl = compute_slice(robot, cand.z, abc, comp, step=step, branches=(cand.branch,), cell=cell, robot_name=cand.robot)
    x, y = (float(v) for v in cand.T_base_start[:2, 3])
    render_heatmap(sl, robot, path, cell=cell, robot_name=cand.robot, marks=[(x, y, f"start ({x:.2f}, {y:.2f}) m")])
    iy = int(np.argmin(np.abs(sl.y - y)))
    ix = int(np.argmin(np.abs(sl.x - x)))
    return {"component": comp, "step_m": step, "branch": cand.branch, "value_at_start": float(sl.value[iy, ix]), "peak": sl.peak()[0]}


def _scene(cell, cand, motion, robots, fixture, specimen, tcp_line_cell) -> dict:
    lp0 = motion.load_paths[0]
    R = np.asarray(lp0.R_load)
    w = R @ np.asarray(lp0.wrench[:3], dtype=float)
    R_cb = cell.T_cell_base(cand.robot)[:3, :3]
    f_cell = R_cb @ w
    fn = float(np.linalg.norm(f_cell))
    tn = float(np.linalg.norm(R_cb @ (R @ np.asarray(lp0.wrench[3:], dtype=float))))
    vec = (f_cell / fn * 0.5 * max(fn / 25000.0, 0.2)).tolist() if fn > 0 else [0.0, 0.0, 0.0]
    return {
        "robot": cand.robot,
        "q": {pl.name: [float(v) for v in pl.home_q] for pl in cell.robots},
        "fixtures": [{"center": list(fixture[0]), "size": list(fixture[1]), "yaw": float(fixture[2])}],
        "specimens": [{"p0": list(specimen[0]), "p1": list(specimen[1]), "radius": float(specimen[2])}],
        "load_line": tcp_line_cell,
        "force": {"origin": [float(v) for v in cand.T_cell_start[:3, 3]], "vector": vec, "newton": fn, "torque_nm": tn},
        "T_cell_start": np.asarray(cand.T_cell_start).tolist(),
    }


def _placement_from_file(path, cell, motion, opt):
    """A :class:`casp_twin.placement.search.PlacementResult` from a ``casp place --json`` file: its
    start pose and branch re-verified for ``motion`` (:func:`casp_twin.placement.search.evaluate_start`)."""
    from .placement.search import PlacementResult, evaluate_start

    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as e:
        raise InputError(f"--placement {p}: cannot read ({e.strerror or e})") from None
    except ValueError as e:
        raise InputError(f"--placement {p}: not JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: must be a placement.json of casp place --json (an object), got {type(data).__name__}")
    if data.get("motion") not in (None, motion.name):
        raise InputError(f"{p}: motion is {data.get('motion')!r}, but the dry run's motion is {motion.name!r}")
    if not data.get("feasible") or data.get("robot") is None:
        raise InputError(f"{p}: holds no feasible placement (feasible: {data.get('feasible')!r}); choose one with casp place")
    robot = data["robot"]
    cell.robot(robot)  # InputError listing the valid names
    if opt.robot and robot != opt.robot:
        raise InputError(f"{p}: robot is {robot!r}, but --robot is {opt.robot!r}")
    try:
        xyz = [float(v) for v in data["start_pose"]["xyz"]]
        abc = [float(v) for v in data["start_pose"]["abc_deg"]]
        branch = str(data["branch"])
        q_file = np.asarray(data["q_start"], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{p}: start_pose.xyz, start_pose.abc_deg, branch and q_start are required ({type(e).__name__}: {e})") from None
    if len(xyz) != 3 or q_file.shape != (6,) or not np.all(np.isfinite(xyz + q_file.tolist())):
        raise InputError(f"{p}: start_pose.xyz must be 3 and q_start 6 finite numbers")
    R_file = _abc_matrix(abc)
    R_motion = np.asarray(motion.load_paths[0].R_load)
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R_file.T @ R_motion) - 1) / 2))))
    if ang > 0.01:
        raise InputError(f"{p}: start orientation A, B, C = {abc} deg differs from the motion's by {ang:.3f} deg")
    cands = [c for c in evaluate_start(cell, motion, robot, xyz, safety=opt.safety) if c.branch == branch]
    msg = f"placement from {p.name}: {robot} {branch} at ({', '.join(f'{v:.3f}' for v in xyz)}) m (base), re-verified"
    if not cands:
        return PlacementResult(motion.name, False, None, [], [], opt.safety, 0.001, message=f"{msg}: branch {branch} does not reach the start pose")
    c = cands[0]
    dq = (c.q_start - q_file + np.pi) % (2 * np.pi) - np.pi
    if np.abs(dq).max() > 1e-6:
        raise InputError(f"{p}: q_start is not the {branch} solution of start_pose (largest difference {math.degrees(np.abs(dq).max()):.4g} deg)")
    if not c.feasible:
        why = c.failure or f"min margin {c.min_margin:.3f} < safety {opt.safety:g}"
        return PlacementResult(motion.name, False, None, [], [], opt.safety, 0.001, closest=c, message=f"{msg}: infeasible: {why}")
    return PlacementResult(motion.name, True, c, [], [], opt.safety, 0.001, message=f"{msg}: min margin {c.min_margin:.3f} (A{c.limiting_joint})")


def _abc_matrix(abc):
    from .models.poses import abc_to_matrix

    return abc_to_matrix(abc)


def slot_coordinates(cell, xy) -> dict:
    """Where a cell point ``xy`` [m] lies on the field's slot grid: ``index`` (k_x, k_y) with
    slot crossing k at ``slot_offset + k * slot_pitch`` (k = 0, 1, ...; fractional off the
    grid), ``on_grid`` (within 1 mm of a crossing) and the nearest crossing [m]."""
    f = cell.field
    k = [(float(xy[i]) - f.slot_offset[i]) / f.slot_pitch[i] for i in range(2)]
    kn = [int(round(v)) for v in k]
    near = [f.slot_offset[i] + kn[i] * f.slot_pitch[i] for i in range(2)]
    on = all(abs(float(xy[i]) - near[i]) <= 1e-3 for i in range(2))
    return {"index": [round(v, 4) for v in k], "nearest": kn, "nearest_xy_m": near, "on_grid": bool(on),
            "pitch_m": list(f.slot_pitch), "offset_m": list(f.slot_offset)}


def run_dryrun(cell, motion, out_dir, options: DryRunOptions | None = None, progress=print) -> DryRunResult:
    """Run the whole dry run and write its files into ``out_dir``.

    Args:
        cell: a :class:`casp_twin.models.cell.Cell` or a path to a cell file.
        motion: a :class:`casp_twin.models.motion.Motion` or a path to a motion file.
        out_dir: directory to write into (created): new, empty, an earlier dry run's (marker
            ``.casp-run.json``), or any directory with ``options.force``; locked while the run
            writes (:class:`casp_twin.outputs.files.RunDir`).
        progress: called with one line per step (None: silent).

    Returns:
        a :class:`DryRunResult`; ``ok`` False with a ``reason`` when the placement is
        infeasible, a phase collides or cannot be planned, or a timing check fails.
    """
    from .models.cell import load_cell
    from .models.motion import load_motion
    from .outputs.files import RunDir

    opt = options or DryRunOptions()
    check_options(opt)
    t_all = time.perf_counter()
    cell_file = str(cell) if isinstance(cell, (str, Path)) else None
    motion_file = str(motion) if isinstance(motion, (str, Path)) else None
    if isinstance(cell, (str, Path)):
        cell = load_cell(cell)
    if isinstance(motion, (str, Path)):
        motion = load_motion(motion)
    # the directory is ours (new, empty, an earlier dry run's, or --force) and locked; stale
    # outputs of an earlier run are removed so they cannot pass for this run's
    with RunDir(out_dir, output_names(opt.program), command="casp dryrun", option="--out", force=opt.force) as rd:
        return _run_dryrun(cell, motion, rd.path, opt, progress, t_all, cell_file, motion_file)


def output_names(program: str = DEFAULT_PROGRAM) -> tuple[str, ...]:
    """Every file a dry run may write into its directory."""
    return OUTPUT_FILES + ("simulation.csv", "simulation.json", "force_displacement.png", f"{program}.src", f"{program}.dat")


#: the planner seed range (the retreat uses seed + 1; OMPL takes an unsigned 64-bit seed)
SEED_MAX = 2**32 - 2


def check_options(opt: DryRunOptions) -> None:
    """Reject bad options before anything is loaded or written (InputError naming the option)."""
    from .outputs.export import _KRL_NAME
    from .outputs.files import check_file_name

    check_file_name(opt.program, "--program")
    if not _KRL_NAME.match(opt.program):
        raise InputError(
            "--program must be a KRL name: a letter or _, then at most 23 letters, digits or _, "
            f"got {opt.program!r}"
        )
    if not isinstance(opt.seed, (int, np.integer)) or isinstance(opt.seed, bool) or not 0 <= opt.seed <= SEED_MAX:
        shown = str(opt.seed) if len(str(opt.seed)) <= 30 else str(opt.seed)[:27] + "..."
        raise InputError(f"--seed must be an integer in 0..{SEED_MAX}, got {shown}")


def _run_dryrun(cell, motion, out: Path, opt: DryRunOptions, progress, t_all: float, cell_file=None, motion_file=None) -> DryRunResult:
    from .engines.timing import (
        PHASES,
        DryRunTrajectory,
        check_limits,
        components_from_motion,
        time_joint_path,
    )
    from .models.robot import robot_for_placement
    from .outputs.export import (
        KrlIO,
        export_rows,
        krl_program,
        krl_tool,
        monitoring_lines,
        write_krl_program,
        write_trajectory_csv,
        write_trajectory_json,
    )
    from .placement.search import place

    res = DryRunResult(False, "", out)
    nums = res.numbers
    nums["motion"] = motion.name
    nums["cell"] = cell.name
    nums["seed"] = opt.seed
    nums["cell_file"], nums["motion_file"] = cell_file, motion_file
    nums["options"] = {"safety": opt.safety, "margin_m": opt.margin, "snap": opt.snap, "prefer_xy": list(opt.prefer) if opt.prefer else None,
                       "placement_file": opt.placement_file, "clear_distance_m": opt.clear_distance, "insert_speed_m_s": opt.insert_speed,
                       "clamp_s": opt.clamp_s, "release_s": opt.release_s, "export_period_s": opt.export_period, "period_s": opt.period}

    # 1. placement
    _say(progress, f"[1/7] placement of {motion.name} in {cell.name} ...")
    t0 = time.perf_counter()
    robots_arg = [opt.robot] if opt.robot else None
    if opt.robot:
        cell.robot(opt.robot)  # InputError listing the valid names
    if opt.placement_file:
        pr = _placement_from_file(opt.placement_file, cell, motion, opt)
    else:
        pr = place(cell, motion, robots=robots_arg, margin=opt.margin, safety=opt.safety, snap=opt.snap,
                   rank="nearest" if opt.prefer else "margin", prefer_xy=opt.prefer)
    res.placement = pr
    pj = pr.to_json()
    if pr.best is not None:
        pj["fixture_slot"] = slot_coordinates(cell, pr.best.fixture_point)
    atomic_write_text(out / "placement.json", dumps_strict(pj, indent=1))
    res.files["placement.json"] = out / "placement.json"
    stages = nums["stages_s"] = {"placement": time.perf_counter() - t0}
    if not pr.feasible or pr.best is None:
        res.reason = f"no feasible placement: {pr.message or 'no start pose passes the feasibility check'}"
        nums["placement"] = {"feasible": False, "message": pr.message, "safety": pr.safety,
                             "suggestions": [s.to_json() for s in pr.suggestions],
                             "closest": pr.closest.to_json(with_path=False) if pr.closest is not None else None}
        _write_report(out, res, opt)
        return res
    robots = {pl.name: robot_for_placement(pl) for pl in cell.robots}
    comps = components_from_motion(motion)
    cands = [pr.best] + [c for c in pr.alternatives if c.feasible]
    nums["rejected"] = []
    chosen = None
    for i, cand in enumerate(cands):
        tag = "best placement" if i == 0 else f"alternative {i}"
        _say(
            progress,
            f"      {tag}: {cand.robot} {cand.branch}, start ({', '.join(f'{v:.3f}' for v in cand.T_base_start[:3, 3])}) m (base), "
            f"min margin {cand.min_margin:.3f} (A{cand.limiting_joint}), fixture at cell ({cand.fixture_point[0]:.3f}, {cand.fixture_point[1]:.3f}) m",
        )
        _say(progress, f"[2/7] collision world ({tag}): cell, parked robots, fixture, specimen, open/closed jaw ...")
        att = _attempt(cell, motion, robots, cand, comps, opt, progress)
        if isinstance(att, str):
            nums["rejected"].append({"candidate": tag, "robot": cand.robot, "branch": cand.branch,
                                     "start_xyz_base": [float(v) for v in cand.T_base_start[:3, 3]], "reason": att})
            _say(progress, f"      rejected: {att}")
            continue
        chosen = (cand, att)
        break
    if chosen is None:
        r0 = nums["rejected"][0]["reason"] if nums["rejected"] else "no candidate"
        res.reason = f"none of the {len(cands)} feasible placements has a collision-free dry run; the best: {r0}"
        nums["placement"] = _placement_numbers(pr.best, pr, cell)
        _write_report(out, res, opt)
        return res
    cand, att = chosen
    robot, fw, plans, lim = att["robot"], att["fw"], att["plans"], att["lim"]
    cart = att["phases"]  # insert, clamp, load, release, depart
    nums["placement"] = _placement_numbers(cand, pr, cell)
    nums["collision"] = fw.info
    nums["grip"] = att["grip"]
    for k, pl in plans.items():
        nums[k] = {
            "waypoints": int(pl.path.shape[0]),
            "length_rad": float(pl.length_rad),
            "planning_s": float(pl.planning_s),
            "validation_s": float(pl.validation_s),
            "checks": int(pl.checks),
            "planner": str(getattr(pl, "planner", opt.planner)),
        }

    stages["collision_load_planning"] = time.perf_counter() - t0 - stages["placement"]
    # of which, for the chosen candidate: the collision worlds, the load path's timing, the grip's
    # other phases and their checks, OMPL planning (rejected candidates make up the rest)
    stages.update({f"attempt_{k}": v for k, v in att["stages"].items()})
    t1 = time.perf_counter()
    _say(progress, "[5/7] heatmap of the start slice ...")
    nums["heatmap"] = write_heatmap(out / "heatmap.png", robot, cand, cell, step=opt.heatmap_step)
    res.files["heatmap.png"] = out / "heatmap.png"
    stages["heatmap"] = time.perf_counter() - t1
    from .outputs.setup_sheet import write_setup_sheet

    t1 = time.perf_counter()
    sheet = write_setup_sheet(out, cell, cand, motion, program=opt.program)
    res.files.update({k: sheet[k] for k in ("setup.png", "setup.pdf")})
    stages["setup_sheet"] = time.perf_counter() - t1

    # timing and its checks
    t1 = time.perf_counter()
    _say(progress, "[6/7] timing, limit checks and clearances ...")
    app = time_joint_path(plans["approach"].path, lim, "approach")
    ret = time_joint_path(plans["retreat"].path, lim, "retreat")
    phases = [app, *cart, ret]
    assert [p.phase for p in phases] == list(PHASES)
    traj = DryRunTrajectory.concat(phases)
    res.trajectory = traj
    rows = export_rows(traj, opt.export_period)
    written = traj.phase[rows]
    problems = []
    for ph in phases:
        rep = check_limits(robot, ph, lim)
        Tq = robot.fk(ph.q, check=False)
        d = nums.setdefault(ph.phase, {})
        d.update(
            {
                "duration_s": ph.duration,
                "samples": int(np.count_nonzero(written == ph.phase)),
                "samples_timed": int(np.count_nonzero(traj.phase == ph.phase)),
                "kind": ph.kind,
                "jaw": ph.jaw,
                "max_velocity_ratio": float(rep.velocity_ratio.max()),
                "max_acceleration_ratio": float(rep.acceleration_ratio.max()),
                "tcp_path_m": float(np.linalg.norm(np.diff(Tq[:, :3, 3], axis=0), axis=1).sum()),
                "joint_path_rad": ph.path_length_rad,
            }
        )
        if ph.speed is not None:
            d["speed_m_s"] = ph.speed
        if ph.angular_speed is not None:
            d["angular_speed_rad_s"] = ph.angular_speed
        if rep.speed_error is not None:
            d["speed_error"] = rep.speed_error
        problems += list(rep.messages)
    for k in ("approach", "retreat"):
        nums[k]["clearance"] = _clearance(fw.free, cand.robot, densify(plans[k].path), _objects(fw, robots, cand.robot, None))
    for k, c in att["clearance"].items():
        nums[k]["clearance"] = c
    for k in PHASES:
        c = nums[k].get("clearance") or {}
        if c.get("violations"):
            kk, pairs = c["violations"][0]
            problems.append(f"{k}: closer than {opt.margin:g} m at check {kk}: {', '.join(f'{a}-{b}' for a, b in pairs)}")
    nums["total_s"] = traj.duration()
    nums["samples"] = int(rows.size)
    nums["samples_timed"] = int(traj.t.size)

    # exports
    stages["timing_checks_clearance"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    _say(progress, "[7/7] exports: trajectory CSV/JSON, KRL, preview.html, report.md ...")
    load = cart[2]
    tcp_line = [cell.base_to_cell(cand.robot, p).tolist() for p in robot.fk(load.q[:: max(1, load.q.shape[0] // 100)], check=False)[:, :3, 3]]
    scene = _scene(cell, cand, motion, robots, fw.fixture, fw.specimen, tcp_line)
    scene["jaw"] = fw.info.get("jaw")
    meta = {"cell": cell.name, "motion": motion.name, "seed": opt.seed, "planner": opt.planner, "scene": scene,
            "grip": att["grip"],
            "cell_file": str(Path(cell.source).resolve()) if cell.source else None,
            "motion_file": str(Path(motion.source).resolve()) if motion.source else None}
    res.meta = meta
    t2 = time.perf_counter()
    res.files["trajectory.csv"] = write_trajectory_csv(out / "trajectory.csv", robot, traj, rows=rows)
    stages["export_csv"] = time.perf_counter() - t2
    t2 = time.perf_counter()
    res.files["trajectory.json"] = write_trajectory_json(out / "trajectory.json", robot, traj, meta=meta, rows=rows)
    stages["export_json"] = time.perf_counter() - t2
    header = [
        f"Motion {motion.name}; placement: {cand.robot}, branch {cand.branch}, min margin {cand.min_margin:.3f}",
        f"Start TCP (base) {', '.join(f'{1000 * v:.1f}' for v in cand.T_base_start[:3, 3])} mm; planner {opt.planner}, seed {opt.seed}",
        "Grip: approach to the pre-position, insertion, clamp, load, release, departure, retreat (trajectory.csv phases)",
    ]
    if len(comps) > 1:
        header.append("Superimposed load paths: LIN segments of the combined motion at the test speeds (docs/dryrun.md)")
    # the KRL program from the timed phases (export.krl_program: PTP waypoints, the insertion and
    # departure as LIN, jaw commands, the load segments); C_PTP clearances in the approach world
    prog = krl_program(
        robot, traj, opt.program, header=header, velocity_scale=opt.velocity_scale,
        T_robroot_base=np.linalg.inv(cell.T_cell_base(cand.robot)),
        base_name="the cell frame (clamping field corner, x along its length, z up)",
        tool=krl_tool(robot, cell.robot(cand.robot).tool.name), monitoring=monitoring_lines(motion),
        tool_no=opt.krl_tool_no, base_no=opt.krl_base_no, io=KrlIO(*opt.krl_io), margin=opt.margin,
        clearance={k: c for k in ("approach", "retreat") if (c := segment_clearances(fw.free, cand.robot, plans[k].path)) is not None},
    )
    src, dat = write_krl_program(out, prog)
    res.files[src.name] = src
    res.files[dat.name] = dat
    stages["exports"] = time.perf_counter() - t1
    if not opt.simulate:  # else the simulation writes it once, on the simulated motion and force
        t1 = time.perf_counter()
        res.files["preview.html"] = write_preview(out / "preview.html", cell, robots, scene, traj, motion.name, opt.load_preview_s)
        stages["preview"] = time.perf_counter() - t1
    nums["run_s"] = time.perf_counter() - t_all
    if problems:
        res.reason = "; ".join(problems)
    else:
        res.ok = True
    _write_report(out, res, opt)
    if opt.simulate:
        from .sim import simulate_dryrun

        simulate_dryrun(res, cell, motion, robots, scene, opt, opt.sim, progress)
    return res


def write_preview(path, cell, robots: dict, scene: dict, traj, name: str, load_preview_s: float) -> Path:
    """``preview.html``: the animated Meshcat scene of ``traj`` (a DryRunTrajectory) with its
    overlay; ``scene["force_timeline"]`` (``t`` [s, trajectory clock], ``n`` [N]), when the
    simulation set it, makes the overlay show the simulated force instead of the nominal one."""
    from .engines.preview import (
        dryrun_scene,
        preview_timeline,
        recording_visualizer,
        write_static_html,
    )

    vis = recording_visualizer()
    tp = preview_timeline(traj, load_preview_s)
    dryrun_scene(vis, cell, robots, scene, t=tp, q=traj.q, phase=traj.phase, t_real=traj.t)
    return write_static_html(path, vis, title=f"casp-twin dry run: {name}")


def _placement_numbers(cand, pr, cell) -> dict:
    return {
        "feasible": True,
        "robot": cand.robot,
        "start_pose_base": pose_dict(cand.T_base_start),
        "start_pose_cell": pose_dict(cand.T_cell_start),
        "q_start_deg": _deg(cand.q_start),
        "branch": cand.branch,
        "min_margin": float(cand.min_margin),
        "start_margin": float(cand.path[0].margin) if cand.path else None,
        "limiting_joint": cand.limiting_joint,
        "required_wrench_base": [float(v) for v in cand.path[0].required] if cand.path else None,
        "fixture_point_cell": [float(v) for v in cand.fixture_point],
        "fixture_slot": slot_coordinates(cell, cand.fixture_point),
        "fixture_yaw_deg": math.degrees(cand.fixture_yaw),
        "alternatives": len(pr.alternatives),
        "is_best": cand is pr.best,
        "safety": float(pr.safety),
        "message": pr.message,
    }


def _objects(fw, robots, name, jaw_skip) -> dict:
    """Other bodies to measure the closest approach to: name -> links of the moving robot to
    leave out (``jaw_skip``: the jaw link against the specimen, while it holds it)."""
    objs = {n: () for n in robots if n != name}
    objs.update({"field": (), "fixture_0": (), "specimen_0": (jaw_skip,) if jaw_skip else ()})
    return objs


def insertion_line(robot, T0, q0, branch: str, length: float, speed: float, lim, axis: str):
    """The insertion along the tool axis into the open jaw: from the pre-position ``length``
    [m] back along TCP z of the clamping pose ``T0 (4, 4)`` (base frame; ``q0`` its
    configuration on ``branch``) straight to it at ``speed`` [m/s] (``timing.time_tcp_line``),
    ending exactly at ``q0``. Returns ``(T_pre, q_pre, phase)`` or why it cannot be used (str;
    ``axis`` names the axis in that text)."""
    from .engines.timing import _unwrap_to, time_tcp_line
    from .kernels.ik import LABELS

    T0 = np.asarray(T0, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    z0 = T0[:3, 2]
    T_pre = T0.copy()
    T_pre[:3, 3] -= length * z0
    code = LABELS.index(branch)
    qs, ok = robot.ik_batch(T_pre[None])
    if not ok[0, code]:
        return f"the pre-position {length:.3f} m back along {axis} is not reachable on branch {branch}"
    q_pre = _unwrap_to(qs[0, code], q0, robot.lower, robot.upper)
    try:
        ins = time_tcp_line(robot, T_pre, q_pre, branch, z0, length, speed, lim, "insert")
    except InfeasibleError as e:
        return str(e)
    if np.abs(ins.q[-1] - q0).max() > 1e-6:
        return (f"the insertion ends {math.degrees(np.abs(ins.q[-1] - q0).max()):.3g} deg away from the clamping "
                f"configuration (another turn of a wrist axis)")
    ins.q[-1] = q0
    return T_pre, q_pre, ins


def _attempt(cell, motion, robots, cand, comps, opt, progress):
    """Collision world, the grip phases, their clearances and the planning of approach and
    retreat for one placement candidate: a dict of the pieces, or the reason (str) it cannot
    be used."""
    from .engines.planning import plan_joint_path
    from .engines.timing import TimingLimits, hold_phase, time_motion, time_tcp_line
    from .errors import PlanningError
    from .procedure.fixture_world import fixture_world, jaw_specimen_check

    robot = robots[cand.robot]
    name = cand.robot
    lim = TimingLimits.for_robot(robot, velocity_scale=opt.velocity_scale, period=opt.period)
    t_w = time.perf_counter()
    fw = fixture_world(cell, robots, motion, cand, margin=opt.margin, free=True)
    st = {"world": time.perf_counter() - t_w}
    world, jaw = fw.world, fw.jaw
    radius = float(fw.specimen[2])
    if jaw is not None:
        try:
            stroke = jaw.stroke(radius)
        except InfeasibleError as e:
            return str(e)
    rep = world.check(name, cand.q_start)
    if not rep.ok:
        return f"the clamping configuration is closer than {opt.margin:g} m: {', '.join(f'{a}-{b}' for a, b in rep.pairs)}"
    jaw_link = f"{name}/{jaw.link}" if jaw is not None else fw.allowed
    T_cb = cell.T_cell_base(name)
    home = np.asarray(robot.home, dtype=float)
    clear, grip_checks, plans = {}, {}, {}

    def open_jaw_checks(ph):
        """The open jaw around the specimen: everything but the jaw keeps the margin; the jaw
        does not touch the specimen and the axis stays inside its opening (None: fine)."""
        Q = ph.q if ph.kind != "hold" else ph.q[:1]
        c = _clearance(world, name, Q, _objects(fw, robots, name, jaw_link), n_objects=30)
        clear[ph.phase] = c
        if c["violations"]:
            k, pairs = c["violations"][0]
            return f"{ph.phase}: closer than {opt.margin:g} m at sample {k}: {', '.join(f'{a}-{b}' for a, b in pairs)}"
        jc = jaw_specimen_check(fw, name, robot, Q, T_cb, n_distance=40)
        grip_checks[ph.phase] = jc
        if jc["touch"]:
            return f"{ph.phase}: the open jaw touches the specimen (sample {jc['at']})"
        if not jc["inside"]:
            return (f"{ph.phase}: the specimen's axis leaves the open jaw's opening ({1000 * max(jc['offset_m']):.1f} mm off the middle, "
                    f"{1000 * min(jc['offset_allowed_m']):.1f} mm allowed)")
        return None

    # the insertion: from the pre-position on the jaw's axis (TCP z, into the specimen), the
    # jaw's mouth clear_distance beyond the specimen's gripped end, straight to the clamp pose;
    # checked and the approach planned before the (long) load path is timed, so a candidate
    # that cannot be reached is dropped early
    _say(progress, "[3/7] the grip: insertion line to the clamping pose, approach home -> pre-position "
                   f"({opt.planner}, seed {opt.seed}) ...")
    T0 = np.asarray(cand.T_base_start, dtype=float)
    depth = jaw.depth if jaw is not None else 0.0
    ins_len = depth + fw.grip_end + opt.clear_distance
    line = insertion_line(robot, T0, cand.q_start, cand.branch, ins_len, opt.insert_speed, lim, "the specimen's axis")
    if isinstance(line, str):
        return line
    T_pre, q_pre, ins = line
    why = open_jaw_checks(ins)
    if why:
        return why
    try:
        t_p = time.perf_counter()
        plans["approach"] = plan_joint_path(fw.free, name, home, q_pre, seed=opt.seed, time_limit=opt.time_limit, planner=opt.planner)
        st["planning"] = time.perf_counter() - t_p
    except PlanningError as e:
        return f"planning: {e}"
    _say(progress, "[4/7] the grip: load path at the test velocity (IK on the branch), departure line, retreat -> home ...")
    try:
        t_l = time.perf_counter()
        load = time_motion(robot, cand.T_base_start, cand.q_start, cand.branch, comps, lim)
        st["load_timing"] = time.perf_counter() - t_l
    except InfeasibleError as e:
        return f"load path: {e}"
    q_end = load.q[-1]
    lc = _clearance(world, name, densify(load.q[:: max(1, load.q.shape[0] // 200)].tolist() + [q_end.tolist()]),
                    _objects(fw, robots, name, jaw_link), n_objects=20)
    if lc["violations"]:
        k, pairs = lc["violations"][0]
        return f"the load path comes closer than {opt.margin:g} m: {', '.join(f'{a}-{b}' for a, b in pairs)}"
    clear["load"] = lc
    clear["clamp"] = _clearance(world, name, cand.q_start[None], _objects(fw, robots, name, jaw_link), n_objects=1)
    T_end = np.asarray(load.T_end, dtype=float)
    z1 = T_end[:3, 2]
    try:
        dep = time_tcp_line(robot, T_end, q_end, cand.branch, -z1, ins_len, opt.insert_speed, lim, "depart")
    except InfeasibleError as e:
        return str(e)
    clamp = hold_phase(cand.q_start, T0, opt.clamp_s, lim.period, "clamp")
    release = hold_phase(q_end, T_end, opt.release_s, lim.period, "release")
    for ph in (release, dep):
        why = open_jaw_checks(ph)
        if why:
            return why
    try:
        t_p = time.perf_counter()
        plans["retreat"] = plan_joint_path(fw.free, name, dep.q[-1], home, seed=opt.seed + 1, time_limit=opt.time_limit, planner=opt.planner)
        st["planning"] += time.perf_counter() - t_p
    except PlanningError as e:
        return f"planning: {e}"
    for k, pl in plans.items():
        how = getattr(pl, "planner", opt.planner)
        how = "the straight joint segment is free" if how == "direct" else how
        _say(progress, f"      {k}: {pl.path.shape[0]} waypoints, {pl.length_rad:.3f} rad, planned in {pl.planning_s:.3f} s ({how})")
    grip_info = {
        "jaw": fw.info.get("jaw"),
        "jaw_stroke_m": stroke if jaw is not None else None,
        "insert_length_m": ins_len,
        "clear_distance_m": opt.clear_distance,
        "insert_speed_m_s": opt.insert_speed,
        "clamp_s": clamp.duration,
        "release_s": release.duration,
        "pre_position_base": pose_dict(T_pre),
        "q_pre_deg": _deg(q_pre),
        "depart_end_base": pose_dict(dep.T_end),
        "open_jaw_checks": grip_checks,
    }
    st["grip_checks"] = time.perf_counter() - t_w - sum(st.values())
    return {"robot": robot, "fw": fw, "plans": plans, "lim": lim, "phases": [ins, clamp, load, release, dep], "stages": st,
            "clearance": clear, "grip": grip_info}


def open_jaw_lines(checks: dict | None, around: str, part: str) -> list[str]:
    """report.md lines of the open-jaw checks (``jaw_specimen_check`` / ``jaw_cylinder_check``
    per phase): the smallest jaw clearance and the axis' largest offset in the opening against
    what it allows; ``around``: what the jaw is open around (``the specimen``, ``its grip``),
    ``part``: its short name (``specimen``, ``grip``). No checks: no lines."""
    if not checks:
        return []
    L = [f"Open jaw around {around} (insert, release, depart): smallest jaw-{part} clearance and the {part} axis' "
         "largest offset from the middle of the opening (across the faces / along them) against what the opening allows:", ""]
    for k, v in checks.items():
        off, al = v.get("offset_m") or [0, 0], v.get("offset_allowed_m") or [0, 0]
        L.append(f"- {k}: clearance {_fmt(v.get('min_distance_m'))} m; offset {1000 * off[0]:.2f} / {1000 * off[1]:.2f} mm "
                 f"(allowed {1000 * al[0]:.1f} / {1000 * al[1]:.1f} mm)")
    return L + [""]


def _nz(v: float, nd: int) -> str:
    """``v`` with ``nd`` decimals, never ``-0.0``."""
    return f"{(0.0 if abs(v) < 0.5 * 10.0**-nd else v):.{nd}f}"


def _fmt(v, nd=3, unit=""):
    if v is None:
        return "n/a"
    return f"{v:.{nd}f}{(' ' + unit) if unit else ''}"


def _wrench_text(w) -> str:
    """Base-frame wrench (6,) [N, N*m] in kN and kN*m, zero components left out."""
    w = np.asarray(w, dtype=float)
    parts = [f"{n} {v / 1e3:+.2f} kN" for n, v in zip(("fx", "fy", "fz"), w[:3], strict=True) if abs(v) > 1e-6]
    parts += [f"{n} {v / 1e3:+.3f} kN*m" for n, v in zip(("ta", "tb", "tc"), w[3:], strict=True) if abs(v) > 1e-6]
    return ", ".join(parts) or "0"


def _speed_text(d: dict) -> str:
    out = []
    if d.get("speed_m_s") is not None:
        v = d["speed_m_s"]
        out.append(f"{v * 60000:.4g} mm/min" if v < 0.01 else f"{v:.3g} m/s")
    if d.get("angular_speed_rad_s") is not None:
        out.append(f"{math.degrees(d['angular_speed_rad_s']) * 60:.4g} deg/min (angular)")
    return " + ".join(out) if out else "-"


def _place_command(n: dict, opt: DryRunOptions) -> str:
    """The ``casp place`` command that searches what this dry run searched."""
    parts = ["casp place", f"--cell {n.get('cell_file') or '<cell>'}", f"--motion {n.get('motion_file') or '<motion>'}"]
    if opt.snap:
        parts.append("--snap")
    if opt.robot:
        parts.append(f"--robot {opt.robot}")
    if opt.prefer:
        parts.append(f"--prefer {opt.prefer[0]:g},{opt.prefer[1]:g}")
    parts += [f"--safety {opt.safety:g}", f"--margin {opt.margin:g}"]
    return " ".join(parts)


def _verdict(res: DryRunResult, opt: DryRunOptions) -> str:
    n = res.numbers
    if not res.ok:
        defs = []
        if "margin" in res.reason:
            defs.append("margin: the capacity margin, the robot's static capacity over the required load")
        if " m:" in res.reason or "closer than" in res.reason:
            defs.append("closer than: the clearance, the distance between two bodies")
        return f"**NO-GO**: {md_escape(res.reason)}" + (f" ({'; '.join(defs)})" if defs else "")
    p = n["placement"]
    line = (f"**GO**: {p['robot']} carries the load path with a capacity margin (static capacity over the required "
            f"load) of at least {p['min_margin']:.3f} against the {opt.safety:g} required, every phase keeps the "
            f"{opt.margin:g} m clearance (distance between bodies) and the timing stays within the joint limits.")
    sim = n.get("simulation")
    if sim and not sim.get("specimen_law", True):
        line += (f" The simulated test (PyBullet) had no specimen law for this motion ({sim.get('material')}): it "
                 "checked the robot's dynamics, tracking and contacts in every phase, not the load; the placement's "
                 "static margin above is the load check.")
    elif sim:
        term = sim.get("termination")
        how = (f"ended by termination set {term['set']} ({term['criteria']}) at {term['t_s']:.1f} s of the load path"
               if term else "ran the whole load path without a termination criterion firing")
        paths = sim.get("paths") or {"force": True}
        peaks = ([f"peak force {sim['peak_force_N'] / 1000:.2f} kN"] if paths.get("force") else []) + (
            [f"peak torque {sim['peak_torque_Nm'] / 1000:.2f} kN*m"] if paths.get("torque") and "peak_torque_Nm" in sim else [])
        line += (f" The simulated test (PyBullet) {how}; {', '.join(peaks or ['no load'])}, smallest "
                 f"torque margin {sim['min_margin']:.3f}, no contact but the jaw on the specimen.")
    return line


def _not_simulated(res: DryRunResult, opt: DryRunOptions) -> str:
    krl = (f"; the KRL program ({opt.program}.src) has not run on a controller." if f"{opt.program}.src" in res.files
           else ".")
    if res.numbers.get("simulation"):
        return ("- Simulated (PyBullet, section \"Simulation\" below): the robot's dynamics in every phase under "
                "torque-limited control, the specimen's material law in series with the robot's joint compliance "
                "(ESTIMATE), the F/T sensor and the termination criteria on its signals. Not simulated: the specimen "
                "beyond a 1-D element (no bending, buckling or slip in the jaws), the robot's elasticity inside the "
                "physics (it enters as the series spring and the reported deflection), the clamping forces while the "
                "jaw closes, the cable tow" + krl)
    return ("- Not simulated (`--no-sim`): the specimen's deformation and fracture (it stays in its start geometry "
            "while the jaw moves), the clamping forces while the jaw closes on the held pose, the termination "
            "criteria (the whole length or angle is run), the robot's deflection and dynamics under load (static "
            "model), the force/torque monitoring and the cable tow" + krl)


def _write_report(out: Path, res: DryRunResult, opt: DryRunOptions) -> None:
    n = res.numbers
    p = n.get("placement") or {}
    L = [f"# Dry run: {md_escape(n.get('motion'))} in {md_escape(n.get('cell'))}", "", _verdict(res, opt), ""]
    # ---- assumptions
    L += ["## Assumptions that bear on the verdict", ""]
    L.append("Definitions used below: the **capacity margin** is the factor by which the robot's static capacity "
             "(its joint torque limits, gravity included) exceeds the required wrench in that wrench's direction "
             "(1.0: exactly carried); the **clearance** is the smallest distance between two bodies [m].")
    L.append("")
    m = p.get("min_margin")
    unc = ""
    if m is not None and p.get("feasible"):
        lo = m * (1 - CAPACITY_UNCERTAINTY)
        unc = (f" At {100 * CAPACITY_UNCERTAINTY:.0f} % less capacity the margin would be {lo:.3f}, "
               f"{'still at or above' if lo >= opt.safety else 'below'} the safety factor.")
    L += [
        "- Robot data: kinematics, joint ranges and speeds of the KR 1000 titan are datasheet values; its masses, "
        "inertias, the 120 kg tool and the joint torque limits are ESTIMATES, the A1-A3 limits fitted to one "
        "published number (the paper's Figure 3 peak of 35 kN); treat capacities as +-10 % until the lab "
        f"calibrates them (`casp calibrate`).{unc}",
        f"- Safety factor: the capacity margin required at every load-path step is {opt.safety:g} (`--safety`; "
        "default 1.0, as `casp place`).",
        "- Required load: each load path's wrench, raised to every force or torque termination value "
        "(a criterion at 26 kN: the robot must reach 26 kN)"
        + (f"; here {_wrench_text(p['required_wrench_base'])} (base frame)." if p.get("required_wrench_base") else "."),
        f"- Collisions: every pair of bodies keeps a clearance of {opt.margin:g} m (`--margin`), the specimen and the "
        "fixture included, except the upper jaw against the specimen while the jaw is closed (clamp, load) and while "
        "it is open around the specimen on the axis (insert, release, depart: there the jaw must not touch the "
        "specimen and the specimen's axis must stay inside the jaw's opening).",
        f"- Timing: acceleration and jerk limits are ASSUMPTIONS (top speed in 0.5 s, top acceleration in 0.2 s); "
        f"the jaw's closing ({opt.clamp_s:g} s) and opening ({opt.release_s:g} s) dwells are ASSUMPTIONS.",
        _not_simulated(res, opt),
        "",
    ]
    L.append(f"Seed {opt.seed}, planner {md_escape(opt.planner)}, timing period {1000 * opt.period:g} ms, "
             f"approach/retreat at {100 * opt.velocity_scale:g} % of the datasheet joint speeds.")
    L.append("")
    # ---- placement
    L += ["## Placement", ""]
    if p.get("feasible"):
        sb, sc = p["start_pose_base"], p["start_pose_cell"]
        sl = p.get("fixture_slot") or {}
        slot = ""
        if sl:
            k = sl["index"]
            slot = (f"; slot crossing ({k[0]:g}, {k[1]:g})" if sl["on_grid"] else
                    f"; between slot crossings (k = {k[0]:.2f}, {k[1]:.2f}; nearest ({sl['nearest'][0]}, {sl['nearest'][1]}))")
            slot += f" (crossing k at {sl['offset_m'][0]:g} + k x {sl['pitch_m'][0]:g} m, {sl['offset_m'][1]:g} + k x {sl['pitch_m'][1]:g} m)"
        L += [
            "| quantity | value |",
            "|---|---|",
            f"| robot | {p['robot']} |",
            f"| start TCP, base frame | ({', '.join(f'{v:.3f}' for v in sb['xyz'])}) m, A, B, C = ({', '.join(_nz(v, 1) for v in sb['abc_deg'])}) deg |",
            f"| start TCP, cell frame | ({', '.join(f'{v:.3f}' for v in sc['xyz'])}) m |",
            f"| q_start | ({', '.join(_nz(v, 2) for v in p['q_start_deg'])}) deg |",
            f"| IK branch | {p['branch']} |",
            f"| capacity margin at the start | {_fmt(p['start_margin'])} |",
            f"| smallest capacity margin along the load path | {_fmt(p['min_margin'])} (limiting joint A{p['limiting_joint']}) |",
            f"| fixture point (cell frame) | ({p['fixture_point_cell'][0]:.3f}, {p['fixture_point_cell'][1]:.3f}) m{slot}, yaw {p['fixture_yaw_deg']:.1f} deg |",
            f"| alternatives found | {p['alternatives']} |",
            "",
        ]
        if p.get("message"):
            L += [f"Placement: {p['message']}.", ""]
    else:
        L += [f"No feasible placement: {p.get('message') or 'no start pose passes the feasibility check'}.", ""]
        sugg = p.get("suggestions") or []
        if sugg:
            L += [f"Suggestions (the same as `{_place_command(n, opt)}`; the motion file is unchanged):", ""]
        for i, s in enumerate(sugg):
            where = ""
            if s.get("robot") and s["strategy"] != "reduce_load":
                where = f"; {s['robot']} at fixture ({s['fixture_point'][0]:.3f}, {s['fixture_point'][1]:.3f}) m, {s['branch']}"
            if s.get("collision") and s["feasible"]:
                state = f"carries the loads (capacity margin {_fmt(s['min_margin'])}) but collides, so not feasible: {s['collision']}"
            elif s.get("collision"):
                state = f"not feasible (capacity margin {_fmt(s['min_margin'])}), and it collides: {s['collision']}"
            elif s["feasible"]:
                state = f"feasible (capacity margin {_fmt(s['min_margin'])})"
            else:
                state = f"not feasible (capacity margin {_fmt(s['min_margin'])})"
            L.append(f"{i + 1}. [{s['strategy']}] {s['change']}: {state}{where}")
        L.append("")
    if n.get("rejected"):
        L += ["Placements tried before this one (they carry the loads, but their dry run fails):", ""]
        L += [f"- {r['candidate']}: {r['robot']} {r['branch']} at ({', '.join(f'{v:.3f}' for v in r['start_xyz_base'])}) m: {md_escape(r['reason'])}" for r in n["rejected"]]
        L.append("")
    if "heatmap" in n:
        hm = n["heatmap"]
        unit = "kN" if hm["component"].startswith("f") else "kN*m"
        L += [f"Heatmap (`heatmap.png`): {hm['component']} capacity on branch {hm['branch']}, {hm['step_m']:g} m grid; "
              f"{hm['value_at_start'] / 1e3:.2f} {unit} at the start point (grid), peak {hm['peak'] / 1e3:.2f} {unit}.", ""]
    # ---- scene and grip
    if "collision" in n:
        c = n["collision"]
        g = n.get("grip") or {}
        jaw = c.get("jaw")
        L += ["## Collision world and grip", "",
              f"Fixture box {tuple(round(v, 3) for v in c['fixture']['size'])} m at {tuple(round(v, 3) for v in c['fixture']['center'])} m (cell), "
              f"yaw {c['fixture']['yaw_deg']:.1f} deg; specimen cylinder diameter {c['specimen']['diameter_m'] * 1000:.1f} mm from the fixture top "
              f"{tuple(round(v, 3) for v in c['specimen']['p0'])} m to its gripped end {tuple(round(v, 3) for v in c['specimen']['p1'])} m; "
              "other robots parked at home.", ""]
        if jaw:
            L += [f"Upper jaw (`{jaw['link']}` link of the tool model, ESTIMATE): open gap {1000 * jaw['gap_m']:.1f} mm, clamping faces "
                  f"{2000 * jaw['face_half_length_m']:.0f} mm long around the TCP; the tool reaches {1000 * jaw['depth_m']:.0f} mm beyond the TCP "
                  f"along its axis; closing moves each jaw {1000 * g.get('jaw_stroke_m', 0.0):.1f} mm onto the specimen.", ""]
        if g:
            pp = g["pre_position_base"]
            L += [f"Grip: pre-position {g['insert_length_m']:.3f} m back along the specimen's axis (the jaw's mouth "
                  f"{g['clear_distance_m']:.3f} m beyond the specimen's end), TCP ({', '.join(f'{v:.3f}' for v in pp['xyz'])}) m "
                  f"(base frame), q = ({', '.join(f'{v:.2f}' for v in g['q_pre_deg'])}) deg; insertion and departure at "
                  f"{g['insert_speed_m_s']:g} m/s, clamp dwell {g['clamp_s']:.2f} s, release dwell {g['release_s']:.2f} s.", ""]
            L += open_jaw_lines(g.get("open_jaw_checks"), "the specimen", "specimen")
    # ---- phases
    from .engines.timing import PHASES

    rows = [k for k in PHASES if k in n and "duration_s" in n[k]]
    if rows:
        L += ["## Phases: durations, speeds, limits", "",
              "Samples: timed every "
              f"{1000 * opt.period:g} ms; the trajectory files hold every sample except in the load phase"
              + (f", written every {opt.export_period:g} s (`--period`; `--full-rate` writes all)." if opt.export_period else " (full rate)."),
              "",
              "| phase | jaw | duration [s] | samples timed | samples in trajectory.csv/.json | joint path [rad] | TCP path [m] | speed | max vel / limit | max acc / limit |",
              "|---|---|---:|---:|---:|---:|---:|---|---:|---:|"]
        for k in rows:
            d = n[k]
            L.append(
                f"| {k} | {d['jaw']} | {d['duration_s']:.2f} | {d['samples_timed']} | {d['samples']} | {d['joint_path_rad']:.3f} | "
                f"{d['tcp_path_m']:.4f} | {_speed_text(d)} | {d['max_velocity_ratio']:.3f} | {d['max_acceleration_ratio']:.3f} |"
            )
        L.append(f"| total | | {n.get('total_s', 0.0):.2f} | {n.get('samples_timed', '')} | {n.get('samples', '')} | | | | | |")
        L.append("")
        if "speed_error" in n.get("load", {}):
            lin, ang = n["load"].get("speed_m_s") is not None, n["load"].get("angular_speed_rad_s") is not None
            what = "TCP and angular speeds" if lin and ang else ("TCP speed" if lin else "angular speed")
            L += [f"Load path {what}: within {100 * n['load']['speed_error']:.4f} % of the test velocity while cruising (bound 1 %).", ""]
        # ---- closest approaches
        objs = sorted({o for k in rows for o in ((n[k].get("clearance") or {}).get("per_object_m") or {})})
        if objs:
            L += ["## Closest approaches to other bodies", "",
                  f"Clearance [m] of the moving robot (tool included) to each other body, per phase, and the robot link at it; "
                  f"every sample is checked against the {opt.margin:g} m clearance, these minima are measured on the "
                  "configurations counted in the last column, spread over each phase. Specimen: the jaw is left out while "
                  "it is closed (clamp, load) and reported above while it is open around the specimen.", "",
                  "| phase | " + " | ".join(objs) + " | measured at |", "|---|" + "---|" * len(objs) + "---:|"]
            for k in rows:
                c = n[k].get("clearance") or {}
                per, lk = c.get("per_object_m") or {}, c.get("per_object_link") or {}
                cells = [f"{_fmt(per.get(o))} ({(lk.get(o) or '').split('/')[-1]})" if per.get(o) is not None else "n/a" for o in objs]
                L.append(f"| {k} | " + " | ".join(cells) + f" | {c.get('per_object_samples', 0)} |")
            L.append("")
            L += ["Self-collision: the robot's own non-adjacent links are checked at every sample against the same clearance "
                  "(none closer in a GO run).", ""]
        for k in ("approach", "retreat"):
            if "planning_s" in n.get(k, {}):
                d = n[k]
                how = "direct: the straight joint segment is collision-free" if d.get("planner") == "direct" else d.get("planner", opt.planner)
                L.append(f"- {k} ({how}): {d['waypoints']} waypoints, {d['length_rad']:.3f} rad, planned in {d['planning_s']:.3f} s, "
                         f"validated in {d['validation_s']:.3f} s ({d['checks']} checks)")
        L.append("")
        if "preview.html" in res.files:
            L += ["Preview: every phase in real time except the load phase, compressed to "
                  f"{opt.load_preview_s:g} s.", ""]
    files = sorted(set(res.files) | {"report.md"})
    L += ["## Files", ""] + [f"- `{k}`" for k in files] + [""]
    if any(f.endswith(".src") for f in files):
        L += ["The KRL program is a dry-run export for review, not a released robot program.", ""]
    atomic_write_text(out / "report.md", "\n".join(L))
    res.files["report.md"] = out / "report.md"
