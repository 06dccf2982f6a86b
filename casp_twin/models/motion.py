"""Testing motions (paper section 4.1): load paths, termination criteria, start height, fixture.

A motion file (YAML, format in ``docs/placement.md``, JSON Schema in
``casp_twin/schemas/motion.schema.json``) is checked twice: by the JSON Schema (structure and
types, with the ``jsonschema`` package) and by this module (units, consistency). Every problem is
an :class:`~casp_twin.errors.InputError` of one line naming the file, the field path
(``load_paths[1].velocity``), the value and the rule.

Frames and units: each load path has a *load frame* whose orientation A, B, C [deg] (KUKA,
``R = Rz(A) Ry(B) Rx(C)``) is given in the base frame of the robot that runs the test; its z axis
is the robot's impact direction. The wrench (what the robot exerts on the specimen, at the TCP)
and the direction of travel are in that load frame. Inside, everything is SI: m, s, rad, N, N*m.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .text import refused_text_rule

__all__ = [
    "Criterion",
    "Fixture",
    "LoadPath",
    "Motion",
    "Specimen",
    "load_motion",
    "parse_quantity",
]

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "motion.schema.json"

#: unit tables: name -> factor to SI
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "velocity": {
        "m/s": 1.0, "mm/s": 1e-3, "cm/s": 1e-2, "m/min": 1 / 60, "cm/min": 1e-2 / 60,
        "mm/min": 1e-3 / 60, "mm/h": 1e-3 / 3600, "m/h": 1 / 3600,
    },
    "angle": {"rad": 1.0, "deg": math.pi / 180, "°": math.pi / 180},
    "angular_velocity": {
        "rad/s": 1.0, "rad/min": 1 / 60, "deg/s": math.pi / 180, "deg/min": math.pi / 180 / 60,
        "rpm": 2 * math.pi / 60, "1/min": 2 * math.pi / 60,
    },
    "force": {"N": 1.0, "kN": 1e3, "MN": 1e6},
    "torque": {"N*m": 1.0, "Nm": 1.0, "N.m": 1.0, "kN*m": 1e3, "kNm": 1e3, "kN.m": 1e3},
    "time": {"s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0},
}

_QTY = re.compile(r"^\s*([-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*(\S+)\s*$")
_CRITERION_UNIT = {"force": "force", "torque": "torque", "time": "time", "distance": "length", "angle": "angle"}
_TOP_KEYS = ("name", "start", "fixture", "load_paths")

#: documented upper bounds of a motion file (docs/placement.md, "Bounds"), checked at parse time
#: so that placement and the dry run never loop or allocate past them
MAX_LOAD_PATHS = 8
MAX_CRITERIA = 32  # criterion sets per load path, and criteria per set
MAX_DURATION_S = 8 * 3600.0  # one load path (length / velocity): the dry run samples every 12 ms
MAX_VELOCITY = 2.0  # [m/s]
MAX_ANGULAR_VELOCITY = 2 * math.pi  # [rad/s]
MAX_FORCE_N = 1e7  # each force component and force criterion [N]
MAX_TORQUE_NM = 1e7  # each torque component and torque criterion [N*m]
MAX_ABS_Z_M = 10.0  # start height [m]
MAX_Z_INTERVAL_M = 3.0  # width of a start-height interval [m] (placement tries every 5 cm)
MAX_SIZE_M = 100.0  # fixture footprint and height, specimen length and diameter [m]
MAX_ANGLE_DEG = 3600.0  # |orientation A, B, C| [deg]
MAX_DIRECTION = 1e6  # |direction component| (the vector is normalised)
MAX_NAME_CHARS = 200  # names and descriptions: at most this many characters (names),
MAX_TEXT_CHARS = 10_000  # ... and this many (descriptions)
_FORCE_COMPONENTS = ("fx", "fy", "fz")
_TORQUE_COMPONENTS = ("ta", "tb", "tc")


# --------------------------------------------------------------------------- messages


def _show(value: Any) -> str:
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, int) and not isinstance(value, bool):
        text = str(value) if abs(value) < 10**30 else "<a very large integer>"
    else:
        try:
            text = json.dumps(value, default=str, ensure_ascii=False)
        except (TypeError, ValueError, RecursionError):
            text = repr(type(value).__name__)
    text = " ".join(text.split())
    return text if len(text) <= 80 else text[:77] + "..."


def _path_str(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out


class _Ctx:
    """The source file and the field path of the value being checked."""

    __slots__ = ("source", "parts")

    def __init__(self, source: str | None, parts: tuple = ()) -> None:
        self.source = source
        self.parts = parts

    def __truediv__(self, key) -> _Ctx:
        return _Ctx(self.source, self.parts + (key,))

    def fail(self, rule: str, value: Any = ...) -> InputError:
        where = self.source or "motion"
        path = _path_str(self.parts)
        got = "" if value is ... else f", got {_show(value)}"
        msg = f"{where}: {path} {rule}{got}" if path else f"{where}: {rule}{got}"
        return InputError(" ".join(msg.split()))


# --------------------------------------------------------------------------- quantities


def parse_quantity(text: Any, kind: str, ctx: _Ctx | None = None) -> float:
    """``'5 mm/min'`` -> SI float, for ``kind`` in :data:`UNITS` (length, velocity, ...).

    Raises:
        InputError: no number, no unit, or a unit of the wrong kind (the message lists the
            allowed units).
    """
    ctx = ctx or _Ctx(None, ("quantity",))
    units = UNITS[kind]
    allowed = ", ".join(units)
    if not isinstance(text, str):
        raise ctx.fail(f"must be a {kind.replace('_', ' ')} with its unit as text (e.g. '1 {next(iter(units))}'; units: {allowed})", text)
    m = _QTY.match(text)
    if not m:
        raise ctx.fail(f"must be a number followed by a {kind.replace('_', ' ')} unit ({allowed})", text)
    unit = m.group(2)
    if unit not in units:
        other = [k for k, tab in UNITS.items() if unit in tab]
        hint = f" ('{unit}' is a {other[0].replace('_', ' ')} unit)" if other else ""
        raise ctx.fail(f"must use a {kind.replace('_', ' ')} unit ({allowed}){hint}", text)
    v = float(m.group(1)) * units[unit]
    if not math.isfinite(v):
        raise ctx.fail("must be finite", text)
    return v


# --------------------------------------------------------------------------- model


@dataclass(frozen=True)
class Criterion:
    """One termination criterion. ``type``: force, torque, time, distance, angle, fracture.

    ``value`` in SI (N, N*m, s, m, rad; None for fracture); ``component`` (force/torque: a
    load-frame component such as ``fz`` or ``magnitude``); fracture: ``force_drop_ratio``
    (0, 1], ``window`` [s], ``min_force`` [N].
    """

    type: str
    value: float | None = None
    component: str = "magnitude"
    force_drop_ratio: float | None = None
    window: float | None = None
    min_force: float | None = None


@dataclass(frozen=True)
class LoadPath:
    """One load path in its load frame (z = impact direction).

    Attributes:
        kind: 'force', 'torque' or 'both'.
        wrench: (6,) required wrench (fx, fy, fz, ta, tb, tc) in the load frame [N, N*m].
        abc_deg: (3,) load-frame orientation A, B, C in the robot base frame [deg].
        direction: (3,) unit vector in the load frame: the travel direction (linear path) or
            the rotation axis through the TCP (rotary path, right-handed).
        velocity: travel speed [m/s] (linear) or None. length: travel [m] or None.
        angular_velocity: [rad/s] (rotary) or None. angle: rotation [rad] or None.
        termination: criterion sets: AND inside a set, OR across sets.
    """

    kind: str
    wrench: np.ndarray
    abc_deg: np.ndarray
    direction: np.ndarray
    velocity: float | None = None
    length: float | None = None
    angular_velocity: float | None = None
    angle: float | None = None
    termination: tuple[tuple[Criterion, ...], ...] = ()
    name: str = ""
    robot: str = "any"  # role: robot_1, robot_2 or any (two-robot tests, casp_twin.models.two_robot)

    @property
    def rotary(self) -> bool:
        return self.angle is not None

    @property
    def duration(self) -> float:
        """Time to travel the whole length or angle [s]."""
        if self.rotary:
            return float(self.angle / self.angular_velocity)
        return float(self.length / self.velocity)

    @property
    def R_load(self) -> np.ndarray:
        """(3, 3) load-frame axes in the robot base frame."""
        from .poses import abc_to_matrix

        return abc_to_matrix(self.abc_deg)


@dataclass(frozen=True)
class Fixture:
    """Lower clamping fixture on the field: ``footprint`` (lx, ly) [m] in the load frame's
    horizontal axes, ``height`` [m] above the field surface."""

    footprint: tuple[float, float]
    height: float
    name: str = ""


@dataclass(frozen=True)
class Specimen:
    """The specimen: free ``length`` [m] along the load-frame z axis, ``diameter`` [m]."""

    length: float | None = None
    diameter: float | None = None
    material: str = ""
    law: Any = None  # casp_twin.models.material.Material (the specimen's material law), or None


@dataclass(frozen=True)
class Motion:
    """A testing motion: superimposed load paths that start together at one start pose.

    ``start_z`` is the start height of the TCP in the robot base frame [m]: a float or an
    interval ``(lo, hi)``. The TCP orientation at the start is ``load_paths[0]``'s load frame.
    """

    name: str
    load_paths: tuple[LoadPath, ...]
    start_z: float | tuple[float, float]
    fixture: Fixture | None  # None only in two_robot mode opposed (no fixture)
    specimen: Specimen | None = None
    description: str = ""
    source: str | None = None
    two_robot: Any = None  # casp_twin.models.two_robot.TwoRobotSpec (both robots at once), or None

    @property
    def z_interval(self) -> tuple[float, float]:
        z = self.start_z
        return (float(z), float(z)) if not isinstance(z, tuple) else z

    @property
    def duration(self) -> float:
        """Duration of the motion [s]: its longest load path."""
        return max(lp.duration for lp in self.load_paths)

    @classmethod
    def from_dict(cls, data: Any, source: str | Path | None = None) -> Motion:
        """Validate parsed YAML/JSON data (file units) and build the motion."""
        return _parse(data, None if source is None else str(source))


# --------------------------------------------------------------------------- validation


@lru_cache(maxsize=1)
def _validator():
    import jsonschema

    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    return jsonschema.Draft202012Validator(schema)


def _prescan(value: Any, ctx: _Ctx, depth: int = 0) -> None:
    """What JSON Schema cannot express: string keys only, finite numbers, bounded nesting."""
    if depth > 50:
        raise ctx.fail("is nested too deeply")
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ctx.fail(f"keys must be strings, got key {_show(k)} ({type(k).__name__})")
            _prescan(v, ctx / k, depth + 1)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _prescan(v, ctx / i, depth + 1)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ctx.fail("must be a finite number", value)
    elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**15:
        raise ctx.fail("must be a number of reasonable size (|x| <= 1e15)", value)
    elif isinstance(value, str):
        # free text may have line breaks and tabs (a YAML block); every other string is a name
        rule = refused_text_rule(value, allow="\n\t" if ctx.parts and ctx.parts[-1] == "description" else "")
        if rule:
            raise ctx.fail(rule)
    elif not isinstance(value, (str, int, float, bool, type(None), dict, list, tuple)):
        raise ctx.fail(f"must be plain YAML data, got a {type(value).__name__}")


def _schema_error(data: Any, source: str | None) -> InputError | None:
    """The first JSON Schema violation as a one-line InputError (None if valid)."""
    import jsonschema

    errors = list(_validator().iter_errors(data))
    if not errors:
        return None
    err = jsonschema.exceptions.best_match(errors)
    # oneOf/anyOf: report the rule of the parent schema, not of a branch
    ctx = _Ctx(source, tuple(err.absolute_path))
    v = err.validator
    if v == "required":
        missing = [k for k in err.validator_value if isinstance(err.instance, dict) and k not in err.instance]
        return (ctx / (missing[0] if missing else "?")).fail("is required but missing")
    if v == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = [k for k in err.instance if k not in allowed] if isinstance(err.instance, dict) else []
        import difflib

        key = extra[0] if extra else "?"
        close = difflib.get_close_matches(key, allowed, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        return (ctx / key).fail(f"is not a known field{hint}; allowed: {', '.join(allowed)}")
    if not err.absolute_path and v == "type":
        return ctx.fail("the motion file must be a mapping with keys name, start, fixture, load_paths", err.instance)
    rule = err.schema.get("description") if isinstance(err.schema, dict) else None
    vv = err.validator_value
    simple = {
        "exclusiveMinimum": lambda: f"must be > {vv:g}",
        "minimum": lambda: f"must be >= {vv:g}",
        "exclusiveMaximum": lambda: f"must be < {vv:g}",
        "maximum": lambda: f"must be <= {vv:g}",
        "type": lambda: f"must be a {vv if isinstance(vv, str) else ' or '.join(vv)}",
        "enum": lambda: "must be one of " + ", ".join(map(str, vv)),
        "minLength": lambda: "must be a non-empty string",
    }
    if not rule and v in simple:
        rule = simple[v]()
    if v in ("minItems", "maxItems") and isinstance(err.instance, list):
        rule = (rule or "has the wrong number of entries") + f" ({len(err.instance)} given)"
    if not rule:
        rule = f"breaks the rule {v}: {err.message}"
    return ctx.fail(rule, err.instance)


def _num(d: dict, key: str, ctx: _Ctx, default=None):
    v = d.get(key, default)
    return None if v is None else float(v)


def _vec(v, ctx: _Ctx, bound: float | None = None, unit: str = "") -> np.ndarray:
    out = np.array([float(x) for x in v], dtype=float)
    if bound is not None:
        for i, x in enumerate(out):
            if not abs(x) <= bound:
                raise (ctx / i).fail(f"must have |value| <= {bound:g}{unit} (casp's documented bound)", v[i])
    return out


def _at_most(x: float, bound: float, ctx: _Ctx, rule: str, raw) -> float:
    if not x <= bound:
        raise ctx.fail(f"{rule} (casp's documented bound)", raw)
    return x


def _parse_criterion(d: dict, ctx: _Ctx) -> Criterion:
    t = d["type"]
    allowed = {"type", "value", "component"} if t != "fracture" else {"type", "force_drop_ratio", "window", "min_force"}
    for k in d:
        if k not in allowed:
            raise (ctx / k).fail(f"is not a field of a {t} criterion; allowed: {', '.join(sorted(allowed))}")
    if t == "fracture":
        if "force_drop_ratio" not in d:
            raise (ctx / "force_drop_ratio").fail("is required for a fracture criterion (e.g. 0.5: the force drops by half)")
        window = parse_quantity(d["window"], "time", ctx / "window") if "window" in d else 0.5
        if not window > 0:
            raise (ctx / "window").fail("must be > 0 s", d.get("window"))
        minf = parse_quantity(d["min_force"], "force", ctx / "min_force") if "min_force" in d else 0.0
        if minf < 0:
            raise (ctx / "min_force").fail("must be >= 0 N", d.get("min_force"))
        return Criterion("fracture", None, "magnitude", float(d["force_drop_ratio"]), window, minf)
    if "value" not in d:
        raise (ctx / "value").fail(f"is required for a {t} criterion")
    val = parse_quantity(d["value"], _CRITERION_UNIT[t], ctx / "value")
    if t in ("force", "torque"):
        _at_most(abs(val), MAX_FORCE_N if t == "force" else MAX_TORQUE_NM, ctx / "value",
                 f"must be at most {MAX_FORCE_N if t == 'force' else MAX_TORQUE_NM:g} {'N' if t == 'force' else 'N*m'}", d["value"])
    if t in ("time", "distance", "angle") and not val > 0:
        raise (ctx / "value").fail(f"must be > 0 for a {t} criterion", d["value"])
    comp = d.get("component", "magnitude")
    if t in ("force", "torque"):
        ok = (_FORCE_COMPONENTS if t == "force" else _TORQUE_COMPONENTS) + ("magnitude",)
        if comp not in ok:
            raise (ctx / "component").fail(f"must be one of {', '.join(ok)} for a {t} criterion", comp)
    elif "component" in d:
        raise (ctx / "component").fail(f"is only allowed for force and torque criteria, not {t}")
    return Criterion(t, val, comp)


def _check_reachable(sets, d: dict, ctx: _Ctx, duration: float, length: float | None, angle: float | None) -> None:
    """Refuse a criterion that can never fire (its set could then never end the test, and a
    set the lab relies on would silently do nothing) or that fires at once: a time after the
    load path ends, a distance beyond its length or on a rotary path, an angle beyond its
    angle or on a linear path, a force or torque of 0 (``|F| >= 0`` holds at the start)."""
    for i, crit in enumerate(sets):
        for j, c in enumerate(crit):
            cc = ctx / "termination" / i / j / "value"
            raw = d["termination"][i][j].get("value")
            if c.type == "time" and c.value > duration * (1 + 1e-9):
                raise cc.fail(f"is after the load path ends ({duration:g} s = its length over its speed): this criterion "
                              "can never fire; give a time within the path or lengthen the path", raw)
            if c.type == "distance":
                if length is None:
                    raise cc.fail("belongs to a distance criterion of a rotary load path, whose TCP turns in place: it can "
                                  "never fire; use an angle criterion", raw)
                if c.value > length * (1 + 1e-6):
                    raise cc.fail(f"is beyond the load path's length ({1000 * length:g} mm): this criterion can never fire", raw)
            if c.type == "angle":
                if angle is None:
                    raise cc.fail("belongs to an angle criterion of a linear load path, which does not turn: it can never "
                                  "fire; use a distance criterion", raw)
                if c.value > angle * (1 + 1e-6):
                    raise cc.fail(f"is beyond the load path's angle ({math.degrees(angle):g} deg): this criterion can never fire", raw)
            if c.type in ("force", "torque") and c.value == 0:
                raise cc.fail(f"must not be 0: a {c.type} of at least 0 holds at the start, so the test would end at once", raw)


def _parse_load_path(d: dict, ctx: _Ctx) -> LoadPath:
    kind = d["kind"]
    force = _vec(d["force_N"], ctx / "force_N", MAX_FORCE_N, " N") if "force_N" in d else None
    torque = _vec(d["torque_Nm"], ctx / "torque_Nm", MAX_TORQUE_NM, " N*m") if "torque_Nm" in d else None
    need_f, need_t = kind in ("force", "both"), kind in ("torque", "both")
    if need_f and force is None:
        raise (ctx / "force_N").fail(f"is required for kind {kind!r} ([fx, fy, fz] in N, load frame)")
    if need_t and torque is None:
        raise (ctx / "torque_Nm").fail(f"is required for kind {kind!r} ([ta, tb, tc] in N*m, load frame)")
    if not need_f and force is not None and np.any(force != 0):
        raise (ctx / "force_N").fail("must be absent or zero for kind 'torque' (use kind 'both' for force and torque)", d["force_N"])
    if not need_t and torque is not None and np.any(torque != 0):
        raise (ctx / "torque_Nm").fail("must be absent or zero for kind 'force' (use kind 'both' for force and torque)", d["torque_Nm"])
    f = force if force is not None else np.zeros(3)
    t = torque if torque is not None else np.zeros(3)
    if need_f and not np.any(f != 0):
        raise (ctx / "force_N").fail(f"must have a non-zero component for kind {kind!r}", d["force_N"])
    if need_t and not np.any(t != 0):
        raise (ctx / "torque_Nm").fail(f"must have a non-zero component for kind {kind!r}", d["torque_Nm"])
    abc = _vec(d["orientation_abc_deg"], ctx / "orientation_abc_deg", MAX_ANGLE_DEG, " deg")
    direction = _vec(d["direction"], ctx / "direction", MAX_DIRECTION)
    n = float(np.linalg.norm(direction))
    if not n > 1e-9:
        raise (ctx / "direction").fail("must be a non-zero vector (load frame)", d["direction"])
    linear = "length" in d or "velocity" in d
    rotary = "angle" in d or "angular_velocity" in d
    if linear and rotary:
        key = "angle" if "angle" in d else "angular_velocity"
        raise (ctx / key).fail("cannot be combined with length/velocity: a load path is linear (velocity + length) or rotary (angular_velocity + angle); superimpose two load paths instead")
    if not linear and not rotary:
        raise (ctx / "velocity").fail("is required: give velocity + length (linear) or angular_velocity + angle (rotary)")
    vel = length = omega = angle = None
    if linear:
        for k in ("velocity", "length"):
            if k not in d:
                raise (ctx / k).fail("is required for a linear load path (velocity + length)")
        vel = parse_quantity(d["velocity"], "velocity", ctx / "velocity")
        length = parse_quantity(d["length"], "length", ctx / "length")
        if not vel > 0:
            raise (ctx / "velocity").fail("must be > 0 (the sign of the travel is in direction)", d["velocity"])
        if not length > 0:
            raise (ctx / "length").fail("must be > 0 m", d["length"])
        if length > 10.0:
            raise (ctx / "length").fail("must be <= 10 m (longer than any robot's reach)", d["length"])
        _at_most(vel, MAX_VELOCITY, ctx / "velocity", f"must be <= {MAX_VELOCITY:g} m/s", d["velocity"])
        _at_most(length / vel, MAX_DURATION_S, ctx / "velocity",
                 f"must make the path last at most {MAX_DURATION_S / 3600:g} h (length / velocity)", d["velocity"])
    else:
        for k in ("angular_velocity", "angle"):
            if k not in d:
                raise (ctx / k).fail("is required for a rotary load path (angular_velocity + angle)")
        omega = parse_quantity(d["angular_velocity"], "angular_velocity", ctx / "angular_velocity")
        angle = parse_quantity(d["angle"], "angle", ctx / "angle")
        if not omega > 0:
            raise (ctx / "angular_velocity").fail("must be > 0 (the sense of rotation is in direction)", d["angular_velocity"])
        if not angle > 0:
            raise (ctx / "angle").fail("must be > 0", d["angle"])
        if angle > 4 * math.pi:
            raise (ctx / "angle").fail("must be <= 720 deg", d["angle"])
        _at_most(omega, MAX_ANGULAR_VELOCITY, ctx / "angular_velocity", "must be <= 360 deg/s", d["angular_velocity"])
        _at_most(angle / omega, MAX_DURATION_S, ctx / "angular_velocity",
                 f"must make the path last at most {MAX_DURATION_S / 3600:g} h (angle / angular_velocity)", d["angular_velocity"])
    if len(d["termination"]) > MAX_CRITERIA:
        raise (ctx / "termination").fail(f"must have at most {MAX_CRITERIA} criterion sets", len(d["termination"]))
    sets = []
    for i, s in enumerate(d["termination"]):
        if len(s) > MAX_CRITERIA:
            raise (ctx / "termination" / i).fail(f"must have at most {MAX_CRITERIA} criteria", len(s))
        sets.append(tuple(_parse_criterion(c, ctx / "termination" / i / j) for j, c in enumerate(s)))
    _check_reachable(sets, d, ctx, length / vel if linear else angle / omega, length, angle)
    return LoadPath(
        kind=kind,
        wrench=np.concatenate([f, t]),
        abc_deg=abc,
        direction=direction / n,
        velocity=vel,
        length=length,
        angular_velocity=omega,
        angle=angle,
        termination=tuple(sets),
        name=d.get("name", ""),
    )


def _parse(data: Any, source: str | None) -> Motion:
    root = _Ctx(source)
    if not isinstance(data, dict) or not any(k in data for k in _TOP_KEYS):
        # never echo the content: the path may point at a file the user did not mean to show
        from .cell import _yaml_kind

        what = "an empty document" if data is None else f"a {_yaml_kind(data)}"
        raise root.fail(f"not a motion file: it must be a mapping with keys {', '.join(_TOP_KEYS)}; got {what}")
    _prescan(data, root)
    err = _schema_error(data, source)
    if err is not None:
        raise err
    if len(data["load_paths"]) > MAX_LOAD_PATHS:
        raise (root / "load_paths").fail(f"must have at most {MAX_LOAD_PATHS} load paths (casp's documented bound)", len(data["load_paths"]))
    for key, limit in (("name", MAX_NAME_CHARS), ("description", MAX_TEXT_CHARS)):
        if isinstance(data.get(key), str) and len(data[key]) > limit:
            raise (root / key).fail(f"must have at most {limit} characters, got {len(data[key])}")
    z = data["start"]["z_m"]
    zc = root / "start" / "z_m"
    for v in z if isinstance(z, list) else [z]:
        if not abs(float(v)) <= MAX_ABS_Z_M:
            raise zc.fail(f"must have |z| <= {MAX_ABS_Z_M:g} m (casp's documented bound)", z)
    if isinstance(z, list):
        lo, hi = float(z[0]), float(z[1])
        if not lo <= hi:
            raise zc.fail("must be an interval [lo, hi] with lo <= hi [m]", z)
        if hi - lo > MAX_Z_INTERVAL_M:
            raise zc.fail(f"must be an interval at most {MAX_Z_INTERVAL_M:g} m wide (placement tries every 5 cm; casp's documented bound)", z)
        start_z: float | tuple[float, float] = (lo, hi) if hi > lo else lo
    else:
        start_z = float(z)
    fx = data.get("fixture")  # absent only in two_robot mode opposed (the schema's rule)
    for key in ("footprint_m", "height_m") if fx is not None else ():
        for v in fx[key] if isinstance(fx[key], list) else [fx[key]]:
            if not float(v) <= MAX_SIZE_M:
                raise (root / "fixture" / key).fail(f"must be at most {MAX_SIZE_M:g} m (casp's documented bound)", fx[key])
    for key in ("length_m", "diameter_m"):
        v = (data.get("specimen") or {}).get(key)
        if v is not None and not float(v) <= MAX_SIZE_M:
            raise (root / "specimen" / key).fail(f"must be at most {MAX_SIZE_M:g} m (casp's documented bound)", v)
    fixture = None if fx is None else Fixture(
        (float(fx["footprint_m"][0]), float(fx["footprint_m"][1])), float(fx["height_m"]), fx.get("name", "")
    )
    zlo = start_z[0] if isinstance(start_z, tuple) else start_z
    if fixture is not None and not zlo > fixture.height:
        raise zc.fail(f"must be above the fixture (fixture.height_m = {fixture.height:g} m): the TCP starts above the lower jaw", z)
    sp = data.get("specimen")
    specimen = None
    if sp is not None:
        from .material import parse_material

        mat = sp.get("material", "")
        law = parse_material(mat or None, source or "motion", "specimen.material")
        name = mat if isinstance(mat, str) else (law.name if law is not None else "")
        if isinstance(mat, str) and mat.strip() and law is None and sp.get("length_m") is not None and sp.get("diameter_m") is not None:
            # a specimen the simulation would stretch, named by a material it does not know:
            # without its law the simulated test has no specimen force (a typo must not pass)
            import difflib

            from .material import ALIASES

            near = difflib.get_close_matches(mat.strip().lower(), list(ALIASES), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise (root / "specimen" / "material").fail(
                f"names no bundled material ({', '.join(sorted(ALIASES))}): give one of them or a material block with its "
                f"law (docs/simulation.md){hint}", mat)
        specimen = Specimen(_num(sp, "length_m", root), _num(sp, "diameter_m", root), name, law)
    paths = tuple(_parse_load_path(lp, root / "load_paths" / i) for i, lp in enumerate(data["load_paths"]))
    from dataclasses import replace

    from .two_robot import parse_two_robot

    two, roles = parse_two_robot(data.get("two_robot"), data["load_paths"], root, data)
    paths = tuple(replace(lp, robot=r) for lp, r in zip(paths, roles, strict=True))
    return Motion(
        name=data["name"],
        load_paths=paths,
        start_z=start_z,
        fixture=fixture,
        specimen=specimen,
        description=data.get("description", ""),
        source=source,
        two_robot=two,
    )


def load_motion(path: str | Path) -> Motion:
    """Read and validate a motion file; every problem is a one-line :class:`InputError`."""
    from .cell import read_yaml_file

    src = str(path)
    data = read_yaml_file(path, "motion file")
    return _parse(data, src)
