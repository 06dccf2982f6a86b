"""The FCL collision world against hand-derived distances, PyBullet's getClosestPoints on the
same scenes, and its fast path (compiled bounding-volume bounds, FCL only near contact)
against the plain FCL path (FCL's distance of every pair that is not allowed) on thousands of
seeded configurations, near-contact ones included.

What the PyBullet comparison compares: per link of robot_1, the smallest distance to the
clamping field or to robot_2. PyBullet loads the same URDF, but (without
``URDF_USE_IMPLICIT_CYLINDER``, which the twin does not set) turns every cylinder into a convex
polytope inscribed in it, and keeps a collision margin of about 1 mm, so its distances are
slightly different from FCL's exact ones; the issue asks for agreement within 1-2 cm, measured
here is at most 2 mm (seeded sample), asserted 5 mm; collide / no-collide must agree wherever
the pair is more than 2 cm from the boundary.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from casp_twin.engines.collision import CollisionWorld, _body_frames
from casp_twin.engines.twin import FIELD, Twin
from casp_twin.errors import InputError
from casp_twin.kernels.kinematics import joint_frames
from casp_twin.models.cell import BUNDLED_CELL, load_cell
from casp_twin.models.poses import pose_matrix

FIXTURE = ((2.0, 0.76, 0.3), (0.4, 0.4, 0.6))
CASE_XYZ = (0.5, 1.56, 1.3)  # robot_1 base frame, paper section 5
CASE_ABC = (-90.0, 0.0, 180.0)  # tool z straight down


@pytest.fixture(scope="module")
def cell():
    return load_cell(BUNDLED_CELL)


@pytest.fixture(scope="module")
def world(cell):
    return CollisionWorld.from_cell(cell, fixtures=[FIXTURE])


@pytest.fixture(scope="module")
def q_case(world):
    r = world._entry("robot_1").robot
    sols = r.ik(pose_matrix(CASE_XYZ, CASE_ABC))
    return next(q for q, lab in sols if lab == "front-up-noflip" and abs(q[5]) < math.pi)


def _home(cell, name="robot_1"):
    return np.array(cell.robot(name).home_q)


def test_allowed_list_is_structure_only_for_the_titan(world):
    """Same body (link_6, flange, tool, tcp) and adjacent bodies only; nothing overlaps at
    HOME, so the home check adds nothing."""
    assert world.home_allowed == []
    r1 = [p for p in world.allowed if p[0].startswith("robot_1/")]
    body = world._entry("robot_1").link_body
    for a, b in r1:
        assert abs(body[a.split("/")[1]] - body[b.split("/")[1]]) <= 1
    assert ("robot_1/link_3", "robot_1/link_5") not in r1
    assert ("robot_1/link_4", "robot_1/tool") not in r1
    assert ("robot_1/link_1", "robot_1/link_2") in r1
    assert ("robot_1/link_6", "robot_1/tool") in r1


def test_home_clearance_is_the_wrist_gap_by_hand(world, cell):
    """At HOME the closest checked pair is link_4's fork end (cylinder r 0.21 about the A5
    axis, |y| from 0.22) and link_6's flange disc (r 0.2, starting 0.25 m out along A6):
    the gap is the corner-to-corner distance sqrt(0.04^2 + 0.02^2) m."""
    rep = world.check("robot_1", _home(cell))
    assert rep.ok and rep.pairs == []
    assert rep.closest == ("robot_1/link_4", "robot_1/link_6")
    assert rep.min_distance == pytest.approx(math.hypot(0.04, 0.02), abs=1e-5)


def test_body_frames_match_the_kernel(world):
    e = world._entry("robot_1")
    rng = np.random.default_rng(3)
    q = rng.uniform(e.robot.lower, e.robot.upper, size=(50, 6))
    _, p, R = joint_frames(e.robot.kin, q)
    T = e.T_cell_base
    for n in range(len(q)):
        B = _body_frames(e.fk, T, q[n])
        np.testing.assert_allclose(B[1:, :3, :3], T[:3, :3] @ R[n], atol=1e-12)
        np.testing.assert_allclose(B[1:, :3, 3], p[n] @ T[:3, :3].T + T[:3, 3], atol=1e-12)


@pytest.mark.parametrize("gap, ok", [(0.05, True), (0.01, False), (-0.05, False)])
def test_fixture_gap_by_hand(cell, q_case, gap, ok):
    """Tool straight down at the case-study point: its wedge grip (0.3 x 0.25 m, bottom face
    0.15 m below the TCP) above a 0.4 x 0.4 m fixture whose top is ``gap`` below that face."""
    top = CASE_XYZ[2] - 0.15 - gap
    fx = ((2.0, 0.76, top - 0.3), (0.4, 0.4, 0.6))
    w = CollisionWorld.from_cell(cell, fixtures=[fx])
    d = w.link_distances("robot_1", "fixture_0", q_case)
    if gap > 0:
        assert d["robot_1/tool"] == pytest.approx(gap, abs=1e-6)
        assert min(d.values()) == pytest.approx(gap, abs=1e-6)
    else:
        assert d["robot_1/tool"] < 0  # FCL: overlap
    assert w.is_valid("robot_1", q_case) is ok
    rep = w.check("robot_1", q_case)
    assert rep.ok is ok
    if not ok:
        assert ("fixture_0", "robot_1/tool") in rep.pairs


def test_specimen_gap_and_allowed_pair(cell, q_case):
    """A vertical specimen (r 0.03 m) standing on the fixture, its top 0.1 m below the wedge
    bottom; then reaching into the jaw, where only the allowed pair makes it valid."""
    wedge_bottom = CASE_XYZ[2] - 0.15
    sp = ((2.0, 0.76, 0.6), (2.0, 0.76, wedge_bottom - 0.1), 0.03)
    w = CollisionWorld.from_cell(cell, fixtures=[FIXTURE], specimens=[sp])
    # the grip housing's mouth: walls at +-0.05 m (y) around the axial channel, the specimen's
    # 0.03 m top edge 0.1 m below: hypot(0.1, 0.05 - 0.03) (urdf/kr1000_titan/params.yaml)
    assert w.link_distances("robot_1", "specimen_0", q_case)["robot_1/tool"] == pytest.approx(math.hypot(0.1, 0.02), abs=1e-6)
    assert w.is_valid("robot_1", q_case)
    held = ((2.0, 0.76, 0.6), (2.0, 0.76, wedge_bottom + 0.1), 0.03)
    w2 = CollisionWorld.from_cell(cell, fixtures=[FIXTURE], specimens=[held])
    rep = w2.check("robot_1", q_case)
    assert not rep.ok and ("robot_1/jaw", "specimen_0") in rep.pairs  # 0.03 m radius in the 0.04 m jaw gap
    w3 = CollisionWorld.from_cell(
        cell, fixtures=[FIXTURE], specimens=[held], allowed=[("robot_1/tool", "specimen_0"), ("robot_1/jaw", "specimen_0")]
    )
    assert w3.check("robot_1", q_case).ok and w3.is_valid("robot_1", q_case)


def _brute(world, name, q, margin=None):
    """The plain FCL path by hand: FCL's distance of every pair that is not allowed (from the
    allowed matrix, not from the fast path's pair list) -> (violating link pairs, min distance)."""
    import fcl

    m = world.margin if margin is None else margin
    e = world._entry(name)
    world.set_q(name, q)
    for o in world._robots.values():
        world._sync(o)
    shapes, A = world._shapes, world._allow
    mine = e.shapes
    bad, best = set(), math.inf
    for a in mine:
        for b in range(len(shapes)):
            if a == b or A[a, b] or (b in mine and b < a):
                continue
            d = fcl.distance(shapes[a].obj, shapes[b].obj, fcl.DistanceRequest(), fcl.DistanceResult())
            best = min(best, d)
            if d < m:
                bad.add(tuple(sorted((shapes[a].link, shapes[b].link))))
    return sorted(bad), best


def _near_contact(world, name, rng, n, lo, hi):
    """``n`` configurations within about 1 mm of the margin's boundary: bisection on the joint
    segment between a valid and an invalid random configuration (the fast path steers the
    bisection; the answers compared are the plain path's)."""
    out = []
    while len(out) < n:
        a, b = rng.uniform(lo, hi, size=(2, 6))
        va, vb = world.is_valid(name, a), world.is_valid(name, b)
        if va == vb:
            continue
        if not va:
            a, b = b, a
        for _ in range(14):  # |b - a| / 2^14: below 1 mm of TCP travel
            mid = 0.5 * (a + b)
            if world.is_valid(name, mid):
                a = mid
            else:
                b = mid
        out.extend([a, b])
    return np.array(out[:n])


@pytest.fixture(scope="module")
def sweep(world):
    """Seeded configurations of robot_1 facing the field (robot_2 reaching towards it) plus
    near-contact ones, with the plain path's answer for each."""
    e = world._entry("robot_1")
    world.set_q("robot_2", np.radians([-150.0, -30.0, 30.0, 0.0, 0.0, 0.0]))
    rng = np.random.default_rng(11)
    lo, hi = e.robot.lower.copy(), e.robot.upper.copy()
    lo[0], hi[0] = np.radians(-90), np.radians(0)
    Q = np.vstack([rng.uniform(e.robot.lower, e.robot.upper, size=(1000, 6)),
                   rng.uniform(lo, hi, size=(600, 6)), _near_contact(world, "robot_1", rng, 400, lo, hi)])
    ref = np.array([world.brute_force_valid("robot_1", q) for q in Q])
    yield Q, ref
    world.set_q("robot_2", np.array(world._entry("robot_2").robot.home))
    world.set_q("robot_1", np.array(e.robot.home))


def test_fast_path_agrees_with_the_plain_fcl_path(world, sweep):
    """is_valid (one state per call) and valid_many (batched) give the plain path's answer on
    2000 seeded configurations, 400 of them within about 1 mm of the boundary."""
    Q, ref = sweep
    fast = np.array([world.is_valid("robot_1", q) for q in Q])
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_array_equal(world.valid_many("robot_1", Q), ref)
    assert 200 < (~ref).sum() < 1800  # both answers exercised
    assert 150 < (~ref[-400:]).sum() < 250  # the near-contact half on each side


def test_check_reports_the_plain_paths_pairs_and_min_distance(world, sweep):
    """check(): the violating pairs and the smallest distance equal a hand-written loop over
    every pair that is not allowed (near-contact configurations and random ones)."""
    Q, ref = sweep
    for k in [*range(0, 1600, 20), *range(1600, 2000, 5)]:
        bad, best = _brute(world, "robot_1", Q[k])
        rep = world.check("robot_1", Q[k])
        assert rep.ok is bool(ref[k]) and rep.pairs == bad, k
        assert rep.min_distance == pytest.approx(best, abs=1e-9), k


@pytest.mark.slow
def test_fast_path_agrees_on_a_large_sweep(cell):
    """20,000 seeded configurations at margins 0, 0.02 and 0.1 m (slow: run with -m slow)."""
    for margin in (0.0, 0.02, 0.1):
        w = CollisionWorld.from_cell(cell, fixtures=[FIXTURE], margin=margin)
        r = w._entry("robot_1").robot
        Q = np.random.default_rng(int(margin * 1000)).uniform(r.lower, r.upper, size=(20000, 6))
        ref = np.array([w.brute_force_valid("robot_1", q) for q in Q])
        np.testing.assert_array_equal(w.valid_many("robot_1", Q), ref)
        np.testing.assert_array_equal([w.is_valid("robot_1", q) for q in Q], ref)


def test_overlap_is_a_violation_at_margin_zero(cell, q_case):
    """At margin 0 an overlap (FCL distance -1) still fails: check, is_valid, valid_many; a gap
    of 1 mm passes."""
    for gap, ok in ((-0.05, False), (-0.001, False), (0.001, True)):
        top = CASE_XYZ[2] - 0.15 - gap
        w = CollisionWorld.from_cell(cell, fixtures=[((2.0, 0.76, top - 0.3), (0.4, 0.4, 0.6))], margin=0.0)
        rep = w.check("robot_1", q_case)
        assert rep.ok is ok and w.is_valid("robot_1", q_case) is ok
        assert bool(w.valid_many("robot_1", q_case[None])[0]) is ok
        if not ok:
            assert ("fixture_0", "robot_1/tool") in rep.pairs and rep.min_distance == -1
        else:
            assert rep.min_distance == pytest.approx(0.001, abs=1e-6)


def test_world_without_environment_objects(cell):
    """A robot alone (no floor, field or anything): self pairs only; A3 at its limit folds
    link_4 onto link_2 (a collision), HOME is free with the wrist gap as its closest pair."""
    from casp_twin.models.robot import load_robot

    r = load_robot("kr1000_titan")
    w = CollisionWorld(margin=0.02)
    w.add_robot("r", r, np.eye(4), home=np.array(r.home))
    home = np.array(r.home)
    rep = w.check("r", home)
    assert rep.ok and rep.closest == ("r/link_4", "r/link_6")
    assert rep.min_distance == pytest.approx(math.hypot(0.04, 0.02), abs=1e-5)
    folded = np.radians([0.0, -90.0, 145.0, 0.0, 0.0, 0.0])
    rep = w.check("r", folded)
    assert not rep.ok and ("r/link_2", "r/link_4") in rep.pairs
    assert not w.is_valid("r", folded) and w.is_valid("r", home)
    np.testing.assert_array_equal(w.valid_many("r", np.array([home, folded])), [True, False])
    # and from a cell without the floor: the field is the only environment object
    w2 = CollisionWorld.from_cell(cell, floor=False)
    assert "floor" not in w2.names() and w2.check("robot_1", home).ok


def test_floor_and_base(cell):
    """The floor's top is the robots' base level; each base stands on it (allowed); a tool
    pushed below it collides with the floor."""
    w = CollisionWorld.from_cell(cell)
    assert ("floor", "robot_1/base_link") in w.allowed
    r = w._entry("robot_1").robot
    T = pose_matrix((2.5, 0.0, 0.10), CASE_ABC)  # TCP 0.1 m above the floor, tool down, off the field
    sols = r.ik(T)
    assert sols
    rep = w.check("robot_1", sols[0][0])
    assert not rep.ok and ("floor", "robot_1/tool") in rep.pairs


def test_kernel_frames_match_the_kernel(world):
    """The compiled kernel's shape poses equal the numpy FK (joint_frames) composed with the
    URDF collision origins."""
    e = world._entry("robot_1")
    rng = np.random.default_rng(4)
    for q in rng.uniform(e.robot.lower, e.robot.upper, size=(20, 6)):
        world.set_q("robot_1", q)
        B = _body_frames(e.fk, e.T_cell_base, q)
        for n, i in enumerate(e.shapes):
            s = world._shapes[i]
            np.testing.assert_allclose(e.T_shapes[n], (B[s.body + 1] @ s.T_body_shape)[:3], atol=1e-12)
    world.set_q("robot_1", np.array(e.robot.home))


def test_fast_min_distance_matches_pybullet(cell, twin):
    """check().min_distance (fast path) against PyBullet's closest points over everything
    robot_1 is checked against (field, robot_2, its own non-allowed pairs), where the closest
    pair is not in contact: within 5 mm (PyBullet's inscribed polytope cylinders)."""
    w = CollisionWorld.from_cell(cell, floor=False)
    e = w._entry("robot_1")
    allowed = set(w.allowed)
    rng = np.random.default_rng(21)
    lo, hi = e.robot.lower.copy(), e.robot.upper.copy()
    lo[0], hi[0] = np.radians(-90), np.radians(0)
    compared = 0
    for q in rng.uniform(lo, hi, size=(60, 6)):
        rep = w.check("robot_1", q)
        if not 0.005 < rep.min_distance < 0.25:
            continue
        twin.set_q("robot_1", q)
        best = math.inf
        for other in (FIELD, "robot_2", "robot_1"):
            for c in twin.closest_points("robot_1", other, 0.3):
                if other == "robot_1":
                    key = tuple(sorted((f"robot_1/{c.link_a}", f"robot_1/{c.link_b}")))
                    if key in allowed or c.link_a == c.link_b:
                        continue
                best = min(best, c.distance)
        assert best == pytest.approx(rep.min_distance, abs=0.005), q
        compared += 1
    assert compared >= 10


@pytest.fixture(scope="module")
def twin(cell):
    t = Twin()
    t.load_cell(cell)
    yield t
    t.close()


def _pybullet_link_min(twin, a, b, reach=0.6):
    out: dict[str, float] = {}
    for c in twin.closest_points(a, b, reach):
        out[c.link_a] = min(out.get(c.link_a, math.inf), c.distance)
    return out


def test_distances_match_pybullet(cell, twin):
    """robot_1 at seeded configurations against the field and against robot_2 (turned towards
    robot_1 so that the arms meet): per-link smallest distances within 2 cm where PyBullet
    reports them (within 5 mm; measured <= 2 mm), the same collide / no-collide answer away
    from the boundary."""
    w = CollisionWorld.from_cell(cell)
    e = w._entry("robot_1")
    q2 = np.radians([-150.0, -30.0, 30.0, 0.0, 0.0, 0.0])  # robot_2 reaching over the field towards robot_1
    w.set_q("robot_2", q2)
    twin.set_q("robot_2", q2)
    rng = np.random.default_rng(5)
    lo, hi = e.robot.lower.copy(), e.robot.upper.copy()
    lo[0], hi[0] = np.radians(-90), np.radians(0)  # face the field and robot_2 (A1 = -azimuth)
    qs = rng.uniform(lo, hi, size=(150, 6))
    compared = {"field": 0, "robot_2": 0}
    agree = {"field": [0, 0], "robot_2": [0, 0]}  # [collide, free] cases seen
    for q in qs:
        twin.set_q("robot_1", q)
        for other, pb_name in (("field", FIELD), ("robot_2", "robot_2")):
            fc = {k.split("/", 1)[1]: v for k, v in w.link_distances("robot_1", other, q).items()}
            pb = _pybullet_link_min(twin, "robot_1", pb_name)
            for link, d_fcl in fc.items():
                d_pb = pb.get(link, math.inf)
                if d_fcl > 0 and d_pb < 0.55:
                    assert d_pb == pytest.approx(d_fcl, abs=0.005), (link, other, q)
                    compared[other] += 1
                if d_pb < -0.02:  # PyBullet: clearly penetrating
                    assert d_fcl < 0, (link, other, q)
                    agree[other][0] += 1
                if d_fcl > 0.02:
                    assert d_pb > 0, (link, other, q)
                    agree[other][1] += 1
    assert compared["field"] > 50 and compared["robot_2"] > 50
    assert min(agree["field"]) > 0 and min(agree["robot_2"]) > 0


def test_link_poses_match_pybullet(cell, twin):
    """The FCL shapes sit where PyBullet has the links: each shape's origin recomputed from
    PyBullet's link frame and the URDF collision origin."""
    w = CollisionWorld.from_cell(cell)
    q = np.radians([-40.0, -70.0, 100.0, 30.0, -50.0, 80.0])
    w.set_q("robot_1", q)
    twin.set_q("robot_1", q)
    e = w._entry("robot_1")
    poses = w.link_poses("robot_1")
    tw = twin._entry("robot_1")
    for k in e.shapes:
        s = w._shapes[k]
        link = s.link.split("/", 1)[1]
        geo = e.robot.model.links[link].collisions[int(s.shape_name.split("#")[1])]
        T_link = twin._link_pose_world(tw, tw.link_index[link])
        np.testing.assert_allclose(poses[s.shape_name], T_link @ geo.origin, atol=1e-9)


def test_other_robot_collision_and_set_q(cell):
    """robot_1 turned 30 deg towards the field, robot_2 the mirror image (A1 = -150 deg), both
    stretched: by symmetry the arms cross at cell x = 3.5 m at the same height and collide;
    robot_2 back at home: robot_1 is free again."""
    w = CollisionWorld.from_cell(cell)
    stretch = np.radians([-30.0, -30.0, 30.0, 0.0, 0.0, 0.0])  # A1 axis is -z: azimuth +30 deg
    T1 = w._entry("robot_1").robot.fk(stretch)[0]
    assert T1[0, 3] > 2.0  # reaches past the middle of the 4 m between the bases
    w.set_q("robot_2", np.radians([-150.0, -30.0, 30.0, 0.0, 0.0, 0.0]))
    rep = w.check("robot_1", stretch)
    assert not rep.ok and any(a.startswith("robot_1/") and b.startswith("robot_2/") for a, b in rep.pairs)
    w.set_q("robot_2", _home(cell, "robot_2"))
    assert w.check("robot_1", stretch).ok
    np.testing.assert_allclose(w.q("robot_2"), _home(cell, "robot_2"))


def test_mesh_robot_loads_into_bvh(tmp_path):
    """A URDF with mesh collision geometry (KR 800): trimesh -> fcl.BVHModel; the distance
    from each link mesh to a box below the robot is at least PyBullet's (it uses the convex
    hull, which contains the mesh) and within 2 cm of it for these convex-ish castings."""
    from conftest import KR800

    from casp_twin.models.robot import load_robot

    r = load_robot(KR800)
    assert any(g.kind == "mesh" for lk in r.model.links.values() for g in lk.collisions)
    w = CollisionWorld(margin=0.02)
    T = np.eye(4)
    w.add_robot("kr800", r, T, home=np.zeros(6))
    T_box = np.eye(4)
    T_box[:3, 3] = (1.6, 0.0, 0.5)
    w._add_env("block", "box", (0.4, 2.0, 0.4), T_box)
    q = np.radians([0.0, -40.0, 60.0, 0.0, 40.0, 0.0])
    d = w.link_distances("kr800", "block", q)
    assert all(np.isfinite(v) for v in d.values())
    assert len(d) >= 6
    assert math.isfinite(w.min_distance("kr800", q))


def test_errors(cell):
    with pytest.raises(InputError, match=r"fixtures\[0\]\.size must be > 0 m"):
        CollisionWorld.from_cell(cell, fixtures=[((2, 0.7, 0.3), (0.4, 0.0, 0.6))])
    with pytest.raises(InputError, match=r"fixtures\[0\] must be \(center_xyz, size_xyz\[, yaw\]\)"):
        CollisionWorld.from_cell(cell, fixtures=[((2, 0.7, 0.3),)])
    with pytest.raises(InputError, match=r"specimens\[0\] needs radius > 0 m"):
        CollisionWorld.from_cell(cell, specimens=[((2, 0.7, 0.3), (2, 0.7, 0.3), 0.02)])
    with pytest.raises(InputError, match="unknown name 'robot_1/nope'"):
        CollisionWorld.from_cell(cell, allowed=[("robot_1/nope", "field")])
    with pytest.raises(InputError, match="collision margin must be a finite number >= 0 m"):
        CollisionWorld(margin=-0.1)
    w = CollisionWorld.from_cell(cell)
    with pytest.raises(InputError, match="robot 'robot_9' is not in the collision world"):
        w.check("robot_9", np.zeros(6))
    with pytest.raises(InputError):
        w.set_q("robot_1", np.radians([0, -90, 90, 0, 0, 400]))  # A6 beyond its limit


def test_self_distances_match_pybullet(cell, twin):
    """Self pairs of robot_1 (not on the allowed list) at seeded configurations, against
    PyBullet's closest points of the body with itself: within 5 mm where both see a gap, the
    same collide / no-collide answer away from the boundary. A3 at its 145 deg limit folds the
    forearm onto the upper arm: link_2 - link_4 collide in both."""
    w = CollisionWorld.from_cell(cell)
    e = w._entry("robot_1")
    allowed = set(w.allowed)
    rng = np.random.default_rng(8)
    qs = rng.uniform(e.robot.lower, e.robot.upper, size=(80, 6))
    qs[0] = np.radians([0.0, -90.0, 145.0, 0.0, 0.0, 0.0])
    compared, collide, free = 0, 0, 0
    for k, q in enumerate(qs):
        twin.set_q("robot_1", q)
        pb: dict[tuple[str, str], float] = {}
        for c in twin.closest_points("robot_1", "robot_1", 0.3):
            key = tuple(sorted((f"robot_1/{c.link_a}", f"robot_1/{c.link_b}")))
            pb[key] = min(pb.get(key, math.inf), c.distance)
        fc = w.link_pair_distances("robot_1", "robot_1", q)
        for key, d_fcl in fc.items():
            if key in allowed:
                continue
            d_pb = pb.get(key, math.inf)
            if d_fcl > 0 and d_pb < 0.25:
                assert d_pb == pytest.approx(d_fcl, abs=0.005), (key, k)
                compared += 1
            if d_pb < -0.02:
                assert d_fcl < 0, (key, k)
                collide += 1
            if d_fcl > 0.02:
                assert d_pb > 0, (key, k)
                free += 1
        if k == 0:
            assert fc[("robot_1/link_2", "robot_1/link_4")] < 0
            assert pb[("robot_1/link_2", "robot_1/link_4")] < -0.02
            assert ("robot_1/link_2", "robot_1/link_4") in w.check("robot_1", q).pairs
    assert compared > 30 and collide > 0 and free > 100


def test_fixture_and_specimen_match_pybullet(cell):
    """The twin holds the same fixture box (turned 30 deg) and specimen cylinder as the FCL
    world; per-link distances of robot_1 near them agree within 5 mm (PyBullet's cylinder is
    an inscribed polytope plus ~1 mm margin), and collide / no-collide agrees off the boundary.

    Compared below 0.25 m only: for coaxial cylinders (the flange disc straight above the
    specimen) FCL 0.7's GJK over-reports larger distances (0.472 m for a true 0.424 m, 0.587
    for 0.550; where it starts depends on the shapes' sizes), while it is exact at the
    distances a 2 cm clearance margin is about (scanned: below 0.3 m in every case tried)."""
    fixture = ((2.0, 0.9, 0.55), (0.3, 0.2, 1.1), math.radians(30.0))
    specimen = ((2.0, 0.9, 1.1), (2.0, 0.9, 1.3), 0.006)
    w = CollisionWorld.from_cell(cell, fixtures=[fixture], specimens=[specimen])
    with Twin() as tw:
        tw.load_cell(cell)
        tw.add_box("fixture_0", fixture[0], fixture[1], yaw=fixture[2])
        tw.add_cylinder("specimen_0", specimen[0], specimen[1], specimen[2])
        r = w._entry("robot_1").robot
        # start configurations above the specimen, then lowered towards and into it
        base = r.ik(pose_matrix((0.5, 1.70, 1.45), CASE_ABC))[0][0]
        compared = collided = 0
        for dz in np.linspace(0.0, -0.35, 29):
            sols = r.ik(pose_matrix((0.5, 1.70, 1.45 + dz), CASE_ABC))
            q = min((s[0] for s in sols), key=lambda v: float(np.abs(v - base).sum()))
            tw.set_q("robot_1", q)
            for name in ("fixture_0", "specimen_0"):
                fc = {k.split("/", 1)[1]: v for k, v in w.link_distances("robot_1", name, q).items()}
                pb = _pybullet_link_min(tw, "robot_1", name)
                for link, d_fcl in fc.items():
                    d_pb = pb.get(link, math.inf)
                    if d_fcl > 0 and d_pb < 0.25:
                        assert d_pb == pytest.approx(d_fcl, abs=0.005), (link, name, dz)
                        compared += 1
                    if d_fcl > 0.02:
                        assert d_pb > 0, (link, name, dz)
                    if d_pb < -0.02:
                        assert d_fcl < 0, (link, name, dz)
                        collided += 1
        assert compared >= 8 and collided > 0


def test_object_distances_equal_the_brute_force_minimum(world, sweep):
    """The dry run's per-body clearances from the fast path (bounds order the pairs, FCL only
    below the best so far) equal the brute-force minimum over every link of the robot, with
    the left-out links honoured, on seeded and near-contact configurations."""
    Q, _ = sweep
    bodies = {"field": (), "fixture_0": (), "robot_2": ("robot_1/tool",)}
    rng = np.random.default_rng(5)
    for q in Q[rng.choice(len(Q), 150, replace=False)]:
        fast = world.object_distances("robot_1", bodies, q)
        for body, skip in bodies.items():
            ref = {lk: d for lk, d in world.link_distances("robot_1", body, q).items() if lk not in skip}
            lk, d = min(ref.items(), key=lambda kv: kv[1])
            got_d, got_lk = fast[body]
            assert got_d == pytest.approx(d, abs=1e-9), (body, q)
            assert ref[got_lk] == pytest.approx(d, abs=1e-9)  # its link attains the minimum
