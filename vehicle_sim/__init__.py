"""vehicle_sim: a built-in MAVLink vehicle simulator that behaves like ArduCopter.

- :class:`SimConfig`, :class:`Simulation`: the pure fleet (numpy dynamics + per-vehicle autopilot),
  stepped by the caller's clock.
- :class:`SimRunner`: asyncio loopback UDP/TCP endpoints around a Simulation (SITL port layout).
- :data:`MAV_CMD_SIM_HOLD`: the fault-injection command (MAV_CMD_USER_1, 31010).
"""

from vehicle_sim.autopilot import MAV_CMD_SIM_HOLD, Vehicle, VehicleConfig
from vehicle_sim.runner import Endpoint, SimRunner
from vehicle_sim.sim import SimConfig, Simulation

__all__ = ["MAV_CMD_SIM_HOLD", "Endpoint", "SimConfig", "SimRunner", "Simulation", "Vehicle", "VehicleConfig"]
