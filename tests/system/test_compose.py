"""docker compose on the real engine: up, targets from the host, swap, crash and kill of
the estimator, a network cut of the controller, down.

    ./test.sh -m system          # these alone (they build the image offline if missing)

Skipped, with the reason, where no Docker engine answers.  They work with Compose v2
(``docker compose``, ``up --wait``) and Debian's docker-compose 1.29 (health polled
through the SDK).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import time
import uuid

import numpy as np
import pytest

from services.cli.app import compose_command
from tests.conftest import free_port
from tests.harness import NoReply
from tests.integration.conftest import ROOT, Procs, wait_for
from tests.integration.conftest import converged as wait_converged

pytestmark = pytest.mark.system

docker = pytest.importorskip("docker", reason="the docker SDK is not installed")
IMAGE = os.environ.get("SENSORIMOTOR_IMAGE", "sensorimotor:latest")
ALL_PROFILES = ("--profile", "alt", "--profile", "record")


def engine():
    try:
        client = docker.from_env()
        client.ping()
        return client
    except Exception as exc:  # no socket, no daemon, no permission
        pytest.skip(f"no Docker engine: {exc}")


class Stack:
    def __init__(self, client, recordings=None):
        self.client = client
        self.project = "smsys" + uuid.uuid4().hex[:8]
        self.port = free_port()
        self.compose = compose_command()
        self.env = dict(
            os.environ, ROUTER_PORT=str(self.port), SCENE="beam", SENSORIMOTOR_IMAGE=IMAGE
        )
        #: the recorder's folder on the host (None: the stack runs without it)
        self.recordings = recordings
        if recordings is not None:
            self.env["RECORD_DIR"] = str(recordings)
        self.bus = Procs("robot")
        self.bus.endpoint = f"tcp/127.0.0.1:{self.port}"

    def run(self, *args, check=True, timeout=600):
        cmd = [*self.compose, "-p", self.project, *args]
        r = subprocess.run(
            cmd, cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout
        )
        if check and r.returncode:
            raise AssertionError(f"{' '.join(cmd)} failed ({r.returncode}): {r.stdout}{r.stderr}")
        return r

    def containers(self, service=None, all=False):
        labels = [f"com.docker.compose.project={self.project}"]
        if service:
            labels.append(f"com.docker.compose.service={service}")
        return self.client.containers.list(all=all, filters={"label": labels})

    def container(self, service):
        (c,) = self.containers(service, all=True)
        c.reload()
        return c

    def up(self, *services, profile=None):
        extra = ["--profile", profile] if profile else []
        if self.compose == ["docker", "compose"]:
            self.run(*extra, "up", "-d", "--wait", *services)
        else:  # docker-compose 1.29: no --wait; poll the health through the SDK
            self.start(*services, profile=profile)
            self.wait_healthy(*services)

    def start(self, *services, profile=None):
        """``up -d``, not waiting for health (:meth:`wait_healthy`): stacks that start
        together, each waiting in turn for none of the others."""
        self.run(*(["--profile", profile] if profile else []), "up", "-d", *services)

    def wait_healthy(self, *services, timeout=180):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            cs = (
                [c for s in services for c in self.containers(s)] if services else self.containers()
            )
            states = {c.name: c.attrs["State"].get("Health", {}).get("Status") for c in cs}
            if cs and all(v == "healthy" for v in states.values()):
                return states
            time.sleep(1)
        raise AssertionError(f"not healthy within {timeout} s: {states}")

    def logs(self) -> str:
        return self.run("logs", "--tail", "30", check=False).stdout


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    client = engine()
    try:
        client.images.get(IMAGE)
    except docker.errors.ImageNotFound:
        subprocess.run([str(ROOT / "deploy" / "offline-images.sh")], cwd=ROOT, check=True)
    with running(Stack(client, tmp_path_factory.mktemp("recordings"))) as s:
        yield s


@contextlib.contextmanager
def running(s: Stack):
    """``s`` up (with the recorder when it has a folder), its bus client connected; down
    (volumes, every profile) afterwards."""
    try:
        s.up(profile="record" if s.recordings is not None else None)
        s.bus.connect(timeout=30)
        yield s
    finally:
        if s.bus.client is not None:
            s.bus.client.close()
        s.run(*ALL_PROFILES, "down", "-v", "--remove-orphans", check=False)


def controller(s):
    ok, st = s.bus.query("controller/state?format=json")
    assert ok, st
    return st


def estimator(s):
    ok, st = s.bus.query("estimator/state?format=json")
    assert ok, st
    return st


def answered(s, key: str) -> dict | None:
    """The JSON reply on ``key``, or None while nothing answers (a service starting: its
    container's health check comes only 5 s after its start)."""
    try:
        ok, st = s.bus.query(f"{key}?format=json", timeout=2.0)
    except NoReply:
        return None
    return st if ok else None


def converged(s, timeout=90.0, fraction=0.05):
    return wait_converged(s.bus, timeout, fraction, context=s.logs)


def test_every_service_is_healthy(stack):
    names = {c.labels["com.docker.compose.service"] for c in stack.containers()}
    assert names == {"router", "sim", "camera", "estimator", "controller", "recorder"}
    assert all(c.attrs["State"]["Health"]["Status"] == "healthy" for c in stack.containers())


def test_the_default_target_is_reached(stack):
    st = converged(stack)
    assert st["target"] == [-6.5, -0.3]


def test_a_json_target_from_the_host_is_reached(stack):
    stack.bus.client.put(stack.bus.key("controller/target"), json.dumps({"target": [-5.0, -0.2]}))
    converged(stack)
    assert controller(stack)["target"] == [-5.0, -0.2]


def test_a_plain_stack_beside_the_compose_one_never_crosses_it(stack, tmp_path, capsys):
    """`sensorimotor up` of the same robot id on another port, beside the compose stack:
    no socket between the routers, each router carries its own sim's states only, both
    converge.  (A compose stack once took the other's camera: ∂κ/∂px came out at +84
    against a truth of −253, and the loop diverged into a workspace bound.)  Before the
    recording's test, which needs 15 s recorded: this one's run gives them."""
    from tests.integration.sockets import dialled
    from tests.integration.test_isolation import (
        _converged,
        _out_of_order,
        _router_pid,
        _states_of,
        _stop,
        _up,
    )

    port = free_port()
    plain = _up(port, tmp_path, "plain", robot="robot")
    try:
        _converged(f"tcp/127.0.0.1:{port}", 90, robot="robot")
        converged(stack)
        ends = {"compose": stack.bus.endpoint, "plain": f"tcp/127.0.0.1:{port}"}
        states = dict(zip(ends, _states_of(list(ends.values()), 3.0, robot="robot"), strict=True))
        router = stack.container("router").attrs["State"]["Pid"]
        outbound = {
            "compose": dialled(router, {7447}),
            "plain": dialled(_router_pid(plain), {port}),
        }
        boots = {k: {b for b, _ in v} for k, v in states.items()}
        with capsys.disabled():
            for k in ends:
                print(
                    f"\n[plain+compose] {k} router: {len(states[k])} states in 3 s from "
                    f"{len(boots[k])} sim(s), {_out_of_order(states[k])} out of order, "
                    f"{len(outbound[k])} sockets it dialled"
                )
        assert outbound == {"compose": [], "plain": []}
        assert all(len(b) == 1 for b in boots.values()) and boots["compose"] != boots["plain"]
        assert [_out_of_order(v) for v in states.values()] == [0, 0]
        assert estimator(stack)["sim"]["refused"] == {}
    finally:
        _stop(plain)


def test_the_recording_of_the_run_so_far_opens_and_replays_to_the_live_estimator(stack):
    """The recorder has recorded since `up`: stopped from the host, its file (in the
    bind-mounted folder) opens, holds every stream, and replays through the live
    estimator's code to its published Jacobians."""
    from sensorimotor.recording import mcapfile, replay

    def recorded() -> float:
        ok, st = stack.bus.query("recorder/control?format=json", json.dumps({"op": "status"}))
        assert ok, st
        return st["seconds"] or 0.0

    # 15 s of it: more than 20 of each stream, the sampled sim/jacobian (2 a second) too
    # (the stack is healthy within 8 s of `up`)
    wait_for(lambda: recorded() >= 15.0, 30.0, "15 s recorded")
    ok, out = stack.bus.query("recorder/control?format=json", json.dumps({"op": "stop"}))
    assert ok, out
    (path,) = [stack.recordings / os.path.basename(f) for f in out["files"]]
    info = mcapfile.info(path)
    assert info["truncated"] is None and info["metadata"]["scene"] == "beam"
    for topic in ("robot/state", "sensors/camera/features", "estimator/jacobian", "sim/jacobian"):
        assert info["channels"].get(topic, 0) > 20, (topic, info["channels"])
    contents = mcapfile.read(path)
    live = replay.live_of(contents)
    res = replay.replay_method(contents, live, live.method)
    enough = 100 if res.live_inputs_parted is None else 20  # (see test_recording.py)
    why = json.dumps(res.summary(), default=str)
    assert res.live_compared >= enough and res.live_match <= replay.LIVE_TOLERANCE, why
    from sensorimotor.recording import report

    out = report.write(path, stack.recordings / "report", ["broyden"])
    assert out["figures"] == ["error.png", "action.png", "jacobian.png", "nis.png"]
    assert all((stack.recordings / "report" / f).stat().st_size > 10_000 for f in out["figures"])
    ok, out = stack.bus.query("recorder/control?format=json", json.dumps({"op": "start"}))
    assert ok, out


def test_the_estimators_state_is_queried_from_the_host(stack):
    e = estimator(stack)
    assert e["method"] == "kalman" and e["updates"] > 0
    assert e["sensors"]["camera"]["updates"] > 0 and len(e["jacobian"]) == 2


def test_relocating_the_camera_from_the_host_re_converges(stack):
    ok, out = stack.bus.query(
        "sensors/camera/control?format=json",
        json.dumps({"op": "relocate", "rotate": [0, 0, 0.3], "about": [0.64, 0, 0.3]}),
    )
    assert ok, out
    converged(stack)
    assert any(e["event"] == "recalibrated" for e in estimator(stack)["events"])


def test_camera_to_tracker_swap_re_converges(stack):
    # the operator's half of the swap first (what `sensorimotor swap` sends): the stack
    # adopts only its scene's sensors, and a tracker it was not told of is a stranger
    for key in ("estimator/control?format=json", "controller/control?format=json"):
        ok, out = stack.bus.query(key, json.dumps({"op": "adopt", "sensor": "tracker"}))
        assert ok and out["new"], out
    stack.run("stop", "camera")
    stack.up("tracker", profile="alt")
    deadline = time.monotonic() + 60
    while estimator(stack)["owners"]["kappa"] != "tracker":
        assert time.monotonic() < deadline, estimator(stack)["owners"]
        time.sleep(0.5)
    stack.bus.client.put(stack.bus.key("controller/target"), json.dumps({"target": [-6.0, -0.25]}))
    converged(stack)
    assert any(e["event"] == "takeover" for e in estimator(stack)["events"])


def test_a_crashed_estimator_restarts_and_reloads_its_snapshot(stack):
    e = estimator(stack)
    before, saved = e["updates"], e["snapshots"]["saved"]
    # a periodic snapshot (every 5 s) saved after `before`
    wait_for(lambda: estimator(stack)["snapshots"]["saved"] > saved, 15, "a snapshot saved")
    c = stack.container("estimator")
    restarts = c.attrs["RestartCount"]
    # A crash: SIGKILL of the service process (docker-init stays PID 1); the restart
    # policy brings it back.
    c.exec_run(
        [
            "python",
            "-c",
            "import os, signal; "
            "pid = int(open('/proc/1/task/1/children').read().split()[0]); "
            "os.kill(pid, signal.SIGKILL)",
        ]
    )
    deadline = time.monotonic() + 60
    while stack.container("estimator").attrs["RestartCount"] == restarts:
        assert time.monotonic() < deadline, "the estimator was not restarted"
        time.sleep(0.5)
    e = wait_for(lambda: answered(stack, "estimator/state"), 60, "the estimator back")
    assert e["snapshots"]["loaded"] == 1 and e["updates"] >= before
    converged(stack)
    stack.wait_healthy("estimator")  # (by now its first health check has run)


def test_docker_kill_then_start_reloads_the_snapshot(stack):
    """`docker kill` marks a container as stopped by hand, so Docker's restart policy
    leaves it down (documented engine behaviour); starting it again reloads the
    snapshot and the loop converges.  (A SIGKILL loses what came after the last periodic
    snapshot, by design: the count compared is the one of a snapshot saved just before.)"""
    # (a kill while the snapshot the last start restored is still on trial would move it
    # aside, by design: the previous test restarted the estimator)
    wait_for(lambda: not estimator(stack)["snapshots"]["on_trial"], 30, "the snapshot trusted")
    ok, saved = stack.bus.query("estimator/control?format=json", json.dumps({"op": "save"}))
    assert ok, saved
    before = saved["updates"]
    stack.container("estimator").kill()
    stack.start("estimator")
    e = wait_for(lambda: answered(stack, "estimator/state"), 60, "the estimator back")
    assert e["snapshots"]["loaded"] == 1 and e["updates"] >= before
    stack.bus.client.put(stack.bus.key("controller/target"), json.dumps({"target": [-5.0, -0.2]}))
    converged(stack)
    stack.wait_healthy("estimator")


def test_a_network_cut_of_the_controller_holds_the_robot_and_reconnecting_resumes(stack):
    from sensorimotor.messages import decode

    c = stack.container("controller")
    (network,) = [n for n in c.attrs["NetworkSettings"]["Networks"]]
    net = stack.client.networks.get(network)
    states = []
    sub = stack.bus.client.declare_subscriber(
        stack.bus.key("robot/state"),
        lambda x: states.append(decode("robot_state", x.payload.to_bytes())),
    )
    try:
        net.disconnect(c)
        deadline = time.monotonic() + 20
        while not (states and states[-1]["holding"]):
            assert time.monotonic() < deadline, "the sim did not hold"
            time.sleep(0.2)
        x0 = states[-1]["x"]
        time.sleep(1.0)
        np.testing.assert_allclose(states[-1]["x"], x0, atol=1e-3)  # still
        net.connect(c, aliases=["controller"])
        deadline = time.monotonic() + 60
        while states[-1]["holding"]:
            assert time.monotonic() < deadline, "commands did not resume"
            time.sleep(0.2)
    finally:
        sub.undeclare()
    stack.bus.client.put(stack.bus.key("controller/target"), json.dumps({"target": [-6.5, -0.3]}))
    converged(stack)


def test_down_cleans_up(stack):
    stack.run(*ALL_PROFILES, "down", "-v", "--remove-orphans")
    assert not stack.containers(all=True)
    labels = [f"com.docker.compose.project={stack.project}"]
    assert not stack.client.networks.list(filters={"label": labels})
    assert not stack.client.volumes.list(filters={"label": labels})
