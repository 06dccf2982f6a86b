"""One job of ``casp serve`` in its own process: ``python -m casp_twin.serve.worker JOBDIR PPID``.

Reads ``JOBDIR/job.json`` and ``motion.yaml``, runs the job through :mod:`.actions`, appends
each progress message to ``progress.jsonl`` and writes ``result.json`` at the end. Exit 0 done,
2 bad input (``result.json`` has the one-line message), 3 an unexpected error.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import time
from pathlib import Path

PR_SET_PDEATHSIG = 1


def _die_with_parent(ppid: int) -> None:
    """Ask the kernel to SIGKILL this process when the server dies (Linux); exit if it already has."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != ppid:
        os._exit(1)


def main(argv: list[str]) -> int:
    d = Path(argv[0])
    _die_with_parent(int(argv[1]))
    job = json.loads((d / "job.json").read_text(encoding="utf-8"))
    prog = open(d / "progress.jsonl", "a", encoding="utf-8")

    def progress(msg: str) -> None:
        prog.write(json.dumps({"t": time.time(), "msg": " ".join(str(msg).split())[:500]}) + "\n")
        prog.flush()

    from ..errors import CaspError
    from ..outputs.files import atomic_write_text, dumps_strict
    from . import actions

    out = d / "out"
    kind = job["kind"]
    try:
        if kind == "place":
            pj = actions.check_placement(job["cell"], d / "motion.yaml", out, progress, job.get("options"))
            res = {"feasible": bool(pj.get("feasible")), "min_margin": pj.get("min_margin"),
                   "limiting_joint": pj.get("limiting_joint"), "robot": pj.get("robot"), "message": pj.get("message")}
        elif kind == "dryrun":
            r = actions.run_dry_run(job["cell"], d / "motion.yaml", out, job.get("options"), progress)
            pp = out / "placement.json"
            pj = json.loads(pp.read_text(encoding="utf-8")) if pp.is_file() else {}
            res = {"verdict": r["verdict"], "ok": r["ok"], "reason": r["reason"], "min_margin": pj.get("min_margin"),
                   "limiting_joint": pj.get("limiting_joint"), "robot": pj.get("robot")}
        elif kind == "sleep":  # the runner's tests: progress every 0.1 s for options.seconds
            n = int(float(job.get("options", {}).get("seconds", 1)) * 10)
            for i in range(n):
                progress(f"step {i + 1}/{n}")
                time.sleep(0.1)
            res = {"verdict": "GO", "min_margin": 1.0}
        elif kind == "crash":
            raise RuntimeError("a crash on purpose")
        else:
            raise CaspError(f"unknown job kind {kind!r}")
    except CaspError as e:
        atomic_write_text(d / "result.json", json.dumps({"error": " ".join(str(e).split())[:500]}))
        progress(f"error: {e}")
        return 2
    except Exception as e:
        atomic_write_text(d / "result.json", json.dumps({"error": f"internal error (a bug): {type(e).__name__}: {e}"[:500]}))
        progress(f"internal error: {type(e).__name__}")
        raise
    atomic_write_text(d / "result.json", dumps_strict(res, default=str))
    progress("finished")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
