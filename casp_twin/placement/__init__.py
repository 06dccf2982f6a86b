"""Placement: where to clamp the specimen and which joint configuration each robot starts
from, so that the set-up's robots carry its load along the whole load path.

- :func:`place` (:mod:`.setup_search`): the one entry for every set-up (one robot, or a
  motion's ``two_robot`` block of any mode), one answer protocol;
- :mod:`.common`: what every set-up's search shares (the load schedule, the path walk on one
  IK branch, the options, the robots' roles, the fixture points, ranking by a preferred point);
- :mod:`.search`: the candidate search of one robot (on demand or from a force map), ranking
  and the paper's fallbacks; :mod:`.results`: its answer and ``casp place``'s text;
- :mod:`.shared`, :mod:`.opposed`, :mod:`.independent`: the set-ups of two robots (a shared
  load through a yoke, a specimen between two grippers, one component loaded by each robot);
- :mod:`.split`: the load split between two robots (linear programmes of the margins);
- :mod:`.world`: the set-up's collision world (fixture, specimen, jaws; two robots along a
  path) and a one-robot placement as the set-up with one robot.

See docs/placement.md, docs/two-robot.md and docs/architecture.md.
"""

from .results import Candidate, PlacementResult, Suggestion, format_report
from .search import evaluate_start
from .setup_search import MODES, place, reverify, setup_mode

__all__ = ["MODES", "Candidate", "PlacementResult", "Suggestion", "evaluate_start", "format_report", "place", "reverify", "setup_mode"]
