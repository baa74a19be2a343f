"""The one exception tree of :mod:`utm_gcs.io`: links, vehicles and the ANSP bus.

Every error is an :class:`IoError`; each also inherits the builtin that fits (``TimeoutError``,
``ConnectionError``, ...), so callers that only know builtins still catch it. Errors of the layers
below (:mod:`utm_gcs.protocol`, :mod:`utm_gcs.ansp`, :mod:`mission`) pass through unchanged.
"""

from __future__ import annotations

__all__ = ["BusClosed", "BusError", "BusRefused", "BusTimeout", "ConnectionError_", "ConnectionStringError", "IoError",
           "IoTimeout", "LinkClosed", "NoHeartbeat", "VehicleLost"]


class IoError(Exception):
    """Base of the errors of :mod:`utm_gcs.io`."""


class ConnectionStringError(IoError, ValueError):
    """A connection string that is not one of the forms :func:`~utm_gcs.io.connection.parse_connection` reads."""


class ConnectionError_(IoError, OSError):
    """The connection could not be opened (port in use, no such device, refused...)."""


class LinkClosed(IoError, ConnectionError):
    """The connection closed while a caller was reading from it."""


class IoTimeout(IoError, TimeoutError):
    """An await with ``timeout=`` ran out."""


class VehicleLost(IoError, ConnectionError):
    """The vehicle's heartbeat stopped (or the link closed) while it was needed."""


class NoHeartbeat(IoTimeout):
    """No HEARTBEAT from the system within the timeout when the session opened."""


class BusError(IoError):
    """The ANSP bus failed a caller: a deadline passed or the connection is gone (not the ANSP's answer:
    a refusal of a plan is :class:`~utm_gcs.ansp.errors.PlanRejected`)."""


class BusTimeout(BusError, TimeoutError):
    """An await on the bus (publish, reply, snapshot) did not finish within its ``timeout``."""


class BusClosed(BusError, ConnectionError):
    """The transport was closed or lost its connection while a caller was waiting on it."""


class BusRefused(BusClosed, PermissionError):
    """The broker refused the connection (bad user name or password, not authorised): trying
    again with the same credentials cannot help, so callers stop instead of reconnecting."""
