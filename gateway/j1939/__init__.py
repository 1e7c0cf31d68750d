"""The SAE J1939 stack: identifiers, PGN table compiled from our DBC, not-available rules,
transport protocol (BAM, RTS/CTS), TSC1 encoding and checksum, address claim, trusted
sources, per-message validity, and the decoder (frames -> decoded messages and
``VehicleState``).

May import: ``gateway.errors``, ``gateway.state``. Nothing above it (plan, control,
service) and never ``replay`` or ``models``.
"""
