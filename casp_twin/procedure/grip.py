"""The grip procedure of one robot on a fixture-clamped specimen: the collision world of the
set-up, the insertion line into the open jaw, clamp, the load path at the test velocity,
release, departure and the planned approach and retreat, each phase checked against the
clearance (the open jaw around the specimen by its own rule), and the clearance tables."""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InfeasibleError
from ..models.poses import pose_dict


def _say(progress, msg: str) -> None:
    if progress is not None:
        progress(msg)


def _deg(q) -> list[float]:
    return [round(math.degrees(float(v)), 4) for v in q]


def densify(path, max_step: float = math.radians(1.0)) -> np.ndarray:
    """Joint path (K, 6) with points inserted so no joint moves more than ``max_step`` [rad]."""
    P = np.asarray(path, dtype=float)
    out = [P[:1]]
    for a, b in zip(P[:-1], P[1:], strict=True):
        n = max(1, int(math.ceil(np.abs(b - a).max() / max_step)))
        s = np.arange(1, n + 1) / n
        out.append(a + s[:, None] * (b - a))
    return np.concatenate(out)


def segment_clearances(world, name: str, path, max_step: float = math.radians(1.0)) -> list[float] | None:
    """Smallest distance [m] along each joint segment of ``path (W, 6)`` (densified), for the
    KRL export's C_PTP decision; None when the path has no intermediate waypoint."""
    P = np.asarray(path, dtype=float)
    if P.shape[0] < 3:
        return None
    return [min(world.check(name, q).min_distance for q in densify(P[k : k + 2], max_step)) for k in range(P.shape[0] - 1)]


def _clearance(world, name: str, Q, objects: dict | None = None, n_objects: int = 60) -> dict:
    """Every configuration of ``Q`` checked against the world's clearance (self pairs included;
    the fast yes/no path, the full report only where it fails), and the closest approaches.

    ``violations``: up to 5 ``(index, pairs)`` closer than the margin; ``per_object_m``: the
    smallest distance from the moving robot to each other body of ``objects`` (name -> links
    to leave out, e.g. the jaw while it holds the specimen), measured on ``n_objects``
    configurations spread over ``Q`` (``per_object_link``: the robot's link there);
    ``min_distance_m`` / ``closest``: the smallest of those and its pair."""
    bad = []
    Q = np.asarray(Q, dtype=float).reshape(-1, 6)
    for k in np.flatnonzero(~world.valid_many(name, Q)):  # one batched pass
        k = int(k)
        rep = world.check(name, Q[k])
        if not rep.ok and len(bad) < 5:
            bad.append((k, rep.pairs[:3]))
    per, per_link = {}, {}
    idx = np.zeros(0, dtype=int)
    if objects:
        idx = np.unique(np.round(np.linspace(0, len(Q) - 1, min(n_objects, len(Q)))).astype(int))
        best = {obj: (math.inf, None) for obj in objects}
        for k in idx:  # the fast path: bounds first, FCL only below the best so far
            for obj, (v, lk) in world.object_distances(name, objects, Q[k]).items():
                if v < best[obj][0]:
                    best[obj] = (v, lk)
        for obj, (m, where) in best.items():
            per[obj] = m if math.isfinite(m) else None
            per_link[obj] = where
    best = min(((v, o) for o, v in per.items() if v is not None), default=(None, None))
    return {"min_distance_m": best[0], "closest": [per_link[best[1]], best[1]] if best[1] else None,
            "violations": bad, "checks": len(Q), "per_object_m": per, "per_object_link": per_link,
            "per_object_samples": int(idx.size)}


def _objects(fw, robots, name, jaw_skip) -> dict:
    """Other bodies to measure the closest approach to: name -> links of the moving robot to
    leave out (``jaw_skip``: the jaw link against the specimen, while it holds it)."""
    objs = {n: () for n in robots if n != name}
    objs.update({"field": (), "fixture_0": (), "specimen_0": (jaw_skip,) if jaw_skip else ()})
    return objs


def insertion_line(robot, T0, q0, branch: str, length: float, speed: float, lim, axis: str):
    """The insertion along the tool axis into the open jaw: from the pre-position ``length``
    [m] back along TCP z of the clamping pose ``T0 (4, 4)`` (base frame; ``q0`` its
    configuration on ``branch``) straight to it at ``speed`` [m/s] (``timing.time_tcp_line``),
    ending exactly at ``q0``. Returns ``(T_pre, q_pre, phase)`` or why it cannot be used (str;
    ``axis`` names the axis in that text)."""
    from ..engines.timing import _unwrap_to, time_tcp_line
    from ..kernels.ik import LABELS

    T0 = np.asarray(T0, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    z0 = T0[:3, 2]
    T_pre = T0.copy()
    T_pre[:3, 3] -= length * z0
    code = LABELS.index(branch)
    qs, ok = robot.ik_batch(T_pre[None])
    if not ok[0, code]:
        return f"the pre-position {length:.3f} m back along {axis} is not reachable on branch {branch}"
    q_pre = _unwrap_to(qs[0, code], q0, robot.lower, robot.upper)
    try:
        ins = time_tcp_line(robot, T_pre, q_pre, branch, z0, length, speed, lim, "insert")
    except InfeasibleError as e:
        return str(e)
    if np.abs(ins.q[-1] - q0).max() > 1e-6:
        return (f"the insertion ends {math.degrees(np.abs(ins.q[-1] - q0).max()):.3g} deg away from the clamping "
                f"configuration (another turn of a wrist axis)")
    ins.q[-1] = q0
    return T_pre, q_pre, ins


def attempt(cell, motion, robots, cand, comps, opt, progress):
    """Collision world, the grip phases, their clearances and the planning of approach and
    retreat for one placement candidate: a dict of the pieces, or the reason (str) it cannot
    be used."""
    from ..engines.planning import plan_joint_path
    from ..engines.timing import TimingLimits, hold_phase, time_motion, time_tcp_line
    from ..errors import PlanningError
    from ..placement.world import fixture_world, jaw_specimen_check

    robot = robots[cand.robot]
    name = cand.robot
    lim = TimingLimits.for_robot(robot, velocity_scale=opt.velocity_scale, period=opt.period)
    t_w = time.perf_counter()
    fw = fixture_world(cell, robots, motion, cand, margin=opt.margin, free=True)
    st = {"world": time.perf_counter() - t_w}
    world, jaw = fw.world, fw.jaw
    radius = float(fw.specimen[2])
    if jaw is not None:
        try:
            stroke = jaw.stroke(radius)
        except InfeasibleError as e:
            return str(e)
    rep = world.check(name, cand.q_start)
    if not rep.ok:
        return f"the clamping configuration is closer than {opt.margin:g} m: {', '.join(f'{a}-{b}' for a, b in rep.pairs)}"
    jaw_link = f"{name}/{jaw.link}" if jaw is not None else fw.allowed
    T_cb = cell.T_cell_base(name)
    home = np.asarray(robot.home, dtype=float)
    clear, grip_checks, plans = {}, {}, {}

    def open_jaw_checks(ph):
        """The open jaw around the specimen: everything but the jaw keeps the margin; the jaw
        does not touch the specimen and the axis stays inside its opening (None: fine)."""
        Q = ph.q if ph.kind != "hold" else ph.q[:1]
        c = _clearance(world, name, Q, _objects(fw, robots, name, jaw_link), n_objects=30)
        clear[ph.phase] = c
        if c["violations"]:
            k, pairs = c["violations"][0]
            return f"{ph.phase}: closer than {opt.margin:g} m at sample {k}: {', '.join(f'{a}-{b}' for a, b in pairs)}"
        jc = jaw_specimen_check(fw, name, robot, Q, T_cb, n_distance=40)
        grip_checks[ph.phase] = jc
        if jc["touch"]:
            return f"{ph.phase}: the open jaw touches the specimen (sample {jc['at']})"
        if not jc["inside"]:
            return (f"{ph.phase}: the specimen's axis leaves the open jaw's opening ({1000 * max(jc['offset_m']):.1f} mm off the middle, "
                    f"{1000 * min(jc['offset_allowed_m']):.1f} mm allowed)")
        return None

    # the insertion: from the pre-position on the jaw's axis (TCP z, into the specimen), the
    # jaw's mouth clear_distance beyond the specimen's gripped end, straight to the clamp pose;
    # checked and the approach planned before the (long) load path is timed, so a candidate
    # that cannot be reached is dropped early
    _say(progress, "[3/7] the grip: insertion line to the clamping pose, approach home -> pre-position "
                   f"({opt.planner}, seed {opt.seed}) ...")
    T0 = np.asarray(cand.T_base_start, dtype=float)
    depth = jaw.depth if jaw is not None else 0.0
    ins_len = depth + fw.grip_end + opt.clear_distance
    line = insertion_line(robot, T0, cand.q_start, cand.branch, ins_len, opt.insert_speed, lim, "the specimen's axis")
    if isinstance(line, str):
        return line
    T_pre, q_pre, ins = line
    why = open_jaw_checks(ins)
    if why:
        return why
    try:
        t_p = time.perf_counter()
        plans["approach"] = plan_joint_path(fw.free, name, home, q_pre, seed=opt.seed, time_limit=opt.time_limit, planner=opt.planner)
        st["planning"] = time.perf_counter() - t_p
    except PlanningError as e:
        return f"planning: {e}"
    _say(progress, "[4/7] the grip: load path at the test velocity (IK on the branch), departure line, retreat -> home ...")
    try:
        t_l = time.perf_counter()
        load = time_motion(robot, cand.T_base_start, cand.q_start, cand.branch, comps, lim)
        st["load_timing"] = time.perf_counter() - t_l
    except InfeasibleError as e:
        return f"load path: {e}"
    q_end = load.q[-1]
    lc = _clearance(world, name, densify(load.q[:: max(1, load.q.shape[0] // 200)].tolist() + [q_end.tolist()]),
                    _objects(fw, robots, name, jaw_link), n_objects=20)
    if lc["violations"]:
        k, pairs = lc["violations"][0]
        return f"the load path comes closer than {opt.margin:g} m: {', '.join(f'{a}-{b}' for a, b in pairs)}"
    clear["load"] = lc
    clear["clamp"] = _clearance(world, name, cand.q_start[None], _objects(fw, robots, name, jaw_link), n_objects=1)
    T_end = np.asarray(load.T_end, dtype=float)
    z1 = T_end[:3, 2]
    try:
        dep = time_tcp_line(robot, T_end, q_end, cand.branch, -z1, ins_len, opt.insert_speed, lim, "depart")
    except InfeasibleError as e:
        return str(e)
    clamp = hold_phase(cand.q_start, T0, opt.clamp_s, lim.period, "clamp")
    release = hold_phase(q_end, T_end, opt.release_s, lim.period, "release")
    for ph in (release, dep):
        why = open_jaw_checks(ph)
        if why:
            return why
    try:
        t_p = time.perf_counter()
        plans["retreat"] = plan_joint_path(fw.free, name, dep.q[-1], home, seed=opt.seed + 1, time_limit=opt.time_limit, planner=opt.planner)
        st["planning"] += time.perf_counter() - t_p
    except PlanningError as e:
        return f"planning: {e}"
    for k, pl in plans.items():
        how = getattr(pl, "planner", opt.planner)
        how = "the straight joint segment is free" if how == "direct" else how
        _say(progress, f"      {k}: {pl.path.shape[0]} waypoints, {pl.length_rad:.3f} rad, planned in {pl.planning_s:.3f} s ({how})")
    grip_info = {
        "jaw": fw.info.get("jaw"),
        "jaw_stroke_m": stroke if jaw is not None else None,
        "insert_length_m": ins_len,
        "clear_distance_m": opt.clear_distance,
        "insert_speed_m_s": opt.insert_speed,
        "clamp_s": clamp.duration,
        "release_s": release.duration,
        "pre_position_base": pose_dict(T_pre),
        "q_pre_deg": _deg(q_pre),
        "depart_end_base": pose_dict(dep.T_end),
        "open_jaw_checks": grip_checks,
    }
    st["grip_checks"] = time.perf_counter() - t_w - sum(st.values())
    return {"robot": robot, "fw": fw, "plans": plans, "lim": lim, "phases": [ins, clamp, load, release, dep], "stages": st,
            "clearance": clear, "grip": grip_info}
