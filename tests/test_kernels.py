"""The numpy kernels against independent references: finite differences (Jacobian), FK of
IK (every branch, seeded random sweeps), ``scipy.optimize.linprog`` (capacities, wrench
margins), plus the error paths of the robot model.

The test models are loaded from ``urdf/``, never from ``../shared``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog, minimize_scalar
from scipy.spatial.transform import Rotation

from casp_twin.errors import InputError, ModelError, NotOPWError
from casp_twin.kernels import kinematics as kin
from casp_twin.kernels.ik import LABELS
from casp_twin.kernels.statics import COMPONENTS
from casp_twin.models.robot import Payload, load_robot
from casp_twin.models.urdf import make_transform, parse_urdf

REPO = Path(__file__).resolve().parent.parent
KR800 = REPO / "urdf" / "kr800_r2800_2" / "kr800_r2800_2.urdf"
KR560 = REPO / "urdf" / "kr560_r3100_2" / "kr560_r3100_2.urdf"
TITAN_YAML = REPO / "urdf" / "kr1000_titan" / "robot.yaml"
ROBOTS = [
    pytest.param(str(KR800), id="kr800"),
    pytest.param(str(KR560), id="kr560"),
    pytest.param("kr1000_titan", id="kr1000_titan"),
]
TCP = (0.1, 0.05, 0.3)
PAYLOAD = Payload(50.0, (0.0, 0.0, 0.2))


def _robot(spec: str, **kw):
    if spec == "kr1000_titan" and not TITAN_YAML.is_file():
        pytest.skip(
            "bundled kr1000_titan not registered yet (urdf/kr1000_titan/robot.yaml missing)"
        )
    return load_robot(spec, **kw)


def _configs(robot, n, seed):
    return np.random.default_rng(seed).uniform(robot.lower, robot.upper, size=(n, 6))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# --------------------------------------------------------------------------- Jacobian


@pytest.mark.parametrize("spec", ROBOTS)
@pytest.mark.parametrize("tcp", [None, TCP], ids=["tool_link", "tcp"])
def test_jacobian_vs_central_differences(spec, tcp):
    robot = _robot(spec, tcp=tcp)
    Q = _configs(robot, 500, seed=11)
    J = robot.jacobian(Q)
    h = 1e-6
    Jfd = np.empty_like(J)
    for k in range(6):
        dq = np.zeros(6)
        dq[k] = h
        Tp, Tm = robot.fk(Q + dq), robot.fk(Q - dq)
        Jfd[:, :3, k] = (Tp[:, :3, 3] - Tm[:, :3, 3]) / (2 * h)
        # R(q+h) = exp([w] 2h) R(q-h): the log of R(q+h) R(q-h)^T is the base-frame rotation
        dR = Tp[:, :3, :3] @ np.swapaxes(Tm[:, :3, :3], 1, 2)
        Jfd[:, 3:, k] = Rotation.from_matrix(dR).as_rotvec() / (2 * h)
    err_lin = np.abs(J[:, :3] - Jfd[:, :3]).max()
    err_ang = np.abs(J[:, 3:] - Jfd[:, 3:]).max()
    assert err_lin < 1e-7, f"linear rows differ by {err_lin:.3g} m/rad"
    assert err_ang < 1e-7, f"angular rows differ by {err_ang:.3g}"
    # the joint axes are unit vectors, the linear rows up to the reach (a sanity scale)
    np.testing.assert_allclose(np.linalg.norm(J[:, 3:], axis=1), 1.0, atol=1e-12)


# --------------------------------------------------------------------------- IK


@pytest.mark.parametrize("spec", ROBOTS)
@pytest.mark.parametrize("tcp", [None, TCP], ids=["tool_link", "tcp"])
def test_fk_of_ik_batch_is_identity(spec, tcp):
    """10,000 poses from random configurations: every solution reproduces the pose, and the
    generating configuration is among them (modulo 360 deg: ik_batch gives base solutions)."""
    robot = _robot(spec, tcp=tcp)
    n = 10_000
    Q = _configs(robot, n, seed=2024)
    T = robot.fk(Q)
    qs, ok = robot.ik_batch(T)
    assert qs.shape == (n, 8, 6) and ok.shape == (n, 8)
    assert ok.any(axis=1).all(), f"{np.sum(~ok.any(axis=1))} poses got no solution"
    T_ik = robot.fk(qs.reshape(-1, 6)).reshape(n, 8, 4, 4)
    err = np.where(ok[..., None, None], np.abs(T_ik - T[:, None]), 0.0).max()
    assert err < 1e-9, f"FK(IK(x)) differs from x by {err:.3g}"
    inside = (qs >= robot.lower - 1e-12) & (qs <= robot.upper + 1e-12)
    assert inside[ok].all()
    dist = np.where(ok, np.abs(_wrap(qs - Q[:, None])).max(axis=-1), np.inf).min(axis=1)
    assert dist.max() < 1e-7, f"generating configuration missed by {dist.max():.3g} rad"


@pytest.mark.parametrize("spec", ROBOTS)
def test_ik_lists_the_generating_configuration(spec):
    """robot.ik: all branches and 360 deg turns; the generating q itself is in the list."""
    robot = _robot(spec, tcp=TCP)
    Q = _configs(robot, 300, seed=99)
    T = robot.fk(Q)
    qs_b, ok_b = robot.ik_batch(T)
    worst_fk = worst_q = 0.0
    for i in range(len(Q)):
        sols = robot.ik(T[i])
        assert sols, f"pose {i}: no solution"
        qs = np.array([q for q, _ in sols])
        assert {lab for _, lab in sols} <= set(LABELS)
        assert np.all((qs >= robot.lower) & (qs <= robot.upper))
        worst_fk = max(worst_fk, float(np.abs(robot.fk(qs) - T[i]).max()))
        worst_q = max(worst_q, float(np.abs(qs - Q[i]).max(axis=1).min()))
        # every within-limits base solution of ik_batch is in the list
        for q in qs_b[i][ok_b[i]]:
            assert np.abs(qs - q).max(axis=1).min() < 1e-12
    assert worst_fk < 1e-9
    assert worst_q < 1e-7


@pytest.mark.parametrize("spec", [ROBOTS[0], ROBOTS[2]])
def test_branch_labels_at_kuka_home(spec):
    robot = _robot(spec)
    for q5, label in ((45.0, "front-up-noflip"), (-45.0, "front-up-flip")):
        q = np.radians([0.0, -90.0, 90.0, 0.0, q5, 0.0])
        sols = robot.ik(robot.fk(q)[0])
        match = [lab for qq, lab in sols if np.abs(qq - q).max() < 1e-7]
        assert match == [label], f"q5 = {q5} deg: generating solution labelled {match}"


def test_unreachable_pose_gives_no_solution():
    """robot.ik returns an empty list for a pose out of reach (it does not raise)."""
    robot = load_robot(KR800)
    T = make_transform((10.0, 0.0, 1.0))
    assert robot.ik(T) == []
    _, ok = robot.ik_batch(T[None])
    assert not ok.any()


# --------------------------------------------------------------------------- statics


def _lp_max_scale(a, up, lo):
    """linprog: max s >= 0 with lo <= s a <= up (a = J^T d, up/lo = limits - gravity)."""
    res = linprog(
        c=[-1.0],
        A_ub=np.concatenate([a, -a])[:, None],
        b_ub=np.concatenate([up, -lo]),
        bounds=[(0.0, None)],
        method="highs",
    )
    if res.status == 2:
        return None, None
    assert res.status == 0, res.message
    joint = int(np.argmax(np.abs(res.ineqlin.marginals))) % 6
    return float(res.x[0]), joint


def _scaled_cond(J, char_length):
    Js = J.copy()
    Js[:, :3, :] /= char_length
    return np.linalg.cond(Js)


@pytest.mark.parametrize("spec", ROBOTS)
def test_capacity_and_margin_vs_linprog(spec):
    """1,000 random cases: one of the 12 axis directions and one full 6-D direction each."""
    robot = _robot(spec, tcp=TCP, payload=PAYLOAD)
    n = 1000
    rng = np.random.default_rng(7)
    Q = rng.uniform(robot.lower, robot.upper, size=(n, 6))
    axis = rng.integers(0, 12, size=n)
    D = rng.normal(size=(n, 6))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    res = robot.capacity(Q)
    margin, m_joint, m_cond = robot.wrench_margin(Q, D)
    J = robot.jacobian(Q)
    g = robot.gravity_torque(Q, counterbalance=True)
    cond = _scaled_cond(J, robot.char_length)
    np.testing.assert_allclose(res.cond, cond, rtol=1e-6)
    np.testing.assert_allclose(m_cond, cond, rtol=1e-6)
    singular = cond > robot.cond_max
    np.testing.assert_array_equal(res.singular, singular)
    assert 0 < singular.sum() < n // 10  # a few random poses are near a singularity
    worst_cap = worst_margin = 0.0
    compared = 0
    for i in range(n):
        if singular[i]:
            assert np.all(res.cap[i] == 0.0) and np.all(res.limiting[i] == -1)
            assert margin[i] == 0.0 and m_joint[i] == -1
            continue
        up, lo = robot.tau_max - g[i], robot.tau_min - g[i]
        k = axis[i]
        d = np.zeros(6)
        d[k % 6] = 1.0 if k < 6 else -1.0
        s, j = _lp_max_scale(J[i].T @ d, up, lo)
        if s is None:  # gravity alone breaks a joint limit
            assert not res.gravity_ok[i] and res.cap[i, k] == 0.0 and margin[i] == 0.0
            continue
        assert res.gravity_ok[i]
        rel = abs(res.cap[i, k] - s) / s
        worst_cap = max(worst_cap, rel)
        assert rel < 1e-6, f"case {i} {COMPONENTS[k]}: capacity {res.cap[i, k]} vs linprog {s}"
        assert res.limiting[i, k] == j, f"case {i} {COMPONENTS[k]}: limiting joint"
        s, j = _lp_max_scale(J[i].T @ D[i], up, lo)
        rel = abs(margin[i] - s) / s
        worst_margin = max(worst_margin, rel)
        assert rel < 1e-6, f"case {i}: wrench margin {margin[i]} vs linprog {s}"
        assert m_joint[i] == j
        compared += 1
    assert compared > 0.9 * n
    # never huge forces: bounded by the torque limits over the smallest singular value
    f = res.cap[:, [0, 1, 2, 6, 7, 8]]
    assert np.all(np.isfinite(res.cap)) and f.max() < 1e7


@pytest.mark.parametrize("spec", ROBOTS)
def test_wrench_feasible_iff_margin_at_least_one(spec):
    robot = _robot(spec, payload=PAYLOAD)
    n = 400
    rng = np.random.default_rng(8)
    Q = rng.uniform(robot.lower, robot.upper, size=(n, 6))
    D = rng.normal(size=(n, 6))
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    m_unit, _, _ = robot.wrench_margin(Q, D)
    # wrenches around the feasibility boundary: half inside, half outside
    W = D * (m_unit * rng.uniform(0.0, 2.0, size=n))[:, None]
    margin, _, cond = robot.wrench_margin(Q, W)
    J = robot.jacobian(Q)
    g = robot.gravity_torque(Q, counterbalance=True)
    n_feasible = 0
    for i in range(n):
        if cond[i] > robot.cond_max:
            assert margin[i] == 0.0  # singular: reported infeasible, whatever linprog says
            continue
        # feasibility of the fixed wrench: linprog with the scale pinned to 1
        a = J[i].T @ W[i]
        res = linprog(
            c=[0.0],
            A_ub=np.concatenate([a, -a])[:, None],
            b_ub=np.concatenate([robot.tau_max - g[i], g[i] - robot.tau_min]),
            bounds=[(1.0, 1.0)],
            method="highs",
        )
        assert res.status in (0, 2), res.message
        feasible = res.status == 0
        assert (margin[i] >= 1.0) == feasible, (
            f"case {i}: margin {margin[i]}, linprog feasible {feasible}"
        )
        n_feasible += feasible
    assert 0.3 * n < n_feasible < 0.7 * n


def _stretched_q3(robot, q):
    """q3 that puts axis 3 on the line from axis 2 to the wrist centre (elbow singularity)."""

    def neg_reach(q3):
        qq = np.array(q, dtype=float)
        qq[2] = q3
        z, p, _ = kin.joint_frames(robot.kin, qq[None])
        z, p = z[0], p[0]
        # wrist centre: where axes 4 and 6 meet (q5 != 0), least squares on both lines
        A = np.stack([z[3], -z[5]], axis=1)
        t = np.linalg.lstsq(A, p[5] - p[3], rcond=None)[0]
        w = 0.5 * (p[3] + t[0] * z[3] + p[5] + t[1] * z[5])
        return -np.linalg.norm(np.cross(w - p[1], z[1]))  # distance from the axis-2 line

    r = minimize_scalar(neg_reach, bounds=(-1.0, 1.0), method="bounded", options={"xatol": 1e-12})
    return float(r.x)


@pytest.mark.parametrize("spec", ROBOTS)
def test_singular_configurations_report_zero(spec):
    robot = _robot(spec)
    rng = np.random.default_rng(3)
    Q = rng.uniform(robot.lower, robot.upper, size=(20, 6))
    wrist = Q.copy()
    wrist[:, 4] = 0.0  # axes 4 and 6 collinear
    near_wrist = Q.copy()
    near_wrist[:, 4] = 1e-5
    q = np.array([0.3, -0.6, 0.0, 0.4, 0.7, 0.2])
    q[2] = _stretched_q3(robot, q)
    stretched = q[None]
    for what, Qs in (("q5 = 0", wrist), ("q5 = 1e-5", near_wrist), ("stretched", stretched)):
        res = robot.capacity(Qs)
        assert res.singular.all(), what
        assert np.all(res.cap == 0.0) and np.all(res.limiting == -1), what
        margin, joint, cond = robot.wrench_margin(Qs, np.ones(6))
        assert np.all(margin == 0.0) and np.all(joint == -1), what
        assert np.all(cond > robot.cond_max), what
    # exactly rank 5 at q5 = 0: the condition number is infinite (or astronomically large)
    assert np.all(_scaled_cond(robot.jacobian(wrist), 1.0) > 1e12)


# --------------------------------------------------------------------------- error paths


def _kr800_variant(tmp_path: Path, name: str, edit) -> Path:
    text = edit(KR800.read_text())
    f = tmp_path / name
    f.write_text(text)
    return f


def test_missing_urdf_file(tmp_path):
    with pytest.raises(ModelError, match="no such URDF file and no bundled robot"):
        load_robot(tmp_path / "nope.urdf")
    with pytest.raises(ModelError, match="URDF file not found"):
        parse_urdf(tmp_path / "nope.urdf")


def test_malformed_xml(tmp_path):
    f = tmp_path / "bad.urdf"
    f.write_text('<robot name="x"><link name="a"></robot>')
    with pytest.raises(ModelError, match="not well-formed XML"):
        load_robot(f)


def test_no_effort_limits_when_capacity_is_asked(tmp_path):
    f = _kr800_variant(tmp_path, "noeffort.urdf", lambda t: re.sub(r'\s+effort="[^"]*"', "", t))
    robot = load_robot(f)
    q = np.radians([0.0, -90.0, 90.0, 0.0, 45.0, 0.0])
    robot.fk(q)  # kinematics need no effort limits
    with pytest.raises(ModelError, match="joint joint_1 has no effort limit"):
        robot.capacity(q)
    with pytest.raises(ModelError, match="has no effort limit"):
        robot.wrench_margin(q, np.ones(6))


def _edit_joint(text: str, joint: str, tag: str, attr: str, value: str) -> str:
    pat = re.compile(rf'(<joint name="{joint}".*?<{tag}[^>]*?{attr}=")[^"]*(")', re.S)
    out, n = pat.subn(rf"\g<1>{value}\g<2>", text, count=1)
    assert n == 1
    return out


def _shift_joint5(dx: float, dy: float):
    """Move joint_5's origin in the joint_4 frame, whose z is axis 4 and y is axis 5."""

    def edit(t):
        m = re.search(r'<joint name="joint_5".*?<origin[^>]*xyz="([^"]*)"', t, re.S)
        x, y, z = (float(v) for v in m.group(1).split())
        return _edit_joint(t, "joint_5", "origin", "xyz", f"{x + dx} {y + dy} {z}")

    return edit


def test_non_opw_urdf_for_ik(tmp_path):
    # joint_5 moved 5 cm across axes 4 and 5 (joint_4 frame x): they no longer meet
    robot = load_robot(_kr800_variant(tmp_path, "offset5x.urdf", _shift_joint5(0.05, 0.0)))
    T = robot.fk(np.zeros(6))[0]
    with pytest.raises(
        NotOPWError, match=r"axes 4 and 5 must intersect, distance \[m\] must be 0 \(got 0.05\)"
    ):
        robot.ik(T)
    with pytest.raises(NotOPWError, match="not an ortho-parallel robot with a spherical wrist"):
        robot.ik_batch(T[None])
    # moved 5 cm along axis 5: axes 4 and 5 meet, but axis 6 misses their intersection
    robot = load_robot(_kr800_variant(tmp_path, "offset5y.urdf", _shift_joint5(0.0, 0.05)))
    with pytest.raises(NotOPWError, match="axis 6 must pass through the wrist centre"):
        robot.ik(T)
    # joint_5 axis tilted: not perpendicular to axes 4 and 6
    robot = load_robot(
        _kr800_variant(
            tmp_path, "tilt5.urdf", lambda t: _edit_joint(t, "joint_5", "axis", "xyz", "0.2 0 1")
        )
    )
    with pytest.raises(
        NotOPWError,
        match=r"axis 5 must be perpendicular to axes 4 and 6, \|cos\| must be 0 \(got 0.196\)",
    ):
        robot.ik(T)


@pytest.mark.parametrize(
    "q, match",
    [
        ([0.0, -1.0, np.nan, 0.0, 0.5, 0.0], r"q\[2\] must be a finite number \[rad\], got nan"),
        (
            [0.0, -1.0, 1.0, 0.0, 0.5],
            r"must have 6 joint angles per configuration, got shape \[1, 5\]",
        ),
        ([[0.0] * 7], r"must have 6 joint angles per configuration, got shape \[1, 7\]"),
        (
            [0.0, 0.5, 1.0, 0.0, 0.5, 0.0],
            r"q\[1\] \(joint_2\) = 0\.5 rad \(28\.65 deg\) is outside its range \[-130, 20\] deg",
        ),
    ],
    ids=["nan", "five", "seven", "out_of_range"],
)
def test_bad_q(q, match):
    robot = load_robot(KR800)
    with pytest.raises(InputError, match=match):
        robot.capacity(q)
    with pytest.raises(InputError, match=match):
        robot.wrench_margin(q, np.ones(6))
    with pytest.raises(InputError, match=match):
        robot.check_q(q)


def test_bad_payload():
    with pytest.raises(InputError, match="payload mass must be a finite number >= 0 kg, got -1"):
        Payload(-1.0)
    with pytest.raises(InputError, match="payload COM must be 3 finite numbers"):
        Payload(1.0, (0.0, float("nan"), 0.0))


def test_public_kernels_validate_q():
    from conftest import KR800

    from casp_twin.errors import InputError
    from casp_twin.models.robot import load_robot

    r = load_robot(KR800)
    with pytest.raises(InputError, match=r"q\[2\] must be a finite number"):
        r.fk([0, 0, np.nan, 0, 0, 0])
    with pytest.raises(InputError, match=r"q\[1\] \(joint_2\) = 5 rad .* outside its range"):
        r.jacobian([0, 5.0, 0, 0, 0, 0])
    with pytest.raises(InputError, match="must have 6 joint angles"):
        r.gravity_torque([0.0] * 7)
    with pytest.raises(InputError, match="must have 6 joint angles"):
        r.fk([0.0] * 5)
