"""The grip procedure of a test as the lab runs it: the set-up's bodies in the collision world
(:mod:`.fixture_world`), approach, pre-position, insertion, clamp, load, release, departure
and retreat of each robot, the operator's steps and the sync points of a set-up of several
robots (:mod:`.sync`, :mod:`.two_robot`). See docs/architecture.md.
"""
