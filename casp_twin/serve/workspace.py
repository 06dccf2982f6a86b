"""The app's workspace: one folder per job (state, motion, progress, outputs).

Layout::

    WORKSPACE/jobs/<id>/job.json        the job's state (atomic writes)
                        motion.yaml     the motion as submitted (casp reads it unchanged)
                        progress.jsonl  one line per progress message (the worker's)
                        result.json     the worker's result (written once, at its end)
                        worker.log      the worker's stderr
                        out/            the run directory (casp dryrun's files, placement.json)

Every path a request names is resolved inside its job's folder: no ``..``, no absolute path,
no symlink that leads out.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import time
from pathlib import Path

from ..errors import InputError
from ..outputs.files import atomic_write_text

JOB_ID = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
#: a file name a request may ask for: no separators, no leading dot
SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,127}$")
TERMINAL = ("done", "failed", "cancelled", "interrupted")


class Workspace:
    def __init__(self, root) -> None:
        self.root = Path(root).resolve()
        self.jobs = self.root / "jobs"
        self.jobs.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------ jobs
    def new_id(self) -> str:
        while True:
            jid = time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + secrets.token_hex(3)
            if not (self.jobs / jid).exists():
                return jid

    def job_dir(self, jid: str) -> Path:
        if not isinstance(jid, str) or not JOB_ID.match(jid):
            raise KeyError(jid)
        d = self.jobs / jid
        if d.is_symlink() or not d.is_dir() or d.resolve().parent != self.jobs:
            raise KeyError(jid)
        return d

    def read_job(self, jid: str) -> dict:
        d = self.job_dir(jid)
        try:
            return json.loads((d / "job.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise KeyError(jid) from None

    def write_job(self, job: dict) -> None:
        d = self.jobs / job["id"]
        d.mkdir(parents=True, exist_ok=True)
        atomic_write_text(d / "job.json", json.dumps(job, indent=1, sort_keys=True))

    def list_jobs(self) -> list[dict]:
        out = []
        for d in self.jobs.iterdir():
            if JOB_ID.match(d.name):
                try:
                    out.append(self.read_job(d.name))
                except KeyError:
                    continue
        out.sort(key=lambda j: j.get("created", 0), reverse=True)
        return out

    def progress(self, jid: str, offset: int = 0) -> tuple[list[dict], int]:
        """Progress lines from byte ``offset``: (lines, new offset); complete lines only."""
        p = self.job_dir(jid) / "progress.jsonl"
        try:
            with open(p, "rb") as f:
                f.seek(offset)
                data = f.read(1_000_000)
        except OSError:
            return [], offset
        end = data.rfind(b"\n") + 1
        out = []
        for line in data[:end].splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out, offset + end

    def result(self, jid: str) -> dict | None:
        try:
            return json.loads((self.job_dir(jid) / "result.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None

    # ------------------------------------------------------------------ files
    def out_dir(self, jid: str) -> Path:
        return self.job_dir(jid) / "out"

    def files(self, jid: str) -> list[dict]:
        """The run's files (regular files directly in ``out/``, no symlinks, no dot files)."""
        d = self.out_dir(jid)
        if not d.is_dir():
            return []
        out = []
        for p in sorted(d.iterdir()):
            if p.is_file() and not p.is_symlink() and SAFE_NAME.match(p.name):
                out.append({"name": p.name, "bytes": p.stat().st_size})
        return out

    def file(self, jid: str, name: str) -> Path:
        """The path of one of the run's files, resolved inside the run directory, or InputError."""
        if not isinstance(name, str) or not SAFE_NAME.match(name):
            raise InputError(f"file name must be a plain file name of the run (letters, digits, _ . -), got {name[:80]!r}")
        base = self.out_dir(jid).resolve()
        p = base / name
        if p.is_symlink() or not p.is_file():
            raise FileNotFoundError(name)
        real = Path(os.path.realpath(p))
        if real.parent != base:
            raise FileNotFoundError(name)
        return real
