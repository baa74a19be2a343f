"""vehicle_sim: a built-in MAVLink vehicle simulator that behaves like ArduCopter."""

__all__: list[str] = []
