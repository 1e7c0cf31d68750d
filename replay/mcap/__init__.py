"""Recordings: the MCAP format and the tools around it.

``records`` (MCAP records on disk: chunked writer, damage-aware scanner), ``schema``
(topics, JSON schemas, metadata), ``writer`` (the recording core), ``reader``,
``can_plugin`` (``.mcap`` as a python-can log format), ``recorder`` (crash-safe live
recording) and ``rotation`` (the gateway's recorder plugin), ``player``, ``recover``,
``info``, ``convert``, ``replay`` (recorded frames back through the decode path) and
``cli`` (``npc record/play/convert/info/recover``).

May import ``gateway`` (errors, the J1939 decoder, log readers, bus opening); nothing else
in ``replay``.
"""
