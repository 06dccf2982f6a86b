"""The exporter of a dry run: every file a set-up of one robot or several writes from its plan,
through one path (:func:`write_exports`):

* the trajectory files (:mod:`casp_twin.outputs.trajectory`): ``trajectory.csv/.json`` for one
  robot, ``trajectory_robot_1.csv/.json``, ``trajectory_robot_2.csv/.json`` for two, every file
  with the same rows on the dry run's one clock; with several robots the JSON ``meta.two_robot``
  says which robot, its role, the mode, the synchronisation points and the other robot's file;
* each robot's KRL program (:mod:`casp_twin.outputs.krl`, text :mod:`casp_twin.outputs.krl_text`):
  ``NAME.src/.dat`` for one robot, ``NAME_robot_1.src/.dat``, ``NAME_robot_2.src/.dat`` for two
  (with the sync points as named signals, :mod:`casp_twin.outputs.krl_sync`);
* the set-up sheet ``setup.png``/``setup.pdf`` (:mod:`casp_twin.outputs.setup_sheet`);
* ``preview.html`` (:mod:`casp_twin.outputs.preview`), unless the simulation writes it later with
  the simulated force.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .files import robot_file, robot_role
from .krl import check_set_up, krl_programs
from .krl_text import write_krl_program
from .trajectory import LOAD_EXPORT_PERIOD, write_trajectories


def export_names(program: str = "casp_dryrun", n_robots: int = 2) -> tuple[str, ...]:
    """Every file :func:`write_exports` writes for a set-up of ``n_robots`` robots."""
    out = []
    for i in range(n_robots):
        out += [robot_file("trajectory", n_robots, i, ".csv"), robot_file("trajectory", n_robots, i, ".json"),
                robot_file(program, n_robots, i, ".src"), robot_file(program, n_robots, i, ".dat")]
    return tuple(out) + ("setup.png", "setup.pdf", "preview.html")


def _jsonable(v):
    """``v`` with numpy arrays and scalars as lists and numbers (a mode's ``info`` may hold them)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _set_up_meta(plan, names: list[str], sync, programs: dict) -> dict:
    """Robot name -> what its trajectory JSON adds to the dry run's metadata in a set-up of several
    robots: its ``two_robot`` block (mode, role, the other robot and its file, its KRL program,
    the clock, the sync points) and the set-up's ``placement``."""
    sync_json = [{"name": s.name, "t_s": float(s.t), "waits": list(s.waits), "text": s.text} for s in sync]
    placement = _jsonable(plan.to_json())
    out = {}
    for i, n in enumerate(names):
        j = 1 - i
        out[n] = {
            "two_robot": {
                "mode": plan.mode, "robot": n, "role": robot_role(i), "other": names[j],
                "other_file": robot_file("trajectory", len(names), j, ".json"), "krl_program": programs[n].name,
                "clock": "common: row k of both trajectory files is the same instant",
                "sync": sync_json,
            },
            "placement": placement,
        }
    return out


def write_exports(out_dir, cell, motion, robots: dict, plan, trajs: dict, sync, options, meta: dict | None = None,
                  clearance: dict | None = None, preview: bool = True, scene: dict | None = None,
                  force_timeline=None, sheet: bool = True) -> dict[str, Path]:
    """Write every export of a set-up's dry run into ``out_dir`` (module doc); returns file name -> path.

    Args:
        cell, motion: the :class:`casp_twin.models.cell.Cell` and :class:`casp_twin.models.motion.Motion`.
        robots: robot name -> :class:`casp_twin.models.robot.Robot` for every robot of the cell (the
            preview draws them all; those of ``plan.robots`` run the test).
        plan: the chosen :class:`casp_twin.models.setup.SetupPlan` (one robot:
            :func:`casp_twin.placement.world.to_setup_plan`).
        trajs: robot name -> :class:`casp_twin.engines.timing.DryRunTrajectory`, all on one clock;
            phases from approach, insert, clamp, wait, load, release, depart, retreat.
        sync: the :class:`casp_twin.models.setup.SyncPoint` list (empty for one robot); every point
            must fall on a phase boundary of every robot (within 1.5 periods) or inside a ``wait``.
        options: :class:`casp_twin.procedure.options.DryRunOptions` (``program``, ``export_period``,
            ``krl_*``, ``krl_sync_io``, ``load_preview_s``, ``velocity_scale``, ``margin``, ``seed``,
            ``planner``).
        meta: the dry run's metadata, in every robot's trajectory JSON (``meta``); with several
            robots each file adds its ``two_robot`` block and the set-up's ``placement``.
        clearance: robot name -> {``approach``/``retreat``: (W-1,) segment clearances [m]} for
            C_PTP approximation, or None (exact stops).
        preview: write ``preview.html`` (False: the simulation writes it with the simulated force).
        scene: a set-up of one robot: the dry run's preview scene (``meta["scene"]`` by default).
        force_timeline: the simulated force for the preview's overlay, or None (nominal).
        sheet: write the set-up sheet (False: the caller has written it).
    """
    from .preview import write_preview
    from .setup_sheet import write_setup_sheet

    names, sync = check_set_up(plan, trajs, sync)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    progs = krl_programs(cell, motion, robots, plan, trajs, sync, options, clearance)
    per = {n: meta for n in names}
    if len(names) > 1:
        per = {n: {**meta, **extra} for n, extra in _set_up_meta(plan, names, sync, progs).items()}
    files = write_trajectories(out, robots, plan, trajs, per, getattr(options, "export_period", LOAD_EXPORT_PERIOD))
    for n in names:
        src, dat = write_krl_program(out, progs[n])
        files[src.name], files[dat.name] = src, dat
    if sheet:
        page = write_setup_sheet(out, cell, plan, motion, sync=sync, programs=[p.name for p in progs.values()])
        files["setup.png"], files["setup.pdf"] = page["setup.png"], page["setup.pdf"]
    if preview:
        title = f"casp-twin dry run: {motion.name}" if len(names) == 1 else f"casp-twin two-robot dry run: {motion.name}"
        files["preview.html"] = write_preview(out / "preview.html", cell, robots, plan, trajs, title,
                                              float(getattr(options, "load_preview_s", 6.0)), force_timeline,
                                              scene=scene if scene is not None else meta.get("scene"))
    return files
