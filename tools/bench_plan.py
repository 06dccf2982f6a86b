"""Benchmark: OMPL + FCL approach planning in the dual cell, seeded start/goal pairs.

Scene: ``scenes/dual_cell.yaml``, robot_1 moving, robot_2 parked at home, a 0.4 x 0.4 x 0.6 m
fixture standing on the field at cell (2.0, 0.76), clearance margin 0.02 m. Pairs (seeded):
a start and a goal, each a collision-free IK solution of a random TCP pose above the field
around the fixture (TCP 0.3-1.6 m above the field, tool pointing down within 45 deg, random
yaw), at least 5 cm from the field, the fixture and robot_2 (``--clearance``), the start from home in every fifth
candidate. By default only pairs whose straight joint
segment collides are kept, so every pair needs OMPL (``--easy`` keeps the others too; those
are solved without the planner, ``direct``).

    python tools/bench_plan.py [--pairs 50] [--seed 0] [--time-limit 5] [--planner RRTConnect] [--json]

Prints success rate, median and p95 of the wall time of ``plan_joint_path`` (planning +
dense validation; ``target_median_s`` 0.5), the planning and validation times on their own,
path lengths and the dense check counts; ``--json`` prints one object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from casp_twin.cell import BUNDLED_CELL, load_cell  # noqa: E402
from casp_twin.collision import CollisionWorld  # noqa: E402
from casp_twin.errors import PlanningError  # noqa: E402
from casp_twin.planning import densify, plan_joint_path  # noqa: E402
from casp_twin.poses import pose_matrix  # noqa: E402

FIXTURE = ((2.0, 0.76, 0.3), (0.4, 0.4, 0.6))  # centre (cell), size [m]
TARGET_MEDIAN_S = 0.5


def scene():
    cell = load_cell(BUNDLED_CELL)
    world = CollisionWorld.from_cell(cell, fixtures=[FIXTURE])
    return cell, world


def env_clearance(world, q) -> float:
    """Smallest distance [m] of robot_1 at ``q`` to the field, the fixture and robot_2."""
    return min(
        min(world.link_distances("robot_1", other, q).values())
        for other in ("field", "fixture_0", "robot_2")
    )


def random_goal(cell, world, rng, tries: int = 200, clearance: float = 0.05):
    """A configuration of robot_1 with its TCP above the field near the fixture, at least
    ``clearance`` [m] from the field, the fixture and robot_2 (not wedged against them)."""
    robot = world._entry("robot_1").robot
    for _ in range(tries):
        x, y = rng.uniform(1.2, 2.8), rng.uniform(0.2, 2.0)
        z = rng.uniform(0.3, 1.6)
        tilt, yaw = rng.uniform(0, 45), rng.uniform(-180, 180)
        az = rng.uniform(-180, 180)
        R_down = pose_matrix((0, 0, 0), (yaw, 0, 180))[:3, :3]
        R_tilt = pose_matrix((0, 0, 0), (az, tilt, 0))[:3, :3]
        T = np.eye(4)
        T[:3, :3] = R_tilt @ R_down
        T[:3, 3] = cell.cell_to_base("robot_1", (x, y, z))
        sols = robot.ik(T)
        rng.shuffle(sols)
        for q, _label in sols:
            if world.is_valid("robot_1", q) and env_clearance(world, q) >= clearance:
                return q
    raise RuntimeError("no collision-free goal found; scene changed?")


def direct_ok(world, robot, qa, qb) -> bool:
    return all(world.is_valid("robot_1", q) for q in densify(robot, np.array([qa, qb])))


def pairs(cell, world, n: int, seed: int, hard: bool = True, clearance: float = 0.05):
    """``n`` seeded pairs; ``hard``: only pairs whose straight joint segment collides (so
    every one needs the planner)."""
    rng = np.random.default_rng(seed)
    robot = world._entry("robot_1").robot
    home = np.array(cell.robot("robot_1").home_q)
    out = []
    k = 0
    while len(out) < n:
        start = home if k % 5 == 0 else random_goal(cell, world, rng, clearance=clearance)
        goal = random_goal(cell, world, rng, clearance=clearance)
        k += 1
        if hard and direct_ok(world, robot, start, goal):
            continue
        out.append((start, goal))
    world.set_q("robot_1", home)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=5.0)
    ap.add_argument("--planner", default="RRTConnect")
    ap.add_argument("--easy", action="store_true", help="keep pairs whose straight segment is free")
    ap.add_argument("--clearance", type=float, default=0.05, help="min clearance of starts and goals [m]")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    load_before = os.getloadavg()
    cell, world = scene()
    robot = world._entry("robot_1").robot
    work = pairs(cell, world, a.pairs, a.seed, hard=not a.easy, clearance=a.clearance)
    wall, plan_s, val_s, lengths, tcp, checks, planners, fails = [], [], [], [], [], [], [], []
    detour = []  # path length / straight joint-space distance
    for k, (qa, qb) in enumerate(work):
        t0 = time.perf_counter()
        try:
            res = plan_joint_path(world, "robot_1", qa, qb, seed=a.seed + k, time_limit=a.time_limit, planner=a.planner)
        except PlanningError as e:
            fails.append(f"pair {k}: {e}")
            continue
        wall.append(time.perf_counter() - t0)
        plan_s.append(res.planning_s)
        val_s.append(res.validation_s)
        lengths.append(res.length_rad)
        detour.append(res.length_rad / float(np.linalg.norm(qb - qa)))
        tcp.append(res.tcp_length_m)
        checks.append(res.checks)
        planners.append(res.planner)
        # independent of the planner's own bookkeeping: a finer sweep of the returned path
        fine = densify(robot, res.path, math.radians(0.5), 0.005)
        if not all(world.is_valid("robot_1", q) for q in fine):
            fails.append(f"pair {k}: returned path collides under a 0.5 deg / 5 mm sweep")

    def pct(v, p):
        return float(np.percentile(v, p)) if v else float("nan")

    n_ok = len(work) - len(fails)
    out = {
        "pairs": len(work),
        "success_rate": n_ok / len(work) if work else float("nan"),
        "median_s": pct(wall, 50),
        "p95_s": pct(wall, 95),
        "max_s": max(wall) if wall else float("nan"),
        "target_median_s": TARGET_MEDIAN_S,
        "median_ratio_to_target": pct(wall, 50) / TARGET_MEDIAN_S,
        "planning_median_s": pct(plan_s, 50),
        "planning_p95_s": pct(plan_s, 95),
        "validation_median_s": pct(val_s, 50),
        "validation_p95_s": pct(val_s, 95),
        "path_length_median_rad": pct(lengths, 50),
        "path_length_p95_rad": pct(lengths, 95),
        "detour_median": pct(detour, 50),
        "detour_p95": pct(detour, 95),
        "tcp_length_median_m": pct(tcp, 50),
        "dense_checks_median": pct(checks, 50),
        "needed_planner": sum(p != "direct" for p in planners),
        "planner": a.planner,
        "time_limit_s": a.time_limit,
        "seed": a.seed,
        "clearance_m": a.clearance,
        "failures": fails,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "loadavg_before": list(load_before),
        "loadavg_after": list(os.getloadavg()),
    }
    if a.json:
        print(json.dumps(out))
        return 0
    print(
        f"{len(work)} seeded pairs, robot_1 moving, robot_2 parked, fixture 0.4x0.4x0.6 m at (2.0, 0.76); "
        f"planner {a.planner}, {os.cpu_count()} cores"
    )
    print(f"success rate          {out['success_rate']:.0%} (target 100 %), {out['needed_planner']} pairs needed OMPL")
    print(
        f"wall time per plan    median {out['median_s']:.3f} s (target {TARGET_MEDIAN_S} s, ratio "
        f"{out['median_ratio_to_target']:.2f}), p95 {out['p95_s']:.3f} s, max {out['max_s']:.3f} s"
    )
    print(f"  OMPL solve+simplify median {out['planning_median_s']:.3f} s, p95 {out['planning_p95_s']:.3f} s")
    print(f"  dense validation    median {out['validation_median_s']:.3f} s, p95 {out['validation_p95_s']:.3f} s")
    print(
        f"path length           median {out['path_length_median_rad']:.2f} rad, p95 "
        f"{out['path_length_p95_rad']:.2f} rad (x{out['detour_median']:.2f} / x{out['detour_p95']:.2f} "
        f"the straight joint distance); TCP median {out['tcp_length_median_m']:.2f} m; "
        f"dense checks median {out['dense_checks_median']:.0f}"
    )
    print(f"load average before {load_before[0]:.2f}, after {out['loadavg_after'][0]:.2f} (shared cores slow everything)")
    for f in fails:
        print("FAIL", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
