"""Planning both robots of a two-robot test: a prioritised scheme (``docs/two-robot.md``).

Each robot's joint path is planned by the one-robot planner
(:func:`casp_twin.engines.planning.plan_joint_path`: OMPL, seeded, shortcut, re-validated densely at
<= 1 deg / 1 cm) in a collision world where the *other* robot stands where it is while this
robot moves (parked at home, or clamped on the part). The procedure of a two-robot test
(robot_1 grips first, robot_2 against it, both load, robot_2 leaves, robot_1 leaves) makes
every approach and retreat a motion of one robot beside a standing one, so a 6-DoF query
answers it exactly. Where two motions may overlap in time (robot_2's approach while robot_1
still moves), the overlap is only used when :func:`sync_check` - both robots' timed
trajectories sampled at common times, densified so no joint of either moves more than 1 deg
between checks, each robot checked against the other at the same instant - finds no pair
closer than the clearance; otherwise the motions run one after the other.

Why not one joint 12-DoF plan: (1) the test's order is fixed by the lab's procedure (robot_2
must not insert before robot_1 has clamped; the load is synchronised by the placement's
paths), so a joint plan would mostly search a 12-D space for what are one-robot motions
beside a standing robot; (2) a 12-D RRTConnect needs many more samples and a composite
validity callback, and its path couples both robots on one path parameter, which the
one-robot timing (Ruckig per robot, rest to rest along validated segments) cannot time
without re-validating the timed result anyway; (3) the prioritised queries reuse the
planner, its seeding and its dense re-validation unchanged. What it gives up: completeness
when a standing robot blocks the other's only way out (then the answer is a PlanningError,
never a colliding path); :func:`plan_pair` tries the other order before giving up.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..errors import PlanningError

__all__ = ["bench_pairs", "plan_pair", "random_pairs", "sync_check", "sync_checkpoints"]

MAX_SYNC_STEP = math.radians(1.0)  # [rad] largest joint move of either robot between two checks


def sync_checkpoints(Qa, Qb, max_step: float = MAX_SYNC_STEP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both robots' samples on one clock, ``Qa (K, 6)`` and ``Qb (K, 6)``, densified: between
    consecutive samples both move linearly (the same fraction of their step at once) with
    points inserted so neither moves more than ``max_step`` [rad] per joint. Returns
    ``(Da (M, 6), Db (M, 6), k (M,))``: the dense configurations and the sample each comes
    from (the one before it)."""
    Qa, Qb = np.asarray(Qa, dtype=float), np.asarray(Qb, dtype=float)
    if Qa.shape != Qb.shape or Qa.ndim != 2 or Qa.shape[1] != 6:
        raise ValueError(f"both trajectories must be (K, 6) on one clock, got {Qa.shape} and {Qb.shape}")
    if len(Qa) == 1:
        return Qa.copy(), Qb.copy(), np.zeros(1, dtype=int)
    d = np.maximum(np.abs(np.diff(Qa, axis=0)).max(axis=1), np.abs(np.diff(Qb, axis=0)).max(axis=1))
    n = np.maximum(1, np.ceil(d / max_step - 1e-12).astype(int))
    k = np.repeat(np.arange(len(n)), n)
    frac = (np.arange(k.size) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    Da = np.vstack([Qa[k] + frac[:, None] * (Qa[k + 1] - Qa[k]), Qa[-1:]])
    Db = np.vstack([Qb[k] + frac[:, None] * (Qb[k + 1] - Qb[k]), Qb[-1:]])
    return Da, Db, np.concatenate([k, [len(Qa) - 1]])


def sync_check(world, a: str, Qa, b: str, Qb, max_step: float = MAX_SYNC_STEP, before=None) -> dict | None:
    """The dense time-synchronised check of two robots: at every densified common instant
    (:func:`sync_checkpoints`) robot ``a`` at its configuration against everything with robot
    ``b`` at its configuration of the same instant, and ``b`` against ``a``. Stretches where
    the other robot stands still are checked in one batched call. ``before(k, qa, qb)``:
    called before each instant is checked (then every instant singly), e.g. to re-pose bodies
    that move with a TCP. Returns None (both keep the world's clearance) or the first
    violation ``{"sample", "robot", "pairs", "distance_m"}``."""
    Da, Db, ks = sync_checkpoints(Qa, Qb, max_step)
    M = len(Da)
    if before is not None:
        for i in range(M):
            before(int(ks[i]), Da[i], Db[i])
            for mover, q, other, qo in ((a, Da[i], b, Db[i]), (b, Db[i], a, Da[i])):
                world.set_q(other, qo)
                if not world.is_valid(mover, q):
                    v = _violation(world, mover, q, other, qo, int(ks[i]))
                    if v is not None:
                        return v
        return None
    moved = {a: np.r_[True, np.any(np.abs(np.diff(Da, axis=0)) > 0, axis=1)],
             b: np.r_[True, np.any(np.abs(np.diff(Db, axis=0)) > 0, axis=1)]}
    for mover, D, other, Do in ((a, Da, b, Db), (b, Db, a, Da)):
        # an instant where this robot stands still while the other moves needs no check of its
        # own: its pairs with the other robot are checked from the other's side at that
        # instant, and its pairs with everything else did not change
        need = moved[mover] | ~moved[other]
        sel = np.flatnonzero(need)
        if sel.size == 0:
            continue
        cut = np.flatnonzero(np.any(np.abs(np.diff(Do[sel], axis=0)) > 0, axis=1)) + 1
        for s, e in zip(np.r_[0, cut], np.r_[cut, sel.size], strict=True):
            rows = sel[s:e]
            world.set_q(other, Do[rows[0]])
            ok = world.valid_many(mover, D[rows])
            for m in np.flatnonzero(~ok):
                v = _violation(world, mover, D[rows[m]], other, Do[rows[m]], int(ks[rows[m]]))
                if v is not None:
                    return v
    return None


def _violation(world, name, q, other, q_other, k) -> dict | None:
    world.set_q(other, q_other)
    rep = world.check(name, q)
    if rep.ok:  # the fast path and the full report agree in the tests; trust the report
        return None
    return {"sample": k, "robot": name, "pairs": [list(p) for p in rep.pairs], "distance_m": float(rep.min_distance)}


# --------------------------------------------------------------------------- the prioritised pair


def plan_pair(world, a: str, qa0, qa1, b: str, qb0, qb1, seed: int = 0, time_limit: float = 5.0,
              planner: str = "RRTConnect") -> dict:
    """Both robots from (qa0, qb0) to (qa1, qb1), prioritised: robot ``a`` moves first
    (``b`` standing at qb0), then ``b`` (``a`` standing at qa1); when an end configuration
    collides with the standing robot in that order, the other order. Each query is
    :func:`casp_twin.engines.planning.plan_joint_path` (seeded, densely re-validated). Returns
    ``{"order", "paths": {name: PlanResult}, "planning_s"}``; raises PlanningError when
    neither order works."""
    from ..engines.planning import plan_joint_path

    errors = []
    for first, second in ((a, b), (b, a)):
        q0 = {a: np.asarray(qa0, dtype=float), b: np.asarray(qb0, dtype=float)}
        q1 = {a: np.asarray(qa1, dtype=float), b: np.asarray(qb1, dtype=float)}
        world.set_q(second, q0[second])
        if not world.is_valid(first, q1[first]):
            errors.append(f"{first} first: its goal collides with {second} at its start")
            continue
        world.set_q(first, q1[first])
        if not world.is_valid(second, q0[second]):
            errors.append(f"{first} first: {second}'s start collides with {first} at its goal")
            continue
        t0 = time.perf_counter()
        try:
            world.set_q(second, q0[second])
            p1 = plan_joint_path(world, first, q0[first], q1[first], seed=seed, time_limit=time_limit, planner=planner)
            world.set_q(first, q1[first])
            p2 = plan_joint_path(world, second, q0[second], q1[second], seed=seed + 1, time_limit=time_limit, planner=planner)
        except PlanningError as e:
            errors.append(f"{first} first: {e}")
            continue
        return {"order": (first, second), "paths": {first: p1, second: p2}, "planning_s": time.perf_counter() - t0}
    raise PlanningError("no prioritised plan for both robots: " + "; ".join(errors))


# --------------------------------------------------------------------------- the benchmark


def _default_cell():
    from ..models.cell import load_cell

    return load_cell(Path(__file__).resolve().parents[2] / "scenes" / "dual_cell.yaml")


def random_pairs(cell, world, n: int, seed: int = 0, max_tries: int = 200000) -> list[dict]:
    """``n`` seeded two-robot start/goal pairs in the shared workspace: each robot's TCP
    between the two bases along the field's length, over the field, 0.3 to 1.8 m above it;
    every configuration inside the joint limits, both robots together collision-free at the
    start and at the goal (the world's clearance). ``{"start": {name: q}, "goal": {name: q}}``."""
    rng = np.random.default_rng(seed)
    a, b = cell.robot_names[:2]
    robots = {nm: world._entry(nm).robot for nm in (a, b)}
    T_cb = {nm: np.asarray(cell.T_cell_base(nm), dtype=float) for nm in (a, b)}
    xs = sorted(float(T_cb[nm][0, 3]) for nm in (a, b))
    f = cell.field

    def sample(nm, k):
        r = robots[nm]
        Q = rng.uniform(r.lower, r.upper, size=(k, 6))
        p = np.einsum("ij,kj->ki", T_cb[nm][:3, :3], r.fk(Q, check=False)[:, :3, 3]) + T_cb[nm][:3, 3]
        ok = (p[:, 0] >= xs[0]) & (p[:, 0] <= xs[1]) & (p[:, 1] >= 0) & (p[:, 1] <= f.width)
        ok &= (p[:, 2] >= f.surface_z + 0.3) & (p[:, 2] <= f.surface_z + 1.8)
        return Q[ok]

    def joint_state():
        for _ in range(1000):
            qa, qb = sample(a, 64), sample(b, 64)
            for x in qa:
                world.set_q(b, world._entry(b).q)  # keep b where it is while a is screened alone
                if not world.is_valid(a, x):
                    continue
                for y in qb:
                    world.set_q(a, x)
                    if world.is_valid(b, y):
                        world.set_q(b, y)
                        if world.is_valid(a, x):
                            return {a: x, b: y}
        raise RuntimeError("no collision-free two-robot configuration found")

    home = {pl.name: np.asarray(pl.home_q, dtype=float) for pl in cell.robots}
    out = []
    for _ in range(n):
        for nm in (a, b):  # screen each configuration against the other parked at home
            world.set_q(nm, home[nm])
        s = joint_state()
        for nm in (a, b):
            world.set_q(nm, home[nm])
        g = joint_state()
        out.append({"start": s, "goal": g})
    return out


def bench_pairs(cell=None, n: int = 50, seed: int = 0, time_limit: float = 5.0, margin: float = 0.02) -> dict:
    """Planning success on ``n`` seeded two-robot start/goal pairs (:func:`random_pairs`),
    both robots moving, prioritised (:func:`plan_pair`). Returns ``success_rate``,
    ``median_s`` / ``p95_s`` (wall time per pair, both robots' planning and dense
    validation), ``n``, ``failures`` (why), ``planners`` (how many paths were the straight
    joint segment, ``direct``, and how many OMPL's) and per pair ``times_s``."""
    from ..engines.collision import CollisionWorld
    from ..models.robot import robot_for_placement

    cell = cell if cell is not None else _default_cell()
    robots = {pl.name: robot_for_placement(pl) for pl in cell.robots}
    world = CollisionWorld.from_cell(cell, robots, margin=margin)
    a, b = cell.robot_names[:2]
    pairs = random_pairs(cell, world, n, seed)
    times, fails, orders, used = [], [], [], {}
    for i, pr in enumerate(pairs):
        t0 = time.perf_counter()
        try:
            res = plan_pair(world, a, pr["start"][a], pr["goal"][a], b, pr["start"][b], pr["goal"][b],
                            seed=seed + 2 * i, time_limit=time_limit)
            orders.append("-".join(res["order"]))
            for pl in res["paths"].values():
                used[pl.planner] = used.get(pl.planner, 0) + 1
        except PlanningError as e:
            fails.append({"pair": i, "reason": str(e)})
        times.append(time.perf_counter() - t0)
    t = np.asarray(times)
    return {"n": n, "seed": seed, "success_rate": 1.0 - len(fails) / max(1, n), "median_s": float(np.median(t)) if n else None,
            "p95_s": float(np.percentile(t, 95)) if n else None, "max_s": float(t.max()) if n else None,
            "failures": fails, "orders": orders, "planners": used, "times_s": [float(v) for v in t], "margin_m": margin,
            "scheme": "prioritised: one robot planned (OMPL RRTConnect) beside the other standing, then the other"}
