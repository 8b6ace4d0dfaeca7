"""The secure profile under docker compose: ``docker compose -f docker-compose.yml -f
docker-compose.secure.yml up`` with the secrets of deploy/secure/make-secrets.sh; the
loop converges over TLS, and a rogue client is refused.  Also the multi-host deploy over
TLS, its two routers linked as the ``router`` identity.

    ./test.sh -m system
"""

from __future__ import annotations

import json
import subprocess
import time

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import encode
from tests.harness import LocalStack, client_config
from tests.integration.conftest import ROOT, wait_for
from tests.integration.test_secure import refusals
from tests.system.test_compose import IMAGE, Stack, converged, engine, running
from tests.system.test_multihost import two_hosts

pytestmark = pytest.mark.system


def _secrets(out, *hosts) -> None:
    extra = [a for h in hosts for a in ("--host", h)]
    cmd = [str(ROOT / "deploy" / "secure" / "make-secrets.sh"), str(out), *extra]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)


def _image(client) -> None:
    try:
        client.images.get(IMAGE)
    except Exception:
        pytest.skip(f"no image {IMAGE}: run deploy/offline-images.sh (test_compose builds it)")


class Secure(Stack):
    FILES = ("-f", "docker-compose.yml", "-f", "docker-compose.secure.yml")

    def __init__(self, client, secrets):
        super().__init__(client)
        self.env["SECRETS"] = str(secrets)
        self.bus = LocalStack("robot", secure=secrets)
        self.bus.endpoint = f"tls/127.0.0.1:{self.port}"

    def run(self, *args, check=True, timeout=600):
        return super().run(*self.FILES, *args, check=check, timeout=timeout)


@pytest.fixture(scope="module")
def secure(secrets):
    client = engine()
    _image(client)
    with running(Secure(client, secrets)) as s:
        yield s


def test_the_secure_stack_is_healthy_and_converges_over_tls(secure):
    assert all(c.attrs["State"]["Health"]["Status"] == "healthy" for c in secure.containers())
    st = converged(secure)
    assert st["target"] == [-6.5, -0.3]


def test_a_rogue_client_is_refused(secure):
    # no credentials, or plain TCP to the TLS port: no session at all
    tried = refusals(
        no_certificate=client_config(secure.bus.endpoint),
        plain=client_config(f"tcp/127.0.0.1:{secure.port}"),
    )
    assert tried == dict.fromkeys(tried, True)
    # An observer's session: its commands never reach the sim (non-finite ones, which
    # the sim would refuse and count), its control query is refused at once.  The
    # controller is paused meanwhile (docker pause: frozen, its session and token kept):
    # in realtime the sim applies (and so refuses) only the latest command of each
    # period, and the controller's own would supersede them.
    secure.run("pause", "controller")
    bad = msgpack.packb(
        {
            **msgpack.unpackb(encode("command", t=0.0, seq=1, source="evil", u=np.zeros(4))),
            "u": [float("nan"), 0.0, 0.0, 0.0],
        }
    )
    before = _rejected(secure)
    with secure.bus.login("observer") as s:
        for _ in range(20):
            s.put(secure.bus.key("robot/command"), bad)
        t0 = time.monotonic()
        replies = list(s.get(secure.bus.key("sim/control"), payload=b'{"op":"status"}', timeout=5))
        assert replies == [] and time.monotonic() - t0 < 1.0
    time.sleep(0.5)
    assert _rejected(secure) == before
    # The controller's identity gets through: the same message is counted.
    with secure.bus.login("controller") as s:
        for _ in range(5):
            s.put(secure.bus.key("robot/command"), bad)
            time.sleep(0.1)
    wait_for(lambda: _rejected(secure) > before, 5.0, "the controller's commands")
    secure.run("unpause", "controller")
    # (it resumes where it was, at the target: e₀ is noise, so its own test, which
    # counts the noise floor, says converged)
    wait_for(lambda: _status(secure) == "converged", 60.0, "the controller back")


def _status(stack) -> str | None:
    ok, st = stack.bus.query("controller/state?format=json")
    return st["status"] if ok else None


def _rejected(stack) -> int:
    ok, st = stack.bus.query("sim/control?format=json", json.dumps({"op": "status"}))
    assert ok, st
    return st["rejected"]


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    client = engine()
    _image(client)
    secrets = tmp_path_factory.mktemp("secrets")
    _secrets(secrets, "robot-host")
    with two_hosts(client, secrets) as hosts:
        yield hosts


def test_the_multi_host_deploy_converges_over_tls(hosts):
    _, compute = hosts
    st = converged(compute, timeout=120)
    assert st["error_norm"] <= 0.05 * st["initial_error_norm"]
