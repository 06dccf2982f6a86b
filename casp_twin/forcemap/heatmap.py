"""Figure 3 style heatmaps of a capacity slice (paper section 4.4).

Everything here takes a :class:`casp_twin.forcemap.slices.Slice`, wherever it came from: today an
on-demand slice (:func:`casp_twin.forcemap.slices.compute_slice`, or :func:`compute_slice_direction`
for a component in the tool frame), later a slice read out of a prebuilt map.

* :func:`load_slice_spec` reads a sampling spec (``scenes/maps/figure3.yaml``; the format is
  documented in that file's header).
* :func:`render_heatmap` draws the capacity [kN] and the limiting joint side by side.
* :func:`write_csv` writes the grid as ``x,y,value,branch,limiting_joint,status``.

Unreachable points (no IK solution inside the joint limits) and collision-excluded points
(reachable, but every such configuration collides: :attr:`casp_twin.forcemap.slices.Slice.excluded`)
are drawn in their own colours on both panels, apart from 0 kN (reachable, no capacity).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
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
    _vector,
    _yaml_kind,
    read_yaml_file,
)
from ..models.poses import pose_matrix
from .slices import Slice, compute_slice, reach_circle, slice_extent  # noqa: F401 (re-exported)
from .spec import _list, _positive, parse_branches, parse_cell_block, resolve_cell

__all__ = [
    "SliceSpec",
    "compute_slice_direction",
    "load_slice_spec",
    "reach_circle",
    "render_heatmap",
    "slice_extent",
    "tool_direction",
    "write_csv",
]

# --------------------------------------------------------------------------- the spec

_SPEC_REQ = ("robot", "heights_m", "orientations_deg", "step_m", "workspace")
_SPEC_OPT = ("cell", "component", "filters")
_FILTER_OPT = ("branches",)


@dataclass(frozen=True)
class SliceSpec:
    """A validated sampling spec (SI inside: m; orientations stay in deg as KUKA A, B, C).

    ``workspace`` is ``"reach"`` or a half-width [m]; ``branches`` is None for all branches.
    ``cell_file`` is resolved against the spec file's directory.
    """

    source: str
    robot: str
    heights: tuple[float, ...]
    orientations: tuple[tuple[float, float, float], ...]
    component: str
    step: float
    workspace: str | float
    branches: tuple[str, ...] | None = None
    cell_file: Path | None = None
    cell_robot: str | None = None

    def load_cell(self):
        """The cell and the name of its robot (``(None, None)`` without a cell)."""
        return resolve_cell(self.source, self.cell_file, self.cell_robot, self.robot)


def load_slice_spec(path: str | Path) -> SliceSpec:
    """Read and validate a sampling spec; every problem is a one-line :class:`InputError`
    ``<file>: <field> <rule>, got <value>``."""
    src = str(path)
    data = read_yaml_file(path, "slice spec file")
    p = Path(path)
    root = _Ctx(src, "")
    if not isinstance(data, dict):
        what = "an empty document" if data is None else f"a {_yaml_kind(data)} (not a slice spec file)"
        raise root.fail(
            f"a slice spec must be a mapping with keys {', '.join(_SPEC_REQ)}; got {what}"
        )
    d = _mapping(data, root, _SPEC_REQ, _SPEC_OPT)
    robot = _string(d["robot"], root.key("robot"))

    hc = root.key("heights_m")
    heights = tuple(
        _number(v, hc.index(i), "m") for i, v in enumerate(_list(d["heights_m"], hc, "heights [m]"))
    )
    oc = root.key("orientations_deg")
    orients = tuple(
        _vector(v, oc.index(i), 3, "deg")
        for i, v in enumerate(_list(d["orientations_deg"], oc, "[A, B, C] [deg]"))
    )
    component = d.get("component", "fz+")
    if component not in COMPONENTS:
        raise root.key("component").fail(
            f"must be one of {' '.join(COMPONENTS)}, got {_show(component)}"
        )
    step = _positive(d["step_m"], root.key("step_m"), "m")
    ws = d["workspace"]
    if isinstance(ws, str):
        if ws != "reach":
            raise root.key("workspace").fail(
                f"must be 'reach' or a half-width > 0 m, got {_show(ws)}"
            )
        workspace: str | float = "reach"
    else:
        workspace = _positive(ws, root.key("workspace"), "m")
    if workspace != "reach" and workspace / step > 5000:
        raise root.key("step_m").fail(
            f"must give at most 5000 points per half-axis, got {workspace:g} m / {step:g} m"
        )

    branches = None
    if d.get("filters") is not None:
        fc = root.key("filters")
        f = _mapping(d["filters"], fc, (), _FILTER_OPT)
        branches = parse_branches(f.get("branches", "all"), fc.key("branches"))
    cell_file, cell_robot = parse_cell_block(d.get("cell"), root.key("cell"), p.parent)
    return SliceSpec(
        src, robot, heights, orients, component, step, workspace, branches, cell_file, cell_robot
    )


# --------------------------------------------------------------------------- geometry


def tool_direction(component: str, abc_deg) -> np.ndarray:
    """Unit wrench (6,) in base axes of a component given in the tool frame.

    ``fx+`` of the tool frame is the force along ``R_tool @ e_x``; ``ta+`` the torque about it.
    """
    if component not in COMPONENTS:
        raise InputError(f"component must be one of {' '.join(COMPONENTS)}, got {component!r}")
    k = COMPONENTS.index(component)
    sign = 1.0 if k < 6 else -1.0
    k %= 6
    R = pose_matrix(np.zeros(3), abc_deg)[:3, :3]
    d = np.zeros(6)
    part = slice(0, 3) if k < 3 else slice(3, 6)
    d[part] = sign * R[:, k % 3]
    return d


# --------------------------------------------------------------------------- slices


def compute_slice_direction(
    robot,
    z: float,
    abc_deg,
    direction6,
    step: float = 0.01,
    extent: float | None = None,
    branches: tuple[str, ...] | None = None,
    chunk: int = 8192,
    component: str = "dir",
    cell=None,
    robot_name: str | None = None,
    collision: bool = True,
) -> Slice:
    """Capacity along an arbitrary wrench direction ``direction6`` (base axes, at the TCP)
    over a square grid: :func:`casp_twin.forcemap.slices.compute_slice` with ``direction=``, the best
    IK branch per point. The capacity along d is the largest s with s*d feasible (the margin
    of the unit wrench d). ``component`` only labels the returned slice; ``cell``,
    ``robot_name`` and ``collision`` as in :func:`~casp_twin.forcemap.slices.compute_slice`.
    """
    if extent is None:
        extent = slice_extent(robot, abc_deg, "reach", step)
    return compute_slice(robot, z, abc_deg, component, step=step, extent=extent, branches=branches,
                         chunk=chunk, direction=direction6, cell=cell, robot_name=robot_name,
                         collision=collision)


def _status(sl: Slice) -> np.ndarray:
    """(ny, nx) 0 reachable, 1 unreachable, 2 collision-excluded."""
    st = np.where(sl.branch >= 0, 0, 1)
    if sl.excluded is not None:
        st = np.where(sl.excluded, 2, st)
    return st


_STATUS = ("reachable", "unreachable", "collision")


def write_csv(sl: Slice, path: str | Path) -> None:
    """``x,y,value,branch,limiting_joint,status`` per grid point, rows by y then x.

    x, y: base frame [m]; value [N or N*m] (0 where unreachable or excluded); branch: IK
    branch label (empty where unreachable or excluded); limiting_joint: 1..6 (empty where
    none); status: ``reachable``, ``unreachable`` (no IK solution inside the joint limits) or
    ``collision`` (every configuration reaching the point collides).
    """
    from ..outputs.files import atomic_open

    st = _status(sl)
    with atomic_open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "value", "branch", "limiting_joint", "status"])
        for iy, y in enumerate(sl.y):
            for ix, x in enumerate(sl.x):
                b = int(sl.branch[iy, ix])
                j = int(sl.limiting[iy, ix])
                w.writerow(
                    [
                        f"{float(x):.6f}",
                        f"{float(y):.6f}",
                        repr(float(sl.value[iy, ix])),
                        LABELS[b] if b >= 0 else "",
                        j + 1 if j >= 0 else "",
                        _STATUS[int(st[iy, ix])],
                    ]
                )


_JOINT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
_UNREACHABLE = "#bdbdbd"
_EXCLUDED = "#f4a6c8"  # pink: reachable, but every configuration collides
_NO_CAPACITY = "#000000"


def _field_outline(cell, robot_name) -> np.ndarray:
    f = cell.field
    corners = np.array(
        [[0, 0], [f.length, 0], [f.length, f.width], [0, f.width], [0, 0]], dtype=float
    )
    pts = np.column_stack([corners, np.full(5, f.surface_z)])
    return cell.cell_to_base(robot_name, pts)[:, :2]


def render_heatmap(
    sl: Slice, robot, out_png, cell=None, robot_name=None, frame: str = "base", dpi: int = 110, marks=()
):
    """Draw ``sl`` like the paper's Figure 3 and save it as a PNG.

    Left: the capacity in kN (kN*m for torques) with a colour bar (viridis, 0 dark purple to
    the peak in yellow), x, y in m in the robot base frame, the base, the reach circle and,
    with ``cell`` (and ``robot_name``, default the cell's first robot), the clamping-field
    outline; unreachable points in grey and collision-excluded ones in pink (both panels,
    named in the legends), apart from 0 kN. Right: the joint that limits the capacity. ``frame`` says in which frame the
    slice's component is expressed (for the labels only). ``marks``: extra points to draw on
    both panels, ``(x, y, label)`` in the robot base frame [m] (e.g. a placement's start).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Circle, Patch

    if frame not in ("base", "tool"):
        raise InputError(f"frame must be 'base' or 'tool', got {frame!r}")
    is_torque = sl.component[:1] == "t"
    unit = "kN*m" if is_torque else "kN"
    kval = sl.value / 1e3
    peak, (px, py) = sl.peak()
    step = float(sl.x[1] - sl.x[0]) if sl.x.size > 1 else 1.0
    ext = (sl.x[0] - step / 2, sl.x[-1] + step / 2, sl.y[0] - step / 2, sl.y[-1] + step / 2)
    centre, radius = reach_circle(robot, sl.abc_deg)
    outline = None
    if cell is not None:
        name = robot_name or cell.robots[0].name
        outline = _field_outline(cell, name)

    fig, axes = plt.subplots(1, 2, figsize=(13.5, 6.4), constrained_layout=True)
    ax = axes[0]
    im = ax.imshow(
        kval,
        origin="lower",
        extent=ext,
        cmap="viridis",
        vmin=0.0,
        vmax=max(peak / 1e3, 1e-9),
        interpolation="nearest",
    )
    st = _status(sl)
    over = np.zeros(st.shape + (4,))
    for code, colour in ((1, _UNREACHABLE), (2, _EXCLUDED)):
        over[st == code] = matplotlib.colors.to_rgba(colour)
    ax.imshow(over, origin="lower", extent=ext, interpolation="nearest")
    cb = fig.colorbar(im, ax=ax, shrink=0.9)
    comp = f"{sl.component} ({frame} frame)"
    cb.set_label(f"capacity {comp} [{unit}]")
    ax.set_title(f"capacity {comp} [{unit}]")

    ax2 = axes[1]
    codes = np.where(sl.branch < 0, 0, np.where(sl.limiting < 0, 1, sl.limiting + 2))
    codes = np.where(st == 2, 8, codes)
    cmap = ListedColormap([_UNREACHABLE, _NO_CAPACITY, *_JOINT_COLOURS, _EXCLUDED])
    ax2.imshow(
        codes,
        origin="lower",
        extent=ext,
        cmap=cmap,
        norm=BoundaryNorm(np.arange(-0.5, 9.5), cmap.N),
        interpolation="nearest",
    )
    ax2.set_title("joint that limits the capacity")
    handles = [
        Patch(color=_JOINT_COLOURS[j], label=f"A{j + 1}")
        for j in range(6)
        if np.any(sl.limiting == j)
    ]
    if np.any((sl.branch >= 0) & (sl.limiting < 0)):
        handles.append(Patch(color=_NO_CAPACITY, label="0 (singular / gravity)"))
    if sl.excluded is not None:
        m = f" at {sl.margin * 100:g} cm" if sl.margin else ""
        status_handles = [Patch(color=_UNREACHABLE, label="unreachable (no IK solution in the joint limits)"),
                          Patch(color=_EXCLUDED, label=f"collision-excluded (every configuration collides{m})")]
    else:  # e.g. a slice read from a map, whose build dropped colliding configurations
        status_handles = [Patch(color=_UNREACHABLE, label="no usable configuration (unreachable or colliding)")]
    handles += status_handles

    for a, light in ((ax, True), (ax2, False)):
        col = "white" if light else "black"
        a.add_patch(
            Circle(
                tuple(centre),
                radius,
                fill=False,
                ls="--",
                lw=1.0,
                color=col,
                label=f"reach (wrist centre) {radius:.2f} m",
            )
        )
        a.plot([0], [0], marker="+", ms=14, mew=2, color="red", ls="none", label="robot base")
        if outline is not None:
            a.plot(
                outline[:, 0],
                outline[:, 1],
                color="magenta" if light else "black",
                lw=1.8,
                label="clamping field",
            )
        a.plot(
            [px],
            [py],
            marker="*",
            ms=12,
            color="red",
            mec="white",
            ls="none",
            label=f"peak {peak / 1e3:.1f} {unit}",
        )
        for mx, my, mlabel in marks:
            a.plot([float(mx)], [float(my)], marker="X", ms=13, mew=1.5, color="cyan", mec="black", ls="none", label=str(mlabel))
        a.set_xlabel("x [m] (robot base frame)")
        a.set_ylabel("y [m] (robot base frame)")
        a.set_aspect("equal")
        pad = 0.15  # so that an outline on the grid's edge stays visible
        a.set_xlim(ext[0] - pad, ext[1] + pad)
        a.set_ylim(ext[2] - pad, ext[3] + pad)
        a.grid(True, lw=0.3, alpha=0.4, color=col)
    ax.legend(handles=ax.get_legend_handles_labels()[0] + status_handles, loc="lower left", fontsize=8,
              framealpha=0.8)
    ax2.legend(
        handles=handles + ax2.get_legend_handles_labels()[0],
        loc="lower left",
        fontsize=8,
        framealpha=0.8,
    )
    A, B, C = sl.abc_deg
    fig.suptitle(
        f"{robot.name}: z = {sl.z:.2f} m, A, B, C = {A:g}, {B:g}, {C:g} deg, {comp}: "
        f"peak {peak / 1e3:.1f} {unit} at (x, y) = ({px:.2f}, {py:.2f}) m"
    )
    from ..outputs.files import atomic_path
    from ..outputs.text import mpl_plain

    mpl_plain(fig)  # the robot's name is user text: never mathtext
    try:
        with atomic_path(out_png) as tmp:  # never a truncated image under the final name
            fig.savefig(tmp, dpi=dpi, format=Path(out_png).suffix.lstrip(".").lower() or "png")
    finally:
        plt.close(fig)
