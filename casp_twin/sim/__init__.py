"""The digital twin runs the test: PyBullet physics of the whole dry run (docs/simulation.md).

- :mod:`.dynamics` (numpy): eq. (1) inverse dynamics, the dynamics check.
- :mod:`.retime`: the retiming rule for segments that break an effort limit.
- :mod:`.criteria` (numpy): termination criteria on simulated signals.
- :mod:`.compliance` (numpy): TCP deflection ``J K^-1 J^T w``.
- :mod:`.run`: the physics replay (PyBullet through :class:`casp_twin.engines.twin.PhysicsTwin`).
- :mod:`.two_robot`: both robots of a two-robot test in one world
  (:func:`casp_twin.sim.two_robot.simulate_two_robot`, called by the two-robot dry run).

The specimen's material law is a model (:mod:`casp_twin.models.material`). The simulation
computes and returns results; the dry run's simulation step (:mod:`casp_twin.simulate`) writes
the files and the report. Nothing here imports the dry run.
"""

from __future__ import annotations

from .run import PhaseRef, SimOptions, SimResult, phases_from_samples, simulate

__all__ = ["SimOptions", "SimResult", "PhaseRef", "phases_from_samples", "simulate"]
