"""Every URDF in ../shared/robots, loaded as it is from there: kernels vs PyBullet.

A user's clone has no ../shared, so these tests skip there; the copies in urdf/ (which the
rest of the suite uses) must stay byte-identical to the shared originals.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from casp_twin.engines.twin import Twin
from casp_twin.models.robot import load_robot

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared" / "robots"
URDFS = sorted(SHARED.glob("*/*.urdf")) if SHARED.is_dir() else []

pytestmark = pytest.mark.skipif(not URDFS, reason="../shared/robots is not beside this clone")


@pytest.mark.parametrize("urdf", URDFS, ids=[p.stem for p in URDFS])
def test_kernels_match_pybullet_on_shared_urdf(urdf):
    robot = load_robot(urdf)
    rng = np.random.default_rng(7)
    Q = rng.uniform(robot.lower, robot.upper, size=(30, 6))
    T, J, g = robot.fk(Q), robot.jacobian(Q), robot.gravity_torque(Q)
    with Twin() as tw:
        tw.add_robot(robot, name="r")
        for i, q in enumerate(Q):
            np.testing.assert_allclose(tw.tcp_pose("r", q), T[i], atol=1e-9)
            np.testing.assert_allclose(tw.jacobian("r", q), J[i], atol=1e-9)
            gp = tw.gravity_torque("r", q)
            np.testing.assert_allclose(gp, g[i], atol=1e-8 * max(1.0, np.abs(gp).max()))
    # and the analytic IK inverts it on every branch
    sols = robot.ik(T[0])
    assert any(np.abs(q - Q[0]).max() < 1e-7 for q, _ in sols)


@pytest.mark.parametrize("urdf", URDFS, ids=[p.stem for p in URDFS])
def test_bundled_copy_is_identical(urdf):
    copy = REPO / "urdf" / urdf.parent.name
    for f in sorted(urdf.parent.rglob("*")):
        if f.is_file() and f.name != "README.md":
            mine = copy / f.relative_to(urdf.parent)
            assert mine.is_file(), mine
            assert hashlib.sha256(mine.read_bytes()).digest() == hashlib.sha256(f.read_bytes()).digest(), mine
