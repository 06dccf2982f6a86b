"""Two-robot placement, mode opposed: the specimen between the two grippers, no fixture
(scenes/motions/tensile_opposed.yaml), against independent references: hand-built cross
products for the balance of both wrenches, the one-robot wrench margin, PyBullet forward
kinematics and closest points (independent of the project's FK and of FCL), a batch IK for
the branch; the two_robot block's errors; the CLI."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from casp_twin.errors import InputError
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import Motion, load_motion
from casp_twin.placement.opposed import format_opposed, place_opposed, to_placement

REPO = Path(__file__).resolve().parents[1]
CELL = REPO / "scenes" / "dual_cell.yaml"
OPPOSED = REPO / "scenes" / "motions" / "tensile_opposed.yaml"
PULL = 26000.0  # N: the file's fz termination value (26 kN) raises the nominal 25 kN pull


def _data():
    return yaml.safe_load(OPPOSED.read_text())


def _small(**search):
    """The example with a narrower axis search (tests stay cheap); same axis as its best."""
    d = _data()
    d["two_robot"]["search"].update({"yaw_deg": [0], "roll_deg": [0], **search})
    return d


@pytest.fixture(scope="module")
def cell():
    return load_cell(CELL)


@pytest.fixture(scope="module")
def res(cell):
    return place_opposed(cell, Motion.from_dict(_small(), source="small.yaml"), top_k=1)


def _robots(cell):
    from casp_twin.placement.search import _cached_robot

    return {pl.name: _cached_robot(pl) for pl in cell.robots}


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def test_equal_and_opposite_and_margins(cell, res):
    """At every step: both forces sum to zero and both moments about the cell origin (moved
    there by hand: t + p x f with p the TCP of that step from FK) sum to zero; robot_2 pulls
    26 kN along the specimen axis away from robot_1; each robot's margin is its one-robot
    wrench margin (Robot.wrench_margin) for the hand-built wrench in its base axes."""
    b = res.best
    assert res.feasible and b.min_margin >= 1.0
    r1, r2 = b.parts
    robots = _robots(cell)
    a = b.axis  # robot_1's grip toward robot_2's
    for k in range(len(b.margin)):
        p = [(cell.T_cell_base(pt.robot) @ robots[pt.robot].fk(pt.Q[k : k + 1])[0])[:3, 3] for pt in b.parts]
        f1, t1, f2, t2 = r1.w_cell[k, :3], r1.w_cell[k, 3:], r2.w_cell[k, :3], r2.w_cell[k, 3:]
        np.testing.assert_allclose(f1 + f2, 0.0, atol=1e-6)
        np.testing.assert_allclose(t1 + _cross(p[0], f1) + t2 + _cross(p[1], f2), 0.0, atol=1e-3)
    w2 = np.concatenate([PULL * a, np.zeros(3)])  # robot_2 pulls away from robot_1
    for part, w in ((r2, w2), (r1, -w2)):
        np.testing.assert_allclose(part.w_cell, np.tile(w, (len(b.margin), 1)), atol=1e-6)
        R = cell.T_cell_base(part.robot)[:3, :3]
        wb = np.concatenate([R.T @ w[:3], R.T @ w[3:]])
        m, _j, _c = robots[part.robot].wrench_margin(part.Q, wb)
        np.testing.assert_allclose(part.margins, m, rtol=1e-12)
        rob = robots[part.robot]
        for k in (0, len(b.margin) - 1):  # by hand: the first joint to reach its limit along s * J^T w
            q = part.Q[k : k + 1]
            a_ = rob.jacobian(q)[0].T @ wb
            g = rob.gravity_torque(q, counterbalance=True)[0]
            s_ = np.where(a_ > 0, (rob.tau_max - g) / np.where(a_ > 0, a_, 1), np.where(a_ < 0, (-rob.tau_max - g) / np.where(a_ < 0, a_, 1), np.inf))
            assert part.margins[k] == pytest.approx(float(np.min(s_)), rel=1e-9)
            assert int(np.argmin(s_)) + 1 == part.limiting[k]
    np.testing.assert_allclose(b.margin, np.minimum(r1.margins, r2.margins))
    # a horizontal force along cell x loads A1 by f * (y_tcp - y_base) on both robots alike
    assert r1.limiting[0] == 1 and r2.limiting[0] == 1
    for part in b.parts:
        lever = part.T_cell_start[1, 3] - cell.T_cell_base(part.robot)[1, 3]  # 0.925 m
        assert part.margins[0] == pytest.approx(robots[part.robot].tau_max[0] / (PULL * lever), rel=1e-9)


def test_geometry_branches_steps_and_pybullet(cell, res):
    """PyBullet (an engine independent of the project's FK and of FCL): both TCPs on the
    specimen axis at its grips, 0.40 m apart (free 0.20 m + 2 x half a 0.20 m grip), tool z
    axes facing each other; robot_2 travels 0.10 m away from robot_1, robot_1 holds still; one
    IK branch each (batch IK of the FK poses), joint steps <= 5 deg; at five steps the robots
    keep the 0.02 m clearance from each other, the field and the specimen (jaw excepted)."""
    from casp_twin.engines.twin import FIELD, Twin
    from casp_twin.kernels.ik import LABELS

    b = res.best
    r1, r2 = b.parts
    robots = _robots(cell)
    margin = 0.02
    for p in b.parts:
        assert np.max(np.abs(np.diff(p.Q, axis=0))) <= math.radians(5.0) + 1e-12
        T = robots[p.robot].fk(p.Q)
        qs, ok = robots[p.robot].ik_batch(T)
        code = LABELS.index(p.branch)
        assert ok[:, code].all()
        d = np.angle(np.exp(1j * (qs[:, code] - p.Q)))
        assert np.max(np.abs(d)) < 1e-6
    e1, e2 = (np.asarray(e) for e in b.ends)
    assert np.linalg.norm(e2 - e1) == pytest.approx(0.60, abs=1e-9)  # 0.20 free + 2 x 0.20 grips
    with Twin() as tw:
        tw.load_cell(cell, robots)
        sp = tw.add_cylinder("specimen", e1, e2, 0.004)
        T1 = tw.T_world_base(r1.robot) @ tw.tcp_pose(r1.robot, r1.Q[0])
        T2 = tw.T_world_base(r2.robot) @ tw.tcp_pose(r2.robot, r2.Q[0])
        assert np.linalg.norm(T2[:3, 3] - T1[:3, 3]) == pytest.approx(0.40, abs=1e-6)
        np.testing.assert_allclose(T1[:3, 3], e1 + 0.10 * b.axis, atol=1e-6)  # the middle of robot_1's grip
        np.testing.assert_allclose(T2[:3, 3], e2 - 0.10 * b.axis, atol=1e-6)
        np.testing.assert_allclose(T1[:3, 2], b.axis, atol=1e-6)  # tool z into the specimen
        np.testing.assert_allclose(T2[:3, 2], -b.axis, atol=1e-6)
        Te1 = tw.T_world_base(r1.robot) @ tw.tcp_pose(r1.robot, r1.Q[-1])
        Te2 = tw.T_world_base(r2.robot) @ tw.tcp_pose(r2.robot, r2.Q[-1])
        np.testing.assert_allclose(Te1, T1, atol=1e-6)
        np.testing.assert_allclose(Te2[:3, 3] - T2[:3, 3], 0.10 * b.axis, atol=1e-6)
        np.testing.assert_allclose(Te2[:3, :3], T2[:3, :3], atol=1e-6)
        S = len(b.margin)
        for k in sorted({0, S // 4, S // 2, 3 * S // 4, S - 1}):
            tw.set_q(r1.robot, r1.Q[k])
            tw.set_q(r2.robot, r2.Q[k])
            pts = tw.closest_points(r1.robot, r2.robot, 1.0)
            assert pts, "the robots come within 1 m: the check sees them"
            for pt in pts:
                assert pt.distance >= margin - 1e-3, f"step {k}: {pt.link_a}-{pt.link_b} {pt.distance:.4f} m"
            for who in (r1.robot, r2.robot):
                for pt in tw.closest_points(who, FIELD, margin - 1e-3):
                    pytest.fail(f"step {k}: {who}/{pt.link_a} - field at {pt.distance:.4f} m")
                for pt in tw.closest_points(who, sp, margin - 1e-3):
                    if pt.link_a != "jaw":  # the jaw clamps the specimen
                        pytest.fail(f"step {k}: {who}/{pt.link_a} - specimen at {pt.distance:.4f} m")


def test_to_placement_contract(cell, res):
    """The dry run's input: one specimen body gripped by both, grips at each end inside its
    jaw (p1 the end the jaw reaches first), robot_2's load its 0.10 m pull in its base frame,
    robot_1 none, no fixture, the law along the axis."""
    m = Motion.from_dict(_small(), source="small.yaml")
    pl = to_placement(res.best, cell, m)
    assert pl.mode == "opposed" and pl.fixture is None and pl.feasible
    (body,) = pl.bodies
    assert body.kind == "cylinder" and body.role == "specimen" and body.moves_with is None
    assert body.gripped_by == ("robot_1", "robot_2")
    assert body.params[0] == pytest.approx(0.004) and body.params[1] == pytest.approx(0.60)
    np.testing.assert_allclose(body.T_cell[:3, 2], res.best.axis, atol=1e-12)
    g1, g2 = pl.grips
    np.testing.assert_allclose(g1.p1, res.best.ends[0], atol=1e-9)
    np.testing.assert_allclose(g2.p1, res.best.ends[1], atol=1e-9)
    assert np.linalg.norm(np.subtract(g1.p0, g1.p1)) == pytest.approx(0.20)
    l1, l2 = pl.loads
    assert l1.components == () and len(l2.components) == 1
    c = l2.components[0]
    R2 = cell.T_cell_base("robot_2")[:3, :3]
    np.testing.assert_allclose(R2 @ np.asarray(c.axis), res.best.axis, atol=1e-9)  # away from robot_1
    assert c.amount == pytest.approx(0.10) and c.rate == pytest.approx(0.005 / 60)
    assert pl.duration == pytest.approx(1200.0) and pl.tau[-1] == pytest.approx(1200.0)
    np.testing.assert_allclose(pl.specimen_law_axis, res.best.axis)
    json.dumps(pl.to_json(), allow_nan=False)
    txt = format_opposed(res, cell)
    assert "robot_1 (holds still and resists)" in txt and "robot_2 (runs the load)" in txt and "q_start" in txt


def test_role_any_both_move_half(cell):
    """Role any: both robots move 5 cm apart each (half the travel), equal and opposite."""
    d = _small(grid_m=0.5)
    d["load_paths"][0]["robot"] = "any"
    # the load frame is robot_1's now: z toward robot_2 (cell +x), x up
    d["load_paths"][0]["orientation_abc_deg"] = [180, -90, 0]
    m = Motion.from_dict(d, source="any.yaml")
    r = place_opposed(cell, m, top_k=1, step=0.005, collision=False, fallbacks=False)
    b = r.best
    assert r.feasible
    robots = _robots(cell)
    p = [(cell.T_cell_base(pt.robot) @ robots[pt.robot].fk(pt.Q[[0, -1]]))[:, :3, 3] for pt in b.parts]
    np.testing.assert_allclose(p[0][1] - p[0][0], -0.05 * b.axis, atol=1e-9)
    np.testing.assert_allclose(p[1][1] - p[1][0], 0.05 * b.axis, atol=1e-9)
    np.testing.assert_allclose(b.parts[0].w_cell[:, :3], np.tile(-PULL * b.axis, (len(b.margin), 1)), atol=1e-6)
    np.testing.assert_allclose(b.parts[0].w_cell + b.parts[1].w_cell, 0.0, atol=1e-6)
    pl = to_placement(b, cell, m)
    assert all(len(ld.components) == 1 and ld.components[0].amount == pytest.approx(0.05) for ld in pl.loads)


def test_facing_robots_frames():
    """robot_2 across the field, turned 180 deg: the load frame is robot_2's (base x = -cell x),
    so [0, -90, 0] turned by yaw -90 puts the axis along cell y; FK puts robot_2's tool z
    along -y (toward robot_1), robot_1's along +y; robot_2 pulls +26 kN along cell y."""
    from casp_twin.models.cell import Cell

    data = yaml.safe_load(CELL.read_text())
    data["robots"][1]["base"] = {"xyz_m": [3.5, 3.3, 0.0], "yaw_deg": 180.0}
    c2 = Cell.from_dict(data, source="facing.yaml")
    r = place_opposed(c2, Motion.from_dict(_small(yaw_deg=[-90], grid_m=0.5), source="f.yaml"), top_k=1, step=0.01,
                      collision=False, fallbacks=False)
    b = r.best
    assert r.feasible
    np.testing.assert_allclose(b.axis, [0, 1, 0], atol=1e-12)
    robots = _robots(c2)
    T = {p.robot: c2.T_cell_base(p.robot) @ robots[p.robot].fk(p.Q[0:1])[0] for p in b.parts}
    np.testing.assert_allclose(T["robot_1"][:3, 2], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(T["robot_2"][:3, 2], [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(T["robot_2"][:3, 3] - T["robot_1"][:3, 3], [0, 0.4, 0], atol=1e-9)
    np.testing.assert_allclose(b.parts[1].w_cell[0], [0, PULL, 0, 0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(b.parts[1].w_base(0), [0, -PULL, 0, 0, 0, 0], atol=1e-6)  # robot_2's base y = -cell y


def test_swap_role_is_the_same_test(cell):
    """The suggestion's role swap (robot_1 runs the pull, robot_2 resists) is the same test:
    the load frame turned 180 deg about x into robot_1's base frame, the same specimen, the
    same wrenches in the cell, the same margins (A1 of both robots, the same lever)."""
    from casp_twin.placement.opposed import swap_role

    m = Motion.from_dict(_small(grid_m=0.5), source="s.yaml")
    m1 = swap_role(m, cell, "robot_1")
    np.testing.assert_allclose(m1.load_paths[0].abc_deg, [-180, -90, 0], atol=1e-9)
    assert m1.two_robot.loader == "robot_1" and m1.load_paths[0].robot == "robot_1"
    r0, r1 = (place_opposed(cell, mm, top_k=1, step=0.01, collision=False, fallbacks=False).best for mm in (m, m1))
    np.testing.assert_allclose(r1.centre, r0.centre)
    np.testing.assert_allclose(r1.axis, r0.axis, atol=1e-12)
    for p0, p1 in zip(r0.parts, r1.parts, strict=True):
        np.testing.assert_allclose(p1.T_cell_start, p0.T_cell_start, atol=1e-9)
        np.testing.assert_allclose(p1.w_cell[0], p0.w_cell[0], atol=1e-6)
    assert r1.min_margin == pytest.approx(r0.min_margin, rel=1e-9)


def test_jaw_too_small_and_grip_too_long(cell):
    d = _small()
    d["specimen"]["diameter_m"] = 0.05
    r = place_opposed(cell, Motion.from_dict(d, source="fat.yaml"))
    assert not r.feasible and "jaw" in r.message and "40.0 mm opening" in r.message
    d = _small()
    d["two_robot"]["grip_length_m"] = 0.3
    with pytest.raises(InputError, match=r"grip.yaml: two_robot\.grip_length_m must be at most the jaw's clamping length 0.2 m"):
        place_opposed(cell, Motion.from_dict(d, source="grip.yaml"))


# --------------------------------------------------------------------------- bad blocks


def _bad(mut, match):
    d = _data()
    mut(d)
    with pytest.raises(InputError, match=match) as e:
        Motion.from_dict(d, source="bad.yaml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("bad.yaml: ")


def _two_paths(d, **second):
    lp = dict(d["load_paths"][0])
    lp.update(second)
    d["load_paths"].append(lp)


@pytest.mark.parametrize(
    "mut, match",
    [
        (lambda d: d.update(fixture={"footprint_m": [0.3, 0.2], "height_m": 0.95}), r"fixture must be absent in two_robot mode opposed"),
        (lambda d: d["two_robot"].update(yoke={"span_m": 1.0}), r"two_robot\.yoke belongs to mode shared only"),
        (lambda d: d["two_robot"].update(split="optimal"), r"two_robot\.split belongs to mode shared only"),
        (lambda d: _two_paths(d, robot="robot_1"), r"load_paths\[1\]\.robot must be the same role as load_paths\[0\]\.robot \('robot_2'\)"),
        (lambda d: _two_paths(d, orientation_abc_deg=[0, -90, 90]), r"load_paths\[1\]\.orientation_abc_deg must equal load_paths\[0\]"),
        (lambda d: d["load_paths"][0].update(direction=[1, 0, 0]), r"load_paths\[0\]\.direction must be \[0, 0, 1\] or \[0, 0, -1\] in two_robot mode opposed"),
        (lambda d: (d["load_paths"][0].update(robot="any", angle="10 deg", angular_velocity="1 deg/s",
                                              termination=[[{"type": "angle", "value": "10 deg"}]]), d["load_paths"][0].pop("length"),
                    d["load_paths"][0].pop("velocity")), r"load_paths\[0\]\.robot must name one robot .* for a rotary load path"),
        (lambda d: d.pop("specimen"), r"specimen is required in two_robot mode opposed"),
        (lambda d: d["specimen"].pop("diameter_m"), r"specimen\.diameter_m is required in two_robot mode opposed"),
        (lambda d: d["two_robot"].update(grip_length_m=2), r"two_robot\.grip_length_m must be in \[0.005, 1\] m"),
        (lambda d: d["two_robot"]["search"].update(yaw_deg=[0, 360]), r"two_robot\.search\.yaw_deg must be distinct yaw angles"),
        (lambda d: d["two_robot"]["search"].update(grid_m=0.01), r"two_robot\.search\.grid_m must be in \[0.05, 1\] m"),
        (lambda d: d["two_robot"]["search"].update(pitch_deg=[0]), r"two_robot\.search\.pitch_deg is not a known field"),
        (lambda d: (d["two_robot"].update(mode="shared"), d.update(fixture={"footprint_m": [0.3, 0.2], "height_m": 0.95})),
         r"two_robot\.grip_length_m belongs to mode opposed only"),
        (lambda d: d["load_paths"][0].update(robot="robot_9"), r"load_paths\[0\]\.robot must be one of robot_1, robot_2, any"),
    ],
)
def test_bad_opposed_block(mut, match):
    _bad(mut, match)


def test_fixture_still_required_elsewhere():
    d = _data()
    del d["two_robot"]
    d["load_paths"][0].pop("robot")
    with pytest.raises(InputError, match=r"bad.yaml: fixture is required but missing"):
        Motion.from_dict(d, source="bad.yaml")
    m = load_motion(OPPOSED)
    assert m.fixture is None and m.two_robot.mode == "opposed" and m.two_robot.loader == "robot_2"


# --------------------------------------------------------------------------- the CLI


def test_cli_place(tmp_path, capsys):
    from casp_twin.cli import main

    f = tmp_path / "small.yaml"
    f.write_text(yaml.safe_dump(_small()))
    rc = main(["place", "--cell", str(CELL), "--motion", str(f), "--step", "0.01", "--top", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["feasible"] and out["two_robot_mode"] == "opposed" and out["loader"] == "robot_2"
    assert [r["robot"] for r in out["robots"]] == ["robot_1", "robot_2"]
    assert out["robots"][1]["wrench_start_cell"]["fx"] == pytest.approx(PULL)
    assert out["robots"][0]["wrench_start_cell"]["fx"] == pytest.approx(-PULL)
    d = _small()
    d["specimen"]["diameter_m"] = 0.05
    f.write_text(yaml.safe_dump(d))
    assert main(["place", "--cell", str(CELL), "--motion", str(f)]) == 1
    assert "infeasible" in capsys.readouterr().out
    d["fixture"] = {"footprint_m": [0.3, 0.2], "height_m": 0.95}
    f.write_text(yaml.safe_dump(d))
    assert main(["place", "--cell", str(CELL), "--motion", str(f)]) == 2
    assert "fixture must be absent" in capsys.readouterr().err


@pytest.mark.slow
def test_suggestions_when_overloaded(cell):
    """A 60 kN pull is beyond the A1 of either robot opposed (margin 0.70): the suggestions
    try the other roles (the same test: the same margin), a wider axis search (never worse: it
    contains the axis tried) and a smaller load (the best margin as the factor)."""
    d = _small(grid_m=0.5)
    d["load_paths"][0]["force_N"] = [0, 0, -60000]
    d["load_paths"][0]["termination"] = [[{"type": "distance", "value": "10 cm"}]]
    r = place_opposed(cell, Motion.from_dict(d, source="big.yaml"), step=0.01, collision=False)
    assert not r.feasible and r.best is None and r.closest.min_margin < 1.0
    roles = [s for s in r.suggestions if s["change"].startswith("load_paths[*].robot")]
    assert len(roles) == 2 and all(s["min_margin"] == pytest.approx(r.closest.min_margin, rel=1e-6) for s in roles)
    wide = [s for s in r.suggestions if s["change"].startswith("two_robot.search")]
    assert len(wide) == 1 and wide[0]["min_margin"] >= r.closest.min_margin - 1e-9
    assert r.suggestions[-1]["change"].startswith(f"reduce the load to {r.closest.min_margin:.3f} x")
