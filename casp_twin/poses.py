"""Poses in KUKA's convention: X, Y, Z [m] and A, B, C [deg] = rotations about Z, then Y, then X.

``R = Rz(A) @ Ry(B) @ Rx(C)`` (intrinsic Z-Y'-X''), as KUKA's controllers report $POS_ACT.
Uses scipy's Rotation rather than hand-written Euler code.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError


def abc_to_matrix(abc_deg) -> np.ndarray:
    """(3,) or (N, 3) A, B, C [deg] -> (3, 3) or (N, 3, 3) rotation matrices."""
    abc = np.asarray(abc_deg, dtype=float)
    return Rotation.from_euler("ZYX", abc, degrees=True).as_matrix()


def matrix_to_abc(R: np.ndarray) -> np.ndarray:
    """(3, 3) or (N, 3, 3) rotation -> A, B, C [deg] (B in [-90, 90])."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock: scipy picks C = 0, fine
        return Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("ZYX", degrees=True)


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
