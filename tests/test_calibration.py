"""casp calibrate: recovers known effort scales and tool mass from synthetic measurements."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import KR800

from casp_twin.cli import main
from casp_twin.errors import InputError
from casp_twin.kernels.statics import COMPONENTS
from casp_twin.models.calibration import fit_calibration, read_measurements
from casp_twin.models.robot import Payload, load_robot


def _write_rows(path, robot_true, n=80, seed=3, noise=0.0):
    rng = np.random.default_rng(seed)
    q = rng.uniform(robot_true.lower * 0.6, robot_true.upper * 0.6, size=(n, 6))
    res = robot_true.capacity(q)
    lines = ["# synthetic measurements", "q1,q2,q3,q4,q5,q6,component,value"]
    for i in range(n):
        if res.singular[i]:
            continue
        c = int(rng.integers(0, 12))
        v = res.cap[i, c] + noise * rng.standard_normal()
        lines.append(",".join(f"{x:.9f}" for x in np.degrees(q[i])) + f",{COMPONENTS[c]},{max(v, 0):.6f}")
    path.write_text("\n".join(lines) + "\n")


def test_fit_recovers_scales_and_tool_mass(tmp_path):
    model = load_robot(KR800, payload=Payload(0.0, (0.0, 0.0, 0.2)))
    true_scales = np.array([1.0, 0.9, 1.1, 0.95, 1.05, 1.0])
    truth = model.with_efforts(scale=true_scales).with_tool(Payload(80.0, (0.0, 0.0, 0.2)))
    f = tmp_path / "m.csv"
    _write_rows(f, truth)
    rows = read_measurements(f, model)
    res = fit_calibration(model, rows, fit_tool_mass=True)
    assert res.tool_mass_after == pytest.approx(80.0, abs=0.5)
    ident = res.identifiable
    assert ident.sum() >= 4
    np.testing.assert_allclose(res.scales[ident], true_scales[ident], rtol=2e-3)
    # residuals vanish after the fit; they did not before
    assert np.abs(res.residual_after).max() < 1.0
    assert np.abs(res.residual_before).max() > 1000.0


def test_cli_calibrate_json_and_yaml(tmp_path, capsys):
    model = load_robot(KR800)
    truth = model.with_efforts(scale=[1.0, 0.8, 1.0, 1.0, 1.0, 1.0])
    f = tmp_path / "m.csv"
    _write_rows(f, truth, n=40)
    out_yaml = tmp_path / "fit.yaml"
    rc = main(["calibrate", "--robot", KR800, str(f), "--json", "--out", str(out_yaml)])
    o = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert o["scales"][1] == pytest.approx(0.8, rel=2e-3)
    assert o["rms_after"] < o["rms_before"]
    assert "effort_nm" in out_yaml.read_text()


@pytest.mark.parametrize(
    "text, needle",
    [
        ("a,b\n1,2\n", "header must name"),
        ("q1,q2,q3,q4,q5,q6,component,value\n0,0,0,0,0,0,fw+,100\n", "component must be one of"),
        ("q1,q2,q3,q4,q5,q6,component,value\n0,0,0,0,0,0,fx+,-100\n", "value must be >= 0"),
        ("q1,q2,q3,q4,q5,q6,component,value\n0,0,0,0,0,0,fx+\n", "row must have 8 fields"),
        ("q1,q2,q3,q4,q5,q6,component,value\n0,0,nan,0,0,0,fx+,1\n", "q3 must be finite"),
        ("q1,q2,q3,q4,q5,q6,component,value\n0,0,400,0,0,0,fx+,1\n", "outside its range"),
        ("x,y,z,a,b,c,component,value\n9,0,1,0,0,0,fx+,1\n", "has no IK solution"),
    ],
)
def test_bad_measurement_files(tmp_path, text, needle):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(InputError, match=needle):
        read_measurements(f, load_robot(KR800))


def test_cli_missing_file_exit_2(capsys):
    assert main(["calibrate", "--robot", KR800, "/nonexistent.csv"]) == 2
    assert "measurement file not found" in capsys.readouterr().err
