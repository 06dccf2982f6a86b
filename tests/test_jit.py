"""The compiled kernels (casp_twin.kernels._jit_kernels) against the numpy reference, side by side on
seeded configurations of the three bundled URDFs (titan, KR 800, KR 560), and the backend
rules (small batches, forced numpy, numba missing, worker processes, read-only cache).

The numpy kernels themselves are checked against independent references (finite
differences, linprog, PyBullet, FK of IK) in test_kernels.py and test_titan.py.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from conftest import KR560, KR800, TITAN_AVAILABLE

from casp_twin.kernels import _jit
from casp_twin.kernels import ik as _ik
from casp_twin.kernels import kinematics as kin
from casp_twin.models.robot import Payload, load_robot

pytestmark = pytest.mark.skipif(not _jit.available(), reason="numba not installed")

SPECS = [pytest.param(KR800, id="kr800"), pytest.param(KR560, id="kr560")]
if TITAN_AVAILABLE:
    SPECS.append(pytest.param("kr1000_titan", id="kr1000_titan"))

N = 10_000
EPS = np.finfo(float).eps


@pytest.fixture(scope="module", params=SPECS)
def case(request):
    """A robot with a TCP offset and a payload, seeded configurations with singular ones
    mixed in (q5 = 0 exactly, q5 tiny: wrist singular), and their poses."""
    robot = load_robot(request.param, tcp=(0.1, 0.05, 0.3), payload=Payload(50.0, (0.0, 0.0, 0.2)))
    rng = np.random.default_rng(20261215)
    q = rng.uniform(robot.lower, robot.upper, size=(N, 6))
    q[:200, 4] = 0.0
    q[200:400, 4] = rng.choice([-1.0, 1.0], 200) * 10.0 ** rng.uniform(-9, -3, 200)
    with _jit.backend("numpy"):
        T = robot.fk(q)
    return robot, q, T


def both(f):
    with _jit.backend("numpy"):
        ref = f()
    with _jit.backend("numba"):
        new = f()
    return ref, new


def assert_torque(new, ref, what="torque"):
    """Torques are sums with cancellation: within 1e-9 of each joint's largest |value|
    (of 1 N*m for a joint that gravity never loads, such as a vertical axis 1)."""
    scale = np.maximum(np.abs(ref).max(axis=0), 1.0)
    err = (np.abs(new - ref) / scale).max()
    assert err <= 1e-9, f"{what}: difference {err:.3g} of the joint's largest torque"


def assert_rel(new, ref, tol=1e-9, what=""):
    new, ref = np.asarray(new), np.asarray(ref)
    assert new.shape == ref.shape
    np.testing.assert_array_equal(np.isfinite(new), np.isfinite(ref), err_msg=what)
    f = np.isfinite(ref)
    scale = np.maximum(np.abs(ref[f]), 1e-300)
    err = np.abs(new[f] - ref[f]) / np.where(ref[f] == 0, 1.0, scale)
    assert err.max(initial=0.0) <= tol, f"{what}: relative difference {err.max():.3g} > {tol}"


def assert_cond(new, ref, cond_max):
    """The same condition numbers: within 1e-9 relative up to cond 2000 (beyond that the
    reference's own eigvalsh error, about eps * cond^2 relative, dominates; past 1e6 both are
    rounding noise), and the same singular flags everywhere."""
    np.testing.assert_array_equal(new <= cond_max, ref <= cond_max)
    well = ref <= 2000.0
    assert well.sum() > 0.8 * len(ref)
    assert_rel(new[well], ref[well], 1e-9, "condition number")
    both_fin = np.isfinite(ref) & np.isfinite(new) & ~well & (ref < 1e6)
    rel = np.abs(new[both_fin] - ref[both_fin]) / ref[both_fin]
    assert np.all(rel <= 10 * EPS * ref[both_fin] ** 2 + 1e-9)


def test_capacity_matches_numpy(case):
    robot, q, _ = case
    ref, new = both(lambda: robot.capacity(q, check=False))
    assert ref.singular[:200].all() and ref.singular.sum() < 0.2 * N
    np.testing.assert_array_equal(new.singular, ref.singular)
    np.testing.assert_array_equal(new.gravity_ok, ref.gravity_ok)
    np.testing.assert_array_equal(new.limiting, ref.limiting)
    assert_rel(new.cap, ref.cap, 1e-9, "capacity")
    assert_cond(new.cond, ref.cond, robot.cond_max)
    assert_torque(new.tau_g, ref.tau_g, "tau_g")
    assert np.abs(new.T - ref.T).max() < 1e-12
    assert new.limiting.dtype == ref.limiting.dtype and new.singular.dtype == bool


def test_wrench_margin_matches_numpy(case):
    robot, q, _ = case
    rng = np.random.default_rng(5)
    W = rng.normal(size=(N, 6)) * [2e4, 2e4, 2e4, 2e3, 2e3, 2e3]
    for w in (W, W[0]):
        (m0, j0, c0), (m1, j1, c1) = both(lambda w=w: robot.wrench_margin(q, w, check=False))
        np.testing.assert_array_equal(j1, j0)
        assert_rel(m1, m0, 1e-9, "margin")
        assert_cond(c1, c0, robot.cond_max)
    # a zero wrench: infinite margin, no limiting joint, where not singular
    (m0, j0, _), (m1, j1, _) = both(lambda: robot.wrench_margin(q, np.zeros(6), check=False))
    np.testing.assert_array_equal(m1, m0)
    np.testing.assert_array_equal(j1, j0)


def test_fk_jacobian_gravity_match_numpy(case):
    robot, q, T = case
    kp, g = robot.kin, np.asarray(robot.gravity)
    (T0, J0, G0), (T1, J1, G1) = both(lambda: kin.fk_jacobian_gravity(kp, q, g))
    assert np.abs(T1 - T0).max() < 1e-12 and np.abs(J1 - J0).max() < 1e-12
    assert_torque(G1, G0, "gravity")
    r0, r1 = both(lambda: (robot.fk(q, check=False), robot.jacobian(q, check=False), robot.gravity_torque(q, True, False)))
    for a, b in zip(r0, r1, strict=True):
        assert np.abs(b - a).max() <= 1e-9 * max(1.0, np.abs(a).max())
    for upto in (6, 3):
        f0, f1 = both(lambda upto=upto: kin.joint_frames(kp, q, upto))
        for a, b in zip(f0, f1, strict=True):
            assert a.shape == b.shape and np.abs(b - a).max() < 1e-12
    with _jit.backend("numpy"):
        z, p, R = kin.joint_frames(kp, q)
    g0, g1 = both(lambda: kin.gravity_from_frames(kp, z, p, R, g))
    assert_torque(g1, g0, "gravity from frames")
    c0, c1 = both(lambda: kin.condition_number(J0, 0.7))
    assert_cond(c1, c0, robot.cond_max)


def test_ik_matches_numpy(case):
    robot, q, T = case
    for f in (lambda: _ik.ik_base(robot.kin, robot.opw, T), lambda: robot.ik_batch(T)):
        (q0, ok0), (q1, ok1) = both(f)
        # the same branches with the same angles, except at and next to a wrist singularity
        # (|q5| < 1e-4 rad): there q4 and q6 each are ill-conditioned (their sum is not), at
        # q5 = 0 they are not unique, and the flip label (sign of q5) is rounding noise, so
        # either side may list one solution fewer; FK(IK) below covers those too
        regular = (~ok0 | (np.abs(q0[..., 4]) > 1e-4)) & (~ok1 | (np.abs(q1[..., 4]) > 1e-4))
        assert regular[400:].mean() > 0.999
        np.testing.assert_array_equal(ok1[regular], ok0[regular])
        # (modulo 360 deg: an angle of exactly +-180 deg may come out as either)
        dq = (q1 - q0 + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(np.where((ok0 & regular)[..., None], dq, 0.0)).max() < 1e-9
        assert (ok1.sum() - ok0.sum()) <= 0.01 * ok0.sum()
    # the compiled IK on its own: FK(IK(x)) = x on every branch, the generating q among them
    with _jit.backend("numba"):
        Tb = robot.fk(q1.reshape(-1, 6), check=False).reshape(N, 8, 4, 4)
    err = np.where(ok1[..., None, None], np.abs(Tb - T[:, None]), 0.0).max()
    assert err < 1e-9
    d = np.abs((q1 - q[:, None] + np.pi) % (2 * np.pi) - np.pi).max(axis=-1)
    hit = np.where(ok1, d, np.inf).min(axis=1)
    assert np.all(hit[400:] < 1e-7)  # (q5 = 0 is a wrist singularity: q4, q6 not unique)
    assert ok1.sum(axis=1).mean() > 2.0  # several branches per pose, not only one


def test_threads_give_the_same_bits():
    """The thread-pool split and the one-thread run compute identical arrays."""
    from casp_twin.kernels import _jit_kernels as K

    robot = load_robot(KR800)
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper, size=(5000, 6))
    args = (robot.kin, q, robot.gravity, robot.counterbalance, robot.tau_min, robot.tau_max, robot.char_length, robot.cond_max)
    a = K.capacity(*args, par=False)
    b = K.capacity(*args, par=True)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


# --------------------------------------------------------------------------- backend rules


def test_small_batches_and_forced_numpy_skip_the_compiled_kernels():
    with _jit.backend("auto"):
        assert _jit.use(_jit.MIN_BATCH - 1) is None
        assert _jit.use(_jit.MIN_BATCH) is not None
    with _jit.backend("numpy"):
        assert _jit.use(10**6) is None
    with _jit.backend("numba"):
        assert _jit.use(1) is not None
    with pytest.raises(ValueError, match="kernel backend must be one of auto, numba, numpy"):
        _jit.set_mode("fortran")


def test_environment_variable(monkeypatch):
    old = _jit.mode()
    try:
        for value, want in (("numpy", "numpy"), (" NUMBA ", "numba"), ("", "auto"), ("bogus", "auto")):
            monkeypatch.setenv("CASP_TWIN_KERNELS", value)
            _jit._mode = None
            assert _jit.mode() == want
    finally:
        _jit.set_mode(old)


def test_numba_missing_falls_back_to_numpy(monkeypatch):
    robot = load_robot(KR800)
    q = np.random.default_rng(4).uniform(robot.lower, robot.upper, size=(2000, 6))
    with _jit.backend("numba"):
        want = robot.capacity(q, check=False)
    monkeypatch.setattr(_jit, "_kernels", False)  # as after a failed import
    assert not _jit.available()
    with _jit.backend("numba"):
        assert _jit.use(2000) is None
        got = robot.capacity(q, check=False)
    np.testing.assert_array_equal(got.limiting, want.limiting)
    assert_rel(got.cap, want.cap, 1e-9, "capacity")


def _in_worker(spec):
    robot = load_robot(spec)
    q = np.random.default_rng(6).uniform(robot.lower, robot.upper, size=(1000, 6))
    with _jit.backend("numba"):
        res = robot.capacity(q, check=False)
    return _jit.parallel(), res.cap


def test_forked_worker_runs_the_kernels_on_its_own_thread():
    robot = load_robot(KR800)
    q = np.random.default_rng(6).uniform(robot.lower, robot.upper, size=(1000, 6))
    with _jit.backend("numba"):
        want = robot.capacity(q, check=False).cap  # the parent's thread pool exists before the fork
    assert _jit.parallel()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as ex:
        par, cap = ex.submit(_in_worker, KR800).result(timeout=120)
    assert par is False
    np.testing.assert_array_equal(cap, want)


def test_no_writable_cache_compiles_without_cache(monkeypatch):
    """numba raises RuntimeError at decoration when it finds no cache directory; the kernels
    then compile without a disk cache instead of failing the import."""
    from casp_twin.kernels import _jit_kernels as K

    calls = []
    real = K.njit

    def fake_njit(**kw):
        calls.append(kw["cache"])
        if kw["cache"]:
            raise RuntimeError("cannot cache function 'f': no locator available for file")
        return real(**kw)

    monkeypatch.setattr(K, "njit", fake_njit)

    @K._jit()
    def f(x):
        return 1.0 / x

    assert calls == [True, False]
    assert f(0.0) == np.inf  # IEEE division as numpy (error_model="numpy")


def test_slice_component_kernel_matches_numpy(case):
    """slices._component_capacity (one component or one wrench direction) on both backends."""
    from casp_twin.forcemap.slices import _component_capacity

    robot, q, _ = case
    for k in (2, 9, np.array([0.3, -0.2, 0.9, 0.0, 0.1, 0.0])):
        (c0, l0, z0, d0), (c1, l1, z1, d1) = both(lambda k=k: _component_capacity(robot, q, k))
        np.testing.assert_array_equal(l1, l0)
        assert_rel(c1, c0, 1e-9, "component capacity")
        assert np.abs(z1 - z0).max() < 1e-12 and np.abs(d1 - d0).max() < 1e-12
    # and bit for bit the full capacity's component on the compiled side
    with _jit.backend("numba"):
        full = robot.capacity(q, check=False)
        c, lim, _, _ = _component_capacity(robot, q, 8)
    keep = ~full.singular
    np.testing.assert_array_equal(c[keep], full.cap[keep, 8])
    np.testing.assert_array_equal(lim[keep], full.limiting[keep, 8])


def test_extreme_eigenvalues_both_solvers():
    """The in-kernel eigen solver (Laguerre on the tridiagonal form, and the QL method it
    falls back to) against LAPACK on random and clustered spectra of 6x6 J J^T."""
    from casp_twin.kernels import _jit_kernels as K

    rng = np.random.default_rng(9)
    spectra = [rng.uniform(0, 1, 6) * 10.0 ** rng.uniform(-6, 2) for _ in range(300)]
    spectra += [[1, 1, 2, 3, 4, 5], [1, 2, 3, 4, 5, 5], [1e-6, 1e-6, 1, 1, 1, 1], [1.0] * 6,
                [1e-12, 1, 1, 1, 2, 2], [0, 0, 1, 2, 3, 4], [3, 3, 3, 1e-3, 1e-3, 1e-3], [0.0] * 6]
    d, e = np.empty(6), np.empty(6)
    for ev in spectra:
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        J = Q @ np.diag(np.sqrt(ev))
        A = J @ J.T
        ref = np.linalg.eigvalsh(A)
        for laguerre in (True, False):
            lo, hi = K._eig_extremes(A.copy(), d, e, laguerre)
            scale = max(ref[-1], 1e-300)
            assert abs(lo - ref[0]) <= 1e-14 * scale and abs(hi - ref[-1]) <= 1e-14 * scale, (ev, laguerre)


def _tilted_urdf(path):
    """A 6R chain with skew joint axes and rotated origins (no OPW structure): the general
    Rodrigues path of the compiled frames, which the bundled KUKA URDFs never take."""
    rng = np.random.default_rng(11)
    links = ['<link name="base"/>']
    joints = []
    for j in range(6):
        ax = rng.normal(size=3)
        xyz = rng.uniform(-0.4, 0.4, 3) + [0, 0, 0.3]
        rpy = rng.uniform(-1, 1, 3)
        com = rng.uniform(-0.2, 0.2, 3)
        links.append(
            f'<link name="l{j}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/><mass value="{20 + 10 * j}"/>'
            '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
        )
        parent = "base" if j == 0 else f"l{j - 1}"
        joints.append(
            f'<joint name="j{j}" type="revolute"><parent link="{parent}"/><child link="l{j}"/>'
            f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/>'
            f'<axis xyz="{ax[0]} {ax[1]} {ax[2]}"/><limit lower="-3" upper="3" effort="{5000 - 600 * j}" velocity="1"/></joint>'
        )
    path.write_text('<robot name="tilted">' + "".join(links) + "".join(joints) + "</robot>")
    return path


def test_skew_axes_and_rotated_origins(tmp_path):
    robot = load_robot(_tilted_urdf(tmp_path / "tilted.urdf"), tcp=(0.05, 0.1, 0.2))
    assert all(a is None for a in robot.kin.aligned) and not any(robot.kin.r0_identity)
    q = np.random.default_rng(12).uniform(robot.lower, robot.upper, size=(3000, 6))
    (T0, J0, G0), (T1, J1, G1) = both(lambda: kin.fk_jacobian_gravity(robot.kin, q, np.asarray(robot.gravity)))
    assert np.abs(T1 - T0).max() < 1e-12 and np.abs(J1 - J0).max() < 1e-12
    assert_torque(G1, G0)
    ref, new = both(lambda: robot.capacity(q, check=False))
    np.testing.assert_array_equal(new.limiting, ref.limiting)
    np.testing.assert_array_equal(new.singular, ref.singular)
    assert_rel(new.cap, ref.cap, 1e-9, "capacity")
    assert_cond(new.cond, ref.cond, robot.cond_max)
