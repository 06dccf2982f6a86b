"""Bounding-volume kernels of the fast collision check (numpy and numba only, no engine).

:class:`casp_twin.engines.collision.CollisionWorld` answers "is every checked pair at least ``margin``
apart?" with FCL's exact distance, but calls FCL only for the pairs these kernels cannot
decide. Every shape has

- a bounding sphere;
- one or two *outer* boxes that contain it: the box itself; for a cylinder its bounding box
  and the same box turned 45 deg about the axis (together an octagonal prism, at most 8 % of
  the radius outside the cylinder); for a sphere its cube;
- one or two *inner* boxes inside it: the box itself; for a cylinder the inscribed square
  prism and its 45 deg twin; for a sphere the inscribed cube.

For a pair, the largest separation along a separating-axis candidate (the 15 axes of two
boxes) of any outer-box pair, or the sphere gap, is a lower bound of the Euclidean distance:
the pair is *free* when it is at least the margin. Inner boxes that overlap on all 15 axes
(by more than ``OVERLAP_TOL``) prove an overlap: the pair *collides*. Only the pairs left,
those within the margin of contact, go to FCL. Both decisions are exact consequences of
convexity, so the answer is FCL's own; the tests compare it with FCL on every pair.

A configuration's frames come from the joint origins ``O_j`` and their products with the
axis skew (:func:`casp_twin.engines.collision._fk_arrays`), one configuration at a time in a compiled
loop; :func:`classify` runs that loop over a batch.

:func:`classify` (batches: slices, heatmaps, map builds, placement) decides the same thing with
less work than the pair-by-pair :func:`_state` (kept for :func:`pair_bounds`, whose bounds
order FCL's calls, and as :func:`classify_ref`, the reference of the tests and of
``tools/bench_map.py``): the self pairs of two bodies whose body spheres keep the margin are
skipped together, sphere tests compare squared distances, a sphere is tested against a box
through the box's body frame, boxes are posed only for the separating-axis tests, all in one
compiled loop over the configurations. For a pair the bounds leave near contact it also
computes an *upper* bound of the distance: two points of the shapes (box, cylinder, sphere)
from alternating projections; closer than the margin by more than :data:`UPPER_TOL`, the
pair is in violation (COLLIDES) without FCL. So COLLIDES from :func:`classify` means "closer
than the margin", from :func:`_state` "overlapping".

numba compiles the kernels when it is installed (a dependency); without it the same
functions run as plain Python (correct, slow).

Size: hand-inlined numba bounding-volume tests (sphere, capsule, box pairs); shared
helpers cost compile time, so the repeated blocks are kept in place.
"""

from __future__ import annotations

import math

import numpy as np

try:  # pragma: no cover - which branch runs depends on the installation
    from numba import njit
except ImportError:  # pragma: no cover
    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

#: depth [m] by which inner boxes must overlap on every axis to count as a proven overlap
OVERLAP_TOL = 1e-6
_PAR_EPS = 1e-6  # |A_i x B_j| below this: (nearly) parallel edges, the axis is skipped

FREE, COLLIDES, NEAR = 0, 1, 2

#: [m] a pair counts as closer than the margin without FCL when two points of its shapes are
#: closer than margin - UPPER_TOL (alternating projections, :func:`_upper_bound`). FCL's GJK
#: distance of a cylinder and a box or cylinder can exceed the true distance by up to about
#: 3e-4 m (seen over 12,000 random pairs; spheres and boxes: 1e-15): the tolerance keeps
#: this decision FCL's own (2 mm, about 6 times that)
UPPER_TOL = 2e-3
_BOX, _CYL, _SPH, _MESH = 0, 1, 2, 3
_PROJ_ITERS = 12


@njit(cache=True)
def _frames(Og, OK, OK2, Tcb, q, bodies):
    """Fill ``bodies (7, 3, 4)`` with the base and joint frames (rotation | origin)."""
    for r in range(3):
        for c in range(4):
            bodies[0, r, c] = Tcb[r, c]
    A = np.empty((3, 4))
    for j in range(6):
        s = math.sin(q[j])
        c1 = 1.0 - math.cos(q[j])
        for r in range(3):
            for c in range(4):
                A[r, c] = Og[j, r, c] + s * OK[j, r, c] + c1 * OK2[j, r, c]
        for r in range(3):
            for c in range(4):
                v = bodies[j, r, 0] * A[0, c] + bodies[j, r, 1] * A[1, c] + bodies[j, r, 2] * A[2, c]
                if c == 3:
                    v += bodies[j, r, 3]
                bodies[j + 1, r, c] = v


@njit(cache=True)
def _place(bodies, body, L, out):
    """``out (K, 3, 4)`` = body frame of each item @ its local transform ``L (K, 3, 4)``."""
    for k in range(L.shape[0]):
        b = body[k]
        for r in range(3):
            for c in range(4):
                v = bodies[b, r, 0] * L[k, 0, c] + bodies[b, r, 1] * L[k, 1, c] + bodies[b, r, 2] * L[k, 2, c]
                if c == 3:
                    v += bodies[b, r, 3]
                out[k, r, c] = v


@njit(cache=True)
def _sat(TA, ka, EA, TB, kb, EB, W, stop):
    """Largest separation [m] of boxes ``TA[ka]``, ``TB[kb]`` (poses (3, 4), half extents
    ``EA[ka]``, ``EB[kb]`` (3,)) over the 15
    separating-axis candidates (unit axes): a lower bound of their distance, <= 0 when no
    candidate separates them (then they overlap by at least -value along every axis).
    Returns early with the first separation >= ``stop``. ``W (3, 7)``: scratch space."""
    d0 = TB[kb, 0, 3] - TA[ka, 0, 3]
    d1 = TB[kb, 1, 3] - TA[ka, 1, 3]
    d2 = TB[kb, 2, 3] - TA[ka, 2, 3]
    for i in range(3):
        W[i, 6] = TA[ka, 0, i] * d0 + TA[ka, 1, i] * d1 + TA[ka, 2, i] * d2
        for j in range(3):
            v = TA[ka, 0, i] * TB[kb, 0, j] + TA[ka, 1, i] * TB[kb, 1, j] + TA[ka, 2, i] * TB[kb, 2, j]
            W[i, j] = v
            W[i, 3 + j] = abs(v)
    best = -1e300
    for i in range(3):
        s = abs(W[i, 6]) - EA[ka, i] - (EB[kb, 0] * W[i, 3 + 0] + EB[kb, 1] * W[i, 3 + 1] + EB[kb, 2] * W[i, 3 + 2])
        if s > best:
            best = s
            if s >= stop:
                return s
    for j in range(3):
        s = abs(W[0, 6] * W[0, j] + W[1, 6] * W[1, j] + W[2, 6] * W[2, j]) - EB[kb, j] - (
            EA[ka, 0] * W[0, 3 + j] + EA[ka, 1] * W[1, 3 + j] + EA[ka, 2] * W[2, 3 + j])
        if s > best:
            best = s
            if s >= stop:
                return s
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            n2 = 1.0 - W[i, j] * W[i, j]
            if n2 < _PAR_EPS * _PAR_EPS:
                continue
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            ra = EA[ka, i1] * W[i2, 3 + j] + EA[ka, i2] * W[i1, 3 + j]
            rb = EB[kb, j1] * W[i, 3 + j2] + EB[kb, j2] * W[i, 3 + j1]
            s = (abs(W[i2, 6] * W[i1, j] - W[i1, 6] * W[i2, j]) - ra - rb) / math.sqrt(n2)
            if s > best:
                best = s
                if s >= stop:
                    return s
    return best


@njit(cache=True, inline="always")
def _point_box(C, c, T, k, E):
    """Distance [m] from point ``C[c] (3,)`` to the box ``T[k] (3, 4)``, half extents ``E[k]``."""
    d2 = 0.0
    x, y, z = C[c, 0] - T[k, 0, 3], C[c, 1] - T[k, 1, 3], C[c, 2] - T[k, 2, 3]
    for i in range(3):
        v = abs(T[k, 0, i] * x + T[k, 1, i] * y + T[k, 2, i] * z) - E[k, i]
        if v > 0.0:
            d2 += v * v
    return math.sqrt(d2)


@njit(cache=True)
def _pair(CA, a, ra, CB, b, rb, a0, a1, b0, b1, TA, EOA, EIA, TB, EOB, EIB, margin, W):
    """(lower bound of the distance, proven overlap) of shapes ``CA[a]`` (sphere centre,
    radius ``ra``) and ``CB[b]``; boxes ``a0:a1`` of the first in TA/EOA/EIA, ``b0:b1`` of
    the second in TB/EOB/EIB. Indices, not slices: no array views in the hot loop."""
    dx = CA[a, 0] - CB[b, 0]
    dy = CA[a, 1] - CB[b, 1]
    dz = CA[a, 2] - CB[b, 2]
    lb = math.sqrt(dx * dx + dy * dy + dz * dz) - ra - rb
    if lb >= margin:
        return lb, False
    # each shape's bounding sphere against the other's first outer box (strong for big boxes)
    g = _point_box(CA, a, TB, b0, EOB) - ra
    if g > lb:
        lb = g
        if lb >= margin:
            return lb, False
    g = _point_box(CB, b, TA, a0, EOA) - rb
    if g > lb:
        lb = g
        if lb >= margin:
            return lb, False
    for ka in range(a0, a1):
        for kb in range(b0, b1):
            g = _sat(TA, ka, EOA, TB, kb, EOB, W, margin)
            if g > lb:
                lb = g
                if lb >= margin:
                    return lb, False
    for ka in range(a0, a1):
        for kb in range(b0, b1):
            if _sat(TA, ka, EIA, TB, kb, EIB, W, -OVERLAP_TOL) < -OVERLAP_TOL:
                return lb, True
    return lb, False


@njit(cache=True)
def _state(Og, OK, OK2, Tcb, q, sbody, sc, sr, bbody, bL, beo, bei, bstart,
           stc, str_, stT, steo, stei, ststart, self_p, stat_p, margin, bodies, C, TB,
           lb, hit, full):
    """Pair bounds of one configuration into ``lb``/``hit`` (self pairs first, then static
    pairs); returns FREE, COLLIDES or NEAR. ``full`` False: stop at the first proven
    overlap (the remaining entries are then not filled)."""
    _frames(Og, OK, OK2, Tcb, q, bodies)
    S = sbody.shape[0]
    for s in range(S):
        b = sbody[s]
        for r in range(3):
            C[s, r] = bodies[b, r, 0] * sc[s, 0] + bodies[b, r, 1] * sc[s, 1] + bodies[b, r, 2] * sc[s, 2] + bodies[b, r, 3]
    _place(bodies, bbody, bL, TB)
    W = np.empty((3, 7))
    status = FREE
    n1 = self_p.shape[0]
    for p in range(n1):
        a = self_p[p, 0]
        b = self_p[p, 1]
        dx = C[a, 0] - C[b, 0]
        dy = C[a, 1] - C[b, 1]
        dz = C[a, 2] - C[b, 2]
        g = math.sqrt(dx * dx + dy * dy + dz * dz) - sr[a] - sr[b]
        if g >= margin:
            lb[p] = g
            hit[p] = False
            continue
        # a's sphere against b's first outer box (inline: cheaper than the full pair test)
        k = bstart[b]
        x = C[a, 0] - TB[k, 0, 3]
        y = C[a, 1] - TB[k, 1, 3]
        z = C[a, 2] - TB[k, 2, 3]
        d2 = 0.0
        for i in range(3):
            u = abs(TB[k, 0, i] * x + TB[k, 1, i] * y + TB[k, 2, i] * z) - beo[k, i]
            if u > 0.0:
                d2 += u * u
        g = math.sqrt(d2) - sr[a]
        if g >= margin:
            lb[p] = g
            hit[p] = False
            continue
        v, h = _pair(C, a, sr[a], C, b, sr[b], bstart[a], bstart[a + 1], bstart[b], bstart[b + 1],
                     TB, beo, bei, TB, beo, bei, margin, W)
        lb[p] = v
        hit[p] = h
        if h:
            status = COLLIDES
            if not full:
                return status
        elif v < margin and status == FREE:
            status = NEAR
    for p in range(stat_p.shape[0]):
        a = stat_p[p, 0]
        b = stat_p[p, 1]
        dx = C[a, 0] - stc[b, 0]
        dy = C[a, 1] - stc[b, 1]
        dz = C[a, 2] - stc[b, 2]
        g = math.sqrt(dx * dx + dy * dy + dz * dz) - sr[a] - str_[b]
        if g >= margin:
            lb[n1 + p] = g
            hit[n1 + p] = False
            continue
        # the shape's sphere against the static shape's first outer box (floor, field: big)
        k = ststart[b]
        x = C[a, 0] - stT[k, 0, 3]
        y = C[a, 1] - stT[k, 1, 3]
        z = C[a, 2] - stT[k, 2, 3]
        d2 = 0.0
        for i in range(3):
            u = abs(stT[k, 0, i] * x + stT[k, 1, i] * y + stT[k, 2, i] * z) - steo[k, i]
            if u > 0.0:
                d2 += u * u
        g = math.sqrt(d2) - sr[a]
        if g >= margin:
            lb[n1 + p] = g
            hit[n1 + p] = False
            continue
        v, h = _pair(C, a, sr[a], stc, b, str_[b], bstart[a], bstart[a + 1], ststart[b], ststart[b + 1],
                     TB, beo, bei, stT, steo, stei, margin, W)
        lb[n1 + p] = v
        hit[n1 + p] = h
        if h:
            status = COLLIDES
            if not full:
                return status
        elif v < margin and status == FREE:
            status = NEAR
    return status


@njit(cache=True)
def _kinds(start, EO, EI):
    """Shape kind per shape from its boxes (the conventions of :func:`shape_boxes`): two
    boxes a cylinder, inner extents -1 a mesh, inner equal to outer a box, else a sphere."""
    n = start.shape[0] - 1
    out = np.empty(n, dtype=np.int64)
    for s in range(n):
        k = start[s]
        if start[s + 1] - k == 2:
            out[s] = _CYL
        elif EI[k, 0] < 0.0:
            out[s] = _MESH
        elif EI[k, 0] == EO[k, 0] and EI[k, 1] == EO[k, 1] and EI[k, 2] == EO[k, 2]:
            out[s] = _BOX
        else:
            out[s] = _SPH
    return out


@njit(cache=True, inline="always")
def _project(T, k, E, kind, x, out):
    """Closest point ``out (3,)`` to ``x (3,)`` of the shape whose first box is ``T[k]``
    (its frame: box, cylinder along z, sphere) with outer half extents ``E[k]``."""
    l0 = x[0] - T[k, 0, 3]
    l1 = x[1] - T[k, 1, 3]
    l2 = x[2] - T[k, 2, 3]
    u0 = T[k, 0, 0] * l0 + T[k, 1, 0] * l1 + T[k, 2, 0] * l2
    u1 = T[k, 0, 1] * l0 + T[k, 1, 1] * l1 + T[k, 2, 1] * l2
    u2 = T[k, 0, 2] * l0 + T[k, 1, 2] * l1 + T[k, 2, 2] * l2
    if kind == _BOX:
        u0 = min(max(u0, -E[k, 0]), E[k, 0])
        u1 = min(max(u1, -E[k, 1]), E[k, 1])
        u2 = min(max(u2, -E[k, 2]), E[k, 2])
    elif kind == _CYL:
        u2 = min(max(u2, -E[k, 2]), E[k, 2])
        rho = math.sqrt(u0 * u0 + u1 * u1)
        if rho > E[k, 0]:
            f = E[k, 0] / rho
            u0 *= f
            u1 *= f
    else:
        rho = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if rho > E[k, 0]:
            f = E[k, 0] / rho
            u0 *= f
            u1 *= f
            u2 *= f
    for r in range(3):
        out[r] = T[k, r, 0] * u0 + T[k, r, 1] * u1 + T[k, r, 2] * u2 + T[k, r, 3]


@njit(cache=True)
def _upper_bound(TA, ka, EA, kindA, TB, kb, EB, kindB, stop, X):
    """An upper bound [m] of the distance of two shapes (box, cylinder or sphere; inf with a
    mesh): the distance of a point of each, from alternating projections (which converge to
    a closest pair of convex shapes), starting at B's centre; returns early once it is below
    ``stop``. ``X (3, 3)``: scratch."""
    if kindA == _MESH or kindB == _MESH:
        return math.inf
    for r in range(3):
        X[0, r] = TB[kb, r, 3]
    best = math.inf
    for _ in range(_PROJ_ITERS):
        _project(TA, ka, EA, kindA, X[0], X[1])  # a point of A
        _project(TB, kb, EB, kindB, X[1], X[2])  # a point of B
        d0 = X[1, 0] - X[2, 0]
        d1 = X[1, 1] - X[2, 1]
        d2 = X[1, 2] - X[2, 2]
        d = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if d < best:
            best = d
            if best < stop:
                return best
        for r in range(3):
            X[0, r] = X[2, r]
    return best


@njit(cache=True)
def _stable_order(key):
    """Stable argsort of a short int64 array (insertion sort: numba's mergesort costs
    seconds of compile time; the arrays here hold a few hundred pairs)."""
    n = key.shape[0]
    order = np.arange(n)
    for i in range(1, n):
        j = i
        o = order[i]
        while j > 0 and key[order[j - 1]] > key[o]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = o
    return order


@njit(cache=True)
def _prep(sbody, sc, sr, self_p, stat_p, str_, margin):
    """Margin-dependent data of :func:`_state_fast`, once per batch: per body a sphere
    (body frame) around its shapes' spheres, the self pairs grouped by body pair (``order``,
    ``gstart``, ``gab``), and the squared sphere thresholds ``(r_a + r_b + margin)^2`` of
    every pair (self, then static)."""
    S = sbody.shape[0]
    nb = 0
    for s in range(S):
        nb = max(nb, sbody[s] + 1)
    nb = max(nb, 7)
    lo = np.full((nb, 3), 1e300)
    hi = np.full((nb, 3), -1e300)
    for s in range(S):
        b = sbody[s]
        for r in range(3):
            lo[b, r] = min(lo[b, r], sc[s, r] - sr[s])
            hi[b, r] = max(hi[b, r], sc[s, r] + sr[s])
    bc = np.zeros((nb, 3))
    brad = np.zeros(nb)
    for b in range(nb):
        if lo[b, 0] > hi[b, 0]:
            continue
        for r in range(3):
            bc[b, r] = 0.5 * (lo[b, r] + hi[b, r])
    for s in range(S):
        b = sbody[s]
        dx = sc[s, 0] - bc[b, 0]
        dy = sc[s, 1] - bc[b, 1]
        dz = sc[s, 2] - bc[b, 2]
        # outward rounding: the body sphere must contain every shape's sphere
        brad[b] = max(brad[b], (math.sqrt(dx * dx + dy * dy + dz * dz) + sr[s]) * (1.0 + 1e-12) + 1e-12)
    P1 = self_p.shape[0]
    key = np.empty(P1, dtype=np.int64)
    for p in range(P1):
        key[p] = sbody[self_p[p, 0]] * nb + sbody[self_p[p, 1]]
    order = _stable_order(key)
    G = 0
    for n in range(P1):
        if n == 0 or key[order[n]] != key[order[n - 1]]:
            G += 1
    gstart = np.empty(G + 1, dtype=np.int64)
    gab = np.empty((G, 2), dtype=np.int64)
    g = 0
    for n in range(P1):
        if n == 0 or key[order[n]] != key[order[n - 1]]:
            gstart[g] = n
            gab[g, 0] = key[order[n]] // nb
            gab[g, 1] = key[order[n]] % nb
            g += 1
    gstart[G] = P1
    # static pairs grouped by (robot body, static shape)
    P2 = stat_p.shape[0]
    M = 1
    for p in range(P2):
        M = max(M, stat_p[p, 1] + 1)
    skey = np.empty(P2, dtype=np.int64)
    for p in range(P2):
        skey[p] = sbody[stat_p[p, 0]] * M + stat_p[p, 1]
    sorder = _stable_order(skey)
    G2 = 0
    for n in range(P2):
        if n == 0 or skey[sorder[n]] != skey[sorder[n - 1]]:
            G2 += 1
    sgstart = np.empty(G2 + 1, dtype=np.int64)
    sgab = np.empty((G2, 2), dtype=np.int64)
    g = 0
    for n in range(P2):
        if n == 0 or skey[sorder[n]] != skey[sorder[n - 1]]:
            sgstart[g] = n
            sgab[g, 0] = skey[sorder[n]] // M
            sgab[g, 1] = skey[sorder[n]] % M
            g += 1
    sgstart[G2] = P2
    thr = np.empty(P1 + stat_p.shape[0])
    for p in range(P1):
        t = sr[self_p[p, 0]] + sr[self_p[p, 1]] + margin
        thr[p] = t * t if t > 0.0 else -1.0
    for p in range(stat_p.shape[0]):
        t = sr[stat_p[p, 0]] + str_[stat_p[p, 1]] + margin
        thr[P1 + p] = t * t if t > 0.0 else -1.0
    return bc, brad, order, gstart, gab, thr, sorder, sgstart, sgab


@njit(cache=True)
def _pose_boxes(bodies, bbody, bL, k0, k1, TB, done):
    """Pose robot boxes ``k0:k1`` into ``TB`` once per configuration (``done``); a call, not
    inlined: only the rare separating-axis tests need posed boxes."""
    for k in range(k0, k1):
        _box_at(bodies, bbody, bL, k, TB, done)


@njit(cache=True, inline="always")
def _box_at(bodies, bbody, bL, k, TB, done):
    """Pose robot box ``k`` into ``TB[k]`` once per configuration (``done[k]``)."""
    if not done[k]:
        b = bbody[k]
        for r in range(3):
            for c in range(4):
                v = bodies[b, r, 0] * bL[k, 0, c] + bodies[b, r, 1] * bL[k, 1, c] + bodies[b, r, 2] * bL[k, 2, c]
                if c == 3:
                    v += bodies[b, r, 3]
                TB[k, r, c] = v
        done[k] = True


@njit(cache=True, inline="always")
def _pb_body(x0, x1, x2, bodies, bbody, bL, k, E):
    """Distance [m] from the point ``x`` (cell frame) to robot box ``k`` (outer half extents
    ``E[k]``), through the box's body frame: the box itself is not posed."""
    b = bbody[k]
    l0 = x0 - bodies[b, 0, 3]
    l1 = x1 - bodies[b, 1, 3]
    l2 = x2 - bodies[b, 2, 3]
    y0 = bodies[b, 0, 0] * l0 + bodies[b, 1, 0] * l1 + bodies[b, 2, 0] * l2 - bL[k, 0, 3]
    y1 = bodies[b, 0, 1] * l0 + bodies[b, 1, 1] * l1 + bodies[b, 2, 1] * l2 - bL[k, 1, 3]
    y2 = bodies[b, 0, 2] * l0 + bodies[b, 1, 2] * l1 + bodies[b, 2, 2] * l2 - bL[k, 2, 3]
    d2 = 0.0
    for i in range(3):
        u = abs(bL[k, 0, i] * y0 + bL[k, 1, i] * y1 + bL[k, 2, i] * y2) - E[k, i]
        if u > 0.0:
            d2 += u * u
    return math.sqrt(d2)


@njit(cache=True)
def _states_fast(Q, N, out, Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
                 stc, str_, stT, steo, stei, ststart, self_p, stat_p, margin,
                 bc, brad, order, gstart, gab, thr, sorder, sgstart, sgab, kr, ks):
    """``out[n]`` = FREE, COLLIDES or NEAR of configuration ``Q[n]``, ``n < N``: the
    classification of :func:`_state` (``full`` False) with less work. The self pairs of two
    bodies whose body spheres keep the margin are not looked at one by one, sphere tests
    compare squared distances, a box is posed only when a test needs it, and the tests are
    written out in one loop over the configurations (a compiled call with many array
    arguments costs about as much as the tests of a configuration). A configuration stops
    at its first proven overlap."""
    bodies = np.empty((7, 3, 4))
    C = np.empty((sbody.shape[0], 3))
    CB = np.empty((bc.shape[0], 3))
    TB = np.empty((bbody.shape[0], 3, 4))
    done = np.zeros(bbody.shape[0], dtype=np.bool_)
    W = np.empty((3, 7))
    X = np.empty((3, 3))
    S = sbody.shape[0]
    n1 = self_p.shape[0]
    gperm = np.arange(gab.shape[0])
    stat_first = False
    for nq in range(N):
        _frames(Og, OK, OK2, Tcb, Q[nq], bodies)
        for s in range(S):
            b = sbody[s]
            for r in range(3):
                C[s, r] = bodies[b, r, 0] * sc[s, 0] + bodies[b, r, 1] * sc[s, 1] + bodies[b, r, 2] * sc[s, 2] + bodies[b, r, 3]
        for k in range(bbody.shape[0]):
            done[k] = False
        for b in range(bc.shape[0]):
            for r in range(3):
                CB[b, r] = bodies[b, r, 0] * bc[b, 0] + bodies[b, r, 1] * bc[b, 1] + bodies[b, r, 2] * bc[b, 2] + bodies[b, r, 3]
        status = FREE
        hit_g = -1
        hit_s = False
        # the part that found the last configuration's overlap goes first (a configuration
        # stops at its first proven overlap; the answer does not depend on the order)
        for phase in range(2):
            if status == COLLIDES:
                break
            if (phase == 0) != stat_first:
                for gi in range(gab.shape[0]):
                    g = gperm[gi]
                    ba = gab[g, 0]
                    bb = gab[g, 1]
                    dx = CB[ba, 0] - CB[bb, 0]
                    dy = CB[ba, 1] - CB[bb, 1]
                    dz = CB[ba, 2] - CB[bb, 2]
                    if math.sqrt(dx * dx + dy * dy + dz * dz) - brad[ba] - brad[bb] >= margin:
                        continue
                    last = -1
                    skip = False
                    for n in range(gstart[g], gstart[g + 1]):
                        p = order[n]
                        a = self_p[p, 0]
                        if a != last:  # shape a's sphere against body bb's sphere: all of a's pairs here
                            last = a
                            dx = C[a, 0] - CB[bb, 0]
                            dy = C[a, 1] - CB[bb, 1]
                            dz = C[a, 2] - CB[bb, 2]
                            skip = math.sqrt(dx * dx + dy * dy + dz * dz) - sr[a] - brad[bb] >= margin
                        if skip:
                            continue
                        b = self_p[p, 1]
                        dx = C[a, 0] - C[b, 0]
                        dy = C[a, 1] - C[b, 1]
                        dz = C[a, 2] - C[b, 2]
                        if dx * dx + dy * dy + dz * dz >= thr[p]:
                            continue
                        # a's sphere against b's first outer box, then b's against a's
                        if _pb_body(C[a, 0], C[a, 1], C[a, 2], bodies, bbody, bL, bstart[b], beo) - sr[a] >= margin:
                            continue
                        if _pb_body(C[b, 0], C[b, 1], C[b, 2], bodies, bbody, bL, bstart[a], beo) - sr[b] >= margin:
                            continue
                        _pose_boxes(bodies, bbody, bL, bstart[a], bstart[a + 1], TB, done)
                        _pose_boxes(bodies, bbody, bL, bstart[b], bstart[b + 1], TB, done)
                        st = _boxes_status(TB, bstart[a], bstart[a + 1], beo, bei, TB, bstart[b], bstart[b + 1],
                                           beo, bei, margin, W)
                        if st == NEAR and _upper_bound(TB, bstart[a], beo, kr[a], TB, bstart[b], beo, kr[b],
                                                       margin - UPPER_TOL, X) < margin - UPPER_TOL:
                            st = COLLIDES
                        if st == COLLIDES:
                            status = COLLIDES
                            break
                        if st == NEAR:
                            status = NEAR
                    if status == COLLIDES:
                        hit_g = gi
                        break
            else:
                for g in range(sgab.shape[0]):
                    if status == COLLIDES:
                        break
                    # the body's sphere against the static shape's first (outer) box
                    ba = sgab[g, 0]
                    k = ststart[sgab[g, 1]]
                    x = CB[ba, 0] - stT[k, 0, 3]
                    y = CB[ba, 1] - stT[k, 1, 3]
                    z = CB[ba, 2] - stT[k, 2, 3]
                    d2 = 0.0
                    for i in range(3):
                        u = abs(stT[k, 0, i] * x + stT[k, 1, i] * y + stT[k, 2, i] * z) - steo[k, i]
                        if u > 0.0:
                            d2 += u * u
                    if math.sqrt(d2) - brad[ba] >= margin:
                        continue
                    for n in range(sgstart[g], sgstart[g + 1]):
                        p = sorder[n]
                        a = stat_p[p, 0]
                        b = stat_p[p, 1]
                        dx = C[a, 0] - stc[b, 0]
                        dy = C[a, 1] - stc[b, 1]
                        dz = C[a, 2] - stc[b, 2]
                        if dx * dx + dy * dy + dz * dz >= thr[n1 + p]:
                            continue
                        # the shape's sphere against the static shape's first box (floor, field: big)
                        k = ststart[b]
                        x = C[a, 0] - stT[k, 0, 3]
                        y = C[a, 1] - stT[k, 1, 3]
                        z = C[a, 2] - stT[k, 2, 3]
                        d2 = 0.0
                        for i in range(3):
                            u = abs(stT[k, 0, i] * x + stT[k, 1, i] * y + stT[k, 2, i] * z) - steo[k, i]
                            if u > 0.0:
                                d2 += u * u
                        if math.sqrt(d2) - sr[a] >= margin:
                            continue
                        if _pb_body(stc[b, 0], stc[b, 1], stc[b, 2], bodies, bbody, bL, bstart[a], beo) - str_[b] >= margin:
                            continue
                        _pose_boxes(bodies, bbody, bL, bstart[a], bstart[a + 1], TB, done)
                        st = _boxes_status(TB, bstart[a], bstart[a + 1], beo, bei, stT, ststart[b], ststart[b + 1],
                                           steo, stei, margin, W)
                        if st == NEAR and _upper_bound(TB, bstart[a], beo, kr[a], stT, ststart[b], steo, ks[b],
                                                       margin - UPPER_TOL, X) < margin - UPPER_TOL:
                            st = COLLIDES
                        if st == COLLIDES:
                            status = COLLIDES
                            hit_s = True
                            break
                        if st == NEAR:
                            status = NEAR
        if status == COLLIDES:
            stat_first = hit_s
            if hit_g > 0:  # move to the front
                g = gperm[hit_g]
                for m in range(hit_g, 0, -1):
                    gperm[m] = gperm[m - 1]
                gperm[0] = g
        out[nq] = status


@njit(cache=True, nogil=True)  # the slice driver runs it on several threads
def classify_into(Q, N, F, Ia, margin, out):
    """``out[:N]`` = :func:`classify` of ``Q[:N]`` (no allocation of the result)."""
    (Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
     stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL) = _views(F, Ia)
    bc, brad, order, gstart, gab, thr, sorder, sgstart, sgab = _prep(sbody, sc, sr, self_p, stat_p, str_, margin)
    _states_fast(Q, N, out, Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
                 stc, str_, stT, steo, stei, ststart, self_p, stat_p, margin,
                 bc, brad, order, gstart, gab, thr, sorder, sgstart, sgab,
                 _kinds(bstart, beo, bei), _kinds(ststart, steo, stei))


@njit(cache=True)
def _boxes_status(TA, a0, a1, EOA, EIA, TB, b0, b1, EOB, EIB, margin, W):
    """The box tests of :func:`_pair` for a pair whose sphere tests did not decide: FREE
    when an outer-box separation keeps the margin, COLLIDES when inner boxes overlap, else
    NEAR."""
    for ka in range(a0, a1):
        for kb in range(b0, b1):
            if _sat(TA, ka, EOA, TB, kb, EOB, W, margin) >= margin:
                return FREE
    for ka in range(a0, a1):
        for kb in range(b0, b1):
            if _sat(TA, ka, EIA, TB, kb, EIB, W, -OVERLAP_TOL) < -OVERLAP_TOL:
                return COLLIDES
    return NEAR


def pack(Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
         stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL):
    """All kernel inputs in one float64 and one int64 array (a compiled call's cost grows
    with its number of arguments): ``(F, Ia)`` for :func:`classify`, :func:`pair_bounds` and
    :func:`shape_poses`. Shapes: Og, OK, OK2 (6, 3, 4), Tcb (3, 4); per robot shape sbody (S,),
    sc (S, 3), sr (S,), sL (S, 3, 4); per robot box bbody, bL (B, 3, 4), beo, bei (B, 3);
    bstart (S + 1,); per static shape stc (M, 3), str_ (M,), ststart (M + 1,); per static box
    stT (Bs, 3, 4), steo, stei (Bs, 3); pairs self_p (P1, 2), stat_p (P2, 2)."""
    S, B, M, Bs = len(sbody), len(bbody), len(str_), len(stT)
    F = np.concatenate([np.ravel(a).astype(float) for a in (
        Og, OK, OK2, Tcb, sc, sr, bL, beo, bei, stc, str_, stT, steo, stei, sL)])
    Ia = np.concatenate([np.array([S, B, M, Bs, len(self_p), len(stat_p)], dtype=np.int64)] + [
        np.ravel(a).astype(np.int64) for a in (sbody, bbody, bstart, ststart, self_p, stat_p)])
    return np.ascontiguousarray(F), np.ascontiguousarray(Ia)


@njit(cache=True)
def _views(F, Ia):
    S, B, M, Bs, P1, P2 = Ia[0], Ia[1], Ia[2], Ia[3], Ia[4], Ia[5]
    o = 0
    Og = F[o:o + 72].reshape((6, 3, 4))
    o += 72
    OK = F[o:o + 72].reshape((6, 3, 4))
    o += 72
    OK2 = F[o:o + 72].reshape((6, 3, 4))
    o += 72
    Tcb = F[o:o + 12].reshape((3, 4))
    o += 12
    sc = F[o:o + 3 * S].reshape((S, 3))
    o += 3 * S
    sr = F[o:o + S]
    o += S
    bL = F[o:o + 12 * B].reshape((B, 3, 4))
    o += 12 * B
    beo = F[o:o + 3 * B].reshape((B, 3))
    o += 3 * B
    bei = F[o:o + 3 * B].reshape((B, 3))
    o += 3 * B
    stc = F[o:o + 3 * M].reshape((M, 3))
    o += 3 * M
    str_ = F[o:o + M]
    o += M
    stT = F[o:o + 12 * Bs].reshape((Bs, 3, 4))
    o += 12 * Bs
    steo = F[o:o + 3 * Bs].reshape((Bs, 3))
    o += 3 * Bs
    stei = F[o:o + 3 * Bs].reshape((Bs, 3))
    o += 3 * Bs
    sL = F[o:o + 12 * S].reshape((S, 3, 4))
    k = 6
    sbody = Ia[k:k + S]
    k += S
    bbody = Ia[k:k + B]
    k += B
    bstart = Ia[k:k + S + 1]
    k += S + 1
    ststart = Ia[k:k + M + 1]
    k += M + 1
    self_p = Ia[k:k + 2 * P1].reshape((P1, 2))
    k += 2 * P1
    stat_p = Ia[k:k + 2 * P2].reshape((P2, 2))
    return (Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
            stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL)


@njit(cache=True)
def classify(Q, F, Ia, margin):
    """FREE / COLLIDES / NEAR (int8) of every configuration of ``Q (N, 6)`` [rad]."""
    out = np.empty(Q.shape[0], dtype=np.int8)
    classify_into(Q, Q.shape[0], F, Ia, margin, out)
    return out


@njit(cache=True)
def classify_ref(Q, F, Ia, margin):
    """:func:`classify` on :func:`_state` (every pair one by one): the reference of the tests."""
    (Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
     stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL) = _views(F, Ia)
    N = Q.shape[0]
    out = np.empty(N, dtype=np.int8)
    bodies = np.empty((7, 3, 4))
    C = np.empty((sbody.shape[0], 3))
    TB = np.empty((bbody.shape[0], 3, 4))
    P = self_p.shape[0] + stat_p.shape[0]
    lb = np.empty(P)
    hit = np.empty(P, dtype=np.bool_)
    full = N < 0  # False, as a run-time bool: the same compiled _state as pair_bounds
    for n in range(N):
        out[n] = _state(Og, OK, OK2, Tcb, Q[n], sbody, sc, sr, bbody, bL, beo, bei, bstart,
                        stc, str_, stT, steo, stei, ststart, self_p, stat_p, margin, bodies, C, TB,
                        lb, hit, full)
    return out


@njit(cache=True)
def pair_bounds(q, F, Ia, margin, full, lb, hit, TS):
    """One configuration ``q (6,)``: returns its status; fills the lower bound ``lb (P,)`` [m]
    and proven overlap ``hit (P,)`` of every pair (all of them when ``full`` or when the
    status is not COLLIDES) and the shapes' poses ``TS (S, 3, 4)`` (for FCL)."""
    (Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
     stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL) = _views(F, Ia)
    bodies = np.empty((7, 3, 4))
    C = np.empty((sbody.shape[0], 3))
    TB = np.empty((bbody.shape[0], 3, 4))
    st = _state(Og, OK, OK2, Tcb, q, sbody, sc, sr, bbody, bL, beo, bei, bstart,
                stc, str_, stT, steo, stei, ststart, self_p, stat_p, margin, bodies, C, TB,
                lb, hit, full)
    _place(bodies, sbody, sL, TS)
    return st


@njit(cache=True)
def shape_poses(q, F, Ia):
    """(S, 3, 4) cell-frame poses of a robot's shapes at ``q (6,)``."""
    (Og, OK, OK2, Tcb, sbody, sc, sr, bbody, bL, beo, bei, bstart,
     stc, str_, stT, steo, stei, ststart, self_p, stat_p, sL) = _views(F, Ia)
    bodies = np.empty((7, 3, 4))
    _frames(Og, OK, OK2, Tcb, q, bodies)
    TS = np.empty((sbody.shape[0], 3, 4))
    _place(bodies, sbody, sL, TS)
    return TS


def _rz45(T: np.ndarray) -> np.ndarray:
    c = math.sqrt(0.5)
    Rz = np.array([[c, -c, 0.0, 0.0], [c, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return T @ Rz


def shape_boxes(kind: str, params, T: np.ndarray, mesh_vertices=None):
    """Outer and inner boxes of one shape whose frame is ``T (4, 4)``:
    a list of ``(T_box (4, 4), outer half extents (3,), inner half extents (3,))``.

    Meshes get their vertices' bounding box as the outer box and no inner box (inner half
    extents -1: they never prove an overlap)."""
    if kind == "box":
        h = np.asarray(params, dtype=float) / 2
        return [(T, h, h)]
    if kind == "cylinder":
        r, L = float(params[0]), float(params[1])
        ho = np.array([r, r, L / 2])
        hi = np.array([r * math.sqrt(0.5), r * math.sqrt(0.5), L / 2])
        return [(T, ho, hi), (_rz45(T), ho, hi)]
    if kind == "sphere":
        r = float(params[0])
        return [(T, np.full(3, r), np.full(3, r / math.sqrt(3.0)))]
    v = np.asarray(mesh_vertices, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    Tc = T.copy()
    Tc[:3, 3] = T[:3, :3] @ ((lo + hi) / 2) + T[:3, 3]
    return [(Tc, (hi - lo) / 2, np.full(3, -1.0))]
