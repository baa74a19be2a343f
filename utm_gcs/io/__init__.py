"""utm_gcs.io: the only asyncio in the project.

- :class:`MavlinkConnection` — UDP/TCP/serial MAVLink links from pymavlink-style connection strings,
  many systems per link, tlogs, optional MAVLink 2 signing (:func:`parse_signing_key`);
  :class:`MavRouter` and :class:`VehicleSession` drive vehicles over it (``utm_gcs.io.session``)
- :class:`Topics`, :func:`topic_matches` — the ANSP bus topic layout
- :class:`InProcessBroker`, :class:`InProcessTransport` — the embedded bus
- :class:`MqttSettings`, :class:`MqttTransport` — aiomqtt against mosquitto
- :class:`AnspRunner` — the ANSP service on a bus
- :class:`OperatorClient` — replica + cost map + planner, ``await plan(start, goal, t0)``
"""

from utm_gcs.io.ansp_runner import AnspRunner
from utm_gcs.io.bus import InProcessBroker, InProcessTransport, Transport
from utm_gcs.io.connection import (ConnectionError_, ConnectionSpec, ConnectionStringError, IoError, IoTimeout,
                                   LinkClosed, MavlinkConnection, parse_connection, parse_signing_key)
from utm_gcs.io.mqtt import MqttSettings, MqttTransport
from utm_gcs.io.operator import OperatorClient
from utm_gcs.io.topics import Topics, topic_matches

__all__ = ["AnspRunner", "ConnectionError_", "ConnectionSpec", "ConnectionStringError", "InProcessBroker",
           "InProcessTransport", "IoError", "IoTimeout", "LinkClosed", "MavlinkConnection", "MqttSettings",
           "MqttTransport", "OperatorClient", "Topics", "Transport", "parse_connection", "parse_signing_key",
           "topic_matches"]
