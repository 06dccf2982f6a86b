"""The KRL program as data and as text: the steps of a robot's procedure (:class:`KrlMove`,
:class:`KrlSignal`, :class:`KrlWait`, :class:`KrlComment`, :class:`KrlHalt`) with its tool,
load, base and I/O (:class:`KrlProgram`), rendered into ``NAME.src`` / ``NAME.dat``
(:func:`render_krl`, :func:`write_krl_program`) and read back (:func:`parse_krl_dat`).
Engine-free and robot-model-free: :mod:`casp_twin.outputs.krl` builds the programs of a set-up
from its plan; docs/dryrun.md ("The KRL program") describes the structure.

KRL positions are in mm and deg. The header marks the program as a dry-run export for review:
nobody should run it on a robot before a programmer has checked tool, base, speeds and the cell.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..models.poses import matrix_to_abc
from .files import atomic_write_text
from .text import KRL_MSG_MAX, KRL_REPLACED_NOTE, krl_line, krl_replaced, krl_string

PHASE_ORDER = ("approach", "insert", "clamp", "load", "release", "depart", "retreat")
JOINT_PHASES = ("approach", "retreat")
LINE_PHASES = ("insert", "depart")
DEFAULT_LINE_SPEED = 0.1  # [m/s] insertion and departure (issue 8: slow straight move)
DEFAULT_TOOL_NO = 16  # TOOL_DATA[16]: the last of the 16 tools, least likely to be in use
DEFAULT_BASE_NO = 32  # BASE_DATA[32]: the last of the 32 bases
_MOVE_KINDS = ("PTP", "LIN", "CIRC")
_APPROX = (None, "C_PTP", "C_DIS", "C_ORI")
_SIGNAL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,23}$")
_KRL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,23}$")


def _rot_angle_deg(Ta, Tb) -> float:
    c = (np.trace(np.asarray(Tb)[:3, :3] @ np.asarray(Ta)[:3, :3].T) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))



@dataclass(frozen=True)
class KrlLoad:
    """The load path for KRL: TCP poses (4, 4) in the base frame [m] from the start through
    any intermediate poses to the end, passed with ``LIN`` moves (one per pair; a rotation
    needs intermediate poses when it exceeds 180 deg, KRL interpolates the shorter way), at
    the test velocity ``velocity`` [m/s] (``$VEL.CP``) and/or ``angular_velocity`` [rad/s]
    (``$VEL.ORI1``, ``$VEL.ORI2``)."""

    poses: tuple
    velocity: float | None = None
    angular_velocity: float | None = None
    acceleration: float = 0.5  # [m/s^2], $ACC.CP

    @classmethod
    def line(cls, T_start, T_end, velocity: float, acceleration: float = 0.5) -> KrlLoad:
        return cls((np.asarray(T_start, float), np.asarray(T_end, float)), velocity=velocity, acceleration=acceleration)

    def check(self) -> None:
        P = [np.asarray(T, dtype=float) for T in self.poses]
        if len(P) < 2 or any(T.shape != (4, 4) or not np.isfinite(T).all() for T in P):
            raise InputError(f"load path needs at least 2 finite (4, 4) poses, got {len(P)}")
        if self.velocity is None and self.angular_velocity is None:
            raise InputError("load velocity must be > 0, got neither a velocity nor an angular velocity")
        for what, v in (("load velocity", self.velocity), ("load angular velocity", self.angular_velocity)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"{what} must be > 0, got {v}")
        for k in range(len(P) - 1):
            ang = _rot_angle_deg(P[k], P[k + 1])
            if ang >= 179.0:
                raise InputError(f"load path poses {k} and {k + 1} are {ang:.1f} deg apart; a LIN needs < 179 deg (add intermediate poses)")


@dataclass(frozen=True)
class KrlTool:
    """Tool and load data of the program (``TOOL_DATA[n]``, ``LOAD_DATA[n]``).

    Attributes:
        T_flange_tcp: (4, 4) the TCP in KUKA's FLANGE frame [m] (``$TOOL``).
        mass: tool mass [kg] (``LOAD.M``).
        T_flange_cm: (4, 4) centre of mass and principal axes of inertia in the FLANGE frame
            [m] (``LOAD.CM``).
        inertia: (3,) principal moments of inertia about the ``T_flange_cm`` axes [kg*m^2]
            (``LOAD.J``).
        name: the tool's name; source: where the numbers come from (comment lines).
    """

    T_flange_tcp: np.ndarray
    mass: float
    T_flange_cm: np.ndarray
    inertia: tuple
    name: str = "tool"
    source: tuple = ()

    def __post_init__(self):
        for what in ("T_flange_tcp", "T_flange_cm"):
            T = np.asarray(getattr(self, what), dtype=float)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise InputError(f"KrlTool.{what} must be a finite (4, 4) transform, got shape {list(T.shape)}")
            object.__setattr__(self, what, T)
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise InputError(f"KrlTool.mass must be a finite number >= 0 kg, got {self.mass}")
        J = tuple(float(v) for v in self.inertia)
        if len(J) != 3 or not all(math.isfinite(v) and v >= 0 for v in J):
            raise InputError(f"KrlTool.inertia must be 3 finite numbers >= 0 kg*m^2, got {list(self.inertia)}")
        object.__setattr__(self, "inertia", J)


@dataclass(frozen=True)
class KrlMove:
    """One motion statement.

    Attributes:
        kind: ``PTP`` (target (6,) joints [rad], an ``E6AXIS`` point), ``LIN`` or ``CIRC``
            (target (4, 4) TCP pose in the program's base frame [m], a ``FRAME`` point).
        phase: the dry-run phase it belongs to (``approach``, ``insert``, ...).
        speed: ``LIN``/``CIRC``: TCP speed [m/s] (``$VEL.CP``); ``PTP``: axis speed as a
            fraction of the maximum (``$VEL_AXIS[i]`` [%]); None: keep the current one.
        angular_speed: orientation speed [rad/s] (``$VEL.ORI1``, ``$VEL.ORI2``) or None.
        approx: None (exact stop), ``C_PTP`` (with ``approx_value`` = ``$APO.CPTP`` [%]),
            ``C_DIS`` (``$APO.CDIS`` [mm]) or ``C_ORI`` (``$APO.CORI`` [deg]).
        aux: ``CIRC`` only: the auxiliary (4, 4) pose on the arc [m].
        comment: a comment printed after the statement.
    """

    kind: str
    target: np.ndarray
    phase: str
    speed: float | None = None
    angular_speed: float | None = None
    approx: str | None = None
    approx_value: float | None = None
    aux: np.ndarray | None = None
    comment: str = ""

    def __post_init__(self):
        if self.kind not in _MOVE_KINDS:
            raise InputError(f"KRL move kind must be one of {', '.join(_MOVE_KINDS)}, got {self.kind!r}")
        T = np.asarray(self.target, dtype=float)
        want = (6,) if self.kind == "PTP" else (4, 4)
        if T.shape != want or not np.isfinite(T).all():
            raise InputError(f"{self.kind} target ({self.phase}) must be finite with shape {list(want)}, got {list(T.shape)}")
        object.__setattr__(self, "target", T)
        if self.approx not in _APPROX:
            raise InputError(f"KRL approximation must be one of C_PTP, C_DIS, C_ORI or None, got {self.approx!r}")
        if self.approx is not None and not (self.approx_value is not None and math.isfinite(self.approx_value) and self.approx_value > 0):
            raise InputError(f"{self.kind} {self.approx} ({self.phase}) needs an approximation value > 0, got {self.approx_value}")
        if self.approx == "C_PTP" and self.kind != "PTP":
            raise InputError(f"C_PTP approximates PTP moves only, got {self.kind}")
        for what, v in (("speed", self.speed), ("angular_speed", self.angular_speed)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"{self.kind} {what} ({self.phase}) must be > 0, got {v}")
        if self.kind == "PTP" and self.speed is not None and self.speed > 1:
            raise InputError(f"PTP speed ({self.phase}) is a fraction of the axis speed in (0, 1], got {self.speed}")
        if self.kind == "CIRC":
            A = None if self.aux is None else np.asarray(self.aux, dtype=float)
            if A is None or A.shape != (4, 4) or not np.isfinite(A).all():
                raise InputError(f"CIRC ({self.phase}) needs a finite (4, 4) auxiliary pose")
            object.__setattr__(self, "aux", A)


@dataclass(frozen=True)
class KrlSignal:
    """Set the named output ``signal`` to ``value`` (a ``SIGNAL`` of :class:`KrlIO`)."""

    signal: str
    value: bool
    phase: str
    comment: str = ""


@dataclass(frozen=True)
class KrlWait:
    """Wait for the named input ``signal`` to be TRUE (``value`` False: to be FALSE,
    ``WAIT FOR NOT``), and/or for ``seconds`` [s]."""

    phase: str
    signal: str | None = None
    seconds: float | None = None
    comment: str = ""
    value: bool = True

    def __post_init__(self):
        if self.signal is None and self.seconds is None:
            raise InputError(f"KRL wait ({self.phase}) needs a signal or a time")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds >= 0):
            raise InputError(f"KRL wait ({self.phase}) seconds must be >= 0, got {self.seconds}")


@dataclass(frozen=True)
class KrlComment:
    """A comment line in the program (``; text``), e.g. a synchronisation point's name."""

    phase: str
    text: str


@dataclass(frozen=True)
class KrlHalt:
    """``HALT`` after an acknowledgement message on the smartPAD (``Set_KrlMsg(#QUIT, ...)``,
    KSS 8 user messages; at most 80 characters)."""

    phase: str
    message: str


@dataclass(frozen=True)
class KrlIO:
    """Digital I/O of the jaw: output numbers (``$OUT[n]``) that open and close the upper
    jaw and input numbers (``$IN[n]``) that report it open or closed. THE CELL'S TO FILL IN:
    the defaults are not the cell's numbers, and every declaration in the program says so."""

    jaw_close_out: int = 17
    jaw_open_out: int = 18
    jaw_closed_in: int = 17
    jaw_open_in: int = 18

    def __post_init__(self):
        for k in ("jaw_close_out", "jaw_open_out", "jaw_closed_in", "jaw_open_in"):
            v = getattr(self, k)
            if not (isinstance(v, int) and 1 <= v <= 8192):
                raise InputError(f"KRL I/O {k} must be an integer in 1..8192, got {v!r}")
        if self.jaw_close_out == self.jaw_open_out:
            raise InputError(f"KRL I/O jaw_close_out and jaw_open_out must differ, both are {self.jaw_close_out}")
        if self.jaw_closed_in == self.jaw_open_in:
            raise InputError(f"KRL I/O jaw_closed_in and jaw_open_in must differ, both are {self.jaw_closed_in}")

    def signals(self) -> dict:
        """Signal name -> (``$OUT`` or ``$IN``, number, what it does)."""
        return {
            "JAW_CLOSE": ("$OUT", self.jaw_close_out, "output: close the upper jaw"),
            "JAW_OPEN": ("$OUT", self.jaw_open_out, "output: open the upper jaw"),
            "JAW_IS_CLOSED": ("$IN", self.jaw_closed_in, "input: the upper jaw is closed"),
            "JAW_IS_OPEN": ("$IN", self.jaw_open_in, "input: the upper jaw is open"),
        }


@dataclass(frozen=True)
class KrlProgram:
    """Everything the KRL writer needs (no engine, no robot model).

    Attributes:
        name: program name (letter or _, then letters, digits, _; at most 24 characters).
        robot: the robot's name (comment).
        steps: the procedure, in order: :class:`KrlMove`, :class:`KrlSignal`,
            :class:`KrlWait`, :class:`KrlHalt`.
        tool: :class:`KrlTool`; tool_no: ``TOOL_DATA``/``LOAD_DATA`` index (1..16).
        T_robroot_base: (4, 4) the program's base in the robot's ROBROOT frame [m]
            (``BASE_DATA[base_no]``, valid when ``$WORLD = $ROBROOT``); base_no: 1..32.
        base_name: what the base is (comment), e.g. ``cell frame (clamping field corner)``.
        io: :class:`KrlIO`. monitoring: the force/torque monitoring the cell must run (text).
        header: extra comment lines (placement, margins) for the reviewer.
        acc_cp: path acceleration [m/s^2] (``$ACC.CP``).
        sync_signals: further named signals, declared in ``NAME.dat`` (``SIGNAL``; two-robot
            programs: the synchronisation outputs and inputs, :mod:`casp_twin.outputs.krl`):
            ``((name, "$OUT" or "$IN", number, what), ...)``.
        abc_reference: A, B, C [deg] (in the base) of the TCP where the first LIN starts: the
            written A and C continue from it without a +-360 deg jump.
    """

    name: str
    robot: str
    steps: tuple
    tool: KrlTool
    T_robroot_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    base_name: str = "robot base (ROBROOT)"
    tool_no: int = DEFAULT_TOOL_NO
    base_no: int = DEFAULT_BASE_NO
    io: KrlIO = field(default_factory=KrlIO)
    monitoring: tuple = ()
    header: tuple = ()
    acc_cp: float = 0.5
    abc_reference: tuple | None = None  # A, B, C [deg] of the TCP before the first Cartesian point
    sync_signals: tuple = ()  # ((name, "$OUT" | "$IN", number, what), ...): declared in the .dat

    def signals(self) -> dict:
        """Every signal the program may use: name -> (``$OUT`` or ``$IN``, number, what)."""
        out = dict(self.io.signals())
        for name, kind, num, what in self.sync_signals:
            out[name] = (kind, num, what)
        return out

    def __post_init__(self):
        if not _KRL_NAME.match(self.name or ""):
            raise InputError(
                f"KRL program name must start with a letter or _ and have at most 24 letters, digits or _, got {self.name!r}"
            )
        if not (isinstance(self.tool_no, int) and 1 <= self.tool_no <= 16):
            raise InputError(f"KRL tool number must be an integer in 1..16 (TOOL_DATA[1..16]), got {self.tool_no!r}")
        if not (isinstance(self.base_no, int) and 1 <= self.base_no <= 32):
            raise InputError(f"KRL base number must be an integer in 1..32 (BASE_DATA[1..32]), got {self.base_no!r}")
        T = np.asarray(self.T_robroot_base, dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError(f"KrlProgram.T_robroot_base must be a finite (4, 4) transform, got shape {list(T.shape)}")
        object.__setattr__(self, "T_robroot_base", T)
        object.__setattr__(self, "steps", tuple(self.steps))
        if not any(isinstance(s, KrlMove) for s in self.steps):
            raise InputError("a KRL program needs at least one move")
        object.__setattr__(self, "sync_signals", tuple(tuple(x) for x in self.sync_signals))
        for name, kind, num, _ in self.sync_signals:
            if not _SIGNAL_NAME.match(name) or name in self.io.signals():
                raise InputError(f"KRL signal name must be a KRL name of at most 24 characters, not a jaw signal, got {name!r}")
            if kind not in ("$OUT", "$IN") or not (isinstance(num, int) and 1 <= num <= 8192):
                raise InputError(f"KRL signal {name}: must be $OUT or $IN with a number in 1..8192, got {kind}[{num!r}]")
        sig = self.signals()
        for s in self.steps:
            name = s.signal if isinstance(s, (KrlSignal, KrlWait)) else None
            if name is not None and name not in sig:
                raise InputError(f"KRL signal {name!r} ({s.phase}) is not one of {', '.join(sig)}")
            if isinstance(s, KrlSignal) and sig[name][0] != "$OUT":
                raise InputError(f"KRL signal {name} is an input; only outputs can be set")
            if isinstance(s, KrlWait) and name is not None and sig[name][0] != "$IN":
                raise InputError(f"KRL wait for {name}: waits are for inputs")



# ------------------------------------------------------------------ rendering the text
def _num(v: float, nd: int = 4) -> str:
    s = f"{v:.{nd}f}"
    return "0.0" if float(s) == 0 else s


def _e6axis(q) -> str:
    d = [math.degrees(float(v)) for v in q]
    ax = ",".join(f"A{i + 1} {_num(v)}" for i, v in enumerate(d))
    return "{" + ax + ",E1 0.0,E2 0.0,E3 0.0,E4 0.0,E5 0.0,E6 0.0}"


def _abc_continuous(T_list, reference=None) -> list[np.ndarray]:
    """KUKA A, B, C [deg] of each pose, A and C unwrapped along the list (whole turns added
    so no angle jumps by more than 180 deg from its predecessor, the first from
    ``reference`` (A, B, C [deg]) when given; KRL takes any real angle)."""
    out, prev = [], (None if reference is None else np.asarray(reference, dtype=float))
    for T in T_list:
        abc = matrix_to_abc(np.asarray(T, dtype=float)[:3, :3]).astype(float)
        if prev is None:  # -180 and +180 are the same angle: the first point says +180
            for i in (0, 2):
                if abc[i] < -180.0 + 1e-6:
                    abc[i] += 360.0
        else:
            for i in (0, 2):
                abc[i] = prev[i] + ((abc[i] - prev[i] + 180.0) % 360.0 - 180.0)
        out.append(abc)
        prev = abc
    return out


def _frame(T, abc=None) -> str:
    T = np.asarray(T, dtype=float)
    x, y, z = (1000.0 * T[:3, 3]).tolist()
    a, b, c = (matrix_to_abc(T[:3, :3]) if abc is None else abc).tolist()
    return "{" + f"X {_num(x)},Y {_num(y)},Z {_num(z)},A {_num(a)},B {_num(b)},C {_num(c)}" + "}"


def _load_data(tool: KrlTool) -> str:
    J = tool.inertia
    return ("{M " + _num(tool.mass, 3) + ",CM " + _frame(tool.T_flange_cm)
            + ",J {X " + _num(J[0], 4) + ",Y " + _num(J[1], 4) + ",Z " + _num(J[2], 4) + "}}")


_PHASE_TEXT = {
    "approach": "approach: PTP through the planned joint waypoints (collision-checked in the dry run)",
    "insert": "insert: LIN along the specimen axis into the open jaw",
    "clamp": "clamp: close the upper jaw on the specimen",
    "load": "load: the destructive test path at the test speed, without stopping",
    "release": "release: open the upper jaw",
    "depart": "depart: LIN back along the specimen axis",
    "retreat": "retreat: PTP through the planned joint waypoints",
    "wait": "wait: no motion; the robot waits for the other robot (synchronisation below)",
}


def render_krl(prog: KrlProgram) -> tuple[str, str]:
    """The text of ``NAME.src`` and ``NAME.dat`` (LF line ends; :func:`write_krl_program`
    writes CRLF). Structure: docs/dryrun.md, "The KRL program"."""
    t, n = prog.tool, prog.name
    frames = [s for s in prog.steps if isinstance(s, KrlMove) and s.kind != "PTP"]
    abc = _abc_continuous([s.target for s in frames], prog.abc_reference)
    abc_of = {id(s): a for s, a in zip(frames, abc, strict=True)}
    sig = prog.io.signals()
    used = [k for k in sig if any(getattr(s, "signal", None) == k for s in prog.steps)]
    sig = prog.signals()
    info = [
        "=====================================================================",
        "CASP DRY-RUN EXPORT - FOR REVIEW ONLY, NOT RELEASED FOR PRODUCTION",
        "Generated by casp-twin from a simulated dry run. A robot programmer must",
        "check tool, load, base, every position, the speeds, the I/O and the cell",
        "(collision zones, second robot) before this runs on a robot; run it first",
        "in T1 at reduced override.",
        f"Robot: {prog.robot}. Tool: TOOL_DATA[{prog.tool_no}] + LOAD_DATA[{prog.tool_no}] ({t.name});",
        f"base: BASE_DATA[{prog.base_no}] = {prog.base_name}.",
        "BASE_DATA assumes $WORLD = $ROBROOT; replace it by the measured base if not.",
        "Cartesian points in mm and deg (KUKA A, B, C), axis points in deg.",
        "Axis and path accelerations: BAS (#INITMOV) defaults and $ACC.CP below;",
        "the dry run's timing assumed each axis at full speed in 0.5 s (ASSUMPTION).",
        "=====================================================================",
    ]
    mon = ["FORCE/TORQUE MONITORING THE CELL MUST RUN (not in this program):",
           *(prog.monitoring or ["(no termination criteria given: define them before the test)"]),
           "The program moves the load path at the test speed; it does not read the",
           "F/T sensor. The cell's monitoring must stop the robot on these criteria."]
    src = ["&ACCESS RVP", "&REL 1", f"DEF {n}( )"]
    src += [f"  ; {line}" if line else "  ;" for line in info + [""] + mon + [""] + list(prog.header)]
    if used:  # only what the program uses is declared
        src += ["", "  ;FOLD DECLARATIONS"]
        for k in used:
            kind, num, what = sig[k]
            src.append(f"  SIGNAL {k} {kind}[{num}]  ; {what}; CELL TO FILL IN: {num} is a default, not this cell's number")
        src.append("  ;ENDFOLD (DECLARATIONS)")
    src += ["", "  ;FOLD INI",
            "    ;FOLD BASISTECH INI",
            "      GLOBAL INTERRUPT DECL 3 WHEN $STOPMESS==TRUE DO IR_STOPM ( )",
            "      INTERRUPT ON 3",
            "      BAS (#INITMOV,0 )",
            "    ;ENDFOLD (BASISTECH INI)",
            "    ;FOLD USER INI",
            f"      ; writes tool {prog.tool_no} and base {prog.base_no} of $config.dat: pick numbers free on this controller",
            f"      TOOL_DATA[{prog.tool_no}] = TOOL_CASP",
            f"      LOAD_DATA[{prog.tool_no}] = LOAD_CASP",
            f"      BASE_DATA[{prog.base_no}] = BASE_CASP",
            "    ;ENDFOLD (USER INI)",
            "  ;ENDFOLD (INI)", "",
            f"  BAS (#TOOL,{prog.tool_no} )  ; $TOOL = TOOL_DATA[{prog.tool_no}], $LOAD = LOAD_DATA[{prog.tool_no}]",
            f"  BAS (#BASE,{prog.base_no} )  ; $BASE = BASE_DATA[{prog.base_no}]",
            "  $ACC.CP = " + _num(prog.acc_cp, 4)]
    names: list[tuple[str, str]] = []  # (point name, .dat declaration)
    halts: list[str] = []  # the HALT messages, in order
    counters: dict[str, int] = {}
    cur = {"axis": None, "cp": None, "ori": None, "cptp": None, "cdis": None, "cori": None}
    phase = None
    last_load = max((i for i, s in enumerate(prog.steps) if isinstance(s, KrlMove) and s.phase == "load"), default=-1)
    prefix = {"approach": "XAP", "insert": "XIN", "load": "XLOAD", "depart": "XDP", "retreat": "XRT", "wait": "XWT"}
    for i_step, s in enumerate(prog.steps):
        if s.phase != phase:
            if phase is not None:
                src += [f"  ;ENDFOLD ({phase.upper()})"]
            phase = s.phase
            src += ["", f"  ;FOLD {phase.upper()}", f"    ; {_PHASE_TEXT.get(phase, phase)}"]
            if phase == "load":
                src.append("    $ORI_TYPE = #VAR")
        if isinstance(s, KrlSignal):
            src.append(f"    {s.signal} = {'TRUE' if s.value else 'FALSE'}" + (f"  ; {s.comment}" if s.comment else ""))
        elif isinstance(s, KrlComment):
            src.append(f"    ; {s.text}")
        elif isinstance(s, KrlWait):
            if s.signal is not None:
                src.append(f"    WAIT FOR {'' if s.value else 'NOT '}{s.signal}" + (f"  ; {s.comment}" if s.comment else ""))
            else:
                src.append(f"    WAIT SEC {_num(s.seconds, 3)}" + (f"  ; {s.comment}" if s.comment else ""))
        elif isinstance(s, KrlHalt):
            # an acknowledgement message (Set_KrlMsg, KSS 8 user messages), then HALT
            halts.append(krl_string(s.message, KRL_MSG_MAX))  # printable ASCII, no quote, no comment start
            k = len(halts)
            src += [f"    ; {halts[-1]}",
                    f"    CASP_MSG_H{k} = Set_KrlMsg(#QUIT, CASP_MSG{k}, CASP_PAR{k}[], CASP_OPT)  ; message to acknowledge",
                    "    HALT"]
        else:
            pre = prefix.get(s.phase, "XP")
            counters[pre] = counters.get(pre, 0) + 1
            pname = "XLOAD_END" if i_step == last_load else f"{pre}{counters[pre]}"
            if s.kind == "PTP":
                names.append((pname, f"DECL E6AXIS {pname}={_e6axis(s.target)}"))
                if s.speed is not None:
                    pct = max(1, int(round(100.0 * s.speed)))
                    if pct != cur["axis"]:
                        src += [f"    $VEL_AXIS[{i}] = {pct}" for i in range(1, 7)]
                        cur["axis"] = pct
            else:
                names.append((pname, f"DECL FRAME {pname}={_frame(s.target, abc_of[id(s)])}"))
                if s.kind == "CIRC":
                    names.append((pname + "_AUX", f"DECL FRAME {pname}_AUX={_frame(s.aux)}"))
                if s.speed is not None and s.speed != cur["cp"]:
                    src += [f"    ; TCP speed {s.speed * 60000:.6g} mm/min = {s.speed:.6g} m/s", f"    $VEL.CP = {_num(s.speed, 10)}"]
                    cur["cp"] = s.speed
                if s.angular_speed is not None and s.angular_speed != cur["ori"]:
                    d = math.degrees(s.angular_speed)
                    src += [f"    ; orientation speed {d * 60:.6g} deg/min = {d:.6g} deg/s",
                            f"    $VEL.ORI1 = {_num(d, 8)}", f"    $VEL.ORI2 = {_num(d, 8)}"]
                    cur["ori"] = s.angular_speed
            suffix = ""
            if s.approx is not None:
                key = {"C_PTP": "cptp", "C_DIS": "cdis", "C_ORI": "cori"}[s.approx]
                val = int(s.approx_value) if s.approx == "C_PTP" else s.approx_value
                if cur[key] != val:
                    src.append(f"    $APO.{key.upper()} = {val if s.approx == 'C_PTP' else _num(val, 3)}")
                    cur[key] = val
                suffix = " " + s.approx
            target = f"{pname}_AUX, {pname}" if s.kind == "CIRC" else pname
            src.append(f"    {s.kind} {target}{suffix}" + (f"  ; {s.comment}" if s.comment else ""))
    src += [f"  ;ENDFOLD ({phase.upper()})", "END", ""]

    dat = ["&ACCESS RVP", "&REL 1", f"DEFDAT {n}"]
    dat += [f"  ; {line}" if line else "  ;" for line in info]
    dat += [f"  ; tool {t.name}: " + "; ".join(t.source)] if t.source else []
    if prog.sync_signals:
        dat += ["  ; synchronisation signals (the cell's cooperation package or PLC wires each robot's",
                "  ; output to the other robot's input of the same name stem)"]
        dat += [f"  SIGNAL {k} {kind}[{num}]  ; {what}; CELL TO FILL IN: {num} is a default, not this cell's number"
                for k, kind, num, what in prog.sync_signals]
    dat += [f"  DECL FRAME TOOL_CASP={_frame(t.T_flange_tcp)}",
            f"  DECL LOAD LOAD_CASP={_load_data(t)}",
            f"  DECL FRAME BASE_CASP={_frame(prog.T_robroot_base)}"]
    dat += [f"  {d}" for _, d in names]
    for k, msg in enumerate(halts, start=1):
        dat += [f'  DECL KrlMsg_T CASP_MSG{k}={{Modul[] "CASP",Nr {k},Msg_Txt[] "{msg}"}}',
                f"  DECL KrlMsgPar_T CASP_PAR{k}[3]",
                *[f"  CASP_PAR{k}[{i}]={{Par_Type #EMPTY}}" for i in (1, 2, 3)],
                f"  DECL INT CASP_MSG_H{k}=0"]
    if halts:
        dat.append("  DECL KrlMsgOpt_T CASP_OPT={VL_Stop TRUE,Clear_P_Reset TRUE,Log_To_DB FALSE}")
    dat += ["ENDDAT", ""]
    # every line through the one KRL rendering of user text (names in comments, messages):
    # printable ASCII only, so no name ends a comment or a string; the header says when a
    # character was replaced
    if any(krl_replaced(x) for x in src + dat):
        for lines, at in ((src, 3 + len(info) - 1), (dat, 3 + len(info) - 1)):
            lines.insert(at, f"  ; {KRL_REPLACED_NOTE}")
    return "\n".join(krl_line(x) for x in src), "\n".join(krl_line(x) for x in dat)


def write_krl_program(out_dir, prog: KrlProgram):
    """Write ``NAME.src`` and ``NAME.dat`` (CRLF, as on the controller); returns both paths."""
    src, dat = render_krl(prog)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src_path, dat_path = out / f"{prog.name}.src", out / f"{prog.name}.dat"
    atomic_write_text(src_path, src, newline="\r\n")
    atomic_write_text(dat_path, dat, newline="\r\n")
    return src_path, dat_path



_E6AXIS_RE = re.compile(r"DECL\s+E6AXIS\s+(\w+)\s*=\s*\{([^}]*)\}", re.I)
_FRAME_RE = re.compile(r"DECL\s+FRAME\s+(\w+)\s*=\s*\{([^}]*)\}", re.I)


def parse_krl_dat(path) -> dict:
    """Read the ``E6AXIS`` and ``FRAME`` declarations of a .dat back: name -> {component: value}."""
    text = Path(path).read_text()
    out = {}
    for rx in (_E6AXIS_RE, _FRAME_RE):
        for m in rx.finditer(text):
            comps = {}
            for part in m.group(2).split(","):
                k, v = part.strip().split()
                comps[k.upper()] = float(v)
            out[m.group(1)] = comps
    return out
