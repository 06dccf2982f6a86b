"""Sampling specs of force-torque maps (paper section 4.3): what ``casp map build`` samples.

A map spec is a superset of the slice spec of ``scenes/maps/figure3.yaml`` (read by
:func:`casp_twin.forcemap.heatmap.load_slice_spec`); every slice spec is a map spec. The extra fields
(all optional) are documented in ``scenes/maps/workspace.yaml`` and ``docs/force-map.md``:

* ``tool: model | cell``: the robot model's own tool (default) or the cell robot's tool block
  (:func:`casp_twin.models.robot.robot_for_placement`, what placement uses);
* ``workspace: {frame: cell | base, min: [x, y, z], max: [x, y, z]}``: a box [m] (the paper's
  7 x 3 x 3 m above the clamping field), besides ``reach`` and a half-width;
* ``orientations_deg: {a: [...], b: [...], c: [...]}``: a grid of A, B, C (every combination);
* ``filters``: named joint filters besides ``branches``: ``joint_ranges`` (name -> joint and a
  range [deg], the paper's 120 deg ranges of A1 and A3) and ``exclude`` (``overhead`` = shoulder
  back, ``elbow_down``), the paper's dropped branches.

The sample grid is always axis-aligned in the robot base frame at multiples of the step
(x = i * step), so a map's (z, A, B, C) slice holds exactly the points of
:func:`casp_twin.forcemap.slices.compute_slice` with the same step.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..kernels.ik import LABELS
from ..kernels.statics import COMPONENTS
from ..models.cell import (
    _Ctx,
    _mapping,
    _number,
    _show,
    _string,
    _type_name,
    _vector,
    _yaml_kind,
    read_yaml_file,
)

__all__ = ["BOUNDS", "BRANCH_FILTERS", "Box", "GridLayout", "JointFilters", "JointRange", "MapSpec", "load_map_spec"]

_REQ = ("robot", "orientations_deg", "step_m", "workspace")
_OPT = ("cell", "component", "filters", "heights_m", "tool")
_CELL_REQ, _CELL_OPT = ("file",), ("robot",)
_FILTER_OPT = ("branches", "joint_ranges", "exclude")

#: named branch filters: name -> (what it drops, predicate on the branch code)
BRANCH_FILTERS = {
    "overhead": ("shoulder back (branch labels back-*)", lambda code: bool(code & 1)),
    "elbow_down": ("elbow down (branch labels *-down-*)", lambda code: bool(code & 2)),
}

#: Documented upper bounds of a map spec (docs/force-map.md, "Bounds"), checked before anything
#: is allocated: name -> (default bound, bound with ``allow_large`` / ``casp map build
#: --allow-large``). ``poses`` counts grid positions x orientations (the bounding grid of a
#: box in the cell frame); a build computes about 5e4 - 2e5 poses/s on 2 cores, so the default
#: is a build of minutes, the large bound one of days.
BOUNDS = {
    "orientations": (10_000, 1_000_000),
    "axis_points": (10_001, 1_000_001),
    "heights": (10_001, 1_000_001),
    "poses": (50_000_000, 100_000_000_000),
}
#: smallest grid step [m] (0.1 mm: below the robots' repeatability) and largest coordinate or
#: half-width [m] (far beyond any cell: the arm reaches about 3.6 m); not raised by allow_large
MIN_STEP_M = 1e-4
MAX_COORD_M = 100.0


def bound(name: str, allow_large: bool) -> int:
    """The upper bound ``name`` of :data:`BOUNDS` in force."""
    return BOUNDS[name][1 if allow_large else 0]


def _over(name: str, count: float, allow_large: bool) -> str | None:
    """None if ``count`` is within the bound ``name``; else the rule to quote in an error."""
    lim = bound(name, allow_large)
    if count <= lim:
        return None
    hint = "" if allow_large else f"; --allow-large raises it to {BOUNDS[name][1]:,}"
    return f"at most {lim:,} {name.replace('_', ' ')}{hint}"


@dataclass(frozen=True)
class JointRange:
    """A named bound on one joint: ``lower <= q[joint] <= upper`` [rad], joint 0-based."""

    name: str
    joint: int
    lower: float
    upper: float


@dataclass(frozen=True)
class JointFilters:
    """The joint filters of a spec: allowed branches, named joint ranges, dropped branches."""

    branches: tuple[str, ...] | None = None
    joint_ranges: tuple[JointRange, ...] = ()
    exclude: tuple[str, ...] = ()

    def branch_mask(self) -> np.ndarray:
        """(8,) bool: branch codes allowed by ``branches`` and ``exclude``."""
        m = np.array([self.branches is None or lab in self.branches for lab in LABELS])
        for name in self.exclude:
            pred = BRANCH_FILTERS[name][1]
            m &= np.array([not pred(c) for c in range(8)])
        return m

    def apply(self, q: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """``ok (N, 8)`` restricted by every filter, for ``q (N, 8, 6)`` [rad]."""
        out = ok & self.branch_mask()[None, :]
        for jr in self.joint_ranges:
            qj = q[..., jr.joint]
            out &= (qj >= jr.lower - 1e-9) & (qj <= jr.upper + 1e-9)
        return out

    @property
    def active(self) -> bool:
        return self.branches is not None or bool(self.joint_ranges) or bool(self.exclude)

    def to_dict(self) -> dict:
        return {
            "branches": list(self.branches) if self.branches is not None else "all",
            "joint_ranges": {
                jr.name: {"joint": f"A{jr.joint + 1}", "range_deg": [math.degrees(jr.lower), math.degrees(jr.upper)]}
                for jr in self.joint_ranges
            },
            "exclude": list(self.exclude),
        }


@dataclass(frozen=True)
class Box:
    """An axis-aligned box [m] in the cell frame or the robot base frame."""

    frame: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass(frozen=True)
class MapSpec:
    """A validated map spec (SI inside: m, rad; orientations stay KUKA A, B, C in deg)."""

    source: str
    robot: str
    orientations: tuple[tuple[float, float, float], ...]
    step: float
    workspace: str | float | Box
    heights: tuple[float, ...] | None = None
    component: str = "fz+"
    filters: JointFilters = field(default_factory=JointFilters)
    tool: str = "model"
    cell_file: Path | None = None
    cell_robot: str | None = None
    text: str = field(default="", repr=False, compare=False)

    @property
    def branches(self) -> tuple[str, ...] | None:
        """Branch labels allowed by every branch filter (None: all), for :mod:`casp_twin.forcemap.slices`."""
        m = self.filters.branch_mask()
        return None if m.all() else tuple(lab for lab, k in zip(LABELS, m, strict=True) if k)

    def to_dict(self) -> dict:
        """Canonical JSON-able form (what a map's metadata records and hashes)."""
        ws = self.workspace
        if isinstance(ws, Box):
            ws = {"frame": ws.frame, "min": list(ws.lo), "max": list(ws.hi)}
        return {
            "robot": self.robot,
            "tool": self.tool,
            "cell": None if self.cell_file is None else {"file": self.cell_file.name, "robot": self.cell_robot},
            "workspace": ws,
            "heights_m": list(self.heights) if self.heights is not None else None,
            "orientations_deg": [list(o) for o in self.orientations],
            "step_m": self.step,
            "filters": self.filters.to_dict(),
        }

    def sha256(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def load_cell(self):
        """The cell and the name of its robot (``(None, None)`` without a cell)."""
        return resolve_cell(self.source, self.cell_file, self.cell_robot, self.robot)

    def load_robot(self):
        """The :class:`casp_twin.models.robot.Robot` the map is built for (with the cell's tool when
        ``tool`` is ``cell``)."""
        from ..models.robot import load_robot, robot_for_placement

        if self.tool == "cell":
            cell, name = self.load_cell()
            return robot_for_placement(cell.robot(name))
        return load_robot(self.robot)

    def layout(self, robot, cell=None, cell_robot: str | None = None, allow_large: bool = False) -> GridLayout:
        """The sample grid as a :class:`GridLayout` (ranges only: nothing per point is
        allocated). InputError if it passes a bound of :data:`BOUNDS` (``allow_large``
        raises them) or the workspace holds no grid point."""
        from .slices import slice_extent

        s = self.step
        ws = self.workspace
        inside = None
        if isinstance(ws, Box):
            lo, hi = np.array(ws.lo), np.array(ws.hi)
            if ws.frame == "cell":
                if cell is None:
                    raise InputError(f"{self.source}: workspace.frame 'cell' needs a cell (the 'cell' field)")
                corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
                cb = cell.cell_to_base(cell_robot, corners)
                blo, bhi = cb.min(axis=0), cb.max(axis=0)
                xy_only = self.heights is not None  # explicit heights are base-frame heights

                def inside(P, _c=cell, _r=cell_robot, _lo=lo, _hi=hi, _xy=xy_only):
                    pc = _c.base_to_cell(_r, P)
                    tol = 1e-9
                    k = 2 if _xy else 3
                    return np.all((pc[:, :k] >= _lo[:k] - tol) & (pc[:, :k] <= _hi[:k] + tol), axis=1)
            else:
                blo, bhi = lo, hi
            i0 = np.ceil(blo / s - 1e-9).astype(np.int64)
            i1 = np.floor(bhi / s + 1e-9).astype(np.int64)
            n = i1 - i0 + 1
            if self.heights is not None:
                zs = tuple(float(z) for z in self.heights)
            else:
                zs = tuple(float(v) for v in np.arange(i0[2], i1[2] + 1) * s)
            ix0, nx, iy0, ny = int(i0[0]), int(max(n[0], 0)), int(i0[1]), int(max(n[1], 0))
        else:
            ext = max(slice_extent(robot, abc, "reach", s) for abc in self.orientations) if ws == "reach" else float(ws)
            k = int(np.floor(ext / s + 1e-9))
            ix0 = iy0 = -k
            nx = ny = 2 * k + 1
            zs = tuple(float(z) for z in self.heights)
        for axis, cnt in (("x", nx), ("y", ny)):
            rule = _over("axis_points", cnt, allow_large)
            if rule:
                raise InputError(f"{self.source}: step_m gives {cnt:,} grid points along base {axis} at step "
                                 f"{s:g} m ({rule})")
        rule = _over("heights", len(zs), allow_large)
        if rule:
            raise InputError(f"{self.source}: heights: {len(zs):,} heights at step {s:g} m ({rule})")
        total = len(self.orientations) * len(zs) * ny * nx
        rule = _over("poses", total, allow_large)
        if rule:
            raise InputError(
                f"{self.source}: step_m {s:g} m gives {nx:,} x {ny:,} x {len(zs):,} grid positions x "
                f"{len(self.orientations):,} orientations = {total:.3g} poses ({rule})"
            )
        if total == 0:
            raise InputError(f"{self.source}: the workspace holds no grid point at step {s:g} m")
        return GridLayout(s, zs, ix0, nx, iy0, ny, len(self.orientations), inside)

    def grid(self, robot, cell=None, cell_robot: str | None = None):
        """The sample positions in the robot base frame, all at once (small maps and tests;
        builds go plane by plane through :meth:`layout`).

        Returns:
            idx: (M, 3) int grid indices (ix, iy, iz); x = ix * step, y = iy * step, z =
                ``zs[iz]``; ordered by z, then y, then x.
            zs: (nz,) heights [m] in the base frame.
        """
        L = self.layout(robot, cell, cell_robot)
        parts = []
        for iz in range(L.nz):
            ix, iy = L.band(iz, L.iy0, L.iy0 + L.ny - 1)
            parts.append(np.column_stack([ix, iy, np.full(ix.size, iz, dtype=np.int64)]))
        return np.concatenate(parts).reshape(-1, 3), np.array(L.zs, dtype=float)


@dataclass(frozen=True)
class GridLayout:
    """The sample grid of a map, as ranges: base-frame positions ``x = ix * step``, ``y = iy *
    step`` for ``ix0 <= ix < ix0 + nx``, ``iy0 <= iy < iy0 + ny``, at the heights ``zs`` [m],
    kept where ``inside`` (a box in the cell frame) says so; every orientation samples the same
    positions. Nothing per point is stored: :meth:`band` makes the points of some rows."""

    step: float
    zs: tuple[float, ...]
    ix0: int
    nx: int
    iy0: int
    ny: int
    n_orientations: int
    inside: object = field(default=None, repr=False, compare=False)

    @property
    def nz(self) -> int:
        return len(self.zs)

    def band(self, iz: int, iy_lo: int, iy_hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices ``(ix, iy)`` (int64) of the positions of rows ``iy_lo..iy_hi``
        (inclusive) at height ``zs[iz]``, in row order (y, then x)."""
        return self.tile(iz, self.ix0, self.ix0 + self.nx - 1, iy_lo, iy_hi)

    def tile(self, iz: int, ix_lo: int, ix_hi: int, iy_lo: int, iy_hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices ``(ix, iy)`` (int64) of the positions with ``ix_lo <= ix <= ix_hi`` and
        ``iy_lo <= iy <= iy_hi`` at height ``zs[iz]``, in row order (y, then x)."""
        IY, IX = np.meshgrid(np.arange(iy_lo, iy_hi + 1, dtype=np.int64),
                             np.arange(ix_lo, ix_hi + 1, dtype=np.int64), indexing="ij")
        ix, iy = IX.ravel(), IY.ravel()
        if self.inside is not None and ix.size:
            s = self.step
            P = np.column_stack([ix * s, iy * s, np.full(ix.size, self.zs[iz])])
            keep = self.inside(P)
            ix, iy = ix[keep], iy[keep]
        return ix, iy

    def to_dict(self) -> dict:
        return {"ix0": self.ix0, "nx": self.nx, "iy0": self.iy0, "ny": self.ny, "nz": self.nz,
                "n_orientations": self.n_orientations}


def _list(value, ctx: _Ctx, what: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise ctx.fail(f"must be a list of {what}, got {_show(value)} ({_type_name(value)})")
    if not value:
        raise ctx.fail(f"must list at least one of {what}, got an empty list")
    return list(value)


def _positive(value, ctx: _Ctx, unit: str) -> float:
    v = _number(value, ctx, unit)
    if not v > 0:
        raise ctx.fail(f"must be > 0 {unit}, got {_show(value)}")
    return v


def _joint(value, ctx: _Ctx) -> int:
    if isinstance(value, str) and value.upper().startswith("A") and value[1:].isdigit():
        j = int(value[1:])
    elif isinstance(value, int) and not isinstance(value, bool):
        j = value
    else:
        raise ctx.fail(f"must be a joint A1..A6 (or 1..6), got {_show(value)}")
    if not 1 <= j <= 6:
        raise ctx.fail(f"must be a joint A1..A6 (or 1..6), got {_show(value)}")
    return j - 1


def parse_branches(value, ctx: _Ctx) -> tuple[str, ...] | None:
    """``filters.branches`` of a spec: ``"all"`` (None) or a list of branch labels."""
    if value == "all":
        return None
    items = _list(value, ctx, "branch labels (or 'all')")
    for i, lab in enumerate(items):
        if lab not in LABELS:
            raise ctx.index(i).fail(f"must be a branch label ({', '.join(LABELS)}), got {_show(lab)}")
    return tuple(items)


def parse_cell_block(value, ctx: _Ctx, spec_dir: Path) -> tuple[Path | None, str | None]:
    """The optional ``cell: {file, robot}`` block of a spec: (cell file, robot name or None);
    the file is resolved against the spec's directory and must exist."""
    if value is None:
        return None, None
    c = _mapping(value, ctx, _CELL_REQ, _CELL_OPT)
    cell_file = spec_dir / _string(c["file"], ctx.key("file"))
    if not cell_file.is_file():
        raise ctx.key("file").fail(f"must name an existing cell file (relative to the spec), got {_show(c['file'])}")
    cell_robot = _string(c["robot"], ctx.key("robot"), identifier=True) if "robot" in c else None
    return cell_file, cell_robot


def resolve_cell(source: str, cell_file: Path | None, cell_robot: str | None, robot: str):
    """Load a spec's cell and pick its robot: ``(cell, name)``, ``(None, None)`` without one.
    Errors name the spec's ``cell.robot`` field."""
    if cell_file is None:
        return None, None
    from ..models.cell import load_cell

    cell = load_cell(cell_file)
    c = _Ctx(source, "cell.robot")
    name = cell_robot
    if name is None:
        if len(cell.robots) != 1:
            raise c.fail(f"is required: the cell {cell_file} has robots {', '.join(cell.robot_names)}")
        name = cell.robots[0].name
    if name not in cell.robot_names:
        raise c.fail(f"must be a robot of {cell_file} ({', '.join(cell.robot_names)}), got {name!r}")
    model = cell.robot(name).model
    if model != robot:
        raise c.fail(f"must be a {robot} (the spec's robot), got {name!r}, a {model}")
    return cell, name


def _filters(value, ctx: _Ctx) -> JointFilters:
    f = _mapping(value, ctx, (), _FILTER_OPT)
    branches = parse_branches(f.get("branches", "all"), ctx.key("branches"))
    ranges = []
    if f.get("joint_ranges") is not None:
        jc = ctx.key("joint_ranges")
        jr = f["joint_ranges"]
        if not isinstance(jr, dict):
            raise jc.fail(f"must be a mapping name -> {{joint: A1, range_deg: [lo, hi]}}, got {_show(jr)}")
        for name, item in jr.items():
            nc = jc.key(str(name))
            _string(name, nc, identifier=True)
            d = _mapping(item, nc, ("joint", "range_deg"))
            j = _joint(d["joint"], nc.key("joint"))
            lo, hi = _vector(d["range_deg"], nc.key("range_deg"), 2, "deg")
            if not lo < hi:
                raise nc.key("range_deg").fail(f"must be [lower, upper] with lower < upper [deg], got {[lo, hi]}")
            ranges.append(JointRange(str(name), j, math.radians(lo), math.radians(hi)))
    exclude = []
    if f.get("exclude") is not None:
        ec = ctx.key("exclude")
        for i, name in enumerate(_list(f["exclude"], ec, "branch filter names")):
            if not isinstance(name, str) or name not in BRANCH_FILTERS:
                raise ec.index(i).fail(
                    f"must be a branch filter ({', '.join(BRANCH_FILTERS)}), got {_show(name)}"
                )
            exclude.append(name)
    jf = JointFilters(branches, tuple(ranges), tuple(exclude))
    if not jf.branch_mask().any():
        raise ctx.fail("leave no IK branch: the branches and exclude filters drop all eight")
    return jf


def _orientations(value, ctx: _Ctx, allow_large: bool = False) -> tuple[tuple[float, float, float], ...]:
    if isinstance(value, dict):
        d = _mapping(value, ctx, ("a", "b", "c"))
        lists = {k: _list(d[k], ctx.key(k), "angles [deg]") for k in ("a", "b", "c")}
        n = math.prod(len(v) for v in lists.values())
        rule = _over("orientations", n, allow_large)
        if rule:  # checked before the product is formed
            raise ctx.fail(f"gives {' x '.join(str(len(v)) for v in lists.values())} = {n:,} orientations ({rule})")
        axes = []
        for k in ("a", "b", "c"):
            kc = ctx.key(k)
            axes.append([_number(v, kc.index(i), "deg") for i, v in enumerate(lists[k])])
        return tuple(itertools.product(*axes))
    items = _list(value, ctx, "[A, B, C] [deg]")
    rule = _over("orientations", len(items), allow_large)
    if rule:
        raise ctx.fail(f"lists {len(items):,} orientations ({rule})")
    return tuple(_vector(v, ctx.index(i), 3, "deg") for i, v in enumerate(items))


def _coord(value, ctx: _Ctx) -> float:
    v = _number(value, ctx, "m")
    if abs(v) > MAX_COORD_M:
        raise ctx.fail(f"must be within +-{MAX_COORD_M:g} m, got {_show(value)}")
    return v


def load_map_spec(path: str | Path, allow_large: bool = False) -> MapSpec:
    """Read and validate a map spec; every problem is a one-line :class:`InputError`
    ``<file>: <field> <rule>, got <value>``. The bounds of :data:`BOUNDS` are checked here as
    far as the spec alone decides them (the rest, which needs the robot's reach or the cell, in
    :meth:`MapSpec.layout`); ``allow_large`` raises them."""
    src = str(path)
    data = read_yaml_file(path, "map spec file")
    p = Path(path)
    text = p.read_text(encoding="utf-8")  # kept verbatim in the map metadata
    root = _Ctx(src, "")
    if not isinstance(data, dict):
        what = "an empty document" if data is None else f"a {_yaml_kind(data)} (not a map spec file)"
        raise root.fail(f"a map spec must be a mapping with keys {', '.join(_REQ)}; got {what}")
    d = _mapping(data, root, _REQ, _OPT)
    robot = _string(d["robot"], root.key("robot"))
    orients = _orientations(d["orientations_deg"], root.key("orientations_deg"), allow_large)
    component = d.get("component", "fz+")
    if component not in COMPONENTS:
        raise root.key("component").fail(f"must be one of {' '.join(COMPONENTS)}, got {_show(component)}")
    step = _positive(d["step_m"], root.key("step_m"), "m")
    if step < MIN_STEP_M:
        raise root.key("step_m").fail(f"must be >= {MIN_STEP_M:g} m (0.1 mm), got {_show(d['step_m'])}")
    heights = None
    if d.get("heights_m") is not None:
        hc = root.key("heights_m")
        items = _list(d["heights_m"], hc, "heights [m]")
        rule = _over("heights", len(items), allow_large)
        if rule:
            raise hc.fail(f"lists {len(items):,} heights ({rule})")
        heights = tuple(_coord(v, hc.index(i)) for i, v in enumerate(items))
    ws = d["workspace"]
    wc = root.key("workspace")
    n_xy = None  # grid points per axis, where the spec alone decides them
    if isinstance(ws, dict):
        w = _mapping(ws, wc, ("min", "max"), ("frame",))
        frame = w.get("frame", "base")
        if frame not in ("cell", "base"):
            raise wc.key("frame").fail(f"must be 'cell' or 'base', got {_show(frame)}")
        lo = _vector(w["min"], wc.key("min"), 3, "m")
        hi = _vector(w["max"], wc.key("max"), 3, "m")
        for key, v in (("min", lo), ("max", hi)):
            for k in range(3):
                _coord(v[k], wc.key(key).index(k))
        for k in range(3):
            if not lo[k] < hi[k]:
                raise wc.fail(f"min must be below max in every axis, got min {list(lo)}, max {list(hi)}")
        workspace: str | float | Box = Box(frame, lo, hi)
        n_xy = [math.floor((hi[k] - lo[k]) / step + 1e-9) + 1 for k in range(3)]
        if heights is None:
            rule = _over("heights", n_xy[2], allow_large)
            if rule:
                raise root.key("step_m").fail(f"gives {n_xy[2]:,} heights in the box ({rule}), got {step:g} m")
        n_xy = n_xy[:2] + [len(heights) if heights is not None else n_xy[2]]
    elif isinstance(ws, str):
        if ws != "reach":
            raise wc.fail(f"must be 'reach', a half-width > 0 m or a box {{frame, min, max}}, got {_show(ws)}")
        workspace = "reach"
    else:
        workspace = _positive(ws, wc, "m")
        if workspace > MAX_COORD_M:
            raise wc.fail(f"must be a half-width of at most {MAX_COORD_M:g} m, got {_show(ws)}")
        k = math.floor(workspace / step + 1e-9)
        n_xy = [2 * k + 1, 2 * k + 1, len(heights) if heights is not None else 1]
    if n_xy is not None:  # the same bounds as MapSpec.layout, before anything is allocated
        for axis in range(2):
            rule = _over("axis_points", n_xy[axis], allow_large)
            if rule:
                raise root.key("step_m").fail(
                    f"gives {n_xy[axis]:,} grid points along {'xy'[axis]} ({rule}), got {step:g} m")
        total = math.prod(n_xy) * len(orients)
        rule = _over("poses", total, allow_large)
        if rule:
            raise root.key("step_m").fail(
                f"gives {n_xy[0]:,} x {n_xy[1]:,} x {n_xy[2]:,} positions x {len(orients):,} orientations = "
                f"{total:.3g} poses ({rule}), got {step:g} m")
    if not isinstance(workspace, Box) and heights is None:
        raise root.key("heights_m").fail("is required unless the workspace is a box")
    filters = JointFilters()
    if d.get("filters") is not None:
        filters = _filters(d["filters"], root.key("filters"))
    tool = d.get("tool", "model")
    if tool not in ("model", "cell"):
        raise root.key("tool").fail(f"must be 'model' or 'cell', got {_show(tool)}")
    cell_file, cell_robot = parse_cell_block(d.get("cell"), root.key("cell"), p.parent)
    if cell_file is None and (tool == "cell" or (isinstance(workspace, Box) and workspace.frame == "cell")):
        raise root.key("cell").fail("is required by tool: cell or workspace.frame: cell")
    return MapSpec(src, robot, orients, step, workspace, heights, component, filters, tool, cell_file, cell_robot, text)
