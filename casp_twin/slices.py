"""On-demand force-capacity slices: one height z and one tool orientation over an x-y grid.

Straight from the kernels, no prebuilt map: for every grid point, every IK branch inside
the joint limits, the per-axis capacity; the slice keeps the best branch per point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .ik import LABELS
from .poses import pose_matrix
from .statics import COMPONENTS


@dataclass(frozen=True)
class Slice:
    """A capacity slice in the robot's base frame.

    Attributes:
        x, y: (nx,), (ny,) grid coordinates [m].
        value: (ny, nx) capacity of ``component`` [N or N*m], 0 where unreachable.
        branch: (ny, nx) branch code of the best configuration (-1 where unreachable).
        limiting: (ny, nx) 0-based joint that limits it (-1 where none).
        q: (ny, nx, 6) best configuration [rad] (NaN where unreachable).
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

    def peak(self):
        i = np.unravel_index(int(np.argmax(self.value)), self.value.shape)
        return float(self.value[i]), (float(self.x[i[1]]), float(self.y[i[0]]))

    def branch_label(self, iy: int, ix: int) -> str | None:
        b = int(self.branch[iy, ix])
        return LABELS[b] if b >= 0 else None


def compute_slice(
    robot,
    z: float,
    abc_deg,
    component: str = "fz+",
    step: float = 0.01,
    extent: float | None = None,
    branches: tuple[str, ...] | None = None,
    chunk: int = 65536,
) -> Slice:
    """Capacity of ``component`` over a square grid of half-width ``extent`` around the base.

    Args:
        robot: a :class:`casp_twin.robot.Robot`.
        z: height in the base frame [m]. abc_deg: tool orientation (KUKA A, B, C) [deg].
        component: one of ``statics.COMPONENTS`` (base axes).
        step: grid step [m]. extent: half-width [m] (default: the arm's reach + 5 cm).
        branches: restrict to these branch labels (default: all).
    """
    if component not in COMPONENTS:
        raise InputError(f"component must be one of {' '.join(COMPONENTS)}, got {component!r}")
    if not (np.isfinite(step) and step > 0):
        raise InputError(f"step must be > 0 m, got {step}")
    if extent is None:
        geo = robot.opw
        extent = abs(geo.P2.real) + abs(geo.u) + abs(geo.v) + robot.opw.opw["c4"] + 0.05
    n = int(np.floor(extent / step + 1e-9))
    xs = np.arange(-n, n + 1) * step
    ys = xs.copy()
    X, Y = np.meshgrid(xs, ys)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, float(z))])
    k = COMPONENTS.index(component)
    allowed = np.ones(8, dtype=bool)
    if branches:
        bad = [b for b in branches if b not in LABELS]
        if bad:
            raise InputError(f"branch {bad[0]!r} is not a branch label; labels are: {', '.join(LABELS)}")
        allowed = np.array([lab in branches for lab in LABELS])
    val = np.zeros(P.shape[0])
    br = np.full(P.shape[0], -1)
    lim = np.full(P.shape[0], -1)
    qbest = np.full((P.shape[0], 6), np.nan)
    R = pose_matrix(np.zeros(3), abc_deg)[:3, :3]
    for s in range(0, P.shape[0], chunk):
        e = min(s + chunk, P.shape[0])
        T = np.tile(np.eye(4), (e - s, 1, 1))
        T[:, :3, :3] = R
        T[:, :3, 3] = P[s:e]
        qs, ok = robot.ik_batch(T)
        ok &= allowed[None, :]
        if not ok.any():
            continue
        res = robot.capacity(qs[ok], check=False)
        v = np.full(ok.shape, -1.0)
        v[ok] = res.cap[:, k]
        lj = np.full(ok.shape, -1)
        lj[ok] = res.limiting[:, k]
        b = np.argmax(v, axis=1)
        rows = np.arange(e - s)
        best = v[rows, b]
        reach = best >= 0
        val[s:e] = np.where(reach, np.maximum(best, 0.0), 0.0)
        br[s:e] = np.where(reach, b, -1)
        lim[s:e] = np.where(reach, lj[rows, b], -1)
        qbest[s:e][reach] = qs[rows, b][reach]
    shape = X.shape
    return Slice(
        float(z), tuple(float(a) for a in abc_deg), component, xs, ys,
        val.reshape(shape), br.reshape(shape), lim.reshape(shape), qbest.reshape(shape + (6,)),
    )
