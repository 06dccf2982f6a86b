"""Benchmark: OMPL + FCL approach planning in the dual cell, and the collision checker itself
side by side with a plain FCL loop and a Pinocchio + coal checker of the same geometry.

Scene: ``scenes/dual_cell.yaml``, robot_1 moving, robot_2 parked at home, a 0.4 x 0.4 x 0.6 m
fixture standing on the field at cell (2.0, 0.76), the floor, clearance margin 0.02 m. Pairs
(seeded): a start and a goal, each a collision-free IK solution of a random TCP pose above the
field around the fixture (TCP 0.3-1.6 m above the field, tool pointing down within 45 deg,
random yaw), valid at the margin and at least ``--clearance`` (5 cm) from the floor, the
field, the fixture and robot_2 (the fast check at that margin), the start from home in every fifth candidate. By default
only pairs whose straight joint segment collides are kept, so every pair needs OMPL
(``--easy`` keeps the others too; those are solved without the planner, ``direct``).

    python tools/bench_plan.py [--pairs 50] [--seed 0] [--time-limit 5] [--planner RRTConnect]
                               [--states 4000] [--baseline main] [--json]

Part 1, planning: success rate, median and p95 of the wall time of ``plan_joint_path``
(planning + dense re-validation, target median 0.3 s), each path re-checked by a finer sweep.

Part 2, state checks: the configurations the planners asked about (a seeded sample of
``--states`` of them) checked by each checker, interleaved over 3 rounds (median per checker):

- ``fast``: :meth:`CollisionWorld.is_valid` one state per call, as OMPL calls it;
- ``fast_batched``: :meth:`CollisionWorld.valid_many` (dense path checks, force-map filters);
- ``plain_fcl``: FCL's distance of every pair that is not allowed (the reference answer);
- ``coal``: Pinocchio + coal (``pip install -e .[bench]``) with the same shapes, the same
  pairs and coal's security margin = 0.02 m, ``computeCollisions`` stopping at the first
  collision; ``coal_broadphase`` the same through Pinocchio's broadphase manager (dynamic AABB
  tree, ``computeCollisions(model, data, manager, q, True)``: placements, tree update and narrow
  phase in one C++ call); ``ratio_vs_coal`` is ``fast`` over the faster of the two (a ratio
  below 1 means the coal peer is faster);
- ``baseline`` (``--baseline REF``): this checker as it was at git revision REF (its
  ``casp_twin/engines/collision.py`` loaded from git), on a world without the floor, which it did not
  have; ``ratio_vs_baseline`` compares it with ``fast`` on that same floor-less world.

Disagreements with ``plain_fcl`` are counted for every checker. ``--json`` prints one object.
Absolute times depend on the machine and its load; the ratios are measured side by side.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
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

from casp_twin.engines.collision import CollisionWorld  # noqa: E402
from casp_twin.engines.planning import densify, plan_joint_path  # noqa: E402
from casp_twin.errors import PlanningError  # noqa: E402
from casp_twin.models.cell import BUNDLED_CELL, load_cell  # noqa: E402
from casp_twin.models.poses import pose_matrix  # noqa: E402

FIXTURE = ((2.0, 0.76, 0.3), (0.4, 0.4, 0.6))  # centre (cell), size [m]
TARGET_MEDIAN_S = 0.3
MARGIN = 0.02


def scene(floor: bool = True):
    cell = load_cell(BUNDLED_CELL)
    world = CollisionWorld.from_cell(cell, fixtures=[FIXTURE], margin=MARGIN, floor=floor)
    return cell, world


def clearance_world(cell, clearance: float):
    """The scene with robot_1's own link pairs allowed: its checks at margin ``clearance``
    are the clearance to the floor, the field, the fixture and robot_2."""
    w = CollisionWorld.from_cell(cell, fixtures=[FIXTURE], margin=clearance)
    w.allow("robot_1", "robot_1")
    return w


def random_goal(cell, world, rng, tries: int = 200, clearance: float = 0.05, env=None):
    """A configuration of robot_1 with its TCP above the field near the fixture, valid in
    ``world`` and at least ``clearance`` [m] from the floor, the field, the fixture and robot_2
    (not wedged against them; ``env``: :func:`clearance_world`)."""
    robot = world._entry("robot_1").robot
    env = env or clearance_world(cell, clearance)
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
            if world.is_valid("robot_1", q) and env.is_valid("robot_1", q):
                return q
    raise RuntimeError("no collision-free goal found; scene changed?")


def direct_ok(world, robot, qa, qb) -> bool:
    """False when the straight joint segment is seen to collide on a coarse sweep (every 8th
    dense sample): a pair kept as hard surely collides; a few hard ones are passed over."""
    return bool(world.valid_many("robot_1", densify(robot, np.array([qa, qb]))[::8]).all())


def pairs(cell, world, n: int, seed: int, hard: bool = True, clearance: float = 0.05):
    """``n`` seeded pairs; ``hard``: only pairs whose straight joint segment collides (so
    every one needs the planner)."""
    rng = np.random.default_rng(seed)
    robot = world._entry("robot_1").robot
    home = np.array(cell.robot("robot_1").home_q)
    env = clearance_world(cell, clearance)
    out = []
    k = 0
    while len(out) < n:
        start = home if k % 5 == 0 else random_goal(cell, world, rng, clearance=clearance, env=env)
        goal = random_goal(cell, world, rng, clearance=clearance, env=env)
        k += 1
        if hard and direct_ok(world, robot, start, goal):
            continue
        out.append((start, goal))
    world.set_q("robot_1", home)
    return out


# --------------------------------------------------------------------------- peers


class CoalChecker:
    """Pinocchio + coal checker of the same geometry as ``world`` for robot ``name``: the
    robot's URDF through Pinocchio (its collision shapes as coal primitives), every static
    shape of the world (floor, field, fixtures, the other robots where they are) as a coal
    object on the universe joint, the world's non-allowed pairs as collision pairs, coal's
    security margin = the world's margin (a pair collides when closer than it)."""

    def __init__(self, world, name: str, margin: float):
        import coal
        import pinocchio as pin

        self.pin = pin
        e = world._entry(name)
        fd = world._fast_for(e)
        model = pin.buildModelFromUrdf(str(e.robot.model.path))
        gmodel = pin.buildGeomFromUrdf(model, str(e.robot.model.path), pin.GeometryType.COLLISION)
        T_base_cell = np.linalg.inv(e.T_cell_base)
        gid: dict[int, int] = {}
        for i in e.shapes:  # our shape "link#k" is Pinocchio's "link_k"
            s = world._shapes[i]
            link, k = s.shape_name.split("#")
            gid[i] = gmodel.getGeometryId(f"{link}_{k}")
            if gid[i] >= len(gmodel.geometryObjects):
                raise RuntimeError(f"coal peer: no geometry {link}_{k} in Pinocchio's model")
        for i in set(fd.pair_j.tolist()) - set(e.shapes):
            s = world._shapes[i]
            T = np.eye(4)
            if s.owner == "":
                T = s.T_body_shape
            else:
                o = world._entry(s.owner)
                T[:3, :] = o.T_shapes[o.shapes.index(i)]
            T = T_base_cell @ T
            shape = self._coal_shape(coal, s)
            go = pin.GeometryObject(f"static_{i}", 0, 0, pin.SE3(T[:3, :3], T[:3, 3]), shape)
            gid[i] = gmodel.addGeometryObject(go)
        for a, b in zip(fd.pair_i.tolist(), fd.pair_j.tolist(), strict=True):
            gmodel.addCollisionPair(pin.CollisionPair(gid[a], gid[b]))
        self.model, self.gmodel = model, gmodel
        self.data = model.createData()
        self.gdata = pin.GeometryData(gmodel)
        for req in self.gdata.collisionRequests:
            req.security_margin = margin
        try:
            self.bp = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(model, gmodel, self.gdata)
            for req in self.gdata.collisionRequests:
                req.security_margin = margin
        except Exception:  # an older binding without broadphase managers
            self.bp = None

    @staticmethod
    def _coal_shape(coal, s):
        g = s.geom
        if s.kind == "box":
            return coal.Box(*np.asarray(g.side, dtype=float))
        if s.kind == "cylinder":
            return coal.Cylinder(float(g.radius), float(g.lz))
        if s.kind == "sphere":
            return coal.Sphere(float(g.radius))
        raise RuntimeError(f"coal peer: shape kind {s.kind} not supported")

    def valid(self, q) -> bool:
        return not self.pin.computeCollisions(self.model, self.data, self.gmodel, self.gdata, q, True)

    def valid_broadphase(self, q) -> bool:
        # placements, the manager's tree and the narrow phase in one C++ call
        return not self.pin.computeCollisions(self.model, self.data, self.bp, q, True)


def load_baseline(ref: str):
    """``casp_twin/engines/collision.py`` as it was at git revision ``ref``, imported as a module of
    this package (its relative imports resolve to today's kinematics and errors)."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:casp_twin/engines/collision.py"],
                         capture_output=True, text=True, check=True).stdout
    d = Path(tempfile.mkdtemp())
    path = d / "_collision_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("casp_twin._collision_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def rate_rounds(checkers: dict, states: np.ndarray, rounds: int = 3) -> dict:
    """States per second of each checker (name -> callable(q) -> bool or batch callable), the
    checkers interleaved in each round; the median round per checker."""
    times = {k: [] for k in checkers}
    answers = {}
    for _ in range(rounds):
        for k, (fn, batched) in checkers.items():
            t0 = time.perf_counter()
            ans = fn(states) if batched else [fn(q) for q in states]
            times[k].append(time.perf_counter() - t0)
            answers[k] = np.asarray(ans, dtype=bool)
    return {k: len(states) / float(np.median(v)) for k, v in times.items()}, answers


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=5.0)
    ap.add_argument("--planner", default="RRTConnect")
    ap.add_argument("--easy", action="store_true", help="keep pairs whose straight segment is free")
    ap.add_argument("--clearance", type=float, default=0.05, help="min clearance of starts and goals [m]")
    ap.add_argument("--states", type=int, default=4000, help="planner states for the checker comparison")
    ap.add_argument("--baseline", default=None, help="git revision of the checker to compare with (e.g. main)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    load_before = load_average()
    t_all = time.perf_counter()
    cell, world = scene()
    robot = world._entry("robot_1").robot
    world.is_valid("robot_1", robot.home if robot.home is not None else np.zeros(6))  # compile
    t0 = time.perf_counter()
    work = pairs(cell, world, a.pairs, a.seed, hard=not a.easy, clearance=a.clearance)
    pairs_s = time.perf_counter() - t0
    seen: list[np.ndarray] = []
    fast_valid = world.is_valid

    def recording(name, q=None, margin=None):
        if q is not None and len(seen) < 200_000:
            seen.append(np.array(q, dtype=float))
        return fast_valid(name, q, margin)

    wall, plan_s, val_s, lengths, tcp, checks, planners, fails = [], [], [], [], [], [], [], []
    detour = []  # path length / straight joint-space distance
    t_plan = time.perf_counter()
    for k, (qa, qb) in enumerate(work):
        world.is_valid = recording  # the planner's callback looks it up on the world
        t0 = time.perf_counter()
        try:
            res = plan_joint_path(world, "robot_1", qa, qb, seed=a.seed + k, time_limit=a.time_limit, planner=a.planner)
        except PlanningError as e:
            fails.append(f"pair {k}: {e}")
            continue
        finally:
            del world.is_valid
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
        if not all(world.brute_force_valid("robot_1", q) for q in fine[:: max(1, len(fine) // 400)]) or \
                not world.valid_many("robot_1", fine).all():
            fails.append(f"pair {k}: returned path collides under a 0.5 deg / 5 mm sweep")
    plan_total_s = time.perf_counter() - t_plan

    # ---- the checkers side by side on the planners' states
    rng = np.random.default_rng(a.seed)
    S = np.array(seen) if seen else np.zeros((0, 6))
    if len(S) > a.states:
        S = S[rng.choice(len(S), a.states, replace=False)]
    world.set_q("robot_1", np.array(cell.robot("robot_1").home_q))
    checkers = {
        "fast": (lambda q: world.is_valid("robot_1", q), False),
        "fast_batched": (lambda Q: world.valid_many("robot_1", Q), True),
    }
    coal_err = None
    try:
        cc = CoalChecker(world, "robot_1", MARGIN)
        checkers["coal"] = (cc.valid, False)
        if cc.bp is not None:
            checkers["coal_broadphase"] = (cc.valid_broadphase, False)
    except ImportError as e:
        coal_err = f"coal peer not run ({e}); pip install -e .[bench]"
    rates, answers = rate_rounds(checkers, S)
    n_plain = min(len(S), 1000)  # the plain loop is slow: a subset, one round
    t0 = time.perf_counter()
    ref = np.array([world.brute_force_valid("robot_1", q) for q in S[:n_plain]], dtype=bool)
    rates["plain_fcl"] = n_plain / (time.perf_counter() - t0)
    disagree = {k: int((v[:n_plain] != ref).sum()) for k, v in answers.items()}
    # every checker against the fast one on all states
    disagree_vs_fast = {k: int((v != answers["fast"]).sum()) for k, v in answers.items() if k != "fast"}
    base = {}
    if a.baseline:
        mod = load_baseline(a.baseline)
        bw = mod.CollisionWorld.from_cell(cell, fixtures=[FIXTURE], margin=MARGIN)
        _, nf = scene(floor=False)
        nf.is_valid("robot_1", S[0])
        r2, ans2 = rate_rounds({"baseline": (lambda q: bw.is_valid("robot_1", q), False),
                                "fast_no_floor": (lambda q: nf.is_valid("robot_1", q), False)}, S)
        base = {
            "baseline_ref": a.baseline,
            "baseline_states_per_s": r2["baseline"],
            "fast_no_floor_states_per_s": r2["fast_no_floor"],
            "ratio_vs_baseline": r2["fast_no_floor"] / r2["baseline"],
            "baseline_disagreements": int((ans2["baseline"] != ans2["fast_no_floor"]).sum()),
        }
    coal_best = max((rates[k] for k in ("coal", "coal_broadphase") if k in rates), default=float("nan"))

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
        "states_compared": int(len(S)),
        "states_recorded": len(seen),
        "states_per_s": rates.get("fast", float("nan")),
        "states_per_s_batched": rates.get("fast_batched", float("nan")),
        "plain_fcl_states_per_s": rates["plain_fcl"],
        "coal_states_per_s": rates.get("coal", float("nan")),
        "coal_broadphase_states_per_s": rates.get("coal_broadphase", float("nan")),
        "ratio_vs_coal": rates.get("fast", float("nan")) / coal_best,
        "ratio_batched_vs_coal": rates.get("fast_batched", float("nan")) / coal_best,
        "ratio_vs_plain_fcl": rates.get("fast", float("nan")) / rates["plain_fcl"],
        "disagreements_vs_plain_fcl": disagree,
        "plain_fcl_states_checked": n_plain,
        "disagreements_vs_fast": disagree_vs_fast,
        **base,
        "coal_note": coal_err,
        "pair_generation_s": pairs_s,
        "planning_total_s": plan_total_s,
        "total_s": time.perf_counter() - t_all,
        "planner": a.planner,
        "time_limit_s": a.time_limit,
        "seed": a.seed,
        "clearance_m": a.clearance,
        "margin_m": MARGIN,
        "failures": fails,
        "machine": machine(load_before),
    }
    if a.json:
        print(json.dumps(out))
        return 0
    print(
        f"{len(work)} seeded pairs, robot_1 moving, robot_2 parked, fixture 0.4x0.4x0.6 m at (2.0, 0.76); "
        f"planner {a.planner}"
    )
    print(f"pair generation       {pairs_s:.1f} s; planning all pairs {plan_total_s:.1f} s")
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
    print(f"state checks on {len(S)} planner states (median of 3 interleaved rounds):")
    for k in ("fast", "fast_batched", "coal", "coal_broadphase", "plain_fcl"):
        if k in rates:
            print(f"  {k:16s} {rates[k]:10.0f} states/s  x{rates[k] / rates['fast']:.3f} of fast;"
                  f" disagreements with plain FCL {disagree.get(k, 0)} of {n_plain}")
    print(f"  ratio_vs_coal {out['ratio_vs_coal']:.2f}, ratio_vs_plain_fcl {out['ratio_vs_plain_fcl']:.1f}")
    if base:
        print(f"  vs {a.baseline} (no floor): baseline {base['baseline_states_per_s']:.0f} states/s, "
              f"fast {base['fast_no_floor_states_per_s']:.0f} states/s, ratio {base['ratio_vs_baseline']:.1f}, "
              f"{base['baseline_disagreements']} disagreements")
    if coal_err:
        print(" ", coal_err)
    print(machine_line(out["machine"]) + " (shared cores slow everything; the ratios are side by side)")
    for f in fails:
        print("FAIL", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
