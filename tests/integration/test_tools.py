"""Tools that do not know the schema can read the bus: every put and reply carries its
encoding, and ``sensorimotor echo`` / ``hz`` decode and time any key."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.harness import free_port
from tests.integration.conftest import ROOT, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture
def sim(procs):
    procs.start("sim", "--scene", "planar", "--mode", "lockstep")
    procs.connect()
    procs.wait_alive("router", "sim")
    return procs


def cli(procs, *args, timeout=60):
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args]
        + ([] if procs is None else ["--robot", procs.robot, "--router", procs.endpoint]),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_puts_and_replies_carry_their_encoding(sim):
    seen = []
    sub = sim.client.declare_subscriber(sim.key("robot/state"), lambda s: seen.append(s))
    try:
        # an idle lockstep sim republishes its state every 0.5 s
        wait_for(lambda: seen, 10, "a robot state")
    finally:
        sub.undeclare()
    assert str(seen[0].encoding) == "application/msgpack"
    request = json.dumps({"op": "status"})
    for selector, encoding in (("?format=json", "application/json"), ("", "application/msgpack")):
        replies = list(sim.client.get(sim.key("sim/control") + selector, payload=request))
        assert replies and replies[0].ok is not None
        assert str(replies[0].ok.encoding) == encoding
    # a refusal, too
    replies = list(sim.client.get(sim.key("sim/control") + "?format=json", payload=b"{"))
    assert replies[0].err is not None and str(replies[0].err.encoding) == "application/json"
    assert json.loads(replies[0].err.payload.to_bytes())["ok"] is False


@pytest.mark.slow
def test_echo_prints_each_message_decoded_and_hz_its_rate(sim):
    out = cli(sim, "echo", "robot/state", "--count", "3")
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) == 3
    for line in lines:
        assert line["key"] == sim.key("robot/state")
        assert line["encoding"] == "application/msgpack"
        assert line["message"]["kind"] == "robot_state" and len(line["message"]["x"]) == 2
    # the idle lockstep sim republishes every 0.5 s: 2 Hz
    out = cli(sim, "hz", "robot/state", "--seconds", "3")
    assert out.returncode == 0, out.stderr
    rate = float(out.stdout.split(": ", 1)[1].split(" Hz")[0])
    assert 1.5 <= rate <= 2.5, out.stdout


@pytest.mark.slow
def test_with_no_stack_the_cli_says_so_in_one_line():
    nowhere = f"tcp/127.0.0.1:{free_port()}"
    for args in (["echo", "robot/state", "--count", "1"], ["target", "1,2"], ["status"]):
        out = cli(None, *args, "--router", nowhere, "--connect-timeout", "1")
        assert out.returncode == 1
        assert "Traceback" not in out.stderr
        assert out.stderr.strip().count("\n") == 0 and f"no stack at {nowhere}" in out.stderr


@pytest.mark.slow
def test_status_watch_refreshes_in_place_until_ctrl_c(procs):
    import os
    import select
    import signal
    import time

    for service in ("sim", "tracker", "estimator", "controller"):
        procs.start(service, "--scene", "planar", *(["--mode", "lockstep"] * (service == "sim")))
    procs.connect()
    procs.wait_alive("sim", "tracker", "estimator", "controller", timeout=60)
    watch = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "status",
            "--watch",
            "0.5",
            "--robot",
            procs.robot,
            "--router",
            procs.endpoint,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    # Ctrl-C once it has drawn four frames (three whole ones), not after a fixed wait
    clear, seen = b"\033[H\033[J", b""
    deadline = time.monotonic() + 30
    while seen.count(clear) < 4 and time.monotonic() < deadline:
        if select.select([watch.stdout], [], [], 0.5)[0]:
            if not (chunk := os.read(watch.stdout.fileno(), 65536)):
                break
            seen += chunk
    watch.send_signal(signal.SIGINT)
    rest, err = watch.communicate(timeout=30)
    out, err = (seen + rest).decode(), err.decode()
    assert watch.returncode == 130, err
    frames = out.split("\033[H\033[J")[1:]
    assert len(frames) >= 2, out
    for frame in frames[:-1]:  # (the last may have been cut by Ctrl-C)
        assert "alive controller, estimator, router, sim, tracker" in frame
        assert "controller: " in frame and "estimator: " in frame and "every 0.5 s" in frame
    assert "Traceback" not in err


@pytest.mark.slow
def test_swap_without_a_compose_stack_says_so_and_starts_nothing():
    """Against a stack of ``sensorimotor up`` (or none) there is no container to stop:
    swap refuses, where it once exited 0 and started a stray compose project."""
    from services.cli.app import compose_command

    compose = compose_command()
    try:
        before = subprocess.run([*compose, "ps", "-q"], cwd=ROOT, capture_output=True, text=True)
    except FileNotFoundError:
        pytest.skip("no docker compose here")
    if before.returncode:
        pytest.skip(f"docker compose does not answer here: {before.stderr.strip()}")
    if before.stdout.strip():
        pytest.skip("a compose stack of this checkout runs here")
    out = cli(None, "swap", "camera", "tracker")
    assert out.returncode == 2, out
    assert "no running compose container for 'camera'" in out.stderr
    after = subprocess.run([*compose, "ps", "-q"], cwd=ROOT, capture_output=True, text=True)
    assert not after.stdout.strip()  # nothing was started


@pytest.mark.slow
def test_every_queryable_answers_what_its_schema_says(procs, tmp_path):
    """The stack's real replies, each checked against docs/schemas/replies (from
    sensorimotor.replies), and each key's refusal in the one error shape."""
    from sensorimotor.replies import REPLIES, problems

    procs.start("recorder", "--scene", "planar", "--folder", str(tmp_path), "--no-autostart")
    procs.start("sim", "--scene", "planar", "--mode", "lockstep")
    for name in ("tracker", "estimator", "controller"):
        procs.start(name, "--scene", "planar")
    procs.connect()
    procs.wait_alive("sim", "tracker", "estimator", "controller", "recorder", timeout=60)
    wait_for(lambda: procs.query("estimator/state?format=json")[1]["updates"] > 5, 60, "updates")
    asks = {
        "estimator/state": None,
        "estimator/control": {"op": "reset"},
        "controller/state": None,
        "controller/control": {"gain": 0.3},
        "controller/target": None,
        "sim/jacobian": None,
        "sim/control": {"op": "status"},
        "sensors/<sensor>/info": None,
        "sensors/<sensor>/control": {"op": "set", "noise": [0.5, 0.5]},
        "recorder/control": {"op": "status"},
    }
    assert set(asks) | {"up/state"} == set(REPLIES)  # (up/state: tests/integration/test_up.py)
    for key, body in asks.items():
        real = key.replace("<sensor>", "tracker")
        payload = None if body is None else json.dumps(body)
        ok, reply = procs.query(real + "?format=json", payload)
        assert ok, (key, reply)
        assert problems(key, reply) == [], (key, problems(key, reply))
        if not key.endswith("/control"):
            continue  # (a read: what a request carries is not looked at, or sets y*)
        ok, refused = procs.query(real + "?format=json", json.dumps({"op": "nonsense"}))
        assert not ok and set(refused) == {"ok", "error"} and refused["ok"] is False, refused
