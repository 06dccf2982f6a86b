"""One thin adapter per engine, and no other module of the package imports that engine:

- :mod:`.collision`: FCL (python-fcl), the collision world and its distances;
- :mod:`.planning`: OMPL, joint-space approach and retreat paths;
- :mod:`.timing`: Ruckig, time-optimal profiles (state to state only: never its cloud
  waypoint mode);
- :mod:`.twin`: PyBullet, the headless physics twin of the cell;
- :mod:`.preview`: Meshcat, the self-contained 3-D preview page.

See docs/architecture.md.
"""
