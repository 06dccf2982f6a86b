"""Benchmark: placement time of the paper's case study (tensile_25kN on the dual cell).

Times the public API ``casp_twin.placement.search.place`` on demand and with a prebuilt force-torque
map (built once here with ``casp_twin.forcemap.store.build_slice_map`` unless ``--map`` names one),
cold (first call in the process: robot models and IK set-up included) and warm (median and p95
of ``--repeat`` calls). Accuracy next to time: the best minimum margin of each mode and the
paper's start point. Target (issue 4): on-demand placement <= 1 s on 2 cores.

Process profile (issue 11.4, ``casp place`` <= 1.5 s of CPU): fresh interpreters, measured
one after another in this run (CPU = user + system from ``getrusage`` of the children): the
bare interpreter, the imports ``casp place`` needs, and the whole ``casp place`` command;
their ratios; the slowest top-level imports (``python -X importtime``); and which heavy
engines the command loads (meshcat, matplotlib, pybullet, ompl must not be among them).

Two-robot placement (issue 12.7; target: the shared 60 kN pull on demand <= 2 s median on
2 cores): every entry of :data:`TWO_ROBOT_CASES` (the shared pull with the optimal split and
with a fixed 50/50 split; modes opposed and independent once their placement modules exist),
timed like the case study in this process (cold, median, p95 of ``--repeat``) and as a whole
``casp place`` process (CPU and wall, median of ``--process-rounds``), each next to the
one-robot case study (ratio). Then the planning of 50 seeded two-robot start/goal pairs
(target 100 %, median <= 1 s), when ``casp_twin.procedure.sync.bench_pairs`` exists.

    python tools/bench_place.py [--repeat 5] [--map-step 0.02] [--map MAP] [--no-profile]
        [--no-two-robot] [--process-rounds 3] [--no-planning] [--pairs 50] [--json]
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

from casp_twin.models.cell import BUNDLED_CELL, load_cell  # noqa: E402
from casp_twin.models.motion import load_motion  # noqa: E402
from casp_twin.placement.search import evaluate_start, place  # noqa: E402

TARGET_S = 1.0
COMMAND_TARGET_CPU_S = 1.5  # issue 11.4: the whole `casp place` process
TWO_ROBOT_TARGET_S = 2.0  # issue 12.7: on-demand placement of the shared 60 kN pull, median
PLANNING_TARGET_S = 1.0  # issue 12.7: median planning time of one two-robot start/goal pair
MOTIONS = ROOT / "scenes" / "motions"
CLI_TOP = 5  # `casp place --top` default

#: The two-robot placements timed: one entry per case. ``module``/``function``: the placement
#: (called as ``function(cell, motion, top_k=5)`` as ``casp place`` does by default, a result
#: with ``.to_json()``); ``motion``: a bundled
#: file, or None for the first bundled motion (by name) whose ``two_robot.mode`` is ``mode``;
#: ``edit``: fields merged into the motion's YAML (the process run gets a temporary copy).
#: A case whose module or function does not exist yet is skipped with a note.
TWO_ROBOT_CASES = [
    {"key": "shared", "label": "shared, optimal split", "module": "casp_twin.placement.shared", "function": "place_shared",
     "mode": "shared", "motion": "tensile_60kN_shared.yaml", "edit": None},
    {"key": "shared_5050", "label": "shared, fixed 50/50", "module": "casp_twin.placement.shared", "function": "place_shared",
     "mode": "shared", "motion": "tensile_60kN_shared.yaml", "edit": {"two_robot": {"split": [0.5, 0.5]}}},
    {"key": "opposed", "label": "opposed", "module": "casp_twin.placement.opposed", "function": "place_opposed",
     "mode": "opposed", "motion": None, "edit": None},
    {"key": "independent", "label": "independent", "module": "casp_twin.placement.independent",
     "function": "place_independent", "mode": "independent", "motion": None, "edit": None},
]
HEAVY = ("meshcat", "matplotlib", "pybullet", "ompl", "fcl", "ruckig", "scipy", "trimesh")


def _child_cpu(argv) -> tuple[float, str]:
    """CPU seconds (user + system) of one child process, and its stderr."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT)
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(argv)} exited {p.returncode}: {p.stderr.strip()[-300:]}")
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), p.stderr + p.stdout


def process_profile(motion_path: str, rounds: int = 3) -> dict:
    """Interpreter / imports / whole-command CPU of `casp place`, interleaved over ``rounds``."""
    py = sys.executable
    cmd = ["-m", "casp_twin.cli", "place", "--cell", str(BUNDLED_CELL), "--motion", motion_path]
    imports = "import casp_twin.cli, casp_twin.models.cell, casp_twin.models.motion, casp_twin.placement.search"
    probe = ("import sys, contextlib, io\nfrom casp_twin.cli import main\n"
             "with contextlib.redirect_stdout(io.StringIO()):\n    main(sys.argv[1:])\n"
             f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))")
    runs = {"interpreter": [], "imports": [], "command": []}
    for _ in range(rounds):
        runs["interpreter"].append(_child_cpu([py, "-c", "pass"])[0])
        runs["imports"].append(_child_cpu([py, "-c", imports])[0])
        runs["command"].append(_child_cpu([py, *cmd])[0])
    med = {k: float(np.median(v)) for k, v in runs.items()}
    _, err = _child_cpu([py, "-X", "importtime", *cmd])
    tops = []
    for ln in err.splitlines():
        parts = ln.split("|")
        if ln.startswith("import time:") and len(parts) == 3 and not parts[2].startswith("  ") and parts[1].strip().isdigit():
            tops.append((int(parts[1]) / 1e6, parts[2].strip()))
    tops.sort(reverse=True)
    _, loaded = _child_cpu([py, "-c", probe, *cmd[2:]])
    return {
        "interpreter_cpu_s": med["interpreter"],
        "imports_cpu_s": med["imports"],
        "command_cpu_s": med["command"],
        "imports_share_of_command": med["imports"] / med["command"],
        "placement_cpu_s": med["command"] - med["imports"],
        "command_target_cpu_s": COMMAND_TARGET_CPU_S,
        "ratio_command_to_target": med["command"] / COMMAND_TARGET_CPU_S,
        "slowest_top_level_imports_s": [[name, round(t, 4)] for t, name in tops[:6]],
        "heavy_modules_loaded": loaded.strip().splitlines()[-1].split() if loaded.strip() else [],
        "profile_rounds": rounds,
    }


def _timed(fn, repeat):
    t0 = time.perf_counter()
    first = fn()
    cold = time.perf_counter() - t0
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts = np.array(ts)
    return first, cold, float(np.median(ts)), float(np.percentile(ts, 95))


def _merge(data: dict, edit: dict) -> dict:
    for k, v in edit.items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            _merge(data[k], v)
        else:
            data[k] = v
    return data


def _motion_of_mode(mode: str) -> Path | None:
    """The first bundled motion (by file name) whose two_robot block has this mode."""
    import yaml

    for path in sorted(MOTIONS.glob("*.yaml")):
        try:
            d = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError):
            continue
        if isinstance(d, dict) and isinstance(d.get("two_robot"), dict) and d["two_robot"].get("mode") == mode:
            return path
    return None


def _process_time(argv, rounds: int) -> tuple[float, float]:
    """Median CPU (user + system) and wall seconds of ``rounds`` child processes."""
    cpu, wall = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        c, _ = _child_cpu(argv)
        wall.append(time.perf_counter() - t0)
        cpu.append(c)
    return float(np.median(cpu)), float(np.median(wall))


def two_robot_bench(cell, case: dict, repeat: int, rounds: int, tmpdir: Path) -> dict:
    """One entry of :data:`TWO_ROBOT_CASES`: in-process cold / median / p95 and the whole
    ``casp place`` process; ``{"skipped": why}`` when its placement is not built yet."""
    import importlib

    import yaml

    from casp_twin.models.motion import Motion

    try:
        fn = getattr(importlib.import_module(case["module"]), case["function"], None)
    except ImportError as e:
        return {"skipped": f"{case['module']} not importable ({e})"}
    if fn is None:
        return {"skipped": f"{case['module']}.{case['function']} does not exist yet"}
    path = MOTIONS / case["motion"] if case["motion"] else _motion_of_mode(case["mode"])
    if path is None or not path.exists():
        return {"skipped": f"no bundled motion of two_robot mode {case['mode']}"}
    if case["edit"]:
        data = _merge(yaml.safe_load(path.read_text()), case["edit"])
        path = tmpdir / f"{path.stem}_{case['key']}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        motion = Motion.from_dict(data, source=str(path))
    else:
        motion = load_motion(path)
    cpu_runs: list[float] = []

    def run():
        c0 = time.process_time()
        r = fn(cell, motion, top_k=CLI_TOP)
        cpu_runs.append(time.process_time() - c0)
        return r

    res, cold, med, p95 = _timed(run, repeat)
    cpu_med = float(np.median(cpu_runs[1:])) if len(cpu_runs) > 1 else cpu_runs[0]
    j = res.to_json()
    cmd = [sys.executable, "-m", "casp_twin.cli", "place", "--cell", str(BUNDLED_CELL), "--motion", str(path)]
    cpu, wall = _process_time(cmd, rounds) if rounds > 0 else (None, None)
    return {"label": case["label"], "motion": motion.name, "motion_file": str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name),
            "cold_s": cold, "place_s": med, "place_p95_s": p95, "place_cpu_s": cpu_med, "process_cpu_s": cpu, "process_wall_s": wall,
            "feasible": bool(j.get("feasible")), "min_margin": j.get("min_margin"), "stats": j.get("stats", {})}


def planning_hook(cell, n: int) -> tuple[dict | None, str]:
    """``casp_twin.procedure.sync.bench_pairs`` on ``n`` seeded two-robot start/goal pairs, or
    (None, why not) while two-robot planning is not built."""
    import importlib
    import inspect

    try:
        plan = importlib.import_module("casp_twin.procedure.sync")
    except ImportError as e:
        return None, f"casp_twin.procedure.sync not built yet ({e})"
    fn = getattr(plan, "bench_pairs", None)
    if fn is None:
        return None, "casp_twin.procedure.sync.bench_pairs does not exist yet"
    params = inspect.signature(fn).parameters
    kw = {k: v for k, v in (("cell", cell), ("n", n), ("seed", 0)) if k in params}
    return fn(**kw), ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--map", default=None, help="an existing map (default: build a slice map at --map-step)")
    ap.add_argument("--map-step", type=float, default=0.02, help="grid of the map built here [m]")
    ap.add_argument("--motion", default=str(ROOT / "scenes" / "motions" / "tensile_25kN.yaml"))
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-profile", action="store_true", help="skip the process profile (fresh interpreters)")
    ap.add_argument("--no-two-robot", action="store_true", help="skip the two-robot placements")
    ap.add_argument("--process-rounds", type=int, default=3, help="whole `casp place` processes per two-robot case (0: none)")
    ap.add_argument("--no-planning", action="store_true", help="skip the two-robot planning pairs")
    ap.add_argument("--pairs", type=int, default=50, help="seeded two-robot start/goal pairs to plan")
    args = ap.parse_args(argv)
    load0 = load_average()
    prof = None if args.no_profile else process_profile(args.motion)

    cell = load_cell(BUNDLED_CELL)
    motion = load_motion(args.motion)
    od, od_cold, od_med, od_p95 = _timed(lambda: place(cell, motion), args.repeat)

    from casp_twin.forcemap.store import ForceMap, build_slice_map
    from casp_twin.models.robot import robot_for_placement

    tmp = None
    build_s = None
    if args.map is None:
        tmp = tempfile.TemporaryDirectory()
        map_path = Path(tmp.name) / "case_study.sqlite"
        robot = robot_for_placement(cell.robot("robot_1"))
        t0 = time.perf_counter()
        build_slice_map(robot, map_path, motion.z_interval[0], tuple(motion.load_paths[0].abc_deg), step=args.map_step)
        build_s = time.perf_counter() - t0
    else:
        map_path = Path(args.map)
    fm = ForceMap.open(map_path)
    mp, mp_cold, mp_med, mp_p95 = _timed(lambda: place(cell, motion, force_map=fm), args.repeat)
    fm.close()
    paper = evaluate_start(cell, motion, "robot_1", (0.50, 1.56, 1.30))

    two: dict = {}
    plan, plan_note = None, "skipped (--no-planning)"
    if not args.no_two_robot:
        with tempfile.TemporaryDirectory() as td:
            for case in TWO_ROBOT_CASES:
                two[case["key"]] = two_robot_bench(cell, case, args.repeat, args.process_rounds, Path(td))
    if not args.no_planning:
        plan, plan_note = planning_hook(cell, args.pairs)

    out = {
        "motion": motion.name,
        "on_demand_cold_s": od_cold,
        "on_demand_median_s": od_med,
        "on_demand_p95_s": od_p95,
        "map_cold_s": mp_cold,
        "map_median_s": mp_med,
        "map_p95_s": mp_p95,
        "map_build_s": build_s,
        "map_step_m": args.map_step if args.map is None else None,
        "map_rows": mp.stats.get("map_rows"),
        "map_rows_after_eq7": mp.stats.get("map_prefilter_eq7"),
        "target_s": TARGET_S,
        "ratio_on_demand_to_target": od_med / TARGET_S,
        "ratio_map_to_on_demand": mp_med / od_med,
        "meets_target": bool(od_p95 <= TARGET_S),
        "best_min_margin_on_demand": od.best.min_margin if od.best else None,
        "best_robot_on_demand": od.best.robot if od.best else None,
        "best_xyz_on_demand": [float(v) for v in od.best.T_base_start[:3, 3]] if od.best else None,
        "best_min_margin_map": mp.best.min_margin if mp.best else None,
        "paper_point_start_margin": paper[0].path[0].margin if paper else None,
        "paper_point_min_margin": paper[0].min_margin if paper else None,
        "start_configs_on_demand": od.stats.get("start_configs"),
        "screened_on_demand": od.stats.get("screened"),
        "verified_on_demand": od.stats.get("verified"),
        "repeat": args.repeat,
        "cpu": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": machine(load0),
        **({"profile": prof} if prof else {}),
        "two_robot_target_s": TWO_ROBOT_TARGET_S,
    }
    one_cpu = prof["command_cpu_s"] if prof else None
    for key, r in two.items():
        p = f"two_robot_{key}"
        if "skipped" in r:
            out[f"{p}_skipped"] = r["skipped"]
            continue
        out.update({f"{p}_place_s": r["place_s"], f"{p}_place_p95_s": r["place_p95_s"], f"{p}_cold_s": r["cold_s"],
                    f"{p}_place_cpu_s": r["place_cpu_s"],
                    f"{p}_process_cpu_s": r["process_cpu_s"], f"{p}_process_wall_s": r["process_wall_s"],
                    f"{p}_ratio_to_one_robot": r["place_s"] / od_med,
                    f"{p}_process_cpu_ratio_to_one_robot": (r["process_cpu_s"] / one_cpu) if one_cpu and r["process_cpu_s"] else None,
                    f"{p}_feasible": r["feasible"], f"{p}_min_margin": r["min_margin"], f"{p}_motion": r["motion"],
                    f"{p}_stats": r["stats"]})
    if "two_robot_shared_place_s" in out:
        out["two_robot_shared_meets_target"] = bool(out["two_robot_shared_place_s"] <= TWO_ROBOT_TARGET_S)
    if plan is not None:
        out["two_robot_planning"] = plan
        out["two_robot_planning_success_rate"] = plan.get("success_rate")
        out["two_robot_planning_median_s"] = plan.get("median_s")
        out["two_robot_planning_target_s"] = PLANNING_TARGET_S
    else:
        out["two_robot_planning_skipped"] = plan_note
    if tmp is not None:
        tmp.cleanup()
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"placement of {motion.name} on the dual cell ({args.repeat} warm runs; {out['cpus']} CPUs, numpy {np.__version__})")
    print(f"  {'mode':24} {'cold [s]':>9} {'median [s]':>11} {'p95 [s]':>8}  best min margin")
    print(f"  {'on demand':24} {od_cold:9.3f} {od_med:11.3f} {od_p95:8.3f}  {out['best_min_margin_on_demand']:.4f}")
    lab = f"map ({args.map_step:g} m grid)" if args.map is None else "map"
    print(f"  {lab:24} {mp_cold:9.3f} {mp_med:11.3f} {mp_p95:8.3f}  {out['best_min_margin_map']:.4f}")
    if build_s is not None:
        print(f"  map build (one slice): {build_s:.2f} s, {out['map_rows']} rows, {out['map_rows_after_eq7']} after eq. (7)")
    print(f"  paper point (0.50, 1.56, 1.30): start margin {out['paper_point_start_margin']:.4f}, min along the path {out['paper_point_min_margin']:.4f}")
    print(f"  on demand / target ({TARGET_S:g} s): {out['ratio_on_demand_to_target']:.2f}  -> {'meets' if out['meets_target'] else 'MISSES'} the target (p95)")
    print(f"  map / on demand: {out['ratio_map_to_on_demand']:.2f}")
    if prof:
        print(f"process profile of `casp place` (fresh interpreters, median of {prof['profile_rounds']}):")
        print(f"  interpreter {prof['interpreter_cpu_s']:.3f} s, imports {prof['imports_cpu_s']:.3f} s, whole command "
              f"{prof['command_cpu_s']:.3f} s of CPU; imports / command {prof['imports_share_of_command']:.2f}")
        print(f"  command / target ({COMMAND_TARGET_CPU_S:g} s CPU): {prof['ratio_command_to_target']:.2f}")
        print("  slowest top-level imports (python -X importtime, wall): " + ", ".join(f"{n} {t:.3f} s" for n, t in prof["slowest_top_level_imports_s"]))
        print("  heavy engines loaded: " + (", ".join(prof["heavy_modules_loaded"]) or "none"))
    if two:
        print(f"two-robot placement on demand ({args.repeat} warm runs in this process; whole `casp place` processes: median of {args.process_rounds})")
        print("  (in this process: wall time, and the median CPU time of the warm runs; a loaded machine inflates wall time)")
        print(f"  {'case':44} {'cold [s]':>9} {'median [s]':>11} {'p95 [s]':>8} {'CPU [s]':>8} {'/ one robot':>12} {'proc CPU [s]':>13} {'proc wall [s]':>14}  result")
        pc = f"{one_cpu:13.3f}" if one_cpu else f"{'-':>13}"
        print(f"  {'one robot: ' + motion.name + ' (case study)':44} {od_cold:9.3f} {od_med:11.3f} {od_p95:8.3f} {'-':>8} {1.0:12.2f} {pc} {'-':>14}  margin {out['best_min_margin_on_demand']:.4f}")
        for key, r in two.items():
            if "skipped" in r:
                print(f"  {key:44} skipped: {r['skipped']}")
                continue
            cpu = f"{r['process_cpu_s']:13.3f}" if r["process_cpu_s"] is not None else f"{'-':>13}"
            wall = f"{r['process_wall_s']:14.3f}" if r["process_wall_s"] is not None else f"{'-':>14}"
            mm = "none" if r["min_margin"] is None else f"{r['min_margin']:.4f}"
            print(f"  {r['label'] + ': ' + r['motion']:44} {r['cold_s']:9.3f} {r['place_s']:11.3f} {r['place_p95_s']:8.3f} {r['place_cpu_s']:8.3f} "
                  f"{r['place_s'] / od_med:12.2f} {cpu} {wall}  {'feasible' if r['feasible'] else 'infeasible'}, margin {mm}")
        if "two_robot_shared_place_s" in out:
            print(f"  shared (optimal) / target ({TWO_ROBOT_TARGET_S:g} s, median): {out['two_robot_shared_place_s'] / TWO_ROBOT_TARGET_S:.2f}"
                  f"  -> {'meets' if out['two_robot_shared_meets_target'] else 'MISSES'} the target")
    print(f"planning of {args.pairs} seeded two-robot start/goal pairs:", end=" ")
    if plan is None:
        print(f"not run: {plan_note}")
    else:
        med = plan.get("median_s")
        print(f"success {100 * (plan.get('success_rate') or 0):.0f} % (target 100 %), median {med if med is None else round(med, 3)} s "
              f"(target {PLANNING_TARGET_S:g} s), p95 {plan.get('p95_s')} s")
    print("  " + machine_line(out["machine"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
