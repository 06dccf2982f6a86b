"""Poses in KUKA's convention: X, Y, Z [m] and A, B, C [deg] = rotations about Z, then Y, then X.

``R = Rz(A) @ Ry(B) @ Rx(C)`` (intrinsic Z-Y'-X''), as KUKA's controllers report $POS_ACT.
The two conversions are closed-form numpy (so ``casp ik`` and ``casp capacity`` need no
scipy, whose import costs about 0.25 s); tests/test_cli.py checks them against scipy's
``Rotation`` (``from_euler("ZYX")``, ``as_euler("ZYX")``, the same gimbal-lock choice C = 0).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

_GIMBAL = 1e-9  # |cos B| below this: B = +-90 deg, A and C are coupled; C = 0 (as scipy)


def abc_to_matrix(abc_deg) -> np.ndarray:
    """(3,) or (N, 3) A, B, C [deg] -> (3, 3) or (N, 3, 3) rotation matrices."""
    abc = np.radians(np.asarray(abc_deg, dtype=float))
    if abc.shape[-1:] != (3,):
        raise InputError(f"A, B, C must have 3 entries per pose, got shape {list(abc.shape)}")
    ca, sa = np.cos(abc[..., 0]), np.sin(abc[..., 0])
    cb, sb = np.cos(abc[..., 1]), np.sin(abc[..., 1])
    cc, sc = np.cos(abc[..., 2]), np.sin(abc[..., 2])
    R = np.empty(abc.shape[:-1] + (3, 3))
    R[..., 0, 0] = ca * cb
    R[..., 0, 1] = ca * sb * sc - sa * cc
    R[..., 0, 2] = ca * sb * cc + sa * sc
    R[..., 1, 0] = sa * cb
    R[..., 1, 1] = sa * sb * sc + ca * cc
    R[..., 1, 2] = sa * sb * cc - ca * sc
    R[..., 2, 0] = -sb
    R[..., 2, 1] = cb * sc
    R[..., 2, 2] = cb * cc
    return R


def matrix_to_abc(R: np.ndarray) -> np.ndarray:
    """(3, 3) or (N, 3, 3) rotation -> A, B, C [deg] (A, C in [-180, 180], B in [-90, 90])."""
    R = np.asarray(R, dtype=float)
    sb = np.clip(-R[..., 2, 0], -1.0, 1.0)
    cb = np.hypot(R[..., 0, 0], R[..., 1, 0])
    B = np.arctan2(sb, cb)
    lock = cb < _GIMBAL
    A = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    C = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    return np.degrees(np.stack([A, B, C], axis=-1))


def pose_matrix(xyz, abc_deg) -> np.ndarray:
    """4x4 (or (N, 4, 4)) homogeneous transform from position [m] and A, B, C [deg]."""
    xyz = np.asarray(xyz, dtype=float)
    R = abc_to_matrix(abc_deg)
    if xyz.ndim == 1:
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = xyz
        return T
    T = np.tile(np.eye(4), (xyz.shape[0], 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = xyz
    return T


def pose_dict(T: np.ndarray) -> dict:
    """{'xyz': [m], 'abc_deg': [deg]} of one 4x4 transform."""
    return {"xyz": [float(v) for v in T[:3, 3]], "abc_deg": [float(v) for v in matrix_to_abc(T[:3, :3])]}


def parse_numbers(text: str, n: int, what: str, unit: str = "") -> list[float]:
    """Parse ``"1,2,3"`` into n finite floats, or raise a one-line InputError."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != n:
        raise InputError(f"{what} must be {n} comma-separated numbers{unit}, got {len(parts)} in {text!r}")
    out = []
    for i, p in enumerate(parts):
        try:
            v = float(p)
        except ValueError:
            raise InputError(f"{what}[{i}] must be a number{unit}, got {p!r}") from None
        if not np.isfinite(v):
            raise InputError(f"{what}[{i}] must be finite{unit}, got {p!r}")
        out.append(v)
    return out
