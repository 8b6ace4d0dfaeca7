"""Simulated sensors: world state in, features out.  No zenoh here.

Every sensor keeps its own copy of the scene's model, sets on it the world state the sim
publishes, and measures from it; then it adds its own noise (seeded), drops a sample with
its dropout probability, and honours its rate in sim time::

    sensor = make_sensor("camera", "beam", SensorSpec(id="camera"))
    reading = sensor.sample(world)       # None when not due at this sim time
    reading.y, reading.valid, reading.reason

What each kind measures in each scene is the scene's (``sensors`` in its module).
"""

from __future__ import annotations

from sensorimotor.sensors.base import (
    IncompatibleWorld,
    Reading,
    Sensor,
    SensorSpec,
    WorldMirror,
)
from sensorimotor.sensors.kinds import Camera, Force, Tracker, Ultrasound

SENSORS: dict[str, type[Sensor]] = {cls.kind: cls for cls in (Camera, Tracker, Force, Ultrasound)}


def make_sensor(kind: str, scene: str, spec: SensorSpec, **options) -> Sensor:
    """A sensor by kind; ValueError naming the kind or a bad option."""
    if kind not in SENSORS:
        raise ValueError(f"sensor: expected one of {sorted(SENSORS)}, got {kind!r}")
    return SENSORS[kind](scene, spec, **options)


__all__ = [
    "SENSORS",
    "Camera",
    "Force",
    "IncompatibleWorld",
    "Reading",
    "Sensor",
    "SensorSpec",
    "Tracker",
    "Ultrasound",
    "WorldMirror",
    "make_sensor",
]
