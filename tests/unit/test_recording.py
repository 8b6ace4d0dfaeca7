"""Recordings: MCAP written and read back exactly, rotated, split, torn by a SIGKILL and
still readable; the JSON views; the recorder's bounds on hostile input; replay through
the live estimator's code, against an in-process estimator fed the same messages."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sensorimotor import messages
from sensorimotor.keys import Keys
from sensorimotor.logic.fusion import Fusion
from sensorimotor.logic.ingest import Ingest
from sensorimotor.recording import mcapfile, recorder, replay, views
from tests.harness import ROOT


def _state(seq: int, x, names=("q1", "q2")) -> bytes:
    x = np.asarray(x, dtype=float)
    return messages.encode(
        "robot_state",
        t=0.05 * seq,
        seq=seq,
        source="sim",
        scene="planar",
        mode="lockstep",
        names=list(names),
        x=x,
        x_target=x,
        q=x,
        clipped={"step": False, "workspace": False, "joints": False},
        holding=False,
        tracking_error=0.0,
        commands=seq,
        rejected=0,
    )


def _features(seq: int, y, names=("u", "v"), sensor="tracker") -> bytes:
    return messages.encode(
        "features",
        t=0.05 * seq,
        seq=seq,
        source=sensor,
        sensor=sensor,
        modality="shape",
        names=list(names),
        y=np.asarray(y, dtype=float),
        sigma=np.full(len(names), 0.5),
        calibration="c0",
        state_seq=seq,
    )


def _sink(path, **kw):
    return mcapfile.McapSink(path, {"robot": "r", "scene": "planar"}, views.schema_of, **kw)


def test_messages_read_back_exactly_with_their_topics_times_and_schemas(tmp_path):
    path = tmp_path / "a.mcap"
    sink = _sink(path)
    sent = []
    for i in range(50):
        p = _state(i, [0.01 * i, -0.02 * i])
        sink.write("robot/state", p, mcapfile.MSGPACK, 1_000_000 * i, 50_000_000 * i)
        sent.append(("robot/state", p, 1_000_000 * i))
        sink.write("controller/state", b"\x80", mcapfile.MSGPACK, 1_000_000 * i + 1)
        sent.append(("controller/state", b"\x80", 1_000_000 * i + 1))
    sink.close()
    c = mcapfile.read(path)
    assert c.truncated is None
    assert [(r.topic, r.data, r.log_ns) for r in c.records] == sent
    assert c.records[2].publish_ns == 50_000_000
    assert c.metadata["scene"] == "planar" and c.metadata["part"] == "0"
    # the raw robot state's channel carries the message kind's JSON Schema, a reply its own
    assert c.schemas["robot/state"] == messages.json_schema("robot_state")
    from sensorimotor.replies import reply_schema

    assert c.schemas["controller/state"] == reply_schema("controller/state")
    info = mcapfile.info(path)
    assert info["channels"] == {"robot/state": 50, "controller/state": 50}
    assert info["duration"] == pytest.approx(49e-3 + 1e-9)
    # what `mcap info` and Foxglove read: the summary at the end, and its statistics
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 100
    assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
        "robot/state": "msgpack",
        "controller/state": "msgpack",
    }
    assert [s.encoding for s in summary.schemas.values()] == ["jsonschema", "jsonschema"]


def test_rotation_by_size_and_by_time_and_split_keep_every_message_in_order(tmp_path):
    now = [0.0]
    path = tmp_path / "run.mcap"
    sink = _sink(
        path,
        rotation=mcapfile.Rotation(max_bytes=20_000),
        chunk_size=4096,
        flush_every=1e9,
        clock=lambda: now[0],
    )
    rng = np.random.default_rng(0)
    for i in range(1000):
        sink.write("robot/state", _state(i, rng.normal(size=2)), mcapfile.MSGPACK, i)
        sink.tick()
    sink.split()  # by request, too
    sink.write("robot/state", _state(1000, [0, 0]), mcapfile.MSGPACK, 1000)
    sink.close()
    parts = mcapfile.parts_of(path)
    assert [str(p) for p in parts] == sink.files and len(parts) >= 4
    assert parts[0] == path and parts[1].name == "run_0001.mcap"
    assert all(os.path.getsize(p) < 20_000 + 8192 for p in parts[:-2])
    whole = mcapfile.read_all(parts)
    assert [r.log_ns for r in whole.records] == list(range(1001))
    assert all(mcapfile.read(p).truncated is None for p in parts)

    timed = _sink(
        tmp_path / "t.mcap", rotation=mcapfile.Rotation(max_seconds=10), clock=lambda: now[0]
    )
    for i in range(30):
        now[0] = float(i)
        timed.write("robot/state", _state(i, [0, 0]), mcapfile.MSGPACK, i)
        timed.tick()
    timed.close()
    assert len(timed.files) == 3  # opened at 0, 10, 20 s


def test_a_torn_file_reads_to_its_last_complete_chunk(tmp_path):
    path = tmp_path / "torn.mcap"
    sink = _sink(path, chunk_size=2048)
    for i in range(200):
        sink.write("robot/state", _state(i, [i, 0]), mcapfile.MSGPACK, i)
    sink.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])  # mid-chunk, no summary, no footer
    c = mcapfile.read(cut)
    assert c.truncated is not None
    n = len(c.records)
    assert 0 < n < 200
    assert [r.log_ns for r in c.records] == list(range(n))  # a prefix, each one whole
    assert all(messages.decode("robot_state", r.data).seq == r.log_ns for r in c.records)


def test_a_writer_killed_by_sigkill_leaves_a_readable_file(tmp_path):
    """A real SIGKILL of a process that writes: the file has no footer, and what the
    closed chunks hold reads back whole."""
    path = tmp_path / "killed.mcap"
    code = f"""
import sys, time
sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / "shared")!r}]
from tests.unit.test_recording import _sink, _state
from sensorimotor.recording import mcapfile
sink = _sink({str(path)!r}, flush_every=0.05)
i = 0
while True:
    sink.write("robot/state", _state(i, [i, 0]), mcapfile.MSGPACK, i)
    sink.tick()
    i += 1
    if i == 200:
        print("ready", flush=True)
    time.sleep(0.001)
"""
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    c = mcapfile.read(path)
    assert c.truncated is not None  # no footer: it never finished
    assert len(c.records) >= 150
    assert [r.log_ns for r in c.records] == list(range(len(c.records)))


def test_views_name_every_value_and_the_jacobian_error_is_the_relative_frobenius_norm():
    A_true = np.array([[1.0, 2.0], [3.0, 4.0]])
    A_est = np.array([[1.0, 2.5], [3.0, 3.0]])
    err = views.jacobian_error(
        ["u", "v"], ["q1", "q2"], A_est, ["v", "u"], ["q1", "q2"], A_true[::-1]
    )
    assert err == pytest.approx(np.sqrt(0.25 + 1.0) / np.sqrt(30.0))
    assert views.jacobian_error(["u"], ["q1"], [[1.0]], ["w"], ["q1"], [[1.0]]) is None
    v = views.Views()
    ((topic, body),) = v.of_message(
        "robot/state", messages.decode("robot_state", _state(3, [0.5, -1]))
    )
    assert topic == "view/robot/state"
    assert body["x"] == {"q1": 0.5, "q2": -1.0} and body["t"] == pytest.approx(0.15)
    ((topic, body),) = v.of_message(
        "sensors/tracker/features", messages.decode("features", _features(3, [7, 8]))
    )
    assert topic == "view/sensors/tracker/features" and body["y"] == {"u": 7.0, "v": 8.0}
    assert views.schema_of("view/sensors/tracker/features")[0] == "sensorimotor.view.features"
    assert views.schema_of("sensors/x/features")[0] == "sensorimotor.features"
    # a sampled reply's channel carries the reply's schema (docs/schemas/replies)
    assert views.schema_of("sim/jacobian")[0] == "sensorimotor.reply.sim/jacobian"
    assert views.schema_of("sensors/cam2/info")[0] == "sensorimotor.reply.sensors/<sensor>/info"
    assert views.schema_of("alive/camera") is None
    out = v.of_reply(
        "controller/state",
        {
            "status": "converging",
            "names": ["u", "v"],
            "features": [1.0, 2.0],
            "target": [0.5, 2.5],
            "error_norm": 0.3,
        },
    )
    assert out[0][1]["error"] == {"u": 0.5, "v": -0.5}
    assert out[1] == (
        "view/events",
        {
            "t": pytest.approx(0.15),
            "source": "controller",
            "event": "status converging",
            "detail": "converging",
        },
    )
    assert v.of_reply("controller/state", {"status": "converging"})[1:] == []  # no change


def test_the_recording_bounds_what_a_hostile_client_makes_it_write(tmp_path):
    rec = recorder.open_recording(tmp_path / "h.mcap", {}, mcapfile.Rotation())
    rec.message("robot/command", b"\xc1junk", 1)  # not msgpack: the raw kept, no view
    rec.message("robot/command", b"x" * (messages.MAX_PAYLOAD + 1), 2)
    for i in range(recorder.MAX_CHANNELS + 50):
        rec.message(f"sensors/s{i}/features", b"\x80", 3 + i)
    st = rec.status()
    rec.close()
    assert st["undecodable"] == 1 + recorder.MAX_CHANNELS - 1
    assert st["too_large"] == 1
    assert st["too_many_keys"] == 51
    c = mcapfile.read(tmp_path / "h.mcap")
    assert len(c.topics()) <= recorder.MAX_CHANNELS
    assert c.topics()["robot/command"] == 1 and "view/robot/command" not in c.topics()


def _synthetic(tmp_path, steps=120, seed=0):
    """A recording of a two-coordinate robot with a linear map y = A x + noise, with the
    estimator's sampled state and a sampled truth: what the recorder writes."""
    rng = np.random.default_rng(seed)
    A = np.array([[-300.0, 20.0], [15.0, 250.0]])  # pixels per radian
    rec = recorder.open_recording(
        tmp_path / "s.mcap", {"robot": "r", "scene": "planar"}, mcapfile.Rotation()
    )
    ns = 0
    rec.alive("tracker", True, ns)
    rec.reply(
        "sensors/tracker/info",
        messages.reply_payload({"kind": "tracker", "features": ["u1", "v1"]}, None),
        ns + 1,
    )
    x = np.array([0.3, 0.6])
    inputs = []
    for k in range(steps):
        ns += 50_000_000
        x = x + rng.normal(0, 0.01, 2)
        rec.message("robot/state", _state(k, x), ns)
        y = A @ x + rng.normal(0, 0.3, 2)
        rec.message("sensors/tracker/features", _features(k, y, names=("u1", "v1")), ns + 10)
        inputs.append((ns, x, y))
        if k % 10 == 0:
            rec.reply(
                "sim/jacobian",
                messages.reply_payload(
                    {
                        "jacobian": A.tolist(),
                        "features": ["u1", "v1"],
                        "names": ["q1", "q2"],
                        "t": 0.05 * k,
                    },
                    None,
                ),
                ns + 20,
            )
    rec.close()
    return tmp_path / "s.mcap", A


def _by_hand(c, method="kalman"):
    """The recording's inputs into a Fusion through Ingest, by hand: its (updates, t) →
    Â after each input, as the live service would have published them."""
    now = [0.0]
    f = Fusion("planar", method, clock=lambda: now[0])  # (announced_only: the default)
    ing = Ingest(f, Keys("r"))
    published = {}  # (updates, t) → (state seq, Â, the state seq of update's sample)
    for r in c.records:
        now[0] = r.log_ns / 1e9
        if r.topic == "robot/state":
            ing.state(r.data)
        elif r.topic == "sensors/tracker/features":
            ing.features("sensorimotor/r/sensors/tracker/features", r.data)
        elif r.topic == "alive/tracker":
            ing.alive("tracker", True)
        elif r.topic == "sensors/tracker/info":
            ing.info("tracker", r.data)
        else:
            continue
        if f.t is not None:
            published[(f.updates, f.t)] = (next(reversed(f.states)), f.jacobian(), f.sample_seq)
    return f, published


def test_replay_is_the_live_estimators_code_fed_what_the_recorder_heard(tmp_path):
    path, _ = _synthetic(tmp_path)
    c = mcapfile.read(path)
    live = replay.live_of(c)
    assert live.scene == "planar" and live.method is None and live.start_seq is None
    res = replay.replay_method(c, live, "kalman", keep_jacobians=True)
    f, _ = _by_hand(c)
    assert res.updates == f.updates > 100
    assert np.array_equal(res.jacobians[-1][2], f.jacobian())
    assert res.statuses["updated"] == f.updates
    assert len(res.errors) == 12 and res.errors[-1][1] < res.errors[0][1] / 2
    with pytest.raises(ValueError, match="method: expected one of"):
        replay.replay_method(c, live, "newton")


def _with_live(c, path, published, altered=None, token_after=None, events=(), lost=None):
    """Recording ``c`` again at ``path``, with the live estimator's sampled state (its
    settings and ``events``) and its ``published`` Jacobians (the one at index
    ``altered`` off by 1e-6); the tracker's token heard after its ``token_after``-th
    features message instead of first (None: where it was); its ``lost``-th features
    message not heard (None: every one)."""
    rec = recorder.open_recording(path, {"robot": "r", "scene": "planar"}, mcapfile.Rotation())
    features = 0
    for r in c.records:
        if r.topic == "alive/tracker":
            if token_after is None:
                rec.alive("tracker", True, r.log_ns)
        elif r.topic in ("sim/jacobian", "sensors/tracker/info"):
            rec.reply(r.topic, r.data, r.log_ns)
        elif not r.topic.startswith("view/"):
            features += r.topic == "sensors/tracker/features"
            if r.topic == "sensors/tracker/features" and features == lost:
                continue
            rec.message(r.topic, r.data, r.log_ns)
            if token_after is not None and features == token_after:
                rec.alive("tracker", True, r.log_ns + 1)
                token_after = None
    state = {
        "scene": "planar",
        "settings": {"method": "kalman", "announced_only": True},
        "events": list(events),
    }
    rec.reply("estimator/state", messages.reply_payload(state, None), 5)
    end = c.records[-1].log_ns
    ordered = sorted(published.items(), key=lambda kv: kv[0][1])
    for i, ((updates, t), (seq, J, sample)) in enumerate(ordered):
        J = J + (1e-6 if i == altered else 0.0)
        payload = messages.encode(
            "jacobian",
            t=t,
            seq=i + 1,
            source="estimator",
            method="kalman",
            features=["u1", "v1"],
            names=["q1", "q2"],
            jacobian=J,
            updates=updates,
            state_seq=seq,
            sample_seq=sample,
        )
        rec.message("estimator/jacobian", payload, end + i)
    rec.close()
    return mcapfile.read(path)


def test_replay_compares_with_the_published_jacobians_and_finds_a_difference(tmp_path):
    """Published Jacobians that are what the live code made match the replay to 0; one
    altered by 1e-6 is found, by exactly that much."""
    path, _ = _synthetic(tmp_path)
    c = mcapfile.read(path)
    _, published = _by_hand(c)
    for altered in (None, 40):
        c2 = _with_live(c, tmp_path / f"l{altered}.mcap", published, altered)
        live = replay.live_of(c2)
        assert live.method == "kalman" and live.start_seq == 0 and live.first_updates == 0
        out = replay.replay_method(c2, live, "kalman")
        assert out.live_compared == len(published) > 200, out.live_note
        if altered:
            assert out.live_match == pytest.approx(1e-6, rel=1e-6)
        else:
            assert out.live_match == 0.0


def test_a_token_the_recorder_heard_late_still_replays_to_the_live_estimator(tmp_path):
    """The live estimator had the tracker's token and info before its first features;
    the recorder heard the token only after its fifth (liveliness and samples are two
    subscriptions, in no common order).  The info event says the live estimator had
    it, so it was alive: the replay takes all five, as it did, and matches it to 0
    (it once refused them as unannounced, and every update after was shifted)."""
    path, _ = _synthetic(tmp_path)
    c = mcapfile.read(path)
    _, published = _by_hand(c)
    informed = {"event": "sensor-informed", "sensor": "tracker", "t": None}
    events = [{**informed, "why": "info answered", "messages": 0, "after_seq": None}]
    c2 = _with_live(c, tmp_path / "late.mcap", published, token_after=5, events=events)
    live = replay.live_of(c2)
    assert live.informed == {"tracker": [-1]}
    out = replay.replay_method(c2, live, "kalman")
    assert out.statuses.get("unannounced", 0) == 0, out.statuses
    assert out.live_compared == len(published) > 200, out.live_note
    assert out.live_match == 0.0


def test_a_message_the_recorder_lost_ends_the_comparison_where_the_inputs_part(tmp_path):
    """The recorder missed the tracker's 50th features message (a congested link, a
    full queue) that the live estimator had.  Its Jacobians match the replay's to 0 up
    to the update that used it; there the replay says where, and of which states the two
    samples were, and compares no further (it once reported a mismatch of 6.05 with no
    reason given)."""
    path, _ = _synthetic(tmp_path)
    c = mcapfile.read(path)
    _, published = _by_hand(c)
    c2 = _with_live(c, tmp_path / "lost.mcap", published, lost=50)
    out = replay.replay_method(c2, replay.live_of(c2), "kalman")
    # (the first message is recorded, the next ones update: the 50th, of state 49, makes
    # update 49 live; in the replay, update 49 is the 51st's, of state 50)
    assert out.live_inputs_parted == {"updates": 49, "live": 49, "replay": 50}, out.live_note
    assert "compared before update 49" in out.live_note
    before = [k for k in published if k[0] < 49]
    assert out.live_compared == len(before) > 90 and out.live_match == 0.0
    # nothing lost: nothing parts
    c3 = _with_live(c, tmp_path / "all.mcap", published)
    assert replay.replay_method(c3, replay.live_of(c3), "kalman").live_inputs_parted is None


def test_a_recording_that_names_no_scene_is_refused_not_read_as_the_beam(tmp_path):
    """With no scene in its metadata and no sampled estimator/state, a replay cannot
    know which scene's feature sets to build: it says so, naming ``scene`` (it once
    took such a recording for the beam's)."""
    path = tmp_path / "noscene.mcap"
    rec = recorder.open_recording(path, {"robot": "r"}, mcapfile.Rotation())
    rec.message("robot/state", _state(0, [0.3, 0.6]), 1)
    rec.close()
    with pytest.raises(ValueError, match="^scene: the recording names none"):
        replay.live_of(mcapfile.read(path))
    # a sampled estimator/state names it
    rec = recorder.open_recording(tmp_path / "named.mcap", {"robot": "r"}, mcapfile.Rotation())
    rec.reply("estimator/state", messages.reply_payload({"scene": "planar"}, None), 1)
    rec.close()
    assert replay.live_of(mcapfile.read(tmp_path / "named.mcap")).scene == "planar"


def test_a_recording_never_writes_over_a_file(tmp_path):
    """A recorder restarted with the same path (``up --record``'s, after a crash) goes on
    in the next free part; the first file is left as it was."""
    path = tmp_path / "run.mcap"
    first = _sink(path)
    first.write("robot/state", _state(0, [0, 0]), mcapfile.MSGPACK, 0)
    first.close()
    before = path.read_bytes()
    (tmp_path / "run_0001.mcap").write_bytes(b"someone else's")
    again = _sink(path)
    again.write("robot/state", _state(1, [0, 0]), mcapfile.MSGPACK, 1)
    again.close()
    assert path.read_bytes() == before
    assert (tmp_path / "run_0001.mcap").read_bytes() == b"someone else's"
    assert again.files == [str(tmp_path / "run_0002.mcap")]
    assert [r.log_ns for r in mcapfile.read(tmp_path / "run_0002.mcap").records] == [1]
