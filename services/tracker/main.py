"""The tracker sensor service: see :mod:`sensorimotor.sensor_service` and
:class:`sensorimotor.sensors.Tracker`.

    python -m services.tracker.main --scene beam --connect tcp/127.0.0.1:7447
"""

from sensorimotor.bus import run_and_exit
from sensorimotor.sensor_service import main

if __name__ == "__main__":
    run_and_exit(lambda: main("tracker"))
