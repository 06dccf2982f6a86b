"""The bundled demo: the paper's case study (section 5) on the dual cell.

A steel tensile specimen needs up to 25 kN pull; start height z = 1.30 m; orientation
A, B, C = -90, 0, 180 deg (tool z pointing down, the impact direction); the paper's
algorithm chose robot 1's start point (0.50, 1.56, 1.30) m in its base frame. The demo
loads the cell, solves every IK branch there and checks the 25 kN pull on each.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .models.cell import BUNDLED_CELL, load_cell
from .models.poses import abc_to_matrix, pose_matrix
from .models.robot import robot_for_placement

CASE_XYZ = (0.50, 1.56, 1.30)  # [m] robot_1 base frame, paper section 5
CASE_ABC = (-90.0, 0.0, 180.0)  # [deg], paper section 5
CASE_LOAD = (0.0, 0.0, -25000.0)  # [N] in the load frame (z = impact direction): a 25 kN pull


def case_study(cell_path=None) -> dict:
    cell = load_cell(cell_path or BUNDLED_CELL)
    pl = cell.robot("robot_1")
    robot = robot_for_placement(pl)
    T = pose_matrix(CASE_XYZ, CASE_ABC)
    f_base = abc_to_matrix(CASE_ABC) @ np.asarray(CASE_LOAD)
    w = np.concatenate([f_base, np.zeros(3)])
    sols = robot.ik(T)
    rows = []
    if sols:
        Q = np.array([s[0] for s in sols])
        res = robot.capacity(Q)
        margin, lim, cond = robot.wrench_margin(Q, w)
        for i, (q, label) in enumerate(sols):
            rows.append(
                {
                    "branch": label,
                    "q_deg": [round(math.degrees(v), 4) for v in q],
                    "fz_plus_N": float(res.cap[i, 2]),
                    "fz_plus_limiting_joint": int(res.limiting[i, 2]) + 1 if res.limiting[i, 2] >= 0 else None,
                    "margin_25kN": float(margin[i]),
                    "limiting_joint": int(lim[i]) + 1 if lim[i] >= 0 else None,
                    "condition_number": float(cond[i]),
                    "feasible": bool(margin[i] >= 1.0),
                }
            )
    return {
        "cell": cell.name,
        "robot": pl.name,
        "model": pl.model,
        "start_pose": {"xyz": list(CASE_XYZ), "abc_deg": list(CASE_ABC)},
        "start_pose_cell": [float(v) for v in cell.base_to_cell(pl.name, np.array(CASE_XYZ))],
        "wrench_base": [float(v) for v in w],
        "tool_mass_kg": float(pl.tool.mass),
        "efforts_nm": [float(v) for v in robot.tau_max],
        "branches": rows,
        "feasible": any(r["feasible"] for r in rows),
    }


def run_demo(cell_path=None, json_out: bool = False) -> int:
    out = case_study(cell_path)
    if json_out:
        print(json.dumps(out, indent=1))
        return 0 if out["feasible"] else 1
    print(f"casp-twin demo: the paper's tensile case study on cell {out['cell']!r}")
    print(
        f"  {out['robot']} ({out['model']}, tool {out['tool_mass_kg']:.0f} kg), start pose "
        f"xyz = {out['start_pose']['xyz']} m, abc = {out['start_pose']['abc_deg']} deg (base frame)"
    )
    c = out["start_pose_cell"]
    print(f"  = cell ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m, above the clamping field")
    print("  required wrench (base frame, robot on specimen): " + ", ".join(f"{v / 1e3:.1f}" for v in out["wrench_base"]) + " kN, kN*m")
    print("  joint torque limits [kN*m]: " + ", ".join(f"{v / 1e3:.2f}" for v in out["efforts_nm"]))
    print(f"  {'branch':18} {'q [deg]':>52} {'fz+ [kN]':>9} {'margin':>7} {'limit':>5}  {'cond':>6}")
    for r in out["branches"]:
        qd = " ".join(f"{v:8.2f}" for v in r["q_deg"])
        lj = "-" if r["limiting_joint"] is None else f"A{r['limiting_joint']}"
        ok = "ok" if r["feasible"] else "NO"
        print(f"  {r['branch']:18} {qd:>52} {r['fz_plus_N'] / 1e3:9.2f} {r['margin_25kN']:7.3f} {lj:>5}  {r['condition_number']:6.1f}  {ok}")
    print(("FEASIBLE: " if out["feasible"] else "NOT FEASIBLE: ") + "25 kN pull at the paper's start point")
    return 0 if out["feasible"] else 1
