"""The per-robot pieces every simulation steps its robots with (casp_twin/sim/arm.py), against
hand-derived cases: the moment transfer of a wrench, the change of axes, the deadbeat hold
(a double integrator reaches the reference in one step), the effort limits."""

from __future__ import annotations

import numpy as np
import pytest

from casp_twin.sim.arm import block_rot, clip_torque, cross, move_wrench, qdd_command


def test_cross_is_the_right_handed_product():
    ex, ey, ez = np.eye(3)
    assert cross(ex, ey) == pytest.approx(ez)
    assert cross(ey, ez) == pytest.approx(ex)
    rng = np.random.default_rng(4)
    for _ in range(50):
        a, b = rng.normal(size=3), rng.normal(size=3)
        c = cross(a, b)
        assert c @ a == pytest.approx(0.0, abs=1e-12) and c @ b == pytest.approx(0.0, abs=1e-12)
        assert np.linalg.norm(c) == pytest.approx(np.sqrt((a @ a) * (b @ b) - (a @ b) ** 2))


def test_move_wrench_by_hand():
    # 100 N along -z applied at (1, 0, 0) m: about the origin a moment of 100 N*m about +y
    w = move_wrench([0, 0, -100.0, 0, 0, 0], [1.0, 0, 0], [0, 0, 0])
    assert w == pytest.approx([0, 0, -100.0, 0, 100.0, 0])
    # moving there and back is the identity; the force never changes
    w0 = np.array([3.0, -2.0, 5.0, 0.4, -0.1, 2.0])
    p, r = np.array([0.2, 1.5, -0.7]), np.array([-1.0, 0.3, 0.9])
    assert move_wrench(move_wrench(w0, p, r), r, p) == pytest.approx(w0)


def test_block_rot_turns_force_and_moment_alike():
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    w = np.array([1.0, 2.0, 3.0, -4.0, 5.0, -6.0])
    assert block_rot(R) @ w == pytest.approx(np.r_[R @ w[:3], R @ w[3:]])
    assert block_rot(R.T) @ (block_rot(R) @ w) == pytest.approx(w)


def test_deadbeat_hold_reaches_the_reference_in_one_step():
    """Over a step h of the physics' semi-implicit Euler update (qd += qdd h, then q += qd h,
    so q moves by qd h + qdd h^2): the commanded acceleration puts q on QR[k + 1]."""
    h = 0.1
    QR = np.array([[0.0] * 6, [0.01, -0.02, 0.03, 0.0, 0.5, -0.1], [0.02] * 6])
    q, qd = np.array([0.001, 0.0, -0.002, 0.0, 0.49, -0.1]), np.array([0.01, 0.0, 0.0, 0.02, 0.0, -0.01])
    qdd = qdd_command(True, QR, None, None, 0, 2, q, qd, h, 0.0, 0.0)
    qd_end = qd + qdd * h
    assert q + qd_end * h == pytest.approx(QR[1], abs=1e-15)
    # the tracking law: the reference's acceleration plus the PD terms
    QD, QDD = np.ones((3, 6)), 2 * np.ones((3, 6))
    got = qdd_command(False, QR, QD, QDD, 1, 2, q, qd, h, 16.0, 8.0)
    assert got == pytest.approx(2 + 16.0 * (QR[1] - q) + 8.0 * (1 - qd))


def test_clip_torque_says_when_it_clips():
    tmax = np.array([10.0, 10, 10, 5, 5, 5])
    t, hit = clip_torque(np.array([9.0, -10.0, 0, 4.9, -5.0, 5.0]), tmax)
    assert not hit and t == pytest.approx([9.0, -10.0, 0, 4.9, -5.0, 5.0])
    t, hit = clip_torque(np.array([11.0, -12.0, 0, 0, 0, 5.5]), tmax)
    assert hit and t == pytest.approx([10.0, -10.0, 0, 0, 0, 5.0])
