"""The ``casp`` command line: parses, calls the library, prints.

Exit codes: 0 success, 1 a valid question whose answer is "not possible", 2 bad input
(one line on stderr naming the argument, the value and the rule).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from .errors import CaspError, InfeasibleError, InputError, UnreachableError


class _Parser(argparse.ArgumentParser):
    """argparse that raises InputError instead of printing usage and exiting."""

    def error(self, message):  # noqa: D401
        raise InputError(f"{self.prog}: {message}")


def _robot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", required=True, help="bundled robot name (kr1000_titan) or a path to a 6R URDF")
    p.add_argument("--tool-link", default=None, help="link that carries the TCP (default: the chain's last link)")
    p.add_argument("--tcp", default=None, help="TCP offset X,Y,Z [m] in the tool link frame (default 0,0,0)")
    p.add_argument("--payload-mass", type=float, default=None, help="extra payload at the tool link [kg]")
    p.add_argument("--payload-com", default=None, help="payload COM X,Y,Z [m] in the tool link frame")
    p.add_argument("--no-counterbalance", action="store_true", help="leave a bundled robot's A2 balancer out")


def _load(args):
    from .poses import parse_numbers
    from .robot import Payload, load_robot

    tcp = parse_numbers(args.tcp, 3, "--tcp", " [m]") if args.tcp is not None else None
    payload = None
    if args.payload_mass is not None or args.payload_com is not None:
        m = args.payload_mass if args.payload_mass is not None else 0.0
        if not (math.isfinite(m) and m >= 0):
            raise InputError(f"--payload-mass must be a finite number >= 0 kg, got {m}")
        com = parse_numbers(args.payload_com, 3, "--payload-com", " [m]") if args.payload_com else [0.0, 0.0, 0.0]
        payload = Payload(m, tuple(com))
    return load_robot(args.robot, tool_link=args.tool_link, tcp=tcp, payload=payload, counterbalance=not args.no_counterbalance)


def _pose_T(text: str):
    from .poses import parse_numbers, pose_matrix

    v = parse_numbers(text, 6, "--pose", " (X,Y,Z [m], A,B,C [deg])")
    return pose_matrix(v[:3], v[3:]), v


def _cap_objects(robot, res, branches=None) -> list[dict]:
    from .poses import pose_dict

    f_plus, f_minus, t_plus, t_minus = res.split()
    lim = res.limiting

    def joints(idx):
        return [int(i) + 1 if i >= 0 else None for i in idx]

    out = []
    for i in range(res.q.shape[0]):
        o = {
            "q": [float(v) for v in res.q[i]],
            "q_deg": [math.degrees(float(v)) for v in res.q[i]],
            "tcp_pose": pose_dict(res.T[i]),
            "f_plus": [float(v) for v in f_plus[i]],
            "f_minus": [float(v) for v in f_minus[i]],
            "t_plus": [float(v) for v in t_plus[i]],
            "t_minus": [float(v) for v in t_minus[i]],
            "limiting_joint": {
                "f_plus": joints(lim[i, 0:3]),
                "f_minus": joints(lim[i, 6:9]),
                "t_plus": joints(lim[i, 3:6]),
                "t_minus": joints(lim[i, 9:12]),
            },
            "gravity_torque": [float(v) for v in res.tau_g[i]],
            "condition_number": float(res.cond[i]) if np.isfinite(res.cond[i]) else None,
            "singular": bool(res.singular[i]),
            "gravity_ok": bool(res.gravity_ok[i]),
        }
        if branches is not None:
            o["branch"] = branches[i]
        out.append(o)
    return out


def _print_cap_table(objs: list[dict], robot) -> None:
    for o in objs:
        head = "configuration"
        if "branch" in o:
            head += f" ({o['branch']})"
        qd = ", ".join(f"{v:8.3f}" for v in o["q_deg"])
        print(f"{head}: q = [{qd}] deg")
        tp = o["tcp_pose"]
        print(
            "  TCP  xyz = [{}] m   abc = [{}] deg".format(
                ", ".join(f"{v:.4f}" for v in tp["xyz"]), ", ".join(f"{v:.3f}" for v in tp["abc_deg"])
            )
        )
        cn = o["condition_number"]
        print(f"  condition number {cn:.1f}" if cn is not None else "  condition number inf", end="")
        if o["singular"]:
            print(f"  -> near-singular (bound {robot.cond_max:g}): reported as infeasible (0)")
        else:
            print()
        if not o["gravity_ok"]:
            print("  gravity alone exceeds a joint torque limit: nothing can be exerted")
        print(f"  {'':4}{'+ [kN | kN*m]':>16}{'limit':>7}{'- [kN | kN*m]':>16}{'limit':>7}")
        for k, ax in enumerate("xyz"):
            lp, lm = o["limiting_joint"]["f_plus"][k], o["limiting_joint"]["f_minus"][k]
            print(f"  f{ax}  {o['f_plus'][k] / 1e3:14.3f}  {_ax(lp):>5}  {o['f_minus'][k] / 1e3:14.3f}  {_ax(lm):>5}")
        for k, ax in enumerate("abc"):
            lp, lm = o["limiting_joint"]["t_plus"][k], o["limiting_joint"]["t_minus"][k]
            print(f"  t{ax}  {o['t_plus'][k] / 1e3:14.3f}  {_ax(lp):>5}  {o['t_minus'][k] / 1e3:14.3f}  {_ax(lm):>5}")
        print("  gravity torque [N*m]: " + ", ".join(f"{v:.1f}" for v in o["gravity_torque"]))


def _ax(j):
    return "-" if j is None else f"A{j}"


def cmd_ik(args) -> int:
    robot = _load(args)
    T, _ = _pose_T(args.pose)
    sols = robot.ik(T)
    if not sols:
        raise UnreachableError(f"--pose {args.pose}: must be reachable, but {robot.why_unreachable(T)}")
    if args.json:
        print(json.dumps([{"q": [float(v) for v in q], "branch": b} for q, b in sols], indent=1))
    else:
        for q, b in sols:
            print(f"{b:18s} q = [" + ", ".join(f"{math.degrees(v):9.4f}" for v in q) + "] deg")
    return 0


def cmd_capacity(args) -> int:
    from .poses import parse_numbers

    robot = _load(args)
    if (args.q is None) == (args.pose is None):
        raise InputError("capacity: give exactly one of --q Q1,...,Q6 and --pose X,Y,Z,A,B,C")
    branches = None
    if args.q is not None:
        q = parse_numbers(args.q, 6, "--q", " [deg]" if args.deg else " [rad]")
        if args.deg:
            q = [math.radians(v) for v in q]
        res = robot.capacity(robot.check_q(q, what="--q"))
    else:
        T, _ = _pose_T(args.pose)
        sols = robot.ik(T)
        if not sols:
            raise UnreachableError(f"--pose {args.pose}: must be reachable, but {robot.why_unreachable(T)}")
        res = robot.capacity(np.array([s[0] for s in sols]))
        branches = [s[1] for s in sols]
    objs = _cap_objects(robot, res, branches)
    if args.json:
        print(json.dumps(objs[0] if args.q is not None else objs, indent=1))
    else:
        print(f"robot {robot.name}: limits [N*m] = " + ", ".join(f"{v:.0f}" for v in robot.tau_max))
        _print_cap_table(objs, robot)
    return 0


def cmd_calibrate(args) -> int:
    from .calibration import fit_calibration, read_measurements

    robot = _load(args)
    rows = read_measurements(args.measurements, robot)
    result = fit_calibration(robot, rows, fit_tool_mass=args.fit_tool_mass, tool_mass0=args.tool_mass)
    if args.out:
        Path(args.out).write_text(result.to_yaml())
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
    else:
        print(result.report())
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    return run_demo(args.cell, json_out=args.json)


def cmd_map_heatmap(args) -> int:
    """A Figure 3 style heatmap of one slice of a sampling spec, computed on demand."""
    import time

    from .heatmap import (
        compute_slice_direction,
        load_slice_spec,
        render_heatmap,
        slice_extent,
        tool_direction,
        write_csv,
    )
    from .ik import LABELS
    from .poses import parse_numbers
    from .robot import load_robot
    from .slices import compute_slice
    from .statics import COMPONENTS

    src = str(args.spec)
    if src.lower().endswith((".sqlite", ".sqlite3", ".db")):
        raise InputError(f"{src}: prebuilt maps are not supported yet: use a slice spec (e.g. scenes/maps/figure3.yaml)")
    spec = load_slice_spec(src)
    if args.z is not None:
        z = parse_numbers(args.z, 1, "--z", " [m]")[0]
    elif len(spec.heights) == 1:
        z = spec.heights[0]
    else:
        raise InputError(f"{src}: heights_m lists {len(spec.heights)} heights; choose one with --z")
    if args.abc is not None:
        abc = tuple(parse_numbers(args.abc, 3, "--abc", " (A,B,C [deg])"))
    elif len(spec.orientations) == 1:
        abc = spec.orientations[0]
    else:
        raise InputError(f"{src}: orientations_deg lists {len(spec.orientations)}; choose one with --abc A,B,C")
    component = args.component if args.component is not None else spec.component
    if component not in COMPONENTS:
        raise InputError(f"--component must be one of {' '.join(COMPONENTS)}, got {component!r}")
    step = spec.step
    if args.step is not None:
        step = parse_numbers(args.step, 1, "--step", " [m]")[0]
        if not step > 0:
            raise InputError(f"--step must be > 0 m, got {args.step}")
    branches = spec.branches
    if args.branch != "best":
        if args.branch not in LABELS:
            raise InputError(f"--branch must be 'best' or a branch label ({', '.join(LABELS)}), got {args.branch!r}")
        if branches is not None and args.branch not in branches:
            raise InputError(f"--branch {args.branch} is excluded by the spec's filters.branches ({', '.join(branches)})")
        branches = (args.branch,)
    robot = load_robot(spec.robot)
    cell, name = spec.load_cell()
    extent = slice_extent(robot, abc, spec.workspace, step)
    if extent / step > 5000:
        raise InputError(f"--step {step:g} m is too fine for a {extent:.2f} m half-width (at most 5000 points per half-axis)")
    t0 = time.perf_counter()
    if args.frame == "base":
        sl = compute_slice(robot, z, abc, component, step=step, extent=extent, branches=branches)
    else:
        d = tool_direction(component, abc)
        sl = compute_slice_direction(robot, z, abc, d, step=step, extent=extent, branches=branches, component=component)
    dt = time.perf_counter() - t0
    peak, (px, py) = sl.peak()
    unit, scale = ("kN*m", 1e3) if component.startswith("t") else ("kN", 1e3)
    iy, ix = int(np.argmin(np.abs(sl.y - py))), int(np.argmin(np.abs(sl.x - px)))
    lj = int(sl.limiting[iy, ix])
    print(
        f"{robot.name}: z = {z:g} m, A, B, C = {abc[0]:g}, {abc[1]:g}, {abc[2]:g} deg, {component} ({args.frame} frame), "
        f"{sl.x.size} x {sl.y.size} points at {step:g} m in {dt:.1f} s"
    )
    if peak > 0:
        print(
            f"peak {peak / scale:.2f} {unit} at (x, y) = ({px:.3f}, {py:.3f}) m (base frame), "
            f"branch {sl.branch_label(iy, ix)}, limited by {_ax(lj + 1 if lj >= 0 else None)}"
        )
    else:
        print("peak 0: nothing reachable with this capacity on the slice")
    render_heatmap(sl, robot, args.out, cell=cell, robot_name=name, frame=args.frame)
    print(f"wrote {args.out}")
    if args.csv:
        write_csv(sl, args.csv)
        print(f"wrote {args.csv}")
    return 0


def cmd_place(args) -> int:
    """Where to clamp the specimen of a testing motion: exit 0 feasible, 1 infeasible."""
    from .cell import load_cell
    from .motion import load_motion
    from .placement import format_report, place
    from .poses import parse_numbers

    cell = load_cell(args.cell)
    motion = load_motion(args.motion)
    prefer = parse_numbers(args.prefer, 2, "--prefer", " (X,Y [m], cell frame)") if args.prefer else None
    step = parse_numbers(args.step, 1, "--step", " [m]")[0] if args.step is not None else 0.001
    safety = parse_numbers(args.safety, 1, "--safety", "")[0] if args.safety is not None else 1.0
    res = place(
        cell, motion, robots=args.robot or None, force_map=args.map, top_k=args.top, step=step, safety=safety,
        snap=args.snap, rank="nearest" if prefer else "margin", prefer_xy=prefer, fallbacks=not args.no_fallbacks,
    )
    if args.json:
        print(json.dumps(res.to_json(), indent=1))
    else:
        print(format_report(res, cell))
    return 0 if res.feasible else 1


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="casp", description="casp-twin: computer aided specimen placement for robot-based component testing")
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    s = sub.add_parser("ik", help="every inverse-kinematics solution of a TCP pose within the joint limits")
    _robot_args(s)
    s.add_argument("--pose", required=True, help="X,Y,Z,A,B,C (m, deg; KUKA ABC) in the robot's base frame")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_ik)

    s = sub.add_parser("capacity", help="largest forces and torques per axis at a configuration or pose")
    _robot_args(s)
    s.add_argument("--q", default=None, help="Q1,...,Q6 joint angles (rad, or deg with --deg)")
    s.add_argument("--pose", default=None, help="X,Y,Z,A,B,C (m, deg): every IK branch")
    s.add_argument("--deg", action="store_true", help="--q is in degrees")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_capacity)

    s = sub.add_parser("calibrate", help="fit joint effort scales (and tool mass) to measured forces")
    _robot_args(s)
    s.add_argument("measurements", help="CSV: q1..q6 [deg] or x,y,z,a,b,c [m, deg] (+ branch), component, force")
    s.add_argument("--fit-tool-mass", action="store_true", help="also fit the tool mass [kg]")
    s.add_argument("--tool-mass", type=float, default=None, help="starting tool mass [kg] (default: the model's)")
    s.add_argument("--out", default=None, help="write the fitted parameters as YAML")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_calibrate)

    s = sub.add_parser("place", help="automatic specimen placement of a testing motion, with fallback suggestions")
    s.add_argument("--cell", required=True, help="cell YAML (e.g. scenes/dual_cell.yaml)")
    s.add_argument("--motion", required=True, help="testing-motion YAML (e.g. scenes/motions/tensile_25kN.yaml)")
    s.add_argument("--map", default=None, help="prebuilt force-torque map (.sqlite) for the candidates (default: on demand)")
    s.add_argument("--top", type=int, default=5, help="how many distinct placements to return (default 5)")
    s.add_argument("--robot", action="append", default=None, help="only this robot of the cell (repeatable; default: all)")
    s.add_argument("--step", default=None, help="path check step [m] (default 0.001)")
    s.add_argument("--safety", default=None, help="required margin of the full wrench at every step (default 1.0)")
    s.add_argument("--snap", action="store_true", help="only start points above the field's slot crossings")
    s.add_argument("--prefer", default=None, help="rank by distance to X,Y [m] on the field (cell frame), feasible first")
    s.add_argument("--no-fallbacks", action="store_true", help="do not search suggestions when nothing is feasible")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_place)

    s = sub.add_parser("demo", help="the bundled demo: the paper's case study on the dual cell")
    s.add_argument("--cell", default=None, help="cell YAML (default: scenes/dual_cell.yaml)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("map", help="capacity maps: heatmaps of slices (paper Figure 3)")
    msub = s.add_subparsers(dest="map_cmd", required=True, parser_class=_Parser)
    h = msub.add_parser("heatmap", help="a Figure 3 style heatmap of one (z, A, B, C) slice, computed on demand")
    h.add_argument("spec", metavar="SPEC", help="slice spec YAML (e.g. scenes/maps/figure3.yaml); prebuilt .sqlite maps: not yet")
    h.add_argument("--z", default=None, help="height Z [m] in the robot base frame (default: the spec's)")
    h.add_argument("--abc", default=None, help="tool orientation A,B,C [deg] (default: the spec's)")
    h.add_argument("--component", default=None, help="fx+ fy+ fz+ ta+ tb+ tc+ fx- ... tc- (default: the spec's)")
    h.add_argument("--frame", default="base", choices=("base", "tool"), help="axes of --component (default base)")
    h.add_argument("--branch", default="best", help="'best' (default) or one IK branch label, e.g. front-up-noflip")
    h.add_argument("--step", default=None, help="grid step [m] (default: the spec's)")
    h.add_argument("--out", required=True, help="PNG to write")
    h.add_argument("--csv", default=None, help="also write the grid as CSV: x,y,value,branch,limiting_joint")
    h.set_defaults(func=cmd_map_heatmap)
    return p


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string (in every subcommand) that takes a value."""
    out: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                out |= _value_options(sp)
        elif action.option_strings and action.nargs != 0:
            out.update(action.option_strings)
    return out


def _glue_negative_values(argv: list[str], value_opts: set[str]) -> list[str]:
    """``--pose -0.5,1,...`` -> ``--pose=-0.5,1,...``: argparse would take a value that starts
    with '-' for an option; poses and joint angles often do."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok in value_opts and nxt is not None and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        args = parser.parse_args(_glue_negative_values(argv, _value_options(parser)))
        return int(args.func(args) or 0)
    except InfeasibleError as e:
        print(f"casp: {e}", file=sys.stderr)
        return 1
    except InputError as e:
        print(f"casp: error: {e}", file=sys.stderr)
        return 2
    except CaspError as e:
        print(f"casp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("casp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
