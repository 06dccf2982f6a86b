"""Figure 3 heatmaps: `casp map heatmap` against compute_slice and hand checks; exit codes."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, TITAN_AVAILABLE

from casp_twin.cli import main
from casp_twin.errors import InputError
from casp_twin.forcemap.heatmap import load_slice_spec, slice_extent, tool_direction
from casp_twin.forcemap.slices import compute_slice
from casp_twin.kernels.ik import LABELS
from casp_twin.models.poses import pose_matrix

pytestmark = pytest.mark.skipif(not TITAN_AVAILABLE, reason="bundled kr1000_titan missing")

SPEC = str(ROOT / "scenes" / "maps" / "figure3.yaml")
ABC = (-90.0, 0.0, 180.0)
STEP = 0.05


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return rows


@pytest.fixture(scope="module")
def titan():
    from casp_twin.models.robot import load_robot

    return load_robot("kr1000_titan")


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("hm")
    png, grid = d / "fig.png", d / "grid.csv"
    opts = ["--step", STEP, "--component", "fz+", "--out", png, "--csv", grid]
    argv = ["map", "heatmap", SPEC, *opts]
    rc = main([str(a) for a in argv])
    assert rc == 0
    return png, read_csv(grid)


@pytest.fixture(scope="module")
def reference(titan):
    ext = slice_extent(titan, ABC, "reach", STEP)
    cell, name = load_slice_spec(SPEC).load_cell()
    return compute_slice(titan, 1.30, ABC, "fz+", step=STEP, extent=ext, cell=cell, robot_name=name)


def test_spec_reads_figure3():
    s = load_slice_spec(SPEC)
    assert s.robot == "kr1000_titan"
    assert s.heights == (1.30,) and s.orientations == (ABC,)
    assert s.component == "fz+" and s.step == 0.01 and s.workspace == "reach"
    assert s.branches is None
    cell, name = s.load_cell()
    assert name == "robot_1" and cell.robot(name).model == "kr1000_titan"


def test_csv_equals_compute_slice(base_run, reference):
    _, rows = base_run
    sl = reference
    assert list(rows[0]) == ["x", "y", "value", "branch", "limiting_joint", "status"]
    assert len(rows) == sl.x.size * sl.y.size
    st = np.where(sl.excluded, "collision", np.where(sl.branch >= 0, "reachable", "unreachable"))
    np.testing.assert_array_equal([r["status"] for r in rows], st.ravel())
    assert {r["status"] for r in rows} == {"collision", "reachable", "unreachable"}
    X, Y = np.meshgrid(sl.x, sl.y)
    np.testing.assert_allclose([float(r["x"]) for r in rows], X.ravel(), atol=1e-6)
    np.testing.assert_allclose([float(r["y"]) for r in rows], Y.ravel(), atol=1e-6)
    np.testing.assert_array_equal([float(r["value"]) for r in rows], sl.value.ravel())
    br = [LABELS.index(r["branch"]) if r["branch"] else -1 for r in rows]
    np.testing.assert_array_equal(br, sl.branch.ravel())
    lj = [int(r["limiting_joint"]) - 1 if r["limiting_joint"] else -1 for r in rows]
    np.testing.assert_array_equal(lj, sl.limiting.ravel())
    assert max(float(r["value"]) for r in rows) == pytest.approx(35000, rel=0.03)


def test_csv_hand_checks(base_run, titan):
    _, rows = base_run
    # the grid's corners: far past the reach (> 4 m from the base) -> 0 and no branch
    far = [r for r in rows if math.hypot(float(r["x"]), float(r["y"])) > 4.0]
    assert far
    for r in far:
        assert float(r["value"]) == 0.0 and r["branch"] == "" and r["limiting_joint"] == ""
    # a reachable point: the best over every IK branch of the per-axis capacity, by hand
    r = next(r for r in rows if abs(float(r["x"]) - 2.0) < 1e-9 and abs(float(r["y"]) - 0.5) < 1e-9)
    sols = titan.ik(pose_matrix([2.0, 0.5, 1.30], ABC))
    caps = titan.capacity(np.array([q for q, _ in sols])).cap[:, 2]
    assert float(r["value"]) == pytest.approx(caps.max(), rel=1e-9)
    # wrist flip / no-flip tie for a pull through the wrist centre: any branch at the maximum
    assert r["branch"] in {b for (_, b), c in zip(sols, caps, strict=True) if c >= caps.max() * (1 - 1e-9)}
    assert 1 <= int(r["limiting_joint"]) <= 6


def test_collision_excluded_points_by_hand(base_run, titan, reference):
    """A point marked ``collision``: the IK reaches it, and FCL on every pair (the plain path)
    finds every one of its configurations inside the limits closer than 0.02 m to the robot's
    own links, the floor or the field. Its neighbours marked reachable have a free one."""
    from casp_twin.engines.collision import ConfigFilter

    _, rows = base_run
    cell, name = load_slice_spec(SPEC).load_cell()
    world = ConfigFilter(titan, cell, name).world
    bad = [r for r in rows if r["status"] == "collision"]
    assert len(bad) > 10
    for r in bad[:: max(1, len(bad) // 6)]:
        assert float(r["value"]) == 0.0 and r["branch"] == ""
        sols = titan.ik(pose_matrix([float(r["x"]), float(r["y"]), 1.30], ABC))
        assert sols
        assert not any(world.brute_force_valid(name, q) for q, _ in sols)
    good = [r for r in rows if r["status"] == "reachable" and math.hypot(float(r["x"]), float(r["y"])) < 1.5]
    for r in good[:: max(1, len(good) // 6)]:
        iy = int(np.argmin(np.abs(reference.y - float(r["y"]))))
        ix = int(np.argmin(np.abs(reference.x - float(r["x"]))))
        assert world.brute_force_valid(name, reference.q[iy, ix])


def test_png_written(base_run):
    png, _ = base_run
    data = Path(png).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 800
    assert img[..., :3].std() > 0.05  # not a blank canvas
    # the collision-excluded cells in their own colour (#f4a6c8), apart from 0 kN and grey
    pink = np.all(np.abs(img[..., :3] - np.array([0xF4, 0xA6, 0xC8]) / 255) < 0.02, axis=-1)
    assert pink.sum() > 500


def test_tool_direction():
    # A, B, C = -90, 0, 180: the tool's z points straight down
    np.testing.assert_allclose(tool_direction("fz+", ABC), [0, 0, -1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(tool_direction("fz-", ABC), [0, 0, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(tool_direction("tc+", (0, 0, 0)), [0, 0, 0, 0, 0, 1], atol=1e-12)


def test_tool_frame_fz_minus_equals_base_fz_plus(tmp_path, capsys, reference):
    grid = tmp_path / "tool.csv"
    rc, out, err = run(
        capsys,
        "map",
        "heatmap",
        SPEC,
        "--step",
        STEP,
        "--frame",
        "tool",
        "--component",
        "fz-",
        "--out",
        tmp_path / "t.png",
        "--csv",
        grid,
    )
    assert rc == 0, err
    assert "tool frame" in out and "peak" in out
    vals = np.array([float(r["value"]) for r in read_csv(grid)])
    ref = reference.value.ravel()
    np.testing.assert_allclose(vals, ref, rtol=1e-9, atol=1e-6)
    assert np.count_nonzero(ref) > 1000


def test_cli_prints_peak_and_files(base_run, capsys, tmp_path):
    png = tmp_path / "a.png"
    rc, out, err = run(
        capsys, "map", "heatmap", SPEC, "--step", 0.1, "--abc=-90,0,180", "--z", 1.3, "--out", png
    )
    assert rc == 0, err
    assert "peak" in out and "kN at (x, y) =" in out and f"wrote {png}" in out
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--component", "fq+"], "--component must be one of"),
        (["--abc", "1,2"], "--abc must be 3"),
        (["--abc", "1,x,3"], "--abc[1] must be a number"),
        (["--frame", "world"], "invalid choice"),
        (["--branch", "sideways"], "--branch must be"),
        (["--step", "0"], "--step must be > 0"),
    ],
)
def test_bad_options_exit_2_one_line(capsys, tmp_path, argv, needle):
    rc, out, err = run(capsys, "map", "heatmap", SPEC, *argv, "--out", tmp_path / "x.png")
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "x.png").exists()


def test_missing_spec_and_sqlite_map_exit_2(capsys, tmp_path):
    rc, _, err = run(capsys, "map", "heatmap", tmp_path / "nope.yaml", "--out", tmp_path / "x.png")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not found" in err
    db = tmp_path / "titan.sqlite"
    db.write_bytes(b"SQLite format 3\x00")
    rc, _, err = run(capsys, "map", "heatmap", db, "--out", tmp_path / "x.png")
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "not a readable casp force map" in err  # maps are supported now (tests/test_forcemap.py)


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("step_m", "-0.01", "step_m must be > 0 m, got -0.01"),
        ("workspace", "everywhere", "workspace must be 'reach' or a half-width"),
        ("component", "fw+", "component must be one of"),
        ("heights_m", "[]", "heights_m must list at least one"),
    ],
)
def test_bad_spec_names_file_field_value(tmp_path, field, value, needle):
    text = Path(SPEC).read_text()
    lines = [f"{field}: {value}" if ln.startswith(f"{field}:") else ln for ln in text.splitlines()]
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "\n".join(
            ln.replace("../dual_cell.yaml", str(ROOT / "scenes" / "dual_cell.yaml")) for ln in lines
        )
    )
    with pytest.raises(InputError) as e:
        load_slice_spec(bad)
    msg = str(e.value)
    assert msg.startswith(str(bad)) and needle in msg and "\n" not in msg, msg
