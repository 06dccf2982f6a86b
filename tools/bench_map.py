#!/usr/bin/env python3
"""Benchmark of the force-torque map (issues 3.7 and 11.3), through the public API and CLI only.

* the on-demand Figure 3 slice (z = 1.30 m, A, B, C = -90, 0, 180 deg, fz+, 1 cm grid) with
  ``casp_twin.forcemap.slices.compute_slice`` on ``--workers`` workers (threads; old: processes), against the plain path (IK,
  then the full 12-axis capacity of every branch, one process) on the same grid: time and
  whether the results are identical;
* map builds of the Figure 3 plane (``scenes/maps/figure3.yaml``, every branch) at 2 cm, 1 cm
  and 5 mm (``--map-steps``; 106k, 424k and 1.69M poses), each as its own ``casp map build``
  process: peak memory of the whole process tree (sum of RSS, and of PSS, which counts a
  page shared by the forked workers once; sampled at 20 Hz from /proc), poses/s, file size.
  The ratios of the finest to the coarsest build (poses, peak memory) show the bound: the
  memory does not grow with the map;
* the build of ``scenes/maps/workspace.yaml`` (the paper's 7 x 3 x 3 m workspace) the same way,
  then query latency of p(e) (``ForceMap.nearest``), m(q) and the z-range query on it: p50, p95.

The slice runs three ways, interleaved in one run (``--filter-strategy both``, the default):
``new`` (the compiled slice driver with the lazy collision filter), ``old`` (the numpy-driven
path with the per-pair bounds pass of before, ``collision_bounds.classify_ref``) and
``nofilter`` (new without the collision filter); it prints the ratios and the CPU seconds
(this process and its workers), and whether new equals old (``--slice-only``: nothing else).

Targets (2 cores): 1 cm slice <= 0.5 s (issue 11), nearest <= 1 ms p50. ``--json`` prints one
object. A 5 mm build takes about 20 s on an idle 2-core machine (1.69M poses).

    python tools/bench_map.py [--json] [--repeat 3] [--queries 2000] [--workers 2] [--map-steps 0.02,0.01,0.005]
    python tools/bench_map.py --slice-only [--filter-strategy both|new|old|nofilter]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchenv import cpu_model, machine, machine_line  # noqa: E402

from casp_twin import __version__  # noqa: E402
from casp_twin.forcemap.heatmap import slice_extent  # noqa: E402
from casp_twin.forcemap.slices import compute_slice  # noqa: E402
from casp_twin.forcemap.spec import load_map_spec  # noqa: E402
from casp_twin.forcemap.store import DEFAULT_UNIT_SIZE, ForceMap  # noqa: E402
from casp_twin.kernels.statics import COMPONENTS  # noqa: E402
from casp_twin.models.poses import pose_matrix  # noqa: E402
from casp_twin.models.robot import load_robot  # noqa: E402

ABC = (-90.0, 0.0, 180.0)
Z = 1.30
SLICE_TARGET_S = 0.5
NEAREST_TARGET_MS = 1.0


def _tree(pid: int) -> list[int]:
    out, i = [pid], 0
    while i < len(out):
        p = out[i]
        i += 1
        try:
            for t in os.listdir(f"/proc/{p}/task"):
                out += [int(c) for c in Path(f"/proc/{p}/task/{t}/children").read_text().split()]
        except OSError:
            pass
    return out


def _tree_memory_mb(pid: int) -> tuple[float, float]:
    """(sum of RSS, sum of PSS) [MB] of process ``pid`` and all its descendants."""
    rss = pss = 0
    for p in _tree(pid):
        try:
            for line in Path(f"/proc/{p}/smaps_rollup").read_text().splitlines():
                if line.startswith("Rss:"):
                    rss += int(line.split()[1])
                elif line.startswith("Pss:"):
                    pss += int(line.split()[1])
        except (OSError, ValueError, IndexError):
            pass
    return rss / 1024, pss / 1024


def run_build(spec: Path, out: Path, workers) -> dict:
    """``casp map build SPEC --out OUT --json`` as its own process, its tree's memory sampled
    at 20 Hz: the report plus ``peak_rss_mb``, ``peak_pss_mb``, ``wall_s``, ``map_mb``."""
    cmd = [sys.executable, "-m", "casp_twin.cli", "map", "build", str(spec), "--out", str(out), "--json", "--no-progress"]
    if workers:
        cmd += ["--workers", str(workers)]
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    series = []  # (t [s], RSS [MB], PSS [MB])

    def sample():
        while proc.poll() is None:
            r, p = _tree_memory_mb(proc.pid)
            series.append((time.perf_counter() - t, r, p))
            time.sleep(0.05)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    so, se = proc.communicate()
    th.join()
    if proc.returncode != 0:
        raise SystemExit(f"bench_map: {' '.join(cmd)} failed ({proc.returncode}): {se.strip()[-500:]}")
    rep = json.loads(so)
    wall = time.perf_counter() - t
    a = np.array(series).reshape(-1, 3)
    first = a[:, 0] < wall / 2
    rep.update(peak_rss_mb=float(a[:, 1].max(initial=0)), peak_pss_mb=float(a[:, 2].max(initial=0)), wall_s=wall,
               # a bounded build reaches its plateau early: the second half's peak is not above the first's
               peak_rss_first_half_mb=float(a[first, 1].max(initial=0)),
               peak_rss_second_half_mb=float(a[~first, 1].max(initial=0)),
               map_mb=out.stat().st_size / 1e6, poses_per_s=rep["poses"] / rep["seconds"],
               configurations_per_s=rep["configurations"] / rep["seconds"])
    return rep


def plain_slice(robot, step, extent):
    """The straightforward path: IK of every point, the collision filter on every branch (as
    compute_slice's default), full capacity of every branch."""
    from casp_twin.engines.collision import ConfigFilter

    free = ConfigFilter(robot)
    n = int(np.floor(extent / step + 1e-9))
    xs = np.arange(-n, n + 1) * step
    X, Y = np.meshgrid(xs, xs)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, Z)])
    k = COMPONENTS.index("fz+")
    R = pose_matrix(np.zeros(3), ABC)[:3, :3]
    val = np.zeros(P.shape[0])
    br = np.full(P.shape[0], -1)
    for s in range(0, P.shape[0], 65536):
        e = min(s + 65536, P.shape[0])
        T = np.tile(np.eye(4), (e - s, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = P[s:e]
        qs, ok = robot.ik_batch(T)
        ok = free.mask(qs, ok)
        v = np.full(ok.shape, -1.0)
        v[ok] = robot.capacity(qs[ok], check=False).cap[:, k]
        b = np.argmax(v, axis=1)
        best = v[np.arange(e - s), b]
        val[s:e] = np.where(best >= 0, np.maximum(best, 0), 0)
        br[s:e] = np.where(best >= 0, b, -1)
    return val.reshape(X.shape), br.reshape(X.shape)


def _ratios(builds: dict) -> dict:
    """Finest against coarsest Figure 3 build, measured in this run."""
    if len(builds) < 2:
        return {}
    ks = sorted(builds, key=float)
    fine, coarse = builds[ks[0]], builds[ks[-1]]
    return {
        "poses_ratio_finest_vs_coarsest": fine["poses"] / coarse["poses"],
        "memory_ratio_finest_vs_coarsest": fine["peak_rss_mb"] / coarse["peak_rss_mb"],
        "pss_ratio_finest_vs_coarsest": fine["peak_pss_mb"] / coarse["peak_pss_mb"],
        "rate_ratio_finest_vs_coarsest": fine["poses_per_s"] / coarse["poses_per_s"],
    }


def _cpu() -> float:
    import resource

    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


@contextmanager
def _strategy(name: str):
    """The slice's driver and collision bounds for one run: ``new`` as installed; ``old`` the
    numpy-driven path (``CASP_TWIN_SLICE_KERNEL=0``) with the bounds pass of before
    (``collision_bounds.classify_ref``: every pair one by one, FCL for every configuration
    near contact); ``nofilter`` as new (the caller turns the filter off). Forked workers
    inherit the setting."""
    from casp_twin.kernels import collision_bounds as cb

    old_env = os.environ.get("CASP_TWIN_SLICE_KERNEL")
    old_cls = cb.classify
    try:
        if name == "old":
            os.environ["CASP_TWIN_SLICE_KERNEL"] = "0"
            cb.classify = cb.classify_ref
        yield
    finally:
        cb.classify = old_cls
        if old_env is None:
            os.environ.pop("CASP_TWIN_SLICE_KERNEL", None)
        else:
            os.environ["CASP_TWIN_SLICE_KERNEL"] = old_env


def pct(ts):
    a = np.asarray(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 95))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the slice (median)")
    ap.add_argument("--queries", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2, help="workers of the on-demand slice (threads; old: processes)")
    ap.add_argument("--step", type=float, default=0.01, help="slice grid step [m]")
    ap.add_argument("--build-workers", type=int, default=None, help="processes of the build (default: every core)")
    ap.add_argument("--filter-strategy", choices=("both", "new", "old", "nofilter"), default="both",
                    help="slice driver: new (compiled driver, lazy collision filter), old (the numpy-driven "
                         "path with the per-pair bounds of before), nofilter (new without the collision filter); "
                         "both (default): new, old and nofilter interleaved in one run, ratios against new")
    ap.add_argument("--slice-only", action="store_true", help="only the slice (no map builds, no queries)")
    ap.add_argument("--map-steps", default="0.02,0.01,0.005",
                    help="grid steps [m] of the Figure 3 map builds (default 0.02,0.01,0.005; '' for none)")
    args = ap.parse_args(argv)

    load_before = os.getloadavg()[0]
    robot = load_robot("kr1000_titan")
    ext = slice_extent(robot, ABC, "reach", args.step)
    strategies = ["new", "old", "nofilter"] if args.filter_strategy == "both" else [args.filter_strategy]
    for st in strategies:  # warm-up (loads the compiled kernels of each strategy)
        with _strategy(st):
            compute_slice(robot, Z, ABC, "fz+", step=0.1, extent=ext, workers=1, collision=st != "nofilter")
    times = {st: [] for st in strategies}
    cpus = {st: [] for st in strategies}
    slices = {}
    for _ in range(args.repeat):  # interleaved: each round runs every strategy once
        for st in strategies:
            with _strategy(st):
                c = _cpu()
                t = time.perf_counter()
                slices[st] = compute_slice(robot, Z, ABC, "fz+", step=args.step, extent=ext,
                                           workers=args.workers, collision=st != "nofilter")
                times[st].append(time.perf_counter() - t)
                cpus[st].append(_cpu() - c)
    main_st = strategies[0]
    sl, ts = slices[main_st], times[main_st]
    t_slice = float(np.median(ts))
    # CPU seconds of this process and its (joined) workers: what a loaded machine does not inflate much
    strat = {"slice_strategy": main_st, "slice_cpu_s": float(np.median(cpus[main_st]))}
    for st in strategies[1:]:
        strat[f"slice_{st}_s"] = float(np.median(times[st]))
        strat[f"slice_ratio_{st}_vs_{main_st}"] = float(np.median(times[st])) / t_slice
        strat[f"slice_{st}_cpu_s"] = float(np.median(cpus[st]))
        strat[f"slice_cpu_ratio_{st}_vs_{main_st}"] = float(np.median(cpus[st])) / strat["slice_cpu_s"]
    if "old" in slices:
        # bit for bit only on one kernel backend: the old driver runs batches under
        # casp_twin.kernels._jit.MIN_BATCH rows (grid edges) on numpy, which rounds differently
        o = slices["old"]
        strat["slice_identical_to_old"] = bool(all(np.array_equal(getattr(o, f), getattr(sl, f))
                                                   for f in ("value", "branch", "limiting", "excluded"))
                                               and np.array_equal(o.q, sl.q, equal_nan=True))
        strat["slice_old_same_excluded"] = bool(np.array_equal(o.excluded, sl.excluded))
        strat["slice_old_same_reachable"] = bool(np.array_equal(o.branch >= 0, sl.branch >= 0))
        strat["slice_old_max_rel_value_diff"] = float(np.max(np.abs(o.value - sl.value) / np.maximum(np.abs(o.value), 1.0)))
        ob, nb = o.branch.astype(int), sl.branch.astype(int)
        strat["slice_old_branch_flip_ties"] = int(np.sum((ob != nb) & ((ob ^ nb) == 4)))
        strat["slice_old_branch_other_differences"] = int(np.sum((ob != nb) & ((ob ^ nb) != 4)))
    strat["slice_excluded_points"] = int(sl.excluded.sum()) if sl.excluded is not None else 0
    if args.slice_only:
        res = {"slice_s": t_slice, "slice_runs_s": ts, "slice_points": int(sl.value.size),
               "slice_workers": args.workers, "slice_step_m": args.step, "slice_target_s": SLICE_TARGET_S,
               "slice_target_ratio": SLICE_TARGET_S / t_slice, **strat,
               "cpu": cpu_model(), "cores": os.cpu_count(),
               "loadavg_1min": [load_before, os.getloadavg()[0]], "machine": machine(load_before)}
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            print(machine_line(res["machine"]))
            print(f"on-demand Figure 3 slice, {sl.value.size} points at {args.step:g} m, {args.workers} workers, "
                  f"{main_st}: {t_slice:.2f} s median, {strat['slice_cpu_s']:.2f} s CPU (target {SLICE_TARGET_S:g} s: "
                  f"ratio target/time {res['slice_target_ratio']:.2f})")
            for st in strategies[1:]:
                print(f"  {st}: {strat[f'slice_{st}_s']:.2f} s median = {strat[f'slice_ratio_{st}_vs_{main_st}']:.2f}x "
                      f"the {main_st} time, {strat[f'slice_{st}_cpu_s']:.2f} s CPU = "
                      f"{strat[f'slice_cpu_ratio_{st}_vs_{main_st}']:.2f}x (same run, interleaved)")
            if "slice_identical_to_old" in strat:
                print(f"  against old: bit for bit {strat['slice_identical_to_old']}; same collision-excluded points "
                      f"{strat['slice_old_same_excluded']}, same reachable points {strat['slice_old_same_reachable']}, "
                      f"values within {strat['slice_old_max_rel_value_diff']:.1e} relative, "
                      f"{strat['slice_old_branch_flip_ties']} wrist-flip ties named the other way, "
                      f"{strat['slice_old_branch_other_differences']} other branch differences")
        return 0
    t = time.perf_counter()
    val, br = plain_slice(robot, args.step, ext)
    t_plain = time.perf_counter() - t
    identical = bool(np.array_equal(val, sl.value) and np.array_equal(br, sl.branch))
    fin = np.isfinite(val) & np.isfinite(sl.value)
    value_diff = float(np.max(np.abs(val[fin] - sl.value[fin]))) if fin.any() else 0.0
    same_finite = bool(np.array_equal(np.isfinite(val), np.isfinite(sl.value)))
    b0, b1 = np.asarray(br).astype(int), np.asarray(sl.branch).astype(int)
    # a wrist flip (code bit 4) gives the same capacity: with values equal to rounding either
    # branch may be named; any other branch difference is a real disagreement
    branch_other = int(np.sum((b0 != b1) & ((b0 ^ b1) != 4)))
    branch_flip = int(np.sum((b0 != b1) & ((b0 ^ b1) == 4)))
    n_points = int(sl.value.size)
    peak = sl.peak()

    steps = [float(v) for v in args.map_steps.split(",") if v.strip()]
    builds = {}
    with tempfile.TemporaryDirectory() as d:
        fig3 = (ROOT / "scenes" / "maps" / "figure3.yaml").read_text().replace(
            "file: ../dual_cell.yaml", f"file: {ROOT / 'scenes' / 'dual_cell.yaml'}")
        for st in steps:
            sp = Path(d) / f"figure3_{st:g}.yaml"
            sp.write_text(fig3.replace("step_m: 0.01 ", f"step_m: {st!r} ", 1))
            out = Path(d) / f"figure3_{st:g}.sqlite"
            builds[f"{st:g}"] = run_build(sp, out, args.build_workers)
            out.unlink()  # the 5 mm map is about 0.5 GB
        spec = load_map_spec(ROOT / "scenes" / "maps" / "workspace.yaml")
        out = Path(d) / "workspace.sqlite"
        ws = run_build(ROOT / "scenes" / "maps" / "workspace.yaml", out, args.build_workers)
        size_mb = ws["map_mb"]
        with ForceMap.open(out) as fm:
            counts = fm.counts()
            rng = np.random.default_rng(0)
            cell, name = spec.load_cell()
            pc = rng.uniform([0.0, -0.25, 0.0], [7.0, 2.75, 3.0], size=(args.queries, 3))
            pts = cell.cell_to_base(name, pc)
            abcs = [tuple(o) for o in spec.orientations]
            t = time.perf_counter()
            for a in abcs:  # build the KD-trees once (cached afterwards)
                fm.nearest(pts[0], a)
            t_trees = time.perf_counter() - t
            t_near, qs_found = [], []
            for i, p in enumerate(pts):
                t = time.perf_counter()
                _, _, _, rows = fm.nearest(p, abcs[i % len(abcs)])
                t_near.append(time.perf_counter() - t)
                qs_found.append(rows.q[0])
            t_m = []
            for q in qs_found:
                t = time.perf_counter()
                fm.m(q)
                t_m.append(time.perf_counter() - t)
            t_range = []
            for i in range(min(50, args.queries)):
                z0 = float(rng.uniform(0.0, 2.8))
                t = time.perf_counter()
                fm.range(z0, z0 + 0.2, abcs[i % len(abcs)])
                t_range.append(time.perf_counter() - t)

    near50, near95 = pct(t_near)
    m50, m95 = pct(t_m)
    r50, r95 = pct(t_range)
    res = {
        "slice_s": t_slice,
        "slice_min_s": float(min(ts)),
        "slice_points": n_points,
        "slice_workers": args.workers,
        "slice_step_m": args.step,
        "slice_target_s": SLICE_TARGET_S,
        "slice_target_ratio": SLICE_TARGET_S / t_slice,
        "slice_plain_s": t_plain,
        "slice_speedup_vs_plain": t_plain / t_slice,
        "slice_identical_to_plain": identical,
        "slice_max_value_diff_N": value_diff,
        "slice_same_reachable_points": same_finite,
        "slice_branch_flip_ties": branch_flip,
        "slice_branch_other_differences": branch_other,
        "slice_peak_kN": peak[0] / 1e3,
        **strat,
        "build_poses": ws["poses"],
        "build_configurations": ws["configurations"],
        "build_s": ws["seconds"],
        "build_workers": args.build_workers or os.cpu_count(),
        "build_poses_per_s": ws["poses_per_s"],
        "build_configurations_per_s": ws["configurations_per_s"],
        "build_peak_rss_mb": ws["peak_rss_mb"],
        "build_peak_pss_mb": ws["peak_pss_mb"],
        "map_mb": size_mb,
        "unit_size": DEFAULT_UNIT_SIZE,
        "figure3_builds": {k: {f: v[f] for f in ("poses", "configurations", "seconds", "poses_per_s", "configurations_per_s",
                                                 "peak_rss_mb", "peak_pss_mb", "peak_rss_first_half_mb", "peak_rss_second_half_mb",
                                                 "map_mb", "units_total", "max_units_in_flight")}
                           for k, v in builds.items()},
        "kdtree_build_s": t_trees,
        "map_reachable_poses": counts["reachable_poses"],
        "nearest_p50_ms": near50,
        "nearest_p95_ms": near95,
        "nearest_target_ms": NEAREST_TARGET_MS,
        "nearest_target_ratio": NEAREST_TARGET_MS / near50,
        "m_p50_ms": m50,
        "m_p95_ms": m95,
        "range_p50_ms": r50,
        "range_p95_ms": r95,
        "queries": args.queries,
        **_ratios(builds),
        "versions": {"casp_twin": __version__, "numpy": np.__version__, "python": platform.python_version()},
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        # other jobs on the same cores slow every number down: the 1-minute load before and after
        "loadavg_1min": [load_before, os.getloadavg()[0]],
        "date": time.strftime("%Y-%m-%d"),
        "machine": machine(load_before),
    }
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(machine_line(res["machine"]))
    print(f"on-demand Figure 3 slice, {n_points} points at {args.step:g} m, {args.workers} workers: "
          f"{t_slice:.2f} s median, {min(ts):.2f} s best (target {SLICE_TARGET_S:g} s: ratio target/time {res['slice_target_ratio']:.2f}); "
          f"plain path {t_plain:.2f} s, {res['slice_speedup_vs_plain']:.1f}x; identical: {identical} (values within {value_diff:.2g} N, {branch_flip} wrist-flip ties named the other way, {branch_other} other branch differences); "
          f"peak {peak[0] / 1e3:.1f} kN")
    for st in strategies[1:]:
        print(f"  slice {st}: {strat[f'slice_{st}_s']:.2f} s median = {strat[f'slice_ratio_{st}_vs_{main_st}']:.2f}x the "
              f"{main_st} time; CPU {strat[f'slice_{st}_cpu_s']:.2f} s against {strat['slice_cpu_s']:.2f} s (interleaved)")
    if "slice_old_same_excluded" in strat:
        print(f"  slice new against old: same collision-excluded points {strat['slice_old_same_excluded']}, "
              f"values within {strat['slice_old_max_rel_value_diff']:.1e} relative, "
              f"{strat['slice_old_branch_other_differences']} branch differences other than wrist-flip ties")
    for k, b in builds.items():
        print(f"build of the Figure 3 plane at {k} m: {b['poses']:,} poses, {b['configurations']:,} configurations in "
              f"{b['seconds']:.2f} s = {b['poses_per_s']:,.0f} poses/s; peak memory of the process tree "
              f"{b['peak_rss_mb']:.0f} MB RSS, {b['peak_pss_mb']:.0f} MB PSS (RSS peak in the first / second half "
              f"of the build {b['peak_rss_first_half_mb']:.0f} / {b['peak_rss_second_half_mb']:.0f} MB); {b['map_mb']:.1f} MB file; "
              f"at most {b['max_units_in_flight']} units in flight")
    if "memory_ratio_finest_vs_coarsest" in res:
        print(f"finest / coarsest build: {res['poses_ratio_finest_vs_coarsest']:.1f}x the poses, "
              f"{res['memory_ratio_finest_vs_coarsest']:.2f}x the peak RSS (PSS {res['pss_ratio_finest_vs_coarsest']:.2f}x), "
              f"{res['rate_ratio_finest_vs_coarsest']:.2f}x the poses/s")
    print(f"build of workspace.yaml: {ws['poses']:,} poses, {ws['configurations']:,} configurations in {ws['seconds']:.2f} s "
          f"= {res['build_poses_per_s']:,.0f} poses/s, {res['build_configurations_per_s']:,.0f} configurations/s "
          f"({size_mb:.1f} MB); peak {ws['peak_rss_mb']:.0f} MB RSS, {ws['peak_pss_mb']:.0f} MB PSS")
    print(f"nearest p(e): p50 {near50:.3f} ms, p95 {near95:.3f} ms (target {NEAREST_TARGET_MS:g} ms p50: "
          f"ratio {res['nearest_target_ratio']:.1f})")
    print(f"m(q): p50 {m50:.3f} ms, p95 {m95:.3f} ms; z-range (0.2 m, one orientation): p50 {r50:.1f} ms, p95 {r95:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
