"""Control: following the plan and keeping every request safe.

``controller`` (plan speed -> TSC1 torque/speed request every 10 ms), ``limits`` (the
numeric envelope of every request), ``supervisor`` (engage, hold, release: the last gate
before any TSC1 frame leaves).

May import: ``gateway.errors``, ``gateway.state``, ``gateway.j1939.tsc1_types``,
``gateway.plan.types``. Time is always an argument here.
"""
