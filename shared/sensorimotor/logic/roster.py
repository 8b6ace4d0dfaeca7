"""The sensors that are part of a stack: only they are adopted.

A sensor is part of the stack when the scene or the deployment declares it (the
estimator's and the controller's ``sensors`` setting; by default the sensor services
the scene runs, and ``sensorimotor up`` and the compose file name theirs), or when an
operator swaps it in (``sensorimotor swap``, the ``adopt`` op of ``estimator/control``
and ``controller/control``).  Anything else that holds a liveliness token, answers an
info query and streams features is a stranger: counted, and ignored.  (A client that
declared ``alive/tracker``, announced 8 features and streamed them once took over the
estimator and the controller, moved x_target 0.139 in 8 s, and left the loop stale
after it went.)
"""

from __future__ import annotations

from sensorimotor.messages import MAX_NAME


class Roster:
    """Sensor ids that are part of the stack (None: any, as in process).

    Parameters
    ----------
    members : iterable of str, optional
        The sensors declared; None admits every sensor.
    """

    #: The most members, and the most strangers named in :meth:`report` (more are
    #: counted together): made-up ids must not grow the service.
    MOST, NAMED = 16, 8

    def __init__(self, members=None):
        self.strangers: dict[str, int] = {}
        self.others = 0
        self.members: list[str] | None = None
        if members is not None:
            self.members = []
            for m in members:
                self.adopt(m)

    @staticmethod
    def _check(sensor) -> str:
        if (
            not isinstance(sensor, str)
            or not 0 < len(sensor) <= MAX_NAME
            or any(c in sensor for c in "/*$?# ")
        ):
            raise ValueError(
                f"sensor: expected a sensor's id (a plain name of 1 to {MAX_NAME} "
                f"characters), got {str(sensor)[:80]!r}"
            )
        return sensor

    def admits(self, sensor: str) -> bool:
        """Whether ``sensor`` is part of the stack; a stranger is counted."""
        if self.members is None or sensor in self.members:
            return True
        if sensor in self.strangers:
            self.strangers[sensor] += 1
        elif len(self.strangers) < self.NAMED:
            self.strangers[sensor] = 1
        else:
            self.others += 1
        return False

    def adopt(self, sensor) -> bool:
        """Make ``sensor`` part of the stack (an operator's swap); whether it is new.
        ValueError for a bad id, or beyond :attr:`MOST` members."""
        sensor = self._check(sensor)
        if self.members is None or sensor in self.members:
            return False
        if len(self.members) >= self.MOST:
            raise ValueError(f"sensor: the stack has {self.MOST} sensors already, the most")
        self.members.append(sensor)
        self.strangers.pop(sensor, None)
        return True

    def report(self) -> dict:
        return {
            "members": None if self.members is None else list(self.members),
            "strangers": dict(self.strangers),
            "strangers_others": self.others,
        }


def stack_sensors(scene: str, given: list[str] | None) -> list[str]:
    """The sensors of a stack: ``given`` (the ``sensors`` setting), else the sensor
    services the scene runs."""
    from sensorimotor.scenes import scene_class

    return list(given) if given is not None else list(scene_class(scene).services)


def sensors_argument(ap) -> None:
    """``--sensors a,b``: the ``sensors`` setting, for the estimator and the controller."""
    ap.add_argument(
        "--sensors",
        type=lambda text: [s.strip() for s in text.split(",") if s.strip()],
        help="the sensors that are part of the stack, comma-separated (default: the "
        "scene's sensor services); others join only by the adopt op",
    )
