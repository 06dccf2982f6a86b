"""casp_twin.sim against PyBullet: inverse dynamics, the F/T sensor, a linear-spring specimen,
the coarse load step, contacts. Small scenes (a few seconds of simulated time)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import KR800, ROOT, TITAN_AVAILABLE

from casp_twin.engines.timing import (
    DryRunTrajectory,
    LoadComponent,
    TimingLimits,
    time_joint_path,
    time_motion,
)
from casp_twin.engines.twin import PhysicsTwin
from casp_twin.forcemap.store import ForceMap
from casp_twin.models.cell import load_cell
from casp_twin.models.motion import Motion
from casp_twin.models.poses import pose_matrix
from casp_twin.models.robot import load_robot, robot_for_placement
from casp_twin.sim import SimOptions, phases_from_samples, simulate
from casp_twin.sim.dynamics import dyn_params, inverse_dynamics, robot_torques

pytestmark = pytest.mark.skipif(not TITAN_AVAILABLE, reason="bundled titan missing")
CELL = ROOT / "scenes" / "dual_cell.yaml"
K_SPRING = 2e6  # [N/m] of the test specimen: 20 kN at 10 mm


@pytest.fixture(scope="module")
def cell():
    return load_cell(CELL)


@pytest.fixture(scope="module")
def robots(cell):
    return {pl.name: robot_for_placement(pl) for pl in cell.robots}


def _motion(termination=None, table=((0, 0), (10, 20)), velocity="60 mm/min", length="3 mm"):
    return Motion.from_dict({
        "name": "spring", "start": {"z_m": 1.3},
        "fixture": {"footprint_m": [0.3, 0.2], "height_m": 0.95},
        "specimen": {"length_m": 0.2, "diameter_m": 0.01,
                     "material": {"force_elongation": {"elongation_unit": "mm", "force_unit": "kN", "points": [list(p) for p in table]}}},
        "load_paths": [{"kind": "force", "orientation_abc_deg": [-90, 0, 180], "force_N": [0, 0, -20000],
                        "velocity": velocity, "length": length, "direction": [0, 0, -1],
                        "termination": termination or [[{"type": "distance", "value": length}]]}],
    }, "spring.yaml")


def _refs(robot, motion, approach=True):
    T = pose_matrix((0.5, 1.56, 1.3), (-90, 0, 180))
    sols = robot.ik(T, turns=False)
    q0, branch = sols[0]
    lim = TimingLimits.for_robot(robot)
    lp = motion.load_paths[0]
    comp = LoadComponent(tuple(lp.R_load @ lp.direction), lp.velocity, lp.length)
    load = time_motion(robot, T, q0, branch, [comp], lim)
    phases = [load]
    if approach:
        phases = [time_joint_path(np.array([robot.home, q0]), lim, "approach"), load]
    traj = DryRunTrajectory.concat(phases)
    return phases_from_samples(traj.t, traj.phase, traj.q), [comp], q0


def test_inverse_dynamics_matches_pybullet(robots):
    rng = np.random.default_rng(7)
    for robot in (robots["robot_1"], load_robot(KR800)):
        dp = dyn_params(robot)
        with PhysicsTwin() as tw:
            tw.add_robot(robot, pose_matrix((1.0, -0.5, 0.2), (30, 0, 0)), name="r")
            for _ in range(25):
                q = rng.uniform(robot.lower, robot.upper) if np.all(np.isfinite(robot.lower)) else rng.uniform(-2, 2, 6)
                qd, qdd = rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6)
                ref = tw.inverse_dynamics("r", q, qd, qdd)
                ours = inverse_dynamics(robot.kin, dp, q[None], qd[None], qdd[None], np.asarray(robot.gravity))[0]
                assert np.abs(ours - ref).max() <= 1e-7 * max(1.0, np.abs(ref).max()), (robot.name, ours - ref)
    # at rest eq. (1) plus the balancer is the static model's holding torque
    r = robots["robot_1"]
    q = rng.uniform(r.lower, r.upper, (5, 6))
    z = np.zeros_like(q)
    assert np.allclose(robot_torques(r, dyn_params(r), q, z, z), r.gravity_torque(q, counterbalance=True), rtol=0, atol=1e-8)


def test_ft_sensor_reads_the_wrench_on_the_tool(robots):
    """The PyBullet fact sensor_wrench_world relies on: a held tool, a known external wrench at
    the TCP; the flange-on-tool force and its moment about the tool COM from statics."""
    r = robots["robot_1"]
    q = np.radians([10, -70, 80, 20, 40, -30])
    f, m = np.array([1000.0, -2000.0, 3000.0]), np.array([100.0, 200.0, -300.0])
    with PhysicsTwin() as tw:
        tw.add_robot(r, np.eye(4), name="r")
        tw.drive("r", q, sensor_joint="flange-tool")
        J = tw.tcp_jacobian("r", q)
        tw.apply_tcp_wrench("r", f, m)
        tw.step("r", tw.inverse_dynamics("r", q, np.zeros(6), np.zeros(6)) - J.T @ np.concatenate([f, m]))
        F_p, M_p, c = tw.sensor_wrench_world("r")
        T = tw.tcp_pose_now("r")
    g = np.array([0, 0, -9.81]) * r.payload.mass
    assert np.allclose(F_p, -(g + f), atol=1e-6)
    assert np.allclose(M_p, -(np.cross(T[:3, 3] - c, f) + m), atol=1e-6)


@pytest.fixture(scope="module")
def spring_runs(cell, robots):
    motion = _motion()
    refs, comps, _ = _refs(robots["robot_1"], motion, approach=False)
    out = {}
    for dt in (0.001, 0.1):
        out[dt] = simulate(cell, robots, "robot_1", {}, refs, motion, comps, SimOptions(load_dt=dt), progress=None)
    return motion, out


def test_linear_spring_force_follows_k_times_elongation(spring_runs, robots):
    from casp_twin.sim.compliance import compliance

    _, runs = spring_runs
    res = runs[0.1]
    c = res.columns
    f = c["f_along"]
    e = c["elong"]
    m = e > 1e-5
    assert m.sum() > 10
    # the F/T sensor (PyBullet) against k * elongation
    assert np.abs(f[m] / (K_SPRING * e[m]) - 1).max() < 0.01
    # independent: elongation from the robot travel and the numpy compliance u^T J K^-1 J^T u
    r = robots["robot_1"]
    J = r.jacobian(c["q"][m], check=False)
    u = np.array([0, 0, 1.0])
    cz = np.einsum("i,nij,j->n", u, compliance(J, r.info["joint_stiffness_nm_per_rad"])[:, :3, :3], u)
    e_hand = c["travel"][m] / (1 + K_SPRING * cz)
    assert np.abs(e[m] / e_hand - 1).max() < 1e-6
    assert res.ok and not res.contacts


def test_coarse_load_step_gives_the_same_results(spring_runs):
    _, runs = spring_runs
    fine, coarse = runs[0.001].columns, runs[0.1].columns
    # rows from 0.5 s on, without the last two (the path's last, shorter step and the hold step:
    # their torques carry the final deceleration, spread over 1 ms or 0.1 s by design)
    t = coarse["t"][5:-2]
    f_fine = np.interp(t, fine["t"], fine["f_along"])
    assert np.abs(coarse["f_along"][5:-2] - f_fine).max() <= 1e-3 * np.abs(f_fine).max()
    tau_fine = np.array([np.interp(t, fine["t"], fine["tau"][:, j]) for j in range(6)]).T
    assert np.abs(coarse["tau"][5:-2] - tau_fine).max() <= 1e-3 * np.abs(tau_fine).max()
    # at the end of the path both read the same end state
    assert coarse["travel"][-1] == pytest.approx(fine["travel"][-1], abs=1e-9)
    assert coarse["f_along"][-1] == pytest.approx(fine["f_along"][-1], rel=2e-3)


def test_fracture_in_the_simulation_ends_the_test(cell, robots):
    motion = _motion(termination=[[{"type": "fracture", "force_drop_ratio": 0.5, "window": "0.5 s", "min_force": "1 kN"}],
                                  [{"type": "distance", "value": "2.9 mm"}]],
                     table=((0, 0), (0.2, 2), (1.0, 1.5)))  # softening slower than the robot's spring-back: no snap
    refs, comps, _ = _refs(robots["robot_1"], motion, approach=False)
    res = simulate(cell, robots, "robot_1", {}, refs, motion, comps, SimOptions(), progress=None)
    term = res.numbers["termination"]
    assert term["set"] == 1 and "fracture" in term["criteria"]
    c = res.columns
    broken = np.flatnonzero(np.linalg.norm(c["F_law"][:, :3], axis=1) == 0.0)
    broken = broken[broken > 5]
    # the drop happens at the first step after the fracture elongation and the criterion sees it there
    assert term["t_clock_s"] == pytest.approx(c["t"][broken[0]], abs=1e-9)
    assert term["elongation_m"] == pytest.approx(1.0e-3, rel=1e-9)
    k = broken[0] - 1  # just before: on the softening branch of the curve
    assert 0.2e-3 < c["elong"][k] < 1.0e-3
    assert c["f_along"][k] == pytest.approx(np.interp(c["elong"][k], [0, 0.2e-3, 1e-3], [0, 2e3, 1.5e3]), rel=0.01)


def test_obstacle_on_the_approach_is_a_contact(cell, robots):
    motion = _motion()
    r = robots["robot_1"]
    refs, comps, q0 = _refs(r, motion, approach=True)
    app = refs[0]
    mid = app.q[app.q.shape[0] // 2]
    p_mid = cell.base_to_cell("robot_1", r.fk(mid[None])[0, :3, 3])
    scene = {"fixtures": [{"center": list(p_mid), "size": [0.3, 0.3, 0.3], "yaw": 0.0}]}
    res = simulate(cell, robots, "robot_1", scene, refs[:1], motion, comps, SimOptions(dt=0.004), progress=None)
    assert not res.ok and res.contacts
    c = res.contacts[0]
    assert c["phase"] == "approach" and "fixture_0" in c["bodies"] and "robot_1" in c["bodies"]
    assert 0 < c["t_first_s"] < app.t[app.q.shape[0] // 2] + 1e-9 < c["t_last_s"]
    assert "contact robot_1/" in res.reason and "fixture_0" in res.reason


# ----------------------------------------------------------------------------- --engine pybullet
def test_engine_pybullet_capacity_equals_numpy(capsys):
    import json

    from casp_twin.cli import main

    out = {}
    for eng in ("numpy", "pybullet"):
        assert main(["capacity", "--robot", "kr1000_titan", "--pose", "0.5,1.56,1.3,-90,0,180", "--json", "--engine", eng]) == 0
        out[eng] = json.loads(capsys.readouterr().out)
    assert len(out["numpy"]) == len(out["pybullet"]) >= 2
    for a, b in zip(out["numpy"], out["pybullet"], strict=True):
        assert a["branch"] == b["branch"] and a["limiting_joint"] == b["limiting_joint"]
        for k in ("f_plus", "f_minus", "t_plus", "t_minus", "gravity_torque"):
            assert np.allclose(a[k], b[k], rtol=1e-9, atol=1e-6), k


def test_engine_pybullet_heatmap_and_map_equal_numpy(tmp_path, capsys):

    from casp_twin.cli import main

    spec = ROOT / "scenes" / "maps" / "figure3.yaml"
    grids = {}
    for eng in ("numpy", "pybullet"):
        csv_ = tmp_path / f"{eng}.csv"
        assert main(["map", "heatmap", str(spec), "--step", "0.5", "--out", str(tmp_path / f"{eng}.png"), "--csv", str(csv_), "--engine", eng]) == 0
        with csv_.open() as fh:
            grids[eng] = list(__import__("csv").DictReader(fh))
    a, b = grids["numpy"], grids["pybullet"]
    va = np.array([float(r["value"]) for r in a])
    vb = np.array([float(r["value"]) for r in b])
    assert va.size > 100 and (va > 0).sum() > 20
    assert np.allclose(va, vb, rtol=1e-9, atol=1e-6)
    same = [ra["branch"] == rb["branch"] for ra, rb in zip(a, b, strict=True)]  # may differ in exact ties only
    assert np.mean(same) > 0.6
    assert all(ra["limiting_joint"] == rb["limiting_joint"] for ra, rb, s_ in zip(a, b, same, strict=True) if s_)
    s = tmp_path / "s.yaml"
    s.write_text("robot: kr1000_titan\nworkspace: {frame: base, min: [-1.0, 0.5, 0.8], max: [2.0, 2.5, 1.6]}\nstep_m: 0.5\n"
                 "orientations_deg:\n  - [-90, 0, 180]\n")
    rows = {}
    for eng in ("numpy", "pybullet"):
        m = tmp_path / f"{eng}.sqlite"
        assert main(["map", "build", str(s), "--out", str(m), "--workers", "1", "--no-progress", "--engine", eng]) == 0
        with ForceMap.open(m) as fm:
            r = fm.range(-10, 10, (-90, 0, 180))
            o = np.lexsort((r.code, r.pose_id))
            rows[eng] = {f: np.asarray(getattr(r, f))[o] for f in ("pose_id", "code", "q", "cap", "tau_g", "limiting", "singular")}
    capsys.readouterr()
    a, b = rows["numpy"], rows["pybullet"]
    assert a["pose_id"].size > 10
    for f in ("pose_id", "code", "limiting", "singular"):
        assert np.array_equal(a[f], b[f]), f
    for f in ("q", "cap", "tau_g"):
        assert np.allclose(a[f], b[f], rtol=1e-7, atol=1e-6, equal_nan=True), f


def test_dry_run_retimes_a_too_fast_approach_and_writes_it(cell, robots, tmp_path):
    from casp_twin.outputs.trajectory import read_trajectory_csv
    from casp_twin.simulate import run_files

    r = robots["robot_1"]
    motion = _motion()
    T = pose_matrix((0.5, 1.56, 1.3), (-90, 0, 180))
    q0, branch = r.ik(T, turns=False)[0]
    base = TimingLimits.for_robot(r)
    fast = TimingLimits(tuple(4 * v for v in base.velocity), tuple(60 * a for a in base.acceleration),
                        tuple(600 * j for j in base.jerk), base.period)
    app = time_joint_path(np.array([r.home, q0]), fast, "approach")
    lp = motion.load_paths[0]
    load = time_motion(r, T, q0, branch, [LoadComponent(tuple(lp.R_load @ lp.direction), lp.velocity, lp.length)], base)
    (tmp_path / "report.md").write_text("# Dry run\n")
    res, rep, phases = run_files(tmp_path, cell, motion, robots, "robot_1", {}, [app, load], {"scene": {}},
                                 SimOptions(dt=0.004), progress=None)
    assert rep.retimed and rep.before["approach"].ratio.max() > 1 and rep.checks["approach"].ok
    csv_ = read_trajectory_csv(tmp_path / "trajectory.csv")
    t_app = csv_["t"][csv_["phase"] == "approach"]
    assert t_app[-1] == pytest.approx(phases[0].duration, abs=1e-3) and phases[0].duration > app.duration
    text = (tmp_path / "report.md").read_text()
    assert "retimed" in text and "segment 1: x" in text
    assert res.ok, res.reason  # the retimed approach holds every limit in the physics too
    assert res.numbers["phases"]["approach"]["clipped_steps"] == 0
