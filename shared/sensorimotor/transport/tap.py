"""What the recorder and the live view share: a service that hears everything of one
robot (every put under ``sensorimotor/<robot>/``, the liveliness of ``alive/*``) and
samples the replies the bus does not carry as puts
(:class:`~sensorimotor.recording.recorder.Sampler`), on one loop.

A subclass gives :meth:`Tap.on_put`, :meth:`Tap.on_alive` and :meth:`Tap.on_reply`
(topics relative to the robot's prefix, with the wall time of arrival in ns), and
declares its own endpoints (a control queryable) with their handlers on ``ep``."""

from __future__ import annotations

import time

import zenoh

from sensorimotor.keys import NOT_SENSORS, Keys
from sensorimotor.transport.service import Endpoints


class Tap:
    def __init__(self, keys: Keys, ep: Endpoints, sampler):
        self.keys, self.ep, self.sampler = keys, ep, sampler
        self.refused = 0  # bus items that could not be taken (a key of another robot)

    def declare_tap(self) -> None:
        self.ep.subscribe(self.keys.everything, self._bus, stamped=True)
        self.ep.liveliness(self.keys.all_alive, self._alive, stamped=True)

    # ------------------------------------------------------------ for subclasses
    def on_put(self, topic: str, payload: bytes, log_ns: int) -> None:
        raise NotImplementedError

    def on_alive(self, name: str, alive: bool, log_ns: int) -> None:
        raise NotImplementedError

    def on_reply(self, topic: str, payload: bytes, log_ns: int) -> None:
        raise NotImplementedError

    def tick(self) -> None:
        """Once per loop: ask for the sampled replies that are due."""
        for rel in self.sampler.due():
            self.ep.get(f"{self.keys.prefix}/{rel}", self._reply, context=rel, timeout=2.0)

    def ask_info(self, name: str) -> None:
        """A sensor's announcement, asked when its token appears (not a service's)."""
        if name not in NOT_SENSORS:
            try:
                self.ep.get(self.keys.sensor_info(name), self._reply, context="info")
            except ValueError:  # a token name that is no sensor id
                self.refused += 1

    # ------------------------------------------------------------------- loop
    def _topic(self, key) -> str | None:
        try:
            return self.keys.relative(key)
        except ValueError:
            self.refused += 1
            return None

    def _bus(self, item) -> None:
        log_ns, sample = item
        topic = self._topic(sample.key_expr)
        if topic is not None and sample.kind == zenoh.SampleKind.PUT:  # (a delete: none)
            self.on_put(topic, sample.payload.to_bytes(), log_ns)

    def _alive(self, item) -> None:
        log_ns, sample = item
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self.on_alive(name, sample.kind == zenoh.SampleKind.PUT, log_ns)

    def _reply(self, item) -> None:
        _, reply = item
        if reply.ok is not None:
            topic = self._topic(reply.ok.key_expr)
            if topic is not None:
                self.on_reply(topic, reply.ok.payload.to_bytes(), time.time_ns())

    def run(self, stop) -> None:
        while not stop.is_set():
            for handler, item in self.ep.drain(timeout=0.05):
                handler(item)
            self.tick()
