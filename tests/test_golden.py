"""Every bundled example's outputs against its golden record (tools/golden.py).

The golden records in tests/golden/ were written before the stage-folder move of issue 16
("One house for one and two robots"); a change that alters what a user reads of an example
(placement, margins, trajectories to 1e-9, KRL lines, report lines) fails here. A change
that is meant to alter them re-records the example (``python tools/golden.py record NAME``)
and says why in its commit. The dry runs take about 2 minutes in all, so they are marked
slow; CI compares the dry-run directories it writes anyway (``.ci/run``) with
``golden.py check-dir``, and the cheap ``casp place`` examples run in the default suite.
"""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import golden  # noqa: E402

PLACE = [n for n, (kind, _, _) in golden.EXAMPLES.items() if kind == "place"]
DRYRUN = [n for n, (kind, _, _) in golden.EXAMPLES.items() if kind == "dryrun"]


@pytest.mark.parametrize("name", PLACE)
def test_place_json_unchanged(name, capsys):
    """``casp place --json`` of every example, in this process (the default kernel backend, as
    a user runs it); the text form is in the slow run below."""
    from casp_twin.cli import main
    from casp_twin.kernels import _jit

    _, motion, extra = golden.EXAMPLES[name]
    with _jit.backend("auto"):
        rc = main(["place", "--cell", str(ROOT / golden.CELL), "--motion", str(ROOT / f"scenes/motions/{motion}.yaml"), *extra, "--json"])
    got = {"exit": rc, "json": golden.norm_json(golden.json.loads(capsys.readouterr().out))}
    gold = golden.norm_json(golden.read_golden(name))
    diffs = []
    golden.compare({k: gold[k] for k in ("exit", "json")}, golden.json.loads(golden.json.dumps(got)), name, 1e-9, diffs)
    assert not diffs, "\n".join(diffs)


@pytest.mark.slow
@pytest.mark.parametrize("name", PLACE)
def test_place_output_unchanged(name, tmp_path):
    diffs = golden.check(name, golden.run_example(name, tmp_path))
    assert not diffs, "\n".join(diffs)


@pytest.mark.slow
@pytest.mark.parametrize("name", DRYRUN)
def test_dryrun_output_unchanged(name, tmp_path):
    diffs = golden.check(name, golden.run_example(name, tmp_path))
    assert not diffs, "\n".join(diffs)


def test_golden_detects_a_change(tmp_path):
    """The comparison is not blind: one changed margin, one changed KRL line and one
    missing file are each reported."""
    gold = golden.norm_json(golden.read_golden("dryrun_tensile_25kN"))
    got = golden.json.loads(golden.json.dumps(gold))
    got["placement.json"]["min_margin"] *= 1 + 1e-6
    src = got["casp_dryrun.src"]
    i = next(k for k, ln in enumerate(src) if "LIN" in ln)
    src[i] = src[i].replace("LIN", "PTP", 1)
    del got["simulation.json"]
    diffs = []
    golden.compare(gold, got, "x", 1e-9, diffs)
    assert any("min_margin" in d for d in diffs)
    assert any("casp_dryrun.src" in d for d in diffs)
    assert any("simulation.json: missing" in d for d in diffs)
