"""OMPL planning on the FCL world: paths collision-free under independent dense checks
(a finer sweep through the plain FCL loop over every pair, PyBullet's closest points against the field
and the other robot), the clear errors, repeatability, the dense-sampling rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from casp_twin.engines.collision import CollisionWorld
from casp_twin.engines.planning import PLANNERS, densify, path_clearance, plan_joint_path
from casp_twin.engines.twin import FIELD, Twin
from casp_twin.errors import InputError, PlanningError
from casp_twin.models.cell import BUNDLED_CELL, load_cell
from casp_twin.models.poses import pose_matrix

FIXTURE = ((2.0, 0.76, 0.3), (0.4, 0.4, 0.6))
# a 2 m pillar on the field that the straight joint segment home -> case-study start sweeps
# through (the TCP passes cell (3.31, 0.61, 1.73) on the way)
PILLAR = ((3.3, 0.65, 1.0), (0.3, 0.3, 2.0))


@pytest.fixture(scope="module")
def cell():
    return load_cell(BUNDLED_CELL)


@pytest.fixture(scope="module")
def world(cell):
    return CollisionWorld.from_cell(cell, fixtures=[FIXTURE, PILLAR])


@pytest.fixture(scope="module")
def home(cell):
    return np.array(cell.robot("robot_1").home_q)


@pytest.fixture(scope="module")
def q_case(world):
    r = world._entry("robot_1").robot
    sols = r.ik(pose_matrix((0.5, 1.56, 1.3), (-90.0, 0.0, 180.0)))
    return next(q for q, lab in sols if lab == "front-up-noflip" and abs(q[5]) < math.pi)


@pytest.fixture(scope="module")
def plan(world, home, q_case):
    return plan_joint_path(world, "robot_1", home, q_case, seed=3)


def test_pillar_blocks_the_straight_segment(world, home, q_case):
    robot = world._entry("robot_1").robot
    dense = densify(robot, np.array([home, q_case]))
    assert not all(world.check("robot_1", q).ok for q in dense[::5])
    world.set_q("robot_1", home)


def test_planned_path_is_collision_free_under_a_finer_sweep(world, plan, home, q_case):
    """Every 0.25 deg / 2.5 mm along the returned polyline keeps the 2 cm margin: ``check`` at
    every sample and, at every 4th, the plain FCL loop over every pair that is not allowed
    (``brute_force_valid``, no bounding volumes)."""
    # the robot is left at the start
    np.testing.assert_allclose(world.q("robot_1"), home)
    assert plan.planner == "RRTConnect" and plan.attempts >= 1
    np.testing.assert_array_equal(plan.path[0], home)
    np.testing.assert_array_equal(plan.path[-1], q_case)
    robot = world._entry("robot_1").robot
    fine = densify(robot, plan.path, math.radians(0.25), 0.0025)
    assert len(fine) > 4 * plan.checks * 0.9
    for k, q in enumerate(fine):
        rep = world.check("robot_1", q)
        assert rep.ok, rep.pairs
        if k % 4 == 0:
            assert world.brute_force_valid("robot_1", q)


def test_planned_path_is_free_in_pybullet(cell, plan):
    """PyBullet (the cell without the fixtures, which the twin does not model): every dense
    sample of the path clear of the field and of robot_2."""
    robot_w = CollisionWorld.from_cell(cell)._entry("robot_1").robot
    dense = densify(robot_w, plan.path)
    with Twin() as twin:
        twin.load_cell(cell)
        for q in dense[::3]:
            twin.set_q("robot_1", q)
            for other in (FIELD, "robot_2"):
                pts = twin.closest_points("robot_1", other, 0.05)
                assert all(c.distance > 0.015 for c in pts), (other, [(c.link_a, c.distance) for c in pts])


def test_dense_rule_recomputed(world, plan):
    """Recomputed from the samples with the robot's FK: <= 1 deg per joint and <= 1 cm of TCP
    travel between consecutive checks, every waypoint among the samples."""
    robot = world._entry("robot_1").robot
    dense = densify(robot, plan.path)
    assert len(dense) == plan.checks
    assert np.abs(np.diff(dense, axis=0)).max() <= math.radians(1.0) + 1e-12
    p = robot.fk(dense)[:, :3, 3]
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 0.01 + 1e-12
    for wp in plan.path:
        assert np.min(np.abs(dense - wp).max(axis=1)) < 1e-12
    assert plan.max_joint_step_rad <= math.radians(1.0) + 1e-12 and plan.max_tcp_step_m <= 0.01 + 1e-12
    seg = np.linalg.norm(np.diff(plan.path, axis=0), axis=1).sum()
    assert plan.length_rad == pytest.approx(seg)


def test_same_seed_same_path(world, plan, home, q_case):
    again = plan_joint_path(world, "robot_1", home, q_case, seed=3)
    np.testing.assert_array_equal(again.path, plan.path)


def test_direct_segment_needs_no_planner(cell, home, q_case):
    w = CollisionWorld.from_cell(cell, fixtures=[FIXTURE])
    res = plan_joint_path(w, "robot_1", home, q_case, seed=0)
    assert res.planner == "direct" and res.path.shape == (2, 6) and res.attempts == 0


def test_goal_inside_an_obstacle(cell, home, q_case):
    """A fixture box swallowing the tool at the goal: clear error naming the pair."""
    box = ((2.0, 0.76, 1.3), (0.6, 0.6, 0.8))
    w = CollisionWorld.from_cell(cell, fixtures=[box])
    with pytest.raises(PlanningError, match=r"goal configuration .* of robot_1 is in collision.*fixture_0 - robot_1/tool"):
        plan_joint_path(w, "robot_1", home, q_case)


def test_start_in_collision(cell, home, q_case):
    w = CollisionWorld.from_cell(cell, fixtures=[((2.0, 0.76, 1.3), (0.6, 0.6, 0.8))])
    with pytest.raises(PlanningError, match=r"start configuration .* is in collision \(clearance < 0.02 m\): .*fixture_0 - robot_1/tool"):
        plan_joint_path(w, "robot_1", q_case, home)


def test_time_limit_error(world, home, q_case):
    with pytest.raises(PlanningError, match=r"no collision-free path for robot_1 within the time limit of 0.001 s"):
        plan_joint_path(world, "robot_1", home, q_case, time_limit=0.001)


def test_other_planner_by_name(world, home, q_case):
    res = plan_joint_path(world, "robot_1", home, q_case, seed=1, planner="PRM", time_limit=20.0)
    assert res.planner == "PRM"
    assert all(world.is_valid("robot_1", q) for q in densify(world._entry("robot_1").robot, res.path))


def test_path_clearance(world, plan):
    d, pair = path_clearance(world, "robot_1", plan.path)
    assert world.margin <= d < 0.2 and pair is not None


def test_input_errors(world, home, q_case):
    with pytest.raises(InputError, match="planner must be one of RRTConnect"):
        plan_joint_path(world, "robot_1", home, q_case, planner="Dijkstra")
    with pytest.raises(InputError, match="time_limit must be a number > 0 s"):
        plan_joint_path(world, "robot_1", home, q_case, time_limit=0)
    with pytest.raises(InputError, match="seed must be an integer >= 0"):
        plan_joint_path(world, "robot_1", home, q_case, seed=-1)
    with pytest.raises(InputError, match="start must be 6 finite joint angles"):
        plan_joint_path(world, "robot_1", home[:5], q_case)
    with pytest.raises(InputError, match="joint_6"):
        plan_joint_path(world, "robot_1", home, np.r_[q_case[:5], 7.0])
    assert "RRTConnect" in PLANNERS


def test_coarse_ompl_paths_are_rejected_not_returned(world, home, q_case, monkeypatch):
    """With OMPL's own motion checks made far too coarse (one check per 4 rad), the paths it
    finds sweep through the pillar; the dense re-validation rejects them and plans again with
    a finer resolution: what comes back (if anything) is collision-free."""
    import casp_twin.engines.planning as planning

    monkeypatch.setattr(planning, "OMPL_SEGMENT", 4.0)
    robot = world._entry("robot_1").robot
    try:
        res = plan_joint_path(world, "robot_1", home, q_case, seed=2, time_limit=30.0)
    except PlanningError as e:
        assert "collided under the dense check" in str(e)
        return
    assert res.attempts > 1
    fine = densify(robot, res.path, math.radians(0.5), 0.005)
    assert all(world.check("robot_1", q).ok for q in fine)
