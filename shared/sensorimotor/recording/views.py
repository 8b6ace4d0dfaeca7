"""JSON views of the main streams, for plotting tools (Foxglove) that do not read this
schema's msgpack: one flat-ish JSON object per message, vectors as maps of name → value
(so that a plot's path reads ``/view/robot/state.x.px``).  Pure: no Zenoh.

=================================  ===================================================
view topic                         from
=================================  ===================================================
view/sensors/<id>/features         features: y and σ by feature name, lost reason
view/robot/state                   robot state: x, x_target, clipping, hold
view/robot/command                 the controller's u, by task coordinate
view/estimator/jacobian            Â by "<feature>/<coordinate>", its error vs truth
view/sim/jacobian                  the true Jacobian (sampled), Â's error against it
view/controller/state              ‖y − y*‖, y − y* per feature, status (sampled)
view/events                        liveliness, estimator events, controller statuses
=================================  ===================================================
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from sensorimotor import messages

_NUM = {"type": ["number", "null"]}
_MAP = {"type": "object", "additionalProperties": _NUM}


def _schema(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {"t": {"type": "number", "description": "sim time, s"}, **props},
    }


#: The JSON Schema of each view (by the view's kind).
SCHEMAS: dict[str, dict[str, Any]] = {
    "features": _schema(
        "features view",
        {
            "sensor": {"type": "string"},
            "state_seq": {"type": "integer"},
            "y": _MAP,
            "sigma": _MAP,
            "lost": {"type": ["string", "null"]},
        },
    ),
    "robot_state": _schema(
        "robot state view",
        {
            "seq": {"type": "integer"},
            "x": _MAP,
            "x_target": _MAP,
            "clipped": {"type": "object", "additionalProperties": {"type": "boolean"}},
            "holding": {"type": "boolean"},
            "tracking_error": {"type": "number"},
        },
    ),
    "command": _schema("command view", {"seq": {"type": "integer"}, "u": _MAP}),
    "jacobian": _schema(
        "Jacobian view",
        {
            "method": {"type": "string"},
            "updates": {"type": "integer"},
            "A": _MAP,
            "error": {**_NUM, "description": "‖Â − A‖_F / ‖A‖_F against the latest truth"},
        },
    ),
    "truth": _schema(
        "true Jacobian view",
        {"A": _MAP, "estimate_error": {**_NUM, "description": "the latest Â's error"}},
    ),
    "controller": _schema(
        "controller view",
        {
            "status": {"type": "string"},
            "reason": {"type": ["string", "null"]},
            "error_norm": _NUM,
            "error": _MAP,
            "y": _MAP,
            "target": _MAP,
            "within_tolerance": {"type": ["boolean", "null"]},
        },
    ),
    "events": _schema(
        "events view",
        {
            "source": {"type": "string"},
            "event": {"type": "string"},
            "detail": {"type": "string"},
        },
    ),
}


def view_topic(topic: str) -> str:
    return f"view/{topic}"


def view_kind(topic: str) -> str | None:
    """The view kind of a view topic (``view/robot/state`` → robot_state)."""
    rest = topic.removeprefix("view/")
    if rest == topic:
        return None
    if rest.startswith("sensors/") and rest.endswith("/features"):
        return "features"
    return {
        "robot/state": "robot_state",
        "robot/command": "command",
        "estimator/jacobian": "jacobian",
        "sim/jacobian": "truth",
        "controller/state": "controller",
        "events": "events",
    }.get(rest)


#: The message kinds that have a view (the recorder decodes only these: a world state,
#: the largest message, has none).
VIEWED = frozenset({"features", "robot_state", "command", "jacobian"})


def message_kind(topic: str) -> str | None:
    """The message kind of a raw topic (the key relative to the robot's prefix)."""
    if topic.startswith("sensors/") and topic.endswith("/features") and topic.count("/") == 2:
        return "features"
    for kind, key in messages.KIND_KEYS.items():
        if key == topic:
            return kind
    return None


def schema_of(topic: str) -> tuple[str, str] | None:
    """(schema name, JSON text) of a topic's channel: the message kind's schema for a raw
    topic, the view's for a view topic, None otherwise."""
    import json

    kind = view_kind(topic)
    if kind is not None:
        return f"sensorimotor.view.{kind}", json.dumps(SCHEMAS[kind])
    kind = message_kind(topic)
    if kind is not None:
        return f"sensorimotor.{kind}", json.dumps(messages.json_schema(kind))
    key = _reply_key(topic)
    if key is not None:  # a sampled reply: its schema (sensorimotor.replies)
        from sensorimotor.replies import reply_schema

        return f"sensorimotor.reply.{key}", json.dumps(reply_schema(key))
    return None


def _reply_key(topic: str) -> str | None:
    """The :data:`sensorimotor.replies.REPLIES` key of a reply's topic (a sensor's info:
    ``sensors/<sensor>/info``), None for a topic that is no reply."""
    from sensorimotor.replies import REPLIES

    if topic in REPLIES:
        return topic
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "sensors":
        key = f"sensors/<sensor>/{parts[2]}"
        return key if key in REPLIES else None
    return None


def _named(names, values) -> dict[str, float | None]:
    if values is None:
        return {}
    return {str(n): _num(v) for n, v in zip(names, np.asarray(values).ravel(), strict=False)}


def _num(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def matrix(rows, cols, A) -> dict[str, float | None]:
    A = np.asarray(A, dtype=float)
    return {f"{r}/{c}": _num(A[i, j]) for i, r in enumerate(rows) for j, c in enumerate(cols)}


@functools.lru_cache(maxsize=64)
def _shared(est_rows: tuple, est_cols: tuple, true_rows: tuple, true_cols: tuple):
    """The index arrays of the rows and columns two Jacobians both name (None: none)."""
    rows = [r for r in est_rows if r in true_rows]
    cols = [c for c in est_cols if c in true_cols]
    if not rows or not cols:
        return None
    return (
        np.ix_([est_rows.index(r) for r in rows], [est_cols.index(c) for c in cols]),
        np.ix_([true_rows.index(r) for r in rows], [true_cols.index(c) for c in cols]),
    )


def jacobian_error(est_rows, est_cols, A_est, true_rows, true_cols, A_true) -> float | None:
    """‖Â − A‖_F / ‖A‖_F over the rows and columns both name; None if they share none."""
    shared = _shared(tuple(est_rows), tuple(est_cols), tuple(true_rows), tuple(true_cols))
    if shared is None:
        return None
    E = np.asarray(A_est, dtype=float)[shared[0]]
    T = np.asarray(A_true, dtype=float)[shared[1]]
    norm = float(np.linalg.norm(T))
    if not norm or not np.isfinite(E).all():
        return None
    return float(np.linalg.norm(E - T) / norm)


class Views:
    """Raw messages and sampled replies → (view topic, JSON object) to write beside them;
    keeps what the views need across streams (task names, the latest Â and truth, the
    events already told)."""

    def __init__(self):
        self.task: list[str] = []
        self.estimate: tuple[list[str], list[str], np.ndarray] | None = None
        self.truth: tuple[list[str], list[str], np.ndarray] | None = None
        self._events_seen: set[tuple] = set()
        self._status: str | None = None
        self.t = 0.0  # the latest robot state's sim time

    def _error(self) -> float | None:
        if self.estimate is None or self.truth is None:
            return None
        return jacobian_error(*self.estimate, *self.truth)

    def of_message(self, topic: str, msg: messages.Message) -> list[tuple[str, dict]]:
        f, t = msg.fields, msg.t
        if msg.kind == "features":
            return [
                (
                    view_topic(topic),
                    {
                        "t": t,
                        "sensor": f["sensor"],
                        "state_seq": f["state_seq"],
                        "y": _named(f["names"], f["y"]),
                        "sigma": _named(f["names"], f["sigma"]),
                        "lost": None if f["y"] is not None else (f["reason"] or "lost"),
                    },
                )
            ]
        if msg.kind == "robot_state":
            self.task, self.t = list(f["names"]), t
            view = {
                "t": t,
                "seq": msg.seq,
                "x": _named(f["names"], f["x"]),
                "x_target": _named(f["names"], f["x_target"]),
                "clipped": {str(k): bool(v) for k, v in f["clipped"].items()},
                "holding": bool(f["holding"]),
                "tracking_error": _num(f["tracking_error"]),
            }
            return [(view_topic(topic), view)]
        if msg.kind == "command":
            names = self.task or [f"u{j}" for j in range(len(f["u"]))]
            return [(view_topic(topic), {"t": t, "seq": msg.seq, "u": _named(names, f["u"])})]
        if msg.kind == "jacobian":
            self.estimate = (list(f["features"]), list(f["names"]), np.asarray(f["jacobian"]))
            view = {
                "t": t,
                "method": f["method"],
                "updates": f["updates"],
                "A": matrix(f["features"], f["names"], f["jacobian"]),
                "error": self._error(),
            }
            return [(view_topic(topic), view)]
        return []

    def of_reply(self, topic: str, body: Any) -> list[tuple[str, dict]]:
        """A sampled query's reply (decoded), from ``sim/jacobian``, ``controller/state``
        or ``estimator/state``."""
        if not isinstance(body, dict):
            return []
        try:
            if topic == "sim/jacobian":
                self.truth = (
                    list(body["features"]),
                    list(body["names"]),
                    np.asarray(body["jacobian"], dtype=float),
                )
                view = {
                    "t": float(body["t"]),
                    "A": matrix(*self.truth),
                    "estimate_error": self._error(),
                }
                return [(view_topic(topic), view)]
            if topic == "controller/state":
                return self._controller(topic, body)
            if topic == "estimator/state":
                return self._estimator_events(body)
        except (KeyError, TypeError, ValueError, IndexError):
            return []  # a reply of another shape (a version skew): no view, the raw stays
        return []

    def _controller(self, topic: str, body: dict) -> list[tuple[str, dict]]:
        names = list(body.get("names") or [])
        y, target = body.get("features"), body.get("target")
        err = None
        if y is not None and target is not None and len(y) == len(target):
            err = np.asarray(y, dtype=float) - np.asarray(target, dtype=float)
        t = self.t  # (controller/state has no sim time: the latest robot state's)
        out = [
            (
                view_topic(topic),
                {
                    "t": t,
                    "status": str(body.get("status")),
                    "reason": body.get("reason"),
                    "error_norm": None
                    if body.get("error_norm") is None
                    else _num(body["error_norm"]),
                    "error": _named(names, err),
                    "y": _named(names, y),
                    "target": _named(names, target),
                    "within_tolerance": body.get("within_tolerance"),
                },
            )
        ]
        status = str(body.get("status"))
        if status != self._status:
            detail = status + (f": {body['reason']}" if body.get("reason") else "")
            out.append(self.event("controller", f"status {status}", detail, t))
            self._status = status
        return out

    def _estimator_events(self, body: dict) -> list[tuple[str, dict]]:
        out = []
        for ev in body.get("events") or []:
            if not isinstance(ev, dict):
                continue
            key = (ev.get("event"), ev.get("sensor"), ev.get("t"), str(ev.get("why")))
            if key in self._events_seen:
                continue
            self._events_seen.add(key)
            who = ev.get("sensor") or "estimator"
            t = self.t if ev.get("t") is None else ev["t"]
            out.append(self.event(f"estimator:{who}", str(ev.get("event")), str(ev.get("why")), t))
        return out

    @staticmethod
    def event(source: str, event: str, detail: str, t) -> tuple[str, dict]:
        t = 0.0 if t is None else float(t)
        return "view/events", {"t": t, "source": source, "event": event, "detail": detail}
