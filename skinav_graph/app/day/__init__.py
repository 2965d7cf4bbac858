"""A training day: find the runs of a day-long recording, cut a run folder for each, solve them all, index them.

Core (no I/O): :mod:`.segments` (descents, lift rides, walking, standing from a GNSS track), :mod:`.facts`
(start, duration, vertical drop, top speed, gate time of a run). Settings: :mod:`.config` (``day.yaml``).
Orchestration and edge: :mod:`.run` (the ``day`` command), :mod:`.index` (index.csv / index.html),
:mod:`.recording` (writing a simulated day, :mod:`skinav_graph.sim.day`, as a recording folder).
"""
