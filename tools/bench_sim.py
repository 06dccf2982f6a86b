"""Benchmark: the case-study simulation (casp dryrun with its PyBullet physics replay).

Runs ``casp_twin.dryrun.run_dryrun`` on the paper's tensile test (scenes/dual_cell.yaml,
scenes/motions/tensile_25kN.yaml) with the simulation at its default settings, once, and reports
simulated seconds per wall second per phase, the simulation's and the whole dry run's wall time
against the targets (case study end to end <= 60 s on 2 cores; load phase >= 200x real time).
Then, side by side in the same run, the first ``--window`` seconds of the load phase at 1 kHz and
at the default coarse load step: wall-time ratio and the largest force and torque differences
(the coarse step must not change the results).

    python tools/bench_sim.py [--window 10] [--json]

``--json`` keys: ``case_study_wall_s`` (casp dryrun end to end, simulation included),
``simulation_wall_s``, ``approach_rt_factor``, ``load_rt_factor``, ``retreat_rt_factor``
(simulated / wall seconds), ``load_step_s``, ``load_simulated_s``, ``termination``,
``static_agreement_relative``, ``coarse_vs_1khz`` {``speedup``, ``max_force_diff_N``,
``max_force_rel``, ``max_torque_diff_Nm``}, ``targets``, ``meets``, ``machine`` (tools/benchenv.py:
CPU, cores, 1-min load average before and after), versions. Absolute times depend on the machine's load; the ratios less.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from casp_twin.dryrun import DryRunOptions, run_dryrun  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from benchenv import load_average, machine, machine_line  # noqa: E402

CELL = ROOT / "scenes" / "dual_cell.yaml"
MOTION = ROOT / "scenes" / "motions" / "tensile_25kN.yaml"
TARGETS = {"case_study_wall_s": 60.0, "load_rt_factor": 200.0}


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("numpy", "pybullet", "scipy"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def _window(d: Path, seconds: float) -> dict:
    """The first ``seconds`` of the load phase at 1 kHz and at the default step, side by side."""
    from casp_twin.engines.timing import components_from_motion
    from casp_twin.models.cell import load_cell
    from casp_twin.models.motion import load_motion
    from casp_twin.models.robot import robot_for_placement
    from casp_twin.sim import SimOptions, phases_from_samples, simulate

    cell, motion = load_cell(CELL), load_motion(MOTION)
    data = json.loads((d / "trajectory.json").read_text())
    robots = {pl.name: robot_for_placement(pl) for pl in cell.robots}
    refs = [r for r in phases_from_samples(data["t"], data["phase"], data["q"]) if r.name == "load"]
    scene = data["meta"]["scene"]
    out = {}
    for dt in (0.001, SimOptions().load_dt):
        t0 = time.perf_counter()
        res = simulate(cell, robots, scene["robot"], scene, refs, motion, components_from_motion(motion),
                       SimOptions(load_dt=dt, load_limit_s=seconds), progress=None)
        out[dt] = (time.perf_counter() - t0, res.columns)
    (w_fine, fine), (w_coarse, coarse) = out[0.001], out[SimOptions().load_dt]
    t = coarse["t"][1:]
    f_fine = np.interp(t, fine["t"], fine["f_along"])
    tau_fine = np.array([np.interp(t, fine["t"], fine["tau"][:, j]) for j in range(6)]).T
    df = float(np.abs(coarse["f_along"][1:] - f_fine).max())
    return {"window_s": seconds, "wall_1khz_s": w_fine, "wall_coarse_s": w_coarse, "speedup": w_fine / w_coarse,
            "max_force_diff_N": df, "max_force_rel": df / float(np.abs(f_fine).max()),
            "max_torque_diff_Nm": float(np.abs(coarse["tau"][1:] - tau_fine).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=10.0, help="seconds of load phase for the 1 kHz comparison")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    load0 = load_average()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_dryrun(CELL, MOTION, tmp, DryRunOptions(seed=0), progress=None)
        wall = time.perf_counter() - t0
        sim = res.numbers["simulation"]
        win = _window(Path(tmp), a.window)
    ph = sim["phases"]
    out = {
        "case_study_wall_s": wall,
        "simulation_wall_s": sim["wall_s"],
        **{f"{k}_rt_factor": v["rt_factor"] for k, v in ph.items()},
        "load_step_s": ph["load"]["step_s"],
        "load_simulated_s": ph["load"]["simulated_s"],
        "termination": sim["termination"],
        "static_agreement_relative": sim["static_agreement"]["max_relative"],
        "coarse_vs_1khz": win,
        "targets": TARGETS,
        "meets": {"case_study_wall_s": wall <= TARGETS["case_study_wall_s"], "load_rt_factor": ph["load"]["rt_factor"] >= TARGETS["load_rt_factor"]},
        "machine": machine(load0),
        "versions": _versions(),
    }
    if a.json:
        print(json.dumps(out, indent=1, default=str))
        return 0
    print(f"case study end to end (casp dryrun with simulation): {wall:.1f} s (target {TARGETS['case_study_wall_s']:g} s), simulation {sim['wall_s']:.1f} s")
    for k, v in ph.items():
        print(f"  {k:9s} step {1000 * v['step_s']:g} ms: {v['simulated_s']:.1f} s simulated, {v['rt_factor']:.0f}x real time")
    term = sim["termination"]
    if term:
        print(f"  ended by set {term['set']} ({term['criteria']}) at {term['t_s']:.1f} s of the load path")
    print(f"load step {1000 * ph['load']['step_s']:g} ms vs 1 ms over the first {a.window:g} s: {win['speedup']:.0f}x faster, "
          f"force differs by at most {win['max_force_diff_N']:.3g} N ({100 * win['max_force_rel']:.3g} %), torques by {win['max_torque_diff_Nm']:.3g} N*m")
    print(machine_line(out["machine"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
