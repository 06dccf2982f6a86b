"""Compiled (numba) driver of :func:`casp_twin.forcemap.slices.compute_slice`: one chunk of grid points
through the reach test, the IK, the capacity of one component and the per-point choice of
the best branch, with the collision filter and the condition number inside the same loop.

The same floating-point operations as the numpy-driven path of :mod:`casp_twin.forcemap.slices`
(which stays as the reference and the fallback): the IK, the capacity and the condition
number are the kernels of :mod:`casp_twin.kernels._jit_kernels`; the collision state of a
configuration is :func:`casp_twin.kernels.collision_bounds.classify`'s. Per point the branches are
visited in descending order of capacity and the first one that is collision-free (and, with
a capacity above 0, not singular) is the point's value: a configuration whose capacity
cannot be the point's maximum is never checked for collision. A configuration the bounds
leave near contact is handed back (``PEND``) for FCL's exact distance, and the point is
finished by a second call (``resume``) once its state is known.

Only :mod:`casp_twin.forcemap.slices` imports this module (it imports numba).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from . import collision_bounds as _cb
from ._jit_kernels import _cond, _jit, component_range, ik_range

EXCLUDED = -0.5  # working value of a colliding configuration (as slices.EXCLUDED)
UNKNOWN, FREE, COLLIDES, PENDING = 0, 1, 2, 3


@_jit()
def poses_range(P, Rtool, Rt, pt, W6, R_F, o_F, b, P2r, P2i, lo, hi, slack, T, idx):
    """Grid points ``P (N, 3)`` whose wrist centre passes the reach test of
    :func:`casp_twin.forcemap.slices.reach_prefilter` (same formulas): their TCP poses into
    ``T (N, 4, 4)``, their indices into ``idx (N,)``; returns how many."""
    m = 0
    R6 = np.empty((3, 3))
    for a in range(3):
        for c in range(3):
            R6[a, c] = Rtool[a, 0] * Rt[c, 0] + Rtool[a, 1] * Rt[c, 1] + Rtool[a, 2] * Rt[c, 2]
    off = np.empty(3)
    for a in range(3):
        off[a] = -(R6[a, 0] * pt[0] + R6[a, 1] * pt[1] + R6[a, 2] * pt[2]) + (
            R6[a, 0] * W6[0] + R6[a, 1] * W6[1] + R6[a, 2] * W6[2])
    for i in range(P.shape[0]):
        dx = P[i, 0] + off[0] - o_F[0]
        dy = P[i, 1] + off[1] - o_F[1]
        dz = P[i, 2] + off[2] - o_F[2]
        X = dx * R_F[0, 0] + dy * R_F[1, 0] + dz * R_F[2, 0]
        Y = dx * R_F[0, 1] + dy * R_F[1, 1] + dz * R_F[2, 1]
        Z = dx * R_F[0, 2] + dy * R_F[1, 2] + dz * R_F[2, 2]
        rho2 = X * X + Y * Y - b * b
        if rho2 < -slack * slack:
            continue
        xp = math.sqrt(max(rho2, 0.0))
        ok = False
        for sgn in (1.0, -1.0):
            d = math.hypot(sgn * xp - P2r, Z - P2i)
            if d >= lo and d <= hi:
                ok = True
        if not ok:
            continue
        for a in range(3):
            for c in range(3):
                T[m, a, c] = Rtool[a, c]
            T[m, a, 3] = P[i, a]
            T[m, 3, a] = 0.0
        T[m, 3, 3] = 1.0
        idx[m] = i
        m += 1
    return m


@_jit()
def _argmax(v):
    """np.argmax of ``v (8,)``: the first maximum, the first NaN if any."""
    b = 0
    best = v[0]
    if best != best:
        return 0
    for j in range(1, v.shape[0]):
        x = v[j]
        if x != x:
            return j
        if x > best:
            best = x
            b = j
    return b


@_jit()
def _cond_upper(J, L, M):
    """An upper bound of the scaled condition number of ``J (6, 6)`` (as
    kinematics.condition_number: linear rows over ``L``): ||Js||_F ||Js^-1||_F, the inverse
    by Gauss-Jordan elimination with partial pivoting in ``M (6, 12)``; inf when a pivot
    vanishes. At most 6 times the condition number."""
    inv = 1.0 / L
    fro = 0.0
    for a in range(6):
        sa = inv if a < 3 else 1.0
        for j in range(6):
            x = J[a, j] * sa
            M[a, j] = x
            M[a, 6 + j] = 1.0 if a == j else 0.0
            fro += x * x
    for c in range(6):
        piv = c
        big = abs(M[c, c])
        for r in range(c + 1, 6):
            if abs(M[r, c]) > big:
                big = abs(M[r, c])
                piv = r
        if not (big > 0.0):
            return math.inf
        if piv != c:
            for j in range(12):
                t = M[c, j]
                M[c, j] = M[piv, j]
                M[piv, j] = t
        f = 1.0 / M[c, c]
        for j in range(12):
            M[c, j] *= f
        for r in range(6):
            if r != c:
                g = M[r, c]
                if g != 0.0:
                    for j in range(12):
                        M[r, j] -= g * M[c, j]
    fi = 0.0
    for a in range(6):
        for j in range(6, 12):
            fi += M[a, j] * M[a, j]
    return math.sqrt(fro) * math.sqrt(fi)


@_jit()
def choose_range(act, napply, npend, QS, V, LL, POS, COL, CHK, ZZ, DD, L, cond_max, use_col,
                 PEND, PB, VAL, BR, LIM, QB, EX, QR, SR, IR):
    """Advance the points ``act`` (as slices._slice_points, per point the best branch).
    ``V, LL, POS, COL, CHK (m, 8)``: capacity (-1 no IK), limiting joint, row into ``ZZ, DD``
    (the capacity kernel's joint axes and TCP offsets), collision state, condition number
    checked. First the collision states ``SR[:napply]`` of the configurations requested by
    the previous call (points ``IR[:napply]``) are taken in; then each point of ``act`` goes
    on until it is done (VAL, BR, LIM, QB, EX, indexed by the point), needs a configuration
    checked (into ``QR``, ``IR``: the caller classifies them in one batch,
    :func:`casp_twin.kernels.collision_bounds.classify_into`, and calls again with those points) or
    has one the bounds leave near contact (``PEND[npend:]``, its branch in ``PB``, for FCL).
    Returns (configurations requested, points pending in total)."""
    J = np.empty((6, 6))
    A = np.empty((6, 6))
    M = np.empty((6, 12))
    d = np.empty(6)
    e = np.empty(6)
    for r in range(napply):
        i = IR[r]
        b = _argmax(V[i])
        st = SR[r]
        COL[i, b] = FREE if st == _cb.FREE else (COLLIDES if st == _cb.COLLIDES else PENDING)
    nreq = 0
    for r in range(act.shape[0]):
        i = act[r]
        v = V[i]
        finished = False
        while True:
            b = _argmax(v)
            if not (v[b] >= 0.0):
                finished = True
                break
            if use_col and COL[i, b] != FREE:
                c = COL[i, b]
                if c == UNKNOWN:  # to the batched check
                    for j in range(6):
                        QR[nreq, j] = QS[i, b, j]
                    IR[nreq] = i
                    nreq += 1
                    break
                if c == PENDING:
                    PEND[npend] = i
                    PB[npend] = b
                    npend += 1
                    break
                # COLLIDES
                v[b] = EXCLUDED
                LL[i, b] = -1
                continue
            if v[b] > 0.0 and not CHK[i, b]:
                s = POS[i, b]
                # the Jacobian as slices._jacobian: np.cross(z, d) rows, then z
                for j in range(6):
                    z0, z1, z2 = ZZ[s, j, 0], ZZ[s, j, 1], ZZ[s, j, 2]
                    d0, d1, d2 = DD[s, j, 0], DD[s, j, 1], DD[s, j, 2]
                    J[0, j] = z1 * d2 - z2 * d1
                    J[1, j] = z2 * d0 - z0 * d2
                    J[2, j] = z0 * d1 - z1 * d0
                    J[3, j] = z0
                    J[4, j] = z1
                    J[5, j] = z2
                CHK[i, b] = True
                # the eigenvalue solver only where the cheap bound cannot show cond <= cond_max
                # (with room for the solver's rounding)
                if _cond_upper(J, L, M) <= cond_max * (1.0 - 1e-6):
                    cond = 0.0
                else:
                    cond = _cond(J, L, A, d, e)
                if not (cond <= cond_max):
                    v[b] = 0.0
                    LL[i, b] = -1
                    continue
            finished = True
            break
        if not finished:
            continue
        b = _argmax(v)
        best = v[b]
        if best >= 0.0:
            VAL[i] = max(best, 0.0)
            BR[i] = b
            LIM[i] = LL[i, b]
            for j in range(6):
                QB[i, j] = QS[i, b, j]
        else:
            VAL[i] = 0.0
            BR[i] = -1
            LIM[i] = -1
            for j in range(6):
                QB[i, j] = math.nan
        EX[i] = best == EXCLUDED
    return nreq, npend


@_jit()
def gather_range(m, Q, OKm, allowed, V, LL, POS, COL, CHK, QOK):
    """Reset the state of points ``[0, m)`` from the IK: ``OKm (m, 8)`` and ``allowed (8,)``;
    the allowed solutions into ``QOK``; returns how many."""
    n = 0
    for i in range(m):
        for c in range(8):
            COL[i, c] = UNKNOWN
            CHK[i, c] = False
            LL[i, c] = -1
            V[i, c] = -1.0
            if OKm[i, c] and allowed[c]:
                POS[i, c] = n
                for j in range(6):
                    QOK[n, j] = Q[i, c, j]
                n += 1
            else:
                POS[i, c] = -1
    return n


@_jit()
def scatter_range(m, POS, CAP, LJ, V, LL):
    for i in range(m):
        for c in range(8):
            s = POS[i, c]
            if s >= 0:
                V[i, c] = CAP[s]
                LL[i, c] = LJ[s]


_LOCAL = threading.local()
_NEAR_LOCK = threading.Lock()  # FCL's near-contact check poses the one collision world


def _buffers(c: int):
    """Working arrays for chunks of ``c`` points, kept for the next call in this thread
    (a worker thread runs several parts: fresh arrays would fault their pages in every
    time): 30 MB per thread at the default chunk of 8192 points."""
    _BUF = getattr(_LOCAL, "buf", None)
    if _BUF is None:
        _BUF = _LOCAL.buf = {}
    b = _BUF.get(c)
    if b is None:
        _BUF.clear()
        b = (
            np.empty((c, 4, 4)), np.empty(c, dtype=np.int64), np.empty((c, 8, 6)),
            np.empty((c, 8), dtype=np.bool_), np.empty((c, 8)), np.empty((c, 8), dtype=np.int64),
            np.empty((c, 8), dtype=np.int64), np.empty((c, 8), dtype=np.int8),
            np.empty((c, 8), dtype=np.bool_), np.empty((8 * c, 6)), np.empty(8 * c),
            np.empty(8 * c, dtype=np.int64), np.empty((8 * c, 6, 3)), np.empty((8 * c, 6, 3)),
            np.empty(c, dtype=np.int64), np.empty(c, dtype=np.int64), np.empty((c, 6)),
            np.empty(c, dtype=np.int8), np.empty(c, dtype=np.int64),
            # per-chunk outputs, indexed by the chunk's reachable row
            np.empty(c), np.empty(c, dtype=np.int64), np.empty(c, dtype=np.int64),
            np.empty((c, 6)), np.empty(c, dtype=np.bool_),
        )
        _BUF[c] = b
    return b


def slice_points(robot, P, R, k, allowed, chunk, filt):
    """:func:`casp_twin.forcemap.slices._slice_points` on the compiled kernels; ``filt`` a
    :class:`casp_twin.engines.collision.ConfigFilter` or None."""
    from ._jit_kernels import _axes, _f
    from ._jit_kernels import _cb as _cbw

    n = P.shape[0]
    kp, geo = robot.kin, robot.opw
    val = np.zeros(n)
    br = np.full(n, -1, dtype=np.int64)
    lim = np.full(n, -1, dtype=np.int64)
    qbest = np.full((n, 6), np.nan)
    excl = np.zeros(n, dtype=bool)
    au, av = abs(geo.u), abs(geo.v)
    slack = 1e-3
    lo, hi = abs(au - av) - slack, au + av + slack
    Rt, pt, W6, R_F, o_F = _f(kp.R_tcp), _f(kp.p_tcp), _f(geo.W6), _f(geo.R_F), _f(geo.o_F)
    R0, p0, ax = _f(kp.R0), _f(kp.p0), _axes(kp)
    ik_args = (
        Rt, pt, W6, R_F, o_F, float(geo.s1), float(geo.s2), float(geo.s3), float(geo.s6),
        float(geo.b), float(geo.P2.real), float(geo.P2.imag), float(geo.u.real), float(geo.u.imag),
        float(geo.v.real), float(geo.v.imag), _f(geo.B), _f(geo.C56), R0, p0, ax,
        _f(robot.lower), _f(robot.upper), True, True,
    )
    use_w = np.ndim(k) != 0
    w = _f(k) if use_w else np.zeros(6)
    cap_args = (R0, p0, ax, pt, _f(kp.mass), _f(kp.mcom), _f(robot.gravity), *_cbw(robot.counterbalance),
                _f(robot.tau_min), _f(robot.tau_max), 0 if use_w else int(k), w, bool(use_w))
    if filt is not None:
        F, Ia, margin = filt.kernel_args()
    else:
        F, Ia, margin = np.zeros(228), np.zeros(8, dtype=np.int64), 0.0  # an empty model
    allowed = np.ascontiguousarray(allowed, dtype=np.bool_)
    Rtool = _f(R)
    (T, idx, Q, OKm, V, LL, POS, COL, CHK, QOK, CAP, LJ, ZZ, DD, PEND, PB, QR, SR, IR,
     VALc, BRc, LIMc, QBc, EXc) = _buffers(min(chunk, n))
    L, cmax = float(robot.char_length), float(robot.cond_max)
    for s in range(0, n, chunk):
        e = min(s + chunk, n)
        m = poses_range(P[s:e], Rtool, Rt, pt, W6, R_F, o_F, float(geo.b), float(geo.P2.real),
                        float(geo.P2.imag), lo, hi, slack, T, idx)
        if m == 0:
            continue
        ik_range(0, m, T, *ik_args, Q, OKm)
        nok = gather_range(m, Q, OKm, allowed, V, LL, POS, COL, CHK, QOK)
        if nok == 0:
            continue
        component_range(0, nok, QOK, *cap_args, CAP, LJ, ZZ, DD)
        scatter_range(m, POS, CAP, LJ, V, LL)
        act = np.arange(m, dtype=np.int64)
        use_col = filt is not None
        while act.size:
            napply, npend = 0, 0
            while True:  # the points advance together, one batched collision pass per round
                nreq, npend = choose_range(act, napply, npend, Q, V, LL, POS, COL, CHK, ZZ, DD, L, cmax,
                                           use_col, PEND, PB, VALc, BRc, LIMc, QBc, EXc, QR, SR, IR)
                if nreq == 0:
                    break
                _cb.classify_into(QR, nreq, F, Ia, margin, SR)
                act, napply = IR[:nreq].copy(), nreq
            if npend == 0:
                break
            act = PEND[:npend].copy()  # FCL's exact distance for those near contact
            pb = PB[:npend]
            with _NEAR_LOCK:
                nf = filt.near_free(Q[act, pb])
            COL[act, pb] = np.where(nf, FREE, COLLIDES)
        g = idx[:m] + s
        val[g], br[g], lim[g], qbest[g], excl[g] = VALc[:m], BRc[:m], LIMc[:m], QBc[:m], EXc[:m]
    return val, br, lim, qbest, excl
