"""`sensorimotor up` as a user runs it: real processes, a real router, real Zenoh."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest
import zenoh

from services.cli.app import available_services, scene_services
from tests.conftest import client_config, free_port
from tests.harness import ROOT

pytestmark = pytest.mark.integration


def alive(endpoint: str, robot: str, want: set[str], timeout: float = 20.0) -> set[str]:
    """The services holding liveliness tokens, once all of ``want`` do (or at timeout)."""
    deadline = time.monotonic() + timeout
    keys: set[str] = set()
    while time.monotonic() < deadline:
        try:
            with zenoh.open(client_config(endpoint)) as s:
                replies = s.liveliness().get(f"sensorimotor/{robot}/alive/*", timeout=2.0)
                keys = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}
            if want <= keys:
                return keys
        except zenoh.ZError:
            pass
        time.sleep(0.2)
    return keys


def _env() -> dict[str, str]:
    """The environment a service runs in from the checkout (no SENSORIMOTOR_ setting)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SENSORIMOTOR_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "shared")])
    return env


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _up_beam(port: int, robot: str, env=None):
    """``sensorimotor up`` of the beam's stack (``env``: settings added to the
    environment): its endpoint, services and process."""
    endpoint = f"tcp/127.0.0.1:{port}"
    expected = {"router"} | {s for s in scene_services("beam") if s in available_services()}
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--robot", robot, "--router", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=None if env is None else {**os.environ, **env},
    )
    return endpoint, expected, proc


@pytest.mark.slow
def test_up_starts_the_stack_and_ctrl_c_stops_everything(port):
    endpoint, expected, proc = _up_beam(port, "uptest")
    try:
        assert alive(endpoint, "uptest", expected) == expected
        children = _children(proc.pid)
        assert len(children) == len(expected)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()  # (the services die with it: see the test below)
    assert proc.returncode == 0, out
    for name in expected:
        assert f"{name} (0)" in out, out  # every process exited cleanly
    for pid in children:  # nothing left running
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_up_rejects_an_unknown_service_by_name(port):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--services",
            "teleporter",
            "--router",
            f"tcp/127.0.0.1:{port}",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "--services: unknown service(s) teleporter" in out.stderr


def test_up_rejects_a_malformed_router_endpoint():
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "up", "--router", "7447"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert "--router: expected tcp/<host>:<port>" in out.stderr


@pytest.mark.slow
def test_services_do_not_outlive_a_killed_up(port):
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--robot",
            "killtest",
            "--router",
            endpoint,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    children = []
    try:
        assert "router" in alive(endpoint, "killtest", {"router", "sim"})
        children = _children(proc.pid)
        proc.kill()  # SIGKILL: no chance for an orderly shutdown
        proc.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_running(p) for p in children):
            time.sleep(0.1)
        left = [p for p in children if _running(p)]
        assert not left, [open(f"/proc/{p}/cmdline").read().replace("\0", " ") for p in left]
    finally:
        for p in children:
            if _running(p):
                os.kill(p, signal.SIGKILL)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie has exited; it only waits for its (dead) parent to be reaped.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize(
    ("env", "args", "message"),
    [
        ({"SENSORIMOTOR_SCENE": "moon"}, [], "SENSORIMOTOR_SCENE: expected one of beam, planar"),
        (
            {"SENSORIMOTOR_CONTROLLER_GAIN": "0.5"},
            [],
            "SENSORIMOTOR_CONTROLLER_GAIN: names no setting of these services; "
            "did you mean SENSORIMOTOR_GAIN?",
        ),
        ({}, ["--method", "magic"], "--method: expected one of broyden"),
        ({}, ["--option", "output=samples"], "--option: expected KIND.NAME=VALUE"),
        ({}, ["--option", "force.bias=1"], "arguments for force, which this stack does not start"),
        # each of these once started the rest of the stack, or crash-looped a service
        ({}, ["--target", "0,1e308"], "controller: target: theta beyond 1e+06 times"),
        ({"SENSORIMOTOR_CONTROL_PERIOD": "200"}, [], "sim: control_period: expected 0.0001 to 1"),
        ({"SENSORIMOTOR_SPEED": "1e9"}, [], "sim: speed: expected 0 to 100"),
        ({"SENSORIMOTOR_BUS_WATCHDOG": "0.001"}, [], "router: bus.watchdog: expected 1 to 3600"),
        ({"SENSORIMOTOR_HEARTBEAT": "-1"}, [], "estimator: heartbeat: expected 0.01 to 60"),
        ({"SENSORIMOTOR_SNAPSHOT_EVERY": "-1"}, [], "estimator: snapshot_every: expected 0.1"),
        ({"SENSORIMOTOR_CONVERGED_FRACTION": "1e9"}, [], "controller: converged_fraction: expect"),
        ({"SENSORIMOTOR_PARAMS": '{"window": 1e8}'}, [], "sim: params.window: unknown parameter"),
        (
            {"SENSORIMOTOR_PARAMS": '{"stiffness": 1e300}'},
            [],
            "sim: params.stiffness: expected 0.1 to 40",
        ),
    ],
)
def test_up_refuses_bad_settings_before_starting_anything(port, env, args, message):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "up",
            "--router",
            f"tcp/127.0.0.1:{port}",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={**{k: v for k, v in os.environ.items() if not k.startswith("SENSORIMOTOR_")}, **env},
    )
    assert out.returncode == 2, out.stdout + out.stderr
    assert message in out.stderr
    assert "[up] started" not in out.stdout


@pytest.mark.slow
def test_up_honours_sensorimotor_scene(port):
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SENSORIMOTOR_")}
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "services.cli", "up", "--robot", "scenetest"),
            *("--router", endpoint, "--services", "sim"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**env, "SENSORIMOTOR_SCENE": "planar"},
    )
    try:
        assert "sim" in alive(endpoint, "scenetest", {"router", "sim"})
        with zenoh.open(client_config(endpoint)) as s:
            replies = list(
                s.get("sensorimotor/scenetest/sim/control?format=json", payload=b'{"op": "status"}')
            )
        assert json.loads(replies[0].ok.payload.to_bytes())["scene"] == "planar"
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)


def _child_running(parent: int, module: str) -> int | None:
    for pid in _children(parent):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if module.encode() in cmd:
            return pid
    return None


def _up_state(endpoint: str, robot: str, timeout: float = 20.0) -> dict:
    """``up``'s own ``up/state`` (it reconnects to a restarted router, so retry)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with zenoh.open(client_config(endpoint)) as s:
            for r in s.get(f"sensorimotor/{robot}/up/state?format=json", timeout=2.0):
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_bytes())
        time.sleep(0.5)
    raise AssertionError(f"no reply on up/state within {timeout} s")


@pytest.mark.slow
def test_up_restarts_a_service_and_the_router_that_die(port):
    """SIGKILL the estimator, then the router: up says so, restarts each after its
    backoff, and the stack is whole again (the others reconnect to the new router)."""
    endpoint, expected, proc = _up_beam(port, "rs")
    try:
        assert alive(endpoint, "rs", expected) == expected
        for module in ("services.estimator.main", "services.router.main"):
            pid = _child_running(proc.pid, module)
            assert pid is not None, module
            os.kill(pid, signal.SIGKILL)
            deadline = time.monotonic() + 30
            while _child_running(proc.pid, module) in (None, pid):
                assert time.monotonic() < deadline, f"{module} not restarted"
                time.sleep(0.2)
            assert alive(endpoint, "rs", expected, timeout=40) == expected
        # up/state (and so `sensorimotor status`) says who was restarted and why
        board = _up_state(endpoint, "rs")
        from sensorimotor.replies import problems

        assert problems("up/state", board) == []
        for name in ("estimator", "router"):
            sv = board["services"][name]
            assert sv["restarts"] == 1 and sv["last_exit"] == -9 and sv["running"], board
        assert board["services"]["sim"]["restarts"] == 0
        cli = [sys.executable, "-m", "services.cli"]
        status = subprocess.run(
            [*cli, "status", "--robot", "rs", "--router", endpoint],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert "up: estimator restarted ×1 (last exit -9," in status.stdout, status.stdout
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "[up] estimator exited with code -9; restarting it in 1 s (restart 1)" in out, out
    assert "[up] router exited with code -9; restarting it in 1 s (restart 1)" in out, out
    assert proc.returncode == 0, out[-3000:]


def test_restarts_back_off_while_a_service_keeps_exiting_and_reset_once_it_runs():
    from services.cli.app import Restarts

    now = [0.0]
    r = Restarts(clock=lambda: now[0])
    waits = []
    for _ in range(7):
        waits.append(r.exited("sim"))
        now[0] += waits[-1]
        assert r.due() == ["sim"]
        now[0] += 0.5  # it dies again at once
    assert waits == [1.0, 2.0, 4.0, 8.0, 16.0, 30.0, 30.0]
    now[0] += 61.0  # ran a minute: the next exit is restarted quickly again
    assert r.exited("sim") == 1.0 and r.count["sim"] == 8


def test_up_refuses_a_port_another_process_holds(port):
    """Its services would otherwise join whatever holds it: another stack's router."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", port))
        held.listen()
        out = subprocess.run(
            [sys.executable, "-m", "services.cli", "up", "--router", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert out.returncode == 1, out.stdout + out.stderr
    assert f"tcp/127.0.0.1:{port} is held by another process" in out.stderr
    assert "[up] started" not in out.stdout


def test_a_router_that_cannot_listen_says_so_at_once(port):
    """Not 30 s of retries that look like a router not answering."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", port))
        held.listen()
        t0 = time.monotonic()
        out = subprocess.run(
            [sys.executable, "-m", "services.router.main", "--listen", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
            env=_env(),
        )
    assert time.monotonic() - t0 < 10
    assert out.returncode == 1
    assert f"bus.listen: cannot listen on ['tcp/127.0.0.1:{port}']" in out.stderr


@pytest.mark.slow
def test_two_ups_of_one_robot_do_not_share_a_state_folder(port, tmp_path):
    endpoint, expected, first = _up_beam(port, "sharedstate")
    try:
        alive(endpoint, "sharedstate", expected)
        out = subprocess.run(
            [
                *(sys.executable, "-m", "services.cli", "up", "--robot", "sharedstate"),
                *("--router", f"tcp/127.0.0.1:{free_port()}"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 2, out.stdout + out.stderr
        assert "is held by another sensorimotor up" in out.stderr
        assert "give this stack its own with --state-dir" in out.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=30)


def _estimator(endpoint: str, robot: str) -> dict | None:
    with zenoh.open(client_config(endpoint)) as s:
        for r in s.get(f"sensorimotor/{robot}/estimator/state?format=json", timeout=3.0):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
    return None


@pytest.mark.slow
def test_up_keeps_what_was_learnt_across_a_sigkill(port, capsys):
    """The estimator's snapshot lives in the robot's state folder: a SIGKILLed estimator
    comes back with the Jacobian of its last snapshot, and says so (under up it once came
    back from A0: its Jacobian 52% away, its updates from 209 to 74)."""
    import numpy as np

    # (a snapshot a second, not the default 5 s: the test waits for two of them)
    endpoint, expected, proc = _up_beam(port, "keeps", {"SENSORIMOTOR_SNAPSHOT_EVERY": "1"})
    try:
        assert alive(endpoint, "keeps", expected) == expected
        deadline = time.monotonic() + 60
        while True:  # learnt something, and saved it
            before = _estimator(endpoint, "keeps")
            if before and before["updates"] >= 40 and before["snapshots"]["saved"] >= 1:
                break
            assert time.monotonic() < deadline, before
            time.sleep(0.5)
        # one more snapshot, of what it holds now: killed as soon as it is saved (the
        # snapshot a SIGKILL leaves is then as close to `before` as it gets)
        saved = before["snapshots"]["saved"]
        while (before := _estimator(endpoint, "keeps"))["snapshots"]["saved"] == saved:
            assert time.monotonic() < deadline + 10, before
            time.sleep(0.1)
        pid = _child_running(proc.pid, "services.estimator.main")
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 40
        after = None
        while after is None or after["snapshots"]["loaded"] != 1:
            assert time.monotonic() < deadline, after
            time.sleep(0.3)
            after = _estimator(endpoint, "keeps")
        A0, A1 = np.array(before["jacobian"]), np.array(after["jacobian"])
        change = float(np.linalg.norm(A1 - A0) / np.linalg.norm(A0))
        with capsys.disabled():
            print(
                f"\n[sigkill under up] updates {before['updates']} → {after['updates']} "
                f"restored; ‖Â_after − Â_before‖/‖Â_before‖ = {change:.4f}"
            )
        assert after["updates"] >= 40
        assert change < 0.05, (before["jacobian"], after["jacobian"])
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    folder = os.path.join(os.environ["XDG_STATE_HOME"], "sensorimotor", "keeps")
    assert f"[up] state folder {folder}" in out
    assert f"restored {folder}/estimator.msgpack: kalman" in out, out[-3000:]
