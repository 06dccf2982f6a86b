"""casp-twin: Computer Aided Specimen Placement for robot-based component testing.

Units are SI inside (m, N, N*m, rad, s). Orientations in user files follow KUKA's
A, B, C (rotations about Z, then Y, then X, in degrees).
"""

__version__ = "0.1.0"

from .errors import CaspError, InfeasibleError, InputError, ModelError  # noqa: F401
