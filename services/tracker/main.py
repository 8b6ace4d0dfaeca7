"""The tracker sensor service: see :mod:`services.sensor.main` and
:class:`sensorimotor.sensors.Tracker`.

    python -m services.tracker.main --scene beam --connect tcp/127.0.0.1:7447
"""

from sensorimotor.transport.bus import run_and_exit
from services.sensor.main import Settings, main

__all__ = ["Settings", "main"]

if __name__ == "__main__":
    run_and_exit(lambda: main("tracker"))
