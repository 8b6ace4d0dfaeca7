"""The one Zenoh key-expression contract.  Every key lives under sensorimotor/<robot>/.

:data:`CONTRACT` declares each key once: its kind, who sends or serves it and who reads
it, the message kind it carries (:data:`sensorimotor.messages.SCHEMAS`), who may ask it
(a queryable's access: ``state``, anyone; ``control``, the operator) and, for a control
queryable, its ops and the fields each takes, which the services check requests
against (:func:`ops`).  The access-control list (:mod:`sensorimotor.secure`) and the
table in docs/design.md §4 are derived from it: ``python -m sensorimotor.keys`` writes
the table, ``--check`` says whether it is stale (a test runs it).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

ROOT = "sensorimotor"


@dataclass(frozen=True)
class KeySpec:
    """One key of the contract, under ``sensorimotor/<robot>/``.

    ``key`` may hold one placeholder level (``<sensor>``, ``<service>``): one key each.
    """

    key: str
    kind: str  # put, queryable, put and queryable, liveliness
    sender: str  # who puts it, serves it or holds it
    receivers: str  # who reads it, or (a queryable) what it answers
    message: str | None = None  # the message kind of its puts
    access: str | None = None  # a queryable's: state (anyone) or control (the operator)
    ops: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    note: str = ""  # what the table adds about it

    @property
    def pattern(self) -> str:
        """The key expression with its placeholder as ``*`` (``sensors/*/info``)."""
        return "/".join("*" if p.startswith("<") else p for p in self.key.split("/"))


KINDS = ("put", "queryable", "put and queryable", "liveliness")
ACCESS = ("state", "control")

CONTRACT: tuple[KeySpec, ...] = (
    KeySpec(
        "robot/state",
        "put",
        "sim",
        "all",
        message="robot_state",
        note="x, x_target, t, seq, clipping, holding, workspace box",
    ),
    KeySpec(
        "world/state",
        "put",
        "sim",
        "sensors",
        message="world_state",
        note="qpos, qvel, sensor data, model hash",
    ),
    KeySpec("robot/command", "put", "controller", "sim", message="command", note="u"),
    KeySpec(
        "sensors/<sensor>/features",
        "put",
        "sensor",
        "estimator, controller",
        message="features",
        note="y, or why there is none",
    ),
    KeySpec(
        "sensors/<sensor>/info",
        "queryable",
        "sensor",
        "its announcement: kind, features, noise, calibration",
        access="state",
    ),
    KeySpec(
        "sensors/<sensor>/control",
        "queryable",
        "sensor",
        "its noise, rate, latency and dropout; its extrinsics",
        access="control",
        ops={
            "set": ("rate", "latency", "dropout", "noise"),
            "relocate": ("pos", "quat", "shift", "rotate", "about", "announce"),
        },
        note="relocate: the sensors in a camera's frame only",
    ),
    KeySpec("estimator/jacobian", "put", "estimator", "controller", message="jacobian"),
    KeySpec(
        "estimator/state",
        "queryable",
        "estimator",
        "the full state",
        access="state",
        note="`?format=json`; `?x=<n numbers, comma-separated>` adds `at`, Â at that "
        "configuration (the distributed units' own there)",
    ),
    KeySpec(
        "estimator/control",
        "queryable",
        "estimator",
        "its model at run time",
        access="control",
        ops={
            "reset": ("A0",),
            "switch": ("method", "params"),
            "save": ("path",),
            "load": ("path",),
            "explore": ("action", "shape"),
            "adopt": ("sensor",),
        },
    ),
    KeySpec(
        "controller/target",
        "put and queryable",
        "operator",
        "controller: set or read y*",
        access="control",
        note='a put of `{"target": [...]}` (JSON or msgpack); a query with that payload '
        "sets y* too, so it is a control",
    ),
    KeySpec("controller/state", "queryable", "controller", "error, status, gains", access="state"),
    KeySpec(
        "controller/control",
        "queryable",
        "controller",
        "its gains, tours and sensors at run time",
        access="control",
        ops={
            "gains": ("gain", "limit", "damping"),
            "explore": ("poses", "amplitude", "step", "seed", "key_poses", "settle", "cancel"),
            "adopt": ("sensor",),
        },
        note="op `gains` when none is given",
    ),
    KeySpec(
        "sim/jacobian", "queryable", "sim", "ground truth, for evaluation only", access="state"
    ),
    KeySpec(
        "sim/control",
        "queryable",
        "sim",
        "the scenario at run time",
        access="control",
        ops={
            "reset": (),
            "set": ("params",),
            "perturb": ("body", "force", "torque", "duration"),
            "status": (),
        },
    ),
    KeySpec(
        "up/state",
        "queryable",
        "`sensorimotor up`",
        "its processes, restarts, last exits",
        access="state",
    ),
    KeySpec(
        "recorder/control",
        "queryable",
        "recorder",
        "its recording",
        access="control",
        ops={"start": ("name",), "stop": (), "status": (), "split": ()},
    ),
    KeySpec("alive/<service>", "liveliness", "every service", "its presence (the health check)"),
)

_BY_KEY = {k.key: k for k in CONTRACT}


def spec(key: str) -> KeySpec:
    """The contract's entry for ``key`` (as :data:`CONTRACT` spells it)."""
    try:
        return _BY_KEY[key]
    except KeyError:
        raise KeyError(f"key: {key!r} is not in the contract") from None


def ops(key: str, only: tuple[str, ...] | None = None) -> Mapping[str, tuple[str, ...]]:
    """The ops of control queryable ``key`` and the fields each takes (read-only), or
    the ``only`` ones of them."""
    table = dict(spec(key).ops)
    if only is not None:
        missing = [o for o in only if o not in table]
        if missing:
            raise KeyError(f"ops: {key} has no op {missing[0]!r}")
        table = {o: table[o] for o in only}
    return MappingProxyType(table)


#: The queryables (under the robot's prefix; ``*``: each sensor), by who may ask them:
#: the reads anyone may, the controls only an operator (``sensorimotor.secure``).
STATE_QUERYABLES = tuple(k.pattern for k in CONTRACT if k.access == "state")
CONTROL_QUERYABLES = tuple(k.pattern for k in CONTRACT if k.access == "control")
#: The services that hold an ``alive/<service>`` token but are not sensors.
NOT_SENSORS = frozenset({"router", "sim", "estimator", "controller", "recorder", "viz"})

#: The markers of the generated table in docs/design.md.
BEGIN, END = "<!-- keys:begin (python -m sensorimotor.keys) -->", "<!-- keys:end -->"


def table() -> str:
    """:data:`CONTRACT` as the design doc's Markdown table."""
    rows = [
        "| key | kind | from → to | message | ops (their fields) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for k in CONTRACT:
        sep = ": " if k.kind == "queryable" else " → "
        what = f"{k.sender}{sep}{k.receivers}" + (f"; {k.note}" if k.note else "")
        kind = k.kind + (f" ({k.access})" if k.access else "")
        opstext = "; ".join(
            f"`{o}`" + (f" ({', '.join(f)})" if f else "") for o, f in k.ops.items()
        )
        message = f"`{k.message}`" if k.message else ""
        rows.append(f"| `{k.key}` | {kind} | {what} | {message} | {opstext} |")
    return "\n".join(rows)


def rendered(text: str) -> str:
    """``text`` (docs/design.md) with the table between its markers made current."""
    if BEGIN not in text or END not in text:
        raise ValueError(f"no {BEGIN} ... {END} in the design doc")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table()}\n{END}{tail}"


def main(argv=None) -> int:
    """Write the key table into docs/design.md; ``--check``: exit 1 if it is stale."""
    argv = sys.argv[1:] if argv is None else argv
    doc = Path(__file__).resolve().parents[2] / "docs" / "design.md"
    if not doc.is_file():
        print(f"{doc}: no design doc here (run it in a checkout)", file=sys.stderr)
        return 2
    text = doc.read_text()
    new = rendered(text)
    if "--check" in argv:
        if new != text:
            print(f"{doc}: the key table is stale: python -m sensorimotor.keys", file=sys.stderr)
        return int(new != text)
    if new != text:
        doc.write_text(new)
        print(f"wrote the key table in {doc}")
    return 0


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


if __name__ == "__main__":
    sys.exit(main())
