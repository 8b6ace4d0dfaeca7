"""Stacks side by side on one host never cross: their routers dial nothing they were not
told, each router carries one sim's states, and where two are bridged all the same (a
router told to connect to the other's port) each controller and estimator follow their
own sim, by its boot id, and both converge.

Two `sensorimotor up` stacks with one robot id once crossed through the routers' default
connect (every router dialled tcp/127.0.0.1:7447): 240 robot states in 6 s on each
router, 119 of them out of order, and either controller's commands reached either sim.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from sensorimotor.messages import decode
from tests.harness import LocalStack, client_config, free_port
from tests.integration.sockets import dialled

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROBOT = "twin"
#: A planar target near the default (px), that a plain client puts
TARGET = [345.0, 180.0]


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _router_pid(up: subprocess.Popen) -> int:
    for pid in _children(up.pid):
        try:
            if b"services.router.main" in open(f"/proc/{pid}/cmdline", "rb").read():
                return pid
        except OSError:
            continue
    raise AssertionError("no router under up")


def _states(
    endpoint: str, seconds: float, conf=None, robot: str = ROBOT
) -> list[tuple[str | None, int]]:
    """(boot, seq) of every robot state the router at ``endpoint`` carries for ``seconds``."""
    return _states_of([endpoint], seconds, conf, robot)[0]


def _states_of(
    endpoints: list[str], seconds: float, conf=None, robot: str = ROBOT
) -> list[list[tuple[str | None, int]]]:
    """:func:`_states` of each router, over the same ``seconds``."""
    got: list[list[tuple[str | None, int]]] = [[] for _ in endpoints]

    def on(into):
        def put(sample):
            m = decode("robot_state", sample.payload.to_bytes())
            into.append((m["boot"], m.seq))

        return put

    with contextlib.ExitStack() as stack:
        subs = []
        for endpoint, into in zip(endpoints, got, strict=True):
            s = stack.enter_context(zenoh.open(conf or client_config(endpoint)))
            subs.append(s.declare_subscriber(f"sensorimotor/{robot}/robot/state", on(into)))
        time.sleep(seconds)
        for sub in subs:
            sub.undeclare()
    return [list(g) for g in got]


def _out_of_order(states: list[tuple[str | None, int]]) -> int:
    """States whose seq is below the last one's (a republished state repeats its seq)."""
    return sum(b[1] < a[1] for a, b in itertools.pairwise(states))


def _session(endpoint: str, conf=None, timeout: float = 30.0) -> zenoh.Session:
    """A client session, retried while the router starts."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(conf or client_config(endpoint))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _converged(endpoint: str, timeout: float, conf=None, robot: str = ROBOT) -> dict:
    deadline = time.monotonic() + timeout
    state: dict = {}
    with _session(endpoint, conf) as s:
        while time.monotonic() < deadline:
            for r in s.get(f"sensorimotor/{robot}/controller/state?format=json", timeout=2.0):
                if r.ok is not None:
                    state = json.loads(r.ok.payload.to_bytes())
            if state.get("status") == "converged":
                return state
            time.sleep(0.3)
    raise AssertionError(f"not converged in {timeout} s: {state}")


def _up(port: int, tmp_path, name: str, robot: str = ROBOT) -> subprocess.Popen:
    return subprocess.Popen(
        [
            *(sys.executable, "-m", "services.cli", "up", "--robot", robot, "--lockstep"),
            *("--scene", "planar", "--router", f"tcp/127.0.0.1:{port}"),
            *("--state-dir", str(tmp_path / name)),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _stop(*procs: subprocess.Popen) -> list[str]:
    outs = []
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            out, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        outs.append(out or "")
    return outs


def test_two_ups_of_one_robot_side_by_side_never_cross(tmp_path, capsys):
    ports = free_port(), free_port()
    ups = [_up(ports[0], tmp_path, "a"), _up(ports[1], tmp_path, "b")]
    try:
        reached = [_converged(f"tcp/127.0.0.1:{p}", 90) for p in ports]
        routers = [_router_pid(u) for u in ups]
        states = _states_of([f"tcp/127.0.0.1:{p}" for p in ports], 3.0)
        outbound = [dialled(pid, {p}) for pid, p in zip(routers, ports, strict=True)]
        boots = [{b for b, _ in s} for s in states]
        with capsys.disabled():
            for p, s, o, r in zip(ports, states, outbound, reached, strict=True):
                print(
                    f"\n[plain+plain] router :{p}: {len(s)} states in 3 s from "
                    f"{len({b for b, _ in s})} sim(s), {_out_of_order(s)} out of order, "
                    f"{len(o)} sockets it dialled; controller {r['status']}, "
                    f"‖e‖ = {r['error_norm']:.3g}"
                )
        assert outbound == [[], []]
        assert all(len(b) == 1 for b in boots) and boots[0] != boots[1], boots
        assert [_out_of_order(s) for s in states] == [0, 0]
        assert all(r["sim"]["refused"] == {} for r in reached), reached
    finally:
        outs = _stop(*ups)
    for out in outs:
        assert "[up] stopped" in out, out[-2000:]


def _planar(stack: LocalStack, router_args=(), stack_id: str = "") -> None:
    env = {"SENSORIMOTOR_BUS_STACK": stack_id}
    stack.start("router", *router_args, env=env)
    stack.start("sim", "--scene", "planar", "--mode", "lockstep", env=env)
    stack.start("tracker", "--scene", "planar", env=env)
    stack.start("estimator", "--scene", "planar", env=env)
    stack.start("controller", "--scene", "planar", env=env)
    stack.connect()
    stack.wait_alive("sim", "tracker", "estimator", "controller", timeout=40)


def _of(stacks: list[LocalStack], key: str, stack_id: str, payload=None) -> dict:
    """The reply on ``key`` of the service of stack ``stack_id``, of all that answer to
    the clients of ``stacks`` (across the bridge, not every one always answers)."""
    kwargs = {} if payload is None else {"payload": payload}
    # (by default only the best-matching queryable answers, and replies on one key are
    # consolidated into one)
    kwargs.update(target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
    deadline = time.monotonic() + 60  # (a stack's services may still be starting)
    while time.monotonic() < deadline:
        for stack in stacks:
            for r in stack.client.get(stack.key(key), timeout=5.0, **kwargs):
                if r.ok is not None:
                    body = json.loads(r.ok.payload.to_bytes())
                    if body.get("stack", body.get("sim", {}).get("stack")) == stack_id:
                        return body
        time.sleep(0.5)
    raise AssertionError(f"no reply on {key} from stack {stack_id!r}")


def test_bridged_stacks_each_follow_their_own_sim(capsys):
    """A router told to connect to another stack's (what the default connect did to
    every router): the two buses are one, with two sims of one robot id on it.  Each
    stack's estimator and controller follow their own stack's sim (its stack id, as
    ``up`` sets it), refuse the other's states, features and Jacobians, each sim refuses
    the other controller's commands, and both loops converge.  (With no stack id, the
    second stack's services followed the first stack's sim, heard first, and its loop
    went stale.)"""
    a, b = LocalStack(ROBOT), LocalStack(ROBOT)
    try:
        _planar(a, stack_id="a")
        _planar(b, ("--connect", a.endpoint), stack_id="b")
        # (on one bus, a query reaches both stacks' queryables, and one stack's
        # liveliness says nothing of the other's: each reply says its stack)
        both = [a, b]
        for name in "ab":
            deadline = time.monotonic() + 90
            while _of(both, "controller/state?format=json", name)["status"] != "converged":
                assert time.monotonic() < deadline, f"stack {name} did not converge"
                time.sleep(0.5)
        sa, sb = (_of(both, "sim/control?format=json", n, b'{"op": "status"}') for n in "ab")
        # Each estimator following its sim (it may have missed the sim's first state and
        # wait for the heartbeat's; stack b's once took none at all, while a's controller
        # at 250 Hz kept b's sim from ever re-publishing: test_sim's heartbeat test)
        est = [_of(both, "estimator/state?format=json", n) for n in "ab"]
        deadline = time.monotonic() + 10
        while any(e["sim"]["boot"] is None for e in est) and time.monotonic() < deadline:
            time.sleep(0.5)
            est = [_of(both, "estimator/state?format=json", n) for n in "ab"]
        ctl = [_of(both, "controller/state?format=json", n) for n in "ab"]
        with capsys.disabled():
            for name, c, e in zip("ab", ctl, est, strict=True):
                print(
                    f"\n[bridged] stack {name}: controller {c['status']} following "
                    f"{c['sim']['boot']}, refused {c['sim']['refused']}; estimator "
                    f"following {e['sim']['boot']}, refused {e['sim']['refused']}"
                )
            print(
                f"[bridged] sims refused {sa['foreign_commands']} and "
                f"{sb['foreign_commands']} commands of the other's controller"
            )
        # (what each followed, and its estimator's counters, for a failure)
        sims = (sa, sb)
        counters = ("updates", "sensors", "overruns", "rejected", "errors", "t", "events")
        followed = json.dumps(
            [
                (c["sim"], e["sim"], s["boot"], {k: e.get(k) for k in counters})
                for c, e, s in zip(ctl, est, sims, strict=True)
            ],
            default=str,
        )
        assert ctl[0]["sim"]["boot"] == est[0]["sim"]["boot"] == sa["boot"], followed
        assert ctl[1]["sim"]["boot"] == est[1]["sim"]["boot"] == sb["boot"], followed
        assert sa["boot"] != sb["boot"]
        # they did meet: each refused the other's
        assert sb["boot"] in ctl[0]["sim"]["refused"] and sa["boot"] in ctl[1]["sim"]["refused"]
        assert sa["foreign_commands"] > 0 and sb["foreign_commands"] > 0
    finally:
        a.close()
        b.close()


def test_a_secure_stack_beside_a_plain_one_is_unbridgeable(secrets, tmp_path, capsys):
    """Its router dials nothing, it carries its own sim's states only, and a target a
    plain client puts reaches the plain controller, never the secure one."""
    port = free_port()
    plain = _up(port, tmp_path, "plain")
    secure = LocalStack(ROBOT, secure=secrets)
    try:
        _planar(secure)
        _converged(f"tcp/127.0.0.1:{port}", 90)
        secure.wait_converged(90)
        before = secure.query("controller/target?format=json")[1]["target"]
        with zenoh.open(client_config(f"tcp/127.0.0.1:{port}")) as s:
            for _ in range(5):
                s.put(f"sensorimotor/{ROBOT}/controller/target", json.dumps({"target": TARGET}))
                time.sleep(0.1)
        time.sleep(1.0)
        after = secure.query("controller/target?format=json")[1]["target"]
        observer = client_config(secure.endpoint, secure.identity("observer"))
        states = _states(secure.endpoint, 3.0, observer)
        outbound = dialled(secure.procs["router"].pid, {secure.port})
        plain_target = _converged(f"tcp/127.0.0.1:{port}", 60)["target"]
        with capsys.disabled():
            print(
                f"\n[plain+secure] secure router: {len(outbound)} sockets it dialled, "
                f"{len(states)} states in 3 s from {len({b for b, _ in states})} sim(s), "
                f"{_out_of_order(states)} out of order; its target {before} → {after} "
                f"after 5 plain puts (the plain controller's: {plain_target})"
            )
        assert outbound == []
        assert len({b for b, _ in states}) == 1 and _out_of_order(states) == 0
        assert after == before
        assert plain_target == TARGET
    finally:
        secure.close()
        _stop(plain)
