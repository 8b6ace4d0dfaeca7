"""The command line's bus client: a plain client session to the router from the
``--robot``/``--router``/``--connect-timeout``/``--zenoh-config`` arguments, and one
query's first reply.  Its own module so that ``app`` and ``recording`` both take it
from here (the second once took it from the first, which imports the second: a
cycle)."""

from __future__ import annotations

import time


def client(a):
    """A plain client session to the router (multicast scouting off)."""
    from sensorimotor.config import BusSettings
    from sensorimotor.transport.bus import open_session

    try:
        bus = BusSettings(
            robot=a.robot,
            connect=[a.router],
            connect_timeout=a.connect_timeout,
            zenoh_config=a.zenoh_config or "",
        )
        return open_session(bus)
    except ValueError as exc:  # a bad --router or --zenoh-config: one line, exit 1
        raise SystemExit(f"sensorimotor {a.command}: {exc}") from None


def query(session, key: str, payload: bytes | None = None, timeout: float = 5.0):
    """(ok, body) of the first reply, JSON-decoded; (False, {"error": ...}) for none."""
    import json

    kwargs = {} if payload is None else {"payload": payload}
    t0 = time.monotonic()
    for r in session.get(key + "?format=json", timeout=timeout, **kwargs):
        raw = (r.ok or r.err).payload.to_bytes()
        try:
            return r.ok is not None, json.loads(raw)
        except ValueError:
            return False, {"error": raw.decode(errors="replace")}
    if time.monotonic() - t0 < timeout / 2:  # ended at once: nobody serves it to us
        why = "nothing serves it, or the router's access control refused this identity"
    else:
        why = "is the stack up?"
    return False, {"error": f"no reply from {key} ({why})"}
