"""Compiled (numba) kernels: FK, Jacobian, gravity, condition number, the 12 per-axis
capacities, the wrench margin and the OPW IK, one configuration (or pose) per loop step.

The same formulas as the numpy reference (:mod:`casp_twin.kernels.kinematics`,
:mod:`casp_twin.kernels.statics`, :mod:`casp_twin.kernels.ik`), written for a 6R chain with the frames in
closed form: per joint one fixed origin rotation, one Rodrigues rotation about the joint
axis, no 4x4 products and no temporaries in memory. The condition number comes from the
eigenvalues of the 6x6 matrix ``Js Js^T`` (as the reference, which calls LAPACK's
``eigvalsh``), in the kernel: a Householder reduction to tridiagonal form, then only the two
extreme eigenvalues by Laguerre's method (the implicit QL method where that does not settle).

Each kernel is an ``@njit(nogil=True)`` function over a row range ``[i0, i1)``; :func:`_run`
splits a batch into row ranges and runs them on a thread pool, one thread per usable core
(``CASP_TWIN_THREADS`` caps it), without the GIL. Why threads and not numba's ``prange``:
``prange`` kernels are a second compiled variant of every kernel (a cold compile of all
kernels took 12.5 s of CPU with ``prange`` drivers against 7.4 s without, on this project's
2-core machine), the threading layer of numba's pip wheels (``workqueue``) is neither
thread- nor fork-safe, and the forked workers of map builds and slices need the one-thread
variant anyway. Only :mod:`casp_twin.kernels._jit` and the dispatching public functions import this
module (it imports numba).

Size: hand-inlined numba kernels; a shared inlined helper costs compile time on every
fresh install, so the repeated blocks are kept in place (measured: docs/force-map.md).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit


def _jit(**kw):
    """``njit(cache=True)`` with IEEE division (1/0 = inf, as numpy), falling back to no disk cache if numba finds no writable cache
    directory (read-only install and no NUMBA_CACHE_DIR)."""

    def deco(f):
        try:
            return njit(cache=True, nogil=True, error_model="numpy", **kw)(f)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return njit(cache=False, nogil=True, error_model="numpy", **kw)(f)

    return deco


MIN_ROWS_PER_THREAD = 256  # below this a batch runs on the calling thread only


# --------------------------------------------------------------------------- frames


@_jit()
def _frames(q, i, R0, p0, ax, upto, z, p, R):
    """Joint frames of row ``i`` of ``q`` (as kinematics.joint_frames): z (6, 3) axes,
    p (6, 3) origins, R (6, 3, 3) orientations after each joint's rotation. With ``i = -1``,
    ``q (2, 6)`` holds the cosines and sines of the angles instead (the IK knows them).

    ``ax (6, 5)``: per joint the axis (kx, ky, kz), the index of the coordinate axis it lies
    on (-1: none; then a Rodrigues rotation, else only two columns change, as the numpy
    reference does) and 1 where the origin's rotation is the identity (skipped)."""
    r00 = 1.0
    r01 = 0.0
    r02 = 0.0
    r10 = 0.0
    r11 = 1.0
    r12 = 0.0
    r20 = 0.0
    r21 = 0.0
    r22 = 1.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for j in range(upto):
        # t += R @ p0[j]
        a0 = p0[j, 0]
        a1 = p0[j, 1]
        a2 = p0[j, 2]
        tx += r00 * a0 + r01 * a1 + r02 * a2
        ty += r10 * a0 + r11 * a1 + r12 * a2
        tz += r20 * a0 + r21 * a1 + r22 * a2
        # S = R @ R0[j]
        if ax[j, 4] != 0.0:
            s00, s01, s02, s10, s11, s12, s20, s21, s22 = r00, r01, r02, r10, r11, r12, r20, r21, r22
        else:
            b = R0[j]
            s00 = r00 * b[0, 0] + r01 * b[1, 0] + r02 * b[2, 0]
            s01 = r00 * b[0, 1] + r01 * b[1, 1] + r02 * b[2, 1]
            s02 = r00 * b[0, 2] + r01 * b[1, 2] + r02 * b[2, 2]
            s10 = r10 * b[0, 0] + r11 * b[1, 0] + r12 * b[2, 0]
            s11 = r10 * b[0, 1] + r11 * b[1, 1] + r12 * b[2, 1]
            s12 = r10 * b[0, 2] + r11 * b[1, 2] + r12 * b[2, 2]
            s20 = r20 * b[0, 0] + r21 * b[1, 0] + r22 * b[2, 0]
            s21 = r20 * b[0, 1] + r21 * b[1, 1] + r22 * b[2, 1]
            s22 = r20 * b[0, 2] + r21 * b[1, 2] + r22 * b[2, 2]
        kx = ax[j, 0]
        ky = ax[j, 1]
        kz = ax[j, 2]
        z[j, 0] = s00 * kx + s01 * ky + s02 * kz
        z[j, 1] = s10 * kx + s11 * ky + s12 * kz
        z[j, 2] = s20 * kx + s21 * ky + s22 * kz
        p[j, 0] = tx
        p[j, 1] = ty
        p[j, 2] = tz
        if i >= 0:
            c = math.cos(q[i, j])
            s = math.sin(q[i, j])
        else:  # q holds cos (row 0) and sin (row 1) of the angles, known already
            c = q[0, j]
            s = q[1, j]
        kind = ax[j, 3]
        if kind == 2.0:  # about +-z: columns 0, 1
            sg = kz * s
            r00, r01, r02 = c * s00 + sg * s01, c * s01 - sg * s00, s02
            r10, r11, r12 = c * s10 + sg * s11, c * s11 - sg * s10, s12
            r20, r21, r22 = c * s20 + sg * s21, c * s21 - sg * s20, s22
        elif kind == 0.0:  # about +-x: columns 1, 2
            sg = kx * s
            r00, r01, r02 = s00, c * s01 + sg * s02, c * s02 - sg * s01
            r10, r11, r12 = s10, c * s11 + sg * s12, c * s12 - sg * s11
            r20, r21, r22 = s20, c * s21 + sg * s22, c * s22 - sg * s21
        elif kind == 1.0:  # about +-y: columns 2, 0
            sg = ky * s
            r00, r01, r02 = c * s00 - sg * s02, s01, c * s02 + sg * s00
            r10, r11, r12 = c * s10 - sg * s12, s11, c * s12 + sg * s10
            r20, r21, r22 = c * s20 - sg * s22, s21, c * s22 + sg * s20
        else:
            # Rodrigues: Rot = I + s K + (1 - c) K^2, K = skew(k)
            v = 1.0 - c
            m00 = 1.0 + v * (kx * kx - 1.0)
            m11 = 1.0 + v * (ky * ky - 1.0)
            m22 = 1.0 + v * (kz * kz - 1.0)
            m01 = v * kx * ky - s * kz
            m10 = v * kx * ky + s * kz
            m02 = v * kx * kz + s * ky
            m20 = v * kx * kz - s * ky
            m12 = v * ky * kz - s * kx
            m21 = v * ky * kz + s * kx
            r00 = s00 * m00 + s01 * m10 + s02 * m20
            r01 = s00 * m01 + s01 * m11 + s02 * m21
            r02 = s00 * m02 + s01 * m12 + s02 * m22
            r10 = s10 * m00 + s11 * m10 + s12 * m20
            r11 = s10 * m01 + s11 * m11 + s12 * m21
            r12 = s10 * m02 + s11 * m12 + s12 * m22
            r20 = s20 * m00 + s21 * m10 + s22 * m20
            r21 = s20 * m01 + s21 * m11 + s22 * m21
            r22 = s20 * m02 + s21 * m12 + s22 * m22
        R[j, 0, 0] = r00
        R[j, 0, 1] = r01
        R[j, 0, 2] = r02
        R[j, 1, 0] = r10
        R[j, 1, 1] = r11
        R[j, 1, 2] = r12
        R[j, 2, 0] = r20
        R[j, 2, 1] = r21
        R[j, 2, 2] = r22


@_jit()
def _tcp_jac(z, p, R, pt, J, ptcp):
    """TCP position ``ptcp (3,)`` and the geometric Jacobian ``J (6, 6)`` at the TCP."""
    for a in range(3):
        ptcp[a] = p[5, a] + R[5, a, 0] * pt[0] + R[5, a, 1] * pt[1] + R[5, a, 2] * pt[2]
    for j in range(6):
        dx = ptcp[0] - p[j, 0]
        dy = ptcp[1] - p[j, 1]
        dz = ptcp[2] - p[j, 2]
        J[0, j] = z[j, 1] * dz - z[j, 2] * dy
        J[1, j] = z[j, 2] * dx - z[j, 0] * dz
        J[2, j] = z[j, 0] * dy - z[j, 1] * dx
        J[3, j] = z[j, 0]
        J[4, j] = z[j, 1]
        J[5, j] = z[j, 2]


@_jit()
def _gravity(z, p, R, mass, mcom, g, cbj, cba, cbp, q, i, tau):
    """Holding torques ``tau (6,)`` [N*m] (as kinematics.gravity_from_frames), plus the
    counterbalance ``cba * cos(q[cbj] - cbp)`` on joint ``cbj`` (none if ``cbj < 0``)."""
    cx = 0.0
    cy = 0.0
    cz = 0.0
    M = 0.0
    for j in range(5, -1, -1):
        m = mass[j]
        cx += R[j, 0, 0] * mcom[j, 0] + R[j, 0, 1] * mcom[j, 1] + R[j, 0, 2] * mcom[j, 2] + m * p[j, 0]
        cy += R[j, 1, 0] * mcom[j, 0] + R[j, 1, 1] * mcom[j, 1] + R[j, 1, 2] * mcom[j, 2] + m * p[j, 1]
        cz += R[j, 2, 0] * mcom[j, 0] + R[j, 2, 1] * mcom[j, 1] + R[j, 2, 2] * mcom[j, 2] + m * p[j, 2]
        M += m
        lx = cx - M * p[j, 0]
        ly = cy - M * p[j, 1]
        lz = cz - M * p[j, 2]
        tau[j] = -(
            (z[j, 1] * lz - z[j, 2] * ly) * g[0]
            + (z[j, 2] * lx - z[j, 0] * lz) * g[1]
            + (z[j, 0] * ly - z[j, 1] * lx) * g[2]
        )
    if cbj >= 0:
        tau[cbj] += cba * math.cos(q[i, cbj] - cbp)


# --------------------------------------------------------------------------- condition number


@_jit()
def _laguerre_step(d, e, x):
    """Laguerre's step for the root of f(x) = det(T - x I) nearest ``x``, T the symmetric
    tridiagonal matrix (diagonal ``d``, off-diagonal ``e[k]`` between rows k-1 and k), from
    the pivots u_k of the LDL^T factorisation of T - x I and their derivatives; 0 if ``x``
    is an eigenvalue of a leading block."""
    n = 6
    u = d[0] - x
    if u == 0.0:
        return 0.0
    up = -1.0
    upp = 0.0
    iu = 1.0 / u
    r = up * iu
    G = r  # f'/f
    H = r * r  # (f'/f)^2 - f''/f
    for k in range(1, n):
        ek = e[k] * e[k]
        iu2 = iu * iu
        nupp = ek * (upp - 2.0 * up * up * iu) * iu2
        nup = -1.0 + ek * up * iu2
        nu = d[k] - x - ek * iu
        if nu == 0.0:
            return 0.0
        u = nu
        up = nup
        upp = nupp
        iu = 1.0 / u
        r = up * iu
        G += r
        H += r * r - upp * iu
    disc = (n - 1) * (n * H - G * G)
    sq = math.sqrt(disc) if disc > 0.0 else 0.0
    den = G - sq if G < 0.0 else G + sq
    return n / den


@_jit()
def _laguerre_extremes(d, e):
    """Smallest and largest eigenvalue of the tridiagonal (d, e) by Laguerre's method from a
    lower bound (just below 0: the matrix is J J^T, positive semidefinite) and an upper bound
    (Gershgorin and the trace). For a polynomial with real roots Laguerre's iterates from
    outside the spectrum move monotonically to the extreme roots, cubically for a simple
    root. Returns (lo, hi, converged)."""
    n = 6
    g = 0.0
    tr = 0.0
    for i in range(n):
        r_ = abs(d[i])
        if i > 0:
            r_ += abs(e[i])
        if i < n - 1:
            r_ += abs(e[i + 1])
        if r_ > g:
            g = r_
        tr += d[i]
    if g == 0.0:
        return 0.0, 0.0, True
    floor = 1e-17 * g  # the accuracy any solver has: a few ulp of the largest eigenvalue
    xl = -1e-13 * g
    xh = min(g, tr) * (1.0 + 1e-13)
    al = True
    ah = True
    for _ in range(40):
        sl = _laguerre_step(d, e, xl) if al else 0.0
        sh = _laguerre_step(d, e, xh) if ah else 0.0
        if al:
            xn = xl - sl
            if not (xn > xl) or (xn - xl) <= 4e-16 * abs(xn) + floor:
                al = False
                if xn > xl:
                    xl = xn
            else:
                xl = xn
        if ah:
            xn = xh - sh
            if not (xn < xh) or (xh - xn) <= 4e-16 * abs(xn) + floor:
                ah = False
                if xn < xh:
                    xh = xn
            else:
                xh = xn
        if not (al or ah):
            return xl, xh, True
    return xl, xh, False


@_jit()
def _eig_extremes(a, d, e, laguerre):
    """Smallest and largest eigenvalue of the symmetric 6x6 ``a`` (overwritten).

    Householder tridiagonalisation (tred2 without vectors, Numerical Recipes sec. 11.2), then
    the two extreme eigenvalues by Laguerre's method (:func:`_laguerre_extremes`, about 5
    steps each, both at once), or, where that has not settled, all six by the implicit QL
    method with shifts (tqli, sec. 11.3). Absolute accuracy a few ulp of the largest
    eigenvalue, as LAPACK's symmetric solvers.
    """
    n = 6
    for i in range(n - 1, 0, -1):
        ll = i - 1
        h = 0.0
        if ll > 0:
            scale = 0.0
            for k in range(ll + 1):
                scale += abs(a[i, k])
            if scale == 0.0:
                e[i] = a[i, ll]
            else:
                isc = 1.0 / scale
                for k in range(ll + 1):
                    a[i, k] *= isc
                    h += a[i, k] * a[i, k]
                f = a[i, ll]
                g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
                e[i] = scale * g
                h -= f * g
                a[i, ll] = f - g
                f = 0.0
                ih = 1.0 / h
                for j in range(ll + 1):
                    g = 0.0
                    for k in range(j + 1):
                        g += a[j, k] * a[i, k]
                    for k in range(j + 1, ll + 1):
                        g += a[k, j] * a[i, k]
                    e[j] = g * ih
                    f += e[j] * a[i, j]
                hh = f / (h + h)
                for j in range(ll + 1):
                    f = a[i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        a[j, k] -= f * e[k] + g * a[i, k]
        else:
            e[i] = a[i, ll]
    for i in range(n):
        d[i] = a[i, i]
    if laguerre:  # False only in tests of the QL path
        lo, hi, ok = _laguerre_extremes(d, e)
        if ok:
            return lo, hi
    # implicit QL (Laguerre did not settle in 40 steps: clustered extreme eigenvalues)
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    for ll in range(n):
        it = 0
        while True:
            m = ll
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= 2.220446049250313e-16 * dd:
                    break
                m += 1
            if m == ll or it >= 60:
                break
            it += 1
            g = (d[ll + 1] - d[ll]) / (2.0 * e[ll])
            r = math.sqrt(g * g + 1.0)
            g = d[m] - d[ll] + e[ll] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            i = m - 1
            underflow = False
            while i >= ll:
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    underflow = True
                    break
                ir = 1.0 / r
                s = f * ir
                c = g * ir
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                i -= 1
            if underflow:
                continue
            d[ll] -= p
            e[ll] = g
            e[m] = 0.0
    lo = d[0]
    hi = d[0]
    for k in range(1, n):
        if d[k] < lo:
            lo = d[k]
        if d[k] > hi:
            hi = d[k]
    return lo, hi


@_jit()
def _cond(J, L, A, d, e):
    """Scaled 2-norm condition number of ``J (6, 6)`` (as kinematics.condition_number)."""
    inv = 1.0 / L
    for a in range(6):
        sa = inv if a < 3 else 1.0
        for b in range(a + 1):
            sb = inv if b < 3 else 1.0
            acc = 0.0
            for j in range(6):
                acc += (J[a, j] * sa) * (J[b, j] * sb)
            A[a, b] = acc
            A[b, a] = acc
    lo, hi = _eig_extremes(A, d, e, True)
    if lo > hi * 1e-30:
        return math.sqrt(hi / max(lo, 1e-300))
    return math.inf


# --------------------------------------------------------------------------- range kernels


@_jit()
def fkjg_range(i0, i1, q, R0, p0, ax, Rt, pt, mass, mcom, g, cbj, cba, cbp, want_T, want_g, T, J, G):
    """Rows [i0, i1): TCP pose ``T (N, 4, 4)`` (if want_T), Jacobian ``J (N, 6, 6)``,
    gravity ``G (N, 6)`` (if want_g, counterbalance included when cbj >= 0)."""
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    ptcp = np.empty(3)
    for i in range(i0, i1):
        _frames(q, i, R0, p0, ax, 6, z, p, R)
        _tcp_jac(z, p, R, pt, J[i], ptcp)
        if want_g:
            _gravity(z, p, R, mass, mcom, g, cbj, cba, cbp, q, i, G[i])
        if want_T:
            Ti = T[i]
            for a in range(3):
                for b in range(3):
                    Ti[a, b] = R[5, a, 0] * Rt[0, b] + R[5, a, 1] * Rt[1, b] + R[5, a, 2] * Rt[2, b]
                Ti[a, 3] = ptcp[a]
                Ti[3, a] = 0.0
            Ti[3, 3] = 1.0


@_jit()
def frames_range(i0, i1, q, R0, p0, ax, upto, Z, P, RR):
    """Rows [i0, i1) of kinematics.joint_frames: Z (N, upto, 3), P (N, upto, 3), RR (N, upto, 3, 3)."""
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    for i in range(i0, i1):
        _frames(q, i, R0, p0, ax, upto, z, p, R)
        for j in range(upto):
            for a in range(3):
                Z[i, j, a] = z[j, a]
                P[i, j, a] = p[j, a]
                for b in range(3):
                    RR[i, j, a, b] = R[j, a, b]


@_jit()
def gravity_frames_range(i0, i1, Z, P, RR, mass, mcom, g, G):
    """Rows [i0, i1) of kinematics.gravity_from_frames (frames given)."""
    q = np.zeros((1, 6))
    for i in range(i0, i1):
        _gravity(Z[i], P[i], RR[i], mass, mcom, g, -1, 0.0, 0.0, q, 0, G[i])


@_jit()
def cond_range(i0, i1, J, L, out):
    """Rows [i0, i1) of kinematics.condition_number."""
    A = np.empty((6, 6))
    d = np.empty(6)
    e = np.empty(6)
    for i in range(i0, i1):
        out[i] = _cond(J[i], L, A, d, e)


@_jit()
def capacity_range(
    i0, i1, q, R0, p0, ax, Rt, pt, mass, mcom, g, cbj, cba, cbp, tmin, tmax, L, cond_max, want_T,
    T, CAP, LIM, COND, SING, GOK, TAU,
):
    """Rows [i0, i1) of Robot.capacity: FK, J, g, condition number, the 12 per-axis
    capacities with their limiting joints (statics.axis_capacity), singular masking."""
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    J = np.empty((6, 6))
    ptcp = np.empty(3)
    A = np.empty((6, 6))
    d = np.empty(6)
    e = np.empty(6)
    upc = np.empty(6)
    loc = np.empty(6)
    for i in range(i0, i1):
        _frames(q, i, R0, p0, ax, 6, z, p, R)
        _tcp_jac(z, p, R, pt, J, ptcp)
        tau = TAU[i]
        _gravity(z, p, R, mass, mcom, g, cbj, cba, cbp, q, i, tau)
        if want_T:
            Ti = T[i]
            for a in range(3):
                for b in range(3):
                    Ti[a, b] = R[5, a, 0] * Rt[0, b] + R[5, a, 1] * Rt[1, b] + R[5, a, 2] * Rt[2, b]
                Ti[a, 3] = ptcp[a]
                Ti[3, a] = 0.0
            Ti[3, 3] = 1.0
        cond = _cond(J, L, A, d, e)
        COND[i] = cond
        sing = not (cond <= cond_max)
        SING[i] = sing
        gok = True
        for j in range(6):
            up = tmax[j] - tau[j]
            lo = tmin[j] - tau[j]
            if not (up >= 0.0 and lo <= 0.0):
                gok = False
            upc[j] = max(up, 1e-300)
            loc[j] = min(lo, -1e-300)
        GOK[i] = gok
        cap = CAP[i]
        lim = LIM[i]
        if sing or not gok:
            for k in range(12):
                cap[k] = 0.0
                lim[k] = -1
            continue
        for k in range(6):
            bp = math.inf
            bm = math.inf
            jp = 0
            jm = 0
            for j in range(6):
                inv = 1.0 / J[k, j]  # +-inf for a zero entry (IEEE, error_model numpy)
                a_ = upc[j] * inv
                b_ = loc[j] * inv
                rp = a_ if a_ >= b_ else b_  # max(A, B)
                rm = -(a_ if a_ <= b_ else b_)  # -min(A, B)
                if j == 0 or rp < bp:
                    bp = rp
                    jp = j
                if j == 0 or rm < bm:
                    bm = rm
                    jm = j
            cap[k] = bp
            lim[k] = jp
            cap[k + 6] = bm
            lim[k + 6] = jm


@_jit()
def margin_range(
    i0, i1, q, R0, p0, ax, Rt, pt, mass, mcom, g, cbj, cba, cbp, tmin, tmax, L, cond_max, W, w_rows,
    MARG, LIM, COND,
):
    """Rows [i0, i1) of Robot.wrench_margin (statics.wrench_margin + singular masking);
    ``W (w_rows, 6)``: one wrench per row, or one for all when w_rows == 1."""
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    J = np.empty((6, 6))
    ptcp = np.empty(3)
    A = np.empty((6, 6))
    d = np.empty(6)
    e = np.empty(6)
    tau = np.empty(6)
    for i in range(i0, i1):
        _frames(q, i, R0, p0, ax, 6, z, p, R)
        _tcp_jac(z, p, R, pt, J, ptcp)
        _gravity(z, p, R, mass, mcom, g, cbj, cba, cbp, q, i, tau)
        cond = _cond(J, L, A, d, e)
        COND[i] = cond
        if not (cond <= cond_max):
            MARG[i] = 0.0
            LIM[i] = -1
            continue
        w = W[i if w_rows > 1 else 0]
        gok = True
        worst = -math.inf
        jworst = 0
        best = math.inf
        jbest = 0
        for j in range(6):
            up = tmax[j] - tau[j]
            lo = tmin[j] - tau[j]
            if not (up >= 0.0 and lo <= 0.0):
                gok = False
            viol = max(-up, lo)
            if j == 0 or viol > worst:
                worst = viol
                jworst = j
            a_ = 0.0
            for k in range(6):
                a_ += J[k, j] * w[k]
            if a_ > 0.0:
                r = max(up, 0.0) / a_
            elif a_ < 0.0:
                r = min(lo, 0.0) / a_
            else:
                r = math.inf
            if j == 0 or r < best:
                best = r
                jbest = j
        if not gok:
            MARG[i] = 0.0
            LIM[i] = jworst
        else:
            MARG[i] = best
            LIM[i] = jbest if best < math.inf else -1


@_jit()
def component_range(
    i0, i1, q, R0, p0, ax, pt, mass, mcom, g, cbj, cba, cbp, tmin, tmax, kidx, w, use_w, CAP, LIM, Z, D,
):
    """Rows [i0, i1) of slices._component_capacity: the capacity of one component (``kidx``
    into statics.COMPONENTS) or of one wrench direction ``w (6,)`` (``use_w``), unmasked by
    the condition number, with the same operations as capacity_range; Z (N, 6, 3) joint
    axes and D (N, 6, 3) TCP offsets give the Jacobian of the rows whose condition number
    is needed."""
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    J = np.empty((6, 6))
    ptcp = np.empty(3)
    tau = np.empty(6)
    k6 = kidx % 6
    positive = use_w or kidx < 6
    for i in range(i0, i1):
        _frames(q, i, R0, p0, ax, 6, z, p, R)
        _tcp_jac(z, p, R, pt, J, ptcp)
        _gravity(z, p, R, mass, mcom, g, cbj, cba, cbp, q, i, tau)
        for j in range(6):
            for a in range(3):
                Z[i, j, a] = z[j, a]
                D[i, j, a] = ptcp[a] - p[j, a]
        gok = True
        best = math.inf
        jb = 0
        for j in range(6):
            up = tmax[j] - tau[j]
            lo = tmin[j] - tau[j]
            if not (up >= 0.0 and lo <= 0.0):
                gok = False
            if use_w:
                row = 0.0
                for k in range(6):
                    row += J[k, j] * w[k]
            else:
                row = J[k6, j]
            inv = 1.0 / row
            a_ = max(up, 1e-300) * inv
            b_ = min(lo, -1e-300) * inv
            r = (a_ if a_ >= b_ else b_) if positive else -(a_ if a_ <= b_ else b_)
            if j == 0 or r < best:
                best = r
                jb = j
        if gok:
            CAP[i] = best
            LIM[i] = jb
        else:
            CAP[i] = 0.0
            LIM[i] = -1


# --------------------------------------------------------------------------- IK


@_jit()
def _wrap(a):
    """a wrapped to [-pi, pi) as ik._wrap; an angle already inside is returned as it is
    (the reference's (a + pi) % 2pi - pi moves it by up to an ulp of pi)."""
    if a >= -math.pi and a < math.pi:
        return a
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@_jit()
def _inside(v, lo, hi):
    """The limit test of ik_range for one joint angle ``v`` (already wrapped): True when it,
    or it turned by +-360 deg where that brings it inside, is inside [lo, hi] (1e-9 rad)."""
    twopi = 2.0 * math.pi
    if v < lo - 1e-9 and v + twopi >= lo - 1e-9 and v + twopi <= hi + 1e-9:
        v = v + twopi
    elif v > hi + 1e-9 and v - twopi >= lo - 1e-9 and v - twopi <= hi + 1e-9:
        v = v - twopi
    return v >= lo - 1e-9 and v <= hi + 1e-9


@_jit()
def ik_range(
    i0, i1, T, Rt, pt, W6, R_F, o_F, s1, s2, s3, s6, b, P2r, P2i, ur, ui, vr, vi, B, C56,
    R0, p0, ax, lower, upper, limits, skip, Q, OK,
):
    """Rows [i0, i1) of ik.ik_base (``limits`` False) or of Robot.ik_batch (``limits`` True:
    the +-360 deg turn where it brings a joint inside, inside-the-limits test, clipping).

    Q (N, 8, 6), OK (N, 8) are outputs, indexed by branch code. ``skip`` (the slice driver):
    an arm solution (q1, q2, q3) out of reach or with a joint outside the limits gets no
    wrist solution: its branches are not OK either way (OK is the same as without ``skip``),
    but their Q rows are left at 0 instead of the clipped angles. An elbow-1 arm is skipped
    only where its branch codes cannot be those of the elbow-0 arm of the same shoulder (a
    branch written twice keeps the second solution), so every OK branch is the same."""
    au = math.hypot(ur, ui)
    av = math.hypot(vr, vi)
    delta = math.atan2(vi, vr) - math.atan2(ui, ur)
    qa = np.zeros((2, 6))
    armcs = np.empty((4, 6))
    z = np.empty((6, 3))
    p = np.empty((6, 3))
    R = np.empty((6, 3, 3))
    qs = np.empty(6)
    arm = np.empty((4, 3))
    arm_ok = np.empty(4, dtype=np.bool_)
    Mp = np.empty((3, 3))
    Mt = np.empty((3, 3))
    R6 = np.empty((3, 3))
    Rp = np.empty((3, 3))
    twopi = 2.0 * math.pi
    fail0 = False
    eup0 = False
    for i in range(i0, i1):
        Ti = T[i]
        for c in range(8):
            OK[i, c] = False
            for j in range(6):
                Q[i, c, j] = 0.0
        # R6 = T[:3,:3] @ Rt^T ; W = T[:3,3] - R6 @ pt + R6 @ W6
        for a in range(3):
            for c in range(3):
                R6[a, c] = Ti[a, 0] * Rt[c, 0] + Ti[a, 1] * Rt[c, 1] + Ti[a, 2] * Rt[c, 2]
        Wx = Ti[0, 3] - (R6[0, 0] * pt[0] + R6[0, 1] * pt[1] + R6[0, 2] * pt[2]) + (R6[0, 0] * W6[0] + R6[0, 1] * W6[1] + R6[0, 2] * W6[2])
        Wy = Ti[1, 3] - (R6[1, 0] * pt[0] + R6[1, 1] * pt[1] + R6[1, 2] * pt[2]) + (R6[1, 0] * W6[0] + R6[1, 1] * W6[1] + R6[1, 2] * W6[2])
        Wz = Ti[2, 3] - (R6[2, 0] * pt[0] + R6[2, 1] * pt[1] + R6[2, 2] * pt[2]) + (R6[2, 0] * W6[0] + R6[2, 1] * W6[1] + R6[2, 2] * W6[2])
        dx = Wx - o_F[0]
        dy = Wy - o_F[1]
        dz = Wz - o_F[2]
        X = dx * R_F[0, 0] + dy * R_F[1, 0] + dz * R_F[2, 0]
        Y = dx * R_F[0, 1] + dy * R_F[1, 1] + dz * R_F[2, 1]
        Z = dx * R_F[0, 2] + dy * R_F[1, 2] + dz * R_F[2, 2]
        rho2 = X * X + Y * Y - b * b
        ok_sh = rho2 >= 0.0
        xp_abs = math.sqrt(max(rho2, 0.0))
        n_arm = 0
        for sh in range(2):
            xp = xp_abs if sh == 0 else -xp_abs
            q1 = s1 * (math.atan2(Y, X) - math.atan2(b, xp))
            dr = xp - P2r
            di = Z - P2i
            dabs = math.hypot(dr, di)
            kappa = (dabs * dabs - au * au - av * av) / (2.0 * au * av)
            ok_el = ok_sh and abs(kappa) <= 1.0 + 1e-12
            if skip and not (ok_el and (not limits or _inside(_wrap(q1), lower[0], upper[0]))):
                # neither arm of this shoulder is OK: both are skipped below (fail0)
                arm_ok[n_arm] = False
                arm_ok[n_arm + 1] = False
                n_arm += 2
                continue
            c1 = math.cos(q1)
            n1 = math.sin(q1)
            ac = math.acos(min(max(kappa, -1.0), 1.0))
            ang_d = math.atan2(di, dr)
            for el in range(2):
                psi = (ac if el == 0 else -ac) - delta
                cp = math.cos(psi)
                sp = math.sin(psi)
                theta2 = math.atan2(ui + (sp * vr + cp * vi), ur + (cp * vr - sp * vi)) - ang_d
                arm[n_arm, 0] = q1
                arm[n_arm, 1] = s2 * theta2
                arm[n_arm, 2] = -s3 * psi
                arm_ok[n_arm] = ok_el
                # cosines and sines of q1, q2 = s2 theta2, q3 = -s3 psi (s2, s3 = +-1)
                armcs[n_arm, 0] = c1
                armcs[n_arm, 1] = n1
                armcs[n_arm, 2] = math.cos(theta2)
                armcs[n_arm, 3] = s2 * math.sin(theta2)
                armcs[n_arm, 4] = cp
                armcs[n_arm, 5] = -s3 * sp
                n_arm += 1
        for ia in range(4):
            sh = ia // 2
            q1 = arm[ia, 0]
            q2 = arm[ia, 1]
            q3 = arm[ia, 2]
            # elbow label (ik._elbow_up): sign of reach x upper after rotating both by -th2;
            # th2 = s2 q2 = theta2, th3 = s3 q3 = -psi
            e2r = armcs[ia, 2]
            e2i = -s2 * armcs[ia, 3]  # -sin(theta2)
            c3 = armcs[ia, 4]  # cos(th3) = cos(psi)
            s3n = -s3 * armcs[ia, 5]  # -sin(th3) = sin(psi)
            wr = ur + (c3 * vr - s3n * vi)
            wi = ui + (c3 * vi + s3n * vr)
            upr = e2r * ur - e2i * ui
            upi = e2r * ui + e2i * ur
            rr = e2r * wr - e2i * wi
            ri = e2r * wi + e2i * wr
            cross = rr * upi - ri * upr
            e_up = cross * (1.0 if sh == 0 else -1.0) > 0.0
            if skip:
                fail = not arm_ok[ia]
                if not fail and limits:  # the arm joints' part of the limit test below
                    for j in range(3):
                        if not _inside(_wrap(arm[ia, j]), lower[j], upper[j]):
                            fail = True
                if ia % 2 == 0:
                    fail0 = fail
                    eup0 = e_up
                    if fail:
                        continue
                elif fail and (fail0 or e_up != eup0):
                    continue
            for j in range(3):
                qa[0, j] = armcs[ia, 2 * j]
                qa[1, j] = armcs[ia, 2 * j + 1]
            _frames(qa, -1, R0, p0, ax, 3, z, p, R)
            # R_pre4 = R3 @ R0[3]
            for a in range(3):
                for c in range(3):
                    Rp[a, c] = R[2, a, 0] * R0[3, 0, c] + R[2, a, 1] * R0[3, 1, c] + R[2, a, 2] * R0[3, 2, c]
            # M = R_pre4^T R6 C56^T ; Mp = B^T M B
            for a in range(3):
                for c in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += Rp[k, a] * R6[k, c]
                    Mt[a, c] = acc
            for a in range(3):
                for c in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += Mt[a, k] * C56[c, k]
                    Mp[a, c] = acc
            for a in range(3):
                for c in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += Mp[a, k] * B[k, c]
                    Mt[a, c] = acc
            for a in range(3):
                for c in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += B[k, a] * Mt[k, c]
                    Mp[a, c] = acc
            c5 = Mp[0, 0]
            b5 = math.atan2(math.hypot(Mp[1, 0], Mp[2, 0]), c5)
            # q4 from column 0, gamma from the sum / difference (as ik.ik_base)
            sigma = math.atan2(Mp[2, 1] - Mp[1, 2], Mp[1, 1] + Mp[2, 2])
            dif = math.atan2(Mp[2, 1] + Mp[1, 2], Mp[1, 1] - Mp[2, 2])
            sb5 = math.sin(b5)
            for fl in range(2):
                beta = b5 * (1.0 if fl == 0 else -1.0)
                sb = sb5 if fl == 0 else -sb5  # sin is odd
                sgn = 1.0 if sb >= 0.0 else -1.0
                alpha = math.atan2(sgn * Mp[1, 0], -sgn * Mp[2, 0])
                if abs(sb) < 1e-9:  # q4 and q6 turn about one line: all of it on q6
                    alpha = 0.0
                gamma = sigma - alpha if c5 >= 0.0 else alpha - dif
                qs[0] = _wrap(q1)
                qs[1] = _wrap(q2)
                qs[2] = _wrap(q3)
                qs[3] = _wrap(alpha)
                qs[4] = _wrap(beta)
                qs[5] = _wrap(s6 * gamma)
                code = sh | (0 if e_up else 2) | (4 if qs[4] < 0.0 else 0)
                for j in range(6):
                    Q[i, code, j] = qs[j]
                OK[i, code] = OK[i, code] or arm_ok[ia]
        if limits:
            for c in range(8):
                if skip and not OK[i, c]:
                    continue
                inside = True
                for j in range(6):
                    v = Q[i, c, j]
                    lo = lower[j]
                    hi = upper[j]
                    if v < lo - 1e-9 and v + twopi >= lo - 1e-9 and v + twopi <= hi + 1e-9:
                        v = v + twopi
                    elif v > hi + 1e-9 and v - twopi >= lo - 1e-9 and v - twopi <= hi + 1e-9:
                        v = v - twopi
                    if not (v >= lo - 1e-9 and v <= hi + 1e-9):
                        inside = False
                    Q[i, c, j] = min(max(v, lo), hi)
                OK[i, c] = OK[i, c] and inside


# --------------------------------------------------------------------------- Python entry points
# Array preparation and the choice serial / parallel; the callers in kinematics, statics, ik
# and robot decide whether to come here at all (casp_twin.kernels._jit.use).


_POOL = None  # (pid, ThreadPoolExecutor, threads)


def threads() -> int:
    """Threads for one batch: the usable cores, at most ``CASP_TWIN_THREADS`` if set."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        n = os.cpu_count() or 1
    env = os.environ.get("CASP_TWIN_THREADS", "").strip()
    if env.isdigit() and int(env) > 0:
        n = min(n, int(env))
    return max(1, n)


def _pool():
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid():  # a forked child gets a fresh pool
        n = threads()
        _POOL = (os.getpid(), ThreadPoolExecutor(n, thread_name_prefix="casp-kernel") if n > 1 else None, n)
    return _POOL[1], _POOL[2]


def _run(kernel, n, args, par):
    """``kernel(i0, i1, *args)`` over [0, n): on the calling thread, or split over the pool
    (4 ranges per thread, so a core busy with something else does not hold up the batch)."""
    pool, nt = _pool() if par else (None, 1)
    if pool is None or n < 2 * MIN_ROWS_PER_THREAD:
        kernel(0, n, *args)
        return
    parts = min(4 * nt, max(1, n // MIN_ROWS_PER_THREAD))
    edges = np.linspace(0, n, parts + 1).astype(np.int64)
    futs = [pool.submit(kernel, int(edges[k]), int(edges[k + 1]), *args) for k in range(parts)]
    for f in futs:
        f.result()


def _f(a):
    return np.ascontiguousarray(a, dtype=np.float64)


def _axes(kp):
    """(6, 5): axis, index of the coordinate axis it lies on (-1 none), origin rotation is I."""
    out = np.zeros((6, 5))
    out[:, :3] = kp.axes
    out[:, 3] = -1.0
    for j in range(6):
        al = kp.aligned[j] if kp.aligned else None
        if al is not None:
            a, b, _ = al
            out[j, 3] = {(0, 1): 2.0, (1, 2): 0.0, (2, 0): 1.0}[(a, b)]
        if kp.r0_identity and kp.r0_identity[j]:
            out[j, 4] = 1.0
    return out


def _kin(kp):
    return _f(kp.R0), _f(kp.p0), _axes(kp), _f(kp.R_tcp), _f(kp.p_tcp), _f(kp.mass), _f(kp.mcom)


def _cb(counterbalance):
    if counterbalance is None:
        return -1, 0.0, 0.0
    return int(counterbalance.joint), float(counterbalance.amplitude), float(counterbalance.phase)


def fk_jacobian_gravity(kp, q, g_vec, want_T=True, want_g=True, counterbalance=None, par=True):
    """T (N, 4, 4) or None, J (N, 6, 6), tau_g (N, 6) or None."""
    q = _f(q)
    n = q.shape[0]
    T = np.empty((n, 4, 4)) if want_T else np.empty((1, 4, 4))
    J = np.empty((n, 6, 6))
    G = np.empty((n, 6)) if want_g else np.empty((1, 6))
    args = (q, *_kin(kp), _f(g_vec), *_cb(counterbalance), bool(want_T), bool(want_g), T, J, G)
    _run(fkjg_range, n, args, par)
    return (T if want_T else None), J, (G if want_g else None)


def joint_frames(kp, q, upto=6, par=True):
    q = _f(q)
    n = q.shape[0]
    Z = np.empty((n, upto, 3))
    P = np.empty((n, upto, 3))
    RR = np.empty((n, upto, 3, 3))
    args = (q, _f(kp.R0), _f(kp.p0), _axes(kp), int(upto), Z, P, RR)
    _run(frames_range, n, args, par)
    return Z, P, RR


def gravity_from_frames(kp, z, p, R, g_vec, par=True):
    z, p, R = _f(z), _f(p), _f(R)
    n = z.shape[0]
    G = np.empty((n, 6))
    args = (z, p, R, _f(kp.mass), _f(kp.mcom), _f(g_vec), G)
    _run(gravity_frames_range, n, args, par)
    return G


def condition_number(J, char_length, par=True):
    J = _f(J)
    out = np.empty(J.shape[0])
    _run(cond_range, J.shape[0], (J, float(char_length), out), par)
    return out


def capacity(kp, q, g_vec, counterbalance, tau_min, tau_max, char_length, cond_max, want_T=True, par=True):
    """T, cap (N, 12), limiting (N, 12), cond (N,), singular (N,), gravity_ok (N,), tau_g (N, 6)."""
    q = _f(q)
    n = q.shape[0]
    T = np.empty((n, 4, 4)) if want_T else np.empty((1, 4, 4))
    cap = np.empty((n, 12))
    lim = np.empty((n, 12), dtype=np.int64)
    cond = np.empty(n)
    sing = np.empty(n, dtype=np.bool_)
    gok = np.empty(n, dtype=np.bool_)
    tau = np.empty((n, 6))
    args = (
        q, *_kin(kp), _f(g_vec), *_cb(counterbalance), _f(tau_min), _f(tau_max), float(char_length),
        float(cond_max), bool(want_T), T, cap, lim, cond, sing, gok, tau,
    )
    _run(capacity_range, n, args, par)
    return (T if want_T else None), cap, lim, cond, sing, gok, tau


def wrench_margin(kp, q, g_vec, counterbalance, tau_min, tau_max, char_length, cond_max, w, par=True):
    """margin (N,), limiting (N,), cond (N,) with singular masking (as Robot.wrench_margin)."""
    q = _f(q)
    n = q.shape[0]
    W = _f(np.atleast_2d(w))
    if W.shape[0] not in (1, n) or W.shape[1] != 6:
        W = _f(np.broadcast_to(np.asarray(w, dtype=float), (n, 6)))
    marg = np.empty(n)
    lim = np.empty(n, dtype=np.int64)
    cond = np.empty(n)
    args = (
        q, *_kin(kp), _f(g_vec), *_cb(counterbalance), _f(tau_min), _f(tau_max), float(char_length),
        float(cond_max), W, int(W.shape[0]), marg, lim, cond,
    )
    _run(margin_range, n, args, par)
    return marg, lim, cond


def ik(kp, geo, T_tcp, lower=None, upper=None, par=True):
    """ik.ik_base (lower/upper None) or Robot.ik_batch (limits given): Q (N, 8, 6), OK (N, 8)."""
    T = _f(T_tcp)
    n = T.shape[0]
    Q = np.empty((n, 8, 6))
    OK = np.empty((n, 8), dtype=np.bool_)
    limits = lower is not None
    lo = _f(lower if limits else np.zeros(6))
    hi = _f(upper if limits else np.zeros(6))
    args = (
        T, _f(kp.R_tcp), _f(kp.p_tcp), _f(geo.W6), _f(geo.R_F), _f(geo.o_F), float(geo.s1),
        float(geo.s2), float(geo.s3), float(geo.s6), float(geo.b), float(geo.P2.real),
        float(geo.P2.imag), float(geo.u.real), float(geo.u.imag), float(geo.v.real),
        float(geo.v.imag), _f(geo.B), _f(geo.C56), _f(kp.R0), _f(kp.p0), _axes(kp), lo, hi,
        bool(limits), False, Q, OK,
    )
    _run(ik_range, n, args, par)
    return Q, OK


def component_capacity(robot, q, k, par=True):
    """slices._component_capacity on the compiled kernels: cap (N,), limiting (N,),
    z (N, 6, 3), d (N, 6, 3)."""
    kp = robot.kin
    q = _f(q)
    n = q.shape[0]
    use_w = np.ndim(k) != 0
    w = _f(k) if use_w else np.zeros(6)
    cap = np.empty(n)
    lim = np.empty(n, dtype=np.int64)
    Z = np.empty((n, 6, 3))
    D = np.empty((n, 6, 3))
    args = (
        q, _f(kp.R0), _f(kp.p0), _axes(kp), _f(kp.p_tcp), _f(kp.mass), _f(kp.mcom), _f(robot.gravity),
        *_cb(robot.counterbalance), _f(robot.tau_min), _f(robot.tau_max), 0 if use_w else int(k), w,
        bool(use_w), cap, lim, Z, D,
    )
    _run(component_range, n, args, par)
    return cap, lim, Z, D
