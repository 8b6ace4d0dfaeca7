"""Container healthcheck: is this service's liveliness token visible at the router?

    python -m sensorimotor.transport.health estimator      # exit 0: alive; 1: not (or no router)

It opens its own client session to the router the service uses (the same settings:
SENSORIMOTOR_BUS_CONNECT, SENSORIMOTOR_BUS_ROBOT) and asks for ``alive/<service>``, so a
healthy container is one whose service has declared itself on the bus, not merely one
whose process runs.
"""

from __future__ import annotations

import dataclasses
import sys

from sensorimotor import config
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.transport.bus import open_session


@dataclasses.dataclass
class HealthSettings:
    bus: BusSettings = dataclasses.field(default_factory=BusSettings)


def alive(service: str, bus: BusSettings, timeout: float = 3.0) -> bool:
    bus.connect_timeout = min(bus.connect_timeout, timeout)
    with open_session(bus) as session:
        key = Keys(bus.robot).alive(service)
        return any(r.ok is not None for r in session.liveliness().get(key, timeout=timeout))


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m sensorimotor.transport.health <service>", file=sys.stderr)
        return 2
    try:
        bus = config.load(HealthSettings).bus
        ok = alive(argv[0], bus)
    except Exception as exc:  # no router, bad settings: unhealthy, and say why
        print(f"health: {argv[0]}: {exc}", file=sys.stderr)
        return 1
    print(f"health: {argv[0]}: {'alive' if ok else 'not alive'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
