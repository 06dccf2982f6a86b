"""The two-robot dry run (``casp dryrun`` of a motion with a ``two_robot`` block).

The same procedure, safety checks and outputs as the one-robot dry run
(:mod:`casp_twin.dryrun`), for both robots on one clock (``docs/two-robot.md``, "Dry run"):

1. placement: the mode's search (``shared``: :func:`casp_twin.placement.shared.place_shared`;
   ``opposed`` / ``independent``: their modules), converted to a
   :class:`casp_twin.models.setup.SetupPlan` (:func:`to_placement` for shared);
2. the collision world: the cell, both robots and every :class:`~casp_twin.models.setup.Body`
   of the set-up (fixture, specimen, yoke, grip pins); a robot's jaw may touch the cylinder it
   grips only from the start of its insertion to the end of its departure (open there: the
   open-jaw check of the one-robot dry run, :func:`casp_twin.placement.world.jaw_cylinder_check`);
   bodies that move with a TCP during the load are re-posed along it;
3. the procedure: robot_1 approaches (planned with robot_2 at home), inserts along its tool axis
   onto its grip, clamps; robot_2 approaches (planned against robot_1 clamped; started earlier,
   while robot_1 still moves, only when the dense time-synchronised check of both shows it
   safe), waits for SYNC_R1_CLAMPED, inserts, clamps; both load on one Ruckig profile of the
   motion time; robot_2 releases, departs, retreats while robot_1 holds the part; HALT (the
   operator secures the part); robot_1 releases, departs, retreats (planning:
   :mod:`casp_twin.procedure.sync`);
4. timing: each robot's phases by the one-robot timing functions, ``wait`` holds so both
   trajectories share one clock, the :class:`~casp_twin.models.setup.SyncPoint` list, the limit
   checks per robot;
5. safety: the whole common timeline of both robots checked densely at common instants
   (:func:`casp_twin.procedure.sync.sync_check`), and the closest approach of each robot to each
   body per phase;
6. exports (:func:`casp_twin.outputs.two_robot.write_two_robot_exports`: both trajectories, both KRL
   programs, the set-up sheet) and the simulation
   (:func:`casp_twin.sim.two_robot.simulate_two_robot`); the preview is written once: after the
   simulation with the simulated force in its overlay, or with the nominal force under
   ``--no-sim``; ``report.md`` last.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import InfeasibleError, InputError, PlanningError
from ..models.poses import pose_dict
from ..models.setup import SetupPlan, SyncPoint
from .grip import _say, insertion_line
from .options import DryRunOptions

__all__ = ["SYNC_NAMES", "attempt", "output_names"]

#: load-phase checks: at least this many, the load point moving at most 1 mm between them
LOAD_CHECKS_MIN, LOAD_CHECKS_MAX, LOAD_CHECK_STEP = 100, 400, 0.001
SYNC_NAMES = ("SYNC_SPECIMEN_IN", "SYNC_R1_CLAMPED", "SYNC_LOAD_START", "SYNC_LOAD_END", "SYNC_R2_CLEAR")
#: phases in which a robot's jaw is around (or closed on) its grip: the jaw-grip pair allowed
ENGAGED = ("insert", "clamp", "load", "release", "depart")


def output_names(program: str) -> tuple[str, ...]:
    """Every file a two-robot dry run may write into its directory."""
    per = []
    for r in ("robot_1", "robot_2"):
        per += [f"trajectory_{r}.csv", f"trajectory_{r}.json", f"{program}_{r}.src", f"{program}_{r}.dat"]
    return ("placement.json", "report.md", "preview.html", "setup.png", "setup.pdf", "simulation.csv", "simulation.json",
            "force_displacement.png", *per)


# --------------------------------------------------------------------------- shared -> common


# --------------------------------------------------------------------------- the scene


class _Scene:
    """The collision world of one placement and its state: the jaw-grip allowances, the
    absent bodies (a specimen not handed in yet) and the poses of bodies that move with a TCP."""

    def __init__(self, cell, robots, plan: SetupPlan, margin: float):
        from ..engines.collision import CollisionWorld
        from ..placement.world import JawModel

        self.cell, self.robots, self.plan = cell, robots, plan
        self.world = CollisionWorld.from_cell(cell, robots, margin=margin)
        for b in plan.bodies:
            self.world.add_body(b.name, b.kind, b.params, b.T_cell)
        self.names = plan.robots
        self.order = plan.robots  # (first, second): the robot that clamps first (robot_1 unless swapped)
        self.jaw = {n: JawModel.from_robot(robots[n]) for n in self.names}
        self.jaw_link = {n: f"{n}/{self.jaw[n].link}" if self.jaw[n] is not None else f"{n}/{robots[n].tool_link}" for n in self.names}
        self.grip = {g.robot: g for g in plan.grips}
        self.engaged = {n: False for n in self.names}
        self.absent: set = set()
        self.moving = [b for b in plan.bodies if b.moves_with]
        self.T_cb = {n: np.asarray(cell.T_cell_base(n), dtype=float) for n in self.names}
        self.carrier0 = {}
        for b in self.moving:
            self.carrier0.setdefault(b.moves_with, self.T_cb[b.moves_with] @ _fk1(robots[b.moves_with], plan.part(b.moves_with).q_start))
        self.M = {n: np.eye(4) for n in self.names}  # current carrier motion (cell frame)

    def engage(self, name: str, on: bool) -> None:
        if self.engaged[name] != on:
            body = self.grip[name].body
            (self.world.allow if on else self.world.disallow)(self.jaw_link[name], body)
            if not on and body in self.absent:  # still absent: the whole robot stays allowed
                self.world.allow(name, body)
            self.engaged[name] = on

    def set_absent(self, bodies) -> None:
        bodies = set(bodies)
        for b in bodies - self.absent:
            for n in self.names:
                self.world.allow(n, b)
        for b in self.absent - bodies:
            for n in self.names:
                self.world.disallow(n, b)
                if self.engaged[n] and self.grip[n].body == b:  # the jaw on it stays allowed
                    self.world.allow(self.jaw_link[n], b)
        self.absent = bodies

    def carry(self, name: str, q) -> None:
        """Re-pose the bodies that move with ``name``'s TCP for its configuration ``q``."""
        if name not in self.carrier0:
            return
        M = self.T_cb[name] @ _fk1(self.robots[name], q) @ np.linalg.inv(self.carrier0[name])
        if np.allclose(M, self.M[name], atol=1e-12):
            return
        self.M[name] = M
        for b in self.moving:
            if b.moves_with == name:
                self.world.set_body_pose(b.name, M @ b.T_cell)

    def grip_cylinder(self, name: str):
        """Robot ``name``'s grip cylinder where it is now (its carrier's motion applied)."""
        g = self.grip[name]
        body = next(b for b in self.plan.bodies if b.name == g.body)
        M = self.M[body.moves_with] if body.moves_with else np.eye(4)
        return (M[:3, :3] @ np.asarray(g.p0) + M[:3, 3], M[:3, :3] @ np.asarray(g.p1) + M[:3, 3], g.radius)

    def objects(self, name: str) -> dict:
        other = [n for n in self.names if n != name][0]
        objs = {other: (), "field": ()}
        for b in self.plan.bodies:
            if b.name in self.absent:
                continue
            objs[b.name] = (self.jaw_link[name],) if (self.engaged[name] and self.grip[name].body == b.name) else ()
        return objs


# --------------------------------------------------------------------------- one robot's grip


def _grip_phases(sc: _Scene, name: str, lim, opt, profile, handed_in: bool):
    """Robot ``name``'s pre-position, insertion, clamp, load, release and departure (timed),
    or the reason (str) it cannot: ``{"q_pre", "insert" (None when handed in), "clamp",
    "load", "release", "depart", "insert_length_m", "T_pre"}``."""
    from ..engines.timing import hold_phase, time_motion, time_tcp_line

    robot = sc.robots[name]
    part = sc.plan.part(name)
    load = sc.plan.loads[sc.names.index(name)]
    T0 = np.asarray(part.T_base_start, dtype=float)
    q0 = np.asarray(part.q_start, dtype=float)
    jaw = sc.jaw[name]
    if jaw is not None:
        try:
            jaw.stroke(sc.grip[name].radius)
        except InfeasibleError as e:
            return f"{name}: {e}"
    g = sc.grip[name]
    Tc = sc.T_cb[name] @ T0
    grip_end = float((Tc[:3, 3] - np.asarray(g.p1)) @ Tc[:3, 2])
    ins_len = (jaw.depth if jaw is not None else 0.0) + max(0.0, grip_end) + opt.clear_distance
    out = {"insert_length_m": ins_len}
    if handed_in:
        out["q_pre"], out["insert"], out["T_pre"] = q0, None, T0
    else:
        line = insertion_line(robot, T0, q0, part.branch, ins_len, opt.insert_speed, lim, "its tool axis")
        if isinstance(line, str):
            return f"{name}: {line}"
        T_pre, _, ins = line
        out.update(q_pre=ins.q[0].copy(), insert=ins, T_pre=T_pre)
    out["clamp"] = hold_phase(q0, T0, opt.clamp_s, lim.period, "clamp")
    try:
        ld = time_motion(robot, T0, q0, part.branch, list(load.components), lim, profile=profile, pivot=load.pivot_base)
    except InfeasibleError as e:
        return f"{name}: load path: {e}"
    out["load"] = ld
    T_end = np.asarray(ld.T_end, dtype=float)
    out["release"] = hold_phase(ld.q[-1], T_end, opt.release_s, lim.period, "release")
    if handed_in:  # the operator, who secures the part, takes the specimen out of the open jaw
        out["depart"] = None
        return out
    try:
        out["depart"] = time_tcp_line(robot, T_end, ld.q[-1], part.branch, -T_end[:3, 2], ins_len, opt.insert_speed, lim, "depart")
    except InfeasibleError as e:
        return f"{name}: {e}"
    return out


def _wait(robot, q, n: int, lim, jaw: str):
    from ..engines.timing import hold_phase

    return hold_phase(q, _fk1(robot, q), n * lim.period, lim.period, "wait", jaw)


def _fk1(robot, q) -> np.ndarray:
    """(4, 4) TCP pose in the base frame at one configuration ``q (6,)``."""
    return np.asarray(robot.fk(np.asarray(q, dtype=float)[None], check=False), dtype=float)[0]


def _n(ph) -> int:
    return int(ph.t.size - 1)


# --------------------------------------------------------------------------- the run


def _sync_name(plan, robot: str, what: str) -> str:
    return f"SYNC_R{plan.robots.index(robot) + 1}_{what}"


def attempt(cell, motion, robots, plan: SetupPlan, opt: DryRunOptions, progress, order=None):
    """The whole procedure for one placement: a dict of the pieces, or why not (str).
    ``order``: (first, second) robot (default robot_1 first; mode opposed may swap them when
    only robot_1 can insert along its tool axis: robot_2 then takes the specimen by hand)."""
    from ..engines.planning import plan_joint_path
    from ..engines.timing import TimingLimits, motion_profile
    from ..placement.world import jaw_cylinder_check
    from .grip import segment_clearances
    from .sync import sync_check

    st = {}
    t0 = time.perf_counter()
    r1, r2 = order or plan.robots
    sc = _Scene(cell, robots, plan, opt.margin)
    sc.order = (r1, r2)
    w = sc.world
    st["world"] = time.perf_counter() - t0
    lim = {n: TimingLimits.for_robot(robots[n], velocity_scale=opt.velocity_scale, period=opt.period) for n in (r1, r2)}
    home = {n: np.asarray(robots[n].home, dtype=float) for n in (r1, r2)}
    handed = plan.mode == "opposed"
    specimen_bodies = {b.name for b in plan.bodies if b.role in ("specimen", "grip")} if handed else set()
    # the clamping configurations, all bodies present, both jaws on their grips
    sc.engage(r1, True)
    sc.engage(r2, True)
    w.set_q(r2, plan.part(r2).q_start)
    for n, other in ((r1, r2), (r2, r1)):
        w.set_q(other, plan.part(other).q_start)
        rep = w.check(n, plan.part(n).q_start)
        if not rep.ok:
            return f"{n}'s clamping configuration is closer than {opt.margin:g} m: {', '.join(f'{a}-{b}' for a, b in rep.pairs)}"
    # 1. the load on one profile of the motion time
    _say(progress, "[2/6] the load on one clock: one Ruckig profile of the motion time, each robot by IK on its branch ...")
    t1 = time.perf_counter()
    comps = [c for ld in plan.loads for c in ld.components]
    if not comps:
        return "neither robot has a load motion"
    prof = motion_profile(comps, lim[r1], duration=plan.duration)
    g = {}
    for n in (r1, r2):
        gp = _grip_phases(sc, n, lim[n], opt, prof, handed and n == r1)
        if isinstance(gp, str):
            return gp
        g[n] = gp
    st["grip_timing"] = time.perf_counter() - t1
    # the load, both robots at once, bodies carried along (dense, common instants)
    t1 = time.perf_counter()
    K = prof[0].size
    travel = max([c.amount for c in comps if not c.angular] + [0.0])
    nchk = int(min(LOAD_CHECKS_MAX, max(LOAD_CHECKS_MIN, math.ceil(travel / LOAD_CHECK_STEP))))
    idx = np.unique(np.round(np.linspace(0, K - 1, nchk + 1)).astype(int))
    def carry(k, qa, qb):
        for cn in sc.carrier0:
            sc.carry(cn, qa if cn == r1 else qb)

    hit = sync_check(w, r1, g[r1]["load"].q[idx], r2, g[r2]["load"].q[idx], before=carry)
    if hit is not None:
        return f"the load: {hit['robot']} comes closer than {opt.margin:g} m at load sample {int(idx[hit['sample']])}: " + ", ".join("-".join(p) for p in hit["pairs"])
    st["load_check"] = time.perf_counter() - t1
    load_end = {n: g[n]["load"].q[-1] for n in (r1, r2)}
    M_end = dict(sc.M)

    def bodies_at(end: bool):
        for cn in sc.carrier0:
            sc.carry(cn, load_end[cn] if end else plan.part(cn).q_start)

    open_checks = {}

    def open_jaw(n, ph, other_q, end: bool):
        """insert / release / depart of robot n: everything but the jaw keeps the margin
        (the other robot standing at other_q), the open jaw does not touch its grip and the
        grip's axis stays inside the opening."""
        other = r2 if n == r1 else r1
        bodies_at(end)
        sc.engage(n, True)
        w.set_q(other, other_q)
        Q = ph.q if ph.kind != "hold" else ph.q[:1]
        ok = w.valid_many(n, Q)
        if not ok.all():
            k = int(np.argmin(ok))
            rep = w.check(n, Q[k])
            if not rep.ok:
                return f"{n} {ph.phase}: closer than {opt.margin:g} m at sample {k}: {', '.join(f'{a}-{b}' for a, b in rep.pairs)}"
        jc = jaw_cylinder_check(w, sc.jaw[n], n, robots[n], Q, sc.T_cb[n], sc.grip_cylinder(n), sc.grip[n].body, n_distance=40)
        open_checks[f"{n} {ph.phase}"] = jc
        if jc["touch"]:
            return f"{n} {ph.phase}: the open jaw touches its grip ({sc.grip[n].body}) at sample {jc['at']}"
        if not jc["inside"]:
            return (f"{n} {ph.phase}: the grip's axis leaves the open jaw's opening ({1000 * max(jc['offset_m']):.1f} mm off the middle, "
                    f"{1000 * min(jc['offset_allowed_m']):.1f} mm allowed)")
        return None

    checks = []
    if g[r1]["insert"] is not None:
        checks.append((r1, g[r1]["insert"], home[r2], False))
    checks += [(r2, g[r2]["insert"], plan.part(r1).q_start, False),
               (r2, g[r2]["release"], load_end[r1], True), (r2, g[r2]["depart"], load_end[r1], True),
               (r1, g[r1]["release"], home[r2], True)] + ([(r1, g[r1]["depart"], home[r2], True)] if g[r1]["depart"] is not None else [])
    if g[r2]["insert"] is None:
        return f"{r2} has no insertion"
    for n, ph, oq, end in checks:
        why = open_jaw(n, ph, oq, end)
        if why:
            return why
    st["grip_checks"] = time.perf_counter() - t1 - st["load_check"]
    # 2. planning, prioritised: each robot beside the other standing where it is then
    _say(progress, f"[3/6] planning, prioritised ({opt.planner}, seed {opt.seed}): {r1} approach beside {r2} at home, "
                   f"{r2} approach beside {r1} clamped, {r2} retreat beside {r1} holding, {r1} retreat beside {r2} at home ...")
    t1 = time.perf_counter()
    plans, ptp_clear = {}, {}
    queries = [
        (r1, "approach", home[r1], g[r1]["q_pre"], r2, home[r2], False, not handed, opt.seed),
        (r2, "approach", home[r2], g[r2]["q_pre"], r1, plan.part(r1).q_start, False, True, opt.seed + 2),
        (r2, "retreat", g[r2]["depart"].q[-1], home[r2], r1, load_end[r1], True, True, opt.seed + 3),
        (r1, "retreat", (g[r1]["depart"] or g[r1]["release"]).q[-1], home[r1], r2, home[r2], True, not handed, opt.seed + 1),
    ]
    for n, what, qa, qb, other, oq, end, present, seed in queries:
        bodies_at(end)
        sc.engage(n, False)
        sc.engage(other, True)
        sc.set_absent(() if present else specimen_bodies)
        w.set_q(other, oq)
        try:
            plans[(n, what)] = plan_joint_path(w, n, qa, qb, seed=min(seed, 2**32 - 1), time_limit=opt.time_limit, planner=opt.planner)
        except PlanningError as e:
            return f"planning {n} {what}: {e}"
        pl = plans[(n, what)]
        seg = segment_clearances(w, n, pl.path)  # for the KRL's C_PTP: in the world the path was planned in
        if seg is not None:
            ptp_clear.setdefault(n, {})[what] = seg
        how = "the straight joint segment is free" if pl.planner == "direct" else pl.planner
        _say(progress, f"      {n} {what}: {pl.path.shape[0]} waypoints, {pl.length_rad:.3f} rad, planned in {pl.planning_s:.3f} s ({how})")
    sc.set_absent(())
    st["planning"] = time.perf_counter() - t1
    # 3. the common clock
    _say(progress, "[4/6] one clock for both robots: waits, sync points, concurrency check ...")
    t1 = time.perf_counter()
    built = _clock(sc, plan, robots, lim, g, plans, home, opt, handed, specimen_bodies)
    if isinstance(built, str):
        return built
    trajs, sync, segs, conc = built
    st["clock"] = time.perf_counter() - t1
    # 4. the whole timeline, densely at common instants (the independent re-check of everything above)
    _say(progress, "[5/6] both robots along the whole timeline at common instants (dense), limits, closest approaches ...")
    t1 = time.perf_counter()
    hit = _check_timeline(sc, plan, trajs, segs, idx_load=idx, handed=handed, specimen_bodies=specimen_bodies)
    st["timeline_check"] = time.perf_counter() - t1
    if hit is not None:
        return hit
    t1 = time.perf_counter()
    numbers, problems = _numbers(sc, plan, robots, lim, trajs, sync, segs, plans, g, open_checks, conc, handed, specimen_bodies)
    st["numbers"] = time.perf_counter() - t1
    numbers["attempt_stages_s"] = st
    sc.M = M_end
    return {"trajs": trajs, "sync": sync, "numbers": numbers, "problems": problems, "plans": plans, "scene": sc,
            "grip": g, "segments": segs, "ptp_clearance": ptp_clear}


def _clock(sc, plan, robots, lim, g, plans, home, opt, handed, specimen_bodies):
    """Both robots' phases on one clock (waits inserted), the sync points, the segments
    ``[(k0, k1, {robot: phase label})]`` and the concurrency decision."""
    from ..engines.timing import DryRunTrajectory, time_joint_path

    r1, r2 = sc.order
    c1, c2 = _sync_name(plan, r1, "CLAMPED"), _sync_name(plan, r2, "CLEAR")
    dt = lim[r1].period
    app = {n: time_joint_path(plans[(n, "approach")].path, lim[n], "approach") for n in (r1, r2)}
    ret = {n: time_joint_path(plans[(n, "retreat")].path, lim[n], "retreat") for n in (r1, r2)}
    q1s = plan.part(r1).q_start
    # robot_1 up to SYNC_R1_CLAMPED
    seq1 = [app[r1]] + ([g[r1]["insert"]] if g[r1]["insert"] is not None else []) + [g[r1]["clamp"]]
    k_in = _n(app[r1])  # the specimen is handed in here (opposed)
    k_c1 = sum(_n(p) for p in seq1)
    n_app2 = _n(app[r2])
    # robot_2's approach: concurrently (ending at SYNC_R1_CLAMPED) when the dense check of both
    # robots at common instants shows it safe; else it starts at SYNC_R1_CLAMPED
    k0 = k_c1
    conc = {"tried": False, "used": False, "reason": ""}
    # the concurrent approach ends exactly at SYNC_R1_CLAMPED (both programs meet there at a
    # phase boundary); it starts at 0 at the earliest, after the hand-in in mode opposed
    # (nothing moves while the operator hands the specimen in)
    kc = k_c1 - n_app2
    lower = k_in if handed else 0
    if not opt.concurrent_approach:
        # on the real cell the two programs are started by hand and run at any override: a timed
        # start is no interlock, so robot_2 moves only once robot_1 has signalled its clamp
        conc["reason"] = (f"{r2} starts its approach at {c1}, once {r1} has clamped: the robots move one at a time "
                          "(a timed start would be no interlock on the cell: both programs are started by hand, at any override)")
    elif k_c1 > 0 and kc < lower:
        conc["reason"] = (f"{r2}'s approach ({n_app2 * dt:.2f} s) is longer than the time before {c1} "
                          + ("after the hand-in " if handed else "") + f"({(k_c1 - lower) * dt:.2f} s): it starts at {c1}")
    elif k_c1 > 0:
        conc["tried"] = True
        from .sync import sync_check

        Q1c = DryRunTrajectory.concat(seq1).q  # (k_c1 + 1, 6): samples 0..k_c1 of the clock
        Q2c = np.vstack([np.tile(home[r2], (kc, 1)), app[r2].q])[: k_c1 + 1]
        L = min(len(Q1c), len(Q2c))
        Q1c, Q2c = Q1c[:L], Q2c[:L]
        # robot_1's jaw is engaged from its insertion on: check in two stretches
        hit = None
        for s, e, eng in ((0, min(k_in, L - 1), False), (min(k_in, L - 1), L - 1, True)):
            if e <= s:
                continue
            sc.engage(r1, eng)
            sc.engage(r2, False)
            sc.set_absent(specimen_bodies if (handed and not eng) else ())
            for cn in sc.carrier0:
                sc.carry(cn, plan.part(cn).q_start)
            hit = sync_check(sc.world, r1, Q1c[s : e + 1], r2, Q2c[s : e + 1])
            if hit is not None:
                break
        sc.set_absent(())
        if hit is None:
            k0 = kc
            conc["used"] = True
            conc["reason"] = (f"{r2} starts its approach at {k0 * dt:.2f} s, while {r1} still moves: the dense check of both "
                              "robots at common instants (<= 1 deg per joint between checks) finds no pair closer than the clearance")
        else:
            conc["reason"] = (f"{r2} waits for {c1} before its approach: started earlier it would come closer than the "
                              f"clearance ({hit['robot']}: {', '.join('-'.join(p) for p in hit['pairs'])})")
    p2 = []
    if k0 > 0:
        p2.append(_wait(robots[r2], home[r2], k0, lim[r2], "open"))
    p2.append(app[r2])
    k_pre2 = k0 + n_app2
    if k_pre2 < k_c1:
        p2.append(_wait(robots[r2], g[r2]["q_pre"], k_c1 - k_pre2, lim[r2], "open"))
    k_ins2 = max(k_pre2, k_c1)
    p2 += [g[r2]["insert"], g[r2]["clamp"]]
    k_L = k_ins2 + _n(g[r2]["insert"]) + _n(g[r2]["clamp"])
    p1 = list(seq1)
    if k_L > k_c1:
        p1.append(_wait(robots[r1], q1s, k_L - k_c1, lim[r1], "closed"))
    p1.append(g[r1]["load"])
    p2.append(g[r2]["load"])
    k_Le = k_L + _n(g[r1]["load"])
    p2 += [g[r2]["release"], g[r2]["depart"], ret[r2]]
    k_r2 = k_Le + _n(g[r2]["release"]) + _n(g[r2]["depart"]) + _n(ret[r2])
    p1.append(_wait(robots[r1], g[r1]["load"].q[-1], k_r2 - k_Le, lim[r1], "closed"))
    dep1 = [g[r1]["depart"]] if g[r1]["depart"] is not None else []  # handed in: taken out by hand
    p1 += [g[r1]["release"], *dep1, ret[r1]]
    k_out = k_r2 + _n(g[r1]["release"])
    k_end = k_out + sum(_n(p) for p in dep1) + _n(ret[r1])
    p2.append(_wait(robots[r2], home[r2], k_end - k_r2, lim[r2], "open"))
    try:
        trajs = {r1: DryRunTrajectory.concat(p1), r2: DryRunTrajectory.concat(p2)}
    except InputError as e:
        return f"the common clock: {e}"
    if trajs[r1].t.size != trajs[r2].t.size:
        return f"the common clock: {trajs[r1].t.size} samples of {r1} against {trajs[r2].t.size} of {r2}"
    clock = np.arange(trajs[r1].t.size) * dt  # one clock: sample k of both at k periods (no summed rounding)
    for tr in trajs.values():
        if np.abs(tr.t - clock).max() > 1e-6:
            return "the common clock: the phases do not lie on whole periods"
        tr.t = clock.copy()
    sync = []
    if handed:
        sync.append(SyncPoint("SYNC_SPECIMEN_IN", k_in * dt, (r1,), f"HALT: the operator hands the specimen into {r1}'s open jaw at its start pose; {r1} then clamps"))
    sync += [
        SyncPoint(c1, k_c1 * dt, (r2,), f"{r1} has clamped its grip ({sc.grip[r1].body}); {r2} may insert"),
        SyncPoint("SYNC_LOAD_START", k_L * dt, (r1, r2), "both robots clamped: the load starts on both at once (one motion clock)"),
        SyncPoint("SYNC_LOAD_END", k_Le * dt, (r1, r2), "the load path has ended on both robots"),
        SyncPoint(c2, k_r2 * dt, (r1,), f"{r2} has released, departed and is home; " + (
            f"{r1} releases (the component stays clamped in its fixture)" if plan.mode == "independent" else
            f"HALT: the operator secures the part (crane or by hand; {r1} alone holds it), then {r1} releases"
            + (" and the operator takes the specimen out of its open jaw" if handed else ""))),
    ]
    segs = {"k_out": k_out, "k_in": k_in, "k_c1": k_c1, "k0": k0, "k_ins2": k_ins2, "k_L": k_L, "k_Le": k_Le, "k_r2": k_r2, "k_end": k_end}
    return trajs, sync, segs, conc


def _runs(labels) -> list[tuple[int, int, str]]:
    """(first, last, label) of each run of equal labels (inclusive, sharing the boundary sample)."""
    lab = np.asarray(labels, dtype=object)
    cut = np.flatnonzero(lab[1:] != lab[:-1]) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, lab.size]
    return [(int(s), int(min(e, lab.size - 1)), str(lab[s])) for s, e in zip(starts, ends, strict=True)]


def _state_at(sc, plan, trajs, k, segs, handed, specimen_bodies):
    """Set the scene's state for common sample ``k``: jaw allowances, absent bodies, carried bodies."""
    r1, r2 = sc.order
    for n in (r1, r2):
        sc.engage(n, trajs[n].phase[k] in ENGAGED or (trajs[n].phase[k] == "wait" and _jaw_at(trajs[n], k) == "closed"))
    sc.set_absent(specimen_bodies if (handed and (k <= segs["k_in"] or k > segs["k_out"])) else ())
    kk = min(max(k, segs["k_L"]), segs["k_Le"])
    for cn in sc.carrier0:
        sc.carry(cn, trajs[cn].q[kk])


_JAW_CACHE: dict = {}


def _jaw_at(traj, k) -> str:
    """The jaw state at sample ``k`` from the phases' own states (a wait knows whether it
    holds the part), in the sample layout of :meth:`DryRunTrajectory.concat`."""
    key = id(traj)
    arr = _JAW_CACHE.get(key)
    if arr is None or arr[0] is not traj:
        js = [np.full(ph.t.size - (1 if i else 0), ph.jaw, dtype=object) for i, ph in enumerate(traj.phases)]
        arr = (traj, np.concatenate(js))
        _JAW_CACHE.clear()
        _JAW_CACHE[key] = arr
    return str(arr[1][k])


def _check_timeline(sc, plan, trajs, segs, idx_load, handed, specimen_bodies):
    """Both robots at every common instant of the whole timeline (densified to <= 1 deg),
    split where a jaw engages or the scene changes; the load at its check samples with the
    carried bodies re-posed. None or why not (str)."""
    from .sync import sync_check

    r1, r2 = sc.order
    Q1, Q2 = trajs[r1].q, trajs[r2].q
    K = Q1.shape[0]
    bounds = sorted({0, K - 1, *(s for s, _, _ in _runs(trajs[r1].phase)), *(s for s, _, _ in _runs(trajs[r2].phase)),
                     segs["k_L"], segs["k_Le"]} | ({segs["k_in"], segs["k_out"]} if handed else set()))
    for s, e in zip(bounds[:-1], bounds[1:], strict=True):
        if e <= s:
            continue
        mid = (s + e) // 2
        _state_at(sc, plan, trajs, mid, segs, handed, specimen_bodies)
        if s >= segs["k_L"] and e <= segs["k_Le"]:
            sel = segs["k_L"] + idx_load
            sel = sel[(sel >= s) & (sel <= e)]
            def carry(k, qa, qb):
                for cn in sc.carrier0:
                    sc.carry(cn, qa if cn == r1 else qb)

            hit = sync_check(sc.world, r1, Q1[sel], r2, Q2[sel], before=carry)
            at = sel
        else:
            hit = sync_check(sc.world, r1, Q1[s : e + 1], r2, Q2[s : e + 1])
            at = np.arange(s, e + 1)
        if hit is not None:
            t = float(trajs[r1].t[at[hit["sample"]]])
            ph = trajs[hit["robot"]].phase[int(np.searchsorted(trajs[r1].t, t - 1e-9))]
            return (f"{hit['robot']} ({ph}) comes closer than {sc.world.margin:g} m at t = {t:.2f} s: "
                    + ", ".join("-".join(p) for p in hit["pairs"]))
    sc.set_absent(())
    return None


def _numbers(sc, plan, robots, lim, trajs, sync, segs, plans, g, open_checks, conc, handed, specimen_bodies):
    """The report's numbers (JSON-ready) and the timing problems."""
    from ..engines.timing import check_limits

    r1, r2 = sc.order
    problems = []
    per = {}
    for n in (r1, r2):
        tr = trajs[n]
        rows = []
        t0 = 0.0
        for ph in tr.phases:
            rep = check_limits(robots[n], ph, lim[n])
            problems += [f"{n} {m}" for m in rep.messages]
            Tq = robots[n].fk(ph.q[:: max(1, ph.q.shape[0] // 2000)], check=False)
            d = {"phase": ph.phase, "t_start_s": t0, "duration_s": ph.duration, "jaw": ph.jaw, "kind": ph.kind,
                 "max_velocity_ratio": float(rep.velocity_ratio.max()), "max_acceleration_ratio": float(rep.acceleration_ratio.max()),
                 "joint_path_rad": ph.path_length_rad,
                 "tcp_path_m": float(np.linalg.norm(np.diff(Tq[:, :3, 3], axis=0), axis=1).sum())}
            if rep.speed_error is not None:
                d["speed_error"] = rep.speed_error
            if ph.speed is not None:
                d["speed_m_s"] = ph.speed
            rows.append(d)
            t0 += ph.duration
        per[n] = {"phases": rows, "total_s": tr.duration()}
    # closest approaches per robot and phase run, at common instants
    clear = {}
    for n in (r1, r2):
        other = r2 if n == r1 else r1
        tab = []
        for s, e, lab in _runs(trajs[n].phase):
            ks = np.unique(np.round(np.linspace(s, e, min(12, e - s + 1))).astype(int))
            best = {}
            for k in ks:
                _state_at(sc, plan, trajs, int(k), segs, handed, specimen_bodies)
                sc.world.set_q(other, trajs[other].q[k])
                for o, (v, lk) in sc.world.object_distances(n, sc.objects(n), trajs[n].q[k]).items():
                    if math.isfinite(v) and (o not in best or v < best[o][0]):
                        best[o] = (float(v), lk)
            tab.append({"phase": lab, "t_start_s": float(trajs[n].t[s]), "t_end_s": float(trajs[n].t[e]), "samples": int(ks.size),
                        "per_object_m": {o: v for o, (v, _) in best.items()}, "per_object_link": {o: lk for o, (_, lk) in best.items()}})
        clear[n] = tab
    sc.set_absent(())
    mins = [(v, n, row["phase"], o) for n in (r1, r2) for row in clear[n] for o, v in row["per_object_m"].items()]
    overall = min(mins) if mins else None
    plan_nums = {f"{n} {w}": {"waypoints": int(p.path.shape[0]), "length_rad": float(p.length_rad), "planning_s": float(p.planning_s),
                              "validation_s": float(p.validation_s), "checks": int(p.checks), "planner": str(p.planner), "seed": int(p.seed)}
                 for (n, w), p in plans.items()}
    parts = []
    for p in plan.parts:
        k = int(np.argmin(p.margins))
        parts.append({"robot": p.robot, "branch": p.branch, "start_pose_base": pose_dict(p.T_base_start),
                      "start_pose_cell": pose_dict(p.T_cell_start), "q_start_deg": [math.degrees(float(v)) for v in p.q_start],
                      "min_margin": float(p.margins[k]), "min_margin_step": k, "limiting_joint": int(p.limiting[k]) or None,
                      "start_margin": float(p.margins[0]), "end_margin": float(p.margins[-1]),
                      "wrench_start_cell": [float(v) for v in p.w_cell[0]], "wrench_end_cell": [float(v) for v in p.w_cell[-1]]})
    grips = {n: {"q_pre_deg": [math.degrees(float(v)) for v in g[n]["q_pre"]], "insert_length_m": g[n]["insert_length_m"],
                 "pre_position_base": pose_dict(g[n]["T_pre"]), "handed_in": g[n]["insert"] is None} for n in (r1, r2)}
    numbers = {
        "two_robot_placement": {"mode": plan.mode, "min_margin": plan.min_margin, "feasible": plan.feasible, "parts": parts,
                                "info": plan.info, "bodies": [b.to_json() for b in plan.bodies],
                                "grips": [gg.to_json() for gg in plan.grips], "load_duration_s": plan.duration},
        "robots": per,
        "sync": [{"name": s.name, "t_s": s.t, "waits": list(s.waits), "text": s.text} for s in sync],
        "concurrency": conc,
        "planning": plan_nums,
        "grip": grips,
        "open_jaw_checks": open_checks,
        "clearance": clear,
        "min_clearance": None if overall is None else {"m": overall[0], "robot": overall[1], "phase": overall[2], "object": overall[3]},
        "total_s": float(trajs[r1].duration()),
        "samples_timed": int(trajs[r1].t.size),
        "segments": {k: float(v * lim[r1].period) for k, v in segs.items()},
    }
    return numbers, problems


# --------------------------------------------------------------------------- outputs

