"""The full-cell dry run (``casp dryrun``): placement, heatmap, the grip as a procedure,
collision-aware approach and retreat, timing, exports, 3-D preview and a go/no-go report.

Steps (each reported through ``progress``):

1. placement (:func:`casp_twin.placement.search.place`, or a ``placement.json`` of ``casp place``):
   robot, start pose, branch, capacity margins; the fixture point on the field's slot grid by
   default;
2. the collision world (:mod:`casp_twin.placement.world`): the cell, the other robots parked at
   their home configurations, the fixture, the specimen (from the fixture top into the upper
   jaw) and the upper jaw's open/closed geometry (:class:`casp_twin.placement.world.JawModel`);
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
from pathlib import Path

import numpy as np

from .errors import InputError
from .models.cell import slot_coordinates
from .models.poses import matrix_to_abc, pose_dict
from .outputs.files import atomic_write_text, dumps_strict
from .outputs.report import write_report, write_two_robot_report
from .placement.world import SPECIMEN_DIAMETER  # noqa: F401 (re-exported: the dry run's default diameter)
from .procedure import grip
from .procedure import two_robot as proc2
from .procedure.grip import _clearance, _deg, _objects, densify, segment_clearances  # noqa: F401 (densify: re-exported)
from .procedure.options import (  # noqa: F401 (re-exported: the dry run's public settings)
    CAPACITY_UNCERTAINTY,
    CLAMP_S,
    CLEAR_DISTANCE,
    DEFAULT_PROGRAM,
    INSERT_SPEED,
    OUTPUT_FILES,
    RELEASE_S,
    SEED_MAX,
    DryRunOptions,
    DryRunResult,
    check_options,
    output_names,
)


def _say(progress, msg: str) -> None:
    if progress is not None:
        progress(msg)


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

    p, data = _read_placement_json(path)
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


def _read_placement_json(path):
    """``(Path, the JSON object)`` of a ``--placement`` file (one or two robots)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as e:
        raise InputError(f"--placement {p}: cannot read ({e.strerror or e})") from None
    except ValueError as e:
        raise InputError(f"--placement {p}: not JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{p}: must be a placement.json of casp place --json (an object), got {type(data).__name__}")
    return p, data


def _abc_matrix(abc):
    from .models.poses import abc_to_matrix

    return abc_to_matrix(abc)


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
    if getattr(motion, "two_robot", None) is not None:  # a set-up of two robots
        return run_two_robot_dryrun(cell, motion, out_dir, opt, progress)
    # the directory is ours (new, empty, an earlier dry run's, or --force) and locked; stale
    # outputs of an earlier run are removed so they cannot pass for this run's
    with RunDir(out_dir, output_names(opt.program), command="casp dryrun", option="--out", force=opt.force) as rd:
        return _run_dryrun(cell, motion, rd.path, opt, progress, t_all, cell_file, motion_file)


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
    from .placement import place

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
        write_report(out, res, opt)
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
        att = grip.attempt(cell, motion, robots, cand, comps, opt, progress)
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
        write_report(out, res, opt)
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
        from .engines.preview import write_preview

        t1 = time.perf_counter()
        res.files["preview.html"] = write_preview(out / "preview.html", cell, robots, scene, traj, motion.name, opt.load_preview_s)
        stages["preview"] = time.perf_counter() - t1
    nums["run_s"] = time.perf_counter() - t_all
    if problems:
        res.reason = "; ".join(problems)
    else:
        res.ok = True
    write_report(out, res, opt)
    if opt.simulate:
        from .simulate import simulate_dryrun

        simulate_dryrun(res, cell, motion, robots, scene, opt, opt.sim, progress)
    return res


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


def _place(cell, motion, opt: DryRunOptions):
    """The set-up's placement (:func:`casp_twin.placement.place`, every mode): (SetupPlan
    candidates best first, the result's JSON, message). ``--robot`` names the robot taking
    robot_1's role, ``--prefer`` ranks by the fixture's (or the specimen's) distance to the
    point, ``--no-snap`` lets the fixture stand off the slot crossings; ``--placement FILE``
    re-verifies the file's placement (:func:`casp_twin.placement.setup_search.reverify`)."""
    from .placement import place
    from .placement.setup_search import reverify

    if opt.placement_file:
        p, data = _read_placement_json(opt.placement_file)
        res = reverify(cell, motion, data, safety=opt.safety, margin=opt.margin, source=p.name)
        if opt.robot and res.best is not None and res.best.parts[0].robot != opt.robot:
            raise InputError(f"{p}: robot_1's role is {res.best.parts[0].robot!r}, but --robot is {opt.robot!r}")
    else:
        res = place(cell, motion, robots=[opt.robot] if opt.robot else None, safety=opt.safety, margin=opt.margin,
                    prefer_xy=opt.prefer, snap=None if opt.snap else False)
    return res.setup_plans(cell, motion), res.to_json(cell), res.message


def run_two_robot_dryrun(cell, motion, out_dir, options: DryRunOptions | None = None, progress=print) -> DryRunResult:
    """The two-robot dry run of ``motion`` (with a ``two_robot`` block) in ``cell``, written
    into ``out_dir`` (:class:`casp_twin.outputs.files.RunDir` rules as the one-robot dry run).
    ``ok`` (GO) only when the placement is feasible, both robots' every phase keeps the
    clearance at common instants, and every timing check holds; else ``reason`` (NO-GO).
    ``placement`` is the chosen :class:`SetupPlan`, ``trajectory`` a dict robot name ->
    :class:`casp_twin.engines.timing.DryRunTrajectory` (both on one clock)."""
    from .models.cell import load_cell
    from .models.motion import load_motion
    from .outputs.files import RunDir

    opt = options or DryRunOptions()
    check_options(opt)
    if len(opt.program) + len("_robot_1") > 24:
        raise InputError(f"--program {opt.program!r}: a two-robot run writes {opt.program}_robot_1 and _robot_2, "
                         f"{len(opt.program) + 8} characters; KRL allows 24 (use at most 16)")
    t_all = time.perf_counter()
    if isinstance(cell, (str, Path)):
        cell = load_cell(cell)
    if isinstance(motion, (str, Path)):
        motion = load_motion(motion)
    if getattr(motion, "two_robot", None) is None:
        raise InputError(f"{motion.source or motion.name}: has no two_robot block; use casp_twin.dryrun.run_dryrun")
    if len(cell.robot_names) < 2:
        raise InputError(f"{cell.source or cell.name}: a two-robot motion needs a cell with two robots, it has {len(cell.robot_names)}")
    with RunDir(out_dir, proc2.output_names(opt.program), command="casp dryrun", option="--out", force=opt.force) as rd:
        return _run_two_robot(cell, motion, rd.path, opt, progress, t_all)


def _run_two_robot(cell, motion, out: Path, opt: DryRunOptions, progress, t_all) -> DryRunResult:
    from .placement.search import _cached_robot

    res = DryRunResult(False, "", out)
    nums = res.numbers
    nums.update({"motion": motion.name, "cell": cell.name, "seed": opt.seed, "mode": motion.two_robot.mode,
                 "options": {"safety": opt.safety, "margin_m": opt.margin, "clear_distance_m": opt.clear_distance,
                             "insert_speed_m_s": opt.insert_speed, "clamp_s": opt.clamp_s, "release_s": opt.release_s,
                             "period_s": opt.period, "export_period_s": opt.export_period}})
    _say(progress, f"[1/6] two-robot placement ({motion.two_robot.mode}) of {motion.name} in {cell.name} ...")
    t0 = time.perf_counter()
    plans, pjson, msg = _place(cell, motion, opt)
    stages = nums["stages_s"] = {"placement": time.perf_counter() - t0}
    nums["placement_message"] = msg
    robots = {pl.name: _cached_robot(pl) for pl in cell.robots}
    chosen, rejected = None, []
    for i, plan in enumerate(plans):
        tag = "best placement" if i == 0 else f"alternative {i}"
        _say(progress, f"      {tag}: " + ", ".join(f"{p.robot} {p.branch}" for p in plan.parts) + f", two-robot margin {plan.min_margin:.3f}")
        att = proc2.attempt(cell, motion, robots, plan, opt, progress)
        if isinstance(att, str) and plan.mode == "opposed":
            # no fixture: either robot can take the specimen by hand; the other inserts
            _say(progress, f"      {att}; trying {plan.robots[1]} first (it takes the specimen by hand, {plan.robots[0]} inserts)")
            alt = proc2.attempt(cell, motion, robots, plan, opt, progress, order=plan.robots[::-1])
            att = alt if not isinstance(alt, str) else f"{att}; {plan.robots[1]} first: {alt}"
        if isinstance(att, str):
            rejected.append({"candidate": tag, "reason": att})
            _say(progress, f"      rejected: {att}")
            continue
        chosen = (plan, att)
        break
    nums["rejected"] = rejected
    stages["dry_run"] = time.perf_counter() - t0 - stages["placement"]
    pj = {"placement_search": pjson}
    if chosen is not None:
        pj["two_robot_placement"] = chosen[0].to_json()
    atomic_write_text(out / "placement.json", dumps_strict(pj, indent=1))
    res.files["placement.json"] = out / "placement.json"
    if not plans:
        res.reason = f"no feasible two-robot placement: {msg or 'none found'}"
        write_two_robot_report(out, res, opt, None, None)
        return res
    if chosen is None:
        res.reason = f"none of the {len(plans)} feasible placements has a collision-free two-robot dry run; the best: {rejected[0]['reason']}"
        write_two_robot_report(out, res, opt, plans[0], None)
        return res
    plan, att = chosen
    res.placement = plan
    trajs, sync = att["trajs"], att["sync"]
    res.trajectory = trajs
    nums.update(att["numbers"])
    problems = list(att["problems"])
    # exports
    t1 = time.perf_counter()
    _say(progress, "[6/6] exports: both trajectories (CSV, JSON), both KRL programs, set-up sheet, report.md" + ("" if opt.simulate else ", preview.html") + " ...")
    files = _exports(out, cell, motion, robots, plan, trajs, sync, opt, att)
    res.files.update(files)
    stages["exports"] = time.perf_counter() - t1
    nums["run_s"] = time.perf_counter() - t_all
    if problems:
        res.reason = "; ".join(problems)
    else:
        res.ok = True
    write_two_robot_report(out, res, opt, plan, att)
    if opt.simulate:
        from .sim.two_robot import simulate_two_robot

        t1 = time.perf_counter()
        _say(progress, "[sim] the two-robot physics twin (PyBullet) ...")
        sim = None
        try:
            sim = simulate_two_robot(cell, motion, robots, plan, trajs, out, opt.sim, progress)
        finally:  # the preview in any case: with the simulated force when there is one
            t2 = time.perf_counter()
            res.files["preview.html"] = _preview(out, cell, motion, robots, plan, trajs, opt, (sim or {}).get("force_timeline"))
            stages["preview"] = time.perf_counter() - t2
        nums["simulation"] = sim
        stages["simulation"] = time.perf_counter() - t1 - stages["preview"]
        for k, v in (sim.get("files") or {}).items():
            res.files[k] = Path(v)
        if sim.get("ok") is False:  # as the one-robot dry run: a failed simulation is a NO-GO
            res.ok = False
            res.reason = "; ".join(r for r in (res.reason, f"simulation: {sim.get('reason')}") if r)
        write_two_robot_report(out, res, opt, plan, att)  # once more, with the simulation's section
    return res


def _exports(out, cell, motion, robots, plan, trajs, sync, opt, att) -> dict:
    from .outputs.two_robot import write_two_robot_exports

    files = write_two_robot_exports(out, cell, motion, robots, plan, trajs, sync, opt,
                                    clearance=att["ptp_clearance"] or None, preview=not opt.simulate)
    return {k: Path(v) for k, v in files.items()}


def _preview(out, cell, motion, robots, plan, trajs, opt, force_timeline) -> Path:
    from .outputs.two_robot import write_two_robot_preview

    return write_two_robot_preview(out / "preview.html", cell, robots, plan, trajs, f"casp-twin two-robot dry run: {motion.name}",
                                   float(opt.load_preview_s), force_timeline)
