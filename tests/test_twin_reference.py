"""The numpy kernels against PyBullet (casp_twin.engines.twin): FK, Jacobian and gravity torques.

PyBullet is an independent implementation (Featherstone inverse dynamics, its own URDF
parser). Every comparison is over 200 seeded random configurations inside the joint limits,
with and without a TCP offset and a payload, and with the robot at a tilted, shifted base.
The test models are loaded from ``urdf/``, never from ``../shared``.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from casp_twin.engines.twin import FIELD, Twin, pybullet_urdf
from casp_twin.errors import InputError, ModelError
from casp_twin.models.cell import Cell, load_cell
from casp_twin.models.robot import Payload, load_robot, robot_for_placement
from casp_twin.models.urdf import make_transform

REPO = Path(__file__).resolve().parent.parent
KR800 = REPO / "urdf" / "kr800_r2800_2" / "kr800_r2800_2.urdf"
KR560 = REPO / "urdf" / "kr560_r3100_2" / "kr560_r3100_2.urdf"
TITAN_YAML = REPO / "urdf" / "kr1000_titan" / "robot.yaml"
ROBOTS = [
    pytest.param(str(KR800), id="kr800"),
    pytest.param(str(KR560), id="kr560"),
    pytest.param("kr1000_titan", id="kr1000_titan"),
]
N_CONFIGS = 200
TCP = (0.1, 0.05, 0.3)
PAYLOAD = Payload(50.0, (0.0, 0.0, 0.2))
G = np.array([0.0, 0.0, -9.81])
# a base pose with every rotation component and a translation
T_TILTED = make_transform((1.2, -2.5, 0.7), (0.3, -0.5, 1.1))
T_YAWED = make_transform((4.0, 1.0, 0.0), (0.0, 0.0, math.radians(135.0)))


def _robot(spec: str, **kw):
    if spec == "kr1000_titan" and not TITAN_YAML.is_file():
        pytest.skip(
            "bundled kr1000_titan not registered yet (urdf/kr1000_titan/robot.yaml missing)"
        )
    return load_robot(spec, **kw)


def _configs(robot, n=N_CONFIGS, seed=20240611):
    rng = np.random.default_rng(seed)
    return rng.uniform(robot.lower, robot.upper, size=(n, 6))


def _compare(tw: Twin, name: str, robot, Q, g_base=G):
    """Max errors of the kernels against the twin: position [m] and rotation entries (exact
    link frame, then getLinkState's float-rounded one), Jacobian (relative to its largest
    entry), gravity (relative to the largest torque)."""
    kern = replace(robot, gravity=tuple(g_base))
    T_k, J_k, g_k = kern.fk(Q), kern.jacobian(Q), kern.gravity_torque(Q)
    err = dict.fromkeys(("pos", "rot", "pos_f", "rot_f", "jac", "g"), 0.0)
    for i, q in enumerate(Q):
        T = tw.tcp_pose(name, q)
        err["pos"] = max(err["pos"], float(np.abs(T[:3, 3] - T_k[i, :3, 3]).max()))
        err["rot"] = max(err["rot"], float(np.abs(T[:3, :3] - T_k[i, :3, :3]).max()))
        T = tw.tcp_pose(name, exact=False)
        err["pos_f"] = max(err["pos_f"], float(np.abs(T[:3, 3] - T_k[i, :3, 3]).max()))
        err["rot_f"] = max(err["rot_f"], float(np.abs(T[:3, :3] - T_k[i, :3, :3]).max()))
        J = tw.jacobian(name, q)
        err["jac"] = max(err["jac"], float(np.abs(J - J_k[i]).max() / np.abs(J_k[i]).max()))
        g = tw.gravity_torque(name, q)
        err["g"] = max(err["g"], float(np.abs(g - g_k[i]).max() / np.abs(g_k[i]).max()))
    return err


def _assert_close(err, what):
    # getLinkState's worldLinkFrame is float-rounded: the brief's 1e-6 applies to it; the
    # exact link frame (COM frame x inverse local inertial frame) agrees to round-off
    assert err["pos"] < 1e-12, f"{what}: FK position differs by {err['pos']:.3g} m"
    assert err["rot"] < 1e-12, f"{what}: FK rotation differs by {err['rot']:.3g}"
    assert err["pos_f"] < 1e-6, (
        f"{what}: FK position (float link frame) differs by {err['pos_f']:.3g} m"
    )
    assert err["rot_f"] < 1e-6, (
        f"{what}: FK rotation (float link frame) differs by {err['rot_f']:.3g}"
    )
    assert err["jac"] < 1e-9, f"{what}: Jacobian differs by {err['jac']:.3g} (relative)"
    assert err["g"] < 1e-6, (
        f"{what}: gravity torque differs by {err['g']:.3g} (relative to the largest)"
    )


@pytest.mark.parametrize("spec", ROBOTS)
@pytest.mark.parametrize(
    "variant",
    ["plain", "tcp_payload", "tilted_base", "yawed_base"],
)
def test_kernels_match_pybullet(spec, variant):
    tool = {} if variant == "plain" else {"tcp": TCP, "payload": PAYLOAD}
    robot = _robot(spec, **tool)
    base = {"tilted_base": T_TILTED, "yawed_base": T_YAWED}.get(variant, np.eye(4))
    Q = _configs(robot)
    with Twin() as tw:
        name = tw.add_robot(robot, base)
        np.testing.assert_allclose(tw.T_world_base(name), base)
        # the kernels' gravity in the base frame is the world's gravity rotated into it
        errs = _compare(tw, name, robot, Q, g_base=base[:3, :3].T @ G)
    _assert_close(errs, f"{spec} {variant}")


@pytest.mark.parametrize("spec", ROBOTS)
def test_tilted_base_gravity_is_not_the_upright_one(spec):
    """Guard against a twin that ignores the base orientation: tilted torques differ."""
    robot = _robot(spec, payload=PAYLOAD)
    q = _configs(robot, n=1)[0]
    with Twin() as tw:
        tw.add_robot(robot, T_TILTED, name="tilted")
        g_tilted = tw.gravity_torque("tilted", q)
    g_up = robot.gravity_torque(q)[0]
    assert np.abs(g_tilted - g_up).max() > 0.05 * np.abs(g_up).max()


def _strip_world(text: str, base_dir: Path) -> str:
    """The KR URDF without its ``world`` root: ``base_link`` (rotated inertial) becomes the root."""
    text = re.sub(r'<link name="world">.*?</link>', "", text, flags=re.S)
    text = re.sub(r'<joint name="world-base_link".*?</joint>', "", text, flags=re.S)
    return text.replace('filename="meshes/', f'filename="{base_dir}/meshes/')


@pytest.mark.parametrize("path", [KR800, KR560], ids=["kr800", "kr560"])
def test_root_with_rotated_inertial_frame(tmp_path, path):
    """PyBullet's base frame is the root's inertial frame (rotated here); the twin converts."""
    f = tmp_path / "noworld.urdf"
    f.write_text(_strip_world(path.read_text(), path.parent))
    robot = load_robot(f, tcp=TCP, payload=PAYLOAD)
    assert robot.model.root == "base_link"
    inertia = robot.model.links["base_link"].inertial.inertia
    assert np.abs(inertia - np.diag(np.diag(inertia))).max() > 0.01  # principal axes rotated
    Q = _configs(robot, n=100)
    with Twin() as tw:
        tw.add_robot(robot, T_TILTED, name="r")
        errs = _compare(tw, "r", robot, Q, g_base=T_TILTED[:3, :3].T @ G)
    _assert_close(errs, "root base_link")


def test_jacobian_local_position_convention(tmp_path):
    """calculateJacobian's localPosition: from the link frame origin, along the inertial axes.

    The tool link gets a 5 kg inertial offset by 0.37 m and rotated. The twin's Jacobian
    must equal (a) the kernel's and (b) central finite differences of the twin's own TCP
    pose, while PyBullet's Jacobian with the TCP passed as-is (link axes), or read as an
    offset from the COM, misses (b) clearly.
    """
    text = KR800.read_text().replace('filename="meshes/', f'filename="{KR800.parent}/meshes/')
    text, n = re.subn(
        r'(<link name="tool0">\s*<inertial>\s*(?:<!--.*?-->\s*)?)<origin[^>]*/>\s*<mass value="[^"]*"\s*/>',
        r'\1<origin xyz="0.1 -0.2 0.3" rpy="0.4 0.5 0.6" /><mass value="5.0" />',
        text,
        flags=re.S,
    )
    assert n == 1
    f = tmp_path / "offset_inertial.urdf"
    f.write_text(text)
    robot = load_robot(f, tcp=TCP)
    Q = _configs(robot, n=20, seed=5)
    with Twin() as tw:
        tw.add_robot(robot, T_YAWED, name="r")
        errs = _compare(tw, "r", robot, Q, g_base=T_YAWED[:3, :3].T @ G)
        _assert_close(errs, "offset tool inertial")
        e = tw._robots["r"]
        R_li = make_transform(rpy=(0.4, 0.5, 0.6))[:3, :3]
        np.testing.assert_allclose(e.R_tool_inertial, R_li, atol=1e-7)
        h = 1e-6
        com = np.array([0.1, -0.2, 0.3])
        worst, best_naive, best_com = 0.0, np.inf, np.inf
        for q in Q:
            q = np.clip(q, robot.lower + 2 * h, robot.upper - 2 * h)
            J = tw.jacobian("r", q)
            Jfd = np.zeros((3, 6))
            for k in range(6):
                dq = np.zeros(6)
                dq[k] = h
                Jfd[:, k] = (tw.tcp_pose("r", q + dq)[:3, 3] - tw.tcp_pose("r", q - dq)[:3, 3]) / (
                    2 * h
                )
            qf = tw._q_lists(e, q)
            J_naive = tw._jacobian_local(e, qf, TCP)  # TCP in link axes, as the style note reads
            J_com = tw._jacobian_local(e, qf, R_li.T @ (np.array(TCP) - com))  # from the COM
            worst = max(worst, float(np.abs(J[:3] - Jfd).max()))
            best_naive = min(best_naive, float(np.abs(J_naive[:3] - Jfd).max()))
            best_com = min(best_com, float(np.abs(J_com[:3] - Jfd).max()))
    assert worst < 1e-7
    assert best_naive > 0.02
    assert best_com > 0.02


def test_payload_urdf_copy(tmp_path):
    """The URDF PyBullet loads: absolute mesh paths, payload link, original untouched."""
    plain = load_robot(KR800)
    assert pybullet_urdf(plain, tmp_path) == plain.model.path  # nothing to change
    robot = load_robot(KR800, payload=PAYLOAD)
    out = pybullet_urdf(robot, tmp_path)
    assert out.parent == tmp_path
    copy = load_robot(out, tool_link=robot.tool_link)
    link = copy.model.links["casp_payload"]
    assert link.inertial.mass == 50.0
    np.testing.assert_array_equal(link.inertial.com, [0.0, 0.0, 0.2])
    for lk in copy.model.links.values():
        for g in lk.collisions:
            assert Path(g.params[0]).is_absolute() and Path(g.params[0]).is_file()
    # the kernels see the same total mass (the copy models the payload as a link)
    assert copy.mass_total == pytest.approx(robot.mass_total, rel=1e-12)


def _cell_dict(model: str, tool_link: str) -> dict:
    tool = {"name": "jaw", "mass_kg": 80.0, "com_m": [0.0, 0.0, 0.15], "tcp_m": [0.0, 0.02, 0.35]}
    return {
        "metadata": {"name": "test_cell"},
        "field": {
            "length_m": 7.0,
            "width_m": 2.5,
            "surface_z_m": 0.1,
            "thickness_m": 0.3,
            "slot_pitch_m": [0.25, 0.25],
            "slot_offset_m": [0.125, 0.125],
        },
        "robots": [
            {
                "name": "left",
                "model": model,
                "base": {"xyz_m": [1.5, -0.8, 0.0], "yaw_deg": 0.0},
                "tool": tool,
                "home_deg": [0, -90, 90, 0, 45, 0],
                "tool_link": tool_link,
            },
            {
                "name": "right",
                "model": model,
                "base": {"xyz_m": [5.5, -0.8, 0.0], "yaw_deg": 120.0},
                "tool": tool,
                "home_deg": [10, -80, 100, 30, -45, 20],
                "tool_link": tool_link,
            },
            # hanging 1.0 m above the field's top surface at its centre, facing +y
            {
                "name": "above",
                "model": model,
                "base": {"xyz_m": [3.5, 1.25, 1.1], "yaw_deg": 90.0},
                "tool": tool,
                "home_deg": [0, -90, 90, 0, 0, 0],
                "tool_link": tool_link,
            },
        ],
    }


def _stl_vertices(path: str) -> np.ndarray:
    data = Path(path).read_bytes()
    n = int(np.frombuffer(data, "<u4", 1, 80)[0])
    tri = np.frombuffer(
        data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), n, 84
    )
    return tri["v"].reshape(-1, 3).astype(float)


def test_load_cell_field_and_robots():
    cell = Cell.from_dict(_cell_dict("kr800_r2800_2", "tool0"), source="test_cell")
    # a plain URDF is not a bundled model: give the robots explicitly
    given = {
        pl.name: load_robot(
            KR800,
            tool_link=pl.tool_link,
            tcp=pl.tool.tcp,
            payload=Payload(pl.tool.mass, pl.tool.com),
        )
        for pl in cell.robots
    }
    with Twin() as tw:
        robots = tw.load_cell(cell, robots=given)
        assert tw.robot_names == ("left", "right", "above")
        for pl in cell.robots:
            r = robots[pl.name]
            assert r is given[pl.name]
            np.testing.assert_allclose(tw.T_world_base(pl.name), cell.T_cell_base(pl.name))
            q = np.array(pl.home_q)
            # the twin starts at home: its current TCP pose is the kernel's FK at home
            T = tw.tcp_pose(pl.name)
            np.testing.assert_allclose(T, r.fk(q)[0], atol=1e-6)
            g = tw.gravity_torque(pl.name, q)
            np.testing.assert_allclose(g, r.gravity_torque(q)[0], atol=1e-6 * np.abs(g).max())
        # the field: a box whose top is at surface_z; the hanging robot's base is the
        # lowest part of it, 1.0 m above, less the depth of its base mesh below z = 0
        base_geo = robots["above"].model.links["base_link"].collisions[0]
        v = _stl_vertices(base_geo.params[0]) @ base_geo.origin[:3, :3].T + base_geo.origin[:3, 3]
        pts = tw.closest_points("above", FIELD, 2.0)
        best = min(pts, key=lambda c: c.distance)
        assert best.link_a == "base_link" and best.link_b == FIELD
        # PyBullet's convex hull of the mesh carries a ~1 mm collision margin
        assert best.distance == pytest.approx(1.0 + v[:, 2].min(), abs=2e-3)
        assert best.position_on_b[2] == pytest.approx(0.1, abs=1e-9)
        np.testing.assert_allclose(best.normal_on_b, [0, 0, 1], atol=1e-9)
        # the field's footprint: [0, 7] x [0, 2.5]; the robots outside it at y = -0.8 stand
        # 0.8 m minus their base's half-width off its long edge
        for name in ("left", "right"):
            near = min(tw.closest_points(name, FIELD, 1.0), key=lambda c: c.distance)
            assert near.position_on_b[1] == pytest.approx(0.0, abs=1e-6)
            assert 0.0 < near.distance < 0.8
        assert tw.closest_points("left", "right", 0.5) == []  # 4 m apart, folded arms


def test_closest_points_overlap():
    robot = load_robot(KR800)
    with Twin() as tw:
        tw.add_robot(robot, name="a")
        tw.add_robot(robot, make_transform((0.05, 0.0, 0.0)), name="b")
        tw.add_robot(robot, make_transform((20.0, 0.0, 0.0)), name="far")
        assert min(c.distance for c in tw.closest_points("a", "b", 0.0)) < 0.0
        assert tw.closest_points("a", "far", 5.0) == []
        with pytest.raises(InputError, match="distance must be a finite number >= 0 m"):
            tw.closest_points("a", "b", -1.0)
        with pytest.raises(InputError, match="no clamping field"):
            tw.closest_points("a", FIELD, 1.0)


def test_bundled_cell():
    if not TITAN_YAML.is_file():
        pytest.skip(
            "bundled kr1000_titan not registered yet (urdf/kr1000_titan/robot.yaml missing)"
        )
    cell = load_cell(REPO / "scenes" / "dual_cell.yaml")
    with Twin() as tw:
        robots = tw.load_cell(cell)
        for pl in cell.robots:
            q = np.array(pl.home_q)
            r = robot_for_placement(pl)
            np.testing.assert_allclose(tw.tcp_pose(pl.name), r.fk(q)[0], atol=1e-6)
            J = r.jacobian(q)[0]
            np.testing.assert_allclose(tw.jacobian(pl.name, q), J, atol=1e-9 * np.abs(J).max())
            g = tw.gravity_torque(pl.name, q)
            np.testing.assert_allclose(
                g, robots[pl.name].gravity_torque(q)[0], atol=1e-6 * np.abs(g).max()
            )


def test_twin_errors():
    robot = load_robot(KR800)
    with Twin() as tw:
        tw.add_robot(robot, name="a")
        with pytest.raises(InputError, match="robot 'b' is not in the twin; robots: a"):
            tw.tcp_pose("b")
        with pytest.raises(InputError, match="robot name 'a' is already used"):
            tw.add_robot(robot, name="a")
        with pytest.raises(InputError, match="base_T: rotation part must be a proper rotation"):
            tw.add_robot(robot, np.diag([1.0, 1.0, -1.0, 1.0]), name="mirrored")
        with pytest.raises(InputError, match=r"q\[2\] must be a finite number"):
            tw.jacobian("a", [0, 0, np.nan, 0, 0, 0])
        with pytest.raises(InputError, match="must have 6 joint angles"):
            tw.gravity_torque("a", [0, 0, 0, 0, 0])
        with pytest.raises(InputError, match=r"q\[1\] \(joint_2\) = .* is outside its range"):
            tw.set_q("a", [0, 1.0, 0, 0, 0, 0])
    assert tw.cid == -1
    tw.close()  # idempotent


def test_load_cell_unknown_model():
    cell = Cell.from_dict(_cell_dict("no_such_robot", "tool0"))
    with Twin() as tw, pytest.raises(ModelError, match="no such URDF file and no bundled robot"):
        tw.load_cell(cell)
