"""The digital twin runs the test: PyBullet physics of the whole dry run (docs/simulation.md).

- :mod:`.dynamics` (numpy): eq. (1) inverse dynamics, the dynamics check.
- :mod:`.retime`: the retiming rule for segments that break an effort limit.
- :mod:`.criteria` (numpy): termination criteria on simulated signals.
- :mod:`.compliance` (numpy): TCP deflection ``J K^-1 J^T w``.
- :mod:`.arm`: one robot of any simulation: the control law, the motor torque and its
  limits, the F/T sensor at the TCP, the numbers of its recorded motion.
- :mod:`.run`: the physics replay of a one-robot test (PyBullet through
  :class:`casp_twin.engines.twin.PhysicsTwin`).
- :mod:`.two_robot`: every robot of a set-up of several in one world, on one clock
  (:func:`casp_twin.sim.two_robot.simulate_two_robot`), and :mod:`.setup_numbers`, its
  numbers from the recorded steps.

The specimen's material law is a model (:mod:`casp_twin.models.material`). The simulation
computes and returns a :class:`SimResult`; the simulation step (:mod:`casp_twin.simulate`:
the dry run's and ``casp simulate --run``'s, for every set-up) writes the files
(:func:`casp_twin.outputs.simulation.write_files`) and the report. Nothing here imports the
dry run or writes a file.
"""

from __future__ import annotations

from .run import PhaseRef, SimOptions, SimResult, phases_from_samples, simulate

__all__ = ["SimOptions", "SimResult", "PhaseRef", "phases_from_samples", "simulate"]
