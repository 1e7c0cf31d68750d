"""The virtual truck on the other side of the bus: parameters, engine, AMT, dynamics,
cruise/driver models, plant, VECTO readers and the fast driving function; its J1939 ECUs,
the rig that runs it on a bus, roads and scenarios, and the fleet history.

May import ``gateway`` (errors, the J1939 stack, the bus, log readers), ``replay.mcap``
(recording a simulated drive) and ``replay.executors``; never ``replay.eval``.

Modules (each owns one thing):
- ``params``: :class:`TruckParams` (+ ``EngineParams``, ``GearboxParams``, ``Curve``,
  ``FuelMap``, ``GearLoss``), our JSON parameter file ``data/default_truck.json`` and
  our own Willans-type fuel-map model; ``TruckParams.default(mass_kg)``,
  ``.from_json``, ``.with_gross_mass``, ``.vary(seed, pct)``.
- ``engine``: :class:`EngineDemand` (driver/cruise demand + a TSC1 override that won
  arbitration), :class:`Engine` (``resolve``: speed governor, torque control,
  speed/torque limit, fuel cut; ``deliver``: first-order torque build-up, limits,
  fuel flow), :class:`TorqueMode` (SPN 899).
- ``gearbox``: the 12-speed AMT shift strategy and shift state.
- ``dynamics``: resistances, brakes, retarder, rotating inertia, the integrator.
- ``plant``: :class:`Plant` ``(params, road)`` with ``step(dt, demand, brake=,
  retarder=, clutch_pressed=) -> PlantState``; :class:`GradeRoad`; the energy ledger.
- ``cruise``: :class:`CruiseController`, :class:`DriverCommand`, ``Controller``.
- ``driver``: :class:`CycleDriver` (VECTO cycles) and :class:`Driver` (a human
  highway driver with a seeded :class:`DriverProfile`, pedal events on request).
- ``simulate``: ``simulate(params, road, controller, distance_m, dt=0.1) -> Trace``.
- ``vecto``: VECTO component/cycle readers, ``load_vecto_truck``, ``read_vdri``.
- ``acceptance``: ``python -m replay.truck.acceptance`` prints the measured figures.
- ``ecus/``: the virtual ECUs (``nodes``, ``frames``, ``tsc1`` arbitration).
- ``rig``: plant + driver/cruise + ECUs as a pure core; ``runners``: simulated-time and
  real-time runners around it.
- ``roads``: road profiles and the seeded terrain generator; ``scenarios/``: the 15
  evaluation roads and the demo route.
- ``fleet``: the fleet history for training; ``signals``: bus-rate signal series and the
  frames that carry them.
- ``cli``: ``npc sim`` and ``npc fleet``.
"""
