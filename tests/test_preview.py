"""Preview (casp_twin.preview): the static HTML written headless with no external URL, its
scene decoded and checked against the cell and PyBullet, the live server bound to 127.0.0.1."""

import base64
import re
from pathlib import Path

import numpy as np
import pytest
import umsgpack

from casp_twin import preview as pv
from casp_twin.cell import BUNDLED_CELL, load_cell
from casp_twin.errors import CaspError, InputError
from casp_twin.robot import load_robot, robot_for_placement
from casp_twin.urdf import make_transform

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
    from casp_twin.twin import Twin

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
    from casp_twin.urdf import Geometry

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
