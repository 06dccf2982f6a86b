"""One robot as a set-up: a one-robot placement as the SetupPlan every later stage takes
(casp_twin.placement.world.to_setup_plan), checked against the fixture world the one-robot
dry run builds and against the placement itself."""

from pathlib import Path

import numpy as np
import pytest

from casp_twin.engines.collision import CollisionWorld
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import load_motion
from casp_twin.models.robot import robot_for_placement
from casp_twin.placement.search import place
from casp_twin.placement.world import fixture_world, to_setup_plan

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def case():
    cell = load_cell(ROOT / "scenes" / "dual_cell.yaml")
    motion = load_motion(ROOT / "scenes" / "motions" / "tensile_25kN.yaml")
    res = place(cell, motion, snap=True, step=0.01, fallbacks=False)
    robots = {pl.name: robot_for_placement(pl) for pl in cell.robots}
    return cell, motion, res.best, robots


def test_plan_is_the_placement(case):
    cell, motion, cand, robots = case
    plan = to_setup_plan(cand, cell, motion, robots)
    assert plan.mode == "single" and plan.robots == (cand.robot,)
    part = plan.part(cand.robot)
    assert part.branch == cand.branch
    np.testing.assert_array_equal(part.Q, np.stack([s.q for s in cand.path]))
    np.testing.assert_allclose(part.q_start, cand.q_start, atol=1e-12)
    assert plan.min_margin == pytest.approx(cand.min_margin, rel=1e-12)
    # the required wrench turned into cell axes and back
    R = np.asarray(cell.T_cell_base(cand.robot))[:3, :3]
    np.testing.assert_allclose(part.w_cell[0][:3], R @ cand.path[0].required[:3], atol=1e-9)
    np.testing.assert_allclose(part.w_base(0), cand.path[0].required, atol=1e-9)
    assert plan.tau[0] == 0.0 and plan.tau[-1] == pytest.approx(motion.duration)
    assert plan.duration == pytest.approx(motion.duration)
    # a tensile pull along +z of the base: the specimen is stretched along +z of the cell
    np.testing.assert_allclose(plan.specimen_law_axis, [0.0, 0.0, 1.0], atol=1e-9)


def test_bodies_are_the_fixture_world(case):
    """The plan's bodies in a collision world give the fixture world's distances, configuration
    by configuration along the placement's load path, for each of the robot's links."""
    cell, motion, cand, robots = case
    plan = to_setup_plan(cand, cell, motion, robots)
    fw = fixture_world(cell, robots, motion, cand, margin=0.02)
    spec = plan.body("specimen_0")
    p_bot, p_top, r = fw.specimen
    assert spec.params[0] == pytest.approx(r)
    assert spec.params[1] == pytest.approx(np.linalg.norm(np.subtract(p_top, p_bot)))
    np.testing.assert_allclose(spec.T_cell[:3, 3], (np.asarray(p_bot) + np.asarray(p_top)) / 2, atol=1e-12)
    np.testing.assert_allclose(spec.T_cell[:3, 2], [0.0, 0.0, 1.0], atol=1e-12)
    fix = plan.body("fixture_0")
    np.testing.assert_allclose(fix.T_cell[:3, 3], fw.fixture[0], atol=1e-12)
    np.testing.assert_allclose(fix.params, fw.fixture[1], atol=1e-12)
    w = CollisionWorld.from_cell(cell, robots, margin=0.02)
    for b in plan.bodies:
        w.add_body(b.name, b.kind, b.params, b.T_cell)
    objs = {"fixture_0": (), "specimen_0": (f"{cand.robot}/jaw", f"{cand.robot}/tool")}
    for k in (0, len(cand.path) // 2, len(cand.path) - 1):
        q = cand.path[k].q
        a = w.object_distances(cand.robot, objs, q)
        b = fw.world.object_distances(cand.robot, objs, q)
        for name in objs:
            assert a[name][0] == pytest.approx(b[name][0], abs=1e-9), (k, name, a[name], b[name])


def test_grip_is_the_gripped_section(case):
    """The grip cylinder runs from the far end of the clamping faces to the gripped end, on the
    specimen's axis, with its radius."""
    cell, motion, cand, robots = case
    plan = to_setup_plan(cand, cell, motion, robots)
    (g,) = plan.grips
    fw = fixture_world(cell, robots, motion, cand)
    p_bot, p_top, r = fw.specimen
    np.testing.assert_allclose(g.p1, p_top, atol=1e-12)
    assert g.radius == pytest.approx(r) and g.body == "specimen_0" and g.robot == cand.robot
    T = np.asarray(cand.T_cell_start)
    # on the axis: both ends straight below the TCP (a vertical specimen)
    np.testing.assert_allclose(np.asarray(g.p0)[:2], T[:2, 3], atol=1e-9)
    np.testing.assert_allclose(np.asarray(g.p1)[:2], T[:2, 3], atol=1e-9)
    assert np.linalg.norm(np.subtract(g.p0, g.p1)) == pytest.approx(fw.jaw.face_half_length + fw.grip_end)


def test_plan_needs_the_path(case):
    cell, motion, cand, robots = case
    from dataclasses import replace

    with pytest.raises(ValueError, match="load path"):
        to_setup_plan(replace(cand, path=()), cell, motion, robots)


@pytest.mark.parametrize("motion, roles, grips", [
    ("tensile_25kN", ["loads"], ["specimen"]),
    ("tensile_60kN_shared", ["shares", "shares"], ["yoke pin", "yoke pin"]),
    ("tensile_opposed", None, ["specimen", "specimen"]),
    ("beam_two_point", ["loads", "loads"], ["component pin", "component pin"]),
])
def test_roles_and_grips_follow_the_set_up(motion, roles, grips):
    """Each robot's role and what its jaw closes on, as the set-up's data says (issue 16: a
    set-up of robots, each with its role and its grip): the case study's robot pulls its
    specimen; both robots of the shared pull carry the yoke by its pins; in the opposed test one
    robot pulls and the other resists on the same specimen; the beam's robots each load a pin
    of the clamped component."""
    from casp_twin.placement import place

    cell = load_cell(ROOT / "scenes" / "dual_cell.yaml")
    m = load_motion(ROOT / "scenes" / "motions" / f"{motion}.yaml")
    res = place(cell, m, top_k=1, fallbacks=False)
    plan = res.setup_plans(cell, m)[0]
    got_roles = [plan.role(r) for r in plan.robots]
    if roles is None:  # opposed: the robot with the load path pulls, the other resists
        loader = next(ld.robot for ld in plan.loads if ld.components)
        roles = ["loads" if r == loader else "resists" for r in plan.robots]
        assert sorted(got_roles) == ["loads", "resists"]
    assert got_roles == roles
    assert [plan.grip_kind(r) for r in plan.robots] == grips
    js = plan.to_json()
    assert [(r["role"], r["grip"]) for r in js["robots"]] == list(zip(roles, grips, strict=True))
