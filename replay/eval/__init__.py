"""Evaluation: the gateway in the closed loop with the virtual truck.

``closed_loop`` (truck and gateway on simulated time, one process), ``oracle`` (the DP
with the plant's true physics and the whole route), ``table2`` (Table II: every method on
the evaluation scenarios), ``demo`` (NPC against cruise control on the built-in route)
and ``cli`` (``npc eval``, ``npc demo``).

May import ``gateway``, ``replay.mcap``, ``replay.truck`` and ``replay.executors``.
"""
