"""The gateway as a program: the chain wired together, and the live parts around it.

``core`` (the pure chain: frames in, TSC1 frames out, time an argument), ``runtime`` (the
only place with threads, clocks and sleeps), ``planner_process`` (planning in its own
process), ``startup`` (model, route, recorder and core from the configuration), ``bus``
(the one place that opens a CAN bus), ``config``, ``logs`` (CAN log readers),
``run_cli`` (``npc run``) and ``decode_cli`` (``npc decode``).

May import every other part of ``gateway``; never ``replay`` or ``models`` (the recorder
comes in through the ``npc.recorders`` entry point).
"""
