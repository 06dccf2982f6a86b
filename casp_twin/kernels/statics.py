"""Static force capability at the tool (numpy only), paper section 4.2.

Model: at test speeds (mm/min) velocities and accelerations vanish, so the joint torques
needed to exert the wrench ``w`` (what the robot exerts on the specimen, at the TCP, in
base-frame axes) are

    tau = g(q) + J(q)^T w,        tau_min <= tau <= tau_max              (*)

with ``g`` the holding torques against gravity (tool included, counterbalance subtracted)
and ``J`` the geometric Jacobian at the TCP. Every function here solves (*) exactly.

Relation to the paper's formula (4), ``w_max = J^-T (tau_max - g)``: that is the one wrench
at which *every* joint sits at its upper limit at once, a single vertex of the polytope (*)
of feasible wrenches. It is the largest force along one axis only when that vertex happens
to lie on the axis. The per-axis capacities below are the exact answer to "how far along
+x (all other components zero) can the robot push": a 1-D linear programme whose solution
is the smallest joint ratio, and the limiting joint is the one that attains it.
"""

from __future__ import annotations

import numpy as np

#: order of the 12 per-axis directions: +fx +fy +fz +ta +tb +tc, then the negatives
COMPONENTS = ("fx+", "fy+", "fz+", "ta+", "tb+", "tc+", "fx-", "fy-", "fz-", "ta-", "tb-", "tc-")


def _ratio(a: np.ndarray, up: np.ndarray, lo: np.ndarray):
    """Largest s >= 0 with lo <= s*a <= up per joint, min over joints; and its argmin.

    a, up, lo: (..., 6); up >= 0 >= lo assumed (gravity alone feasible).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(a > 0, up / a, np.where(a < 0, lo / a, np.inf))
    j = np.argmin(r, axis=-1)
    s = np.take_along_axis(r, j[..., None], axis=-1)[..., 0]
    return s, j


def axis_capacity(J: np.ndarray, tau_g: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray):
    """Largest force/torque along each base axis, each alone.

    Args:
        J: (N, 6, 6) geometric Jacobian at the TCP (rows vx vy vz wx wy wz).
        tau_g: (N, 6) gravity holding torques [N*m].
        tau_min, tau_max: (6,) joint torque limits [N*m].

    Returns:
        cap: (N, 12) non-negative magnitudes in :data:`COMPONENTS` order [N or N*m].
        limiting: (N, 12) index (0..5) of the joint that limits each; -1 where gravity alone
            already breaks a joint limit (capacity 0; see ``gravity_ok``).
        gravity_ok: (N,) whether the robot can hold itself at all.
    """
    up = tau_max - tau_g  # (N, 6)
    lo = tau_min - tau_g
    gravity_ok = np.all((up >= 0) & (lo <= 0), axis=1)
    # tiny floors keep 0 * inf out of the products below (a zero Jacobian entry means that
    # joint does not constrain the direction: its ratio must be +inf)
    upc = np.maximum(up, 1e-300)[:, None, :]
    loc = np.minimum(lo, -1e-300)[:, None, :]
    # J^T e_k is row k of J. Per joint, with a = J[k, j]: the ratio for +e_k is up/a when
    # a > 0 and lo/a when a < 0, i.e. max(up/a, lo/a); for -e_k it is -min(up/a, lo/a).
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / J
    A = upc * inv  # (N, 6, 6)
    B = loc * inv
    r = np.concatenate([np.maximum(A, B), -np.minimum(A, B)], axis=1)  # (N, 12, 6)
    lim = np.argmin(r, axis=-1)
    cap = np.take_along_axis(r, lim[..., None], axis=-1)[..., 0]
    cap = np.where(gravity_ok[:, None], cap, 0.0)
    lim = np.where(gravity_ok[:, None], lim, -1)
    return cap, lim, gravity_ok


def wrench_margin(J: np.ndarray, tau_g: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray, w: np.ndarray):
    """Margin of a full 6-D wrench: the largest s >= 0 such that ``s * w`` satisfies (*).

    ``w`` is feasible iff margin >= 1. Args as :func:`axis_capacity`, plus ``w: (N, 6)`` or
    ``(6,)`` [N, N*m] in base axes.

    Returns:
        margin: (N,) (``inf`` for a zero wrench, 0 where gravity alone is infeasible).
        limiting: (N,) joint index that limits the margin (-1 if none).
    """
    w = np.broadcast_to(np.asarray(w, dtype=float), (J.shape[0], 6))
    a = np.einsum("nij,ni->nj", J, w)  # J^T w
    up = tau_max - tau_g
    lo = tau_min - tau_g
    gravity_ok = np.all((up >= 0) & (lo <= 0), axis=1)
    s, j = _ratio(a, np.maximum(up, 0.0), np.minimum(lo, 0.0))
    j = np.where(np.isfinite(s), j, -1)
    s = np.where(gravity_ok, s, 0.0)
    j = np.where(gravity_ok, j, np.argmax(np.maximum(-up, lo), axis=1))
    return s, j


def split_capacity(cap: np.ndarray):
    """(N, 12) -> f_plus, f_minus, t_plus, t_minus, each (N, 3); minus values are <= 0."""
    return cap[:, 0:3], -cap[:, 6:9], cap[:, 3:6], -cap[:, 9:12]
