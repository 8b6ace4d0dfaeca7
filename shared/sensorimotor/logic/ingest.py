"""Bus payloads → :class:`~sensorimotor.logic.fusion.Fusion`: the one path from what the
bus carries into the estimate, for the estimator service (live) and for
``sensorimotor replay`` (a recording, offline), so that the two cannot differ.

Each method decodes and validates its payload and raises one of
:data:`~sensorimotor.messages.INPUT_ERRORS` for a bad one (the caller counts it)."""

from __future__ import annotations

from typing import Any

from sensorimotor.keys import NOT_SENSORS, Keys
from sensorimotor.logic.fusion import Fusion
from sensorimotor.logic.roster import Roster
from sensorimotor.logic.simlock import ForeignSim, SimLock
from sensorimotor.messages import Features, MessageError, decode, parse_request


class Ingest:
    """Feeds one :class:`Fusion` from raw payloads.

    Parameters
    ----------
    fusion : Fusion
    keys : Keys
        The robot's keys (a features key names its sensor).
    motion : str
        ``command``: the motion is the commanded x_target's (the position interface's
        x_{t+1} = x_t + u_t); ``measured``: the measured x's.

    Attributes
    ----------
    stack : str
        The stack whose sim is followed ("": the first heard).
    sensors : list of str, optional
        The sensors that are part of the stack (:class:`Roster`; None: any).
    lock : SimLock
        The one sim followed (on Fusion's clock, so that a replay hands over as the live
        estimator did); states and features of another raise :class:`ForeignSim`.
    """

    def __init__(
        self,
        fusion: Fusion,
        keys: Keys,
        motion: str = "command",
        stack: str = "",
        sensors=None,
    ):
        if motion not in ("command", "measured"):
            raise ValueError(f"motion: expected command or measured, got {motion!r}")
        self.fusion, self.keys, self.motion = fusion, keys, motion
        self.lock = SimLock(clock=fusion.clock, stack=stack)
        self.roster = Roster(sensors)

    def state(self, payload: bytes) -> tuple[list[dict[str, Any]], int]:
        """A ``robot/state``: (what the samples it unblocked did, its seq)."""
        msg = decode("robot_state", payload)
        verdict = self.lock.state(msg["boot"], msg["stack"])
        if not verdict.use:
            raise ForeignSim("a robot state", msg["boot"], self.lock.boot, verdict.first)
        if verdict.new:  # another sim took over: the last one's history does not pair
            self.fusion.sim_restarted(f"a new sim, boot {msg['boot']}")
        x = msg["x_target"] if self.motion == "command" else msg["x"]
        return self.fusion.on_state(msg.t, msg.seq, x), msg.seq

    def features(self, key, payload: bytes) -> dict[str, Any] | None:
        """A ``sensors/<id>/features`` put on ``key``: what it did (None: it waits for its
        robot state)."""
        sensor = self.keys.sensor_of(key)
        if not self.roster.admits(sensor):  # not part of the stack: counted, not decoded
            return {"sensor": sensor, "status": "stranger"}
        msg = decode("features", payload)
        self.lock.check("features", msg["boot"])
        if msg["sensor"] != sensor:
            raise MessageError(f"sensor: {msg['sensor']!r} published on {sensor!r}'s key")
        return self.fusion.on_features(Features.of(msg))

    def info(self, sensor: str, payload: bytes) -> None:
        """A sensor's ``sensors/<id>/info`` reply (a stranger's is ignored)."""
        if self.roster.admits(sensor):
            self.fusion.on_info(sensor, parse_request(payload))

    def alive(self, name: str, alive: bool) -> bool:
        """Liveliness of ``alive/<name>``; False for a service that is not a sensor, or
        a sensor that is not part of the stack."""
        if name in NOT_SENSORS or not self.roster.admits(name):
            return False
        self.fusion.on_alive(name, alive)
        return True
