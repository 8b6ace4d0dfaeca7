"""The controller's feature book: the latest value of each named feature, from its one
source, dated by the robot states and the wall clock.  One part of the controller's
policy (:class:`~sensorimotor.logic.servo.Servo` files what the sensors send in it, and
asks it what is fresh before each action).

**Freshness.**  A feature is stale ``stale_periods`` control periods after the robot
state it measured (its ``state_seq``), or ``stale_after`` wall seconds after it came, so
that the robot stops within that many periods of losing a sensor, whatever the wall
clock does (in lockstep a period may take long).  A sensor slower than the control rate,
or late, gets its own bound (:meth:`FeatureBook.stale_bound`).  The Jacobian ages the
same way, by its sim time (:meth:`FeatureBook.jacobian_stale`).

**Provenance.**  Each feature has one source, the first sensor to send it; another that
sends the same feature while that one is fresh and alive is not mixed in but reported
under ``conflicts`` (and takes over once the source goes or goes stale).  A feature
sample stamped more than one robot state ahead of the newest is refused (``ahead``: a
``state_seq`` of 10⁹ would be fresh forever).  With ``announced_only`` (the service's
default) a sensor's features are used only while it holds its liveliness token.  Only
the names of the scene's feature sets are kept (200 000 new names a message once grew
the controller by 450 MB); others are counted.

    book = FeatureBook({"kappa", "theta"}, stale_after=1.0, stale_periods=3)
    book.on_state(seq, t)          # each robot state: the clock of the periods
    book.take(features)            # each sensor message (messages.Features)
    y = book.values(["kappa", "theta"])   # None until every one is measured

No Zenoh: ``clock`` is the wall clock, passed in.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.messages import Features


@dataclass
class Latest:
    value: float | None
    wall: float
    t: float
    state_seq: int
    sensor: str
    reason: str | None = None
    sigma: float = 0.0  # the sensor's declared σ of it
    rate: float = 0.0  # its declared rate, per sim second (0: every robot state)
    latency: float = 0.0  # its declared latency, s


#: What the book counts (in the servo's ``counts``, which it is given).
COUNTS = ("ahead", "unannounced", "conflicts", "unknown_features")


class FeatureBook:
    """The latest of each feature, and whether it is fresh (module notes).  ValueError
    naming a setting that is not a number > 0 (``stale_after``) or a count
    (``stale_periods``; 0: by the wall clock alone)."""

    def __init__(
        self,
        names,
        stale_after: float,
        stale_periods: int,
        announced_only: bool = True,
        clock=time.monotonic,
        counts: dict[str, int] | None = None,
    ):
        self.names = frozenset(names)  # the only ones kept
        self.stale_periods = check.count("stale_periods", stale_periods)
        self.stale_after = check.positive("stale_after", stale_after)
        self.announced_only = bool(announced_only)
        self.clock = clock
        self.counts = dict.fromkeys(COUNTS, 0) if counts is None else counts
        self.latest: dict[str, Latest] = {}
        self.alive: set[str] = set()  # sensors holding a liveliness token
        # feature → {another sensor that sends it: when it last did}
        self._rivals: dict[str, dict[str, float]] = {}
        self.state_seq: int | None = None  # the newest robot state's seq, and its t
        self.state_t: float | None = None
        self.period: float | None = None  # the control period, from successive states

    # ------------------------------------------------------------------ in
    def take(self, fs: Features) -> None:
        """The latest value of each feature a sensor measured, from its one source.
        ValueError for a sample ahead of every robot state."""
        now = self.clock()
        if self.announced_only and fs.sensor not in self.alive:
            self.counts["unannounced"] += 1
            return
        if self.state_seq is not None and fs.state_seq > self.state_seq + 1:
            self.counts["ahead"] += 1
            raise ValueError(
                f"state_seq: {fs.state_seq} is ahead of the newest robot state {self.state_seq}"
            )
        for k, name in enumerate(fs.names):
            if name not in self.names:
                self.counts["unknown_features"] += 1
                continue
            held = self.latest.get(name)
            if held is not None and held.sensor != fs.sensor and not self.gone(held, now):
                self._rivals.setdefault(name, {})[fs.sensor] = now
                self.counts["conflicts"] += 1
                continue
            if held is not None and held.sensor != fs.sensor:
                self._rivals.pop(name, None)  # the source went: this one takes over
            v = None if fs.y is None else float(fs.y[k])
            sigma = float(fs.sigma[k]) if k < len(fs.sigma) else 0.0
            self.latest[name] = Latest(
                v,
                now,
                float(fs.t),
                int(fs.state_seq),
                fs.sensor,
                fs.reason,
                sigma,
                float(fs.rate or 0.0),
                float(fs.latency or 0.0),
            )

    def on_state(self, seq: int, t: float | None) -> bool:
        """A robot state's ``seq`` and sim time ``t``: the clock of the periods (the
        control period is measured from successive states).  Returns whether the sim
        restarted (its seq went back: :meth:`restarted` has forgotten what was before)."""
        seq, t = int(seq), None if t is None else float(t)
        went_back = self.state_seq is not None and seq < self.state_seq
        if went_back:
            self.restarted()
        elif self.state_seq is not None and seq > self.state_seq and t is not None:
            if self.state_t is not None and t > self.state_t:
                self.period = (t - self.state_t) / (seq - self.state_seq)
        self.state_seq, self.state_t = seq, t
        return went_back

    def restarted(self) -> None:
        """The sim restarted (its seq went back, or another took over): what was
        measured is of before, and the period is measured again."""
        self.latest.clear()
        self._rivals.clear()
        self.period = None
        self.state_seq = self.state_t = None

    def sensor_alive(self, sensor: str) -> None:
        """Liveliness: ``sensor`` holds its token (``announced_only`` uses its features)."""
        self.alive.add(sensor)

    def sensor_gone(self, sensor: str) -> None:
        """Liveliness: a sensor's features are lost at once (not after a timeout)."""
        self.alive.discard(sensor)
        for name, lt in list(self.latest.items()):
            if lt.sensor == sensor:
                self.latest[name] = Latest(None, lt.wall, lt.t, lt.state_seq, sensor, "sensor gone")

    # ----------------------------------------------------------------- out
    def values(self, names) -> np.ndarray | None:
        """The latest values of ``names``, or None unless every one is measured."""
        if any(n not in self.latest or self.latest[n].value is None for n in names):
            return None
        return np.array([self.latest[n].value for n in names])

    def sigma(self, names) -> np.ndarray:
        """The declared σ of each of ``names`` (KeyError: one not measured yet)."""
        return np.array([self.latest[n].sigma for n in names])

    def seen_since(self, names, state_seq: int) -> bool:
        """Whether every one of ``names`` was measured at or after robot state ``state_seq``."""
        return all(n in self.latest and self.latest[n].state_seq >= state_seq for n in names)

    def conflicts(self, now: float | None = None) -> dict[str, list[str]]:
        """Features another sensor also sends, within ``stale_after``: feature → [its
        source, the others].  Only the source's samples are used."""
        now = self.clock() if now is None else now
        out = {}
        for name, rivals in self._rivals.items():
            others = sorted(s for s, wall in rivals.items() if now - wall <= self.stale_after)
            if others and name in self.latest:
                out[name] = [self.latest[name].sensor, *others]
        return out

    def gone(self, lt: Latest, now: float) -> bool:
        """Whether a feature's source can be replaced: gone (liveliness), or stale."""
        return (
            lt.reason == "sensor gone"
            or (self.announced_only and lt.sensor not in self.alive)
            or self.stale(lt, now)
        )

    def stale(self, lt: Latest, now: float) -> bool:
        if now - lt.wall > self.stale_after:
            return True
        return (
            self.stale_periods > 0
            and self.state_seq is not None
            and self.state_seq - lt.state_seq >= self.stale_bound(lt)
        )

    def stale_bound(self, lt: Latest) -> int:
        """Robot states after the one measured at which a feature is stale: its
        sensor's own ``stale_periods`` periods, plus its declared latency, in control
        periods (a sensor at every state: ``stale_periods``).  A 10 Hz sensor at a 20 Hz
        control rate lags 1 to 2 states between its samples: three states flapped it."""
        if self.period is None or self.period <= 0:
            return self.stale_periods
        own = 1 if lt.rate <= 0 else max(1, round(1.0 / (lt.rate * self.period)))
        late = math.ceil(lt.latency / self.period - 1e-9) if lt.latency > 0 else 0
        return self.stale_periods * own + late

    def jacobian_stale(self, wall: float, t: float | None, now: float) -> bool:
        """Whether a Jacobian that came at wall time ``wall``, of sim time ``t``, is
        stale now: ``stale_after`` wall seconds, or about ``stale_periods`` periods of sim
        time behind the newest state."""
        if now - wall > self.stale_after:
            return True
        if not self.stale_periods or self.state_t is None or t is None or not self.period:
            return False
        return self.state_t - t > (self.stale_periods - 0.5) * self.period
