"""NPC truck gateway: what runs on the vehicle. Never imports torch.

Sub-packages, in the order data flows through them (each may import only those above it
and the top-level modules ``errors``, ``features`` and ``state``):

- ``j1939``: the J1939 stack and decoder (frames -> ``VehicleState``), TSC1 encoding,
  transport protocol, address claim, per-message validity.
- ``plan``: 50 m primitives, their store, the route look-ahead, the past and future
  samplers, the predictor (the one place that runs onnxruntime), the optimizer and the
  planner; PCC and its DP engine as a second planner.
- ``control``: controller (plan -> torque/speed request), limits and the supervisor.
- ``service``: the gateway as a program: the pure core, the live runtime (the only place
  with threads, clocks and sleeps), the planner process, bus opening, configuration, log
  readers and the ``npc run`` / ``npc decode`` commands.
- ``bench``: the benchmarks behind ``npc bench``.

``gateway`` never imports ``replay`` or ``models``: their commands, benchmarks and the
recorder reach the ``npc`` script through entry points (``pyproject.toml``).
"""

__version__ = "0.1.0"
