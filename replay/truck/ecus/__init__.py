"""The virtual truck's J1939 ECUs: ``nodes`` (what the engine, transmission, brakes and
instrument cluster broadcast, and how they listen), ``frames`` (frame packers compiled
once from the DBC) and ``tsc1`` (how the engine ECU arbitrates and honours TSC1).

May import ``gateway.j1939`` and the truck's plant modules.
"""
