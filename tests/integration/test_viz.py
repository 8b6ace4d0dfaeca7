"""The live view: a client that speaks the Foxglove WebSocket protocol connects to the
viz service of a running stack, sees the channels advertised with their schemas,
subscribes, and receives the views and the depth image."""

from __future__ import annotations

import json
import time

import pytest

from tests.harness import free_port
from tests.integration.conftest import wait_for
from tests.integration.foxglove_client import SUBPROTOCOLS, FoxgloveClient

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def connect(port: int, timeout: float = 60.0) -> FoxgloveClient:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return FoxgloveClient("127.0.0.1", port)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_a_foxglove_client_sees_the_channels_subscribes_and_receives(procs):
    port = free_port()
    procs.start("viz", "--scene", "beam", "--port", str(port), "--image-every", "0.5")
    procs.start("sim", "--scene", "beam", "--mode", "lockstep")
    for name in ("camera", "estimator", "controller"):
        procs.start(name, "--scene", "beam")
    procs.connect()
    procs.wait_alive("viz", "sim", "camera", "estimator", "controller", timeout=90)
    wanted = (
        "/view/robot/state",
        "/view/estimator/jacobian",
        "/view/sensors/camera/features",
        "/view/controller/state",
        "/camera/depth",
    )
    with connect(port) as c:
        assert c.protocol in SUBPROTOCOLS
        channels = c.channels_until(lambda chs: all(t in chs for t in wanted), timeout=60)
        assert c.server_info is not None and c.server_info["name"].startswith("sensorimotor")
        state = channels["/view/robot/state"]
        assert state["encoding"] == "json" and state["schemaEncoding"] == "jsonschema"
        assert json.loads(state["schema"])["title"] == "robot state view"
        subs = c.subscribe(*(channels[t]["id"] for t in wanted))
        sub_of = {t: s for s, cid in subs.items() for t in wanted if channels[t]["id"] == cid}

        def missing(c) -> list[str]:
            return [t for t in wanted if not c.counts.get(sub_of[t])]

        try:
            c.messages_until(lambda c: not missing(c), timeout=60)
        except TimeoutError as exc:
            raise AssertionError(f"nothing on {missing(c)} in 60 s ({exc})") from exc

        def last(topic) -> bytes:
            return c.last[sub_of[topic]][1]

    view = json.loads(last("/view/robot/state"))
    assert set(view["x"]) == {"px", "py", "pz", "pitch"} and view["t"] >= 0
    jac = json.loads(last("/view/estimator/jacobian"))
    assert jac["method"] == "kalman" and "kappa/px" in jac["A"]
    # a 160 × 120 depth image of 4-byte floats, in whatever encoding the SDK gives it
    assert len(last("/camera/depth")) >= 160 * 120 * 4
    wait_for(lambda: procs.procs["viz"].poll() is None, 1, "the viz still running")
