"""The recording and replay benchmarks of ``npc bench`` (``record``, ``replay``),
registered through the ``npc.benchmarks`` entry points.

May import ``gateway`` and ``replay.mcap``.
"""
