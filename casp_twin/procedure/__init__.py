"""The grip procedure of a test as the lab runs it, one code path for a set-up of one robot or
two: :mod:`.run` (``attempt``: the procedure of a :class:`casp_twin.models.setup.SetupPlan`,
one clock, the sync points as data), :mod:`.scene` (the set-up's bodies in the collision world
and their state), :mod:`.grip` (one robot's grip phases, the open-jaw rule, clearances),
:mod:`.sync` (prioritised planning, the dense common-instant check), :mod:`.numbers` (what
the report reads), :mod:`.options` (the dry run's settings). See docs/architecture.md.
"""
