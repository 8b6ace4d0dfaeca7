"""The force sensor service: see :mod:`sensorimotor.sensor_service` and
:class:`sensorimotor.sensors.Force`.

    python -m services.force.main --scene ultrasound --connect tcp/127.0.0.1:7447
"""

from sensorimotor.bus import run_and_exit
from sensorimotor.sensor_service import main

if __name__ == "__main__":
    run_and_exit(lambda: main("force"))
