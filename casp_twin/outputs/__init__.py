"""What a run writes: safe writing of files and run directories (:mod:`.files`), and the one
exporter of a dry run for a set-up of one robot or several (:mod:`.export`): each robot's
trajectory files (:mod:`.trajectory`) and KRL program (:mod:`.krl`, :mod:`.krl_text`,
:mod:`.krl_sync`), the set-up sheet (:mod:`.setup_sheet`), the preview (:mod:`.preview`), the
report (:mod:`.report`) and the simulation's files (:mod:`.simulation`). Every user string is
rendered as data in each output language. See docs/architecture.md.
"""
