"""Numerical kernels on arrays: forward kinematics, the geometric Jacobian, gravity torques,
analytic OPW inverse kinematics, exact wrench capacities and margins, the collision
bounding-volume prefilter; each as a numpy reference and (``_jit_kernels``) compiled with
numba. They take arrays and return arrays, batched over a leading axis: no file, no engine,
no print. See docs/architecture.md.
"""
