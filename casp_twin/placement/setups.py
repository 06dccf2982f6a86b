"""The placement search of a set-up of two robots, whatever its mode: the mode's search
(:mod:`.shared`, :mod:`.opposed`, :mod:`.independent`) and its feasible candidates as
:class:`casp_twin.models.setup.SetupPlan`, best first. The two-robot dry run and
``casp simulate --run`` of a two-robot directory (which needs the plan's per-step wrenches,
not in the files) search with it."""

from __future__ import annotations


def place_setup(cell, motion, safety: float, margin: float):
    """The feasible placements of ``motion`` (with a ``two_robot`` block) in ``cell``.

    Args:
        safety: the required margin (>= 1). margin: the collision clearance [m].

    Returns:
        (SetupPlan candidates best first, the search's JSON (``placement.json``'s
        ``placement_search``), its message).
    """
    mode = motion.two_robot.mode
    if mode == "shared":
        from .shared import place_shared, to_placement

        res = place_shared(cell, motion, safety=safety, margin=margin)
        cands = [c for c in ([res.best] if res.best is not None else []) + list(res.alternatives) if c.feasible]
        return [to_placement(c, cell, motion, res) for c in cands], res.to_json(cell), res.message
    from . import independent, opposed

    mod, modname = (opposed, "place_opposed") if mode == "opposed" else (independent, "place_independent")
    res = getattr(mod, modname)(cell, motion, safety=safety, margin=margin)
    best = getattr(res, "best", None)
    cands = [c for c in ([best] if best is not None else []) + list(getattr(res, "alternatives", []) or []) if getattr(c, "feasible", True)]
    js = res.to_json(cell) if hasattr(res, "to_json") else {}
    return [mod.to_placement(c, cell, motion) for c in cands], js, getattr(res, "message", "")
