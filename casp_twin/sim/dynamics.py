"""Rigid-body inverse dynamics of a 6R chain and the dynamics check of a timed motion (numpy only).

The paper's eq. (1): ``tau = B(q) q'' + C(q, q') q' + g(q)``, computed by the recursive
Newton-Euler algorithm in the base frame, batched over a leading axis. The counterbalance's
torque (:class:`casp_twin.models.robot.Counterbalance`) is added the way the static model adds it
(``tau_motor = ID + offset``), so at rest this equals ``robot.gravity_torque(q, counterbalance=True)``.

The inertial model is the one the PyBullet twin loads (:func:`casp_twin.engines.twin.pybullet_urdf`):
the URDF's links, and on a bundled robot with a payload the tool subtree replaced by the payload
mass with a small-sphere inertia (``1e-4 * mass`` kg*m^2 about each axis). The tests compare
these torques with PyBullet's ``calculateInverseDynamics``.

No engine and no I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kernels.kinematics import joint_frames

#: inertia of a payload point mass [kg*m^2 per kg], as the twin's URDF copy gives it
PAYLOAD_INERTIA_PER_KG = 1e-4


@dataclass(frozen=True)
class DynParams:
    """Per moving body (joint frame after its rotation): mass (6,) [kg], COM (6, 3) [m],
    inertia about the COM (6, 3, 3) [kg*m^2], all in the body frame."""

    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray


def dyn_params(robot) -> DynParams:
    """The inertial parameters of ``robot`` (a :class:`casp_twin.models.robot.Robot`), tool included."""
    from ..models.urdf import subtree_links

    ch = robot.chain
    drop = set()
    if robot.tool_frame_link is not None and robot.payload is not None:
        drop = set(subtree_links(robot.model, robot.tool_frame_link))
    items: list[list[tuple[float, np.ndarray, np.ndarray]]] = [[] for _ in range(6)]
    for body, name, m, com, inert in ch.body_links:
        if name not in drop:
            items[body].append((float(m), np.asarray(com, float), np.asarray(inert, float)))
    if robot.payload is not None and robot.payload.mass > 0:
        anchor = robot.tool_frame_link if robot.tool_frame_link is not None else robot.tool_link
        body, T = ch.link_frames[anchor]
        com = T[:3, :3] @ np.asarray(robot.payload.com, float) + T[:3, 3]
        m = float(robot.payload.mass)
        items[body].append((m, com, PAYLOAD_INERTIA_PER_KG * m * np.eye(3)))
    mass = np.zeros(6)
    com = np.zeros((6, 3))
    inertia = np.zeros((6, 3, 3))
    for b, lst in enumerate(items):
        M = sum(m for m, _, _ in lst)
        if M <= 0:
            continue
        c = sum(m * x for m, x, _ in lst) / M
        inert = np.zeros((3, 3))
        for m, x, Ic in lst:
            d = x - c
            inert += Ic + m * (d @ d * np.eye(3) - np.outer(d, d))  # parallel axes
        mass[b], com[b], inertia[b] = M, c, inert
    return DynParams(mass, com, inertia)


def inverse_dynamics(kp, dp: DynParams, q, qd, qdd, g_vec=(0.0, 0.0, -9.81)) -> np.ndarray:
    """Joint torques ``(N, 6)`` [N*m] that produce ``qdd`` at ``(q, qd)`` under gravity.

    Args:
        kp: :class:`casp_twin.kernels.kinematics.KinParams` (``robot.kin``).
        dp: :class:`DynParams` (:func:`dyn_params`).
        q, qd, qdd: (N, 6) [rad, rad/s, rad/s^2].
        g_vec: (3,) gravity in the base frame [m/s^2].
    """
    q = np.atleast_2d(np.asarray(q, float))
    qd = np.atleast_2d(np.asarray(qd, float))
    qdd = np.atleast_2d(np.asarray(qdd, float))
    n = q.shape[0]
    z, p, R = joint_frames(kp, q)
    cross = np.cross
    w = np.zeros((n, 3))
    dw = np.zeros((n, 3))
    a = np.broadcast_to(-np.asarray(g_vec, float), (n, 3)).copy()  # origin acceleration (gravity trick)
    p_prev = np.zeros((n, 3))
    F = np.empty((n, 6, 3))
    Nm = np.empty((n, 6, 3))
    c = np.empty((n, 6, 3))
    for i in range(6):
        r = p[:, i] - p_prev
        a = a + cross(dw, r) + cross(w, cross(w, r))
        zq = z[:, i] * qd[:, i, None]
        dw = dw + z[:, i] * qdd[:, i, None] + cross(w, zq)
        w = w + zq
        ci = np.einsum("nij,j->ni", R[:, i], dp.com[i])
        ac = a + cross(dw, ci) + cross(w, cross(w, ci))
        Iw = np.einsum("nij,jk,nlk->nil", R[:, i], dp.inertia[i], R[:, i])
        F[:, i] = dp.mass[i] * ac
        Nm[:, i] = np.einsum("nij,nj->ni", Iw, dw) + cross(w, np.einsum("nij,nj->ni", Iw, w))
        c[:, i] = ci
        p_prev = p[:, i]
    tau = np.empty((n, 6))
    f = np.zeros((n, 3))
    m = np.zeros((n, 3))
    for i in range(5, -1, -1):
        if i < 5:
            m = m + cross(p[:, i + 1] - p[:, i], f)
        m = m + Nm[:, i] + cross(c[:, i], F[:, i])
        f = f + F[:, i]
        tau[:, i] = np.einsum("ni,ni->n", z[:, i], m)
    return tau


def robot_torques(robot, dp: DynParams, q, qd, qdd) -> np.ndarray:
    """Motor torques ``(N, 6)`` [N*m] of ``robot`` along a motion: eq. (1) plus the counterbalance
    offset (the share the balancer does not carry), no external load."""
    q = np.atleast_2d(np.asarray(q, float))
    tau = inverse_dynamics(robot.kin, dp, q, qd, qdd, np.asarray(robot.gravity))
    if robot.counterbalance is not None:
        tau = tau + robot.counterbalance.torque_offset(q)
    return tau


@dataclass(frozen=True)
class DynamicsCheck:
    """Eq. (1) torques of a sampled phase against the effort limits.

    Attributes:
        phase: the phase name. ratio: (6,) peak ``|tau| / tau_max`` per joint.
        at_s: (6,) time of each joint's peak [s from the phase start]. tau: (K, 6) [N*m].
        static_ratio: (6,) peak ratio of the gravity (+ counterbalance) share alone.
    """

    phase: str
    ratio: np.ndarray
    at_s: np.ndarray
    tau: np.ndarray
    static_ratio: np.ndarray

    @property
    def ok(self) -> bool:
        return bool(np.all(self.ratio <= 1.0))

    @property
    def worst_joint(self) -> int:
        return int(np.argmax(self.ratio))


def check_dynamics(robot, dp: DynParams, phase) -> DynamicsCheck:
    """Eq. (1) at every sample of a :class:`casp_twin.engines.timing.TimedPhase` against the limits."""
    tau = robot_torques(robot, dp, phase.q, phase.qd, phase.qdd)
    z = np.zeros_like(phase.q)
    tau_s = robot_torques(robot, dp, phase.q, z, z)
    lim = np.asarray(robot.tau_max, float)
    r = np.abs(tau) / lim
    k = np.argmax(r, axis=0)
    return DynamicsCheck(
        phase.phase, r.max(axis=0), np.asarray(phase.t)[k], tau, (np.abs(tau_s) / lim).max(axis=0)
    )


def slowdown_factor(tau, tau_static, tau_max) -> float:
    """Time-scaling factor ``k >= 1`` from the retiming rule (see :func:`retime_joint_path`).

    Scaling a motion's time by ``k`` divides velocities by ``k`` and accelerations by ``k^2``,
    so the dynamic share ``d = tau - tau_static`` shrinks by at least ``1/k`` (velocity terms
    by ``1/k^2``, acceleration terms by ``1/k^2``; the bound ``1/k`` is not used): the smallest
    ``k`` with ``|tau_static| + |d| / k^2 <= tau_max`` at every sample and joint.
    """
    tau = np.atleast_2d(tau)
    d = np.abs(tau - tau_static)
    room = np.asarray(tau_max, float) - np.abs(tau_static)
    if np.any(room <= 0):
        return math.inf  # gravity alone breaks a limit: no speed helps
    need = d / room
    return max(1.0, math.sqrt(float(need.max())))


def check_setup_dynamics(robots: dict, names, trajs: dict) -> tuple[dict, list[str]]:
    """The dynamics check of eq. (1) on every joint phase of each robot of a set-up (no
    retiming: slowing one robot's segment would break the common clock).

    Args:
        robots: robot name -> Robot. names: the set-up's robots. trajs: robot name ->
            :class:`casp_twin.engines.timing.DryRunTrajectory`.

    Returns:
        (robot name -> phase -> ``peak_ratio`` (6,), ``worst_joint`` (1-based), ``at_s``, ``ok``,
        the worst of the phases of that name; the failures, one line each).
    """
    dyn: dict = {}
    fail = []
    for n in names:
        robot = robots[n]
        dp = dyn_params(robot)
        dyn[n] = {}
        for ph in trajs[n].phases:
            if ph.phase == "load" or ph.q.shape[0] < 2:
                continue
            chk = check_dynamics(robot, dp, ph)
            prev = dyn[n].get(ph.phase)
            if prev is None or chk.ratio.max() > max(prev["peak_ratio"]):
                dyn[n][ph.phase] = {"peak_ratio": chk.ratio.tolist(), "worst_joint": chk.worst_joint + 1,
                                    "at_s": float(chk.at_s[chk.worst_joint]), "ok": chk.ok}
            if not chk.ok:
                j = chk.worst_joint
                fail.append(f"{n} {ph.phase}: A{j + 1} needs {chk.ratio[j]:.3f} x its effort limit (eq. (1); two-robot runs are not retimed)")
    return dyn, fail
