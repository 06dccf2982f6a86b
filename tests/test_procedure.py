"""One grip procedure for every set-up (casp_twin/procedure/run.py): the set-up with one robot
runs through the same ``attempt`` as two robots, and gives what the one-robot pieces give on
their own: the approach and the retreat planned in the fixture world of the placement, the
insertion a straight line along the specimen's axis of the hand-summed length, the load the
motion's own timing."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from casp_twin.engines.planning import plan_joint_path
from casp_twin.engines.timing import PHASES, TimingLimits, components_from_motion, time_motion
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import load_motion
from casp_twin.placement.search import _cached_robot, place
from casp_twin.placement.world import JawModel, fixture_world, to_setup_plan
from casp_twin.procedure import run as proc
from casp_twin.procedure.options import DryRunOptions

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 0.02


@pytest.fixture(scope="module")
def one():
    cell = load_cell(ROOT / "scenes" / "dual_cell.yaml")
    m = load_motion(ROOT / "scenes" / "motions" / "tensile_25kN.yaml")
    # the placement does not depend on the speed (quasi-static): the load run faster so its
    # phase is a few seconds of samples
    fast = dataclasses.replace(m, load_paths=[dataclasses.replace(m.load_paths[0], velocity=0.05)])
    res = place(cell, fast, snap=True, step=0.01, fallbacks=False)
    robots = {pl.name: _cached_robot(pl) for pl in cell.robots}
    plan = to_setup_plan(res.best, cell, fast, robots)
    opt = DryRunOptions(simulate=False, margin=MARGIN, seed=3)
    att = proc.attempt(cell, fast, robots, plan, opt, None)
    assert isinstance(att, dict), att
    return {"cell": cell, "motion": fast, "cand": res.best, "robots": robots, "plan": plan, "opt": opt, **att}


def test_one_robot_is_the_set_up_with_one_robot(one):
    """One trajectory, the lab's seven phases in order, no waits and no sync points."""
    (name,) = one["trajs"]
    assert name == one["cand"].robot
    tr = one["trajs"][name]
    assert [ph.phase for ph in tr.phases] == list(PHASES)
    assert one["sync"] == []
    home = np.asarray(one["robots"][name].home)
    assert np.allclose(tr.q[0], home) and np.allclose(tr.q[-1], home)
    assert one["problems"] == []


def test_paths_planned_in_the_fixture_world(one):
    """The approach (seed) and the retreat (seed + 1) are the paths OMPL plans in the
    placement's fixture world with nothing allowed (placement.world.fixture_world): the
    set-up's bodies are that world."""
    cell, motion, cand, robots, opt = one["cell"], one["motion"], one["cand"], one["robots"], one["opt"]
    name = cand.robot
    fw = fixture_world(cell, robots, motion, cand, margin=MARGIN, free=True)
    g = one["grip"][name]
    home = np.asarray(robots[name].home, dtype=float)
    app = plan_joint_path(fw.free, name, home, g["q_pre"], seed=opt.seed, time_limit=opt.time_limit, planner=opt.planner)
    ret = plan_joint_path(fw.free, name, g["depart"].q[-1], home, seed=opt.seed + 1, time_limit=opt.time_limit, planner=opt.planner)
    np.testing.assert_allclose(one["plans"][(name, "approach")].path, app.path, atol=1e-12)
    np.testing.assert_allclose(one["plans"][(name, "retreat")].path, ret.path, atol=1e-12)


def test_insertion_is_the_hand_summed_line(one):
    """The insertion runs straight along the tool axis onto the clamping pose: jaw depth +
    how far the specimen's end lies behind the TCP + the clear distance, at the insert speed."""
    cand, robots, opt, plan = one["cand"], one["robots"], one["opt"], one["plan"]
    robot = robots[cand.robot]
    jaw = JawModel.from_robot(robot)
    length = jaw.depth + plan.info["specimen_end_behind_tcp_m"] + opt.clear_distance
    ins = one["grip"][cand.robot]["insert"]
    np.testing.assert_array_equal(ins.q[-1], cand.q_start)
    p = robot.fk(ins.q, check=False)[:, :3, 3]
    z = np.asarray(cand.T_base_start)[:3, 2]
    np.testing.assert_allclose(p[-1] - p[0], length * z, atol=1e-6)
    off = (p - p[0]) - ((p - p[0]) @ z)[:, None] * z  # off the line
    assert np.abs(off).max() < 1e-6
    assert float(np.linalg.norm(np.diff(p, axis=0), axis=1).max()) <= opt.insert_speed * opt.period * (1 + 1e-6)


def test_load_is_the_motions_own_timing(one):
    """With one robot the common load profile is the motion's own: the load phase equals
    time_motion of the motion's components without a given profile."""
    cand, robots, opt, motion = one["cand"], one["robots"], one["opt"], one["motion"]
    robot = robots[cand.robot]
    lim = TimingLimits.for_robot(robot, velocity_scale=opt.velocity_scale, period=opt.period)
    ref = time_motion(robot, cand.T_base_start, cand.q_start, cand.branch, components_from_motion(motion), lim)
    got = one["grip"][cand.robot]["load"]
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_allclose(got.q, ref.q, atol=1e-12)


def test_clearance_tables_cover_the_set_up(one):
    """Every phase has a clearance table over the other robot, the field and both bodies,
    all above the margin; the open-jaw checks ran for insert, release and depart."""
    nums = one["numbers"]
    for k in PHASES:
        c = nums[k]["clearance"]
        assert c["violations"] == []
        assert {"robot_2", "field", "fixture_0", "specimen_0"} <= set(c["per_object_m"])
        assert all(v >= MARGIN for v in c["per_object_m"].values() if v is not None)
    assert set(nums["grip"]["open_jaw_checks"]) == {"insert", "release", "depart"}
    assert all(jc["inside"] and not jc["touch"] for jc in nums["grip"]["open_jaw_checks"].values())
