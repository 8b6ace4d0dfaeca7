"""deploy/multi-host on one machine: a robot host (router, sim, camera) and a compute
host (router, estimator, controller) as two compose projects with networks of their
own, joined only through the router-to-router link.  The robot converges."""

from __future__ import annotations

import contextlib
import ipaddress
import json
import uuid

import pytest

from tests.conftest import free_port
from tests.integration.conftest import ROOT, Procs
from tests.system.test_compose import IMAGE, Stack, converged, engine

pytestmark = pytest.mark.system

HERE = ROOT / "deploy" / "multi-host"


class Host(Stack):
    def __init__(self, client, file, **env):
        super().__init__(client)
        self.project = f"smmh{uuid.uuid4().hex[:6]}"
        self.files = ("-f", str(HERE / file))
        self.env.update(env)
        self.peer: Host | None = None  # the other host, whose logs a failure shows too

    def logs(self) -> str:
        own = super().logs()
        if self.peer is None:
            return own
        return f"{own}\n--- the other host, {self.peer.project} ---\n{Stack.logs(self.peer)}"

    def run(self, *args, check=True, timeout=600):
        files = [f if f == "-f" else str(HERE / f) for f in self.files]
        return super().run(*files, *args, check=check, timeout=timeout)


def gateway(client) -> str:
    """The default bridge's address on this host (what "host-gateway" resolves to in a
    container): the robot host's router publishes its port there only."""
    ipam = client.networks.get("bridge").attrs["IPAM"]["Config"][0]
    return ipam.get("Gateway") or str(next(ipaddress.ip_network(ipam["Subnet"]).hosts()))


@pytest.fixture(scope="module")
def hosts():
    client = engine()
    try:
        client.images.get(IMAGE)
    except Exception:
        pytest.skip(f"no image {IMAGE}: run deploy/offline-images.sh (test_compose builds it)")
    with two_hosts(client) as hosts:
        yield hosts


@contextlib.contextmanager
def two_hosts(client, secure=None):
    """The robot host and the compute host up, linked router to router, and a bus
    client on the compute host's router; plain TCP, or TLS with the secrets in
    ``secure`` (deploy/secure/make-secrets.sh --host robot-host)."""
    robot_port, compute_port = free_port(), free_port()
    proto = "tcp" if secure is None else "tls"
    extra = {} if secure is None else {"SECRETS": str(secure)}
    robot = Host(
        client, "robot.yml", ROUTER_BIND=gateway(client), ROUTER_PORT=str(robot_port), **extra
    )
    compute = Host(
        client,
        "compute.yml",
        ROUTER_PORT=str(compute_port),
        ROBOT_ROUTER=f"{proto}/robot-host:{robot_port}",
        **extra,
    )
    compute.peer = robot
    if secure is not None:
        robot.files += ("-f", "robot.secure.yml")
        compute.files += ("-f", "compute.secure.yml")
    bus = Procs("robot", secure=secure)
    bus.endpoint = f"{proto}/127.0.0.1:{compute_port}"
    try:
        # both at once: the compute host's router dials the robot's until it answers
        robot.start()
        compute.start()
        robot.wait_healthy()
        compute.wait_healthy()
        bus.connect(timeout=30)
        compute.bus = bus
        yield robot, compute
    finally:
        if bus.client is not None:
            bus.client.close()
        for h in (compute, robot):
            h.run("down", "-v", "--remove-orphans", check=False)


def test_the_hosts_share_no_network(hosts):
    robot, compute = hosts
    nets = {
        h.project: {n for c in h.containers() for n in c.attrs["NetworkSettings"]["Networks"]}
        for h in hosts
    }
    assert nets[robot.project] and nets[compute.project]
    assert not nets[robot.project] & nets[compute.project]


def test_the_robot_converges_across_the_router_link(hosts):
    _robot, compute = hosts
    st = converged(compute)  # queried through the compute host's router
    assert st["target"] == [-6.5, -0.3]
    ok, e = compute.bus.query("estimator/state?format=json")
    assert ok and e["sensors"]["camera"]["updates"] > 0
    compute.bus.client.put(
        compute.bus.key("controller/target"), json.dumps({"target": [-5.0, -0.2]})
    )
    converged(compute)
