"""Long fuzz runs of every input reader and of the CLI (issue 9): ``python tools/fuzz.py --n N``.

Reuses the hypothesis strategies and checks of ``tests/test_fuzz.py`` and adds one target that
runs whole ``casp`` commands in-process with hostile arguments (paths into and out of a work
directory, existing user files, numbers at the edges). For every case it records the outcome:

* ``ok`` / ``input_error`` / ``not_possible`` / ``help``: the promised behaviour;
* ``traceback``: any other exception, or an exit code outside 0, 1, 2, or a message that is
  not one line (a defect; type and message samples are printed);
* ``hang``: a case that ran longer than ``--timeout`` seconds (SIGALRM);
* ``outside_write``: a file created, changed or removed anywhere but the output the
  arguments named (``--out``, ``--html``, ``--csv``, or inside a dry run's ``--out``).

Prints a summary and, with ``--json``, one JSON object. Exit 1 when any defect was found.
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import test_fuzz as tf  # noqa: E402
from hypothesis import HealthCheck, Phase, given, settings  # noqa: E402
from hypothesis import seed as hseed  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

CELL = str(ROOT / "scenes" / "dual_cell.yaml")
TENSILE = str(ROOT / "scenes" / "motions" / "tensile_25kN.yaml")
FIG3 = str(ROOT / "scenes" / "maps" / "figure3.yaml")

#: share of --n per target (the slow targets get fewer cases)
WEIGHTS = {
    "cell": 0.20, "motion": 0.17, "yaml_text": 0.10, "spec": 0.03, "csv": 0.10,
    "cli_parse": 0.30, "cli_ik_capacity": 0.05, "cli_any": 0.05,
}

OUTPUT_OPTIONS = ("--out", "--html", "--csv")


class Hang(BaseException):
    """Raised by SIGALRM in a case that runs past --timeout."""


def _snapshot(dirs) -> dict:
    out = {}
    for d in dirs:
        for base, subdirs, files in os.walk(d):
            for f in files + subdirs:
                p = os.path.join(base, f)
                try:
                    stt = os.lstat(p)
                except OSError:
                    continue
                out[p] = (stt.st_size, stt.st_mtime_ns, stt.st_mode)
    return out


def _allowed(path: str, argv: list[str], work: Path) -> bool:
    """A changed path is allowed when it is (inside) an output the arguments named."""
    p = os.path.realpath(path)
    named = []
    for i, a in enumerate(argv):
        for opt in OUTPUT_OPTIONS:
            if a == opt and i + 1 < len(argv):
                named.append(argv[i + 1])
            elif a.startswith(opt + "="):
                named.append(a[len(opt) + 1:])
    for n in named:
        q = os.path.realpath(os.path.join(work, n))
        if p == q or p.startswith(q.rstrip(os.sep) + os.sep):
            return True
        # atomic writes leave nothing, but a temp name next to the target is the target's
        if os.path.dirname(p) == os.path.dirname(q) and os.path.basename(p).startswith("." + os.path.basename(q)):
            return True
    return False


def _any_argv():
    """Whole `casp` commands: options of every subcommand, values that name real files, the
    work directory, a sentinel directory of user files next to it, and hostile strings."""
    paths = st.sampled_from([
        CELL, TENSILE, FIG3, tf.KR800, "out", "out/x.png", "fig.png", "fig.jpg", "g.csv", "p.html", ".", "..",
        "../sentinel", "../sentinel/victim", "../sentinel/report.md", "../sentinel/notes.txt", "missing/dir/x.png",
        "/etc/hostname", "/dev/null", "user_dir", "user_dir/report.md",
    ])
    values = st.one_of(paths, tf._ARG_VALUES)
    cmds = [["ik"], ["capacity"], ["place"], ["demo"], ["map", "query"], ["map", "heatmap"], ["dryrun"],
            ["preview"], ["calibrate"], ["map", "build"]]
    return st.tuples(st.sampled_from(cmds), st.lists(st.one_of(st.sampled_from(tf._OPTIONS), values), max_size=10)).map(
        lambda t: list(t[0]) + t[1]
    )


def _bind(f, k, fn):
    """``f`` with its target fixed (hypothesis's @given refuses functions with defaults)."""

    def case(x):
        return f(x, k, fn)

    return case


def run(n: int, timeout: float, seed: int, only: str | None, progress: bool, report: str | None = None) -> dict:
    base = Path(tempfile.mkdtemp(prefix="casp-fuzz-"))
    work, sentinel = base / "work", base / "sentinel"
    work.mkdir()
    sentinel.mkdir()
    for name in ("victim.src", "victim.dat", "report.md", "notes.txt", "preview.html"):
        (sentinel / name).write_text(f"the user's own {name}\n")
    (work / "user_dir").mkdir()
    (work / "user_dir" / "report.md").write_text("the user's own report\n")
    sentinel_hash = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sentinel.iterdir()}
    kr800 = tf._kr800()
    tmpdir = base / "readers"
    tmpdir.mkdir()
    old_cwd = os.getcwd()
    os.chdir(work)

    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    samples: dict[str, list] = collections.defaultdict(list)
    slowest: list = []
    t_start = time.perf_counter()

    def on_alarm(signum, frame):
        raise Hang

    signal.signal(signal.SIGALRM, on_alarm)

    def record(target, fn, *args, argv=None):
        before = _snapshot([work, sentinel]) if argv is not None else None
        t0 = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            outcome = fn(*args)
        except Hang:
            outcome = "hang"
            samples[target].append(("hang", repr(args)[:300]))
        except AssertionError as e:
            outcome = "traceback"
            samples[target].append(("AssertionError", str(e)[:300], repr(args)[:300]))
        except Exception as e:  # noqa: BLE001 - the point: any other exception is a defect
            outcome = "traceback"
            samples[target].append((type(e).__name__, str(e)[:300], repr(args)[:300]))
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        dt = time.perf_counter() - t0
        slowest.append((dt, target, repr(args)[:200]))
        slowest.sort(reverse=True)
        del slowest[5:]
        if argv is not None:
            after = _snapshot([work, sentinel])
            changed = [p for p in set(before) | set(after) if before.get(p) != after.get(p)]
            bad = [p for p in changed if not _allowed(p, argv, work)]
            if bad:
                counts[target]["outside_write"] += 1
                samples[target].append(("outside_write", bad[:3], argv))
        counts[target][outcome] += 1
        total = sum(sum(c.values()) for c in counts.values())
        if total % 1000 == 0:
            if progress:
                print(f"  {total} cases, {time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
            if report:  # the summary so far: a run stopped early still reports what it did
                _write_report(report, summary())

    def summary(final: bool = False) -> dict:
        sentinel_ok = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sentinel.iterdir()} == sentinel_hash
        total = collections.Counter()
        for c in counts.values():
            total.update(c)
        return {
            "finished": final,
            "cases": sum(total.values()),
            "outcomes": dict(total),
            "per_target": {k: dict(v) for k, v in counts.items()},
            "defects": {k: v[:10] for k, v in samples.items()},
            "sentinel_files_intact": sentinel_ok,
            "slowest_s": [(round(d, 2), t, a) for d, t, a in slowest],
            "seconds": time.perf_counter() - t_start,
            "work_dir": str(base),
        }

    cfg = dict(deadline=None, database=None, phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    targets = {
        "cell": (tf.mutated(tf.CELLS, ("metadata", "field", "robots", "tool_link")), lambda d: tf.check_cell(d)),
        "motion": (tf.mutated(tf.MOTIONS, ("specimen", "angle", "torque_Nm", "name")), lambda d: tf.check_motion(d)),
        "yaml_text": (st.text(max_size=300), lambda t: tf.check_yaml_text(t, tmpdir)),
        "spec": (tf.mutated(tf.SPECS, ("heights_m", "workspace", "filters", "tool")), lambda d: tf.check_spec(d, tmpdir)),
        "csv": (tf.csv_docs(), lambda t: tf.check_csv(t, kr800, tmpdir)),
        "cli_parse": (tf.argv_lists(), lambda a: tf.check_parse(a)),
        "cli_ik_capacity": (tf.argv_lists([["ik"], ["capacity"]]).map(lambda a: a[:1] + ["--robot", tf.KR800] + a[1:]),
                            lambda a: tf.check_main(a)),
        "cli_any": (_any_argv(), None),
    }
    cases = {}
    for k, (strategy, fn) in targets.items():
        if only and k != only:
            continue
        if k == "cli_any":
                def case(argv):
                    if argv[:1] == ["preview"] and "--html" not in argv:
                        argv = argv + ["--seconds", "0.2"]  # a live server otherwise waits for Ctrl-C
                    record("cli_any", tf.check_main, argv, argv=argv)
        else:
            def case(x, _k=k, _fn=fn):
                record(_k, _fn, x)
            case = _bind(case, k, fn)
        cases[k] = (strategy, case)
    try:
        # rounds of 1,000 cases over every target (by WEIGHTS), so that a run stopped early
        # has covered every target in proportion
        chunk = 1000
        for r in range(max(1, -(-n // chunk))):
            size = min(chunk, n - r * chunk)
            for k, (strategy, case) in cases.items():
                m = size if only else max(1, round(size * WEIGHTS[k]))
                done0 = sum(counts[k].values())
                # hypothesis stops early only when a strategy's space is exhausted; loop to reach m
                for rep in range(20):
                    left = m - (sum(counts[k].values()) - done0)
                    if left <= 0:
                        break
                    test = hseed(seed + 1000 * r + rep)(settings(max_examples=left, **cfg)(given(strategy)(case)))
                    test()
    finally:
        os.chdir(old_cwd)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
    rep = summary(final=True)
    if report:
        _write_report(report, rep)
    return rep


def _write_report(path: str, rep: dict) -> None:
    from casp_twin.outputs.files import atomic_write_text

    atomic_write_text(path, json.dumps(rep, indent=1, default=str))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="number of generated cases in all (default 2000)")
    ap.add_argument("--timeout", type=float, default=60.0, help="a case running longer is a hang [s] (default 60)")
    ap.add_argument("--seed", type=int, default=0, help="hypothesis seed (default 0)")
    ap.add_argument("--only", choices=sorted(WEIGHTS), default=None, help="fuzz one target with all --n cases")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    ap.add_argument("--report", default=None, help="also write the summary (so far) to this JSON file every 1000 cases")
    a = ap.parse_args(argv)
    import warnings

    warnings.simplefilter("ignore")
    rep = run(a.n, a.timeout, a.seed, a.only, progress=not a.quiet, report=a.report)
    bad = sum(rep["outcomes"].get(k, 0) for k in ("traceback", "hang", "outside_write")) + (not rep["sentinel_files_intact"])
    if a.json:
        print(json.dumps(rep, indent=1, default=str))
    else:
        print(f"{rep['cases']} cases in {rep['seconds']:.0f} s: " + ", ".join(f"{k} {v}" for k, v in sorted(rep["outcomes"].items())))
        for k, v in sorted(rep["per_target"].items()):
            print(f"  {k:16s} " + ", ".join(f"{o} {c}" for o, c in sorted(v.items())))
        print(f"  sentinel files next to the work directory intact: {rep['sentinel_files_intact']}")
        for k, v in rep["defects"].items():
            for s in v[:5]:
                print(f"  DEFECT {k}: {s}")
        print("  slowest cases: " + "; ".join(f"{d} s {t}" for d, t, _ in rep["slowest_s"]))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
