"""A recording fed back into the estimators, offline (``sensorimotor replay``).

Each method gets its own :class:`~sensorimotor.logic.fusion.Fusion`, fed by the same
:class:`~sensorimotor.logic.ingest.Ingest` that the live estimator service runs: the
robot states, features, liveliness and sensor announcements, in the order the recorder
received them, with Fusion's clock at each message's receive time.  So a replay with the
live estimator's own method and settings (``estimator/state``'s ``settings``, sampled
into the recording) reproduces its published Jacobians; :func:`replay` measures how
closely (``live_match``), against each ``estimator/jacobian`` of the same update count.

What it cannot know: requests made by query while recording (``estimator/control``'s
reset, switch, load) are not on the bus; the comparison stops at the first published
Jacobian of another method or an update count that went back, and says so.  With
several sensors, their messages' interleaving is the recorder's, which may differ from
the estimator's by a message (the order of samples of one key is Zenoh's, the same for
every subscriber).  A message one of the two did not have (a congested link, a full
queue), or had in another order (after a stall, the live estimator refused as ``old``
or ``ahead`` features whose states reached it late), parts their inputs: each Jacobian
names the state of its latest update's sample (``sample_seq``), and the comparison
stops before the first update whose samples differ, and says where
(``live_inputs_parted``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from sensorimotor import arrays, estimation
from sensorimotor.keys import Keys
from sensorimotor.logic.fusion import Fusion, Pairing
from sensorimotor.logic.ingest import Ingest
from sensorimotor.messages import INPUT_ERRORS, decode, decode_any
from sensorimotor.recording import mcapfile
from sensorimotor.recording.views import jacobian_error

#: A replay of the live method "is" the live estimator to this (max |ΔÂ|, feature units):
#: the same inputs in the same order give the same floating-point operations.
LIVE_TOLERANCE = 1e-9


@dataclass
class Live:
    """What the recording says of the live estimator."""

    scene: str
    robot: str
    method: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    first_updates: int | None = None  # its update count in the first Jacobian recorded
    #: seq of the first robot state it had: the replay starts there, not on what the
    #: recorder heard before the estimator ran (None: from the start)
    start_seq: int | None = None
    #: sensor → the state_seq of its last message before the live estimator had its info
    #: (-1: none), from its "sensor-informed" events, in order; None: the recording has none
    informed: dict[str, list[int]] | None = None
    #: sensor → the state_seq of its first message the live estimator had (its features
    #: subscription starts after its robot states': the replay starts each there)
    first_seq: dict[str, int] = field(default_factory=dict)


def live_of(contents: mcapfile.Contents) -> Live:
    """The scene, robot, and the live estimator's settings of a recording; ValueError
    naming ``scene`` when it says of no scene."""
    meta = contents.metadata
    live = Live(scene=meta.get("scene", ""), robot=meta.get("robot", "robot"))
    for r in contents.records:
        if r.topic == "estimator/state" and not live.settings:
            body = decode_any(r.data)
            if not isinstance(body, dict):
                continue
            if isinstance(body.get("scene"), str) and (body["scene"] or not live.scene):
                live.scene = body["scene"]
            if isinstance(body.get("settings"), dict):
                live.settings = body["settings"]
        elif r.topic == "estimator/jacobian" and live.start_seq is None:
            try:
                msg = decode("jacobian", r.data)
            except INPUT_ERRORS:
                continue
            if live.first_updates is None:
                live.method, live.first_updates = msg["method"], msg["updates"]
            live.start_seq = msg["state_seq"]  # (None: published before any state)
        if live.settings and live.start_seq is not None:
            break
    live.method = live.settings.get("method", live.method)
    if not isinstance(live.scene, str) or not live.scene:
        raise ValueError(
            "scene: the recording names none (neither its metadata nor a sampled "
            "estimator/state says which scene it is of)"
        )
    seen, informed = set(), {}
    for r in contents.records:
        if r.topic != "estimator/state":
            continue
        body = decode_any(r.data)
        if isinstance(body, dict) and isinstance(body.get("sensors"), dict):
            for sid, tr in body["sensors"].items():
                first = tr.get("first_seq") if isinstance(tr, dict) else None
                if isinstance(first, int) and sid not in live.first_seq:
                    live.first_seq[sid] = first
        for ev in body.get("events") or [] if isinstance(body, dict) else []:
            if not isinstance(ev, dict) or ev.get("event") != "sensor-informed":
                continue
            after = ev.get("after_seq")
            after = -1 if after is None else after
            key = (ev.get("sensor"), ev.get("t"), ev.get("messages"), after)
            if key not in seen and isinstance(after, int):
                seen.add(key)
                informed.setdefault(str(ev["sensor"]), []).append(after)
    live.informed = informed or None
    return live


@dataclass
class Result:
    """One method's replay."""

    method: str
    statuses: dict[str, int] = field(default_factory=dict)  # what each sample did
    updates: int = 0
    errors: list[tuple[float, float]] = field(default_factory=list)  # (t, ‖Â−A‖/‖A‖)
    nis: list[tuple[float, float]] = field(default_factory=list)  # (t, NIS)
    jacobians: list[tuple[float, int, np.ndarray]] = field(default_factory=list)  # (t, updates, Â)
    live_match: float | None = None  # max |Â_replay − Â_live| over the compared
    live_compared: int = 0
    live_note: str | None = None
    #: the first compared Jacobian further than LIVE_TOLERANCE from the live one: its
    #: update count, sim time and max |difference| (None: none was)
    live_parted: dict[str, float] | None = None
    #: the first update whose sample (its state_seq) the live estimator and the replay
    #: did not share: {"updates", "live", "replay"} (None: they shared every one, or the
    #: recording does not say)
    live_inputs_parted: dict[str, Any] | None = None
    seconds: float = 0.0  # wall time of this replay
    rejected: int = 0
    fusion: Any = None  # the replayed estimator, as the recording left it

    def summary(self) -> dict[str, Any]:
        e = np.array([v for _, v in self.errors]) if self.errors else np.array([np.nan])
        half = e[len(e) // 2 :]
        n = np.array([v for _, v in self.nis]) if self.nis else np.array([np.nan])
        return {
            "method": self.method,
            "updates": self.updates,
            "statuses": dict(self.statuses),
            "error_median": float(np.nanmedian(e)) if self.errors else None,
            "error_second_half": float(np.nanmedian(half)) if self.errors else None,
            "error_final": float(e[-1]) if self.errors else None,
            "nis_median": float(np.nanmedian(n)) if self.nis else None,
            "live_match": self.live_match,
            "live_compared": self.live_compared,
            "live_note": self.live_note,
            "live_parted": self.live_parted,
            "live_inputs_parted": self.live_inputs_parted,
            "seconds": self.seconds,
            "rejected": self.rejected,
        }


def _fusion(live: Live, method: str, params: dict[str, Any] | None, clock) -> Fusion:
    s = live.settings
    same = method == live.method
    return Fusion(
        live.scene,
        method,
        dict(s.get("params") or {}) if same and params is None else (params or {}),
        s.get("A0"),
        Pairing.of(s),  # (what the recording says, the defaults for what it does not)
        clock=clock,
    )


def _is_features(topic: str) -> bool:
    return topic.startswith("sensors/") and topic.endswith("/features")


def _features_seq(data: bytes) -> int:
    try:
        return decode("features", data)["state_seq"]
    except INPUT_ERRORS:
        return -1


def _state_seq(data: bytes) -> int:
    try:
        return decode("robot_state", data).seq
    except INPUT_ERRORS:
        return -1


def replay_method(
    contents: mcapfile.Contents,
    live: Live,
    method: str,
    params: dict[str, Any] | None = None,
    keep_jacobians: bool = False,
) -> Result:
    """Replay the recording into one method (``params``: its parameters; None: the live
    estimator's when it is the live method, else the defaults)."""
    if method not in estimation.METHODS:
        raise ValueError(f"method: expected one of {', '.join(estimation.METHODS)}, got {method!r}")
    now = [0.0]
    fusion = _fusion(live, method, params, lambda: now[0])
    keys = Keys(live.robot)
    ingest = Ingest(
        fusion,
        keys,
        live.settings.get("motion", "command"),
        sensors=live.settings.get("sensors"),  # (none recorded: any sensor)
    )
    res = Result(method)
    mine: dict[tuple[int, float], np.ndarray] = {}  # (updates, t) → Â, replayed
    published: list[tuple[tuple[int, float], np.ndarray]] = []  # ... as the live one had it
    samples: dict[int, int | None] = {}  # update count → the state_seq of its sample, replayed
    live_samples: dict[int, int] = {}  # ... as the live estimator published it
    compare = method == live.method and live.first_updates in (0, None)
    if method == live.method and not compare:
        res.live_note = (
            f"the live estimator had {live.first_updates} updates when the recording began "
            "(a snapshot, or an earlier run): a replay from A0 is not comparable"
        )
    last_updates = -1
    wall = time.perf_counter()

    def tally(outs) -> None:
        for o in outs:
            if not o:
                continue
            res.statuses[o["status"]] = res.statuses.get(o["status"], 0) + 1
            if o.get("nis") is not None:
                res.nis.append((o.get("t") or fusion.t or 0.0, float(o["nis"])))

    started = live.start_seq is None
    first = {f"sensors/{k}/features": v for k, v in live.first_seq.items()}
    pending = None if live.informed is None else {k: list(v) for k, v in live.informed.items()}
    infos: dict[str, bytes] = {}  # each sensor's latest announcement
    for r in contents.records:  # (the recorder may hear one after the estimator did)
        if r.topic.startswith("sensors/") and r.topic.endswith("/info"):
            infos.setdefault(r.topic.split("/")[1], r.data)

    def announce(sensor: str, state_seq: int | None = None) -> None:
        """The announcement as the live estimator had it: before the sensor's first
        message after the one its "sensor-informed" event names (``state_seq``: the
        message about to be fed; None: an info just read, for the last one fed)."""
        if pending is None or not pending.get(sensor) or sensor not in infos:
            return
        if state_seq is None:
            tr = fusion.sensors.get(sensor)
            last = tr.last_received if tr is not None else None
            due = (-1 if last is None else last) >= pending[sensor][0]
        else:
            due = state_seq > pending[sensor][0]
        if due:
            pending[sensor].pop(0)
            # the live estimator asks for an info only once it has the sensor's token:
            # it was alive then, even where the recorder heard the token after this
            # message (liveliness and samples are two subscriptions, in no common order;
            # one message taken live and refused here as unannounced shifted every
            # update after it)
            tr = ingest.fusion.sensors.get(sensor)
            if tr is None or not tr.alive:
                ingest.alive(sensor, True)
            ingest.info(sensor, infos[sensor])

    for r in contents.records:
        now[0] = r.log_ns / 1e9
        topic = r.topic
        if not started and topic in ("robot/state", "estimator/jacobian"):
            # before the live estimator's first robot state: it was not there to see them
            if topic != "robot/state" or _state_seq(r.data) < live.start_seq:
                continue
            started = True
        if _is_features(topic) and (not started or topic in first):
            # before the first features of this sensor that the live estimator had
            if not started or _features_seq(r.data) < first[topic]:
                continue
            del first[topic]
        try:
            if topic == "robot/state":
                outs, _ = ingest.state(r.data)
                tally(outs)
            elif _is_features(topic):
                sensor = topic.split("/")[1]
                if pending is not None and pending.get(sensor):
                    announce(sensor, _features_seq(r.data))
                tally([ingest.features(f"{keys.prefix}/{topic}", r.data)])
            elif topic.startswith("sensors/") and topic.endswith("/info"):
                sensor = topic.split("/")[1]
                infos[sensor] = r.data
                if pending is None:
                    ingest.info(sensor, r.data)  # (no events recorded: as it arrived)
                else:
                    announce(sensor)
            elif topic.startswith("alive/"):
                body = decode_any(r.data)
                ingest.alive(
                    topic.split("/", 1)[1], bool(isinstance(body, dict) and body.get("alive"))
                )
            elif topic == "sim/jacobian":
                body = decode_any(r.data)
                err = jacobian_error(
                    fusion.features,
                    fusion.task,
                    fusion.jacobian(),
                    list(body["features"]),
                    list(body["names"]),
                    body["jacobian"],
                )
                if err is not None:
                    res.errors.append((float(body["t"]), err))
                continue
            elif topic == "estimator/jacobian" and compare:
                # (the estimator's own output, read, not validated as an input: a third
                # of the replay's time went to validating these)
                body = msgpack.unpackb(r.data)
                theirs, updates, t = body["method"], int(body["updates"]), float(body["t"])
                if theirs != live.method or updates < last_updates:
                    compare = False
                    res.live_note = (
                        f"compared up to t = {t:.2f} s: the live estimator was then "
                        f"{'switched' if theirs != live.method else 'reset'} by a request"
                    )
                    continue
                last_updates = updates
                published.append(((updates, t), arrays.decode("jacobian", body["jacobian"])))
                if isinstance(body.get("sample_seq"), int):
                    live_samples.setdefault(updates, body["sample_seq"])
                continue
            else:
                continue
        except INPUT_ERRORS:
            res.rejected += 1  # what the live estimator rejected too, and counted
            continue
        except (KeyError, TypeError):
            res.rejected += 1  # a sampled reply of another shape
            continue
        # Â at each (update count, sim time of the newest state): what the live estimator
        # published with that count and time (a distributed Â moves with x between updates)
        J = fusion.jacobian()
        if keep_jacobians and fusion.updates != res.updates:
            res.jacobians.append((fusion.t or 0.0, fusion.updates, J))
        res.updates = fusion.updates
        if compare:
            mine[(fusion.updates, fusion.t or 0.0)] = J
            samples.setdefault(fusion.updates, fusion.sample_seq)
    res.updates = fusion.updates
    # Where the inputs parted: the first update whose sample was another state's in the
    # replay than live (a message lost to one of the two, or taken in another order).
    # From there on no replay is the live estimator: the comparison stops before it.
    parted = next(
        (u for u in sorted(live_samples) if u in samples and samples[u] != live_samples[u]),
        None,
    )
    if parted is not None:
        published = [(k, A) for k, A in published if k[0] < parted]
        note = (
            f"compared before update {parted}: its sample was of state {live_samples[parted]} "
            f"live, {samples[parted]} in the replay (a message one of the two did not have, "
            "or had in another order)"
        )
        res.live_note = f"{res.live_note}; {note}" if res.live_note else note
        res.live_inputs_parted = {
            "updates": parted,
            "live": live_samples[parted],
            "replay": samples[parted],
        }
    compared = [
        (k, float(np.max(np.abs(mine[k] - A))))
        for k, A in published
        if k in mine and mine[k].shape == A.shape
    ]
    diffs = [d for _, d in compared]
    if diffs:
        res.live_match, res.live_compared = max(diffs), len(diffs)
        # where the two first parted on the same inputs: a replay that is not the
        # estimator (parted inputs are found above, and not compared)
        off = next(((k, d) for k, d in compared if d > LIVE_TOLERANCE), None)
        if off is not None:
            res.live_parted = {"updates": off[0][0], "t": off[0][1], "by": off[1]}
        if len(diffs) < len(published):
            missing = (
                f"{len(published) - len(diffs)} of {len(published)} published Jacobians "
                "have no replayed state of the same update count and time"
            )
            res.live_note = f"{res.live_note}; {missing}" if res.live_note else missing
    res.seconds = time.perf_counter() - wall
    res.fusion = fusion
    return res
