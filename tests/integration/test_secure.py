"""The secure profile on loopback: TLS with client certificates, a password per identity
and the router's access control (deploy/secure/make-secrets.sh, sensorimotor.secure).

The stack is the planar scene in lockstep, every service with its own identity; the
test's sessions log in as the operator, the observer or a service, or not at all.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zenoh

from sensorimotor.messages import encode
from tests.harness import LocalStack, client_config, wait_for
from tests.integration.conftest import sim_status

pytestmark = [pytest.mark.integration, pytest.mark.slow]

SERVICES = ("sim", "tracker", "estimator", "controller")


@pytest.fixture(scope="module")
def stack(secrets):
    s = LocalStack("secure", secure=secrets)
    s.start("router")
    s.start("sim", "--scene", "planar", "--mode", "lockstep")
    s.start("tracker", "--scene", "planar")
    s.start("estimator", "--scene", "planar")
    s.start("controller", "--scene", "planar")
    try:
        s.connect()
        s.wait_alive(*SERVICES, timeout=40)
        yield s
    finally:
        s.close()


def refused(conf: zenoh.Config) -> bool:
    """Whether opening a session with ``conf`` fails (within its connect timeout)."""
    return refusals(it=conf)["it"]


def refusals(**confs: zenoh.Config) -> dict[str, bool]:
    """:func:`refused` of each of ``confs``, by name, tried at once: a refusal takes the
    whole connect timeout (1.5 s; Zenoh retries until it), one after the other 1.5 s
    each."""
    from concurrent.futures import ThreadPoolExecutor

    def fails(conf: zenoh.Config) -> bool:
        conf.insert_json5("connect/timeout_ms", "1500")
        try:
            zenoh.open(conf).close()
        except zenoh.ZError:
            return True
        return False

    with ThreadPoolExecutor(len(confs)) as pool:
        return dict(zip(confs, pool.map(fails, confs.values()), strict=True))


def test_only_authenticated_tls_clients_connect(stack, secrets):
    assert not refused(client_config(stack.endpoint, secrets / "observer.json5"))
    # No certificate, no password: the TLS handshake (client certificates required) fails.
    no_certificate = client_config(stack.endpoint)
    # The observer's certificate with a wrong password: the login fails.
    wrong_password = client_config(stack.endpoint, secrets / "observer.json5")
    wrong_password.insert_json5("transport/auth/usrpwd/password", '"guess"')
    # Another identity's password with the observer's certificate: still an observer's
    # certificate, and the ACL's subjects want both to match, so no rights (see below);
    # plain TCP to the TLS port: refused.
    plain = f"tcp/127.0.0.1:{stack.port}"
    tried = refusals(
        no_certificate=no_certificate,
        wrong_password=wrong_password,
        plain_with_a_password=client_config(plain, secrets / "operator.json5"),
        plain=client_config(plain),
    )
    assert tried == dict.fromkeys(tried, True)


def _rejected(stack) -> int:
    return sim_status(stack)["rejected"]


def test_only_the_controller_may_command_the_robot(stack):
    """Non-finite commands are refused and counted by the sim (issue 12), so its
    ``rejected`` counter shows which of them reached it."""
    bad = encode("command", t=0.0, seq=1, source="evil", u=np.zeros(2))
    bad = msgpack.packb({**msgpack.unpackb(bad), "u": [float("nan"), 0.0]})
    key = stack.key("robot/command")
    before = _rejected(stack)
    for identity in ("observer", "operator", "tracker", "estimator", "sim"):
        with stack.login(identity) as s:
            for _ in range(10):
                s.put(key, bad)
            time.sleep(0.3)
    time.sleep(0.5)
    assert _rejected(stack) == before
    # The controller's identity gets through: the same message is counted.
    with stack.login("controller") as s:
        for _ in range(5):
            s.put(key, bad)
            time.sleep(0.05)
        wait_for(lambda: _rejected(stack) > before, 5.0, "the controller's commands")


def test_a_sensor_may_publish_only_its_own_features(stack):
    seen = []
    with stack.login("observer") as watch:
        sub = watch.declare_subscriber(
            stack.key("sensors/*/features"),
            lambda s: seen.append(msgpack.unpackb(bytes(s.payload))),
        )
        try:
            wait_for(lambda: any(m.get("source") == "tracker" for m in seen), 10.0, "features")
            fake = msgpack.packb({**seen[-1], "source": "evil"})
            for identity in ("camera", "observer", "controller"):
                with stack.login(identity) as s:
                    for _ in range(5):
                        s.put(stack.key("sensors/tracker/features"), fake)
            time.sleep(1.0)
        finally:
            sub.undeclare()
    assert not [m for m in seen if m.get("source") == "evil"]


def test_an_observer_reads_state_and_is_refused_control_at_once(stack):
    with stack.login("observer") as s:
        replies = list(s.get(stack.key("controller/state?format=json"), timeout=5.0))
        assert replies and replies[0].ok is not None
        assert "status" in json.loads(replies[0].ok.payload.to_bytes())
        # (a query on controller/target with a payload sets y*: it is a control)
        for key in ("estimator/control", "sim/control", "controller/control", "controller/target"):
            t0 = time.monotonic()
            replies = list(s.get(stack.key(key), payload=json.dumps({"op": "status"}), timeout=5.0))
            assert replies == []
            assert time.monotonic() - t0 < 1.0  # finalised by the router, not timed out
    ok, st = stack.query("sim/control?format=json", json.dumps({"op": "status"}))
    assert ok and "rejected" in st  # the operator may


def test_nobody_can_forge_a_liveliness_token(stack):
    def alive() -> set[str]:
        replies = stack.client.liveliness().get(stack.key("alive/*"), timeout=2.0)
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}

    assert "camera" not in alive()  # the planar scene has none
    with stack.login("observer") as s:
        token = s.liveliness().declare_token(stack.key("alive/camera"))
        time.sleep(0.5)
        assert "camera" not in alive()
        token.undeclare()
    with stack.login("camera") as s:  # the camera's own identity may
        token = s.liveliness().declare_token(stack.key("alive/camera"))
        wait_for(lambda: "camera" in alive(), 5.0, "the camera's token")
        token.undeclare()


def test_the_routers_certificate_with_any_password_gets_nothing(stack, secrets):
    """The router's certificate and the observer's password once matched the router's
    subject, by its certificate alone, and got every right (sim/control, a forged
    alive/estimatorX).  A listening router has no subject by certificate alone now."""
    conf = client_config(stack.endpoint, secrets / "observer.json5")
    for side, ext in (("certificate", "pem"), ("private_key", "key")):
        conf.insert_json5(
            f"transport/link/tls/connect_{side}", json.dumps(str(secrets / f"router.{ext}"))
        )
    bad = encode("command", t=0.0, seq=1, source="evil", u=np.zeros(2))
    bad = msgpack.packb({**msgpack.unpackb(bad), "u": [float("nan"), 0.0]})
    before = _rejected(stack)
    with zenoh.open(conf) as s:
        t0 = time.monotonic()
        assert list(s.get(stack.key("sim/control"), payload=b'{"op": "reset"}', timeout=5.0)) == []
        assert time.monotonic() - t0 < 1.0  # refused by the router, not timed out
        token = s.liveliness().declare_token(stack.key("alive/estimatorX"))
        for _ in range(5):
            s.put(stack.key("robot/command"), bad)
        time.sleep(0.8)
        replies = stack.client.liveliness().get(stack.key("alive/*"), timeout=2.0)
        assert "estimatorX" not in {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}
        token.undeclare()
    assert _rejected(stack) == before


def test_the_cli_logs_in_with_its_zenoh_config_and_the_loop_converges(stack, secrets):
    from tests.integration.conftest import converged

    converged(stack, timeout=60)
    cmd = [sys.executable, "-m", "services.cli", "status", "--robot", stack.robot]
    cmd += ["--router", stack.endpoint]
    out = subprocess.run(
        [*cmd, "--zenoh-config", str(secrets / "operator.json5")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert "alive controller, estimator, router, sim, tracker" in out.stdout
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "no stack at" in out.stderr
    # the observer may not set the target: refused at once, and said so
    cmd[3:4] = ["target"]
    t0 = time.monotonic()
    out = subprocess.run(
        [*cmd, "--zenoh-config", str(secrets / "observer.json5"), "--", "300,150"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 1 and "access control refused" in out.stdout, out
    assert time.monotonic() - t0 < 10.0
