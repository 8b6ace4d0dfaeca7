"""Hostile input against the running stack, from a plain Zenoh client on loopback: the
messages that each once stopped a service, then seeded malformed input on every key
and queryable.  No service may stop, and the loop must still answer and act.

Seeded and bounded: ``FUZZ_PER_KEY`` generated payloads per key (a few seconds in all).
"""

from __future__ import annotations

import itertools
import json
import time

import msgpack
import numpy as np
import pytest

from sensorimotor.messages import SCHEMA_VERSION, encode
from tests.harness import (
    LocalStack,
    NoReply,
    flood_payloads,
    queryables,
    rss_mb,
    wait_for,
)
from tests.integration.conftest import sim_answered, sim_status

pytestmark = pytest.mark.integration

FUZZ_PER_KEY = 150
SERVICES = ("router", "sim", "tracker", "estimator", "controller", "recorder")


def nested(depth: int, leaf=0):
    v = leaf
    for _ in range(depth):
        v = [v]
    return v


#: 1000 arrays deep, as the bytes a client sends (too deep for json.dumps or packb)
DEEP_JSON = b"[" * 1000 + b"0" + b"]" * 1000
DEEP_PACK = b"\x91" * 1000 + b"\x00"


def with_deep(prefix: dict, field: str, packed: bool) -> bytes:
    """A map whose ``field`` holds the 1000-deep array."""
    if packed:
        head = msgpack.packb({**prefix, field: 0})[:-1]  # the map, its last value cut
        return head + DEEP_PACK
    return json.dumps({**prefix, field: 0}).encode()[:-2] + b" " + DEEP_JSON + b"}"


def header(kind: str, **fields) -> dict:
    return {"v": SCHEMA_VERSION, "kind": kind, "t": 0.0, "seq": 1, "source": "evil", **fields}


def killers() -> dict[str, list[bytes]]:
    """Per key: the single messages that each stopped a service on the landed tree."""
    return {
        "robot/command": [
            encode("command", t=0.0, seq=1, source="evil", u=np.array([1e307, 0, 0, 0])),
            with_deep(header("command"), "u", packed=True),
        ],
        "controller/target": [
            with_deep({}, "target", packed=False),
            with_deep({}, "target", packed=True),
        ],
        "sensors/tracker/features": [
            with_deep(header("features"), "names", packed=True),
            encode(
                "features",
                t=0.0,
                seq=1,
                source="tracker",
                sensor="tracker",
                modality="shape",
                names=["kappa", "kappa"],
                y=np.array([1.0, 2.0]),
                reason=None,
                sigma=np.array([1e200, 1e200]),
                calibration="",
                state_seq=10**9,
                validate=False,
            ),
        ],
        "robot/state": [with_deep(header("robot_state"), "x", packed=True)],
    }


def _j(body) -> bytes:
    return json.dumps(body).encode()


QUERIES = {
    "sim/control": [
        _j({"op": "perturb", "body": -1}),
        _j({"op": "perturb", "body": "seg6", "force": [0, 0, 1e12], "duration": 1e9}),
        with_deep({"op": "set"}, "params", packed=False),
    ],
    "controller/control": [_j({"gain": 1e9}), _j({"damping": 1e300}), _j({"limit": 1e-300})],
    "controller/target": [with_deep({}, "target", packed=True)],
    "estimator/control": [
        _j({"op": "switch", "method": "distributed", "params": {"grid": 10000}}),
        _j({"op": "switch", "method": "kalman", "params": {"P0": [1.0] * 10**6}}),
        with_deep({"op": "reset"}, "A0", packed=False),
    ],
    "sensors/tracker/control": [_j({"op": "set", "noise": [1e200, 1e200]})],
    "estimator/state": [DEEP_JSON],
    "recorder/control": [
        _j({"op": "start", "name": "../../outside"}),
        _j({"op": "split", "now": True}),
        with_deep({"op": "start"}, "name", packed=False),
    ],
}


def generated(rng: np.random.Generator, kind: str) -> bytes:
    """One malformed payload: random bytes, a truncated message, a wrong type per
    field, huge or non-finite numbers, deep or wide nesting."""
    pick = int(rng.integers(6))
    if pick == 0:
        return rng.bytes(int(rng.integers(0, 200)))
    good = msgpack.packb(header(kind, u={"shape": [4], "data": [0.0] * 4}))
    if pick == 1:
        return good[: int(rng.integers(1, len(good)))]
    junk = [None, True, -1, 1e308, float("nan"), "x" * 1000, [], {}, nested(50), [1.0] * 5000]
    body = header(kind)
    for name in ("u", "x", "y", "names", "sigma", "features", "jacobian", "target", "op"):
        if rng.random() < 0.5:
            body[name] = junk[int(rng.integers(len(junk)))]
    if pick == 2:
        body["v"] = junk[int(rng.integers(len(junk)))]
    if pick == 3:
        return json.dumps(body, allow_nan=True).encode()
    return msgpack.packb(body)


@pytest.mark.slow
def test_no_single_message_stops_a_service_and_fuzz_kills_nothing(request, tmp_path):
    stack = LocalStack("hx" + str(abs(hash(request.node.nodeid)) % 10**6), quiet=True)
    try:
        stack.start("router")
        stack.start("recorder", "--folder", str(tmp_path), "--path", str(tmp_path / "h.mcap"))
        stack.start("sim", "--scene", "beam", "--mode", "lockstep")
        stack.start("tracker", "--scene", "beam")
        stack.start("estimator", "--scene", "beam", "--sensors", "tracker")
        stack.start("controller", "--scene", "beam", "--sensors", "tracker")
        stack.connect()
        stack.wait_alive("sim", "tracker", "estimator", "controller", "recorder", timeout=60)
        wait_for(lambda: controller(stack)["features"] is not None, 60, "the loop running")

        sent = {}
        for key, payloads in killers().items():
            for p in payloads:
                stack.client.put(stack.key(key), p)
            sent[key] = len(payloads)
        refused = {}
        for key, bodies in QUERIES.items():
            for body in bodies:
                try:
                    ok, reply = stack.query(key, body, timeout=10.0)
                except NoReply:
                    ok, reply = None, None
                # refused, with a reply (the state query ignores what it carries)
                assert ok is (key == "estimator/state"), (key, body[:80], reply)
                refused[key] = refused.get(key, 0) + 1
        rng = np.random.default_rng(12)
        kinds = {
            "robot/command": "command",
            "robot/state": "robot_state",
            "world/state": "world_state",
            "sensors/tracker/features": "features",
            "estimator/jacobian": "jacobian",
            "controller/target": "target",
        }
        for key, kind in kinds.items():
            for _ in range(FUZZ_PER_KEY):
                stack.client.put(stack.key(key), generated(rng, kind))
            sent[key] = sent.get(key, 0) + FUZZ_PER_KEY
        for key in queryables("tracker"):  # every queryable of the stack
            for _ in range(FUZZ_PER_KEY // 5):
                try:
                    stack.query(key, generated(rng, "request"), timeout=5.0)
                except NoReply:
                    pass
                refused[key] = refused.get(key, 0) + 1
        print(f"fuzzed: puts {sent}; queries {refused}")
        time.sleep(1.0)
        stack.wait_alive(*SERVICES[1:], timeout=5.0)  # every token still held
        for name, proc in stack.procs.items():
            assert proc.poll() is None, f"{name} exited: {stack.output()}"
        # Still answering, and still acting: the controller's commands keep the sim
        # stepping, the estimator keeps updating.
        t0 = sim_status(stack)["t"]
        u0 = estimator(stack)["updates"]
        wait_for(lambda: sim_status(stack)["t"] > t0 + 0.5, 20, "the sim stepping")
        wait_for(lambda: estimator(stack)["updates"] > u0, 20, "the estimator updating")
        st = sim_status(stack)
        assert st["instabilities"] == 0 and st["rejected"] >= sent["robot/command"] - 10
        assert all(np.isfinite(estimator(stack)["jacobian"]).ravel())
        gains = controller(stack)["gains"]
        assert gains["gain"] <= 2.0 and gains["damping"] <= 1e3
        # The recorder kept it all (the junk raw, without a view), in its folder only,
        # and its file reads back whole.
        ok, rec = stack.query("recorder/control?format=json", json.dumps({"op": "stop"}))
        assert ok and rec["undecodable"] > 100 and rec["files"] == [str(tmp_path / "h.mcap")], rec
        assert sorted(p.name for p in tmp_path.iterdir()) == ["h.mcap"]
        from sensorimotor.recording import mcapfile

        assert mcapfile.read(tmp_path / "h.mcap").truncated is None
    finally:
        stack.close()


def controller(stack):
    return stack.query("controller/state?format=json", timeout=5.0)[1]


def estimator(stack):
    return stack.query("estimator/state?format=json", timeout=5.0)[1]


def test_save_and_load_stay_in_the_snapshot_folder_and_a_bad_snapshot_is_moved_aside(
    procs, tmp_path
):
    import os

    folder = tmp_path / "data"
    folder.mkdir()
    (folder / "estimator.msgpack").write_bytes(b"\x00 not a snapshot")  # bad at start
    os.mkfifo(folder / "pipe")
    outside = tmp_path / "outside"
    procs.start("estimator", "--scene", "beam", "--snapshot", str(folder / "estimator.msgpack"))
    procs.connect()
    procs.wait_alive("estimator")
    aside = [p.name for p in folder.iterdir() if p.name.startswith("estimator.msgpack.bad-")]
    assert len(aside) == 1  # moved aside, not lost, and the estimator started fresh

    def control(body):
        return procs.query("estimator/control?format=json", json.dumps(body), timeout=5.0)

    for path in ("../outside", str(outside), "/etc/shadow", "/nonexistent", ".hidden", ""):
        for op in ("save", "load"):
            ok, reply = control({"op": op, "path": path})
            assert not ok and "path: expected a snapshot's name" in reply["error"], (op, path)
    assert not outside.exists()
    t0 = time.monotonic()
    ok, reply = control({"op": "load", "path": "pipe"})  # a FIFO: refused, not waited on
    assert not ok and "no readable snapshot named 'pipe'" not in reply["error"]
    assert "not a regular file" in reply["error"] and time.monotonic() - t0 < 3.0
    ok, reply = control({"op": "load", "path": "missing"})
    assert not ok and reply["error"] == (
        "path: no readable snapshot named 'missing' in the snapshot folder"
    )
    ok, _ = control({"op": "save", "path": "other.msgpack"})
    assert ok and (folder / "other.msgpack").is_file()
    ok, loaded = control({"op": "load", "path": "other.msgpack"})
    assert ok and loaded["op"] == "load"
    procs.wait_alive("estimator", timeout=5.0)
    assert procs.procs["estimator"].poll() is None


@pytest.mark.slow
def test_a_flood_of_commands_and_queries_keeps_the_sim_bounded(procs):
    """5 s of commands (absurd: refused) and ground-truth queries as fast as a client can
    send: the sim's queues are bounded (the oldest dropped, counted), its RSS stays
    within 100 MB of where it started, and it steps again after."""
    procs.start("sim", "--scene", "beam", "--mode", "lockstep")
    procs.connect()
    procs.wait_alive("sim")
    pid = procs.procs["sim"].pid
    sim_status(procs)
    before = rss_mb(pid)
    bad = encode("command", t=0.0, seq=1, source="evil", u=np.array([0.0, 0.0, 50.0, 0.0]))
    key = procs.key("robot/command")
    end, sent = time.monotonic() + 5.0, 0
    while time.monotonic() < end:
        for _ in range(200):
            procs.client.put(key, bad)
        procs.client.get(procs.key("sim/jacobian"), timeout=0.01)
        sent += 200
    peak = rss_mb(pid)
    st = wait_for(lambda: sim_answered(procs), 30, "the sim answering")
    assert peak - before < 100, (before, peak)
    assert st["rejected"] + st["overruns"] >= 0.5 * sent, (sent, st)
    command = encode("command", t=0.0, seq=2, source="ok", u=np.array([0.001, 0.0, 0.0, 0.0]))
    c0 = sim_status(procs)["commands"]
    procs.client.put(key, command)
    wait_for(lambda: sim_status(procs)["commands"] == c0 + 1, 10, "a good command applied")
    print(f"flood: {sent} commands in 5 s, sim RSS {before:.0f} → {peak:.0f} MB, {st}")


@pytest.mark.slow
def test_a_flood_of_every_key_and_queryable_stops_no_service(request):
    """5 s of every kind of put a client can make (commands, junk states, features from
    ever new sensor ids and stamped 10⁹ ahead, targets, Jacobians) and queries on every
    queryable, as fast as one client sends them, against the whole planar stack in
    realtime: every service lives, each one's RSS stays within 150 MB of where it
    started (bench/flood.py measures 20 s: under 50 MB), and the loop converges after."""
    stack = LocalStack("fl" + str(abs(hash(request.node.nodeid)) % 10**6), quiet=True)
    names = ("router", "sim", "tracker", "estimator", "controller")
    try:
        stack.start("router")
        for name in names[1:]:
            stack.start(name, "--scene", "planar")
        stack.connect()
        stack.wait_alive(*names[1:], timeout=60)
        wait_for(lambda: controller(stack)["features"] is not None, 60, "the loop")
        home = controller(stack)
        before = {n: rss_mb(stack.procs[n].pid) for n in names}
        asked = itertools.cycle(queryables("tracker"))
        end, sent = time.monotonic() + 5.0, 0
        for key, payload in flood_payloads():
            stack.client.put(stack.key(key), payload)
            sent += 1
            if sent % 7 == 0:
                stack.client.get(stack.key(next(asked)), handler=lambda _r: None, timeout=1.0)
            if sent % 500 == 0 and time.monotonic() > end:
                break
        after = {n: rss_mb(stack.procs[n].pid) for n in names}
        for name, proc in stack.procs.items():
            assert proc.poll() is None, f"{name} exited: {stack.output()}"
        assert all(after[n] - before[n] < 150 for n in names), (before, after)
        # Thousands of invented sensor ids: the estimator tracks 64 at most (its state
        # reply grew to 3.5 MB with 20 000 of them), the tracker among them.
        ok, raw = stack.query("estimator/state")
        assert ok and len(raw["sensors"]) <= 64 and "tracker" in raw["sensors"], raw["sensors"]
        stack.client.put(stack.key("controller/target"), json.dumps({"target": home["target"]}))
        wait_for(lambda: controller(stack)["status"] == "converged", 60, "the loop converging")
        print(f"stack flood: {sent} puts in 5 s; RSS {before} → {after} MB")
    finally:
        stack.close()
