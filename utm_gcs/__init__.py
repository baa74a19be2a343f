"""utm-gcs: the ground station, the ANSP service and the MAVLink layers.

Sub-packages: :mod:`utm_gcs.protocol` (sans-I/O MAVLink), :mod:`utm_gcs.ansp` (Algorithm 1 as a
state machine), :mod:`utm_gcs.io` (the only asyncio: transports, sessions, buses).
"""

__all__: list[str] = []
__version__ = "0.1.0"
