"""What the recorder does with each thing it hears, without Zenoh: the raw payload on
its key's channel, the JSON view beside it (:mod:`.views`), bounds on what a hostile
client can make it write.  The recorder service (services/recorder) and
``sensorimotor record`` are shells around :class:`Recording`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from sensorimotor.messages import INPUT_ERRORS, MAX_PAYLOAD, decode, decode_any
from sensorimotor.recording import mcapfile, views

#: Channels one recording opens at most: a client inventing keys (a new sensor id per
#: message) cannot grow the file's channel table, or the recorder, without bound.
MAX_CHANNELS = 256
#: Replies the recorder (and the live view) sample by query, and the view each feeds.
SAMPLED = ("sim/jacobian", "controller/state", "estimator/state")


def sampled_every(s) -> dict[str, float]:
    """The periods of the sampled replies, from settings with ``truth_every``,
    ``controller_every`` and ``estimator_every`` (the recorder's, the live view's)."""
    return {
        "sim/jacobian": s.truth_every,
        "controller/state": s.controller_every,
        "estimator/state": s.estimator_every,
    }


class Sampler:
    """When each sampled reply is due: ``every`` maps a key of :data:`SAMPLED` to its
    period in s (0: never).  :meth:`due` returns the keys to ask now."""

    def __init__(self, every: dict[str, float], clock=None):
        import time

        self.every = {k: float(v) for k, v in every.items() if v}
        self.clock = clock or time.monotonic
        self.restart()

    def restart(self) -> None:
        """Everything due at once (a recording that starts asks for each straight away)."""
        self._next = dict.fromkeys(self.every, float("-inf"))

    def due(self) -> list[str]:
        now, out = self.clock(), []
        for key, period in self.every.items():
            if now >= self._next[key]:
                self._next[key] = now + period
                out.append(key)
        return out


class Recording:
    """One recording in progress: :meth:`message`, :meth:`reply` and :meth:`alive` write
    what the bus carried; :meth:`status` says how much, and what was refused."""

    def __init__(self, sink: mcapfile.McapSink):
        self.sink = sink
        self.views = views.Views()
        self.counts = {
            "messages": 0,  # raw messages written (puts, replies, liveliness)
            "views": 0,  # JSON views written
            "undecodable": 0,  # raw written, but not a valid message of its key: no view
            "too_large": 0,  # not written: over MAX_PAYLOAD
            "too_many_keys": 0,  # not written: a key beyond MAX_CHANNELS
        }
        self._topics: set[str] = set()

    def _admit(self, topic: str, payload: bytes) -> bool:
        if len(payload) > MAX_PAYLOAD:
            self.counts["too_large"] += 1
            return False
        if topic not in self._topics:
            if len(self._topics) >= MAX_CHANNELS:
                self.counts["too_many_keys"] += 1
                return False
            self._topics.add(topic)
        return True

    def _raw(self, topic: str, payload: bytes, encoding: str, log_ns: int, publish_ns=None):
        self.sink.write(topic, payload, encoding, log_ns, publish_ns)
        self.counts["messages"] += 1

    def _views(self, pairs: list[tuple[str, dict]], log_ns: int) -> None:
        for topic, body in pairs:
            if topic not in self._topics:
                self._topics.add(topic)  # (a bounded set: one per raw topic, and events)
            data = json.dumps(body, allow_nan=False).encode()
            self.sink.write(topic, data, mcapfile.JSON, log_ns, _ns(body.get("t"), log_ns))
            self.counts["views"] += 1

    def message(self, topic: str, payload: bytes, log_ns: int) -> None:
        """A put on ``topic`` (relative to the robot's prefix), received at ``log_ns``."""
        if not self._admit(topic, payload):
            return
        kind = views.message_kind(topic)
        msg = None
        if kind in views.VIEWED:
            try:
                msg = decode(kind, payload)
            except INPUT_ERRORS:
                self.counts["undecodable"] += 1
        self._raw(
            topic, payload, mcapfile.MSGPACK, log_ns, None if msg is None else _ns(msg.t, log_ns)
        )
        if msg is not None:
            self._views(self.views.of_message(topic, msg), log_ns)

    def reply(self, topic: str, payload: bytes, log_ns: int) -> None:
        """A sampled query's reply (``sim/jacobian``, ``sensors/<id>/info``...)."""
        if not self._admit(topic, payload):
            return
        self._raw(topic, payload, mcapfile.MSGPACK, log_ns)
        body = decode_any(payload)
        self._views(self.views.of_reply(topic, body), log_ns)

    def alive(self, name: str, alive: bool, log_ns: int) -> None:
        """A liveliness change of ``alive/<name>``: JSON ``{"alive": ...}``, and an event."""
        topic = f"alive/{name}"
        body = json.dumps({"alive": bool(alive)}).encode()
        if not self._admit(topic, body):
            return
        self._raw(topic, body, mcapfile.JSON, log_ns)
        event = views.Views.event(name, "alive" if alive else "gone", "liveliness", self.views.t)
        self._views([event], log_ns)

    def status(self) -> dict[str, Any]:
        return {
            "path": self.sink.current,
            "files": list(self.sink.files),
            "bytes": self.sink.size(),
            "channels": len(self._topics),
            **self.counts,
        }

    def close(self) -> None:
        self.sink.close()


def _ns(t, default: int) -> int:
    try:
        t = float(t)
    except (TypeError, ValueError):
        return default
    return int(t * 1e9) if 0 <= t < 1e9 else default


def open_recording(
    path: str | Path,
    metadata: dict[str, str],
    rotation: mcapfile.Rotation,
    flush_every: float = 1.0,
) -> Recording:
    """A new recording at ``path`` (its folder made), views' schemas on its channels."""
    sink = mcapfile.McapSink(
        path, metadata, views.schema_of, rotation=rotation, flush_every=flush_every
    )
    return Recording(sink)
