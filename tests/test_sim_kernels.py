"""casp_twin.sim kernels without an engine: criteria, material law, compliance, retiming."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import TITAN_AVAILABLE

from casp_twin.errors import InputError
from casp_twin.models.material import BUNDLED, SpecimenLaw, parse_material
from casp_twin.models.motion import Criterion
from casp_twin.sim.compliance import compliance, deflection
from casp_twin.sim.criteria import CriteriaMonitor, evaluate


# ----------------------------------------------------------------------------- criteria
def _signal(dt=0.01, t_end=10.0, t_break=6.0, f_peak=20e3):
    t = np.arange(0, t_end + dt / 2, dt)
    f = np.where(t < t_break, f_peak * t / t_break, f_peak * np.exp(-(t - t_break) / 0.05))
    w = np.zeros((t.size, 6))
    w[:, 2] = -f  # a pull: fz < 0 in the load frame
    return t, w, 0.001 * t  # 1 mm/s travel


def test_fracture_fires_when_the_force_has_dropped_by_the_ratio():
    t, w, d = _signal()
    c = Criterion("fracture", None, "magnitude", 0.5, 0.5, 1000.0)
    term = evaluate([[c]], t, w, d)
    # hand: the force halves from its window peak (20 kN at 6.00 s) at 6 + 0.05 ln 2 = 6.0347 s;
    # the first sample at or after that is 6.04 s
    assert term is not None and term.set_index == 0
    assert term.t == pytest.approx(6.04, abs=1e-9)
    # a peak below min_force never fires
    assert evaluate([[Criterion("fracture", None, "magnitude", 0.5, 0.5, 25e3)]], t, w, d) is None
    # a window too short to see the drop from the peak: the drop over 0.01 s is only
    # 1 - exp(-0.2) = 18 %, so a 90 % drop within 0.02 s fires only once the force is tiny?
    # no: within any 0.02 s window the drop is 1 - exp(-0.4) = 33 % < 90 %, so it never fires
    assert evaluate([[Criterion("fracture", None, "magnitude", 0.9, 0.02, 1000.0)]], t, w, d) is None


def test_and_inside_or_across_sets_end_at_the_right_instant():
    t, w, d = _signal()
    force = Criterion("force", 15e3, "fz")  # |fz| >= 15 kN: from t = 4.5 s (and briefly after the break)
    dist = Criterion("distance", 0.005)  # travel >= 5 mm: from t = 5.0 s
    time_ = Criterion("time", 8.0)
    # AND: both must hold -> 5.00 s
    assert evaluate([[force, dist]], t, w, d).t == pytest.approx(5.0, abs=1e-9)
    # OR across sets: the earlier set wins -> 4.50 s, set 2 (index 1)
    term = evaluate([[time_], [force]], t, w, d)
    assert term.t == pytest.approx(4.5, abs=1e-9) and term.set_index == 1
    # AND that can never hold together (time >= 8 s, force >= 15 kN: the force is gone by then)
    assert evaluate([[force, time_]], t, w, d) is None
    # a negative value is signed: fz <= -15 kN holds for the pull, fz >= +15 kN never
    assert evaluate([[Criterion("force", -15e3, "fz")]], t, w, d).t == pytest.approx(4.5, abs=1e-9)
    w2 = w.copy()
    w2[:, 2] *= -1
    assert evaluate([[Criterion("force", -15e3, "fz")]], t, w2, d) is None


def test_monitor_holds_reports_every_criterion():
    mon = CriteriaMonitor([[Criterion("torque", 100.0, "tc"), Criterion("angle", math.radians(10))]])
    w = np.array([0, 0, 0, 0, 0, -150.0])
    assert mon.holds(0.0, w, 0.0, math.radians(5)) == [[True, False]]
    assert mon.update(0.0, w, 0.0, math.radians(11)) == [0] and mon.fired.t == 0.0


# ----------------------------------------------------------------------------- material
def test_bundled_steel_law_by_hand():
    m = BUNDLED["steel"]
    law = SpecimenLaw(m, 0.2, 0.008)
    A = math.pi * 0.008**2 / 4
    t = m.tensile
    ey, eu, ef = t.strains()
    assert ey == pytest.approx(355 / 210000)
    assert law.k_axial == pytest.approx(210e9 * A / 0.2)
    assert law.force_curve(0.5 * ey * 0.2) == pytest.approx(0.5 * 355e6 * A)  # elastic
    assert law.force_curve(ey * 0.2) == pytest.approx(355e6 * A)  # yield
    assert law.force_curve(eu * 0.2) == pytest.approx(510e6 * A)  # ultimate at the uniform elongation
    grid = np.linspace(0, ef * 0.2, 20001)
    assert max(law.force_curve(x) for x in grid) == pytest.approx(510e6 * A, rel=1e-6)
    assert law.force_curve(ef * 0.2 * 1.001) == 0.0  # broken
    # vectorised and scalar curves agree
    e = np.linspace(0, 0.3, 301)
    assert np.allclose(t.stress(e), [t.stress_scalar(x) for x in e], rtol=1e-12, atol=1e-3)
    assert "EN 10025-2" in m.sources["yield_strength"] and "ESTIMATE" in m.sources["uniform_elongation"]


def test_history_unloads_elastically_and_fracture_is_final():
    law = SpecimenLaw(BUNDLED["aluminium"], 0.1, 0.01)
    e1 = 0.02 * 0.1  # plastic
    F1, _ = law.commit(e1, 0.0)
    F2, _ = law.commit(e1 - 1e-5, 0.0)  # unloads along E A / L
    assert F1 - F2 == pytest.approx(law.k_axial * 1e-5, rel=1e-9)
    law.commit(law.e_fracture * 1.01, 0.0)
    assert law.state.broken and law.commit(0.0, 0.0) == (0.0, 0.0)


def test_series_solution_of_a_linear_spring():
    mat = parse_material({"force_elongation": {"elongation_unit": "mm", "force_unit": "kN", "points": [[0, 0], [10, 100]]}})
    law = SpecimenLaw(mat, 0.2, 0.01)
    assert law.k_axial == pytest.approx(1e7)
    c = 1 / 3e6  # robot compliance [m/N]
    e, _ = law.solve_series(0.004, c)
    assert e == pytest.approx(0.004 / (1 + 1e7 * c), rel=1e-10)  # hand: e = s / (1 + k c)


def test_material_mapping_and_errors():
    m = parse_material({"base": "steel", "name": "S235", "tensile": {"yield_strength": "235 MPa", "ultimate_strength": "360 MPa"}})
    assert m.name == "S235" and m.tensile.yield_strength == 235e6 and m.tensile.E == 210e9
    assert m.torsion == BUNDLED["steel"].torsion
    assert parse_material("Aluminum") is BUNDLED["aluminium"] and parse_material("S355 from a lab") is None
    full = parse_material({"tensile": {"youngs_modulus": "200 GPa", "yield_strength": "300 N/mm2", "ultimate_strength": "0.4 GPa",
                                       "elongation_at_fracture": "20 %", "uniform_elongation": 0.1}})
    assert full.tensile.ultimate_strength == pytest.approx(400e6) and full.tensile.uniform_elongation == 0.1
    bad = [
        ({"tensile": {"youngs_modulus": "200 GPa"}}, r"m.yaml: specimen.material.tensile.yield_strength is required"),
        ({"base": "wood"}, r"specimen.material.base must be one of steel, aluminium"),
        ({"tensile": {"youngs_modulus": "200 kN", "yield_strength": "1 MPa", "ultimate_strength": "2 MPa", "elongation_at_fracture": 0.1}},
         r"youngs_modulus must be a number and a stress unit"),
        ({"base": "steel", "tensile": {"yield_strength": "600 MPa"}}, r"yield_strength must be <= ultimate_strength \(510 MPa\)"),
        ({"base": "steel", "tensile": {"elongation_at_fracture": "150 %"}}, r"elongation_at_fracture must be in \(0, 1\]"),
        ({"colour": "red"}, r"specimen.material.colour is not a known field"),
        ({"force_elongation": {"elongation_unit": "mm", "force_unit": "kN", "points": [[0, 0], [1, 5], [1, 6]]}},
         r"force_elongation.points elongation must increase strictly"),
        ({"force_elongation": {"elongation_unit": "mm", "force_unit": "kN", "points": [[1, 1], [2, 5]]}}, r"points\[0\] must be \[0, 0\]"),
        ({"torque_twist": {"twist_unit": "grad", "torque_unit": "N*m", "points": [[0, 0], [1, 5]]}}, r"twist_unit must be one of rad, deg"),
    ]
    for value, match in bad:
        with pytest.raises(InputError, match=match):
            parse_material(value, "m.yaml")


def test_motion_file_material_block(tmp_path):
    from casp_twin.models.motion import load_motion

    src = (__import__("pathlib").Path(__file__).resolve().parent.parent / "scenes" / "motions" / "tensile_25kN.yaml").read_text()
    src = src.replace("  material: steel\n", "  material:\n    base: aluminium\n    tensile: {yield_strength: 240 MPa}\n")
    f = tmp_path / "m.yaml"
    f.write_text(src)
    m = load_motion(f)
    assert m.specimen.law.tensile.yield_strength == 240e6 and m.specimen.law.tensile.E == 70e9
    f.write_text(src.replace("yield_strength: 240 MPa", "yield_strength: 240"))
    with pytest.raises(InputError, match=r"m.yaml: specimen.material.tensile.yield_strength must be a stress"):
        load_motion(f)


# ----------------------------------------------------------------------------- compliance
def test_deflection_hand_case_planar_two_link():
    """A planar 2R arm (l1 = l2 = 1 m) at q = (0, 90 deg) embedded in a 6x6 Jacobian: the tip is
    at (1, 1); J's x, y rows are z x (p - p_i): joint 1 (-1, 1), joint 2 (-1, 0). The robot
    pushes with w = (0, 100) N: the reaction (0, -100) N deflects the joints by
    K^-1 J^T (0, -100) = (-100 / k1, 0) and the tip by J (that) = (100 / k1, -100 / k1)."""
    k = np.array([1e6, 2e6, 1e5, 1e5, 1e5, 1e5])
    J = np.zeros((1, 6, 6))
    J[0, 0, 0], J[0, 1, 0] = -1.0, 1.0
    J[0, 0, 1], J[0, 1, 1] = -1.0, 0.0
    J[0, 2, 2] = J[0, 3, 3] = J[0, 4, 4] = J[0, 5, 5] = 1.0  # decoupled remaining axes
    w = np.array([0.0, 100.0, 0, 0, 0, 0])
    d = deflection(J, k, w)[0]
    assert np.allclose(d[:2], [100 / 1e6, -100 / 1e6], atol=1e-15, rtol=0)
    assert np.allclose(d[2:], 0.0)
    C = compliance(J, k)[0]
    assert np.allclose(C, C.T) and np.all(np.linalg.eigvalsh(C) > 0)


# ----------------------------------------------------------------------------- dynamics check
@pytest.mark.skipif(not TITAN_AVAILABLE, reason="bundled titan missing")
def test_fast_trajectory_fails_the_dynamics_check_and_its_retimed_version_passes():
    from casp_twin.engines.timing import TimingLimits, time_joint_path
    from casp_twin.models.robot import load_robot
    from casp_twin.sim.dynamics import check_dynamics, dyn_params, robot_torques
    from casp_twin.sim.retime import check_and_retime

    robot = load_robot("kr1000_titan")
    dp = dyn_params(robot)
    base = TimingLimits.for_robot(robot)
    fast = TimingLimits(tuple(3 * v for v in base.velocity), tuple(25 * a for a in base.acceleration),
                        tuple(125 * j for j in base.jerk), base.period)
    path = np.radians([[0, -90, 90, 0, 0, 0], [60, -60, 60, 0, 45, 0], [-30, -100, 110, 90, -30, 45]])
    ph = time_joint_path(path, fast, "approach")
    chk = check_dynamics(robot, dp, ph)
    assert not chk.ok and chk.ratio.max() > 1.2
    # independent: eq. (1) at the worst sample by finite differences of the samples themselves
    k = int(np.argmax(np.abs(chk.tau[:, chk.worst_joint])))
    dt = base.period
    qd = (ph.q[k + 1] - ph.q[k - 1]) / (2 * dt)
    qdd = (ph.q[k + 1] - 2 * ph.q[k] + ph.q[k - 1]) / dt**2
    tau_fd = robot_torques(robot, dp, ph.q[k][None], qd[None], qdd[None])[0]
    assert tau_fd[chk.worst_joint] == pytest.approx(chk.tau[k, chk.worst_joint], rel=2e-2)
    (new,), rep = check_and_retime(robot, dp, [ph], base.period)
    assert rep.retimed and rep.checks["approach"].ok
    assert check_dynamics(robot, dp, new).ratio.max() <= 1.0
    assert new.duration > ph.duration
    # the same path: every retimed sample lies on its segment, waypoints kept
    assert np.allclose(new.q[new.waypoint_index], path, atol=1e-12)
    for (a, b), P in zip(zip(new.waypoint_index[:-1], new.waypoint_index[1:], strict=True), zip(path[:-1], path[1:], strict=True), strict=True):
        seg = new.q[a : b + 1]
        d = P[1] - P[0]
        s = (seg - P[0]) @ d / (d @ d)
        assert np.allclose(seg, P[0] + s[:, None] * d, atol=1e-9)
    # a phase that holds is left as it is
    slow = time_joint_path(path, base, "approach")
    (same,), rep2 = check_and_retime(robot, dp, [slow], base.period)
    assert not rep2.retimed and same is slow


def test_series_solution_follows_the_rising_branch_then_snaps():
    """A curve that peaks at 20 kN (1 mm) and drops steeply to 2 kN (2 mm) behind a robot of
    3.7 N/um: the elongation follows the first root e + c F(e) = travel (no early jump to the
    broken branch, which is also a root); past the peak's travel 1 mm + 20 kN * c the robot
    springs back faster than the curve falls: no nearby equilibrium, it snaps and breaks."""
    mat = parse_material({"force_elongation": {"elongation_unit": "mm", "force_unit": "kN", "points": [[0, 0], [1, 20], [2, 2]]}})
    law = SpecimenLaw(mat, 0.2, 0.01)
    c = 1 / 3.7e6
    x_peak = 1e-3 + 20e3 * c
    prev = 0.0
    for x in np.linspace(1e-5, 0.99 * x_peak, 60):
        e, _ = law.solve_series(float(x), c)
        F, _ = law.commit(e, 0.0)
        assert prev <= e < 1e-3 and F == pytest.approx((x - e) / c, rel=1e-9)
        assert F == pytest.approx(20e3 * e / 1e-3, rel=1e-9)
        prev = e
    assert not law.state.broken
    e, _ = law.solve_series(1.01 * x_peak, c)
    law.commit(e, 0.0)
    assert law.state.broken and law.commit(e, 0.0) == (0.0, 0.0)
