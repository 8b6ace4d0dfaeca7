"""The Zenoh router of the stack: a Python session in router mode.

    python -m services.router.main --listen tcp/127.0.0.1:7447

Every other service connects to it as a client over TCP (multicast scouting is off).
It holds the liveliness token ``alive/router`` and exits cleanly on SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from sensorimotor import config
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.transport.bus import StopSignal, open_session, run_and_exit

log = logging.getLogger("router")


@dataclasses.dataclass
class RouterSettings:
    bus: BusSettings = dataclasses.field(
        default_factory=lambda: BusSettings(
            mode="router", connect=[], listen=["tcp/127.0.0.1:7447"]
        )
    )


#: This service's settings (``sensorimotor up`` checks the environment against them).
Settings = RouterSettings


def main(settings: RouterSettings) -> int:
    with open_session(settings.bus) as session, StopSignal() as stop:
        token = session.liveliness().declare_token(Keys(settings.bus.robot).alive("router"))
        log.info("router listening on %s", settings.bus.listen)
        stop.wait()  # (it wakes every 0.2 s: see bus._StopEvent)
        token.undeclare()
    log.info("router stopped")
    return 0


def parse(argv=None) -> RouterSettings:
    ap = argparse.ArgumentParser(description="sensorimotor Zenoh router")
    ap.add_argument("--config", help="TOML settings file")
    ap.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    ap.add_argument("--connect", action="append", help="another router to link to (repeatable)")
    ap.add_argument("--robot", help="robot id")
    config.zenoh_config_argument(ap)
    config.log_level_argument(ap)
    a = ap.parse_args(argv)
    return config.load(
        RouterSettings,
        a.config,
        {
            "bus.listen": a.listen,
            "bus.connect": a.connect,
            "bus.robot": a.robot,
            "bus.zenoh_config": a.zenoh_config,
            "bus.mode": "router",
        },
        service="router",
    )


def cli(argv=None) -> int | str:
    try:
        logging.basicConfig(level=config.log_level(), format="%(name)s: %(message)s")
        settings = parse(argv)
        return main(settings)
    except ValueError as exc:  # bad settings, or a Zenoh config file that is not one
        print(f"router: {exc}", file=sys.stderr)
        return 2
    except ConnectionError as exc:  # its port is another's
        print(f"router: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    run_and_exit(cli)
