"""The shell of every sensor service: world state in, ``sensors/<id>/features`` out.

    python -m services.camera.main --scene beam --connect tcp/127.0.0.1:7447
    python -m services.tracker.main --scene beam --id camera2 --noise 0.05,0.005 --rate 10

- subscribes to ``world/state``; rejects (counts, logs) what its model cannot take;
- publishes each due measurement (or its explicit loss) after ``latency`` seconds, with
  the sim time ``t`` and ``state_seq`` of the state it measured;
- answers ``sensors/<id>/info`` (``?format=json`` for JSON) and ``sensors/<id>/control``
  (``{"op": "relocate", "rotate": [...]}``, ``{"op": "set", "noise": [...]}``);
- holds ``alive/<id>``.
"""

from __future__ import annotations

import os

# Headless rendering: MuJoCo picks its OpenGL platform when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import dataclasses
import heapq
import json
import logging
import time
from typing import Any

from sensorimotor import config, scenes
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.messages import INPUT_ERRORS, decode, encode
from sensorimotor.scenes import SCENES, scene_class
from sensorimotor.sensors import SensorSpec, make_sensor
from sensorimotor.transport.bus import RateLimitedLog
from sensorimotor.transport.service import Endpoints, name_of, request_of, serve


@dataclasses.dataclass
class SensorServiceSettings:
    """Settings of a sensor service: [bus], [sensor] (a :class:`SensorSpec`), and an
    [options] table for the sensor kind's own options (camera: width, height, output,
    samples, pos, quat; force: bias; tracker: marker_noise, pos, quat)."""

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    sensor: SensorSpec = dataclasses.field(default_factory=SensorSpec)
    options: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        scene_class(self.scene)  # a known scene, or a ValueError naming it


#: This service's settings (``sensorimotor up`` checks the environment against them).
Settings = SensorServiceSettings


class SensorService:
    """One sensor on the bus; the loop is :meth:`run`."""

    def __init__(self, kind: str, settings: SensorServiceSettings, session):
        self.kind, self.settings = kind, settings
        self.log = log = logging.getLogger(kind)
        self.sensor = make_sensor(kind, settings.scene, settings.sensor, **settings.options)
        self.id = self.sensor.id
        self.keys = Keys(settings.bus.robot)
        self.ep = Endpoints(session, logger=log)
        self.seq = 0
        self.rejected = 0
        self.superseded = 0  # world states not measured: a newer one came in the same turn
        self._reject_log = RateLimitedLog(log)
        self._pending: list[tuple[float, int, bytes]] = []  # (due, seq, payload)
        self._newest: dict[str, Any] | None = None  # this turn's newest world state

    def declare(self) -> None:
        k, ep = self.keys, self.ep
        ep.subscribe(k.world_state, self.on_world)
        ep.queryable(k.sensor_info(self.id), lambda _query: self.info())
        ep.queryable(k.sensor_control(self.id), self._control)
        self._pub = ep.publisher(k.features(self.id))
        ep.token(k.alive(self.id))

    def info(self) -> dict[str, Any]:
        return {
            **self.sensor.info(),
            "rejected_states": self.rejected,
            "superseded_states": self.superseded,
            "published": self.seq,
        }

    def world_of(self, sample):
        """A world state's payload, decoded and of this stack; None (counted, logged)
        for one refused."""
        try:
            world = decode("world_state", sample.payload.to_bytes())
            stack = self.settings.bus.stack
            if stack and world["stack"] != stack:
                raise ValueError(f"stack: a world state of stack {world['stack']!r}, not {stack!r}")
        except INPUT_ERRORS as exc:
            self.rejected += 1
            self._reject_log.warning("rejected world state #%d: %.200s", self.rejected, exc)
            return None
        return world

    def measure(self, world) -> None:
        """Measure a decoded world state if due, and queue its features."""
        try:
            reading = self.sensor.sample(world)
        except INPUT_ERRORS as exc:
            self.rejected += 1
            self._reject_log.warning("rejected world state #%d: %.200s", self.rejected, exc)
            return
        if reading is None:
            return  # not due at this sim time
        s = self.sensor
        try:
            payload = encode(
                "features",
                t=reading.t,
                seq=self.seq + 1,
                source=self.id,
                **s.features(reading).fields(),
                boot=world["boot"],  # the sim measured: consumers follow one
            )
        except INPUT_ERRORS as exc:  # a measurement the schema refuses: never published
            self.rejected += 1
            self._reject_log.warning("unpublishable measurement: %.200s", exc)
            return
        self.seq += 1
        s.counts["published"] += 1
        if reading.y is None:
            self._reject_log.warning("no measurement at t=%.3f: %s", reading.t, reading.reason)
        heapq.heappush(self._pending, (time.monotonic() + s.spec.latency, self.seq, payload))

    def flush(self) -> float:
        """Publish what is due; seconds until the next is (or a default wait)."""
        now = time.monotonic()
        while self._pending and self._pending[0][0] <= now:
            _, _, payload = heapq.heappop(self._pending)
            self._pub.put(payload)
        return max(0.0, self._pending[0][0] - now) if self._pending else 0.05

    def on_world(self, sample) -> None:
        """A world state: kept if of this stack, until the turn's end (:meth:`run`)."""
        world = self.world_of(sample)
        if world is not None:
            self.superseded += self._newest is not None
            self._newest = world

    def run(self, stop) -> None:
        """Each turn: the queries and the world states that arrived; of the world states,
        the newest alone is measured (a sensor samples the present).  A camera slower
        than the sim once measured a backlog in order: its features were 134 periods old,
        the drain never emptied, and the watchdog, which counts turns, would restart it
        every 30 s (its token came and went four times in one failed run)."""
        wait = 0.05
        while not stop.is_set():
            self._newest = None
            for handler, item in self.ep.drain(timeout=min(wait, 0.05)):
                try:
                    handler(item)
                except Exception as exc:  # every input inside the error boundary
                    self.rejected += 1
                    self._reject_log.warning(
                        "%s: %s: %.200s", name_of(handler), type(exc).__name__, exc
                    )
                wait = self.flush()
            if self._newest is not None:
                try:
                    self.measure(self._newest)
                except Exception as exc:
                    self.rejected += 1
                    self._reject_log.warning("world: %s: %.200s", type(exc).__name__, exc)
            wait = self.flush()

    def _control(self, query) -> dict[str, Any]:
        out = self.sensor.control(request_of(query))
        self.log.info("control: %s", json.dumps({k: v for k, v in out.items() if k != "info"}))
        return out

    def describe(self) -> str:
        s = self.sensor
        return (
            f"sensor {self.id} ({self.kind}, {s.modality}) on {self.settings.scene}: features "
            f"{list(s.feature_names)}, σ {s.declared_sigma.tolist()}, rate "
            f"{s.spec.rate or 'every state'}, latency {s.spec.latency} s, dropout {s.spec.dropout}"
        )

    def summary(self) -> str:
        return f"{self.sensor.counts}"

    def close(self) -> None:
        self.ep.undeclare()
        self.sensor.close()


def parse(kind: str, argv=None):
    ap = config.service_arguments(f"sensorimotor {kind} sensor", SCENES)
    ap.add_argument("--id", help=f"sensor id (default {kind})")
    ap.add_argument("--noise", help="σ per feature, comma-separated (one value: all)")
    ap.add_argument("--rate", type=float, help="measurements per sim second (0: every state)")
    ap.add_argument("--latency", type=float, help="seconds from measuring to publishing")
    ap.add_argument("--dropout", type=float, help="probability of losing a measurement")
    ap.add_argument("--seed", type=int, help="noise seed")
    config.name_value_argument(
        ap, "--option", "sensor option, value as JSON, e.g. width=640 or pos=[0.6,-0.9,0.45]"
    )
    a = ap.parse_args(argv)

    def json_or_text(value: str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value

    options = config.name_values("--option", a.option, json_or_text)
    noise = None if a.noise is None else config.float_list("--noise", a.noise)
    return config.load(
        SensorServiceSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "sensor.id": a.id,
            "sensor.noise": noise,
            "sensor.rate": a.rate,
            "sensor.latency": a.latency,
            "sensor.dropout": a.dropout,
            "sensor.seed": a.seed,
            "options": options or None,
        },
        service=kind,
    )


def main(kind: str, argv=None) -> int:
    """Entry point of ``services/<kind>/main.py``."""

    def settings_of(args):
        settings = parse(kind, args)
        if not settings.sensor.id:
            settings.sensor.id = kind
        Keys(settings.bus.robot).features(settings.sensor.id)  # a plain id, or an error
        return settings

    return serve(kind, settings_of, lambda st, session: SensorService(kind, st, session), argv)
