"""The force sensor service: see :mod:`services.sensor.main` and
:class:`sensorimotor.sensors.Force`.

    python -m services.force.main --scene ultrasound --connect tcp/127.0.0.1:7447
"""

from sensorimotor.transport.bus import run_and_exit
from services.sensor.main import Settings, main

__all__ = ["Settings", "main"]

if __name__ == "__main__":
    run_and_exit(lambda: main("force"))
