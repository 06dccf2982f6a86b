"""The casp CLI: JSON keys and values against the library and hand checks; exit codes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import KR800

from casp_twin.cli import main
from casp_twin.models.poses import pose_matrix
from casp_twin.models.robot import load_robot


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_ik_json_solutions_reach_the_pose(capsys):
    rc, out, err = run(capsys, "ik", "--robot", KR800, "--pose", "2.0,0.5,1.3,-90,0,180", "--json")
    assert rc == 0, err
    sols = json.loads(out)
    assert len(sols) >= 2
    r = load_robot(KR800)
    T = pose_matrix([2.0, 0.5, 1.3], [-90, 0, 180])
    for s in sols:
        assert set(s) == {"q", "branch"}
        np.testing.assert_allclose(r.fk(s["q"])[0], T, atol=1e-9)
        assert s["branch"].split("-")[0] in ("front", "back")


def test_capacity_q_json_keys_and_sign_convention(capsys):
    rc, out, err = run(capsys, "capacity", "--robot", KR800, "--q", "0,-90,90,0,45,0", "--deg", "--json")
    assert rc == 0, err
    o = json.loads(out)
    for k in ("q", "tcp_pose", "f_plus", "f_minus", "t_plus", "t_minus", "limiting_joint", "gravity_torque", "condition_number"):
        assert k in o
    assert set(o["limiting_joint"]) == {"f_plus", "f_minus", "t_plus", "t_minus"}
    np.testing.assert_allclose(o["q"], np.radians([0, -90, 90, 0, 45, 0]))
    assert all(v >= 0 for v in o["f_plus"] + o["t_plus"])
    assert all(v <= 0 for v in o["f_minus"] + o["t_minus"])
    # the same numbers as the library
    r = load_robot(KR800)
    res = r.capacity(np.radians([0, -90, 90, 0, 45, 0]))
    np.testing.assert_allclose(o["f_plus"], res.cap[0, 0:3])
    np.testing.assert_allclose(o["t_minus"], -res.cap[0, 9:12])
    assert o["limiting_joint"]["f_plus"] == [int(j) + 1 for j in res.limiting[0, 0:3]]
    np.testing.assert_allclose(o["tcp_pose"]["xyz"], r.fk(res.q)[0, :3, 3])
    np.testing.assert_allclose(o["gravity_torque"], r.gravity_torque(res.q)[0])


def test_capacity_pose_lists_every_branch(capsys):
    rc, out, _ = run(capsys, "capacity", "--robot", KR800, "--pose", "2.0,0.5,1.3,-90,0,180", "--json")
    assert rc == 0
    objs = json.loads(out)
    rc2, out2, _ = run(capsys, "ik", "--robot", KR800, "--pose", "2.0,0.5,1.3,-90,0,180", "--json")
    assert [o["branch"] for o in objs] == [s["branch"] for s in json.loads(out2)]


def test_tcp_and_tool_link_options_move_the_tcp(capsys):
    rc, out, _ = run(capsys, "capacity", "--robot", KR800, "--q", "0,0,0,0,0,0", "--json", "--tool-link", "flange", "--tcp", "0.2,0,0")
    assert rc == 0
    o = json.loads(out)
    # kr800 flange at q = 0 is at (3.0895, 0, 1.04) and world-aligned (x out of the flange)
    np.testing.assert_allclose(o["tcp_pose"]["xyz"], [3.0895 + 0.2, 0.0, 1.04], atol=1e-9)


def test_human_readable_table(capsys):
    rc, out, _ = run(capsys, "capacity", "--robot", KR800, "--q", "0,-90,90,0,45,0", "--deg")
    assert rc == 0
    assert "fz" in out and "limit" in out and "A" in out


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["capacity", "--robot", KR800, "--q", "0,0,0,0,0"], "--q must be 6 comma-separated numbers"),
        (["capacity", "--robot", KR800, "--q", "0,0,nan,0,0,0"], r"--q\[2\] must be finite"),
        (["capacity", "--robot", KR800, "--q", "0,0,x,0,0,0"], r"--q\[2\] must be a number"),
        (["capacity", "--robot", KR800, "--q", "0,0,3.0,0,0,0"], r"--q\[2\].*outside its range"),
        (["capacity", "--robot", KR800], "exactly one of --q"),
        (["ik", "--robot", "/nonexistent.urdf", "--pose", "1,0,1,0,0,0"], "no such URDF"),
        (["ik", "--robot", KR800, "--pose", "1,0,1,0,0,0", "--tool-link", "nolink"], "tool link 'nolink' is not in the URDF"),
        (["ik", "--robot", KR800, "--pose", "1,0,1,0,0,0", "--tcp", "1,2"], "--tcp must be 3"),
        (["capacity", "--robot", KR800, "--q", "0,0,0,0,0,0", "--payload-mass", "-1"], "payload-mass must be a finite number >= 0"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_exit_2_one_line(capsys, argv, needle):
    import re

    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert re.search(needle, lines[0]), lines[0]
    assert "Traceback" not in err


def test_malformed_urdf_and_missing_effort(capsys, tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    rc, _, err = run(capsys, "ik", "--robot", str(bad), "--pose", "1,0,1,0,0,0")
    assert rc == 2 and "not well-formed XML" in err
    text = open(KR800).read().replace('effort="1.788E4" ', "")
    noeff = tmp_path / "noeff.urdf"
    noeff.write_text(text.replace('filename="meshes/', f'filename="{KR800.rsplit("/", 1)[0]}/meshes/'))
    rc, _, err = run(capsys, "capacity", "--robot", str(noeff), "--q", "0,-1.5,1.5,0,0.5,0")
    assert rc == 2 and "joint_2 has no effort limit" in err


def test_degrees_flag(capsys):
    rc, out, _ = run(capsys, "capacity", "--robot", KR800, "--q", str(",".join(["0", "-1.5", "1.5", "0", "0.7", "0"])), "--json")
    o_rad = json.loads(out)
    rc, out, _ = run(capsys, "capacity", "--robot", KR800, "--json", "--deg", "--q", ",".join(str(math.degrees(v)) for v in (0, -1.5, 1.5, 0, 0.7, 0)))
    o_deg = json.loads(out)
    np.testing.assert_allclose(o_rad["f_plus"], o_deg["f_plus"], rtol=1e-9)


def test_negative_values_after_options(capsys):
    """`--pose -0.5,...` and `--q -1,...` work without the `=` form."""
    rc, out, err = run(capsys, "ik", "--robot", KR800, "--pose", "-2.0,0.5,1.3,-90,0,180", "--json")
    assert rc == 0, err
    r = load_robot(KR800)
    for s in json.loads(out):
        np.testing.assert_allclose(r.fk(s["q"])[0, :3, 3], [-2.0, 0.5, 1.3], atol=1e-9)
    rc, out, err = run(capsys, "capacity", "--robot", KR800, "--q", "-0.5,-1.5,1.5,0,0.7,0", "--json")
    assert rc == 0, err
    np.testing.assert_allclose(json.loads(out)["q"], [-0.5, -1.5, 1.5, 0, 0.7, 0])


@pytest.mark.parametrize("cmd", ["ik", "capacity"])
def test_unreachable_pose_is_not_possible_exit_1(capsys, cmd):
    rc, out, err = run(capsys, cmd, "--robot", KR800, "--pose", "9,0,1,0,0,0")
    assert rc == 1 and out == ""
    assert err.startswith("casp: not possible: --pose 9,0,1,0,0,0: not reachable: ") and len(err.strip().splitlines()) == 1


def _wrapped(q):
    w = (np.asarray(q, dtype=float) + math.pi) % (2 * math.pi) - math.pi
    w[np.isclose(w, -math.pi)] = math.pi
    return tuple(np.round(w, 6))


def test_ik_text_header_and_configurations(capsys):
    pose = "0.5,1.56,1.3,-90,0,180"
    rc, out, _ = run(capsys, "ik", "--robot", "kr1000_titan", "--pose", pose, "--json")
    sols = json.loads(out)
    n_conf = len({_wrapped(s["q"]) for s in sols})
    rc, out, err = run(capsys, "ik", "--robot", "kr1000_titan", "--pose", pose)
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("robot kr1000_titan, TCP pose (base frame): X, Y, Z = 0.5000, 1.5600, 1.3000 m")
    assert lines[1].startswith(f"{len(sols)} IK solutions inside the joint limits, {n_conf} distinct configurations")
    assert lines[2].split()[:2] == ["branch", "config"] and "A6 [deg]" in lines[2]
    rows = lines[3:]
    assert len(rows) == len(sols)
    for row, s in zip(rows, sols, strict=True):
        parts = row.split()
        assert parts[0] == s["branch"]
        np.testing.assert_allclose([float(v) for v in parts[2:]], np.degrees(s["q"]), atol=1e-4)


def test_capacity_pose_one_block_per_configuration(capsys):
    """6 IK solutions of the case-study pose are 2 configurations (A4 and A6 turns): two
    blocks, the +-360 deg remark once, and each block's numbers are every member's (JSON)."""
    pose = "0.5,1.56,1.3,-90,0,180"
    rc, out, _ = run(capsys, "capacity", "--robot", "kr1000_titan", "--pose", pose, "--json")
    objs = json.loads(out)
    groups = {}
    for o in objs:
        groups.setdefault(_wrapped(o["q"]), []).append(o)
    assert len(objs) == 6 and len(groups) == 2
    for g in groups.values():  # the claim printed: turns do not change the capacity
        for o in g[1:]:
            for k in ("f_plus", "f_minus", "t_plus", "t_minus", "gravity_torque"):
                np.testing.assert_allclose(o[k], g[0][k], rtol=1e-9, atol=1e-6)
    rc, out, err = run(capsys, "capacity", "--robot", "kr1000_titan", "--pose", pose)
    assert rc == 0, err
    assert out.count("does not change the capacity") == 1
    heads = [ln for ln in out.splitlines() if ln.startswith("configuration ")]
    assert [h.split(":")[0] for h in heads] == ["configuration 1 of 2", "configuration 2 of 2"]
    assert out.count("same configuration: q =") == len(objs) - 2
    fz = [float(ln.split()[1]) for ln in out.splitlines() if ln.strip().startswith("fz")]
    first = [g[0] for g in groups.values()]
    assert sorted(fz) == pytest.approx(sorted(o["f_plus"][2] / 1e3 for o in first), abs=1e-3)
    assert "-0.000" not in out


def test_abc_conversions_against_scipy():
    from scipy.spatial.transform import Rotation

    from casp_twin.models.poses import abc_to_matrix, matrix_to_abc

    rng = np.random.default_rng(1)
    abc = rng.uniform([-180, -90, -180], [180, 90, 180], (5000, 3))
    Rs = Rotation.from_euler("ZYX", abc, degrees=True).as_matrix()
    np.testing.assert_allclose(abc_to_matrix(abc), Rs, atol=1e-12)
    np.testing.assert_allclose(matrix_to_abc(Rs), Rotation.from_matrix(Rs).as_euler("ZYX", degrees=True), atol=1e-8)
    lock = abc_to_matrix([[30.0, 90.0, 40.0], [-120.0, -90.0, 10.0]])  # gimbal lock: C = 0 like scipy
    with pytest.warns(UserWarning):
        ref = Rotation.from_matrix(lock).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(matrix_to_abc(lock), ref, atol=1e-9)
    np.testing.assert_allclose(abc_to_matrix(matrix_to_abc(lock)), lock, atol=1e-12)


@pytest.mark.parametrize("argv, heavy", [
    (["ik", "--robot", "kr1000_titan", "--pose", "0.5,1.56,1.3,-90,0,180"], ("scipy", "matplotlib", "meshcat", "pybullet", "fcl")),
    (["capacity", "--robot", "kr1000_titan", "--pose", "0.5,1.56,1.3,-90,0,180"], ("scipy", "matplotlib", "meshcat", "pybullet", "fcl")),
    (["--help"], ("scipy", "matplotlib", "meshcat", "yaml")),
])
def test_light_commands_import_no_heavy_module(argv, heavy):
    """issue 11.4: ik and capacity load no scipy/matplotlib/meshcat (a fresh interpreter)."""
    import os
    import subprocess
    import sys

    code = ("import sys, contextlib, io\nfrom casp_twin.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        main(sys.argv[1:])\n    except SystemExit:\n        pass\n"
            f"print([m for m in {heavy!r} if m in sys.modules])")
    # the user's default kernel backend (conftest pins the compiled one, whose numba imports scipy)
    env = {k: v for k, v in os.environ.items() if k != "CASP_TWIN_KERNELS"}
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


@pytest.mark.parametrize("extra, needle", [
    (["--krl-tool", "17"], "--krl-tool must be an integer in 1..16"),
    (["--krl-base", "0"], "--krl-base must be an integer in 1..32"),
    (["--krl-io", "1,1,2,3"], "--krl-io 1,1,2,3: KRL I/O jaw_close_out and jaw_open_out must differ"),
    (["--krl-io", "1,2,3"], "--krl-io must be 4 comma-separated numbers"),
    (["--krl-io", "1,2,3.5,4"], "--krl-io must be 4 integers"),
    (["--krl-sync-io", "101"], "--krl-sync-io must be 2 comma-separated numbers"),
    (["--krl-sync-io", "0,101"], "--krl-sync-io must be 2 integers in 1..8192"),
])
def test_dryrun_krl_options_bad_input(capsys, tmp_path, extra, needle):
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    rc, out, err = run(capsys, "dryrun", "--cell", str(root / "scenes" / "dual_cell.yaml"),
                       "--motion", str(root / "scenes" / "motions" / "tensile_25kN.yaml"), "--out", str(tmp_path / "o"), *extra)
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1
