"""utm_gcs.io: the only asyncio — bus transports (MQTT, in-process), the ANSP runner, the operator client.

- :class:`Topics`, :func:`topic_matches` — the topic layout
- :class:`InProcessBroker`, :class:`InProcessTransport` — the embedded bus
- :class:`MqttSettings`, :class:`MqttTransport` — aiomqtt against mosquitto
- :class:`AnspRunner` — the ANSP service on a bus
- :class:`OperatorClient` — replica + cost map + planner, ``await plan(start, goal, t0)``
"""

from utm_gcs.io.ansp_runner import AnspRunner
from utm_gcs.io.bus import InProcessBroker, InProcessTransport, Transport
from utm_gcs.io.mqtt import MqttSettings, MqttTransport
from utm_gcs.io.operator import OperatorClient
from utm_gcs.io.topics import Topics, topic_matches

__all__ = ["AnspRunner", "InProcessBroker", "InProcessTransport", "Transport", "MqttSettings", "MqttTransport",
           "OperatorClient", "Topics", "topic_matches"]
