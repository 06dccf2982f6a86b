"""The job runner: each job a worker process, a bounded number at once, the rest queued.

A job is ``queued`` -> ``running`` -> ``done`` | ``failed`` | ``cancelled``; a job that was
running when the server stopped (or was killed) is ``interrupted`` at the next start and can be
re-run. The state lives in the workspace (``job.json``, atomic writes), so a restarted server
finds every job.

Workers are ``python -m casp_twin.serve.worker`` processes, each in its own process group (a
cancel terminates the group), started from one long-lived scheduler thread; each worker asks
the kernel to kill it when that thread's process dies (``prctl(PR_SET_PDEATHSIG)``), so a
killed server leaves no orphans, and a stopped server kills its workers' groups.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ..errors import InputError
from .workspace import TERMINAL, Workspace

KINDS = ("place", "dryrun")
#: kinds for the runner's own tests (never accepted from a request)
TEST_KINDS = ("sleep", "crash")


class BusyError(InputError):
    """More work than the bounds allow (HTTP 429)."""


class JobRunner:
    def __init__(self, ws: Workspace, cell_path, max_running: int = 1, max_queued: int = 8,
                 allow_test_kinds: bool = False, poll_s: float = 0.1) -> None:
        self.ws = ws
        self.cell_path = str(cell_path)
        self.max_running = max(1, int(max_running))
        self.max_queued = max(0, int(max_queued))
        self.allow_test_kinds = allow_test_kinds
        self.poll_s = poll_s
        self._procs: dict[str, subprocess.Popen] = {}
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        self.recover()
        self._thread = threading.Thread(target=self._loop, name="casp-jobs", daemon=True)
        self._thread.start()

    def recover(self) -> None:
        """A job left ``running`` by a stopped or killed server is ``interrupted``."""
        for job in self.ws.list_jobs():
            if job.get("state") == "running":
                self._kill_group(job.get("pgid"))
                job.update(state="interrupted", finished=time.time(), error="the server stopped while this job ran; re-run it")
                self.ws.write_job(job)

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        with self._lock:
            for jid, p in list(self._procs.items()):
                self._terminate(p)
                job = self.ws.read_job(jid)
                job.update(state="interrupted", finished=time.time(), error="the server stopped while this job ran; re-run it")
                self.ws.write_job(job)
            self._procs.clear()

    # ------------------------------------------------------------------ requests
    def submit(self, kind: str, motion_yaml: str, motion_name: str, options: dict | None = None, rerun_of: str | None = None) -> dict:
        if kind not in KINDS and not (self.allow_test_kinds and kind in TEST_KINDS):
            raise InputError(f"kind must be one of {', '.join(KINDS)}, got {kind[:40]!r}")
        with self._lock:
            waiting = sum(1 for j in self.ws.list_jobs() if j.get("state") == "queued")
            if waiting >= self.max_queued:
                raise BusyError(f"the queue is full: {waiting} jobs wait (at most {self.max_queued}, casp serve --max-queued); "
                                "cancel one or wait for one to finish")
            jid = self.ws.new_id()
            d = self.ws.jobs / jid
            d.mkdir(parents=True)
            (d / "motion.yaml").write_text(motion_yaml, encoding="utf-8")
            job = {"id": jid, "kind": kind, "state": "queued", "created": time.time(), "started": None, "finished": None,
                   "motion": motion_name, "options": options or {}, "cell": self.cell_path, "rerun_of": rerun_of,
                   "verdict": None, "feasible": None, "min_margin": None, "limiting_joint": None, "error": None}
            self.ws.write_job(job)
        self._wake.set()
        return job

    def rerun(self, jid: str) -> dict:
        old = self.ws.read_job(jid)
        text = (self.ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8")
        return self.submit(old["kind"], text, old.get("motion", ""), old.get("options"), rerun_of=jid)

    def cancel(self, jid: str) -> dict:
        with self._lock:
            job = self.ws.read_job(jid)
            if job["state"] == "queued":
                job.update(state="cancelled", finished=time.time())
                self.ws.write_job(job)
            elif job["state"] == "running":
                p = self._procs.get(jid)
                job["cancel_requested"] = True
                self.ws.write_job(job)
                if p is not None:
                    self._terminate(p)
                    self._finish(jid, p)
            return self.ws.read_job(jid)

    def running(self) -> list[str]:
        with self._lock:
            return list(self._procs)

    def pids(self) -> dict[str, int]:
        with self._lock:
            return {k: p.pid for k, p in self._procs.items()}

    # ------------------------------------------------------------------ the scheduler thread
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._tick()
            except Exception as e:  # keep scheduling; one bad job folder must not stop the rest
                print(f"casp serve: job scheduler: {type(e).__name__}: {e}", file=sys.stderr)
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def _tick(self) -> None:
        with self._lock:
            for jid, p in list(self._procs.items()):
                if p.poll() is not None:
                    self._finish(jid, p)
            free = self.max_running - len(self._procs)
            if free <= 0 or self._stop.is_set():
                return
            queued = sorted((j for j in self.ws.list_jobs() if j.get("state") == "queued"), key=lambda j: j["created"])
            for job in queued[:free]:
                self._launch(job)

    def _launch(self, job: dict) -> None:
        d = self.ws.job_dir(job["id"])
        log = open(d / "worker.log", "ab")
        env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
        try:
            p = subprocess.Popen([sys.executable, "-m", "casp_twin.serve.worker", str(d), str(os.getpid())],
                                 stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True, env=env,
                                 close_fds=True)
        finally:
            log.close()
        self._procs[job["id"]] = p
        job.update(state="running", started=time.time(), pid=p.pid, pgid=p.pid)
        self.ws.write_job(job)

    def _finish(self, jid: str, p: subprocess.Popen) -> None:
        rc = p.wait()
        self._procs.pop(jid, None)
        self._kill_group(p.pid)  # anything the worker left behind in its group
        job = self.ws.read_job(jid)
        res = self.ws.result(jid) or {}
        job["finished"] = time.time()
        job["returncode"] = rc
        if job.get("cancel_requested"):
            job["state"] = "cancelled"
        elif rc == 0 and res:
            job["state"] = "done"
            for k in ("verdict", "feasible", "min_margin", "limiting_joint", "robot", "reason"):
                if k in res:
                    job[k] = res[k]
        else:
            job["state"] = "failed"
            job["error"] = res.get("error") or f"the worker ended with exit code {rc} (worker.log)"
        self.ws.write_job(job)

    # ------------------------------------------------------------------ processes
    @staticmethod
    def _terminate(p: subprocess.Popen, grace: float = 3.0) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()

    @staticmethod
    def _kill_group(pgid) -> None:
        if isinstance(pgid, int) and pgid > 1:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, signal.SIGKILL)


def is_terminal(state: str) -> bool:
    return state in TERMINAL


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
