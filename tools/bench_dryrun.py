"""Benchmark: the case-study dry run end to end (casp dryrun), and the timing kernel on its own.

Runs ``casp_twin.dryrun.run_dryrun`` on the paper's tensile test (scenes/dual_cell.yaml,
scenes/motions/tensile_25kN.yaml) ``--repeat`` times with the same seed into a temporary
directory and reports the median and p95 wall time per stage and in total against the CI
target (the case-study dry run completes in at most 60 s on 2 cores); then times the load-path
timing alone (100,000 samples of 12 ms: 20 min of motion at 5 mm/min, IK on the branch, FK
speed check) and the trajectory CSV export.

Import profile (issue 11.4): fresh interpreters, one after another in this run (CPU = user +
system of the child): the bare interpreter, ``import casp_twin.dryrun``, and each engine the
dry run loads on the way (FCL, OMPL, Ruckig, scipy, matplotlib, meshcat) on its own, with its
share of the median run's wall time.

    python tools/bench_dryrun.py [--repeat 3] [--seed 0] [--no-imports] [--json]

``--json`` prints one object: ``median_s``, ``p95_s``, ``target_s``, ``ratio`` (target /
median, >= 1 meets it), ``stages_median_s``, ``load_timing_s``, ``load_samples``,
``realtime_factor`` (motion seconds timed per wall second), ``csv_mb_per_s``, ``writers``
(the trajectory CSV/JSON writers against row-by-row reference writers on the full-rate load
phase, side by side: ``csv_ratio``, ``json_ratio``, and the rows the default 0.12 s load period
writes), versions, CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from benchenv import load_average, machine, machine_line  # noqa: E402

from casp_twin.dryrun import DryRunOptions, run_dryrun  # noqa: E402

TARGET_S = 60.0
CELL = ROOT / "scenes" / "dual_cell.yaml"
MOTION = ROOT / "scenes" / "motions" / "tensile_25kN.yaml"


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("numpy", "ruckig", "meshcat", "python-fcl", "ompl"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


IMPORTS = {
    "casp_twin.dryrun": "import casp_twin.dryrun",
    "fcl (collision)": "import fcl",
    "ompl (planning)": "from ompl import base, geometric",
    "ruckig (timing)": "import ruckig",
    "scipy (rotations, KD-tree)": "import scipy.spatial.transform",
    "matplotlib (heatmap, set-up sheet)": "import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot",
    "meshcat (preview)": "import meshcat, meshcat.geometry, meshcat.animation",
}


def _child_cpu(code: str) -> float | None:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        return None
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def import_profile(rounds: int = 3) -> dict:
    """Median CPU [s] of each import in a fresh interpreter, the bare interpreter subtracted."""
    runs = {k: [] for k in ["interpreter", *IMPORTS]}
    for _ in range(rounds):  # interleaved, so a load change hits every entry alike
        runs["interpreter"].append(_child_cpu("pass"))
        for k, code in IMPORTS.items():
            runs[k].append(_child_cpu(code))
    base = float(np.median(runs["interpreter"]))
    out = {"interpreter_cpu_s": base}
    for k in IMPORTS:
        v = [x for x in runs[k] if x is not None]
        out[k] = max(0.0, float(np.median(v)) - base) if v else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-imports", action="store_true", help="skip the import profile (fresh interpreters)")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        ap.error("--repeat must be >= 1")

    load0 = load_average()
    totals, stages, ok = [], [], True
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.repeat):
            t0 = time.perf_counter()
            res = run_dryrun(CELL, MOTION, Path(tmp) / f"run{k}", DryRunOptions(seed=a.seed), progress=None)
            totals.append(time.perf_counter() - t0)
            stages.append(res.numbers.get("stages_s", {}))
            ok &= res.ok
        csv = Path(tmp) / "run0" / "trajectory.csv"
        csv_mb = csv.stat().st_size / 1e6 if csv.exists() else 0.0

        # the timing kernel alone, on the chosen placement of the last run
        from casp_twin.engines.timing import (
            DryRunTrajectory,
            TimingLimits,
            check_limits,
            components_from_motion,
            time_motion,
        )
        from casp_twin.outputs.trajectory import write_trajectory_csv

        cand = res.placement.best if res.placement is not None else None
        robot = None
        t_load = n_load = t_csv = None
        writers = None
        if cand is not None and res.trajectory is not None:
            from casp_twin.models.cell import load_cell
            from casp_twin.models.motion import load_motion
            from casp_twin.models.robot import robot_for_placement

            robot = robot_for_placement(load_cell(CELL).robot(cand.robot))
            lim = TimingLimits.for_robot(robot)
            comps = components_from_motion(load_motion(MOTION))
            t0 = time.perf_counter()
            ph = time_motion(robot, cand.T_base_start, cand.q_start, cand.branch, comps, lim)
            rep = check_limits(robot, ph, lim)
            t_load = time.perf_counter() - t0
            n_load = int(ph.q.shape[0])
            ok &= rep.ok
            t0 = time.perf_counter()
            write_trajectory_csv(Path(tmp) / "load.csv", robot, DryRunTrajectory.concat([ph]))
            t_csv = time.perf_counter() - t0
            csv_load_mb = (Path(tmp) / "load.csv").stat().st_size / 1e6
            writers = _writer_ratios(robot, DryRunTrajectory.concat([ph]), Path(tmp))

    med = float(np.median(totals))
    p95 = float(np.percentile(totals, 95))
    imp = None if a.no_imports else import_profile()
    keys = sorted({k for s in stages for k in s})
    st_med = {k: float(np.median([s.get(k, 0.0) for s in stages])) for k in keys}
    out = {
        "runs": a.repeat,
        "seed": a.seed,
        "all_ok": bool(ok),
        "median_s": med,
        "p95_s": p95,
        "target_s": TARGET_S,
        "ratio": TARGET_S / med if med > 0 else None,
        "stages_median_s": st_med,
        "load_timing_s": t_load,
        "load_samples": n_load,
        "realtime_factor": (n_load - 1) * 0.012 / t_load if t_load else None,
        "csv_mb_per_s": csv_load_mb / t_csv if t_csv else None,
        "trajectory_csv_mb": csv_mb,
        "writers": writers if t_csv else None,
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "versions": _versions(),
        "machine": machine(load0),
        **({"imports_cpu_s": imp, "imports_share_of_run": {k: v / med for k, v in imp.items() if v is not None and k != "interpreter_cpu_s"}}
           if imp else {}),
    }
    if a.json:
        print(json.dumps(out))
        return 0 if ok else 1
    print(f"casp dryrun, case study, {a.repeat} runs, seed {a.seed}: all ok = {ok}")
    print(f"  total  median {med:.2f} s   p95 {p95:.2f} s   target <= {TARGET_S:.0f} s   ratio target/median {out['ratio']:.1f}x")
    for k, v in st_med.items():
        print(f"  {k:26s} {v:7.2f} s")
    if t_load:
        print(f"  load-path timing alone: {n_load} samples in {t_load:.2f} s "
              f"({out['realtime_factor']:.0f}x faster than the motion itself)")
        print(f"  CSV export: {out['csv_mb_per_s']:.1f} MB/s (trajectory.csv {csv_mb:.1f} MB)")
    if writers:
        w = writers
        print(f"  trajectory writers, {w['samples']} load samples at full rate, side by side: CSV {w['csv_ratio']:.1f}x, "
              f"JSON {w['json_ratio']:.1f}x faster than row-by-row Python writers; the default 0.12 s load period "
              f"writes {w['decimated_rows']} rows")
    if imp:
        print(f"  imports, fresh interpreter each, CPU above the bare interpreter ({imp['interpreter_cpu_s']:.3f} s); share of the median run:")
        for k, v in imp.items():
            if k != "interpreter_cpu_s":
                print(f"    {k:36s} " + (f"{v:6.3f} s  {v / med:6.1%}" if v is not None else "  n/a"))
    print(f"  {machine_line(out['machine'])}; {out['versions']}")
    return 0 if ok else 1


def _writer_ratios(robot, traj, tmp: Path, rounds: int = 3) -> dict:
    """The vectorised trajectory writers against row-by-row reference writers (one f-string per
    CSV row; json.dumps of Python lists), the same rows and rounding, interleaved ``rounds``
    times; the ratios are reference time / vectorised time (medians)."""
    import json as _json

    from casp_twin.outputs.trajectory import (
        CSV_COLUMNS,
        export_rows,
        tcp_table,
        write_trajectory_json,
    )

    def csv_rows(path):
        tcp = tcp_table(robot, traj.q)
        num = np.column_stack([traj.q, tcp])
        fmt = ["%.9f"] * 9 + ["%.6f"] * 3
        with path.open("w") as fh:
            fh.write(",".join(CSV_COLUMNS) + "\n")
            fh.write("\n".join(f"{traj.t[k]:.3f},{traj.phase[k]}," + ",".join(f % v for f, v in zip(fmt, num[k], strict=True))
                               for k in range(traj.t.size)) + "\n")

    def json_lists(path):
        tcp = tcp_table(robot, traj.q)
        path.write_text(_json.dumps({"t": np.round(traj.t, 3).tolist(), "phase": [str(p) for p in traj.phase],
                                     "q": np.round(traj.q, 9).tolist(), "xyz": np.round(tcp[:, :3], 9).tolist(),
                                     "abc_deg": np.round(tcp[:, 3:], 6).tolist()}, separators=(",", ":")))

    from casp_twin.outputs.trajectory import write_trajectory_csv

    times: dict = {k: [] for k in ("csv", "csv_ref", "json", "json_ref")}
    for _ in range(rounds):
        for k, f in (("csv", lambda p: write_trajectory_csv(p, robot, traj)), ("csv_ref", csv_rows),
                     ("json", lambda p: write_trajectory_json(p, robot, traj)), ("json_ref", json_lists)):
            t0 = time.perf_counter()
            f(tmp / f"w_{k}")
            times[k].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {"samples": int(traj.t.size), "median_s": med, "csv_ratio": med["csv_ref"] / med["csv"],
            "json_ratio": med["json_ref"] / med["json"], "decimated_rows": int(export_rows(traj, 0.12).size)}


if __name__ == "__main__":
    sys.exit(main())
