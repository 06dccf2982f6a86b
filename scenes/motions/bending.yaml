# A three-point bending test: a beam lies on two supports of the fixture; the robot pushes
# down on its middle along the impact direction (load-frame z, down) with up to 15 kN while
# travelling 3 cm down at 10 mm/min.
name: bending_15kN
description: Three-point bending of a beam on a 0.8 m support fixture, 15 kN push, 3 cm at 10 mm/min.
start:
  z_m: 1.25            # ESTIMATE: support tops 0.90 m + beam depth 0.05 m + a 0.30 m punch held in the upper jaw; a start this high keeps the arm unfolded (at 0.95 m every placement folds link_2 to within 6 mm of link_4)
fixture:
  name: three_point_supports
  footprint_m: [0.80, 0.30]    # supports 0.8 m apart along the load-frame x axis
  height_m: 0.90      # ESTIMATE: support tops on a pedestal (see start.z_m)
specimen:
  material: steel
  length_m: 0.90
load_paths:
  - name: push
    kind: force
    orientation_abc_deg: [-90, 0, 180]
    force_N: [0, 0, 15000]       # pushing along the impact direction (down)
    velocity: 10 mm/min
    length: 3 cm
    direction: [0, 0, 1]         # travel along the impact direction: down
    termination:
      - - {type: force, component: fz, value: 15 kN}
      - - {type: distance, value: 3 cm}
      - - {type: fracture, force_drop_ratio: 0.4, window: 1 s, min_force: 2 kN}
