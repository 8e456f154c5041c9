"""aemc_plant: a pure-Python plant for protocol v1 (docs/python-plant.md).

    from aemc_plant import Plant, PlantConfig, StationConfig, BufferConfig
    plant = Plant(PlantConfig(plant_id="cil1", broker="tcp://127.0.0.1:1883", period_us=40000,
                              station=StationConfig(ny=1, nu=1)), read_sensors, write_actuators)
    plant.start(); plant.run(duration_s=60); plant.close()

The pure parts (codec, buffer, station) need only the standard library; plant needs
paho-mqtt (Debian's python3-paho-mqtt 1.6, or 2.x).
"""
from .buffer import BufferConfig, CommandBuffer, END_OF_HORIZON_RULES
from .codec import Cmd, Limits, Meas, Reject, decode_cmd, decode_meas, encode_meas
from .station import Pacer, PlantClock, Station, StationConfig

__all__ = ["BufferConfig", "CommandBuffer", "END_OF_HORIZON_RULES", "Cmd", "Limits", "Meas",
           "Reject", "decode_cmd", "decode_meas", "encode_meas", "Pacer", "PlantClock",
           "Station", "StationConfig", "Plant", "PlantConfig"]


def __getattr__(name):  # the MQTT part only when asked for (the pure parts need no paho)
    if name in ("Plant", "PlantConfig", "VERSION"):
        from . import plant
        return getattr(plant, name)
    raise AttributeError(name)
