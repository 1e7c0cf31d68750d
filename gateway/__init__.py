"""NPC truck gateway: what runs on the vehicle. Never imports torch."""

__version__ = "0.1.0"
