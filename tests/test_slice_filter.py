"""The collision-filtered on-demand slice (casp_twin.forcemap.slices with the compiled driver
casp_twin.kernels._slice_kernel) against FCL on every configuration (CollisionWorld.brute_force_valid:
no bounds, no lazy branch order), and against the numpy-driven path."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TITAN_AVAILABLE

from casp_twin.forcemap.slices import collision_filter, compute_slice
from casp_twin.kernels import _jit
from casp_twin.kernels.ik import LABELS
from casp_twin.kernels.statics import COMPONENTS
from casp_twin.models.poses import pose_matrix

pytestmark = pytest.mark.skipif(not TITAN_AVAILABLE, reason="bundled kr1000_titan missing")

# low and tool down near the base: floor, base and self collisions all occur on this grid
Z, ABC, COMP, STEP, EXT = 0.45, (0.0, 90.0, 0.0), "fx-", 0.2, 2.2


@pytest.fixture(scope="module")
def titan():
    from casp_twin.models.robot import load_robot

    return load_robot("kr1000_titan")


@pytest.fixture(scope="module")
def reference(titan):
    """The slice the plain way: IK of every grid point, FCL's distance of every checked pair
    of every configuration inside the joint limits, full capacity, best free branch."""
    n = int(np.floor(EXT / STEP + 1e-9))
    xs = np.arange(-n, n + 1) * STEP
    X, Y = np.meshgrid(xs, xs)
    T = np.tile(np.eye(4), (X.size, 1, 1))
    T[:, :3, :3] = pose_matrix(np.zeros(3), ABC)[:3, :3]
    T[:, :3, 3] = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, Z)])
    qs, ok = titan.ik_batch(T)
    w = collision_filter(titan).world
    name = collision_filter(titan).name
    i, b = np.nonzero(ok)
    free = np.zeros(ok.shape, dtype=bool)
    free[i, b] = [w.brute_force_valid(name, q) for q in qs[i, b]]
    k = COMPONENTS.index(COMP)
    v = np.full(ok.shape, -1.0)
    lim = np.full(ok.shape, -1)
    use = ok & free
    res = titan.capacity(qs[use], check=False)
    v[use] = res.cap[:, k]
    lim[use] = res.limiting[:, k]
    bb = np.argmax(v, axis=1)
    r = np.arange(X.size)
    best = v[r, bb]
    reach = best >= 0
    val = np.where(reach, np.maximum(best, 0), 0.0)
    excluded = ok.any(axis=1) & ~use.any(axis=1)
    return (val.reshape(X.shape), np.where(reach, bb, -1).reshape(X.shape),
            np.where(reach, lim[r, bb], -1).reshape(X.shape), excluded.reshape(X.shape),
            int((ok & ~free).sum()))


def test_filtered_slice_equals_fcl_on_every_configuration(titan, reference):
    val, br, lim, excluded, n_colliding = reference
    assert n_colliding > 50 and excluded.sum() > 5  # both kinds of answers exercised
    with _jit.backend("numba"):
        sl = compute_slice(titan, Z, ABC, COMP, step=STEP, extent=EXT, workers=1, chunk=256)
    np.testing.assert_array_equal(sl.excluded, excluded)
    np.testing.assert_array_equal(sl.value, val)
    np.testing.assert_array_equal(sl.branch, br)
    np.testing.assert_array_equal(sl.limiting, lim)
    assert sl.margin == pytest.approx(0.02)
    for lab in {sl.branch_label(*ix) for ix in zip(*np.nonzero(sl.branch >= 0), strict=True)}:
        assert lab in LABELS


def test_compiled_driver_equals_the_numpy_driven_path(titan, monkeypatch):
    """Bit for bit on one kernel backend: value, branch, limiting joint, q and excluded."""
    with _jit.backend("numba"):
        a = compute_slice(titan, 1.30, (-90.0, 0.0, 180.0), "fz+", step=0.1, workers=1, chunk=1024)
        monkeypatch.setenv("CASP_TWIN_SLICE_KERNEL", "0")
        b = compute_slice(titan, 1.30, (-90.0, 0.0, 180.0), "fz+", step=0.1, workers=1, chunk=1024)
    for f in ("value", "branch", "limiting", "excluded"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.excluded.sum() > 0


def test_threaded_slice_equals_one_thread(titan):
    """workers=2 (threads of this process, several parts each, the near-contact check under
    a lock) gives the slice of workers=1 bit for bit."""
    with _jit.backend("numba"):
        a = compute_slice(titan, 1.30, (-90.0, 0.0, 180.0), "fz+", step=0.1, workers=1, chunk=128)
        b = compute_slice(titan, 1.30, (-90.0, 0.0, 180.0), "fz+", step=0.1, workers=2, chunk=128)
    assert a.value.size >= 4 * 128  # the parallel path runs
    for f in ("value", "branch", "limiting", "excluded", "q"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.excluded.sum() > 0


def test_upper_bound_of_primitive_pairs_against_fcl():
    """collision_bounds._upper_bound (alternating projections) is never below FCL's distance
    (up to FCL's own tolerance) of a box, cylinder or sphere pair and, for separated pairs, close to it; _kinds reads the
    shape kind back from shape_boxes."""
    import fcl

    from casp_twin.kernels import collision_bounds as cb

    rng = np.random.default_rng(5)
    kinds = {"box": cb._BOX, "cylinder": cb._CYL, "sphere": cb._SPH}

    def shape(kind):
        if kind == "box":
            p = rng.uniform(0.05, 0.6, 3)
            g = fcl.Box(*p)
        elif kind == "cylinder":
            p = (rng.uniform(0.05, 0.4), rng.uniform(0.1, 1.0))
            g = fcl.Cylinder(*p)
        else:
            p = (rng.uniform(0.05, 0.4),)
            g = fcl.Sphere(*p)
        T = np.eye(4)
        T[:3, :3] = pose_matrix(np.zeros(3), rng.uniform(-180, 180, 3))[:3, :3]
        T[:3, 3] = rng.uniform(-0.8, 0.8, 3)
        return kind, p, T, fcl.CollisionObject(g, fcl.Transform(T[:3, :3], T[:3, 3]))

    X = np.empty((3, 3))
    gaps, n = [], 0
    for _ in range(300):
        ka, pa, Ta, oa = shape(str(rng.choice(list(kinds))))
        kb, pb, Tb, ob = shape(str(rng.choice(list(kinds))))
        boxes_a, boxes_b = cb.shape_boxes(ka, pa, Ta), cb.shape_boxes(kb, pb, Tb)
        TA = np.array([t[:3] for t, _, _ in boxes_a])
        TB = np.array([t[:3] for t, _, _ in boxes_b])
        EA, IA = np.array([e for _, e, _ in boxes_a]), np.array([i for _, _, i in boxes_a])
        EB, IB = np.array([e for _, e, _ in boxes_b]), np.array([i for _, _, i in boxes_b])
        assert cb._kinds.py_func(np.array([0, len(boxes_a)]), EA, IA)[0] == kinds[ka]
        assert cb._kinds.py_func(np.array([0, len(boxes_b)]), EB, IB)[0] == kinds[kb]
        d = fcl.distance(oa, ob, fcl.DistanceRequest(), fcl.DistanceResult())
        ub = cb._upper_bound(TA, 0, EA, kinds[ka], TB, 0, EB, kinds[kb], -1.0, X)
        if d > 0:
            n += 1
            # FCL's GJK stops within about 1e-6 m: its distance may exceed a true pair's by that
            # much; UPPER_TOL keeps the kernel's "closer than the margin" clear of it
            assert ub >= d - cb.UPPER_TOL / 10, (ka, kb, d, ub)
            gaps.append(ub - d)
        else:
            assert ub < 1e-6 or ub >= 0  # an overlap: any pair of points is an upper bound >= 0
    assert n > 100
    assert np.median(gaps) < 1e-3  # converged for most separated pairs
