"""The test form <-> a motion dict (the YAML's structure, file units).

The form's fields are named after the motion's structure (``lp-0-speed``,
``lp-0-t-1-0-value``, ...); :func:`form_to_motion` builds the dict the CLI's parser reads, and
:func:`error_field` finds the form field a parser message names (``load_paths[0].velocity``).
Nothing is validated here: the motion parser is the one judge.
"""

from __future__ import annotations

import re
from typing import Any

from ..models.motion import _QTY, UNITS

LINEAR_SPEED_UNITS = list(UNITS["velocity"])
ROTARY_SPEED_UNITS = ["deg/min", "deg/s", "rpm", "rad/s", "rad/min", "1/min"]
LENGTH_UNITS = list(UNITS["length"])
ANGLE_UNITS = ["deg", "rad"]
CRITERION_TYPES = ["force", "torque", "distance", "angle", "time", "fracture"]
COMPONENTS = ["", "fx", "fy", "fz", "ta", "tb", "tc", "magnitude"]
MATERIALS = ["", "steel", "aluminium"]


def _num(text: str) -> Any:
    """A form number: a float (or int) when it reads as one, else the text (the parser says why)."""
    s = (text or "").strip()
    if s == "":
        return None
    try:
        v = float(s)
    except ValueError:
        return s
    return int(v) if v.is_integer() and "." not in s and "e" not in s.lower() else v


def _qty(value: Any, unit: str) -> str | None:
    v = (str(value) if value is not None else "").strip()
    if v == "":
        return None
    return f"{v} {unit}".strip()


def split_qty(text: Any) -> tuple[str, str]:
    m = _QTY.match(str(text)) if text is not None else None
    return (m.group(1), m.group(2)) if m else ((str(text) if text is not None else ""), "")


def _vec(form, prefix: str, keys: str) -> list | None:
    vals = [_num(form.get(f"{prefix}{k}", "")) for k in keys]
    if all(v is None for v in vals):
        return None
    return [0 if v is None else v for v in vals]


def form_to_motion(form: dict[str, str]) -> dict:
    """The motion dict of a submitted form (keys in the motion file's order)."""
    import yaml

    d: dict[str, Any] = {"name": form.get("name", "").strip()}
    if form.get("description", "").strip():
        d["description"] = form["description"].strip()
    if form.get("start_kind") == "interval":
        d["start"] = {"z_m": [_num(form.get("z_lo", "")), _num(form.get("z_hi", ""))]}
    else:
        d["start"] = {"z_m": _num(form.get("z_m", ""))}
    if form.get("fixture_on", "on") == "on":
        fx: dict[str, Any] = {}
        if form.get("fixture_name", "").strip():
            fx["name"] = form["fixture_name"].strip()
        fx["footprint_m"] = [_num(form.get("fixture_length", "")), _num(form.get("fixture_width", ""))]
        fx["height_m"] = _num(form.get("fixture_height", ""))
        d["fixture"] = fx
    sp: dict[str, Any] = {}
    if form.get("material", "").strip():
        sp["material"] = form["material"].strip()
    for k in ("length_m", "diameter_m"):
        v = _num(form.get(f"specimen_{k}", ""))
        if v is not None:
            sp[k] = v
    if sp:
        d["specimen"] = sp
    two = form.get("two_robot", "").strip()
    if two:
        try:
            d["two_robot"] = yaml.safe_load(two)
        except yaml.YAMLError:
            d["two_robot"] = two  # the parser names the field and the rule
    paths = []
    for i in _indices(form, r"lp-(\d+)-kind"):
        p = f"lp-{i}-"
        lp: dict[str, Any] = {}
        if form.get(p + "name", "").strip():
            lp["name"] = form[p + "name"].strip()
        if form.get(p + "robot", "").strip():
            lp["robot"] = form[p + "robot"].strip()
        kind = form.get(p + "kind", "force")
        lp["kind"] = kind
        lp["orientation_abc_deg"] = _vec(form, p, "abc") or [0, 0, 0]
        if kind in ("force", "both"):
            lp["force_N"] = _vec(form, p, ("fx", "fy", "fz")) or [0, 0, 0]
        if kind in ("torque", "both"):
            lp["torque_Nm"] = _vec(form, p, ("ta", "tb", "tc")) or [0, 0, 0]
        rotary = form.get(p + "travel_kind") == "rotary"
        speed = _qty(form.get(p + "speed"), form.get(p + "speed_unit", ""))
        travel = _qty(form.get(p + "travel"), form.get(p + "travel_unit", ""))
        if speed is not None:
            lp["angular_velocity" if rotary else "velocity"] = speed
        if travel is not None:
            lp["angle" if rotary else "length"] = travel
        lp["direction"] = _vec(form, p, ("dx", "dy", "dz")) or [0, 0, 0]
        sets = []
        for s in _indices(form, rf"lp-{i}-t-(\d+)-\d+-type"):
            crit = []
            for c in _indices(form, rf"lp-{i}-t-{s}-(\d+)-type"):
                q = f"lp-{i}-t-{s}-{c}-"
                t = form.get(q + "type", "")
                cd: dict[str, Any] = {"type": t}
                if t == "fracture":
                    if form.get(q + "force_drop_ratio", "").strip():
                        cd["force_drop_ratio"] = _num(form[q + "force_drop_ratio"])
                    for k in ("window", "min_force"):
                        if form.get(q + k, "").strip():
                            cd[k] = form[q + k].strip()
                else:
                    if form.get(q + "value", "").strip():
                        cd["value"] = form[q + "value"].strip()
                    if form.get(q + "component", "").strip() and t in ("force", "torque"):
                        cd["component"] = form[q + "component"].strip()
                crit.append(cd)
            sets.append(crit)
        lp["termination"] = sets
        paths.append(lp)
    d["load_paths"] = paths
    return d


def _indices(form, pattern: str) -> list[int]:
    rx = re.compile(f"^{pattern}$")
    out = sorted({int(m.group(1)) for k in form for m in [rx.match(k)] if m})
    return out[:64]  # bounded: the parser refuses more than 8 load paths and 32 criteria anyway


def motion_view(d: dict) -> dict:
    """A motion dict (as read from YAML) -> the values the form template shows."""
    import yaml

    d = d if isinstance(d, dict) else {}
    z = (d.get("start") or {}).get("z_m") if isinstance(d.get("start"), dict) else None
    fx = d.get("fixture") if isinstance(d.get("fixture"), dict) else None
    sp = d.get("specimen") if isinstance(d.get("specimen"), dict) else {}
    v: dict[str, Any] = {
        "name": d.get("name", ""), "description": d.get("description", ""),
        "start_kind": "interval" if isinstance(z, list) else "single",
        "z_m": "" if isinstance(z, list) or z is None else z,
        "z_lo": z[0] if isinstance(z, list) and z else "", "z_hi": z[1] if isinstance(z, list) and len(z) > 1 else "",
        "fixture_on": fx is not None,
        "fixture_name": (fx or {}).get("name", ""),
        "fixture_length": _at((fx or {}).get("footprint_m"), 0), "fixture_width": _at((fx or {}).get("footprint_m"), 1),
        "fixture_height": (fx or {}).get("height_m", ""),
        "material": sp.get("material", "") if isinstance(sp.get("material", ""), str) else "",
        "specimen_length_m": sp.get("length_m", ""), "specimen_diameter_m": sp.get("diameter_m", ""),
        "two_robot": yaml.safe_dump(d["two_robot"], sort_keys=False, default_flow_style=None).strip() if d.get("two_robot") else "",
        "paths": [],
    }
    for lp in d.get("load_paths") or []:
        if not isinstance(lp, dict):
            continue
        rotary = "angle" in lp or "angular_velocity" in lp
        sp_v, sp_u = split_qty(lp.get("angular_velocity" if rotary else "velocity"))
        tr_v, tr_u = split_qty(lp.get("angle" if rotary else "length"))
        f = lp.get("force_N") or ["", "", ""]
        t = lp.get("torque_Nm") or ["", "", ""]
        sets = []
        for s in lp.get("termination") or []:
            crit = []
            for c in s if isinstance(s, list) else []:
                c = c if isinstance(c, dict) else {}
                crit.append({k: c.get(k, "") for k in ("type", "value", "component", "force_drop_ratio", "window", "min_force")})
            sets.append(crit)
        v["paths"].append({
            "name": lp.get("name", ""), "robot": lp.get("robot", ""), "kind": lp.get("kind", "force"),
            "abc": [_at(lp.get("orientation_abc_deg"), k) for k in range(3)],
            "f": [_at(f, k) for k in range(3)], "t": [_at(t, k) for k in range(3)],
            "travel_kind": "rotary" if rotary else "linear",
            "speed": sp_v, "speed_unit": sp_u or ("deg/min" if rotary else "mm/min"),
            "travel": tr_v, "travel_unit": tr_u or ("deg" if rotary else "mm"),
            "dir": [_at(lp.get("direction"), k) for k in range(3)],
            "sets": sets,
        })
    return v


def _at(seq, i):
    return seq[i] if isinstance(seq, list) and len(seq) > i else ""


def blank_motion() -> dict:
    """The form from scratch: one force load path, one criterion set with one criterion."""
    return {"name": "", "start": {"z_m": None}, "fixture": {"footprint_m": [None, None], "height_m": None},
            "load_paths": [{"kind": "force", "orientation_abc_deg": [None, None, None], "force_N": [None, None, None],
                            "direction": [None, None, None], "termination": [[{"type": "force", "value": "", "component": ""}]]}]}


_SEG = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def error_path(message: str) -> list:
    """The field path a parser message names: ``motion: load_paths[0].velocity must ...`` ->
    ``['load_paths', 0, 'velocity']`` (empty when it names none)."""
    m = re.match(r"^[^:]*: ([A-Za-z_][A-Za-z0-9_]*(?:\[\d+\]|\.[A-Za-z_][A-Za-z0-9_]*)*) ", message or "")
    if not m:
        return []
    return [int(b) if b else a for a, b in _SEG.findall(m.group(1))]


def error_field(message: str) -> str:
    """The form field (its id) that shows a parser message; ``form`` for the form as a whole."""
    p = error_path(message)
    if not p:
        return "form"
    top = p[0]
    if top in ("name", "description", "two_robot"):
        return top
    if top == "start":
        return "start"
    if top == "fixture":
        return {"footprint_m": "fixture_footprint", "height_m": "fixture_height", "name": "fixture_name"}.get(
            p[1] if len(p) > 1 else "", "fixture")
    if top == "specimen":
        return {"material": "material", "length_m": "specimen_length_m", "diameter_m": "specimen_diameter_m"}.get(
            p[1] if len(p) > 1 else "", "specimen")
    if top == "load_paths":
        if len(p) < 2 or not isinstance(p[1], int):
            return "load_paths"
        i = p[1]
        if len(p) < 3:
            return f"lp-{i}"
        k = p[2]
        simple = {"name": "name", "robot": "robot", "kind": "kind", "orientation_abc_deg": "abc", "force_N": "force",
                  "torque_Nm": "torque", "velocity": "speed", "angular_velocity": "speed", "length": "travel",
                  "angle": "travel", "direction": "dir"}
        if k in simple:
            return f"lp-{i}-{simple[k]}"
        if k == "termination":
            if len(p) >= 5 and isinstance(p[3], int) and isinstance(p[4], int):
                return f"lp-{i}-t-{p[3]}-{p[4]}"
            if len(p) >= 4 and isinstance(p[3], int):
                return f"lp-{i}-t-{p[3]}"
            return f"lp-{i}-t"
        return f"lp-{i}"
    return "form"
