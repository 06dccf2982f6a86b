# Sampling spec of the CASP paper's force-torque map (../../../shared/paper/casp-paper.md,
# section 4.3): the poses above the clamping field that robot 1 of the dual cell can reach,
# with every IK branch the paper's joint filters keep, for a few tool orientations.
#
# FORMAT (read by casp_twin.forcemap.spec.load_map_spec; a superset of figure3.yaml's format;
# every field is checked, unknown keys are errors; lengths in m, angles in deg):
#   robot             bundled robot name or a 6R URDF path (as `casp ... --robot`)     required
#   tool              "model" (the robot model's own tool, default) or "cell" (the cell
#                     robot's tool block, as placement uses it)                          optional
#   cell              file (relative to THIS file) and robot: the cell robot whose base
#                     frame the map is in; required by tool: cell and workspace.frame: cell
#   workspace         "reach" | a half-width [m] | a box {frame: cell|base, min: [x, y, z],
#                     max: [x, y, z]} [m]                                                required
#   heights_m         z [m] in the robot base frame; required unless the workspace is a
#                     box (then: every multiple of step_m inside the box)               optional
#   orientations_deg  list of [A, B, C] or a grid {a: [...], b: [...], c: [...]} (every
#                     combination), KUKA A, B, C in the robot base frame                 required
#   step_m            grid step in x, y (and z for a box) [m], > 0; the grid is aligned
#                     to the robot base frame at multiples of the step                   required
#   component         default component of `casp map heatmap` (default fz+)             optional
#   filters           named joint filters (default: none)                               optional
#     branches        "all" or a list of IK branch labels (casp_twin.kernels.ik.LABELS)
#     joint_ranges    name -> {joint: A1..A6, range_deg: [lower, upper]}
#     exclude         list of named branch filters: overhead (shoulder back, labels back-*),
#                     elbow_down (labels *-down-*)
#
# `casp map build scenes/maps/workspace.yaml --out workspace.sqlite` builds the map (about
# 200k poses); `casp map heatmap workspace.sqlite --z 1.3 --abc -90,0,180 --out fig.png` draws
# a stored plane.

robot: kr1000_titan          # paper section 2 (KUKA KR1000 titan)
tool: cell                   # the cell's tool block (F/T sensor + upper jaw, 120 kg): the robot placement uses
cell:
  file: ../dual_cell.yaml    # scenes/dual_cell.yaml: the paper's dual-robot cell (section 2)
  robot: robot_1             # the map is in robot 1's base frame (robot 2 is the same model: its map is this one seen from its base)
workspace:                   # paper section 4.3: "the cartesian workspace has a size of 7 x 3 x 3 m" above the clamping area
  frame: cell
  min: [0.0, -0.25, 0.0]     # ASSUMPTION: the 7 m field length, its 2.5 m width plus 0.25 m either side (3 m), from the field surface
  max: [7.0, 2.75, 3.0]      #   up 3 m
step_m: 0.10                 # ASSUMPTION: 10 cm (the paper's database step is not published; Figure 3 reads in dm)
orientations_deg:            # ASSUMPTION: the Figure 3 / case-study orientation and its right-angle turns (paper 4.4, fallback 2), plus a horizontal push
  - [-90, 0, 180]            # paper Figure 3 and section 5: tool z down (specimen perpendicular to the field)
  - [0, 0, 180]              # tool z down, turned 90 deg about z
  - [0, 90, 0]               # tool z horizontal along base +x (B = 90 deg)
component: fz+
filters:                     # paper section 4.3: "A1 and A3 ... both limited to the range of 120 deg"; "exclude overhead and elbow-down positions"
  joint_ranges:
    a1_120:                  # ASSUMPTION: the 120 deg of A1 that face the field from robot 1 (field directions need A1 in about -150..-10 deg)
      joint: A1
      range_deg: [-135, -15]
    a3_120:                  # ASSUMPTION: the 120 deg of A3 the elbow-up configurations over the field use (5-95 % of them: 31..135 deg)
      joint: A3
      range_deg: [25, 145]
  exclude: [overhead, elbow_down]
