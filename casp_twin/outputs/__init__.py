"""What a run writes: safe writing of files and run directories (:mod:`.files`), the
trajectory files and the KRL program of each robot (:mod:`.export`, :mod:`.two_robot`), the
set-up sheet (:mod:`.setup_sheet`). Every user string is rendered as data in each output
language. See docs/architecture.md.
"""
