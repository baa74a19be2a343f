"""utm_gcs.io: the only asyncio in the project.

- :class:`MavlinkConnection`: UDP/TCP/serial MAVLink links from pymavlink-style connection strings,
  many systems per link, tlogs.
"""

from utm_gcs.io.connection import (ConnectionError_, ConnectionSpec, ConnectionStringError, IoError, IoTimeout,
                                   LinkClosed, MavlinkConnection, parse_connection)

__all__ = ["ConnectionError_", "ConnectionSpec", "ConnectionStringError", "IoError", "IoTimeout", "LinkClosed",
           "MavlinkConnection", "parse_connection"]
