"""Preview (casp_twin.engines.preview): the static HTML written headless with no external URL, its
scene decoded and checked against the cell and PyBullet, the live server bound to 127.0.0.1."""

import base64
import math
import re
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from casp_twin.engines import preview as pv
from casp_twin.errors import CaspError, InputError
from casp_twin.models.cell import BUNDLED_CELL, load_cell
from casp_twin.models.robot import load_robot, robot_for_placement
from casp_twin.models.urdf import make_transform

KR800 = str(Path(__file__).resolve().parent.parent / "urdf" / "kr800_r2800_2" / "kr800_r2800_2.urdf")


@pytest.fixture(scope="module")
def cell():
    return load_cell(BUNDLED_CELL)


@pytest.fixture(scope="module")
def robots(cell):
    return {p.name: robot_for_placement(p) for p in cell.robots}


def _commands(html: str) -> list[dict]:
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def _scene(cell, robots, q1):
    vis = pv.recording_visualizer()
    scene = {
        "robot": "robot_1",
        "q": {"robot_1": q1[0].tolist()},
        "fixtures": [{"center": [2.0, 0.76, 0.15], "size": [0.3, 0.3, 0.3], "yaw": 0.0}],
        "specimens": [{"p0": [2.0, 0.76, 0.3], "p1": [2.0, 0.76, 1.3], "radius": 0.01}],
        "load_line": [[2.0, 0.76, 1.3], [2.0, 0.76, 1.4]],
        "force": {"origin": [2.0, 0.76, 1.3], "vector": [0, 0, 0.5]},
        "T_cell_start": np.eye(4).tolist(),
    }
    pv.dryrun_scene(vis, cell, robots, scene, t=np.linspace(0, 4.0, q1.shape[0]), q=q1, fps=10)
    return vis


def test_static_html_headless_self_contained(cell, robots, tmp_path):
    home = np.array(robots["robot_1"].home)
    q1 = np.linspace(home, home + [0.6, 0.2, -0.2, 0.3, 0.4, 0.5], 41)
    vis = _scene(cell, robots, q1)
    p = pv.write_static_html(tmp_path / "preview.html", vis)
    html = p.read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert "MeshCat.Viewer" in html and len(html) > 500_000  # the viewer script is inlined
    assert pv.external_urls(html) == []
    # nothing that a browser would fetch from elsewhere
    assert not re.search(r"<script[^>]+src=", html)
    assert not re.search(r"<link[^>]+href=", html)
    # every http(s) string is one of the allowed XML namespace names
    for u in re.findall(r"https?://[^\s\"'<>()\\]+", html):
        assert u.startswith(pv.XML_NAMESPACES), u

    cmds = _commands(html)
    objs = {c["path"]: c for c in cmds if c["type"] == "set_object"}
    tfs = {c["path"]: np.array(c["matrix"]).reshape(4, 4).T for c in cmds if c["type"] == "set_transform"}
    # both robots, every link with geometry
    for name, r in robots.items():
        for link, lk in r.model.links.items():
            for k in range(len(lk.visuals or lk.collisions)):
                assert f"/meshcat/robots/{name}/{link}/g{k}" in objs
    field = objs["/meshcat/cell/field"]["object"]["geometries"][0]
    assert field["type"] == "BoxGeometry"
    assert (field["width"], field["height"], field["depth"]) == pytest.approx((7.0, 2.5, 0.3))
    np.testing.assert_allclose(tfs["/meshcat/cell/field"][:3, 3], [3.5, 1.25, -0.15])
    assert "/meshcat/objects/fixture_0" in objs and "/meshcat/objects/specimen_0" in objs
    assert "/meshcat/paths/load_path" in objs and "/meshcat/paths/force/head" in objs
    anim = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anim) == 1
    clips = {a["path"]: a["clip"] for a in anim[0]["animations"]}
    assert "/meshcat/robots/robot_1/link_6" in clips
    assert "/meshcat/robots/robot_2/link_6" not in clips  # the parked robot does not move
    track = clips["/meshcat/robots/robot_1/link_6"]["tracks"][0]
    assert len(track["keys"]) == 41  # 4 s at 10 fps, both ends


def test_link_poses_against_pybullet(cell, robots):
    from casp_twin.engines.twin import Twin

    r = robots["robot_1"]
    q = np.array([0.4, -1.2, 1.9, 0.3, 0.8, -0.6])
    T_cb = cell.T_cell_base("robot_1")
    poses = pv.link_poses(r, T_cb, q)
    with Twin() as tw:
        name = tw.add_robot(r, name="r")
        T_tcp = tw.tcp_pose(name, q)
    np.testing.assert_allclose(poses[r.tool_link] @ make_transform(r.tcp), T_cb @ T_tcp, atol=1e-9)
    np.testing.assert_allclose(poses["base_link"], T_cb @ r.chain.link_frames["base_link"][1], atol=1e-12)


def test_stl_meshes_robot(tmp_path):
    r = load_robot(KR800)
    vis = pv.recording_visualizer()
    sc = pv.Scene(vis)
    sc.add_robot("kr800", r, np.eye(4), np.zeros(6))
    html = pv.static_html(vis)
    cmds = _commands(html)
    geoms = [c["object"]["geometries"][0] for c in cmds if c["type"] == "set_object"]
    stl = [g for g in geoms if g.get("format") == "stl"]
    n_mesh = sum(1 for lk in r.model.links.values() for g in (lk.visuals or lk.collisions) if g.kind == "mesh")
    assert n_mesh > 0 and len(stl) == n_mesh
    assert pv.external_urls(html) == []


def test_external_urls_detected_and_refused(cell, robots, tmp_path):
    assert pv.external_urls('<img src="https://example.com/a.png">') == ["https://example.com/a.png"]
    assert pv.external_urls("ws http://127.0.0.1:7000/static/ ok") == []

    class Bad:
        window = None

        def static_html(self):
            return '<script src="https://cdn.example.org/three.js"></script>'

    with pytest.raises(CaspError, match="external URLs"):
        pv.write_static_html(tmp_path / "x.html", Bad())
    assert not (tmp_path / "x.html").exists()


def test_preview_timeline_compresses_load():
    class T:
        t = np.arange(0, 10.0, 1.0)
        phase = np.array(["approach"] * 3 + ["load"] * 5 + ["retreat"] * 2, dtype=object)

    out = pv.preview_timeline(T, load_preview_s=2.0)
    np.testing.assert_allclose(out[:3], [0, 1, 2])
    np.testing.assert_allclose(out[3:8], [3, 3.5, 4, 4.5, 5])
    np.testing.assert_allclose(out[8:], [6, 7])


def test_unsupported_mesh_format(tmp_path):
    from casp_twin.models.urdf import Geometry

    with pytest.raises(InputError, match="not supported by the preview"):
        pv._geometry(Geometry("mesh", (str(tmp_path / "a.ply"), (1, 1, 1)), np.eye(4)))


def _listening(port: int) -> list[str]:
    """Local addresses (hex, /proc/net/tcp{,6}) listening on ``port``."""
    out = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            parts = ln.split()
            addr, st = parts[1], parts[3]
            ip, p = addr.rsplit(":", 1)
            if st == "0A" and int(p, 16) == port:
                out.append(ip)
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_live_server_binds_localhost(cell, robots):
    vis, proc, url = pv.start_server()
    try:
        m = re.match(r"^http://127\.0\.0\.1:(\d+)/static/$", url)
        assert m, url
        web = _listening(int(m.group(1)))
        zmq_port = int(vis.window.zmq_url.rsplit(":", 1)[1])
        assert vis.window.zmq_url.startswith("tcp://127.0.0.1:")
        z = _listening(zmq_port)
        assert web and all(ip == "0100007F" for ip in web), web  # 127.0.0.1, nothing else
        assert z and all(ip == "0100007F" for ip in z), z
        pv.Scene(vis).add_cell(cell, robots)
        html = pv.static_html(vis)  # meshcat's own static_html, from the live server
        assert "MeshCat.Viewer" in html and pv.external_urls(html) == []
        assert any(c["path"] == "/meshcat/cell/field" for c in _commands(html))
    finally:
        pv.stop_server(proc)
    assert proc.poll() is not None


# --------------------------------------------------------------------------- readable preview
def _case_scene(cell, robots):
    """The case study's scene: robot_1 at the paper's start point (base (0.50, 1.56, 1.30) m
    = cell (2.00, 0.76, 1.30) m), a 25 kN pull upwards, a 12 mm specimen."""
    from casp_twin.models.poses import pose_matrix

    T = cell.T_cell_base("robot_1") @ pose_matrix((0.50, 1.56, 1.30), (-90, 0, 180))
    q0 = next(q for q, b in robots["robot_1"].ik(pose_matrix((0.50, 1.56, 1.30), (-90, 0, 180))))
    return {
        "robot": "robot_1",
        "q": {"robot_1": list(q0), "robot_2": list(cell.robot("robot_2").home_q)},
        "fixtures": [{"center": [2.0, 0.76, 0.475], "size": [0.3, 0.2, 0.95], "yaw": 0.0}],
        "specimens": [{"p0": [2.0, 0.76, 0.95], "p1": [2.0, 0.76, 1.30], "radius": 0.006}],
        "load_line": [[2.0, 0.76, 1.30], [2.0, 0.76, 1.40]],
        "force": {"origin": [2.0, 0.76, 1.30], "vector": [0, 0, 0.5], "newton": 25000.0},
        "T_cell_start": T.tolist(),
    }, q0


def _overlay_data(html: str) -> dict:
    import json

    m = re.search(r'<script type="application/json" id="casp-overlay-data">(.*?)</script>', html, re.S)
    assert m, "no overlay data"
    assert "<" not in m.group(1)  # escaped: nothing in the data can close the script element
    return json.loads(m.group(1))


@pytest.fixture(scope="module")
def case_page(cell, robots):
    scene, q0 = _case_scene(cell, robots)
    home = np.array(robots["robot_1"].home)
    Q = np.vstack([np.linspace(home, q0, 11), np.tile(q0, (10, 1)), np.linspace(q0, home, 11)])
    t_real = np.concatenate([np.linspace(0, 2, 11), 2 + np.linspace(0.2, 1200, 10), 1200 + np.linspace(0.2, 2, 11)])
    ph = np.array(["approach"] * 11 + ["load"] * 10 + ["retreat"] * 11, dtype=object)
    t_prev = t_real.copy()
    t_prev[11:21] = 2 + np.linspace(0.6, 6, 10)
    t_prev[21:] = 8 + np.linspace(0.2, 2, 11)
    vis = pv.recording_visualizer()
    pv.dryrun_scene(vis, cell, robots, scene, t=t_prev, q=Q, phase=ph, t_real=t_real)
    return pv.static_html(vis), scene, (t_prev, t_real, ph)


def test_preview_labels_force_and_overlay_data(case_page):
    html, scene, (t_prev, t_real, ph) = case_page
    d = _overlay_data(html)
    texts = [lb["text"] for lb in d["labels"]]
    assert "robot_1 (runs the test)" in texts and "robot_2 (parked)" in texts
    assert "fixture 300 x 200 mm" in texts and "specimen d 12 mm, drawn 30 mm" in texts
    assert "nominal F = 25.0 kN" in texts and "load path 100 mm" in texts
    # the timeline: one segment per phase, preview -> real time, contiguous
    tl = d["timeline"]
    assert [s["phase"] for s in tl] == ["approach", "load", "retreat"]
    assert tl[0]["p0"] == 0.0 and tl[-1]["r1"] == pytest.approx(t_real[-1])
    for a, b in zip(tl[:-1], tl[1:], strict=True):
        assert a["p1"] == b["p0"] and a["r1"] == b["r0"]
    assert tl[1]["r1"] - tl[1]["r0"] == pytest.approx(t_real[21] - t_real[11])  # the load phase's real length
    assert d["force_n"] == 25000.0
    assert 'id="casp-overlay"' in html and "V.animator.actions" in html
    cmds = _commands(html)
    # the force arrow: 20 mm per kN -> 0.5 m (shaft + head), from the start TCP upwards
    objs = {c["path"]: c for c in cmds if c["type"] == "set_object"}
    shaft = objs["/meshcat/paths/force/shaft"]["object"]["geometries"][0]["height"]
    head = objs["/meshcat/paths/force/head"]["object"]["geometries"][0]["height"]
    assert shaft + head == pytest.approx(0.5)
    # the specimen drawn at least 15 mm in radius, the tool see-through, the arm opaque
    assert objs["/meshcat/objects/specimen_0"]["object"]["geometries"][0]["radiusTop"] == pytest.approx(0.015)

    def opacity(path):
        mats = objs[path]["object"]["materials"][0]
        return mats.get("opacity", 1.0) if mats.get("transparent") else 1.0

    assert opacity("/meshcat/robots/robot_1/tool/g0") < 0.5
    assert opacity("/meshcat/robots/robot_1/link_3/g0") == 1.0
    assert opacity("/meshcat/robots/robot_2/tool/g0") == 1.0
    color = {n: objs[f"/meshcat/robots/{n}/link_3/g0"]["object"]["materials"][0]["color"] for n in ("robot_1", "robot_2")}
    assert color == {"robot_1": 0xF28C28, "robot_2": 0xB0B0B0}  # the working robot in KUKA orange


def test_default_camera_frames_working_robot_and_fixture(case_page, cell):
    """Project the points through meshcat's default camera (75 deg vertical field of view,
    orbiting the origin, the scene shifted by the target) at a 1400 x 900 window: the working
    robot's base and shoulder, the fixture, the specimen and the force arrow's tip are in view."""
    html, scene, _ = case_page
    cmds = _commands(html)
    shift = next(np.array(c["matrix"]).reshape(4, 4).T for c in cmds if c["type"] == "set_transform" and c["path"] == "/meshcat/robots")
    cam = next(c for c in cmds if c["type"] == "set_property" and c["path"].startswith("/Cameras/default/rotated"))
    a, b, c_ = cam["value"]
    eye = np.array([a, -c_, b])  # the rotated node maps three.js y-up to z-up
    fwd = -eye / np.linalg.norm(eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    f = 1 / math.tan(math.radians(75.0) / 2)
    aspect = 1400 / 900
    base = cell.T_cell_base("robot_1")[:3, 3]
    pts = {"base": base, "shoulder": base + [0, 0, 1.1], "fixture foot": [2.0, 0.76, 0.0], "fixture top": [2.0, 0.76, 0.95],
           "specimen": [2.0, 0.76, 1.1], "force tip": [2.0, 0.76, 1.8]}
    for name, p in pts.items():
        v = shift[:3, :3] @ np.asarray(p, float) + shift[:3, 3] - eye
        z = v @ fwd
        assert z > 0, name
        x, y = f / aspect * (v @ right) / z, f * (v @ up) / z
        assert abs(x) < 0.9 and abs(y) < 0.9, (name, x, y)
    # the target lies between the working robot and the start TCP, not at the field centre
    target = -shift[:3, 3]
    tcp = np.asarray(scene["T_cell_start"])[:3, 3]
    assert np.linalg.norm(target[:2] - 0.5 * (base[:2] + tcp[:2])) < 1e-9


@pytest.mark.slow
@pytest.mark.skipif(not any(Path(p).exists() for p in ("/usr/bin/chromium", "/usr/bin/chromium-browser")), reason="needs chromium")
def test_preview_in_headless_chromium(case_page, tmp_path):
    """The page runs in a real browser: the overlay shows a phase and the labels are placed."""
    import shutil
    import subprocess

    html, *_ = case_page
    page = tmp_path / "preview.html"
    page.write_text(html)
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    r = subprocess.run([exe, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                        "--enable-unsafe-swiftshader", "--window-size=1400,900", "--virtual-time-budget=6000",
                        "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    dom = r.stdout
    box = re.search(r'<div id="casp-overlay"[^>]*>([^<]*)</div>', dom)
    assert box and "phase: " in box.group(1) and "test time: " in box.group(1), dom[-2000:]
    shown = re.findall(r'class="casp-label" style="[^"]*display: block[^"]*"[^>]*>([^<]*)<', dom)
    assert "F = 25.0 kN" in shown and "robot_1 (runs the test)" in shown, shown
