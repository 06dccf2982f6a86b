"""casp-twin: Computer Aided Specimen Placement for robot-based component testing.

Units are SI inside (m, N, N*m, rad, s). Orientations in user files follow KUKA's
A, B, C (rotations about Z, then Y, then X, in degrees).

The public entry points, importable from here (loaded on first use, so ``import casp_twin``
stays cheap) or from their stage (docs/architecture.md):

- :func:`load_robot`, :class:`Robot` (``casp_twin.models.robot``), :func:`load_cell`
  (``casp_twin.models.cell``), :func:`load_motion` (``casp_twin.models.motion``);
- :func:`compute_slice` (``casp_twin.forcemap.slices``), :func:`build_map` and
  :class:`ForceMap` (``casp_twin.forcemap.store``);
- :func:`place` (``casp_twin.placement``);
- :func:`run_dryrun` and :class:`DryRunOptions` (``casp_twin.dryrun``).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

from .errors import CaspError, InfeasibleError, InputError, ModelError  # noqa: E402,F401

_PUBLIC = {
    "Robot": "casp_twin.models.robot",
    "load_robot": "casp_twin.models.robot",
    "load_cell": "casp_twin.models.cell",
    "load_motion": "casp_twin.models.motion",
    "compute_slice": "casp_twin.forcemap.slices",
    "build_map": "casp_twin.forcemap.store",
    "ForceMap": "casp_twin.forcemap.store",
    "place": "casp_twin.placement",
    "run_dryrun": "casp_twin.dryrun",
    "DryRunOptions": "casp_twin.dryrun",
}

__all__ = ["CaspError", "InfeasibleError", "InputError", "ModelError", *_PUBLIC]


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'casp_twin' has no attribute {name!r}")
