"""The simulation step of a dry run, and ``casp simulate --run DIR``: the dynamics check (and
retiming), the physics replay of :mod:`casp_twin.sim`, then its files and report section
(:mod:`casp_twin.outputs.simulation`), the preview with the simulated force and the report
(:mod:`casp_twin.outputs.report`). The simulation computes; this module writes."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .errors import InputError
from .outputs.simulation import OUTPUT_FILES, force_timeline
from .sim.run import SimOptions, phases_from_samples, simulate


def _say(progress, msg):
    if progress is not None:
        progress(msg)


def run_files(out_dir, cell, motion, robots, robot_name: str, scene: dict, phases, meta: dict,
              options: SimOptions | None = None, progress=print, export_period: float | None = None):
    """Dynamics check (+ retiming), physics replay and outputs for one dry-run directory.

    Args:
        phases: the dry run's :class:`casp_twin.engines.timing.TimedPhase` list, in order.
        meta: the ``meta`` of ``trajectory.json`` (rewritten with the retimed motion if any).
        export_period: load-phase period of the rewritten trajectory files [s] (the dry run's
            ``export_period``; None: every sample of ``phases``, e.g. phases read back from files).

    Returns:
        (SimResult, RetimeReport, phases after retiming).
    """
    from .engines.timing import DryRunTrajectory, components_from_motion
    from .outputs.export import write_trajectory_csv, write_trajectory_json
    from .outputs.simulation import append_report, report_section, write_csv, write_json, write_plot
    from .sim.dynamics import dyn_params
    from .sim.retime import check_and_retime

    opt = options or SimOptions()
    out = Path(out_dir)
    for f in OUTPUT_FILES:
        if (out / f).is_file():
            (out / f).unlink()
    robot = robots[robot_name]
    dp = dyn_params(robot)
    period = float(phases[0].t[1] - phases[0].t[0]) if phases and phases[0].t.size > 1 else 0.012
    _say(progress, "[sim 1/3] dynamics check of the timed motion (eq. (1) vs effort limits) ...")
    new_phases, rep = check_and_retime(robot, dp, phases, period, retime=opt.retime)
    for k, chk in rep.checks.items():
        j = chk.worst_joint
        _say(progress, f"      {k}: peak torque ratio A{j + 1} {chk.ratio[j]:.3f} at t = {chk.at_s[j]:.2f} s"
             + (" (retimed)" if rep.segments.get(k) else ""))
    traj = DryRunTrajectory.concat(new_phases)
    if rep.retimed:
        write_trajectory_csv(out / "trajectory.csv", robot, traj, load_period=export_period)
        write_trajectory_json(out / "trajectory.json", robot, traj, meta=meta, load_period=export_period)
    refs = phases_from_samples(traj.t, traj.phase, traj.q)
    _say(progress, f"[sim 2/3] physics replay in PyBullet (step {1000 * opt.dt:g} ms, load {1000 * opt.load_dt:g} ms) ...")
    res = simulate(cell, robots, robot_name, scene, refs, motion, components_from_motion(motion), opt, progress)
    _say(progress, "[sim 3/3] simulation.csv, force_displacement.png, report section ...")
    res.files["simulation.csv"] = write_csv(out / "simulation.csv", res)
    res.files["force_displacement.png"] = write_plot(out / "force_displacement.png", res, title=f"simulated test: {motion.name}")
    res.files["simulation.json"] = write_json(out / "simulation.json", res, rep)
    if rep.failed:
        res.ok = False
        res.reason = "; ".join([r for r in (res.reason, *rep.failed) if r])
    append_report(out / "report.md", report_section(res, rep, robot))
    return res, rep, new_phases


def _preview_with_force(dry, cell, motion, robots, scene, phases, res, dry_options) -> None:
    """Write preview.html on the simulated (possibly retimed) motion with the simulated force in
    its overlay (the dry run leaves the preview to the simulation when it simulates)."""
    from .engines.preview import write_preview
    from .engines.timing import DryRunTrajectory

    scene = dict(scene, force_timeline=force_timeline(res))
    path = dry.out_dir / "preview.html"
    dry.files["preview.html"] = write_preview(path, cell, robots, scene, DryRunTrajectory.concat(phases), motion.name,
                                              dry_options.load_preview_s)


def simulate_dryrun(dry, cell, motion, robots, scene: dict, dry_options, options: SimOptions | None = None, progress=print):
    """The simulation step of ``casp dryrun`` on its in-memory objects (a DryRunResult ``dry``)."""
    from .outputs.report import write_report

    if dry.trajectory is None:
        return None
    res, rep, phases = run_files(dry.out_dir, cell, motion, robots, scene["robot"], scene, dry.trajectory.phases, dry.meta,
                                 options, progress, export_period=dry_options.export_period)
    t0 = time.perf_counter()
    _preview_with_force(dry, cell, motion, robots, scene, phases, res, dry_options)
    dry.numbers.setdefault("stages_s", {})["preview"] = time.perf_counter() - t0
    dry.numbers["simulation"] = {k: v for k, v in res.numbers.items() if k != "phases"} | {"phases": res.numbers["phases"], "ok": res.ok}
    dry.files.update(res.files)
    if not res.ok:
        dry.ok = False
        dry.reason = "; ".join(r for r in (dry.reason, f"simulation: {res.reason}") if r)
    section = (dry.out_dir / "report.md").read_text().partition("## Simulation")[1:]
    write_report(dry.out_dir, dry, dry_options)
    from .outputs.simulation import append_report

    append_report(dry.out_dir / "report.md", "".join(section))
    return res


def simulate_run_dir(run_dir, cell=None, motion=None, options: SimOptions | None = None, progress=print):
    """``casp simulate --run DIR``: the simulation alone on an existing dry-run directory.

    ``cell`` / ``motion``: files or objects; default: the files named in ``trajectory.json``'s meta.
    """
    from .engines.timing import TimedPhase
    from .models.cell import load_cell
    from .models.motion import load_motion
    from .models.robot import robot_for_placement

    d = Path(run_dir)
    tj = d / "trajectory.json"
    if not tj.is_file():
        if (d / "trajectory_robot_1.json").is_file():
            raise InputError(f"--run {d}: a two-robot dry run (trajectory_robot_1.json): casp simulate --run re-runs one-robot "
                             "dry runs only; run casp dryrun of the two-robot motion again (it simulates both robots)")
        raise InputError(f"--run {d}: no trajectory.json (not a casp dryrun directory)")
    try:
        data = json.loads(tj.read_text())
    except json.JSONDecodeError as e:
        raise InputError(f"{tj}: not valid JSON ({e.msg} at line {e.lineno})") from None
    for k in ("t", "phase", "q", "meta"):
        if k not in data:
            raise InputError(f"{tj}: field {k!r} is missing")
    meta = data["meta"]
    scene = meta.get("scene") or {}
    if "robot" not in scene:
        raise InputError(f"{tj}: meta.scene.robot is missing")
    cell = cell if cell is not None else meta.get("cell_file")
    motion = motion if motion is not None else meta.get("motion_file")
    if cell is None or motion is None:
        raise InputError(f"{tj}: meta names no cell_file / motion_file; pass --cell and --motion")
    if isinstance(cell, (str, Path)):
        cell = load_cell(cell)
    if isinstance(motion, (str, Path)):
        motion = load_motion(motion)
    robots = {pl.name: robot_for_placement(pl) for pl in cell.robots}
    if scene["robot"] not in robots:
        raise InputError(f"{tj}: robot {scene['robot']!r} is not in cell {cell.name} ({', '.join(robots)})")
    refs = phases_from_samples(data["t"], data["phase"], data["q"])
    phases = []
    from scipy.interpolate import CubicSpline

    for r in refs:
        tt = r.t - r.t[0]
        if tt.size >= 2:
            bc = "clamped" if r.name != "load" else "not-a-knot"
            sp = CubicSpline(tt, r.q, bc_type=bc if tt.size >= 4 else "natural")
            qd, qdd = sp(tt, 1), sp(tt, 2)
        else:
            qd = qdd = np.zeros_like(r.q)
        phases.append(TimedPhase(phase=r.name, t=tt, q=r.q, qd=qd, qdd=qdd))
    res, rep, _ = run_files(d, cell, motion, robots, scene["robot"], scene, phases, meta, options, progress)
    return res
