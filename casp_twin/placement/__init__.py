"""Placement: where to clamp the specimen and which joint configuration each robot starts
from, so that the set-up's robots carry its load along the whole load path.

- :mod:`.search`: the candidate search of one robot (on demand or from a force map), the
  path check on one IK branch, collisions of the start and the path, ranking and the
  paper's fallbacks; :func:`place` is the entry point;
- :mod:`.shared`, :mod:`.opposed`, :mod:`.independent`: the set-ups of two robots (a shared
  load through a yoke, a specimen between two grippers, one component loaded by each robot);
- :mod:`.split`: the load split between two robots (linear programmes of the margins).

See docs/placement.md, docs/two-robot.md and docs/architecture.md.
"""

from .search import Candidate, PlacementResult, Suggestion, evaluate_start, format_report, place

__all__ = ["Candidate", "PlacementResult", "Suggestion", "evaluate_start", "format_report", "place"]
