"""The one Zenoh key-expression contract.  Every key lives under sensorimotor/<robot>/.

==============================  ==================  ==============================
key                             kind                from → to
==============================  ==================  ==============================
robot/state                     put                 sim → all
world/state                     put                 sim → sensors
robot/command                   put                 controller → sim
sensors/<sensor>/features       put                 sensor → estimator, controller
sensors/<sensor>/info           queryable           the sensor's announcement
sensors/<sensor>/control        queryable           relocate (extrinsics), set noise/rate
estimator/jacobian              put                 estimator → controller
estimator/state                 queryable           full state; ?format=json
estimator/control               queryable           reset, switch, save, load
controller/target               put and queryable   set or read y*
controller/state                queryable           error, status, gains
controller/control              queryable           gains, limit, damping at run time
sim/jacobian                    queryable           ground truth, for evaluation
sim/control                     queryable           reset, scenario changes
up/state                        queryable           ``sensorimotor up``: its processes, restarts
recorder/control                queryable           start, stop, status, split a recording
alive/<service>                 liveliness token    every service
==============================  ==================  ==============================
"""

from __future__ import annotations

from dataclasses import dataclass

ROOT = "sensorimotor"
#: The queryables (under the robot's prefix; ``*``: each sensor), by who may ask them:
#: the reads anyone may, the controls only an operator (``sensorimotor.secure``).  A
#: query on controller/target with a payload sets y*, so it is a control (its reading is
#: in controller/state too).
STATE_QUERYABLES = (
    "estimator/state",
    "controller/state",
    "sim/jacobian",
    "sensors/*/info",
    "up/state",
)
CONTROL_QUERYABLES = (
    "sim/control",
    "estimator/control",
    "controller/control",
    "controller/target",
    "sensors/*/control",
    "recorder/control",
)
#: The services that hold an ``alive/<service>`` token but are not sensors.
NOT_SENSORS = frozenset({"router", "sim", "estimator", "controller", "recorder", "viz"})


def _plain(kind: str, name: str) -> str:
    if not name or any(c in name for c in "/*$?#"):
        raise ValueError(f"{kind}: expected a plain name without / * $ ? #, got {name!r}")
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions for one robot."""

    robot: str

    def __post_init__(self):
        _plain("robot", self.robot)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.robot}"

    def _k(self, rest: str) -> str:
        return f"{self.prefix}/{rest}"

    robot_state = property(lambda self: self._k("robot/state"))
    world_state = property(lambda self: self._k("world/state"))
    robot_command = property(lambda self: self._k("robot/command"))
    estimator_jacobian = property(lambda self: self._k("estimator/jacobian"))
    estimator_state = property(lambda self: self._k("estimator/state"))
    estimator_control = property(lambda self: self._k("estimator/control"))
    controller_target = property(lambda self: self._k("controller/target"))
    controller_state = property(lambda self: self._k("controller/state"))
    controller_control = property(lambda self: self._k("controller/control"))
    sim_jacobian = property(lambda self: self._k("sim/jacobian"))
    sim_control = property(lambda self: self._k("sim/control"))
    up_state = property(lambda self: self._k("up/state"))
    recorder_control = property(lambda self: self._k("recorder/control"))
    #: Everything of this robot (the recorder's subscription).
    everything = property(lambda self: self._k("**"))
    #: Every sensor's features: ``sensors/*/features``.
    all_features = property(lambda self: self._k("sensors/*/features"))
    all_info = property(lambda self: self._k("sensors/*/info"))
    all_alive = property(lambda self: self._k("alive/*"))

    def features(self, sensor: str) -> str:
        return self._k(f"sensors/{_plain('sensor', sensor)}/features")

    def sensor_info(self, sensor: str) -> str:
        return self._k(f"sensors/{_plain('sensor', sensor)}/info")

    def sensor_control(self, sensor: str) -> str:
        return self._k(f"sensors/{_plain('sensor', sensor)}/control")

    def alive(self, service: str) -> str:
        return self._k(f"alive/{_plain('service', service)}")

    def relative(self, key) -> str:
        """``key`` without the robot's prefix (``sensorimotor/robot/robot/state`` →
        ``robot/state``); ValueError for a key of another robot."""
        key = str(key)
        if not key.startswith(self.prefix + "/"):
            raise ValueError(f"key: {key!r} is not under {self.prefix!r}")
        return key[len(self.prefix) + 1 :]

    def sensor_of(self, key: str) -> str:
        """The sensor id in a ``sensors/<sensor>/...`` key."""
        parts = str(key).split("/")
        base = self.prefix.split("/")
        if (
            parts[: len(base)] != base
            or len(parts) < len(base) + 3
            or parts[len(base)] != "sensors"
        ):
            raise ValueError(f"key: {key!r} is not a sensor key of robot {self.robot!r}")
        return parts[len(base) + 1]
