"""casp serve against the real pipeline (slow: a real placement and a real dry run): the API's
placement is ``casp place --json``'s, and docs/api_example.py takes the case study to GO."""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")

from casp_twin import cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CELL = ROOT / "scenes" / "dual_cell.yaml"
CASE = ROOT / "scenes" / "motions" / "tensile_25kN.yaml"


def test_the_docs_script_is_the_one_in_docs_api_md():
    code = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(encoding="utf-8"), re.S).group(1)
    assert (ROOT / "docs" / "api_example.py").read_text(encoding="utf-8") == code


@pytest.mark.slow
@pytest.mark.parametrize(("motion", "flags", "options"), [
    ("tensile_25kN", [], {}),
    ("tensile_25kN", ["--prefer", "3.0,0.5", "--safety", "1.1", "--snap"], {"prefer": [3.0, 0.5], "safety": 1.1, "snap": True}),
    ("tensile_60kN", [], {}),
    ("tensile_60kN_shared", [], {}),
    ("tensile_60kN_shared", ["--margin", "0.05", "--robot", "robot_2"], {"margin": "0.05", "robot": ["robot_2"]}),
])
def test_the_apis_placement_is_casp_place_json(tmp_path, motion, flags, options):
    from fastapi.testclient import TestClient

    from casp_twin.serve.app import create_app

    path = ROOT / "scenes" / "motions" / f"{motion}.yaml"
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["place", "--cell", str(CELL), "--motion", str(path), "--json", *flags])
    ref = json.loads(out.getvalue())
    with TestClient(create_app(tmp_path / "ws"), base_url="http://127.0.0.1") as c:
        job = c.post("/api/place", json={"yaml": path.read_text(encoding="utf-8"), "options": options}).json()
        assert job["options"] == options
        t_end = time.time() + 900
        while c.get(f"/api/jobs/{job['id']}").json()["state"] in ("queued", "running") and time.time() < t_end:
            time.sleep(0.5)
        j = c.get(f"/api/jobs/{job['id']}").json()
        assert j["state"] == "done", j
        got = c.get(f"/api/jobs/{job['id']}/placement").json()
    assert (rc == 0) == ref["feasible"] == got["feasible"] == j["feasible"]
    for key in ("min_margin", "robot", "robots", "fixture_point", "limiting_joint", "branch", "start_pose_cell", "safety"):
        if key in ref:
            assert got[key] == ref[key], key
    assert [s["change"] for s in got.get("suggestions", [])] == [s["change"] for s in ref.get("suggestions", [])]


@pytest.mark.slow
def test_the_docs_script_runs_the_case_study_to_go(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = subprocess.Popen([sys.executable, "-m", "casp_twin.cli", "serve", "--port", str(port), "--workspace", str(tmp_path / "ws")],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        line = srv.stdout.readline().decode()
        assert line.startswith(f"casp serve: http://127.0.0.1:{port}/")
        time.sleep(1.0)
        r = subprocess.run([sys.executable, str(ROOT / "docs" / "api_example.py"), str(CASE), f"http://127.0.0.1:{port}"],
                           capture_output=True, text=True, timeout=1200)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "valid: tensile_25kN" in r.stdout and "placement: feasible True" in r.stdout and "dry run: GO" in r.stdout
        jid = re.search(r"/jobs/([0-9a-f-]+);", r.stdout).group(1)
        report = (tmp_path / "ws" / "jobs" / jid / "out" / "report.md").read_text(encoding="utf-8")
        assert next(ln for ln in report.splitlines() if ln.startswith("**")).startswith("**GO**")
    finally:
        srv.terminate()
        srv.wait(20)


@pytest.mark.slow
@pytest.mark.parametrize("motion", ["tensile_25kN", "tensile_60kN_shared"])
def test_a_dry_run_jobs_verdict_is_its_reports(tmp_path, motion):
    """One robot and two robots, entered and run the same way: the job's verdict is the report's."""
    from fastapi.testclient import TestClient

    from casp_twin.serve.app import create_app

    app = create_app(tmp_path / "ws")
    with TestClient(app, base_url="http://127.0.0.1") as c:
        job = c.post("/api/jobs", json={"example": motion, "kind": "dryrun"}).json()
        t_end = time.time() + 1200
        while c.get(f"/api/jobs/{job['id']}").json()["state"] in ("queued", "running") and time.time() < t_end:
            time.sleep(1)
        j = c.get(f"/api/jobs/{job['id']}").json()
        assert j["state"] == "done", j
        report = c.get(f"/api/jobs/{job['id']}/files/report.md").text
        first = next(ln for ln in report.splitlines() if ln.startswith("**"))
        assert first.startswith(f"**{j['verdict']}**") and j["verdict"] == "GO"
        page = c.get(f"/jobs/{job['id']}").text
        assert 'id="preview"' in page and 'class="krl"' in page and "setup.png" in page
        names = {f["name"] for f in j["files"]}
        assert {"report.md", "preview.html", "placement.json"} <= names
