"""The two-robot load split against hand-derived cases and an independent linprog formulation."""

import numpy as np
import pytest
from scipy.optimize import linprog

from casp_twin.placement.split import (
    RobotStatics,
    SplitBases,
    adjoint_to,
    fraction_split,
    opposed_wrenches,
    optimal_split,
)


def _box_robot(limits, p=(0.0, 0.0, 0.0), K=1, R=None):
    """A 'robot' whose joint torques are its wrench components in its base axes (J = I, g = 0)."""
    t = np.asarray(limits, dtype=float)
    return RobotStatics(np.broadcast_to(np.eye(6), (K, 6, 6)).copy(), np.zeros((K, 6)), -t, t,
                        np.eye(3) if R is None else np.asarray(R, dtype=float), np.broadcast_to(np.asarray(p, dtype=float), (K, 3)).copy())


def test_adjoint_moves_moment_by_hand():
    # 10 N along +y at (1, 0, 0) gives 10 N*m about +z at the origin
    A = adjoint_to(np.array([1.0, 0, 0]), np.zeros(3))
    w = A @ np.array([0, 10.0, 0, 0, 0, 0])
    np.testing.assert_allclose(w, [0, 10, 0, 0, 0, 10], atol=1e-12)


def test_hand_case_one_axis():
    # pull of 15 N along x; robot 1 can give 10 N, robot 2 6 N: together 16/15
    r1 = _box_robot([10, 5, 5, 5, 5, 5])
    r2 = _box_robot([6, 5, 5, 5, 5, 5])
    w = np.array([15.0, 0, 0, 0, 0, 0])
    for sp in (fraction_split([r1, r2], w, np.zeros(3)), optimal_split([r1, r2], w, np.zeros(3))):
        assert sp.margin[0] == pytest.approx(16 / 15, rel=1e-9)
        np.testing.assert_allclose(sp.w[0].sum(axis=0), w, atol=1e-9)
    fs = fraction_split([r1, r2], w, np.zeros(3))
    assert fs.fraction[0] == pytest.approx(10 / 16)
    np.testing.assert_allclose(fs.margins[0], [16 / 15, 16 / 15])
    # a fixed 50/50 split: robot 2 limits at 6 / 7.5
    f50 = fraction_split([r1, r2], w, np.zeros(3), fraction=0.5)
    assert f50.margin[0] == pytest.approx(6 / 7.5)


def test_hand_case_vector_split_beats_fractions():
    # w = (10, 10): robot 1 strong in x (10) weak in y (1), robot 2 the reverse.
    # Best split by hand: robot 1 takes x, robot 2 takes y, s = 11 / 10;
    # any fixed fraction of the same wrench: each margin 1/10 of its weak axis -> 2/10.
    r1 = _box_robot([10, 1, 5, 5, 5, 5])
    r2 = _box_robot([1, 10, 5, 5, 5, 5])
    w = np.array([10.0, 10.0, 0, 0, 0, 0])
    assert optimal_split([r1, r2], w, np.zeros(3)).margin[0] == pytest.approx(1.1, rel=1e-8)
    assert fraction_split([r1, r2], w, np.zeros(3)).margin[0] == pytest.approx(0.2, rel=1e-9)


def test_rotated_base_and_lever_arm_by_hand():
    # robot 2's base turned 90 deg about z: its base-x is the cell's y. It grips 1 m away in x
    # from the load point; pulling 10 N along cell y there also needs 10 N*m about z (lever).
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    r1 = _box_robot([0, 0, 0, 0, 0, 0])  # contributes nothing
    r2 = _box_robot([1, 20, 1, 1, 1, 4], p=(1.0, 0, 0), R=Rz)
    # at the load point only a force along cell y, no moment: robot 2 must exert
    # f = (0, 10, 0) and mu = -r x f = -(1,0,0) x (0,10,0) = (0, 0, -10) at its TCP;
    # in its base axes f is along -x (limit 1) -> margin 0.1 on the force, 0.4 on the moment.
    sp = optimal_split([r1, r2], np.array([0, 10.0, 0, 0, 0, 0]), np.zeros(3))
    assert sp.margin[0] == pytest.approx(0.1, rel=1e-8)


def _reference_lp(robots, w, p_load):
    """The same problem in joint-torque variables (s, tau_1, tau_2): independent of the
    module's wrench variables; torque limits are variable bounds."""
    n = 13
    A_eq = np.zeros((6, n))
    A_eq[:, 0] = -w
    bounds = [(0, None)]
    b_eq = np.zeros(6)
    for i, r in enumerate(robots):
        # w_i (cell) = Rb J^-T (tau - g)
        Rb = np.zeros((6, 6))
        Rb[:3, :3] = Rb[3:, 3:] = r.R_cell_base
        Minv = Rb @ np.linalg.inv(r.J[0].T)
        G = adjoint_to(r.p_tcp[0], p_load) @ Minv
        A_eq[:, 1 + 6 * i : 7 + 6 * i] = G
        b_eq += G @ r.tau_g[0]
        bounds += list(zip(r.tau_min, r.tau_max, strict=True))
    c = np.zeros(n)
    c[0] = -1
    res = linprog(c, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs-ipm")
    assert res.status == 0, res.message
    return res.x[0]


def test_optimal_split_equals_independent_lp_on_random_cases():
    rng = np.random.default_rng(7)
    worse = 0
    for _ in range(100):
        robots = []
        for _i in range(2):
            J = rng.normal(size=(1, 6, 6))
            lim = rng.uniform(50, 200, size=6)
            g = rng.uniform(-0.4, 0.4, size=(1, 6)) * lim
            q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
            q *= np.sign(np.linalg.det(q))
            robots.append(RobotStatics(J, g, -lim, lim, q, rng.uniform(-1, 1, size=(1, 3))))
        w = rng.normal(size=6) * 100
        p = rng.uniform(-1, 1, size=3)
        sp = optimal_split(robots, w, p)
        ref = _reference_lp(robots, w, p)
        assert sp.margin[0] == pytest.approx(ref, rel=1e-6, abs=1e-9)
        # the split is a split of w, and never worse than the best fixed fraction
        W = sum(adjoint_to(r.p_tcp[0], p) @ sp.w[0, i] for i, r in enumerate(robots))
        np.testing.assert_allclose(W, w, atol=1e-6 * np.abs(w).max())
        fs = fraction_split(robots, w, p)
        assert fs.margin[0] <= sp.margin[0] * (1 + 1e-9)
        worse += fs.margin[0] < 0.999 * sp.margin[0]
    assert worse > 50  # the vector split matters in general


def test_fraction_split_is_the_best_fraction():
    rng = np.random.default_rng(3)
    for _ in range(12):
        robots = [RobotStatics(rng.normal(size=(1, 6, 6)), np.zeros((1, 6)), -np.full(6, 100.0),
                               np.full(6, 100.0), np.eye(3), rng.uniform(-1, 1, size=(1, 3))) for _i in range(2)]
        w = rng.normal(size=6) * 50
        best = fraction_split(robots, w, np.zeros(3)).margin[0]
        grid = max(fraction_split(robots, w, np.zeros(3), fraction=a).margin[0] for a in np.linspace(0, 1, 201))
        assert best >= grid * (1 - 1e-9)
        assert best <= grid * 1.02 + 1e-12


def test_opposed_wrenches_balance_about_every_point():
    rng = np.random.default_rng(5)
    w1 = rng.normal(size=(20, 6))
    p1, p2 = rng.normal(size=(20, 3)), rng.normal(size=(20, 3))
    w2 = opposed_wrenches(w1, p1, p2)
    for p in (np.zeros(3), rng.normal(size=3)):
        tot = np.einsum("kij,kj->ki", adjoint_to(p1, p), w1) + np.einsum("kij,kj->ki", adjoint_to(p2, p), w2)
        np.testing.assert_allclose(tot, 0, atol=1e-12)


def test_certified_bases_equal_the_solver_along_smooth_paths():
    """optimal_split reuses certified optimal bases along a path (LP duality, _certify): on
    seeded random smooth paths (Jacobians, gravity and grip points changing linearly over 40
    steps; generic data, so the optimum is unique) it gives the LP solver's margins and split
    at every step (and a limiting joint at its limit there), with the solver called at a fraction of the steps; and
    the independent joint-torque LP agrees at the ends."""
    rng = np.random.default_rng(11)
    K = 40
    t = np.linspace(0, 1, K)[:, None]
    for _ in range(3):
        robots = []
        for _i in range(2):
            J0, J1 = rng.normal(size=(6, 6)), 0.2 * rng.normal(size=(6, 6))
            lim = rng.uniform(50, 200, size=6)
            g0, g1 = rng.uniform(-0.3, 0.3, size=6) * lim, rng.uniform(-0.05, 0.05, size=6) * lim
            q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
            q *= np.sign(np.linalg.det(q))
            p0, p1 = rng.uniform(-1, 1, size=3), 0.1 * rng.normal(size=3)
            robots.append(RobotStatics(J0 + t[..., None] * J1, g0 + t * g1, -lim, lim, q, p0 + t * p1))
        w = rng.normal(size=6) * 100
        p = np.zeros(3)
        bases = SplitBases()
        fast = optimal_split(robots, w, p, bases=bases)
        ref = optimal_split(robots, w, p, solver_rows=range(K))
        np.testing.assert_allclose(fast.margins, ref.margins, rtol=1e-7)
        # the limiting joint: one at its torque limit in the solver's split (a robot has
        # several there, its margin the same for each: which one is named is a tie)
        for i, r in enumerate(robots):
            B = np.zeros((6, 6))
            B[:3, :3] = B[3:, 3:] = r.R_cell_base.T
            tau = r.tau_g + np.einsum("kji,jl,kl->ki", r.J, B, ref.w[:, i]) * ref.margin[:, None]
            gap = np.minimum(r.tau_max - tau, tau - r.tau_min) / (r.tau_max - r.tau_min)
            assert np.all(np.take_along_axis(gap, fast.limiting[:, i : i + 1], axis=1) < 1e-7)
        np.testing.assert_allclose(fast.w, ref.w, rtol=1e-6, atol=1e-6 * np.abs(w).max())
        assert bases.solved + bases.verified == K and bases.solved <= K // 4
        for k in (0, K - 1):
            one = [RobotStatics(r.J[k : k + 1], r.tau_g[k : k + 1], r.tau_min, r.tau_max, r.R_cell_base, r.p_tcp[k : k + 1])
                   for r in robots]
            assert fast.margin[k] == pytest.approx(_reference_lp(one, w, p), rel=1e-6)


def test_certificate_rejects_a_wrong_basis():
    """A basis that is not optimal at a step is never used there: the hand case of one axis
    (robot 1 gives 10 N, robot 2 6 N along x) with a pool holding only a feasible but
    suboptimal basis still gives 16/15, and the solver is called for it."""
    r1 = _box_robot([10, 5, 5, 5, 5, 5])
    r2 = _box_robot([6, 5, 5, 5, 5, 5])
    w = np.array([15.0, 0, 0, 0, 0, 0])
    bases = SplitBases()
    # robot 1's y, z, a, b, c upper bounds and robot 2's y, z: a vertex, but x is not at its limit
    bases.add(np.array([1, 2, 3, 4, 5, 13, 14]))
    sp = optimal_split([r1, r2], w, np.zeros(3), bases=bases)
    assert sp.margin[0] == pytest.approx(16 / 15, rel=1e-9)
    assert bases.solved == 1 and bases.verified == 0
