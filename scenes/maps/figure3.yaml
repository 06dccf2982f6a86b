# Sampling spec of the CASP paper's Figure 3 heatmap (../../../shared/paper/casp-paper.md,
# section 4.4 and the Figure 3 caption): the pull force the robot can apply in z at the height
# z = 130 cm for the orientation a = -90, b = 0, c = 180 deg, over the x-y plane around the robot.
#
# FORMAT (read by casp_twin.forcemap.heatmap.load_slice_spec; every field is checked, unknown keys are
# errors; lengths in m, angles in deg):
#   robot             bundled robot name or a 6R URDF path (as `casp ... --robot`)     required
#   cell              optional; used for the clamping-field outline only (the capacity is
#                     the `robot` model's, as calibrated to Figure 3)
#     file            cell YAML, relative to THIS file's directory                      required
#     robot           name of the cell's robot whose base frame the map is in; may be
#                     left out when the cell has one robot; its model must equal `robot`
#   heights_m         list of z [m] in the robot base frame                              required
#   orientations_deg  list of [A, B, C] tool orientations [deg] (KUKA ABC)               required
#   component         default component (casp_twin.kernels.statics.COMPONENTS), default fz+      optional
#   step_m            grid step in x and y [m], > 0                                       required
#   workspace         "reach" (a square around the base just covering the arm's reach)
#                     or a number: the half-width of the square [m], > 0                  required
#   filters           optional joint filters (default: none)
#     branches        "all" or a list of IK branch labels (casp_twin.kernels.ik.LABELS, e.g.
#                     front-up-noflip) the slice may use; the best of them is kept
#
# `casp map heatmap scenes/maps/figure3.yaml --out fig.png` samples one (z, A, B, C) of the
# spec on demand; --z / --abc / --step / --component override the spec.
# (A later full-map spec will list several heights and orientations in the same fields.)

robot: kr1000_titan              # paper section 2 (KUKA KR1000 titan); calibrated to Figure 3 (urdf/kr1000_titan/robot.yaml)
cell:
  file: ../dual_cell.yaml        # scenes/dual_cell.yaml: the paper's dual-robot cell (section 2)
  robot: robot_1                 # the cell's first robot (the case study's, paper section 5)
heights_m: [1.30]                # paper Figure 3 caption: "selected height z = 130 cm"
orientations_deg:
  - [-90, 0, 180]                # paper Figure 3 caption: a = -90 deg, b = 0 deg, c = 180 deg
component: fz+                   # paper Figure 3 caption: "pulling forces in z-direction"; the sign follows the Figure 3 calibration (tests/test_titan.py, 0 to about 35 kN)
step_m: 0.01                     # ASSUMPTION: 1 cm grid; the paper's figure shows the plane in dm, its database step is not published
workspace: reach                 # paper Figure 3: the plane around the robot out to where "the robot can no longer reach" (square of half-width = the arm's reach)
filters:
  branches: all                  # no joint filter (every IK branch inside the joint limits; the best one per point)
