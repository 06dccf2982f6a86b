"""The job runner across server lives: a server killed with SIGKILL leaves no worker behind, and
the restarted server finds its runs and marks the one that was running interrupted."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

SERVER = """
import sys, uvicorn
from casp_twin.serve.app import create_app
app = create_app(sys.argv[1], allow_test_kinds=True)
if sys.argv[3] == "submit":
    app.state.runner.submit("sleep", "name: x\\n", "long job", {"seconds": 120})
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[2]), log_level="warning", access_log=False)
"""


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(ws: Path, port: int, submit: bool) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", SERVER, str(ws), str(port), "submit" if submit else "-"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t_end = time.time() + 60
    while time.time() < t_end:
        try:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/jobs", timeout=1).read()
            return p
        except OSError:
            if p.poll() is not None:
                raise AssertionError(p.stderr.read().decode()) from None
            time.sleep(0.1)
    p.kill()
    raise AssertionError("the server did not start")


def _get(port: int, path: str):
    return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5).read())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_server_leaves_no_orphan_and_the_restart_marks_the_job_interrupted(tmp_path):
    ws = tmp_path / "ws"
    port = _port()
    srv = _start(ws, port, submit=True)
    try:
        t_end = time.time() + 30
        while time.time() < t_end:
            jobs = _get(port, "/api/jobs")
            if jobs and jobs[0]["state"] == "running":
                break
            time.sleep(0.1)
        job = jobs[0]
        assert job["state"] == "running" and _alive(job["pid"])
        os.kill(srv.pid, signal.SIGKILL)  # no cleanup runs in the server
        srv.wait()
        t_end = time.time() + 10
        while _alive(job["pid"]) and time.time() < t_end:
            time.sleep(0.05)
        assert not _alive(job["pid"]), "the worker outlived the killed server"
    finally:
        if srv.poll() is None:
            srv.kill()
    port = _port()
    srv = _start(ws, port, submit=False)
    try:
        j = _get(port, f"/api/jobs/{job['id']}")
        assert j["state"] == "interrupted" and "re-run it" in j["error"] and j["motion"] == "long job"
        html = urllib.request.urlopen(f"http://127.0.0.1:{port}/jobs/{job['id']}", timeout=5).read().decode()
        assert 'id="btn-rerun"' in html
        req = urllib.request.Request(f"http://127.0.0.1:{port}/api/jobs/{job['id']}/rerun", method="POST", data=b"")
        new = json.loads(urllib.request.urlopen(req, timeout=5).read())
        assert new["rerun_of"] == job["id"] and new["state"] == "queued"
        t_end = time.time() + 30
        while _get(port, f"/api/jobs/{new['id']}")["state"] != "running" and time.time() < t_end:
            time.sleep(0.1)
        pid = _get(port, f"/api/jobs/{new['id']}")["pid"]
        srv.send_signal(signal.SIGTERM)  # a stopped server stops its workers and marks them interrupted
        srv.wait(20)
        assert not _alive(pid)
        state = json.loads((ws / "jobs" / new["id"] / "job.json").read_text())["state"]
        assert state == "interrupted"
    finally:
        if srv.poll() is None:
            srv.kill()


def test_jobs_beyond_the_bound_wait_in_the_queue(tmp_path):
    from casp_twin.serve.jobs import JobRunner
    from casp_twin.serve.workspace import Workspace

    ws = Workspace(tmp_path / "ws")
    r = JobRunner(ws, "cell.yaml", max_running=1, max_queued=4, allow_test_kinds=True, poll_s=0.05)
    r.start()
    try:
        a = r.submit("sleep", "name: a\n", "a", {"seconds": 0.6})
        b = r.submit("sleep", "name: b\n", "b", {"seconds": 0.1})
        seen_both = False
        t_end = time.time() + 30
        while time.time() < t_end:
            sa, sb = ws.read_job(a["id"])["state"], ws.read_job(b["id"])["state"]
            seen_both |= sa == "running" and sb == "running"
            if sa == sb == "done":
                break
            time.sleep(0.02)
        assert (sa, sb) == ("done", "done") and not seen_both
        ja, jb = ws.read_job(a["id"]), ws.read_job(b["id"])
        assert jb["started"] >= ja["finished"] - 0.2  # b started after a ended
    finally:
        r.stop()
