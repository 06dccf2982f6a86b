"""Analytic inverse kinematics of ortho-parallel 6R robots with a spherical wrist (numpy only).

The class (Brandstoetter et al., "An analytical solution of the inverse kinematics problem of
industrial serial manipulators with an ortho-parallel basis and a spherical wrist", 2014):
axis 1 perpendicular to axes 2 and 3, axes 2 and 3 parallel, and axes 4, 5, 6 meeting in
one point, the wrist centre. Its seven OPW parameters (a1, a2, b, c1, c2, c3, c4) are read
off the URDF's zero pose here, together with the joint sign conventions, instead of being
typed in; :func:`derive_opw` rejects a URDF outside the class with a clear message.

The solver is geometric and batched: the wrist centre fixes q1 (two shoulder branches,
front/back) and q2, q3 (two elbow branches, up/down); the wrist rotation then gives q4, q5,
q6 (two wrist branches, no-flip/flip). Up to eight base solutions per pose, to which
:func:`expand_turns` adds the +-360 deg alternatives of joints whose range allows them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import NotOPWError
from . import _jit
from .kinematics import KinParams, joint_frames

BRANCH_BITS = ("shoulder", "elbow", "wrist")


def branch_label(code: int) -> str:
    """Branch code (0..7) to a label such as ``front-up-noflip``."""
    return "-".join(
        (
            "back" if code & 1 else "front",
            "down" if code & 2 else "up",
            "flip" if code & 4 else "noflip",
        )
    )


LABELS = tuple(branch_label(c) for c in range(8))


@dataclass(frozen=True)
class OPWGeometry:
    """Geometry the solver needs, derived from the zero pose, in an arm frame F.

    F has its origin on axis 1, z along axis 1 (pointing up), y along axis 2 at q = 0 and x
    towards the wrist centre at q = 0. Angles: joint i rotates about F's axis by s_i * q_i.

    The OPW parameters (for reporting): a1 = P2x, c1 = P2z, c2 = |u|, a2 and c3 from v, b,
    c4 = distance wrist centre -> flange (tool) origin.
    """

    R_F: np.ndarray  # (3, 3) base -> F axes as columns
    o_F: np.ndarray  # (3,) origin of F in the base frame
    s1: float
    s2: float
    s3: float
    b: float
    P2: complex  # axis 2 in the (x, z) plane of F
    u: complex  # axis 2 -> axis 3 at q = 0
    v: complex  # axis 3 -> wrist centre at q = 0
    W6: np.ndarray  # wrist centre in the joint-6 frame
    B: np.ndarray  # (3, 3) wrist basis [k4, k5, k4 x k5] in joint 4's pre-rotation frame
    s6: float
    C56: np.ndarray  # (3, 3) rotation O5 @ O6
    opw: dict


def _unit(v):
    return v / np.linalg.norm(v)


def derive_opw(kp: KinParams, source: str = "URDF", tol: float = 1e-6) -> OPWGeometry:
    """Check that the chain is of the OPW class and derive its geometry.

    Raises:
        NotOPWError: naming the condition that fails and by how much.
    """
    q0 = np.zeros((1, 6))
    z, p, R = joint_frames(kp, q0)
    z, p = z[0], p[0]

    def fail(rule, value):
        raise NotOPWError(
            f"{source}: not an ortho-parallel robot with a spherical wrist: {rule} (got {value:.3g}); "
            "analytic IK needs axis 1 perpendicular to axes 2 and 3, axes 2 and 3 parallel, and axes 4, 5, 6 "
            "meeting in one point"
        )

    if abs(np.dot(z[0], z[1])) > tol:
        fail("axis 2 must be perpendicular to axis 1, |cos| must be 0", abs(np.dot(z[0], z[1])))
    if np.linalg.norm(np.cross(z[1], z[2])) > tol:
        fail("axes 2 and 3 must be parallel, |sin| must be 0", np.linalg.norm(np.cross(z[1], z[2])))
    if abs(np.dot(z[3], z[4])) > tol or abs(np.dot(z[4], z[5])) > tol:
        fail("axis 5 must be perpendicular to axes 4 and 6, |cos| must be 0", max(abs(np.dot(z[3], z[4])), abs(np.dot(z[4], z[5]))))
    # wrist centre: closest points of axes 4 and 5
    d4, d5 = z[3], z[4]
    w0 = p[3] - p[4]
    b_ = np.dot(d4, d5)
    denom = 1 - b_ * b_
    t4 = (np.dot(d4, w0) * 1.0 - b_ * np.dot(d5, w0)) / denom * -1.0
    t5 = (np.dot(d5, w0) - b_ * np.dot(d4, w0)) / denom
    c4p = p[3] + t4 * d4
    c5p = p[4] + t5 * d5
    scale = max(1.0, float(np.linalg.norm(p[5])))
    if np.linalg.norm(c4p - c5p) > tol * scale:
        fail("axes 4 and 5 must intersect, distance [m] must be 0", np.linalg.norm(c4p - c5p))
    W0 = 0.5 * (c4p + c5p)
    off6 = np.linalg.norm(np.cross(z[5], W0 - p[5]))
    if off6 > tol * scale:
        fail("axis 6 must pass through the wrist centre, distance [m] must be 0", off6)
    # arm frame
    s1 = 1.0 if z[0][2] >= 0 else -1.0
    zF = s1 * z[0]
    yF = _unit(z[1] - np.dot(z[1], zF) * zF)
    xF = np.cross(yF, zF)
    o_F = p[0]
    s2 = 1.0
    if np.dot(W0 - o_F, xF) < 0:
        yF, xF, s2 = -yF, -xF, -1.0
    s3 = float(np.sign(np.dot(z[2], yF)))
    R_F = np.column_stack([xF, yF, zF])

    def inF(P):
        return R_F.T @ (P - o_F)

    P2f, P3f, Wf = inF(p[1]), inF(p[2]), inF(W0)
    P2 = complex(P2f[0], P2f[2])
    u = complex(P3f[0], P3f[2]) - P2
    v = complex(Wf[0], Wf[2]) - complex(P3f[0], P3f[2])
    if abs(u) < 1e-9 or abs(v) < 1e-9:
        fail("upper arm and forearm lengths [m] must be > 0", min(abs(u), abs(v)))
    # wrist centre in the joint-6 frame (constant: it lies on axis 6)
    R6, p6 = R[0, 5], p[5]
    W6 = R6.T @ (W0 - p6)
    # wrist basis in joint 4's pre-rotation frame: k4 = axis4, k5 = O5 axis5, k6 = O5 O6 axis6
    k4 = kp.axes[3]
    k5 = kp.R0[4] @ kp.axes[4]
    C56 = kp.R0[4] @ kp.R0[5]
    k6 = C56 @ kp.axes[5]
    if abs(np.dot(k4, k5)) > tol:
        fail("axis 5 must be perpendicular to axis 4", abs(np.dot(k4, k5)))
    if np.linalg.norm(np.cross(k4, k6)) > tol:
        fail("axes 4 and 6 must be collinear when q5 = 0", np.linalg.norm(np.cross(k4, k6)))
    s6 = float(np.sign(np.dot(k4, k6)))
    B = np.column_stack([k4, k5, np.cross(k4, k5)])
    # OPW parameters for reporting (Brandstoetter's names): c3 is the forearm length along
    # its own direction, a2 the offset perpendicular to it, both relative to the upper arm
    e_u = u / abs(u)
    rel = v * np.conj(e_u)  # v in a frame whose real axis is the upper arm
    along, perp = rel.real, rel.imag
    if abs(along) >= abs(perp):  # forearm continues the upper arm at q = 0 (OPW zero pose)
        c3, a2 = abs(along), perp
    else:  # forearm at a right angle at q = 0 (KUKA/ROS-I zero pose)
        c3, a2 = abs(perp), along
    opw = {
        "a1": float(P2.real),
        "a2": float(-a2),  # OPW sign: negative when the wrist line is above axis 3 (KUKA: -0.065 m)
        "b": float(Wf[1]),
        "c1": float(P2.imag + np.dot(o_F, zF)),  # height of axis 2 above the base origin
        "c2": float(abs(u)),
        "c3": float(c3),
        "c4": float(np.linalg.norm(p6 + R6 @ kp.p_tcp - W0)),  # wrist centre -> TCP (OPW: -> flange)
    }
    return OPWGeometry(R_F, o_F, s1, s2, s3, float(Wf[1]), P2, u, v, W6, B, s6, C56, opw)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def wrist_centre(kp: KinParams, geo: OPWGeometry, T_tcp: np.ndarray):
    """Joint-6 orientation ``R6 (N, 3, 3)`` and wrist centre ``W (N, 3)`` [m, base frame] of
    TCP poses ``T_tcp (N, 4, 4)`` (T6 = T_tcp @ inv(T_6_tcp))."""
    R6 = T_tcp[:, :3, :3] @ kp.R_tcp.T
    W = T_tcp[:, :3, 3] - R6 @ kp.p_tcp + R6 @ geo.W6
    return R6, W


def ik_base(kp: KinParams, geo: OPWGeometry, T_tcp: np.ndarray, eps: float = 1e-12):
    """The (up to) eight base solutions for TCP poses.

    Args:
        T_tcp: (N, 4, 4) target TCP poses in the base frame.

    Returns:
        q: (N, 8, 6) joint angles [rad] wrapped to (-pi, pi], branch code = index (bit 0
            shoulder back, bit 1 elbow down, bit 2 wrist flip).
        ok: (N, 8) True where the branch reaches the pose (limits not yet applied).

    Large batches run the compiled kernel (:mod:`casp_twin.kernels._jit`); this numpy code is its
    reference.
    """
    k = _jit.use(T_tcp.shape[0])
    if k is not None:
        return k.ik(kp, geo, T_tcp, par=_jit.parallel())
    n = T_tcp.shape[0]
    R6, W = wrist_centre(kp, geo, T_tcp)
    Wf = (W - geo.o_F) @ geo.R_F  # (N, 3) in F
    X, Y, Z = Wf[:, 0], Wf[:, 1], Wf[:, 2]
    rho2 = X * X + Y * Y - geo.b * geo.b
    ok_sh = rho2 >= 0
    xp_abs = np.sqrt(np.maximum(rho2, 0.0))
    q = np.zeros((n, 8, 6))
    ok = np.zeros((n, 8), dtype=bool)
    au, av = abs(geo.u), abs(geo.v)
    delta = np.angle(geo.v) - np.angle(geo.u)
    arm_q = []
    for sh in (0, 1):
        xp = xp_abs if sh == 0 else -xp_abs
        phi1 = np.arctan2(Y, X) - np.arctan2(geo.b, xp)
        q1 = geo.s1 * phi1
        d = (xp - geo.P2.real) + 1j * (Z - geo.P2.imag)
        kappa = (np.abs(d) ** 2 - au * au - av * av) / (2 * au * av)
        ok_el = ok_sh & (np.abs(kappa) <= 1.0 + 1e-12)
        ac = np.arccos(np.clip(kappa, -1.0, 1.0))
        for el in (0, 1):
            psi = (ac if el == 0 else -ac) - delta
            theta2 = np.angle(geo.u + np.exp(1j * psi) * geo.v) - np.angle(d)
            q2 = geo.s2 * theta2
            q3 = -geo.s3 * psi
            arm_q.append((sh, el, q1, q2, q3, ok_el))
    # label elbow up/down geometrically (the +-acos branch is not the same label everywhere)
    for sh, _el, q1, q2, q3, ok_el in arm_q:
        qa = np.zeros((n, 6))
        qa[:, 0], qa[:, 1], qa[:, 2] = q1, q2, q3
        _, _, Rj = joint_frames(kp, qa, upto=3)
        R_pre4 = Rj[:, 2] @ kp.R0[3]
        M = np.einsum("nji,njk->nik", R_pre4, R6) @ geo.C56.T  # R_pre4^T R6 C56^T
        Mp = geo.B.T @ M @ geo.B
        c5 = Mp[:, 0, 0]
        # Mp = Rx(q4) Ry(q5) Rx(gamma). |q5| = atan2(|sin|, cos) from column 0 (exact near 0
        # and 180 deg, where arccos(c5) loses half the digits); q4 from column 0; gamma
        # from q4 and the sum q4 + gamma (scaled by 1 + cos q5) or the difference q4 - gamma
        # (scaled by 1 - cos q5), whichever is far from 0/0. Near a wrist singularity (q5 near
        # 0 or 180 deg) q4 and gamma each are rounding noise, but their sum (or difference),
        # which is all the pose fixes, stays exact.
        sigma = np.arctan2(Mp[:, 2, 1] - Mp[:, 1, 2], Mp[:, 1, 1] + Mp[:, 2, 2])
        dif = np.arctan2(Mp[:, 2, 1] + Mp[:, 1, 2], Mp[:, 1, 1] - Mp[:, 2, 2])
        for fl in (0, 1):
            beta = np.arctan2(np.hypot(Mp[:, 1, 0], Mp[:, 2, 0]), c5) * (1.0 if fl == 0 else -1.0)
            sb = np.sin(beta)
            sgn = np.where(sb >= 0, 1.0, -1.0)
            alpha = np.arctan2(sgn * Mp[:, 1, 0], -sgn * Mp[:, 2, 0])
            # q4 and q6 turn about one line: put all of it on q6 (q4 = 0)
            alpha = np.where(np.abs(sb) < 1e-9, 0.0, alpha)
            gamma = np.where(c5 >= 0, sigma - alpha, alpha - dif)
            q4, q5, q6 = alpha, beta, geo.s6 * gamma
            # elbow label: elbow up when the elbow lies above the shoulder->wrist line
            # (mirrored for the back shoulder)
            qs = np.stack([q1, q2, q3, q4, q5, q6], axis=1)
            q_w = _wrap(qs)
            e_up = _elbow_up(geo, qs, sh)
            # store by branch code; the two acos branches give the two elbow labels
            code = sh | np.where(e_up, 0, 2) | np.where(q_w[:, 4] < 0, 4, 0)
            q[np.arange(n), code] = q_w
            ok[np.arange(n), code] |= ok_el
    return q, ok


def _elbow_up(geo: OPWGeometry, qs: np.ndarray, sh: int) -> np.ndarray:
    """Elbow up: the elbow (axis 3) is above the line shoulder (axis 2) -> wrist centre."""
    th2 = geo.s2 * qs[:, 1]
    th3 = geo.s3 * qs[:, 2]
    e2 = np.exp(-1j * th2)
    upper = e2 * geo.u
    reach = e2 * (geo.u + np.exp(-1j * th3) * geo.v)
    cross = reach.real * upper.imag - reach.imag * upper.real
    return cross * (1.0 if sh == 0 else -1.0) > 0


def expand_turns(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float = 1e-9):
    """All +-360 deg alternatives of one configuration inside the joint limits.

    Args:
        q: (6,) angles [rad]. lower, upper: (6,) limits [rad].

    Returns:
        (K, 6) configurations inside the limits (K may be 0).
    """
    options = []
    for j in range(6):
        base = q[j]
        cands = [base + 2 * np.pi * k for k in range(-2, 3)]
        cands = [c for c in cands if lower[j] - tol <= c <= upper[j] + tol]
        if not cands:
            return np.zeros((0, 6))
        options.append(cands)
    grids = np.meshgrid(*options, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)
