"""Golden outputs of every bundled example: record them once, check that a change keeps them.

The reference for moves and refactors that must not change what a user gets (issue "One
house for one and two robots"): every example motion through ``casp place --json`` and
``casp dryrun`` (with the simulation where the example has a material law), normalised so
that only what the user reads is compared:

- JSON files (``placement.json``, ``trajectory.json``, ``simulation.json``, ``casp place
  --json``): every value, numbers to ``rel 1e-9 / abs 1e-9`` (simulation results
  ``rel 1e-6``); wall-clock fields (``*wall*``, ``planning_s``, ``stages_s``, ``pid``, file
  paths of the machine, ...) are dropped; long number arrays are kept at every k-th row plus
  the last one (at most ``MAX_ROWS``);
- CSV files: the header and the numbers (the same row subsampling);
- KRL ``.src``: every line; ``.dat``: every line, sorted (the order of declarations is free);
- ``report.md`` and the ``casp place`` text: every line, with wall-clock numbers masked;
- pictures (``*.png``, ``*.pdf``, ``preview.html``) are not compared (they are rendered from
  the numbers above).

Usage::

    python tools/golden.py record [NAME ...]     # writes tests/golden/NAME.json.gz
    python tools/golden.py check [NAME ...]      # runs the examples again and compares
    python tools/golden.py check-dir NAME DIR    # compares an existing dry-run directory
    python tools/golden.py list

Exit code 0: equal, 1: a difference (each printed with its path), 2: bad use.
"""

from __future__ import annotations

import csv
import gzip
import io
import json
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden"
CELL = "scenes/dual_cell.yaml"
MAX_ROWS = 400

# name -> (kind, motion, extra arguments)
EXAMPLES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "place_tensile_25kN": ("place", "tensile_25kN", ()),
    "place_tensile_60kN": ("place", "tensile_60kN", ()),
    "place_torsion": ("place", "torsion", ()),
    "place_tension_torsion": ("place", "tension_torsion", ()),
    "place_bending": ("place", "bending", ()),
    "place_tensile_60kN_shared": ("place", "tensile_60kN_shared", ()),
    "place_tensile_opposed": ("place", "tensile_opposed", ()),
    "place_beam_two_point": ("place", "beam_two_point", ()),
    "dryrun_tensile_25kN": ("dryrun", "tensile_25kN", ()),
    "dryrun_tensile_60kN": ("dryrun", "tensile_60kN", ("--no-sim",)),
    "dryrun_torsion": ("dryrun", "torsion", ()),
    "dryrun_tension_torsion": ("dryrun", "tension_torsion", ()),
    "dryrun_bending": ("dryrun", "bending", ()),
    "dryrun_tensile_60kN_shared": ("dryrun", "tensile_60kN_shared", ()),
    "dryrun_tensile_opposed": ("dryrun", "tensile_opposed", ()),
    "dryrun_beam_two_point": ("dryrun", "beam_two_point", ()),
}

# keys whose values are the machine's, not the answer's
VOLATILE_KEYS = {
    "pid", "wall_s", "run_s", "stages_s", "attempt_stages_s", "planning_s", "validation_s", "elapsed_s",
    "cell_file", "motion_file", "placement_file", "time_s", "seconds", "real_time_factor", "rtf",
    "wall_time_s", "timing_s", "cpu_s", "rt_factor",
}
VOLATILE_SUBSTR = ("wall", "elapsed", "perf")
# report lines: numbers after these words are wall-clock
MASKS = [
    (re.compile(r"([Ww]all time) \d+(\.\d+)? s"), r"\1 # s"),
    (re.compile(r"(planned in|validated in|in) \d+(\.\d+)? s\b"), r"\1 # s"),
    (re.compile(r"(wall time[^|]*\|\s*)[^|]*"), r"\1#"),
    (re.compile(r"\d+(\.\d+)? s (of CPU|wall|for)"), r"# s \2"),
    (re.compile(r"(took|took about|in about) \d+(\.\d+)? s"), r"\1 # s"),
]
SIM_FILES = ("simulation",)


def _volatile(key: str) -> bool:
    k = key.lower()
    return k in VOLATILE_KEYS or any(s in k for s in VOLATILE_SUBSTR) or k.endswith("_stages_s")


def _is_num_list(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, (int, float)) and not isinstance(x, bool) or
                                                      (isinstance(x, list) and all(isinstance(y, (int, float)) for y in x))
                                                      for x in v)


def _rows(v: list) -> list:
    if len(v) <= MAX_ROWS:
        return v
    k = math.ceil(len(v) / MAX_ROWS)
    return v[::k] + [v[-1]]


def norm_json(v, parent: str = ""):
    if isinstance(v, dict):
        return {k: norm_json(x, str(k)) for k, x in v.items()
                if not _volatile(str(k)) and not (parent == "stats" and str(k).endswith("_s"))}
    if isinstance(v, list):
        if _is_num_list(v) and len(v) > MAX_ROWS and parent != "sample":  # "sample": sampled already
            return {"__rows__": len(v), "sample": _rows(v)}
        return [norm_json(x, parent) for x in v]
    if isinstance(v, str):
        return _path_free(v)
    return v


def _path_free(s: str) -> str:
    s = s.replace(str(ROOT), "<root>")
    for rx, rep in MASKS[:1]:
        s = rx.sub(rep, s)
    return re.sub(r"/tmp/[^\s'\"]*golden-[^/\s'\"]*", "<out>", s)


def norm_csv(text: str) -> dict:
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    comments = [_path_free(ln) for ln in text.splitlines() if ln.startswith("#")]
    rd = list(csv.reader(io.StringIO("\n".join(lines))))
    head, body = (rd[0], rd[1:]) if rd else ([], [])
    out = []
    for r in body:
        row = []
        for c in r:
            try:
                row.append(float(c))
            except ValueError:
                row.append(c)
        out.append(row)
    return {"comments": comments, "header": head, "rows": len(out), "sample": _rows(out)}


def norm_text(text: str, sort: bool = False) -> list[str]:
    lines = []
    for ln in text.splitlines():
        ln = _path_free(ln)
        for rx, rep in MASKS:
            ln = rx.sub(rep, ln)
        lines.append(ln)
    return sorted(lines) if sort else lines


def norm_report(text: str) -> list[str]:
    """report.md: the simulation's per-phase table has a real-time-factor column (wall clock)."""
    out = norm_text(text)
    # mask the real-time factor column of tables whose header names it
    res, col = [], None
    for ln in out:
        cells = ln.split("|")
        if "real-time factor" in ln:
            col = [c.strip() for c in cells].index("real-time factor")
        elif col is not None and ln.startswith("|") and len(cells) > col:
            if not set(cells[col].strip()) <= set("-:"):
                cells[col] = " # "
            ln = "|".join(cells)
        elif not ln.startswith("|"):
            col = None
        res.append(ln)
    return res


def normalise_dir(d: Path) -> dict:
    got = {}
    for p in sorted(d.iterdir()):
        if p.name.startswith(".") or p.suffix in (".png", ".pdf", ".html") or not p.is_file():
            continue
        text = p.read_text()
        if p.suffix == ".json":
            got[p.name] = norm_json(json.loads(text))
        elif p.suffix == ".csv":
            got[p.name] = norm_csv(text)
        elif p.suffix == ".dat":
            got[p.name] = norm_text(text, sort=True)
        elif p.suffix == ".src":
            got[p.name] = norm_text(text)
        elif p.name == "report.md":
            got[p.name] = norm_report(text)
        else:
            got[p.name] = norm_text(text)
    return got


def _casp() -> list[str]:
    return [sys.executable, "-m", "casp_twin.cli"]


def run_example(name: str, tmp: Path) -> dict:
    kind, motion, extra = EXAMPLES[name]
    mfile = f"scenes/motions/{motion}.yaml"
    # as a user runs it: the default kernel backend (tests set CASP_TWIN_KERNELS=numba, and
    # placements of equal margin, mirror images, are then told apart by rounding noise)
    env = {k: v for k, v in os.environ.items() if not k.startswith("CASP_TWIN_")} | {"MPLBACKEND": "Agg"}
    if kind == "place":
        out = {}
        for fmt in ("text", "json"):
            cmd = _casp() + ["place", "--cell", CELL, "--motion", mfile, *extra] + (["--json"] if fmt == "json" else [])
            r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
            if r.returncode not in (0, 1):
                raise RuntimeError(f"{name}: {' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()[-2000:]}")
            out["exit"] = r.returncode
            out[fmt] = norm_json(json.loads(r.stdout)) if fmt == "json" else norm_text(r.stdout)
        return out
    d = tmp / f"golden-{name}"
    cmd = _casp() + ["dryrun", "--cell", CELL, "--motion", mfile, "--out", str(d), *extra]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
    if r.returncode not in (0, 1):
        raise RuntimeError(f"{name}: {' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()[-2000:]}")
    got = normalise_dir(d)
    got["exit"] = r.returncode
    return got


def compare(a, b, path: str, rel: float, diffs: list[str], limit: int = 30) -> None:
    if len(diffs) >= limit:
        return
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a:
                diffs.append(f"{path}/{k}: new (not in the golden output)")
            elif k not in b:
                diffs.append(f"{path}/{k}: missing (in the golden output)")
            else:
                r = 1e-6 if any(s in str(k) for s in SIM_FILES) else rel
                compare(a[k], b[k], f"{path}/{k}", r, diffs, limit)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            diffs.append(f"{path}: {len(b)} items, golden {len(a)}")
            if all(isinstance(x, str) for x in a + b):
                import difflib

                for ln in list(difflib.unified_diff(a, b, "golden", "now", n=0, lineterm=""))[:12]:
                    diffs.append(f"    {ln}")
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            compare(x, y, f"{path}[{i}]", rel, diffs, limit)
        return
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
        if math.isnan(a) and math.isnan(b):
            return
        if not math.isclose(a, b, rel_tol=rel, abs_tol=1e-9):
            diffs.append(f"{path}: {b!r}, golden {a!r}")
        return
    if a != b:
        diffs.append(f"{path}: {b!r}, golden {a!r}")


def golden_file(name: str) -> Path:
    return GOLDEN / f"{name}.json.gz"


def write_golden(name: str, got: dict) -> None:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    data = json.dumps(got, sort_keys=True, separators=(",", ":")).encode()
    with gzip.GzipFile(golden_file(name), "wb", mtime=0) as f:
        f.write(data)


def read_golden(name: str) -> dict:
    with gzip.open(golden_file(name), "rb") as f:
        return json.loads(f.read())


def check(name: str, got: dict) -> list[str]:
    if not golden_file(name).is_file():
        return [f"{name}: no golden file {golden_file(name).relative_to(ROOT)} (run: python tools/golden.py record {name})"]
    diffs: list[str] = []
    gold = norm_json(read_golden(name))  # a key found volatile later is dropped from old records too
    if "exit" not in got:  # a directory checked as it is: no exit code to compare
        gold = {k: v for k, v in gold.items() if k != "exit"}
    compare(gold, json.loads(json.dumps(got)), name, 1e-9, diffs)
    return diffs


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("record", "check", "check-dir", "list"):
        print(__doc__.strip().splitlines()[0], file=sys.stderr)
        print("usage: golden.py record|check [NAME ...] | check-dir NAME DIR | list", file=sys.stderr)
        return 2
    cmd, names = argv[0], argv[1:]
    if cmd == "list":
        print("\n".join(EXAMPLES))
        return 0
    if cmd == "check-dir":
        if len(names) != 2 or names[0] not in EXAMPLES:
            print("usage: golden.py check-dir NAME DIR (NAME from 'golden.py list')", file=sys.stderr)
            return 2
        diffs = check(names[0], normalise_dir(Path(names[1])))
        for d in diffs:
            print(d)
        print(f"{names[0]}: {'equal to the golden output' if not diffs else f'{len(diffs)} difference(s)'}")
        return 1 if diffs else 0
    bad = [n for n in names if n not in EXAMPLES]
    if bad:
        print(f"unknown example(s) {', '.join(bad)}; 'golden.py list' names them", file=sys.stderr)
        return 2
    fails = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name in names or list(EXAMPLES):
            got = run_example(name, Path(tmp))
            if cmd == "record":
                write_golden(name, got)
                print(f"{name}: recorded")
                continue
            diffs = check(name, got)
            for d in diffs:
                print(d)
            print(f"{name}: {'equal' if not diffs else f'{len(diffs)} difference(s)'}")
            fails += bool(diffs)
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
