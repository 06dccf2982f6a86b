"""The models of a test, read from files and checked: robots (URDF, OPW geometry, payload),
the cell (field, slots, robots, tools), the testing motion (load paths, criteria, specimen,
material) and the set-up of one or more robots (roles, grips, yoke, bodies).

Data only: these modules import numpy, scipy and the kernels below them, never an engine
(PyBullet, FCL, OMPL, Ruckig, Meshcat) and nothing of the stages above (placement,
procedure, simulation, outputs). See docs/architecture.md.
"""
