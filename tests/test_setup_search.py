"""One placement entry for every set-up (casp_twin.placement.place): every mode through it,
and the options that were one-robot only (--prefer, --robot, --no-snap) checked with real
values for the two-robot modes: the preferred placement against every feasible placement a
margin-ranked search finds (brute force over the candidates), role swaps against the cell's
mirror symmetry (dual_cell: both robots yaw 0 at x = 1.5 and 5.5 m beside a 7 m field, so the
plane x = 3.5 m maps one robot onto the other), snapping against the slot grid."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from casp_twin.errors import InputError
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import load_motion
from casp_twin.placement import MODES, place, setup_mode

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "scenes" / "dual_cell.yaml"
MOTIONS = ROOT / "scenes" / "motions"
STEP = 0.02  # coarse path steps: the options' logic, not the path's resolution, is under test


@pytest.fixture(scope="module")
def cell():
    return load_cell(CELL)


@pytest.fixture(scope="module")
def shared(cell):
    m = load_motion(MOTIONS / "tensile_60kN_shared.yaml")
    return m, place(cell, m, step=STEP, top_k=10, compare_single=False)


@pytest.fixture(scope="module")
def independent(cell):
    m = load_motion(MOTIONS / "beam_two_point.yaml")
    return m, place(cell, m, step=STEP, top_k=10)


def _dist(xy, p) -> float:
    return math.hypot(float(xy[0]) - p[0], float(xy[1]) - p[1])


def test_modes_of_the_examples():
    assert MODES == ("single", "shared", "opposed", "independent")
    want = {"tensile_25kN": "single", "tensile_60kN_shared": "shared", "tensile_opposed": "opposed", "beam_two_point": "independent"}
    for name, mode in want.items():
        assert setup_mode(load_motion(MOTIONS / f"{name}.yaml")) == mode


def test_every_answer_keeps_the_protocol(cell, shared, independent):
    for m, res in (shared, independent):
        assert res.mode == setup_mode(m) and res.feasible
        assert res.candidates[0] is res.best and all(c.feasible for c in res.candidates)
        plans = res.setup_plans(cell, m)
        assert len(plans) == len(res.candidates) and plans[0].mode == res.mode
        assert [p.robot for p in plans[0].parts] == [p.robot for p in res.best.parts]
        js = res.to_json(cell)
        assert js["two_robot_mode"] == res.mode and js["min_margin"] == pytest.approx(res.best.min_margin)
        assert res.format(cell).startswith(f"motion {m.name} (two robots")


@pytest.mark.parametrize("which", ["shared", "independent"])
def test_prefer_is_the_nearest_feasible(cell, shared, independent, which):
    """--prefer: the best is feasible and no feasible placement of the margin-ranked search
    (top 10) is nearer; at the margin-best's own fixture point it is that placement."""
    m, ref = shared if which == "shared" else independent
    kw = {"compare_single": False} if which == "shared" else {}
    p = (6.0, 2.0)
    res = place(cell, m, step=STEP, prefer_xy=p, **kw)
    assert res.feasible and res.best.min_margin >= 1.0
    d = _dist(res.best.fixture_point, p)
    assert all(d <= _dist(c.fixture_point, p) + 1e-9 for c in ref.candidates)
    assert d < min(_dist(c.fixture_point, p) for c in ref.candidates[:1])  # not the margin ranking's answer
    ds = [_dist(c.fixture_point, p) for c in res.candidates]
    assert ds == sorted(ds)
    at = place(cell, m, step=STEP, prefer_xy=ref.best.fixture_point, top_k=1, **kw)
    assert at.best.fixture_point == pytest.approx(ref.best.fixture_point, abs=1e-12)
    assert at.best.min_margin == pytest.approx(ref.best.min_margin, rel=1e-9)


def test_prefer_opposed_ranks_the_specimen_centre(cell):
    m = load_motion(MOTIONS / "tensile_opposed.yaml")
    p = (1.0, 2.0)
    res = place(cell, m, step=STEP, prefer_xy=p, top_k=2, fallbacks=False)
    ref = place(cell, m, step=STEP, top_k=6, fallbacks=False)
    assert res.feasible and ref.feasible and res.mode == "opposed"
    d = _dist(res.best.centre, p)
    assert all(d <= _dist(c.centre, p) + 1e-9 for c in ref.candidates)
    assert d < _dist(ref.best.centre, p)


def test_roles_swap_in_shared_is_a_relabelling(cell, shared):
    """The shared yoke's pins go to the robots by their base x (docs/two-robot.md), so the
    roles swapped give the same set-up: each robot the same start pose, the same margin."""
    m, ref = shared
    res = place(cell, m, ["robot_2", "robot_1"], step=STEP, top_k=1, compare_single=False)
    assert [p.robot for p in res.best.parts] == ["robot_2", "robot_1"]
    assert res.best.fixture_point == pytest.approx(ref.best.fixture_point, abs=1e-12)
    assert res.best.min_margin == pytest.approx(ref.best.min_margin, rel=1e-6)
    by = {p.robot: p for p in ref.best.parts}
    for p in res.best.parts:
        np.testing.assert_allclose(p.T_cell_start, by[p.robot].T_cell_start, atol=1e-9)
    one = place(cell, m, "robot_2", step=STEP, top_k=1, compare_single=False)  # one name: robot_1's role
    assert [p.robot for p in one.best.parts] == ["robot_2", "robot_1"]


def test_roles_swap_in_independent_mirrors_the_setup(cell, independent):
    """Mode independent keeps the file's axes in the cell's first robot's base frame, so the
    roles swapped put the set-up at its mirror image through x = 3.5 m: the same margin."""
    m, ref = independent
    res = place(cell, m, ["robot_2", "robot_1"], step=STEP, top_k=1)
    assert [p.robot for p in res.best.parts] == ["robot_2", "robot_1"]
    assert res.best.min_margin == pytest.approx(ref.best.min_margin, rel=1e-9)
    assert res.best.fixture_point[0] == pytest.approx(cell.field.length - ref.best.fixture_point[0], abs=1e-9)
    assert res.best.fixture_point[1] == pytest.approx(ref.best.fixture_point[1], abs=1e-9)


@pytest.mark.parametrize("which", ["shared", "independent"])
def test_no_snap_is_at_least_as_good_and_leaves_the_grid(cell, shared, independent, which):
    m, ref = shared if which == "shared" else independent
    kw = {"compare_single": False} if which == "shared" else {}
    res = place(cell, m, step=STEP, snap=False, top_k=1, **kw)
    assert res.feasible and res.best.min_margin >= ref.best.min_margin - 1e-9
    f = cell.field
    ix = [(res.best.fixture_point[a] - f.slot_offset[a]) / f.slot_pitch[a] for a in (0, 1)]
    on_grid = all(abs(v - round(v)) < 1e-6 for v in ix)
    assert not on_grid or res.best.min_margin == pytest.approx(ref.best.min_margin, rel=1e-9)
    for c in ref.candidates:  # the snapped search: every fixture at a slot crossing
        ix = [(c.fixture_point[a] - f.slot_offset[a]) / f.slot_pitch[a] for a in (0, 1)]
        assert all(abs(v - round(v)) < 1e-9 for v in ix)


def test_refusals_say_why(cell):
    sh = load_motion(MOTIONS / "tensile_60kN_shared.yaml")
    op = load_motion(MOTIONS / "tensile_opposed.yaml")
    with pytest.raises(InputError, match="a force map screens one robot's start poses"):
        place(cell, sh, force_map="map.sqlite")
    with pytest.raises(InputError, match="nothing stands on the field, so there is no slot crossing"):
        place(cell, op, snap=True)
    with pytest.raises(InputError, match="needs two different robots"):
        place(cell, sh, ["robot_1", "robot_1"])
    with pytest.raises(InputError, match="robot_3"):
        place(cell, sh, ["robot_3"])
    with pytest.raises(InputError, match="prefer_xy must be"):
        place(cell, sh, prefer_xy=(1.0,))


def test_cli_place_two_robot_prefer_and_robot(capsys):
    from casp_twin.cli import main

    rc = main(["place", "--cell", str(CELL), "--motion", str(MOTIONS / "beam_two_point.yaml"), "--step", "0.02", "--top", "1",
               "--prefer", "6,2", "--robot", "robot_2", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["feasible"] and [r["robot"] for r in out["robots"]] == ["robot_2", "robot_1"]
    assert out["fixture_point"][0] > 3.5  # robot_2 in robot_1's role: the set-up on its side


def test_dryrun_place_takes_the_options(cell):
    """The dry run's placement step (dryrun._place) with --robot, --prefer and --no-snap."""
    from casp_twin.dryrun import _place
    from casp_twin.procedure.options import DryRunOptions

    m = load_motion(MOTIONS / "beam_two_point.yaml")
    plans, js, msg = _place(cell, m, DryRunOptions(robot="robot_2", prefer=(6.0, 2.0), snap=False))
    assert plans and msg.startswith("feasible independent")
    assert [p.robot for p in plans[0].parts] == ["robot_2", "robot_1"]
    assert js["two_robot_mode"] == "independent" and js["fixture_point"][0] > 3.5  # on robot_2's side, toward (6, 2)
    T = np.asarray(cell.T_cell_base("robot_2")) @ plans[0].parts[0].T_base_start
    np.testing.assert_allclose(T, plans[0].parts[0].T_cell_start, atol=1e-9)


# --------------------------------------------------------------------------- the yoke in the collision check


def test_yoke_moves_with_robot_1s_tcp(cell, shared):
    """The carried bodies' motion (from the schedule: about the load point) is robot_1's TCP
    motion by forward kinematics of its joint path, at every step."""
    from casp_twin.placement.common import _cached_robot, _robot_ctx
    from casp_twin.placement.shared import _Problem

    m, res = shared
    b = res.best
    prob = _Problem(cell, m, _robot_ctx(cell, ["robot_1", "robot_2"]), STEP, math.radians(0.5))
    P = np.asarray(b.load_point)
    r1 = _cached_robot(cell.robot("robot_1"))
    Tcb = np.asarray(cell.T_cell_base("robot_1"))
    T0 = Tcb @ r1.fk(b.parts[0].Q[0])[0]
    for k in range(prob.S):
        M = np.eye(4)
        M[:3, :3] = prob.Rc[k]
        M[:3, 3] = P + prob.dc[k] - prob.Rc[k] @ P
        np.testing.assert_allclose(M, Tcb @ r1.fk(b.parts[0].Q[k])[0] @ np.linalg.inv(T0), atol=1e-9)


def test_yoke_that_reaches_into_the_jaws_is_rejected(cell, shared, monkeypatch):
    """With the yoke's top 12 cm inside the jaws (pins' feet before the mouth) every placement
    that carries the load collides with the yoke; at the file's geometry none does."""
    import casp_twin.placement.shared as sh

    m, ref = shared
    assert ref.collision["checked"] > 0 and not any("yoke_0" in r["reason"] or "grip_" in r["reason"] for r in ref.collision["reasons"])
    monkeypatch.setattr(sh, "PIN_CLEAR", -0.12)
    res = place(cell, m, step=STEP, top_k=1, compare_single=False, fallbacks=False)
    assert not res.feasible and res.collision["rejected"] == res.collision["checked"] > 0
    assert "yoke_0 overlapping" in res.collision["reasons"][0]["reason"] and "yoke_0" in res.message


# --------------------------------------------------------------------------- --placement FILE of a two-robot motion


@pytest.fixture(scope="module")
def beam_file(cell):
    m = load_motion(MOTIONS / "beam_two_point.yaml")
    res = place(cell, m, top_k=1)  # the dry run's step (1 mm)
    return m, res, json.loads(json.dumps(res.to_json(cell)))


def test_placement_file_reverifies_to_the_same_set_up(cell, beam_file, tmp_path):
    from casp_twin.dryrun import _place
    from casp_twin.placement import reverify
    from casp_twin.procedure.options import DryRunOptions

    m, res, js = beam_file
    for data in (js, {"placement_search": js, "two_robot_placement": {}}):  # casp place --json, a dry run's placement.json
        r = reverify(cell, m, data)
        assert r.feasible and r.best.fixture_point == pytest.approx(res.best.fixture_point, abs=1e-12)
        assert [p.branch for p in r.best.parts] == [p.branch for p in res.best.parts]
        assert r.best.min_margin == pytest.approx(res.best.min_margin, rel=1e-12)
        for a, b in zip(r.best.parts, res.best.parts, strict=True):
            np.testing.assert_allclose(a.Q, b.Q, atol=1e-12)
    f = tmp_path / "placement.json"
    f.write_text(json.dumps(js))
    plans, pj, msg = _place(cell, m, DryRunOptions(placement_file=str(f)))
    assert len(plans) == 1 and msg.startswith("placement from placement.json: robot_1") and "re-verified" in msg
    np.testing.assert_allclose(plans[0].parts[0].Q, res.best.parts[0].Q, atol=1e-12)


def test_placement_file_that_no_longer_holds(cell, beam_file):
    from casp_twin.placement import reverify

    m, _res, js = beam_file
    bad = json.loads(json.dumps(js))
    bad["robots"][0]["q_start"][0] += 0.01
    with pytest.raises(InputError, match="q_start is not the"):
        reverify(cell, m, bad)
    other = json.loads(json.dumps(js))
    other["robots"][1]["branch"] = "back-down-flip"
    r = reverify(cell, m, other)
    assert not r.feasible and r.best is None and "infeasible: no feasible placement with these branches stands there" in r.message
    with pytest.raises(InputError, match="two_robot_mode is 'independent', but tensile_60kN_shared is of mode shared"):
        reverify(cell, load_motion(MOTIONS / "tensile_60kN_shared.yaml"), {**js, "motion": "tensile_60kN_shared"})
    with pytest.raises(InputError, match="holds no feasible placement"):
        reverify(cell, m, {**js, "feasible": False})
