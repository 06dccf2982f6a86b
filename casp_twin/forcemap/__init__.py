"""The force-torque map: map specs (:mod:`.spec`), on-demand capacity slices
(:mod:`.slices`), the SQLite store with its builds and queries (:mod:`.store`) and the
heatmaps (:mod:`.heatmap`). See docs/force-map.md and docs/architecture.md.
"""

from .slices import Slice, compute_slice
from .store import ForceMap, build_map, slice_from_map

__all__ = ["ForceMap", "Slice", "build_map", "compute_slice", "slice_from_map"]
