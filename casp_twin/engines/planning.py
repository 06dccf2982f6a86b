"""Joint-space approach planning with OMPL: the only module that imports ``ompl``.

:func:`plan_joint_path` plans one robot of a :class:`~casp_twin.engines.collision.CollisionWorld`
from ``q_from`` to ``q_to`` while everything else stays where the world has it:

1. start and goal are checked first (:meth:`CollisionWorld.check`, with the world's margin);
   a colliding one raises :class:`~casp_twin.errors.PlanningError` naming the pairs;
2. OMPL (2.x nanobind bindings) plans in ``RealVectorStateSpace(6)`` bounded by the joint
   limits, RRTConnect unless ``planner`` names another geometric planner; the validity
   callback is the world's fast margin test; ``ou.RNG.setSeed(seed)`` runs before any space
   is made, so the same seed gives the same path;
3. the path is shortcut with OMPL's path simplifier (``simplifyMax``: no time budget, so it is
   deterministic too);
4. the simplified path is re-validated densely by this module's own interpolation, not by
   OMPL's motion validator: joint-space straight segments sampled so that no joint moves more
   than 1 deg and the TCP moves at most 1 cm between consecutive checks (:func:`densify`),
   every sample checked with the margin (one batched call of
   :meth:`~casp_twin.engines.collision.CollisionWorld.valid_many`). A path that fails is never returned: the planner runs
   again with a finer motion-check resolution (and the next seed of a fixed sequence) while
   time is left, otherwise :class:`PlanningError`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, PlanningError

MAX_JOINT_STEP = math.radians(1.0)  # [rad] between dense checks
MAX_TCP_STEP = 0.01  # [m] TCP travel between dense checks
#: OMPL's own motion checks: segment length [rad, joint-space L2] of its discrete validator
#: on the first attempt; halved on each retry after a failed dense check
OMPL_SEGMENT = 0.02
MAX_ATTEMPTS = 4
#: OMPL geometric planners accepted by name. Measured on the pillar scene of
#: tests/test_planning.py (5 s limit): RRTConnect 0.4 s, PRM 0.5 s, KPIECE1 / BKPIECE1 /
#: LBKPIECE1 about 1.5 s; the optimizing ones (RRTstar, InformedRRTstar, SORRTstar, PRMstar,
#: BITstar) use the whole limit; RRT found only approximate solutions. FMT and BFMT are not
#: offered: they overran the time limit (FMT took 10.9 s of 5). Same seed, same path holds for
#: the single-threaded planners; PRM / PRMstar grow their roadmap in a second thread, so their
#: paths can depend on thread timing.
PLANNERS = (
    "RRTConnect",
    "RRT",
    "RRTstar",
    "InformedRRTstar",
    "SORRTstar",
    "AORRTC",
    "PRM",
    "PRMstar",
    "KPIECE1",
    "BKPIECE1",
    "LBKPIECE1",
    "BITstar",
)


@dataclass(frozen=True)
class PlanResult:
    """A collision-free joint path.

    Attributes:
        path: (K, 6) waypoints [rad], ``path[0] == q_from``, ``path[-1] == q_to``; straight
            joint-space segments between them.
        length_rad: sum of the segments' joint-space Euclidean lengths [rad].
        planning_s: wall time of OMPL's solve + simplification, all attempts [s].
        validation_s: wall time of the dense re-validation, all attempts [s].
        checks: collision checks of the final dense validation (samples of :func:`densify`).
        planner: the OMPL planner's name.
        seed: the seed of the attempt that produced the path.
        attempts: planner runs needed (1 unless a dense check failed).
        tcp_length_m: TCP travel along the dense samples [m].
        max_joint_step_rad, max_tcp_step_m: largest spacing between dense checks.
    """

    path: np.ndarray
    length_rad: float
    planning_s: float
    validation_s: float
    checks: int
    planner: str = "RRTConnect"
    seed: int = 0
    attempts: int = 1
    tcp_length_m: float = 0.0
    max_joint_step_rad: float = 0.0
    max_tcp_step_m: float = 0.0


def densify(
    robot, path, max_joint_step: float = MAX_JOINT_STEP, max_tcp_step: float = MAX_TCP_STEP
) -> np.ndarray:
    """Samples (M, 6) [rad] of the joint-space polyline ``path (K, 6)``, waypoints included,
    so that between consecutive samples no joint moves more than ``max_joint_step`` [rad] and
    the TCP (``robot.fk``) moves at most ``max_tcp_step`` [m] (straight-line distance)."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != 6 or len(path) < 1:
        raise InputError(f"path must be (K, 6) joint angles, got shape {list(path.shape)}")
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, math.ceil(float(np.abs(b - a).max()) / max_joint_step))
        while True:
            s = np.linspace(0.0, 1.0, n + 1)[:, None]
            qs = a + s * (b - a)
            p = robot.fk(qs, check=False)[:, :3, 3]
            chord = float(np.linalg.norm(np.diff(p, axis=0), axis=1).max()) if n else 0.0
            if chord <= max_tcp_step:
                break
            n = math.ceil(n * chord / max_tcp_step * 1.02) + 1
        out.append(qs[1:])
    return np.vstack(out)


def _check_order(n: int) -> np.ndarray:
    """0..n-1 in a coarse-to-fine order (both ends, then bisection): a colliding stretch is
    hit after a few checks instead of after a sweep from the start."""
    order = [0, n - 1] if n > 1 else [0]
    seen = set(order)
    step = 1 << max(0, (n - 1).bit_length())
    while step > 1:
        for k in range(step // 2, n, step):
            if k not in seen:
                seen.add(k)
                order.append(k)
        step //= 2
    order.extend(k for k in range(n) if k not in seen)
    return np.array(order, dtype=int)


def _dense_ok(world, name: str, dense: np.ndarray) -> int | None:
    """Index of the first colliding sample (in coarse-to-fine order), or None: every sample
    checked in one batched pass (:meth:`CollisionWorld.valid_many`)."""
    ok = world.valid_many(name, dense)
    if ok.all():
        return None
    bad = ~ok
    order = _check_order(len(dense))
    return int(order[np.argmax(bad[order])])


def _check_endpoint(world, name: str, q, what: str) -> np.ndarray:
    robot = world._entry(name).robot
    q = np.asarray(q, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise InputError(f"{what} must be 6 finite joint angles [rad], got {np.asarray(q).tolist()}")
    q = robot.check_q(q, what)[0]
    rep = world.check(name, q)
    if not rep.ok:
        pairs = ", ".join(f"{a} - {b}" for a, b in rep.pairs)
        deg = ", ".join(f"{v:.1f}" for v in np.degrees(q))
        raise PlanningError(
            f"{what} configuration ({deg}) deg of {name} is in collision (clearance "
            f"< {world.margin:g} m): {pairs}"
        )
    return q


def _solve_once(world, name, q_from, q_to, seed, time_limit, planner, segment):
    """One OMPL run; returns (waypoints (K, 6) or None, status text, solve+simplify seconds)."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    robot = world._entry(name).robot
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)  # setSeed warns that generators exist; the reseed still holds
    try:
        ou.RNG.setSeed(int(seed) + 1)  # OMPL ignores seed 0 (it then seeds from the clock)
        ou.setLogLevel(ou.LOG_WARN)
        space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        for i in range(6):
            bounds.setLow(i, float(robot.lower[i]))
            bounds.setHigh(i, float(robot.upper[i]))
        space.setBounds(bounds)
        space.setLongestValidSegmentFraction(min(1.0, segment / space.getMaximumExtent()))
        ss = og.SimpleSetup(space)
        is_valid = world.is_valid
        buf = np.empty(6)
        lock = threading.Lock()  # PRM grows its roadmap in a second thread; the world is stateful

        def valid(state) -> bool:
            with lock:
                for i in range(6):
                    buf[i] = state[i]
                return bool(is_valid(name, buf))

        ss.setStateValidityChecker(valid)
        start, goal = space.allocState(), space.allocState()
        for i in range(6):
            start[i] = float(q_from[i])
            goal[i] = float(q_to[i])
        ss.setStartAndGoalStates(start, goal)
        ss.setPlanner(getattr(og, planner)(ss.getSpaceInformation()))
        t0 = time.perf_counter()
        status = ss.solve(float(time_limit))
        exact = ss.haveExactSolutionPath()
        if not exact:
            return None, status.asString(), time.perf_counter() - t0
        sol = ss.getSolutionPath()
        # shortcutting in fixed step counts (deterministic; simplifyMax's B-spline smoothing
        # costs more checks than it saves path length here)
        ps = og.PathSimplifier(ss.getSpaceInformation())
        ps.reduceVertices(sol)
        ps.partialShortcutPath(sol)
        ps.reduceVertices(sol)
        dt = time.perf_counter() - t0
        pts = np.array([[sol.getState(k)[i] for i in range(6)] for k in range(sol.getStateCount())])
        return pts, status.asString(), dt
    finally:
        ou.setLogLevel(level)


def plan_joint_path(
    world,
    robot_name: str,
    q_from,
    q_to,
    seed: int = 0,
    time_limit: float = 5.0,
    planner: str = "RRTConnect",
) -> PlanResult:
    """A collision-free joint path of ``robot_name`` from ``q_from (6,)`` to ``q_to (6,)`` [rad].

    The other robots stay at their configurations in ``world``; the robot is left at
    ``q_from`` afterwards. ``time_limit`` [s] bounds all planner runs together.

    Raises:
        InputError: bad arguments (shapes, limits, unknown planner or robot).
        PlanningError: start or goal in collision (naming the pairs), or no validated path
            within the time limit.
    """
    if planner not in PLANNERS:
        raise InputError(f"planner must be one of {', '.join(PLANNERS)}, got {planner!r}")
    if not (isinstance(time_limit, (int, float)) and math.isfinite(time_limit) and time_limit > 0):
        raise InputError(f"time_limit must be a number > 0 s, got {time_limit}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"seed must be an integer >= 0, got {seed!r}")
    if seed > 2**32 - 1:  # OMPL's seed is an unsigned 64-bit integer; casp documents 32 bits
        raise InputError(f"seed must be an integer in 0..{2**32 - 1}, got {str(seed)[:30]}")
    robot = world._entry(robot_name).robot
    q_from = _check_endpoint(world, robot_name, q_from, "start")
    q_to = _check_endpoint(world, robot_name, q_to, "goal")
    planning_s = validation_s = 0.0

    def result(pts, dense, name, s, attempts):
        p = robot.fk(dense, check=False)[:, :3, 3]
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        return PlanResult(
            path=pts,
            length_rad=float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()),
            planning_s=planning_s,
            validation_s=validation_s,
            checks=len(dense),
            planner=name,
            seed=s,
            attempts=attempts,
            tcp_length_m=float(steps.sum()),
            max_joint_step_rad=float(np.abs(np.diff(dense, axis=0)).max()) if len(dense) > 1 else 0.0,
            max_tcp_step_m=float(steps.max()) if len(steps) else 0.0,
        )

    # the straight joint segment, densely checked, needs no planner
    t0 = time.perf_counter()
    pts = np.array([q_from, q_to])
    dense = densify(robot, pts)
    bad = _dense_ok(world, robot_name, dense)
    validation_s += time.perf_counter() - t0
    if bad is None:
        world.set_q(robot_name, q_from)
        return result(pts, dense, "direct", int(seed), 0)
    t_end = time.perf_counter() + float(time_limit)  # the planner runs' budget
    segment = OMPL_SEGMENT
    last = "no attempt"
    attempt = -1
    try:
        for attempt in range(MAX_ATTEMPTS):
            left = t_end - time.perf_counter()
            if left <= 0:
                break
            s = int(seed) + 7919 * attempt  # a fixed sequence: reruns repeat exactly
            pts, status, dt = _solve_once(world, robot_name, q_from, q_to, s, left, planner, segment)
            planning_s += dt
            if pts is None:
                last = f"OMPL {planner}: {status}"
                break
            pts[0], pts[-1] = q_from, q_to  # exact end points (OMPL copies them)
            t0 = time.perf_counter()
            dense = densify(robot, pts)
            bad = _dense_ok(world, robot_name, dense)
            validation_s += time.perf_counter() - t0
            if bad is None:
                return result(pts, dense, planner, s, attempt + 1)
            deg = ", ".join(f"{v:.1f}" for v in np.degrees(dense[bad]))
            last = f"attempt {attempt + 1}: the dense check found a collision at ({deg}) deg"
            segment /= 2
    finally:
        world.set_q(robot_name, q_from)
    if attempt == MAX_ATTEMPTS - 1 and last.startswith("attempt"):
        raise PlanningError(
            f"no collision-free path for {robot_name}: each of the {MAX_ATTEMPTS} paths "
            f"{planner} found (seed {seed}) collided under the dense check ({last})"
        )
    raise PlanningError(
        f"no collision-free path for {robot_name} within the time limit of {time_limit:g} s "
        f"(planner {planner}, seed {seed}; {last})"
    )


def path_clearance(world, robot_name: str, path) -> tuple[float, tuple[str, str] | None]:
    """Smallest distance [m] to anything (and the pair) over the dense samples of ``path``
    (:func:`densify`); the robot is left at ``path[0]``. Slower than planning: one full
    distance query per sample."""
    robot = world._entry(robot_name).robot
    dense = densify(robot, path)
    best, pair = math.inf, None
    for q in dense:
        world.set_q(robot_name, q)
        rep = world.check(robot_name)
        if rep.min_distance < best:
            best, pair = rep.min_distance, rep.closest
    world.set_q(robot_name, dense[0])
    return best, pair
