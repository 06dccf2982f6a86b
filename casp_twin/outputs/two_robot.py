"""Exports of a two-robot dry run (``docs/two-robot.md``, "Exports"): what the one-robot dry run
writes (:mod:`casp_twin.outputs.export`, :mod:`casp_twin.engines.preview`, :mod:`casp_twin.outputs.setup_sheet`), for both
robots of one test on one clock.

* ``trajectory_robot_1.csv/.json``, ``trajectory_robot_2.csv/.json``: the one-robot files'
  columns (:data:`casp_twin.outputs.export.CSV_COLUMNS`, each robot's joints and its TCP in its own base
  frame). Both files hold the same rows: row ``k`` of one file and row ``k`` of the other are
  the same instant (the dry run's clock is common, and the load phase is decimated on the union
  of both robots' kept samples). The JSON ``meta.two_robot`` says which robot, its role, the
  mode, the synchronisation points and the other robot's file.
* ``<program>_robot_1.src/.dat``, ``<program>_robot_2.src/.dat``: each robot's KRL program, the
  one-robot structure (:func:`casp_twin.outputs.export.krl_program`) plus the synchronisation: a ``wait``
  phase is no motion but a wait for the other robot; at every :class:`SyncPoint` each program
  writes ``; SYNC <name>: <text>``, an advance-run stop, sets its output ``<name>_OUT`` and waits
  for its input ``<name>_IN`` (the other robot's ``<name>_OUT``, wired by the cell). The signals
  are declared in the ``.dat``, numbers marked CELL TO FILL IN (defaults from
  ``DryRunOptions.krl_sync_io``: the first ``$OUT`` and ``$IN`` numbers, one per sync point in
  order). Handshake rules (why: :func:`sync_steps`).
* ``preview.html``: both robots animated on the common clock, the set-up's bodies (the yoke and
  the specimen move with the TCP their ``moves_with`` names during the load), each robot's force
  arrow, the overlay with each robot's phase, the time and each robot's force.
* ``setup.png``, ``setup.pdf``: the set-up sheet for both robots (:func:`write_two_robot_setup_sheet`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..models.setup import SetupPlan, SyncPoint

__all__ = [
    "DEFAULT_SYNC_IO",
    "ROLES",
    "common_rows",
    "export_names",
    "krl_programs",
    "sync_steps",
    "write_two_robot_exports",
    "write_two_robot_preview",
    "write_two_robot_setup_sheet",
]

ROLES = ("robot_1", "robot_2")
#: first ``$OUT`` and first ``$IN`` number of the synchronisation signals (one each per sync
#: point, in order): defaults, NOT the cell's numbers (``DryRunOptions.krl_sync_io``)
DEFAULT_SYNC_IO = (101, 101)
_ROBOT_COLORS = {"robot_1": 0xF28C28, "robot_2": 0xC2255C}
_ROBOT_LABEL = {"robot_1": "#ffd8a8", "robot_2": "#fcc2d7"}
_BODY_COLORS = {"fixture": 0x3A7BD5, "specimen": 0xFFD43B, "yoke": 0x868E96, "component": 0x748FFC, "grip": 0x495057}
_HOLDING = ("clamp", "load")  # phases in which a robot's jaw is closed on its grip


# --------------------------------------------------------------------------- checks, rows
def _check(plan: SetupPlan, trajs: dict, sync) -> tuple[list[str], list[SyncPoint]]:
    names = list(plan.robots)
    if set(trajs) != set(names):
        raise InputError(f"two-robot exports: trajectories must be given for {', '.join(names)}, got {', '.join(map(str, trajs))}")
    t0 = np.asarray(trajs[names[0]].t, dtype=float)
    t1 = np.asarray(trajs[names[1]].t, dtype=float)
    if t0.shape != t1.shape or not np.allclose(t0, t1, rtol=0, atol=1e-9):
        raise InputError(f"two-robot exports: {names[0]} and {names[1]} must be on one clock (the same sample times), "
                         f"got {t0.size} and {t1.size} samples ending at {t0[-1]:.3f} and {t1[-1]:.3f} s")
    sync = sorted(sync, key=lambda s: s.t)
    seen = set()
    for s in sync:
        if not (isinstance(s.name, str) and s.name.isidentifier() and s.name.isascii() and len(s.name) <= 20):
            raise InputError(f"sync point name must be a KRL name of at most 20 characters (+ _OUT / _IN), got {s.name!r}")
        if s.name.upper() in seen:
            raise InputError(f"sync point name {s.name!r} is given twice")
        seen.add(s.name.upper())
        if not (math.isfinite(s.t) and t0[0] - 1e-9 <= s.t <= t0[-1] + 1e-9):
            raise InputError(f"sync point {s.name}: t must be on the dry run's clock (0..{t0[-1]:.3f} s), got {s.t}")
    return names, sync


def common_rows(trajs: dict, load_period: float | None) -> np.ndarray:
    """Indices (M,) of the samples both robots' trajectory files hold: the union of each robot's
    :func:`casp_twin.outputs.export.export_rows` (every sample except the decimated load phase), so the
    files' rows line up in time."""
    from .export import export_rows

    rows = [export_rows(tr, load_period) for tr in trajs.values()]
    return np.unique(np.concatenate(rows))


class _JawPhase:
    """A phase with its jaw state from the procedure (a ``wait`` is ``closed`` between the robot's
    clamp and its release: it holds the part), everything else from the phase itself."""

    def __init__(self, ph, jaw: str):
        self._ph, self.jaw = ph, jaw

    def __getattr__(self, k):
        return getattr(self._ph, k)


def _with_jaw(traj):
    """``traj`` with each phase's jaw state as the robot's jaw really is (closed from its clamp
    to its release), for the trajectory JSON."""
    closed, phases = False, []
    for ph in traj.phases:
        if ph.phase == "clamp":
            closed = True
        elif ph.phase == "release":
            closed = False
        phases.append(_JawPhase(ph, "closed" if closed else "open"))
    return dataclasses.replace(traj, phases=phases)


class _Phases:
    def __init__(self, phases):
        self.phases = list(phases)


def _krl_phases(traj) -> list:
    """The phases as the KRL program sees them: a later ``load`` phase in which the robot does
    not move (its load is shorter than the other's: it holds its end pose, still loaded) is a
    ``wait`` (no motion); the first load phase is the load path."""
    out, seen = [], False
    for ph in traj.phases:
        if ph.phase == "load":
            q = np.atleast_2d(np.asarray(ph.q, dtype=float))
            if seen and np.abs(q - q[0]).max() < 1e-9:
                ph = dataclasses.replace(ph, phase="wait")
            seen = True
        out.append(ph)
    return out


def _bounds(traj) -> np.ndarray:
    """Start time [s] of each phase and the end: (n + 1,)."""
    d = [float(np.asarray(ph.t)[-1]) if np.asarray(ph.t).size else 0.0 for ph in traj.phases]
    return np.concatenate([[0.0], np.cumsum(d)])


def _jaw_closed_at(traj, t: float) -> bool:
    """Whether the robot's jaw is closed at time ``t`` [s] (after its clamp began, before its
    release began)."""
    b = _bounds(traj)
    closed = False
    for i, ph in enumerate(traj.phases):
        if b[i] > t + 1e-9:
            break
        if ph.phase == "clamp":
            closed = True
        elif ph.phase == "release":
            closed = False
    return closed


# --------------------------------------------------------------------------- KRL
def _ascii(text: str) -> str:
    """One line of plain ASCII for a KRL comment (controllers read the files as ANSI)."""
    return " ".join(str(text).split()).encode("ascii", "replace").decode("ascii")


def _signal_names(s: SyncPoint) -> tuple[str, str]:
    return f"{s.name}_OUT", f"{s.name}_IN"


def sync_signal_table(sync, other: str, io=DEFAULT_SYNC_IO) -> tuple:
    """The synchronisation signals of one robot's program: ``((name, kind, number, what), ...)``,
    outputs ``io[0], io[0] + 1, ...`` and inputs ``io[1], io[1] + 1, ...`` in sync order."""
    out0, in0 = (int(v) for v in io)
    rows = []
    for k, s in enumerate(sync):
        o, i = _signal_names(s)
        rows.append((o, "$OUT", out0 + k, f"output: this robot has reached {s.name} (wire to {other}'s {i})"))
        rows.append((i, "$IN", in0 + k, f"input: {other} has reached {s.name} ({other}'s {o})"))
    return tuple(rows)


def sync_steps(s: SyncPoint, robot: str, other: str, phase: str = "wait") -> list:
    """The steps of one robot at a sync point: the comment, an advance-run stop (``WAIT SEC 0``:
    the output is set when the robot stands there, not when the advance pointer passes), its
    output TRUE and the wait for the other robot's output (a barrier: neither robot goes on
    before both have reached the point, whichever the dry run had waiting).

    Handshake over a whole program (both programs pass the same sync points in the same order):
    at the start every own output is set FALSE (:func:`_start_steps`); an output is a level,
    TRUE from its sync point on; after the last sync point :func:`_end_steps` sets them back to
    FALSE without racing the other robot. ``tests/test_coop_export.py`` checks both programs'
    texts over every interleaving of two runs in a row: no deadlock, and no wait passes on a
    signal left from the previous run."""
    from .export import KrlComment, KrlSignal, KrlWait

    o, i = _signal_names(s)
    who = " and ".join(s.waits) if s.waits else "neither robot (both arrive at once in the dry run)"
    return [KrlComment(phase, f"SYNC {s.name}: {_ascii(s.text)}"),
            KrlComment(phase, f"  (t = {s.t:.3f} s in the dry run; waiting there: {who})"),
            KrlWait(phase, seconds=0.0, comment="advance-run stop: set the output when the robot stands here"),
            KrlSignal(o, True, phase, f"{robot} has reached {s.name}"),
            KrlWait(phase, signal=i, comment=f"wait until {other} has reached {s.name}")]


def _start_steps(sync, phase: str) -> list:
    from .export import KrlComment, KrlSignal, KrlWait

    out = [KrlComment(phase, "reset of the sync outputs: this robot's sync outputs FALSE (a completed run leaves them FALSE;"),
           KrlComment(phase, "  after an aborted run reset BOTH robots' outputs before starting both programs)")]
    out += [KrlSignal(_signal_names(s)[0], False, phase) for s in sync]
    # the other robot's last output is FALSE once it has ended the previous run's handshake
    # (_end_steps): before that this robot must not set its first output again, or the other
    # one, still waiting for this robot's first output to fall, would wait for ever
    return out + [KrlWait(phase, signal=_signal_names(sync[-1])[1], value=False,
                          comment="the other robot has ended its previous run (or never ran)")]


def _end_steps(sync, other: str, phase: str) -> list:
    """After the last sync point: every output but the last back to FALSE (the other robot is past
    all of them: it has reached the last one), then wait until the other robot has reset its first
    output (it is past the last sync point too, so it no longer waits for this robot's last
    output), then the last output FALSE. Both programs end with every output FALSE, and no wait
    of the next run can pass on a signal left from this one."""
    from .export import KrlComment, KrlSignal, KrlWait

    out = [KrlComment(phase, "end of the sync handshake: outputs back to FALSE for the next run")]
    out += [KrlSignal(_signal_names(s)[0], False, phase) for s in sync[:-1]]
    out += [KrlWait(phase, signal=_signal_names(sync[0])[1], value=False, comment=f"{other} is past the last sync point too"),
            KrlSignal(_signal_names(sync[-1])[0], False, phase)]
    return out


def _events(robot: str, other: str, phases, other_traj, sync, period: float, fixture: bool) -> dict:
    """Boundary index -> steps: each sync point at the phase boundary it falls on (within 1.5
    periods) or, inside a ``wait``, at that wait's end; a HALT before a clamp when there is no
    fixture and the other robot does not hold the part yet (the operator hands the specimen in),
    and before a release when the other robot no longer holds it (the operator secures the part)."""
    from .export import KrlHalt, KrlWait

    traj = _Phases(phases)
    b = _bounds(traj)
    names = [ph.phase for ph in phases]
    n = len(names)
    ev: dict[int, list] = {}
    placed = []
    for s in sync:
        dist = np.abs(b - s.t)
        k = int(np.flatnonzero(dist <= dist.min() + 1e-9)[-1])  # ties (a zero-length phase): the later one
        if abs(b[k] - s.t) > 1.5 * period:
            i = int(np.searchsorted(b, s.t, side="right") - 1)
            i = min(max(i, 0), n - 1)
            if names[i] != "wait":
                raise InputError(f"sync point {s.name} at t = {s.t:.3f} s is inside {robot}'s {names[i]} phase "
                                 f"({b[i]:.3f}..{b[i + 1]:.3f} s): a robot meets the other at a phase boundary or in a wait")
            k = i + 1
        placed.append(k)
        ev.setdefault(k, []).append(s)
    if placed != sorted(placed):
        raise InputError(f"sync points {', '.join(s.name for s in sync)} are not in the order of {robot}'s phases")
    if "load" in names:
        i_load = names.index("load")
        at_load = [s.name for s, k in zip(sync, placed, strict=True) if k == i_load]
        if not at_load:
            raise InputError(f"no sync point at the start of {robot}'s load phase (t = {b[i_load]:.3f} s): "
                             "both robots' loads must start together after a sync point")
        for s, k in zip(sync, placed, strict=True):
            if s.name == "SYNC_LOAD_START" and k != i_load:
                raise InputError(f"sync point SYNC_LOAD_START (t = {s.t:.3f} s) is not at the start of {robot}'s load phase (t = {b[i_load]:.3f} s)")
    out: dict[int, list] = {}
    last = sync[-1].name if sync else None
    for k in sorted(ev):
        steps = []
        for s in ev[k]:
            steps += sync_steps(s, robot, other)
            if s.name == last:
                steps += _end_steps(sync, other, "wait")
        out[k] = steps
    if sync:
        out.setdefault(0, [])
        out[0] = _start_steps(sync, "wait") + out[0]
    for i, ph in enumerate(traj.phases):
        msg = None
        if ph.phase == "clamp" and not fixture and not _jaw_closed_at(other_traj, b[i]):
            msg = f"CASP: hand the specimen into the open jaw of {robot}, hold it, then START"
        elif ph.phase == "release" and not _jaw_closed_at(other_traj, b[i]):
            msg = f"CASP: {other} has let go - secure the part (crane or by hand), then START"
        if msg:
            out.setdefault(i, []).extend([KrlWait("wait", seconds=0.0, comment="advance-run stop: the message when the robot stands"),
                                          KrlHalt("wait", msg[:80])])
    return out


def _jsonable(v):
    """``v`` with numpy arrays and scalars as lists and numbers (a mode's ``info`` may hold them)."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def export_names(program: str = "casp_dryrun") -> tuple[str, ...]:
    """Every file :func:`write_two_robot_exports` writes (for the dry run's list of its own files)."""
    out = []
    for role in ROLES:
        out += [f"trajectory_{role}.csv", f"trajectory_{role}.json", f"{program}_{role}.src", f"{program}_{role}.dat"]
    return tuple(out) + ("setup.png", "setup.pdf", "preview.html")


def program_name(base: str, role: str) -> str:
    name = f"{base}_{role}"
    if len(name) > 24:
        raise InputError(f"KRL program name {base!r} + _{role} is {len(name)} characters; KRL allows 24 (use a shorter --program)")
    return name


def _pivot_load(robot, ph, T_rb_inv=None, chord: float = 1e-4):
    """The load path of a robot whose load turns about a pivot away from its TCP (a yoke about
    its load point): LIN segments through its sampled TCP poses, each short enough that the
    chord leaves the arc by at most ``chord`` [m], at the sampled speeds (:class:`KrlLoad`)."""
    from .export import KrlLoad, _rot_angle_deg

    q = np.asarray(ph.q, dtype=float)
    t = np.asarray(ph.t, dtype=float)
    T = robot.fk(q, check=False)
    ang = math.radians(_rot_angle_deg(T[0], T[-1]))
    lever = max(float(np.linalg.norm(T[-1, :3, 3] - T[0, :3, 3])) / max(ang, 1e-9), 1e-3) if ang > 1e-9 else 0.0
    if ang <= 1e-9 or lever <= 0:
        pieces = 1
    else:  # chord deviation of an arc of radius r over an angle a: r (1 - cos(a / 2))
        a_max = 2.0 * math.acos(max(-1.0, 1.0 - chord / lever))
        pieces = max(1, int(math.ceil(ang / max(a_max, 1e-6))), int(math.ceil(ang / math.radians(90.0))))
    idx = np.unique(np.linspace(0, q.shape[0] - 1, pieces + 1).round().astype(int))
    P = T[idx]
    dur = float(t[-1] - t[0]) if t.size > 1 else 1.0
    lin = float(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1).sum())
    v = lin / dur if lin > 1e-9 else None
    w = ang / dur if ang > 1e-9 else None
    if v is None and w is None:
        v = 1e-6
    return KrlLoad(tuple(P), velocity=v, angular_velocity=w)


def krl_programs(cell, motion, robots: dict, plan: SetupPlan, trajs: dict, sync, options, clearance=None) -> dict:
    """Both robots' :class:`casp_twin.outputs.export.KrlProgram` (role -> program), see the module doc.

    ``clearance``: robot name -> {``approach``/``retreat``: (W-1,) smallest clearance along each
    joint segment [m]} (C_PTP approximation where safe, as for one robot), or None: exact stops."""
    from .export import KrlIO, krl_program, krl_tool, monitoring_lines

    names, sync = _check(plan, trajs, sync)
    if len(sync) == 1:  # the end handshake needs two points: add one at the end of both programs
        end = float(trajs[names[0]].t[-1])
        sync = sync + [SyncPoint("SYNC_END", end, (), "both programs at their end")]
    io = tuple(int(v) for v in (getattr(options, "krl_sync_io", None) or DEFAULT_SYNC_IO))
    jaw = tuple(options.krl_io)
    n_sync = len(sync)
    for kind, first, used in (("$OUT", io[0], set(jaw[:2])), ("$IN", io[1], set(jaw[2:]))):
        clash = sorted(used & set(range(first, first + n_sync)))
        if clash:
            raise InputError(f"KRL sync signals {kind}[{first}..{first + n_sync - 1}] overlap the jaw's {kind}{clash}: "
                             "choose other numbers (--krl-sync-io / --krl-io)")
    period = float(getattr(options, "period", 0.012))
    out = {}
    for i, (role, name) in enumerate(zip(ROLES, names, strict=True)):
        other = names[1 - i]
        robot, traj = robots[name], trajs[name]
        part = plan.part(name)
        phases = _krl_phases(traj)
        ev = _events(name, other, phases, trajs[other], sync, period, plan.fixture is not None)
        ld = plan.loads[i]
        load_ph = next((ph for ph in traj.phases if ph.phase == "load"), None)
        load = None
        if ld.pivot_base is not None and any(c.angular for c in ld.components) and load_ph is not None:
            load = _pivot_load(robot, load_ph)
        w = np.asarray(part.w_cell[0], dtype=float)
        header = [
            f"TWO-ROBOT TEST, mode {plan.mode}: this is {name}'s program ({role}); {other} runs {program_name(options.program, ROLES[1 - i])}.",
            "Start BOTH programs; they meet at the SYNC points below (named signals, wired by the cell;",
            "the cell's cooperation package or PLC does the real handshake and its safety).",
            f"Motion {motion.name}; {name}: branch {part.branch}, min margin {float(np.min(part.margins)):.3f} (its share of the load)",
            f"Start TCP (base) {', '.join(f'{1000 * v:.1f}' for v in part.T_base_start[:3, 3])} mm; planner "
            f"{getattr(options, 'planner', '?')}, seed {getattr(options, 'seed', '?')}",
            f"{name} exerts at the start F = ({', '.join(f'{v / 1e3:.2f}' for v in w[:3])}) kN, "
            f"M = ({', '.join(f'{v / 1e3:.2f}' for v in w[3:])}) kN*m (cell axes, at its TCP)",
            "Sync points (both programs, this order): " + ", ".join(s.name for s in sync),
            "The load starts after the HALT on both robots and the sync point there: acknowledge and START both.",
        ]
        mon = list(monitoring_lines(motion)) + [f"{name}'s share: monitor its own F/T sensor against its wrench above"]
        prog = krl_program(
            robot, phases, program_name(options.program, role), header=header, velocity_scale=options.velocity_scale,
            T_robroot_base=np.linalg.inv(cell.T_cell_base(name)),
            base_name="the cell frame (clamping field corner, x along its length, z up)",
            tool=krl_tool(robot, cell.robot(name).tool.name), monitoring=mon,
            tool_no=options.krl_tool_no, base_no=options.krl_base_no, io=KrlIO(*options.krl_io), margin=options.margin,
            clearance=(clearance or {}).get(name), load=load, events=ev,
            sync_signals=sync_signal_table(sync, other, io),
        )
        out[role] = prog
    return out


# --------------------------------------------------------------------------- preview
def _tcp_cell(cell, robot, name: str, q) -> np.ndarray:
    return np.asarray(cell.T_cell_base(name), dtype=float) @ robot.fk(np.atleast_2d(q), check=False)


def _body_tracks(cell, robots: dict, plan: SetupPlan, trajs: dict) -> dict:
    """Object name -> (K, 4, 4) cell poses of every body that moves with a robot's TCP during the
    load (``Body.moves_with``): rigidly with that TCP from its load start to its load end, then
    held where the load left it."""
    out, tcp = {}, {}
    for body in plan.bodies:
        r = body.moves_with
        if r not in trajs:
            continue
        tr = trajs[r]
        load = np.flatnonzero(np.asarray(tr.phase) == "load")
        if load.size < 2:
            continue
        K = tr.t.size
        T_b = np.asarray(body.T_cell, dtype=float)
        Ts = np.repeat(T_b[None], K, axis=0)
        if r not in tcp:  # one FK per robot, whatever the number of bodies it carries
            tcp[r] = _tcp_cell(cell, robots[r], r, tr.q[load[0] : load[-1] + 1])
        Tt = tcp[r]
        rel = np.linalg.inv(Tt[0]) @ T_b
        Ts[load[0] : load[-1] + 1] = Tt @ rel
        Ts[load[-1] + 1 :] = Ts[load[-1]]
        out[f"body_{body.name}"] = Ts
    return out


def write_two_robot_preview(path, cell, robots: dict, plan: SetupPlan, trajs: dict, title: str,
                            load_preview_s: float = 6.0, force_timeline=None, fps: int = 10) -> Path:
    """``preview.html``: both robots animated on the common clock (module doc)."""
    from ..engines import preview as pv

    names = list(plan.robots)
    missing = [pl.name for pl in cell.robots if pl.name not in robots]
    if missing:
        raise InputError(f"two-robot preview: robots must hold every robot of cell {cell.name} (it draws all), missing {', '.join(missing)}")
    vis = pv.recording_visualizer()
    sc = pv.Scene(vis)
    qs = {n: np.asarray(trajs[n].q[0], dtype=float) for n in names}
    glass = {n: pv._tool_links(robots[n]) for n in names}
    colors = {pl.name: pv._COLORS["robot"] for pl in cell.robots}
    colors.update({n: _ROBOT_COLORS[r] for r, n in zip(ROLES, names, strict=True)})
    sc.add_cell(cell, robots, qs, see_through=glass, colors=colors)
    for pl in cell.robots:
        b = cell.T_cell_base(pl.name)[:3, 3]
        if pl.name in names:
            role = ROLES[names.index(pl.name)]
            who = f"{pl.name} ({plan.mode})" if pl.name == role else f"{pl.name} ({role}, {plan.mode})"
            sc.add_label(f"robot_{pl.name}", b, who, _ROBOT_LABEL[role], 14, side="below")
        else:
            sc.add_label(f"robot_{pl.name}", b, f"{pl.name} (parked)", "#dddddd", 12, side="below")
    for body in plan.bodies:
        col = _BODY_COLORS.get(body.role, 0xADB5BD)
        params = tuple(float(v) for v in body.params)
        if body.kind == "cylinder" and body.role == "specimen":
            params = (max(params[0], pv.SPECIMEN_MIN_DRAWN_RADIUS), params[1])
        sc.add_body(f"body_{body.name}", body.kind, params, body.T_cell, col, opacity=0.55 if body.role == "yoke" else 1.0)
        p = np.asarray(body.T_cell, dtype=float)[:3, 3]
        if body.role == "grip":  # small and at the TCP: its robot's label says enough
            continue
        if body.kind == "box":
            text = f"{body.role} {' x '.join(f'{1000 * v:.0f}' for v in params)} mm"
        else:
            text = f"{body.role} d {2000 * float(body.params[0]):.0f} mm"
        if body.moves_with:
            text += f" (moves with {body.moves_with})"
        side = {"specimen": "left", "yoke": "above", "fixture": "right"}.get(body.role, "right")
        sc.add_label(f"body_{body.name}", p + ([0.0, 0.0, 0.1] if body.role == "yoke" else 0.0), text, "#e9ecef", 11, side=side)
    if plan.fixture is None:
        lp = np.mean([np.asarray(p.T_cell_start)[:3, 3] for p in plan.parts], axis=0)
        sc.add_label("no_fixture", lp + [0.0, 0.0, 0.35], "no fixture: the specimen hangs between the grippers", "#a5d8ff", 12)
    forces, torques = {}, {}
    for role, n, part in zip(ROLES, names, plan.parts, strict=True):
        T0 = np.asarray(part.T_cell_start, dtype=float)
        sc.add_triad(f"start_{role}", T0)
        f = np.asarray(part.w_cell[0][:3], dtype=float)
        fn = float(np.linalg.norm(f))
        forces[n] = fn
        torques[n] = float(np.linalg.norm(np.asarray(part.w_cell[0][3:], dtype=float)))
        if fn > 0:
            v = f / fn * max(0.3, pv.FORCE_ARROW_M_PER_KN * fn / 1000.0)
            sc.add_arrow(f"force_{role}", T0[:3, 3], v, 0xE03131, radius=0.02)
            sc.add_label(f"force_{role}", T0[:3, 3] + v, f"{n}: planned F = {fn / 1000:.1f} kN", "#ffc9c9", 14)
        tr = trajs[n]
        load = np.flatnonzero(np.asarray(tr.phase) == "load")
        if load.size >= 2:
            sel = load[:: max(1, load.size // 100)]
            P = _tcp_cell(cell, robots[n], n, tr.q[np.append(sel, load[-1])])[:, :3, 3]
            sc.add_line(f"load_{role}", P, pv._COLORS["load"])
    # one load compression for both robots: from the first load start to the last load end
    loads = [np.flatnonzero(np.asarray(trajs[n].phase) == "load") for n in names]
    span = None
    if all(ld.size for ld in loads):
        span = (min(int(ld[0]) for ld in loads), max(int(ld[-1]) for ld in loads))
    t_real = np.asarray(trajs[names[0]].t, dtype=float)
    tp = pv.preview_timeline(trajs[names[0]], load_preview_s, load_span=span)
    sc.animate_tracks(tp, {n: trajs[n].q for n in names}, bodies=_body_tracks(cell, robots, plan, trajs), fps=fps)
    pts = []
    for n, part in zip(names, plan.parts, strict=True):
        pts += [np.asarray(cell.T_cell_base(n)[:3, 3], dtype=float) + [0.0, 0.0, 1.2], np.asarray(part.T_cell_start)[:3, 3]]
    f = cell.field
    mid = np.mean([cell.T_cell_base(n)[:3, 3] for n in names], axis=0)
    side = np.array([f.length / 2, f.width / 2, 0.0]) - mid  # from the field's far side, raised: the
    a = math.radians(20.0)  # grippers and the bodies between them seen from above, both robots behind
    side = np.array([math.cos(a) * side[0] - math.sin(a) * side[1], math.sin(a) * side[0] + math.cos(a) * side[1]])
    target = pv.frame_points_camera(vis, pts, side=side, distance=0.75, up=0.7)
    tracks = [{"robot": n, "timeline": pv._timeline(tp, t_real, trajs[n].phase), "force_n": forces[n], "torque_nm": torques[n]}
              for n in names]
    vis.window.overlay = pv.overlay_html(sc.labels, tracks[0]["timeline"], forces[names[0]], force_timeline, target, tracks=tracks)
    return pv.write_static_html(path, vis, title=title)


# --------------------------------------------------------------------------- set-up sheet
def sheet_numbers_two(cell, motion, plan: SetupPlan, sync) -> dict:
    """The numbers the two-robot set-up sheet prints (JSON-ready)."""
    from .setup_sheet import _abc, _deg, slot_number

    f = cell.field
    out = {"mode": plan.mode, "robots": [], "fixture": None, "sync": [], "min_margin": plan.min_margin}
    for role, part in zip(ROLES, plan.parts, strict=True):
        T_c, T_b = np.asarray(part.T_cell_start, dtype=float), np.asarray(part.T_base_start, dtype=float)
        k = int(np.argmin(part.margins))
        out["robots"].append({
            "role": role, "robot": part.robot, "branch": part.branch,
            "base_cell_m": [float(v) for v in cell.T_cell_base(part.robot)[:3, 3]],
            "start_cell_mm": [1000 * float(v) for v in T_c[:3, 3]], "start_cell_abc_deg": _abc(T_c),
            "start_base_mm": [1000 * float(v) for v in T_b[:3, 3]], "start_base_abc_deg": _abc(T_b),
            "q_start_deg": _deg(part.Q[0]), "min_margin": float(part.margins[k]), "min_margin_step": k,
            "limiting_joint": int(part.limiting[k]) or None,
            "force_start_cell_N": [float(v) for v in part.w_cell[0][:3]],
            "torque_start_cell_Nm": [float(v) for v in part.w_cell[0][3:]],
        })
    if plan.fixture is not None:
        c, size, yaw = plan.fixture
        cx, cy = float(c[0]), float(c[1])
        out["fixture"] = {
            "center_cell_m": [float(v) for v in c], "size_m": [float(v) for v in size], "yaw_deg": math.degrees(float(yaw)),
            "from_edges_mm": {"x0": 1000 * cx, "x_far": 1000 * (f.length - cx), "y0": 1000 * cy, "y_far": 1000 * (f.width - cy)},
            "slots": [slot_number(cx, f.slot_offset[0], f.slot_pitch[0]), slot_number(cy, f.slot_offset[1], f.slot_pitch[1])],
            "corners_cell_m": f.footprint_corners((cx, cy), (float(size[0]) / 2, float(size[1]) / 2), float(yaw)).tolist(),
        }
    out["sync"] = [{"name": s.name, "t_s": float(s.t), "waits": list(s.waits), "text": s.text} for s in sync]
    out["bodies"] = [{"name": b.name, "role": b.role, "kind": b.kind, "center_cell_m": [float(v) for v in np.asarray(b.T_cell)[:3, 3]],
                      "moves_with": b.moves_with, "gripped_by": list(b.gripped_by)} for b in plan.bodies]
    return out


def _side_view(ex, f, n, plan, cols) -> None:
    """Elevation looking along +y (cell x across, z up, to scale): the field surface, the fixture,
    the bodies (boxes as their x-z outline, cylinders as their axis), both start TCPs with the
    height above the field and each robot's force direction."""
    from matplotlib.patches import Rectangle

    ex.axhline(f.surface_z, color="black", lw=1.5)
    xs, zs = [], [f.surface_z]
    for b in plan.bodies:
        T = np.asarray(b.T_cell, dtype=float)
        c = T[:3, 3]
        if b.kind == "box":
            # the box's extent along cell x and z (its corners projected)
            sx, sy, sz = (float(v) / 2 for v in b.params)
            corners = np.array([[i * sx, j * sy, k * sz] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) @ T[:3, :3].T + c
            lo, hi = corners.min(axis=0), corners.max(axis=0)
            col = "#1c5fb8" if b.role == "fixture" else "#868e96"
            ex.add_patch(Rectangle((lo[0], lo[2]), hi[0] - lo[0], hi[2] - lo[2], facecolor=col, alpha=0.35, edgecolor=col))
            xs += [lo[0], hi[0]]
            zs += [lo[2], hi[2]]
        else:
            r, L = (float(v) for v in b.params)
            a = T[:3, 2] * L / 2
            ex.plot([c[0] - a[0], c[0] + a[0]], [c[2] - a[2], c[2] + a[2]], color="#444" if b.role == "specimen" else "#495057",
                    lw=max(1.5, 2 * 72 * r / 2), solid_capstyle="butt")
            xs += [c[0]]
            zs += [c[2] - abs(a[2]), c[2] + abs(a[2])]
    for r in n["robots"]:
        st = np.asarray(r["start_cell_mm"]) / 1000.0
        fv = np.asarray(r["force_start_cell_N"])
        fn = float(np.linalg.norm(fv))
        col = cols[r["role"]]
        ex.plot(st[0], st[2], marker="o", color=col, ms=6, zorder=5)
        if fn > 0:
            d = fv / fn * 0.3
            ex.annotate("", xy=(st[0] + d[0], st[2] + d[2]), xytext=(st[0], st[2]),
                        arrowprops={"arrowstyle": "-|>", "color": "#2b8a3e", "lw": 2}, zorder=6)
        ex.text(st[0] + 0.05, st[2] - 0.05, f"{r['role']} TCP {1000 * (st[2] - f.surface_z):.0f} mm\nabove the field",
                fontsize=6.5, color=col, va="top")
        xs.append(st[0])
        zs.append(st[2] + 0.35)
    if n["fixture"] is not None:
        fx = n["fixture"]
        top = fx["center_cell_m"][2] + fx["size_m"][2] / 2
        ex.text(fx["center_cell_m"][0] + 0.12, f.surface_z + 0.05, f"fixture top {1000 * (top - f.surface_z):.0f} mm",
                fontsize=6.5, color="#1c5fb8")
    ex.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
    ex.set_ylim(f.surface_z - 0.05, max(zs) + 0.05)
    ex.set_aspect("equal")
    ex.set_title("side view looking along +y (cell x, z; to scale); green: each robot's force", fontsize=8)
    ex.tick_params(labelsize=6)


def write_two_robot_setup_sheet(out_dir, cell, motion, plan: SetupPlan, sync, programs=None,
                                test_name: str | None = None, date: str | None = None, dpi: int = 150) -> dict:
    """``setup.png`` and ``setup.pdf`` for a two-robot test: the field from above to scale with
    both bases, both start TCPs and force directions, the fixture (position from the field edges
    and in slot numbers) or "no fixture: specimen between the grippers", the bodies; and the
    numbers of both robots (start pose cell/base, A1..A6, branch, minimum margin, wrench), the
    fixture, the load, the termination criteria and the sync list. Returns
    ``{"setup.png", "setup.pdf", "numbers"}``."""
    import datetime as _dt
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon, Rectangle
    from matplotlib.text import Text

    from .files import atomic_path
    from .setup_sheet import A4_LANDSCAPE_IN, _criteria_text, _load_text, _slot_text, _z

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = sheet_numbers_two(cell, motion, plan, sync)
    f = cell.field
    name = test_name or motion.name
    date = date or _dt.datetime.now(_dt.timezone.utc).date().isoformat()
    cols = {"robot_1": "#d9480f", "robot_2": "#a61e4d"}
    fig = plt.figure(figsize=A4_LANDSCAPE_IN)
    fig.text(0.03, 0.955, f"CASP set-up sheet (two robots): {name}", fontsize=15, weight="bold")
    progs = "   KRL " + ", ".join(programs) if programs else ""
    fig.text(0.03, 0.925, f"cell {cell.name}   date {date}   mode {plan.mode}: both robots run the test{progs}", fontsize=10)
    fig.text(0.97, 0.955, "from a casp-twin dry run: check on site before clamping", fontsize=8, ha="right", color="#a00")

    ax = fig.add_axes([0.035, 0.05, 0.58, 0.56])
    bases = [r["base_cell_m"] for r in n["robots"]]
    xs = [0.0, f.length] + [b[0] for b in bases]
    ys = [0.0, f.width] + [b[1] for b in bases]
    ax.set_xlim(min(xs) - 0.45, max(xs) + 0.45)
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.45)
    ax.set_aspect("equal")
    ax.add_patch(Rectangle((0, 0), f.length, f.width, facecolor="#eef0f3", edgecolor="black", lw=1.2, zorder=0))
    nx, ny = f.slot_counts
    for k, x in enumerate(f.slot_offset[0] + f.slot_pitch[0] * np.arange(nx)):
        ax.plot([x, x], [0, f.width], color="#9aa3ad", lw=0.5, zorder=1)
        ax.text(x, f.width + 0.04, str(k + 1), ha="center", va="bottom", fontsize=5.5, color="#333")
    for k, y in enumerate(f.slot_offset[1] + f.slot_pitch[1] * np.arange(ny)):
        ax.plot([0, f.length], [y, y], color="#9aa3ad", lw=0.5, zorder=1)
        ax.text(-0.04, y, str(k + 1), ha="right", va="center", fontsize=5.5, color="#333")
    ax.text(f.length / 2, f.width + 0.17, f"x slots 1..{nx} (pitch {1000 * f.slot_pitch[0]:g} mm, slot 1 at "
            f"{1000 * f.slot_offset[0]:g} mm)", ha="center", fontsize=7)
    for pl in cell.robots:  # a parked third robot, if any
        if pl.name not in plan.robots:
            b = cell.T_cell_base(pl.name)[:3, 3]
            ax.plot(b[0], b[1], marker="o", ms=10, mfc="white", mec="#555", mew=2)
            ax.text(b[0] + 0.12, b[1] - 0.22, f"{pl.name}: parked", fontsize=7, color="#555", va="top")
    for r in n["robots"]:
        col = cols[r["role"]]
        b = r["base_cell_m"]
        ax.plot(b[0], b[1], marker="o", ms=14, mfc="white", mec=col, mew=2.5, zorder=5)
        ax.plot(b[0], b[1], marker="+", ms=10, color=col, mew=1.5, zorder=6)
        who = r["robot"] if r["robot"] == r["role"] else f"{r['robot']} ({r['role']})"
        ax.text(b[0] + 0.12, b[1] - 0.22, f"{who}\nbase ({1000 * b[0]:.0f}, {1000 * b[1]:.0f}) mm",
                fontsize=8, color=col, weight="bold", va="top")
        st = np.asarray(r["start_cell_mm"]) / 1000.0
        ax.plot(st[0], st[1], marker="o", ms=6, color=col, zorder=7)
        fv = np.asarray(r["force_start_cell_N"])
        h = float(np.hypot(fv[0], fv[1]))
        fn = float(np.linalg.norm(fv))
        if fn > 0 and h > 0.2 * fn:
            ax.annotate("", xy=(st[0] + 0.4 * fv[0] / h, st[1] + 0.4 * fv[1] / h), xytext=(st[0], st[1]),
                        arrowprops={"arrowstyle": "-|>", "color": "#2b8a3e", "lw": 2}, zorder=7)
        ax.text(st[0], st[1] + 0.08, f"{r['role']} TCP\nF {fn / 1e3:.1f} kN" + (" (up)" if fv[2] > 0.9 * fn else " (down)" if fv[2] < -0.9 * fn else ""),
                fontsize=7, color=col, ha="center", va="bottom", zorder=8, bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0})
    for b in n["bodies"]:
        if b["role"] in ("yoke", "specimen", "component"):
            p = b["center_cell_m"]
            ax.plot(p[0], p[1], marker="s", ms=5, color="#495057", zorder=6)
    if len(n["robots"]) == 2:
        p1, p2 = (np.asarray(r["start_cell_mm"]) / 1000.0 for r in n["robots"])
        ax.plot([p1[0], p2[0]], [p1[1], p2[1]], color="#495057", lw=3, alpha=0.6, zorder=4)
    fx = n["fixture"]
    if fx is not None:
        corners = np.asarray(fx["corners_cell_m"])
        ax.add_patch(Polygon(corners, closed=True, facecolor="#1c5fb8", alpha=0.35, edgecolor="#1c5fb8", lw=1.5, zorder=3))
        cx, cy = fx["center_cell_m"][:2]
        ax.plot(cx, cy, marker="x", color="#1c5fb8", ms=8, mew=2, zorder=6)
        ax.annotate("", xy=(cx, cy), xytext=(0, cy), arrowprops={"arrowstyle": "<->", "color": "#1c5fb8", "lw": 0.9}, zorder=4)
        ax.text(cx / 2, cy - 0.04, f"{fx['from_edges_mm']['x0']:.0f} mm", color="#1c5fb8", fontsize=8, ha="center", va="top")
        ax.annotate("", xy=(cx, cy), xytext=(cx, 0), arrowprops={"arrowstyle": "<->", "color": "#1c5fb8", "lw": 0.9}, zorder=4)
        ax.text(cx + 0.04, cy / 2, f"{fx['from_edges_mm']['y0']:.0f} mm", color="#1c5fb8", fontsize=8, rotation=90, va="center")
    else:
        ax.text(f.length / 2, f.width / 2, "no fixture: specimen between the grippers", fontsize=11, color="#1c5fb8",
                ha="center", va="center", weight="bold")
    ax.set_xlabel("cell x [m] (along the field's length)")
    ax.set_ylabel("cell y [m]")
    ax.tick_params(labelsize=7)
    ax.set_title(f"clamping field {f.length:g} m x {f.width:g} m from above, to scale", fontsize=10)

    _side_view(fig.add_axes([0.05, 0.64, 0.55, 0.24]), f, n, plan, cols)

    lines = []
    for r in n["robots"]:
        sc, sb = r["start_cell_mm"], r["start_base_mm"]
        fv, tv = r["force_start_cell_N"], r["torque_start_cell_Nm"]
        who = r["robot"] if r["robot"] == r["role"] else f"{r['robot']} ({r['role']})"
        lines.append((f"{who}: IK branch {r['branch']}", [
            f"start cell X {sc[0]:.1f} Y {sc[1]:.1f} Z {sc[2]:.1f} mm",
            "  A {:.2f} B {:.2f} C {:.2f} deg".format(*(_z(v) for v in r["start_cell_abc_deg"])),
            f"start base X {sb[0]:.1f} Y {sb[1]:.1f} Z {sb[2]:.1f} mm",
            "  A {:.2f} B {:.2f} C {:.2f} deg".format(*(_z(v) for v in r["start_base_abc_deg"])),
            "  ".join(f"A{i + 1} {_z(v):.2f}" for i, v in enumerate(r["q_start_deg"][:3])),
            "  ".join(f"A{i + 4} {_z(v):.2f}" for i, v in enumerate(r["q_start_deg"][3:])),
            f"min margin {r['min_margin']:.3f} (step {r['min_margin_step']}" + (f", joint A{r['limiting_joint']})" if r["limiting_joint"] else ")"),
            "F (" + ", ".join(f"{v / 1e3:.2f}" for v in fv) + ") kN, M (" + ", ".join(f"{v / 1e3:.2f}" for v in tv) + ") kN*m",
        ]))
    if fx is not None:
        fe = fx["from_edges_mm"]
        lines.append(("Fixture", [
            f"{motion.fixture.name or 'fixture'}: {1000 * fx['size_m'][0]:.0f} x {1000 * fx['size_m'][1]:.0f} mm, "
            f"{1000 * fx['size_m'][2]:.0f} mm high, yaw {fx['yaw_deg']:.1f} deg",
            f"centre from x = 0 edge {fe['x0']:.0f} mm, from y = 0 edge {fe['y0']:.0f} mm",
            f"slots: x {_slot_text(fx['slots'][0])}, y {_slot_text(fx['slots'][1])}"]))
    else:
        lines.append(("Fixture", ["none: the specimen hangs between the grippers (handed in by the operator)"]))
    lines.append(("Load path", _load_text(motion) + [f"two-robot min margin {n['min_margin']:.3f}"]))
    crit = _criteria_text(motion)
    if crit:
        lines.append(("Stop the test when (F/T monitoring)", [c.strip() for c in crit]))
    lines.append(("Sync points (both KRL programs, in order)",
                  [f"{s['name']} t {s['t_s']:.1f} s: {s['text']}" + (f" (waits: {', '.join(s['waits'])})" if s["waits"] else "")
                   for s in n["sync"]] or ["none"]))
    y = 0.89
    for head, body in lines:
        fig.text(0.635, y, head, fontsize=8.5, weight="bold")
        y -= 0.021
        for ln in body:
            for k, part in enumerate(textwrap.wrap(ln, 70) or [""]):
                fig.text(0.64 + (0.01 if k else 0.0), y, part, fontsize=6.8, family="monospace")
                y -= 0.0175
        y -= 0.008
    fig.text(0.635, max(y, 0.02), "Positions: cell frame = field corner (0, 0), x along the length, z up. Data: the cell\n"
             "and motion files (ASSUMPTION / ESTIMATE marked there).", fontsize=6, color="#555", va="top")
    for t in fig.findobj(Text):
        t.set_parse_math(False)
    png, pdf = out / "setup.png", out / "setup.pdf"
    try:
        with atomic_path(png) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
        with atomic_path(pdf) as tmp:
            fig.savefig(tmp, format="pdf")
    finally:
        plt.close(fig)
    return {"setup.png": png, "setup.pdf": pdf, "numbers": n, "overflow": y < 0.02}


# --------------------------------------------------------------------------- all of it
def write_two_robot_exports(out_dir, cell, motion, robots, plan: SetupPlan, trajs: dict, sync: list,
                            options, clearance: dict | None = None, force_timeline=None,
                            preview: bool = True) -> dict[str, Path]:
    """Write every two-robot export into ``out_dir`` (module doc); returns file name -> path.

    Args:
        cell, motion: the :class:`casp_twin.models.cell.Cell` and :class:`casp_twin.models.motion.Motion`.
        robots: robot name -> :class:`casp_twin.models.robot.Robot` for every robot of the cell (the
            preview draws them all; the two of ``plan.robots`` run the test).
        plan: the chosen :class:`SetupPlan`.
        trajs: robot name -> :class:`casp_twin.engines.timing.DryRunTrajectory`, both on one clock (the
            same sample times); phases from approach, insert, clamp, wait, load, release,
            depart, retreat (``wait``: the robot holds still for the other).
        sync: the :class:`SyncPoint` list; every point must fall on a phase boundary of both
            robots (within 1.5 periods) or inside a ``wait`` of a robot.
        options: :class:`casp_twin.dryrun.DryRunOptions` (``program``, ``export_period``,
            ``krl_*``, ``krl_sync_io``, ``load_preview_s``, ``velocity_scale``, ``margin``).
        clearance: robot name -> {``approach``/``retreat``: (W-1,) segment clearances [m]} for
            C_PTP approximation, or None (exact stops).
        force_timeline: the simulation's force for the overlay: ``{"t", "n"}`` (both robots'
            common) or robot name -> ``{"t" [s], "n" [N]}``; None: the nominal forces.
    """
    from .export import write_krl_program, write_trajectory_csv, write_trajectory_json

    names, sync_sorted = _check(plan, trajs, sync)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    rows = common_rows(trajs, getattr(options, "export_period", 0.12))
    progs = krl_programs(cell, motion, robots, plan, trajs, sync_sorted, options, clearance)
    sync_json = [{"name": s.name, "t_s": float(s.t), "waits": list(s.waits), "text": s.text} for s in sync_sorted]
    for i, (role, n) in enumerate(zip(ROLES, names, strict=True)):
        other_role = ROLES[1 - i]
        meta = {
            "cell": cell.name, "motion": motion.name, "seed": getattr(options, "seed", None),
            "planner": getattr(options, "planner", None),
            "two_robot": {
                "mode": plan.mode, "robot": n, "role": role, "other": names[1 - i],
                "other_file": f"trajectory_{other_role}.json", "krl_program": progs[role].name,
                "clock": "common: row k of both trajectory files is the same instant",
                "sync": sync_json,
            },
            "placement": _jsonable(plan.to_json()),
            # the files casp simulate --run reads again (as the one-robot trajectory.json's meta)
            "cell_file": str(Path(cell.source).resolve()) if getattr(cell, "source", None) else None,
            "motion_file": str(Path(motion.source).resolve()) if getattr(motion, "source", None) else None,
        }
        stem = f"trajectory_{role}"
        files[f"{stem}.csv"] = write_trajectory_csv(out / f"{stem}.csv", robots[n], trajs[n], rows=rows)
        files[f"{stem}.json"] = write_trajectory_json(out / f"{stem}.json", robots[n], _with_jaw(trajs[n]), meta=meta, rows=rows)
        src, dat = write_krl_program(out, progs[role])
        files[src.name], files[dat.name] = src, dat
    sheet = write_two_robot_setup_sheet(out, cell, motion, plan, sync_sorted, programs=[p.name for p in progs.values()])
    files["setup.png"], files["setup.pdf"] = sheet["setup.png"], sheet["setup.pdf"]
    if preview:  # else the caller writes it once the simulated force is known (write_two_robot_preview)
        files["preview.html"] = write_two_robot_preview(
            out / "preview.html", cell, robots, plan, trajs, f"casp-twin two-robot dry run: {motion.name}",
            float(getattr(options, "load_preview_s", 6.0)), force_timeline)
    return files
