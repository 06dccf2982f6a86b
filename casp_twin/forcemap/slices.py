"""On-demand force-capacity slices: one height z and one tool orientation over an x-y grid.

Straight from the kernels, no prebuilt map: for every grid point, every IK branch inside
the joint limits, the per-axis capacity; the slice keeps the best branch per point.

Why it is fast (about 4x the plain "IK, then the full 12-axis capacity of every branch"):

* points whose wrist centre is out of the arm's reach (with a margin) skip the IK;
* only the one component asked for is evaluated (the same floating-point operations as
  :func:`casp_twin.kernels.statics.axis_capacity`, or of the compiled capacity kernel, so the values
  are bit for bit the same on one kernel backend, see :mod:`casp_twin.kernels._jit`);
* the condition number (an eigenvalue problem, the costliest step) is computed only for the
  best branch of each point, and again for the next one only where that one is singular:
  masking a singular configuration to 0 can only lower its value, so the best non-singular
  branch is found exactly;
* the grid is split over workers (``workers``, default: up to 2): threads of this process on
  the compiled driver (its kernels release the GIL), forked processes on the numpy-driven path;
* with the compiled kernels, each chunk runs through one compiled driver
  (:mod:`casp_twin.kernels._slice_kernel`): reach test, IK, capacity, then per point the branches in
  descending capacity with the collision state and the condition number decided in the same
  loop (a cheap bound of the condition number settles most configurations before the
  eigenvalue solver). The numpy-driven :func:`_slice_points` is the reference and the fallback
  (``CASP_TWIN_SLICE_KERNEL=0``, the numpy backend, a robot with its own engine); on one
  kernel backend both return the same slice bit for bit (tested).

Collision-aware (``collision``, default on): a configuration in collision in the project's
collision model (:class:`casp_twin.engines.collision.ConfigFilter`: the robot's own links with the
tool, the floor and, with a cell, the clamping field, at the dry run's 0.02 m clearance) is
not used; the next best branch is. Only the best branch of each point is checked (then the
next where it collides): a configuration whose capacity cannot be the point's maximum is
never checked. The compiled bounds (:func:`casp_twin.kernels.collision_bounds.classify`) decide
almost all of them; FCL's exact distance the few left near contact. A point that the IK
reaches but where every configuration inside the joint limits collides is
*collision-excluded* (:attr:`Slice.excluded`), shown apart from unreachable points and from
0 kN.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..kernels import _jit
from ..kernels import ik as _ik
from ..kernels import kinematics as _kin
from ..kernels.ik import LABELS
from ..kernels.statics import COMPONENTS
from ..models.poses import pose_matrix

DEFAULT_MARGIN = 0.02  # [m] the collision filter's clearance (casp_twin.engines.collision.DEFAULT_MARGIN)


@dataclass(frozen=True)
class Slice:
    """A capacity slice in the robot's base frame.

    Attributes:
        x, y: (nx,), (ny,) grid coordinates [m].
        value: (ny, nx) capacity of ``component`` [N or N*m], 0 where unreachable.
        branch: (ny, nx) branch code of the best configuration (-1 where unreachable).
        limiting: (ny, nx) 0-based joint that limits it (-1 where none).
        q: (ny, nx, 6) best configuration [rad] (NaN where unreachable).
        excluded: (ny, nx) True where the IK reaches the pose but every configuration inside
            the joint limits collides (value 0, branch -1 there); None when the slice was
            computed without the collision filter.
        margin: the clearance [m] of the collision filter (None without it).
    """

    z: float
    abc_deg: tuple[float, float, float]
    component: str
    x: np.ndarray
    y: np.ndarray
    value: np.ndarray
    branch: np.ndarray
    limiting: np.ndarray
    q: np.ndarray
    excluded: np.ndarray | None = None
    margin: float | None = None

    def peak(self):
        i = np.unravel_index(int(np.argmax(self.value)), self.value.shape)
        return float(self.value[i]), (float(self.x[i[1]]), float(self.y[i[0]]))

    def branch_label(self, iy: int, ix: int) -> str | None:
        b = int(self.branch[iy, ix])
        return LABELS[b] if b >= 0 else None



# --------------------------------------------------------------------------- extent of a slice


def _tcp_offset_xy(robot, abc_deg) -> np.ndarray:
    """Horizontal offset TCP - wrist centre [m] (base frame) at a fixed tool orientation."""
    R = pose_matrix(np.zeros(3), abc_deg)[:3, :3]
    R6 = R @ robot.kin.R_tcp.T
    return (R6 @ (np.asarray(robot.kin.p_tcp) - np.asarray(robot.opw.W6)))[:2]


def reach_circle(robot, abc_deg) -> tuple[np.ndarray, float]:
    """Where the TCP can be at all, in x-y, for the tool orientation ``abc_deg``: a circle.

    Radius: the wrist centre's reach about axis 1, ``a1 + c2 + sqrt(c3^2 + a2^2)``; centre:
    axis 1 shifted by the (constant) horizontal offset of the TCP from the wrist centre
    (zero when the tool points straight down, as in Figure 3).
    """
    o = robot.opw.opw
    r = abs(o["a1"]) + abs(o["c2"]) + math.hypot(o["c3"], o["a2"])
    centre = np.asarray(robot.opw.o_F, dtype=float)[:2] + _tcp_offset_xy(robot, abc_deg)
    return centre, float(r)


def slice_extent(robot, abc_deg, workspace="reach", step: float = 0.01) -> float:
    """Half-width [m] of the square grid: ``workspace`` if a number, else just past the reach."""
    if workspace != "reach":
        return float(workspace)
    c, r = reach_circle(robot, abc_deg)
    return float(np.max(np.abs(c)) + r + max(0.05, 2 * step))


def branch_mask(branches) -> np.ndarray:
    """(8,) bool of the allowed branch codes; ``branches`` None/empty means all."""
    if not branches:
        return np.ones(8, dtype=bool)
    bad = [b for b in branches if b not in LABELS]
    if bad:
        raise InputError(f"branch {bad[0]!r} is not a branch label; labels are: {', '.join(LABELS)}")
    return np.array([lab in branches for lab in LABELS])


def reach_prefilter(robot, T: np.ndarray, slack: float = 1e-3) -> np.ndarray:
    """(N,) False where no IK branch can reach ``T (N, 4, 4)``: the wrist centre is farther
    from axis 2 than the arm's reach (or nearer than its fold), by more than ``slack`` [m].

    Conservative: every pose the IK can reach passes; the IK decides the rest.
    """
    kp, geo = robot.kin, robot.opw
    _, W = _ik.wrist_centre(kp, geo, T)
    Wf = (W - geo.o_F) @ geo.R_F
    rho2 = Wf[:, 0] ** 2 + Wf[:, 1] ** 2 - geo.b * geo.b
    xp = np.sqrt(np.maximum(rho2, 0.0))
    au, av = abs(geo.u), abs(geo.v)
    lo, hi = abs(au - av) - slack, au + av + slack
    ok = np.zeros(T.shape[0], dtype=bool)
    for sgn in (1.0, -1.0):
        d = np.hypot(sgn * xp - geo.P2.real, Wf[:, 2] - geo.P2.imag)
        ok |= (d >= lo) & (d <= hi)
    return ok & (rho2 >= -slack * slack)


def _component_capacity(robot, q: np.ndarray, k):
    """Capacity of component ``k`` alone (an index into ``COMPONENTS``, or a (6,) unit wrench
    direction in base axes), unmasked by the condition number.

    Returns (cap (N,), limiting (N,), z (N, 6, 3), d (N, 6, 3)); z, d give the Jacobian
    (:func:`_jacobian`) of the configurations whose condition number is needed. For an axis
    component the same floating-point operations as
    :func:`casp_twin.kernels.kinematics.fk_jacobian_gravity` and
    :func:`casp_twin.kernels.statics.axis_capacity`, restricted to one row of J; for a direction the
    row is ``J^T d``.
    """
    if (jk := _jit.use(q.shape[0])) is not None:  # compiled: the same operations as Robot.capacity's kernel
        return jk.component_capacity(robot, q, k, par=_jit.parallel())
    kp = robot.kin
    engine = getattr(robot, "engine_frames", None)  # --engine pybullet (casp_twin.engines.twin.PyBulletRobot)
    if engine is not None:
        z, d, g = engine(q)
    else:
        z, p, R = _kin.joint_frames(kp, q)
        p_tcp = p[:, 5] + R[:, 5] @ kp.p_tcp
        d = p_tcp[:, None, :] - p
    if np.ndim(k) == 0:
        k6 = k % 6
        if k6 < 3:  # one component of np.cross(z, d): the same products and difference
            a, b = ((1, 2), (2, 0), (0, 1))[k6]
            row = z[..., a] * d[..., b] - z[..., b] * d[..., a]
        else:
            row = z[..., k6 - 3]
        positive = k < 6
    else:
        w = np.asarray(k, dtype=float)
        row = np.cross(z, d) @ w[:3] + z @ w[3:]
        positive = True
    if engine is None:
        g = _kin.gravity_from_frames(kp, z, p, R, robot.gravity)
        if robot.counterbalance is not None:
            g = g + robot.counterbalance.torque_offset(q)
    up = robot.tau_max - g
    lo = robot.tau_min - g
    gravity_ok = np.all((up >= 0) & (lo <= 0), axis=1)
    upc = np.maximum(up, 1e-300)
    loc = np.minimum(lo, -1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / row
    A = upc * inv
    B = loc * inv
    r = np.maximum(A, B) if positive else -np.minimum(A, B)
    lim = np.argmin(r, axis=-1)
    cap = np.take_along_axis(r, lim[:, None], axis=-1)[:, 0]
    cap = np.where(gravity_ok, cap, 0.0)
    lim = np.where(gravity_ok, lim, -1)
    return cap, lim, z, d


def _jacobian(z: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 6, 6) geometric Jacobian from joint axes z and TCP offsets d (as fk_jacobian_gravity)."""
    J = np.empty((z.shape[0], 6, 6))
    J[:, :3, :] = np.cross(z, d).transpose(0, 2, 1)
    J[:, 3:, :] = z.transpose(0, 2, 1)
    return J


EXCLUDED = -0.5  # working value of a colliding configuration (below 0 kN, above "no IK")


def _slice_points(robot, P: np.ndarray, R: np.ndarray, k: int, allowed: np.ndarray, chunk: int,
                  free=None):
    """Best branch per point of ``P (N, 3)``: value (N,), branch (N,), limiting (N,), q (N, 6),
    excluded (N,). ``free``: None or a callable ``Q (M, 6) -> (M,) bool`` (collision-free)."""
    n = P.shape[0]
    val = np.zeros(n)
    br = np.full(n, -1)
    lim = np.full(n, -1)
    qbest = np.full((n, 6), np.nan)
    excl = np.zeros(n, dtype=bool)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        T = np.tile(np.eye(4), (e - s, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = P[s:e]
        idx = np.flatnonzero(reach_prefilter(robot, T)) + s
        if idx.size == 0:
            continue
        qs, ok = robot.ik_batch(T[idx - s])
        ok &= allowed[None, :]
        if not ok.any():
            continue
        cap, lj, zj, dj = _component_capacity(robot, qs[ok], k)
        m = idx.size
        v = np.full((m, 8), -1.0)
        v[ok] = cap
        L = np.full((m, 8), -1)
        L[ok] = lj
        pos = np.full((m, 8), -1)
        pos[ok] = np.arange(cap.size)
        rows = np.arange(m)
        checked = np.zeros((m, 8), dtype=bool)  # condition number computed
        col_done = np.zeros((m, 8), dtype=bool)  # collision checked (and free)
        # per point: the best branch; it must be collision-free (else the next one), and where
        # it has a capacity, non-singular (else masked to 0: that can only lower it)
        todo = rows
        while todo.size:
            b = np.argmax(v[todo], axis=1)
            cand = v[todo, b] >= 0
            t, b = todo[cand], b[cand]
            if t.size == 0:
                break
            again = []
            if free is not None:
                need = ~col_done[t, b]
                if need.any():
                    tc, bc = t[need], b[need]
                    okc = free(qs[tc, bc])
                    col_done[tc, bc] = okc
                    v[tc[~okc], bc[~okc]] = EXCLUDED
                    L[tc[~okc], bc[~okc]] = -1
                    again.append(tc[~okc])
                    keep = col_done[t, b]
                    t, b = t[keep], b[keep]
            t_chk = (v[t, b] > 0) & ~checked[t, b]
            t, b = t[t_chk], b[t_chk]
            if t.size:
                sel = pos[t, b]
                cond = _kin.condition_number(_jacobian(zj[sel], dj[sel]), robot.char_length)
                checked[t, b] = True
                sing = ~(cond <= robot.cond_max)
                v[t[sing], b[sing]] = 0.0
                L[t[sing], b[sing]] = -1
                again.append(t[sing])
            todo = np.unique(np.concatenate(again)) if again else np.zeros(0, dtype=int)
        b = np.argmax(v, axis=1)
        best = v[rows, b]
        reach = best >= 0
        val[idx] = np.where(reach, np.maximum(best, 0.0), 0.0)
        br[idx] = np.where(reach, b, -1)
        lim[idx] = np.where(reach, L[rows, b], -1)
        qbest[idx[reach]] = qs[rows, b][reach]
        excl[idx] = best == EXCLUDED
    return val, br, lim, qbest, excl


_WORK = {}
_THREADS: dict = {}  # workers -> (pid, ThreadPoolExecutor) of the compiled driver's threads


def _on_kernel(robot, n: int) -> bool:
    """True where :func:`_points` runs on the compiled slice kernel (batches of ``n``)."""
    return (getattr(robot, "engine_frames", None) is None and _jit.use(max(n, _jit.MIN_BATCH)) is not None
            and os.environ.get("CASP_TWIN_SLICE_KERNEL", "1") != "0")


def _points(robot, P, R, k, allowed, chunk, filt):
    """:func:`_slice_points` with ``filt`` (a ConfigFilter or None): on the compiled slice
    kernel (:mod:`casp_twin.kernels._slice_kernel`) when the compiled kernels are in use and the
    robot has no engine of its own, else the numpy-driven path."""
    if _on_kernel(robot, P.shape[0]):
        from ..kernels import _slice_kernel

        return _slice_kernel.slice_points(robot, P, R, k, allowed, chunk, filt)
    return _slice_points(robot, P, R, k, allowed, chunk, None if filt is None else filt.free)


def _worker(args):
    s, e = args
    w = _WORK
    v, b, li, qb, ex = _points(w["robot"], w["P"][s:e], w["R"], w["k"], w["allowed"], w["chunk"],
                               w["free"])
    # write straight into the shared output (an anonymous shared mapping made before the fork)
    w["val"][s:e], w["br"][s:e], w["lim"][s:e], w["q"][s:e], w["ex"][s:e] = v, b, li, qb, ex
    return s


def default_workers() -> int:
    """Workers (threads or processes) for on-demand slices: the usable cores, at most 2."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        n = os.cpu_count() or 1
    return max(1, min(2, n))


def compute_slice(
    robot,
    z: float,
    abc_deg,
    component: str = "fz+",
    step: float = 0.01,
    extent: float | None = None,
    branches: tuple[str, ...] | None = None,
    chunk: int = 8192,
    workers: int | None = None,
    direction=None,
    collision: bool = True,
    cell=None,
    robot_name: str | None = None,
    margin: float | None = None,
) -> Slice:
    """Capacity of ``component`` over a square grid of half-width ``extent`` around the base.

    Args:
        robot: a :class:`casp_twin.models.robot.Robot`.
        z: height in the base frame [m]. abc_deg: tool orientation (KUKA A, B, C) [deg].
        component: one of ``statics.COMPONENTS`` (base axes).
        step: grid step [m]. extent: half-width [m] (default: the arm's reach + 5 cm).
        branches: restrict to these branch labels (default: all).
        workers: threads on the compiled driver, else processes (default
            :func:`default_workers`; 1 = this thread only).
        direction: instead of an axis component, the capacity along this (6,) wrench
            direction in base axes (normalised here; e.g. a tool-frame axis turned into the
            base frame); ``component`` then only labels the slice.
        collision: drop configurations in collision (:class:`casp_twin.engines.collision.ConfigFilter`
            with ``cell``, ``robot_name`` and ``margin``, default 0.02 m); the slice's
            ``excluded`` marks points where every configuration collides. With ``cell`` the
            robot stands where the cell puts it (floor and clamping field); without, on a
            floor at z = 0 of its base frame.
    """
    if direction is None and component not in COMPONENTS:
        raise InputError(f"component must be one of {' '.join(COMPONENTS)}, got {component!r}")
    if direction is not None:
        dvec = np.asarray(direction, dtype=float).reshape(-1)
        if dvec.shape != (6,) or not np.all(np.isfinite(dvec)) or not np.linalg.norm(dvec) > 0:
            raise InputError(f"direction must be 6 finite numbers, not all 0, got {dvec.tolist()}")
        dvec = dvec / np.linalg.norm(dvec)
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step must be > 0 m, got {step}")
    if extent is None:
        geo = robot.opw
        extent = abs(geo.P2.real) + abs(geo.u) + abs(geo.v) + robot.opw.opw["c4"] + 0.05
    allowed = branch_mask(branches)
    n = int(np.floor(extent / step + 1e-9))
    xs = np.arange(-n, n + 1) * step
    ys = xs.copy()
    X, Y = np.meshgrid(xs, ys)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))])
    k = COMPONENTS.index(component) if direction is None else dvec
    R = pose_matrix(np.zeros(3), abc_deg)[:3, :3]
    free = None
    if collision:
        free = collision_filter(robot, cell, robot_name, margin)
    workers = default_workers() if workers is None else max(1, int(workers))
    N = P.shape[0]
    if workers == 1 or N < 4 * chunk:
        val, br, lim, qbest, ex = _points(robot, P, R, k, allowed, chunk, free)
    elif _on_kernel(robot, chunk):
        # the compiled driver releases the GIL in its kernels: threads of this process, no
        # fork (a forked worker pays for its copy-on-write pages and cold caches); FCL's
        # near-contact check, the one step on a shared object, runs under a lock
        from concurrent.futures import ThreadPoolExecutor

        _ = robot.opw
        mid = P[(X.shape[0] // 2) * X.shape[1]:(X.shape[0] // 2 + 1) * X.shape[1]]
        _points(robot, mid, R, k, allowed, chunk, free)  # loads the compiled kernels once
        if free is not None:
            free.warm()
        val = np.empty(N)
        br = np.empty(N, dtype=np.int64)
        lim = np.empty(N, dtype=np.int64)
        qbest = np.empty((N, 6))
        ex = np.empty(N, dtype=bool)

        def part(se):
            s, e = se
            val[s:e], br[s:e], lim[s:e], qbest[s:e], ex[s:e] = _points(robot, P[s:e], R, k, allowed, chunk, free)

        per = -(-N // (workers * 8))  # several parts per thread: the reachable points are uneven
        pool = _THREADS.get(workers)
        if pool is None or pool[0] != os.getpid():  # kept: its threads keep their buffers (30 MB each)
            if len(_THREADS) > 4:
                for _pid, ex_ in _THREADS.values():
                    if _pid == os.getpid():
                        ex_.shutdown(wait=False)
                _THREADS.clear()
            pool = _THREADS[workers] = (os.getpid(), ThreadPoolExecutor(workers, thread_name_prefix="casp-slice"))
        for _ in pool[1].map(part, [(s, min(s + per, N)) for s in range(0, N, per)]):
            pass
    else:
        import mmap
        import multiprocessing as mp

        _ = robot.opw  # derive (and verify) the IK geometry once, before forking
        # one grid row here first: the compiled kernels (and FCL's near-contact path) load
        # from numba's cache once, in this process, not once in every forked worker
        mid = P[(X.shape[0] // 2) * X.shape[1]:(X.shape[0] // 2 + 1) * X.shape[1]]
        _points(robot, mid, R, k, allowed, chunk, free)
        if free is not None:
            free.warm()
        buf = mmap.mmap(-1, N * 8 * 10)  # MAP_SHARED | MAP_ANONYMOUS: shared with the forked workers
        sv = np.frombuffer(buf, dtype=np.float64, count=N, offset=0)
        sb = np.frombuffer(buf, dtype=np.int64, count=N, offset=8 * N)
        sl_ = np.frombuffer(buf, dtype=np.int64, count=N, offset=16 * N)
        sq = np.frombuffer(buf, dtype=np.float64, count=6 * N, offset=24 * N).reshape(N, 6)
        sx = np.frombuffer(buf, dtype=np.bool_, count=N, offset=72 * N)
        done = False
        _WORK.update(robot=robot, P=P, R=R, k=k, allowed=allowed, chunk=chunk, val=sv, br=sb, lim=sl_, q=sq,
                     ex=sx, free=free)
        # several parts per worker: the reachable points are not spread evenly over the rows
        per = -(-N // (workers * 8))
        parts = [(s, min(s + per, N)) for s in range(0, N, per)]
        try:
            ctx = mp.get_context("fork")
            with ctx.Pool(workers) as pool:
                for _ in pool.imap_unordered(_worker, parts):
                    pass
            # the results stay in the mapping (no copy): the arrays keep it alive, and it is
            # unmapped when the last of them goes
            val, br, lim, qbest, ex = sv, sb, sl_, sq, sx
            done = True
        finally:
            _WORK.clear()
            if not done:
                del sv, sb, sl_, sq, sx  # release the views before closing the mapping
                buf.close()
    shape = X.shape
    return Slice(
        float(z), tuple(float(a) for a in abc_deg), component, xs, ys,
        val.reshape(shape), br.reshape(shape), lim.reshape(shape), qbest.reshape(shape + (6,)),
        ex.reshape(shape) if collision else None, float(DEFAULT_MARGIN if margin is None else margin) if collision else None,
    )


_FILTERS: dict = {}


def collision_filter(robot, cell=None, robot_name: str | None = None, margin: float | None = None):
    """A :class:`casp_twin.engines.collision.ConfigFilter` for ``robot`` (in ``cell`` as
    ``robot_name``), built once per robot, cell and margin in this process."""
    from ..engines.collision import ConfigFilter

    m = DEFAULT_MARGIN if margin is None else float(margin)
    key = (id(robot), id(cell), robot_name, m)
    f = _FILTERS.get(key)
    if f is None or f[0] is not robot or f[1] is not cell:
        f = (robot, cell, ConfigFilter(robot, cell, robot_name, m))
        if len(_FILTERS) > 16:
            _FILTERS.clear()
        _FILTERS[key] = f
    return f[2]
