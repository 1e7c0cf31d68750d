"""The virtual truck: parameters, engine, AMT, dynamics, cruise/driver models, plant,
VECTO readers and the fast driving function.

Modules (each owns one thing):
- ``params``: :class:`TruckParams` (+ ``EngineParams``, ``GearboxParams``, ``Curve``,
  ``FuelMap``, ``GearLoss``), our JSON parameter file ``data/default_truck.json`` and
  our own Willans-type fuel-map model; ``TruckParams.default(mass_kg)``,
  ``.from_json``, ``.from_vecto``, ``.with_gross_mass``, ``.vary(seed, pct)``.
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
"""
