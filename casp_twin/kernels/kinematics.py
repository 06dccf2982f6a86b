"""Batched forward kinematics, geometric Jacobian and gravity torques (numpy only).

Every function takes ``q: (N, 6)`` joint angles [rad] and returns arrays with a leading
``N`` axis. Frames are the robot's base frame (the URDF root). No engine, no I/O.

These numpy functions are the reference. For batches of :data:`casp_twin.kernels._jit.MIN_BATCH`
rows or more they hand the work to the compiled kernels of :mod:`casp_twin.kernels._jit_kernels`
(same formulas, same results to rounding), unless the backend is forced to numpy
(``CASP_TWIN_KERNELS=numpy``) or numba is missing; see :mod:`casp_twin.kernels._jit`.

The kernel works on the plain arrays of :class:`KinParams` so that it can be pickled to
worker processes and reused for any 6R URDF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _jit


@dataclass(frozen=True)
class KinParams:
    """The arrays the kernels need.

    Attributes:
        R0: (6, 3, 3) rotation of each joint origin (previous joint frame -> joint frame).
        p0: (6, 3) translation of each joint origin [m].
        K: (6, 3, 3) skew matrix of each joint axis (in the joint frame).
        K2: (6, 3, 3) K @ K.
        axes: (6, 3) joint axes in their joint frames.
        R_tcp: (3, 3), p_tcp: (3,) joint-6 frame -> TCP frame.
        mass: (6,) mass of each moving body [kg].
        mcom: (6, 3) mass x COM of each body in its joint frame [kg*m].
    """

    R0: np.ndarray
    p0: np.ndarray
    K: np.ndarray
    K2: np.ndarray
    axes: np.ndarray
    R_tcp: np.ndarray
    p_tcp: np.ndarray
    mass: np.ndarray
    mcom: np.ndarray
    #: per joint: (a, b, sign) when the axis is +-a coordinate axis (fast column rotation), else None
    aligned: tuple = ()
    #: per joint: True when the origin's rotation is the identity (skip the product)
    r0_identity: tuple = ()


def skew(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of a 3-vector (or (..., 3) batch)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def make_params(origins, axes, T_last_tcp, mass, mcom) -> KinParams:
    origins = np.asarray(origins, dtype=float)
    axes = np.asarray(axes, dtype=float)
    K = skew(axes)
    aligned = []
    for ax in axes:
        k = int(np.argmax(np.abs(ax)))
        if abs(abs(ax[k]) - 1.0) < 1e-12 and np.all(np.abs(np.delete(ax, k)) < 1e-12):
            a, b = {2: (0, 1), 0: (1, 2), 1: (2, 0)}[k]
            aligned.append((a, b, float(np.sign(ax[k]))))
        else:
            aligned.append(None)
    r0_identity = tuple(bool(np.allclose(R, np.eye(3), atol=0, rtol=0)) for R in origins[:, :3, :3])
    return KinParams(
        R0=origins[:, :3, :3].copy(),
        p0=origins[:, :3, 3].copy(),
        K=K,
        K2=K @ K,
        axes=axes,
        R_tcp=np.asarray(T_last_tcp, dtype=float)[:3, :3].copy(),
        p_tcp=np.asarray(T_last_tcp, dtype=float)[:3, 3].copy(),
        mass=np.asarray(mass, dtype=float),
        mcom=np.asarray(mcom, dtype=float),
        aligned=tuple(aligned),
        r0_identity=r0_identity,
    )


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Batched 3x3 product; einsum with optimize=False is faster than matmul for tiny matrices."""
    return np.einsum("nij,njk->nik", A, B)


def joint_frames(kp: KinParams, q: np.ndarray, upto: int = 6):
    """Frames of the first ``upto`` joints.

    Returns:
        z: (N, upto, 3) joint axes in the base frame.
        p: (N, upto, 3) joint origins in the base frame [m].
        R: (N, upto, 3, 3) joint frame orientations after the rotation.
    """
    k = _jit.use(q.shape[0])
    if k is not None:
        return k.joint_frames(kp, q, upto, par=_jit.parallel())
    n = q.shape[0]
    z = np.empty((n, upto, 3))
    p = np.empty((n, upto, 3))
    Rs = np.empty((n, upto, 3, 3))
    R = np.broadcast_to(np.eye(3), (n, 3, 3))
    t = np.zeros((n, 3))
    c = np.cos(q)
    s = np.sin(q)
    eye = np.eye(3)
    aligned = kp.aligned or (None,) * 6
    r0_id = kp.r0_identity or (False,) * 6
    for j in range(upto):
        t = t + R @ kp.p0[j]
        if not r0_id[j]:
            R = R @ kp.R0[j]  # (n,3,3) @ (3,3)
        z[:, j] = R @ kp.axes[j]
        p[:, j] = t
        al = aligned[j]
        if al is not None:
            # rotation about a coordinate axis: only two columns change
            a, b, sg = al
            cj = c[:, j, None]
            sj = sg * s[:, j, None]
            Rn = np.array(R, copy=True)
            Rn[:, :, a] = cj * R[:, :, a] + sj * R[:, :, b]
            Rn[:, :, b] = cj * R[:, :, b] - sj * R[:, :, a]
            R = Rn
        else:
            Rj = eye + s[:, j, None, None] * kp.K[j] + (1.0 - c[:, j])[:, None, None] * kp.K2[j]
            R = _mm(R, Rj)
        Rs[:, j] = R
    return z, p, Rs


def fk(kp: KinParams, q: np.ndarray) -> np.ndarray:
    """TCP poses ``T_base_tcp: (N, 4, 4)`` for ``q: (N, 6)`` [rad]."""
    k = _jit.use(q.shape[0])
    if k is not None:
        return k.fk_jacobian_gravity(kp, q, np.zeros(3), want_T=True, want_g=False, par=_jit.parallel())[0]
    z, p, R = joint_frames(kp, q)
    n = q.shape[0]
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R[:, 5] @ kp.R_tcp
    T[:, :3, 3] = p[:, 5] + R[:, 5] @ kp.p_tcp
    T[:, 3, 3] = 1.0
    return T


def fk_jacobian_gravity(kp: KinParams, q: np.ndarray, g_vec: np.ndarray, need_fk: bool = True):
    """TCP pose, geometric Jacobian at the TCP and gravity torques in one pass.

    Args:
        q: (N, 6) [rad].
        g_vec: (3,) gravitational acceleration in the base frame [m/s^2].

    Returns:
        T: (N, 4, 4) TCP pose in the base frame (None if ``need_fk`` is False).
        J: (N, 6, 6) rows (vx, vy, vz, wx, wy, wz), base-frame axes, reference point the TCP.
        tau_g: (N, 6) joint torques that hold the robot against gravity [N*m]
            (what PyBullet's inverse dynamics gives at zero velocity and acceleration).
    """
    k = _jit.use(q.shape[0])
    if k is not None:
        return k.fk_jacobian_gravity(kp, q, np.asarray(g_vec, dtype=float), want_T=need_fk, par=_jit.parallel())
    z, p, R = joint_frames(kp, q)
    p_tcp = p[:, 5] + R[:, 5] @ kp.p_tcp
    J = np.empty((q.shape[0], 6, 6))
    J[:, :3, :] = np.cross(z, p_tcp[:, None, :] - p).transpose(0, 2, 1)
    J[:, 3:, :] = z.transpose(0, 2, 1)
    tau_g = gravity_from_frames(kp, z, p, R, g_vec)
    T = None
    if need_fk:
        T = np.zeros((q.shape[0], 4, 4))
        T[:, :3, :3] = R[:, 5] @ kp.R_tcp
        T[:, :3, 3] = p_tcp
        T[:, 3, 3] = 1.0
    return T, J, tau_g


def gravity_from_frames(kp: KinParams, z: np.ndarray, p: np.ndarray, R: np.ndarray, g_vec) -> np.ndarray:
    """Holding torques ``(N, 6)`` [N*m] from the joint frames of :func:`joint_frames`."""
    k = _jit.use(z.shape[0])
    if k is not None and z.shape[1] == 6:
        return k.gravity_from_frames(kp, z, p, R, np.asarray(g_vec, dtype=float), par=_jit.parallel())
    # mass-weighted COMs of each body in the base frame, summed from the tip down
    mc = np.einsum("njab,jb->nja", R, kp.mcom) + kp.mass[None, :, None] * p
    C = np.cumsum(mc[:, ::-1], axis=1)[:, ::-1]
    M = np.cumsum(kp.mass[::-1])[::-1]
    lever = C - M[None, :, None] * p
    return -np.einsum("njk,k->nj", np.cross(z, lever), np.asarray(g_vec, dtype=float))


def jacobian(kp: KinParams, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian ``(N, 6, 6)`` at the TCP in base-frame axes."""
    k = _jit.use(q.shape[0])
    if k is not None:
        return k.fk_jacobian_gravity(kp, q, np.zeros(3), want_T=False, want_g=False, par=_jit.parallel())[1]
    return fk_jacobian_gravity(kp, q, np.zeros(3), need_fk=False)[1]


def gravity_torque(kp: KinParams, q: np.ndarray, g_vec: np.ndarray) -> np.ndarray:
    """Holding torques against gravity ``(N, 6)`` [N*m]."""
    return fk_jacobian_gravity(kp, q, g_vec, need_fk=False)[2]


def condition_number(J: np.ndarray, char_length: float) -> np.ndarray:
    """2-norm condition number of the Jacobian with its linear rows divided by ``char_length`` [m].

    The geometric Jacobian mixes metres and radians, so its condition number depends on the
    length unit; scaling the linear rows by a characteristic length makes it unit-free.
    Returns ``inf`` where the smallest eigenvalue of ``Js Js^T`` is not above 1e-30 times
    the largest (numerically singular).
    """
    k = _jit.use(J.shape[0])
    if k is not None:
        return k.condition_number(J, char_length, par=_jit.parallel())
    Js = J.copy()
    Js[:, :3, :] /= char_length
    # eigenvalues of Js Js^T are the squared singular values; eigvalsh is ~3x faster than svd
    ev = np.linalg.eigvalsh(np.einsum("nij,nkj->nik", Js, Js))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ev[:, 0] > ev[:, -1] * 1e-30, np.sqrt(ev[:, -1] / np.maximum(ev[:, 0], 1e-300)), np.inf)
