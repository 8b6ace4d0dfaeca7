"""The recorder service on a real stack: it records every key, is driven through
``recorder/control`` (and refuses what it must), rotates, survives a SIGKILL with a
readable file; the recording replays through the live estimator's code to the live
estimator's own Jacobians, and draws its report."""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys

import pytest

from sensorimotor.recording import mcapfile, replay
from tests.integration.conftest import ROOT, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def control(procs, **body):
    return procs.query("recorder/control?format=json", json.dumps(body))


def updates(procs) -> int:
    ok, st = procs.query("estimator/state?format=json")
    return st["updates"] if ok else 0


def cli(procs, *args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _gaps(contents, topic):
    """(seq before, seq after) of each jump of more than one in a topic's state seqs."""
    from sensorimotor.recording.replay import _features_seq, _state_seq

    of = _state_seq if topic == "robot/state" else _features_seq
    seqs = [of(r.data) for r in contents.records if r.topic == topic]
    return [(a, b) for a, b in itertools.pairwise(seqs) if b > a + 1][:20]


@pytest.mark.slow("minutes")  # (run first: a long test taken last is a tail)
def test_a_recorded_run_replays_to_the_live_estimators_jacobians(procs, tmp_path):
    first = tmp_path / "run.mcap"
    procs.start("recorder", "--scene", "planar", "--folder", str(tmp_path), "--path", str(first))
    procs.connect()
    procs.wait_alive("recorder")
    procs.start("sim", "--scene", "planar", "--mode", "lockstep")
    for name in ("tracker", "estimator", "controller"):
        procs.start(name, "--scene", "planar")
    procs.wait_alive("sim", "tracker", "estimator", "controller", timeout=60)
    wait_for(lambda: updates(procs) >= 150, 90, "150 estimator updates")

    ok, st = control(procs, op="status")
    assert ok and st["recording"] and st["path"] == str(first) and st["messages"] > 500, st
    # refused, each naming what is wrong, and the recording goes on
    for body, words in (
        ({"op": "start"}, "start: already recording"),
        ({"op": "rewind"}, "op"),
        ({"op": "stop", "now": True}, "now"),
    ):
        ok, reply = control(procs, **body)
        assert not ok and words in reply["error"], (body, reply)
    # from the host, beside the service: its own file, everything of the robot in it
    host = tmp_path / "host.mcap"
    bus = ["--robot", procs.robot, "--router", procs.endpoint]
    out = cli(None, "record", str(host), "--duration", "3", *bus)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["files"] == [str(host)]
    channels = mcapfile.info(host)["channels"]
    assert channels["robot/state"] > 10 and channels["view/estimator/jacobian"] > 10, channels
    out = cli(None, "record", str(host), "--duration", "1", *bus)
    assert out.returncode == 2 and "exists" in out.stderr  # never over a file
    ok, reply = control(procs, op="split")
    assert ok and reply["path"] == str(tmp_path / "run_0001.mcap"), reply
    n = updates(procs)
    wait_for(lambda: updates(procs) >= n + 100, 60, "100 more updates")
    ok, stopped = control(procs, op="stop")
    assert ok and stopped["files"] == [str(first), str(tmp_path / "run_0001.mcap")], stopped
    # (what the live estimator counted so far, for a replay that does not match)
    ok, est = procs.query("estimator/state?format=json")
    counted = {k: est.get(k) for k in ("sensors", "updates", "waiting", "overruns", "events")}
    ok, rec = control(procs, op="status")
    counted["recorder_overruns"] = rec.get("overruns")

    # a name outside the folder is refused; a recorder killed mid-run leaves a file
    # that reads to its last complete chunk
    ok, reply = control(procs, op="start", name="../escape")
    assert not ok and reply["error"].startswith("name:"), reply
    ok, reply = control(procs, op="start", name="killed")
    assert ok and reply["path"] == str(tmp_path / "killed.mcap"), reply
    # (chunks close at least every second: wait for a few on disk)
    wait_for(lambda: control(procs, op="status")[1]["bytes"] > 30_000, 60, "chunks on disk")
    procs.procs["recorder"].send_signal(signal.SIGKILL)
    procs.procs["recorder"].wait(10)
    torn = mcapfile.read(tmp_path / "killed.mcap")
    assert torn.truncated is not None
    states = [r for r in torn.records if r.topic == "robot/state"]
    assert len(states) >= 30, torn.topics()
    from sensorimotor.messages import decode

    seqs = [decode("robot_state", r.data).seq for r in states]
    assert seqs == sorted(seqs)
    # What follows reads the files alone: the lockstep stack, left running, took a core
    # from the replays and the report (and from the tests beside this one).
    procs.stop_services()

    # what it holds: every stream, its views, the sampled truth and states
    info = mcapfile.info(first)
    assert info["truncated"] is None and info["metadata"]["scene"] == "planar"
    for topic in (
        "robot/state",
        "world/state",
        "robot/command",
        "sensors/tracker/features",
        "sensors/tracker/info",
        "estimator/jacobian",
        "sim/jacobian",
        "controller/state",
        "estimator/state",
        "alive/tracker",
        "view/robot/state",
        "view/sensors/tracker/features",
        "view/estimator/jacobian",
        "view/controller/state",
        "view/events",
    ):
        assert info["channels"].get(topic, 0) > 0, (topic, info["channels"])

    # the replay with the live method and settings is the live estimator, to 1e-9
    contents = mcapfile.read_all(mcapfile.parts_of(first))
    live = replay.live_of(contents)
    assert live.method == "kalman" and live.first_updates == 0
    res = replay.replay_method(contents, live, "kalman")

    def why() -> str:  # (made only for a failure's message, which pytest evaluates then)
        return json.dumps(  # (a string: pytest shortens a dict to a line)
            {
                "recording": str(first),
                "replay": res.summary(),
                "replayed": {k: s.counts for k, s in res.fusion.sensors.items()},
                "replayed_events": list(res.fusion.events)[-20:],
                "state_gaps": _gaps(contents, "robot/state"),
                "features_gaps": _gaps(contents, "sensors/tracker/features"),
                "live": counted,
            },
            default=str,
        )

    # (where a message one of the two did not have parts their inputs, the replay says
    # so and compares up to there: under load, a congested link or a full queue may
    # lose one; a mismatch with no such reason is a replay that is not the estimator)
    parted = res.live_inputs_parted
    assert res.live_compared >= (200 if parted is None else 20), why()
    assert res.live_match is not None and res.live_match <= replay.LIVE_TOLERANCE, why()
    assert res.updates >= 250 and res.errors

    out = cli(None, "replay", str(first), "--method", "kalman,broyden", "--json")
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    assert [r["method"] for r in table["results"]] == ["kalman", "broyden"]
    assert table["results"][0]["live_match"] <= replay.LIVE_TOLERANCE
    assert table["results"][0]["live_inputs_parted"] == parted
    out = cli(None, "report", str(first), "-o", str(tmp_path / "report"))
    assert out.returncode == 0, out.stderr
    for name in ("index.html", "error.png", "action.png", "jacobian.png", "nis.png"):
        assert (tmp_path / "report" / name).stat().st_size > 1000, name
    out = cli(None, "info", str(first))
    assert out.returncode == 0 and "sensors/tracker/features" in out.stdout, out.stderr
