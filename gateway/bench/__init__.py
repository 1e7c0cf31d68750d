"""The benchmarks behind ``npc bench``: ``cli`` (the registry of ``npc.benchmarks`` entry
points and the README table) and the gateway's own benchmarks ``machine``, ``decode``,
``plan``, ``tsc1`` and ``pcc``; the recording and replay benchmarks live in
``replay.bench``.

May import every other part of ``gateway``; never ``replay`` or ``models``.
"""
