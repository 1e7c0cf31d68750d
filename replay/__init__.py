"""Everything on the other side of the bus, and around it: recordings, the virtual truck
and the evaluation.

- ``mcap``: the MCAP format (records, writer, reader, schemas), the python-can plugin,
  the recorder, player, recovery, info, conversion and the replay API.
- ``truck``: the virtual truck (plant, engine, gearbox, cruise, driver, VECTO readers),
  its J1939 ECUs, the rig that runs it on a bus, roads and scenarios, the fleet history.
- ``eval``: the closed loop, the oracle, Table II and the demo.
- ``bench``: the recording and replay benchmarks of ``npc bench``.
- ``executors``: where the batch commands run their tasks (local processes or Ray).

May import ``gateway`` (never the other way round); never ``models``.
"""
