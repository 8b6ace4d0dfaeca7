"""The estimator service's logic, with no zenoh: sensor features paired with the robot's
motion by sim time, fused into one Jacobian estimate.  (services/estimator is its shell.)

Pairing.  Each features message carries the sim time ``t`` and ``state_seq`` of the world
state its sensor measured; the sim publishes robot/state with the same ``seq``.  The
configuration at that instant, x(t), comes from the robot-state history by ``state_seq``,
never from the order in which messages arrive.  By default x is the position interface's
commanded pose (``x_target``: x_{t+1} = x_t + u_t, the paper's model), not the measured
one, so that a direction the controller never commands carries exactly zero motion (see
:func:`_motion`).  For sensor s, measured at t_k after t_{k-1},

    u_s = x(t_k) − x(t_{k-1}),        observe(u_s, y_s(t_k), x(t_k), rows_s, σ_s²)

so a sensor at 10 Hz with 80 ms of latency and one at 20 Hz with none both see the motion
over their own intervals, and ``KalmanBroyden`` fuses their rows, each with its own noise.
A message whose state has not arrived yet waits (up to ``pair_timeout`` s) for it.
A whole-vector method (``whole_vector``: the distributed units, the structure-based
model) observes every row at once, at the newest state at which all were measured,
whatever order their messages arrive in (:meth:`Fusion._whole`).

Freshness and provenance.  A sample is taken only if its ``state_seq`` lies within
``seq_window`` states behind the newest robot state and at most one ahead of it (its
world state is published just before the robot state): anything else is refused and
counted (``ahead``, ``old``), and does not keep its sensor fresh, so a ``state_seq`` of
10⁹ is never "fresh forever".  With ``announced_only`` (the service's default), a sensor's
features are used only once it holds a liveliness token and has answered its ``info``
(``unannounced`` otherwise).  Two live sensors sending the same feature are reported
under ``conflicts``; only the owner's samples are used.

Ownership.  One live sensor owns each feature row.  Another sensor with the same features
(a tracker swapped in for the camera) takes over when the owner goes (liveliness) or
falls silent (``stale_after``).  A takeover or an announced recalibration (a new
``calibration`` id) is a changed sensor: its rows forget their last sample (readings of
two calibrations are never differenced) and, for the Kalman method, their covariance is
inflated so the new mapping is learned fast.  Sustained high NIS does the same from inside
``KalmanBroyden``: an unannounced bump.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor import config, defaults, estimation
from sensorimotor.estimation import Estimator
from sensorimotor.maths import propagated_sd
from sensorimotor.messages import MAX_NAME, MAX_NAMES, MAX_TEXT, Features
from sensorimotor.scenes import FeatureSet, scene_class

#: Method names the service takes (see :mod:`sensorimotor.estimation.registry`).
METHODS = tuple(estimation.METHODS)
#: A column of Â is unknown while the motion seen along its coordinate is below this
#: fraction of the coordinate's box width (an eighth of the controller's first probe).
UNEXCITED_FRACTION = 0.005


def _motion(x: np.ndarray, x_last: np.ndarray | None) -> np.ndarray:
    """u = x − x_last, with round-off zeroed: components below 1e-12 (a picometre, far
    below any robot's resolution) are not motion.  A Kalman filter whose covariance in a
    never-commanded direction is wide open turns a 1e-19 round-off "motion" there into a
    seed that the pseudo-inverse then amplifies step by step (it slid the ultrasound
    probe out of its image slice)."""
    if x_last is None:
        return np.zeros_like(x)
    u = x - x_last
    u[np.abs(u) < 1e-12] = 0.0
    return u


@dataclass
class SensorTrack:
    """What the estimator knows of one sensor."""

    id: str
    names: list[str] = field(default_factory=list)
    rows: list[int] = field(default_factory=list)
    calibration: str | None = None
    kind: str | None = None
    announced: list[str] = field(default_factory=list)  # features in its info
    informed: bool = False  # its info answered
    alive: bool = True
    last_t: float | None = None  # sim time of its last features
    last_seq: int = -1  # state_seq of its last features
    last_wall: float | None = None  # monotonic time of its last features
    last_received: int | None = None  # state_seq of the last features it sent, used or not
    first_received: int | None = None  # ... of the first (where a replay of it starts)
    x_last: np.ndarray | None = None  # x at its last observation
    counts: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(
            (
                "messages",
                "updates",
                "recorded",
                "skipped",
                "rejected",
                "unreached",
                "lost",
                "standby",
                "unpaired",
                "out_of_order",
                "unknown_features",
                "ahead",
                "old",
                "unannounced",
            ),
            0,
        )
    )
    nis: float | None = None

    def stale(self, now: float, after: float) -> bool:
        return not self.alive or self.last_wall is None or now - self.last_wall > after

    def report(self, now: float, after: float) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "features": self.names,
            "rows": self.rows,
            "calibration": self.calibration,
            "alive": self.alive,
            "last_t": self.last_t,
            "stale": self.stale(now, after),
            "nis": self.nis,
            "first_seq": self.first_received,
            **self.counts,
        }


#: The pairing's ranges (seconds and counts), beyond its types.
PAIRING_BOUNDS = {
    "stale_after": (1e-2, 60.0),
    "pair_timeout": (1e-2, 60.0),
    "seq_window": (1, 1000),
    "history": (16, 1_000_000),
}


@dataclass(frozen=True)
class Pairing:
    """How the estimator pairs features with robot states, and whose it takes: its
    defaults and their checks, in one place (the estimator service's settings of these
    names default to these, and a recording's settings reply rebuilds one with
    :meth:`of`).  ValueError naming the first that is out of range.

    Attributes
    ----------
    stale_after : float
        Wall seconds without features after which a sensor is stale (replaceable).
    pair_timeout : float
        Wall seconds a message waits for its robot state.
    history : int
        Robot states kept for pairing.
    seq_window : int
        How many states a sample's ``state_seq`` may lag the newest (module notes); it
        may lead by one.
    announced_only : bool
        Use a sensor's features only once it is alive (liveliness) and its info has
        been answered, as the service does (the default); False in process, where the
        caller vouches for its sensors.
    """

    stale_after: float = 1.0
    pair_timeout: float = 2.0
    history: int = 4096
    seq_window: int = 10
    announced_only: bool = True

    def __post_init__(self):
        for name in ("stale_after", "pair_timeout"):
            object.__setattr__(self, name, check.positive(name, getattr(self, name)))
        for name in ("history", "seq_window"):
            object.__setattr__(self, name, check.count(name, getattr(self, name)))
        config.check_bounds(self, PAIRING_BOUNDS)
        if not isinstance(self.announced_only, bool):
            raise ValueError(f"announced_only: expected true or false, got {self.announced_only!r}")

    @classmethod
    def of(cls, source) -> Pairing:
        """From any settings object, or map, with these names: each one it has, the
        others their defaults (a recording made before one existed replays with it)."""
        get = source.get if isinstance(source, dict) else lambda k, d: getattr(source, k, d)
        return cls(**{f.name: get(f.name, f.default) for f in dataclasses.fields(cls)})


class Fusion:
    """Sensor features + robot states → one online Jacobian estimate.

    Parameters
    ----------
    scene : str
        Scene name: its class gives the feature sets (names, A0, scale), task names and
        the estimators' priors.  The default feature set is used until a sensor
        announces features that only another of the scene's sets holds.
    method : str
        One of :data:`METHODS`.
    params : dict, optional
        The method's own parameters.
    A0 : array_like, optional
        Initial Jacobian (default: the scene's crude guess).
    pairing : Pairing, optional
        How features pair with robot states, and whose are taken (default:
        :class:`Pairing`'s defaults).
    """

    def __init__(
        self,
        scene: str,
        method: str = defaults.ESTIMATOR["method"],
        params: dict[str, Any] | None = None,
        A0=None,
        pairing: Pairing | None = None,
        clock=time.monotonic,
    ):
        self.pairing = p = Pairing() if pairing is None else pairing
        self.scene = scene_class(scene)
        self.scene_name = self.scene.name
        self.task = list(self.scene.task_names)
        self.n = len(self.task)
        self.stale_after, self.pair_timeout = p.stale_after, p.pair_timeout
        self.clock = clock
        self.x: np.ndarray | None = None
        self.t: float | None = None
        self.method = method
        self.params = dict(params or {})
        self.states: OrderedDict[int, tuple[float, np.ndarray]] = OrderedDict()
        self.history, self.seq_window = p.history, p.seq_window
        self.announced_only = p.announced_only
        self.sensors: dict[str, SensorTrack] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self.waiting: deque[tuple[float, Features]] = deque()
        self.updates = 0
        #: state_seq of the sample (whole-vector methods: the vector) behind the latest
        #: update; estimator/jacobian carries it, so that a replay can tell where its
        #: inputs and the live estimator's parted (a message one of them did not have)
        self.sample_seq: int | None = None
        self.switches = 0
        self.inflations = 0
        self._set_features(self.scene.feature_set(), A0)
        self.estimator = self._build(method, self.A0, self.params)

    def _set_features(self, fs: FeatureSet, A0=None, keep: dict[str, Any] | None = None) -> None:
        """Estimate the rows of feature set ``fs``, from ``A0`` (default its crude guess;
        ``keep`` maps feature names to rows of Â, in feature units, carried over)."""
        self.feature_set = fs
        self.features = list(fs.names)
        self.m = len(self.features)
        # The scene's own A0 states its zeros as knowledge (the ultrasound probe's
        # elevation does not move the image); a given one's zero columns are unknowns.
        self.A0_source = "scene" if A0 is None else "given"
        if isinstance(A0, str) and A0 == "zeros":
            A0 = np.zeros((self.m, self.n))  # from scratch
        A0 = np.array(fs.A0 if A0 is None else A0, dtype=float)
        if A0.shape != (self.m, self.n):
            raise ValueError(f"A0: expected shape ({self.m}, {self.n}), got {A0.shape}")
        for name, row in (keep or {}).items():
            if name in self.features:
                A0[self.features.index(name)] = row
        self.A0 = A0
        self.A_start = A0  # what the estimator now started from (a switch hands Â over)
        # The estimator works in scaled features y / s (see FeatureSet.scale).
        self.fscale = np.asarray(fs.scale, dtype=float)
        # measurement variance per row (scaled): the owner's declared σ², 1e-4 until known
        self.noise = np.full(self.m, 1e-4)
        self.owner: list[str | None] = [None] * self.m
        self._y_latest = np.full(self.m, np.nan)  # whole-vector methods: latest y per row
        self._y_state = np.full(self.m, -1, dtype=np.int64)  # ... and the state it is of
        self._whole_state = -1  # the state of the last vector observed
        # state_seq → (y, σ², x) of the rows measured at that state (_whole)
        self._pending: OrderedDict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()
        self._x_whole: np.ndarray | None = None
        for s in self.sensors.values():
            s.names, s.rows, s.x_last = [], [], None

    # ------------------------------------------------------------ robot states
    def on_state(self, t: float, seq: int, x) -> list[dict[str, Any]]:
        """Record x(t) of robot state ``seq``; returns the updates of messages it unblocks."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n,) or not np.isfinite(x).all():
            raise ValueError(f"x: expected {self.n} finite numbers, got shape {x.shape}")
        last = next(reversed(self.states)) if self.states else None
        if last is not None and seq == last:
            return self.retry()  # the sim re-publishing its last state while idle
        if last is not None and seq < last:
            self.sim_restarted(f"robot state seq went back to {seq}")
        self.states[seq] = (float(t), x)
        while len(self.states) > self.history:
            self.states.popitem(last=False)
        self.x, self.t = x, float(t)
        return self.retry()

    def sim_restarted(self, why: str) -> None:
        """The sim restarted (its seq went back, or another sim took over): the old
        history of states no longer pairs with what comes; what was learnt stays."""
        self.states.clear()
        for s in self.sensors.values():
            s.x_last, s.last_seq = None, -1
        self.estimator.forget()
        self._x_whole = None
        self._y_state[:], self._whole_state = -1, -1
        self._pending.clear()
        self._event("sim-restart", None, why)

    def retry(self) -> list[dict[str, Any]]:
        """Process waiting messages whose state has arrived; drop those too old."""
        if not self.waiting:  # the common case, on every robot state and service loop
            return []
        out, keep, now = [], deque(), self.clock()
        while self.waiting:
            since, fs = self.waiting.popleft()
            if fs.state_seq in self.states:
                out.append(self._apply(fs))
            elif now - since > self.pair_timeout:
                self._track(fs.sensor).counts["unpaired"] += 1
            else:
                keep.append((since, fs))
        self.waiting = keep
        return [o for o in out if o]

    # ---------------------------------------------------------------- sensors
    def _track(self, sensor: str) -> SensorTrack:
        if sensor not in self.sensors:
            if len(self.sensors) >= self.MAX_SENSORS:
                self._evict()
            # (announced_only: alive once its liveliness token is seen, not before)
            self.sensors[sensor] = SensorTrack(sensor, alive=not self.announced_only)
            self._event("sensor-appeared", sensor, "first seen")
        return self.sensors[sensor]

    #: Sensors tracked at most: a client inventing ids cannot grow the estimator's memory.
    MAX_SENSORS = 64

    def _evict(self) -> None:
        """Make room for one more sensor: forget the first that is gone (or never
        announced itself) and owns no row; ValueError when every one is live."""
        owners = set(self.owner)
        for sid, tr in self.sensors.items():
            if sid not in owners and (not tr.alive or (self.announced_only and not tr.informed)):
                del self.sensors[sid]
                return
        raise ValueError(f"sensor: already tracking {self.MAX_SENSORS} live sensors")

    def on_alive(self, sensor: str, alive: bool) -> None:
        """Liveliness of ``alive/<sensor>``: a sensor that goes releases its rows."""
        tr = self._track(sensor)
        if tr.alive != alive:
            self._event("sensor-alive" if alive else "sensor-gone", sensor, "liveliness")
        tr.alive = alive  # a sensor that is not alive is stale: its rows can be taken

    def on_info(self, sensor: str, info: dict[str, Any]) -> None:
        """A sensor's announcement (``sensors/<id>/info``): its kind, calibration and the
        features it measures.  Features that the current feature set lacks switch the
        estimate to the scene's set that holds those of every live announced sensor (or,
        when none does, those of this sensor): the camera's ``output="samples"`` on the
        beam (m > n), the planar tracker's two points."""
        tr = self._track(sensor)
        if not tr.informed:
            # after which of its messages (their count, and the state_seq of the last):
            # a replay applies the announcement there (the reply's arrival is a race)
            self._event(
                "sensor-informed",
                sensor,
                "info answered",
                messages=tr.counts["messages"],
                after_seq=tr.last_received,
            )
        tr.informed = True
        kind = info.get("kind") or info.get("modality")
        tr.kind = kind if isinstance(kind, str) and len(kind) <= MAX_NAME else None
        cal = info.get("calibration")
        cal = cal.get("id") if isinstance(cal, dict) else cal
        if isinstance(cal, str) and len(cal) <= MAX_TEXT:
            self._calibration(tr, cal)
        names = info.get("features")
        # bounded as a message's names are: a 10⁵-feature announcement, repeated, grew
        # estimator/state to 24.5 MB
        if not (
            isinstance(names, list)
            and len(names) <= MAX_NAMES
            and all(isinstance(n, str) and 0 < len(n) <= MAX_NAME for n in names)
        ):
            tr.counts["unknown_features"] += 1
            return
        tr.announced = list(names)
        if set(names) <= set(self.features):
            return
        live = {n for s in self.sensors.values() if s.alive for n in s.announced}
        try:
            fs = self.scene.feature_set(live)
        except ValueError:
            try:
                fs = self.scene.feature_set(names)
            except ValueError as exc:
                tr.counts["unknown_features"] += 1
                self._event("unknown-features", sensor, str(exc))
                return
        self.use_features(fs, why=f"{sensor} announces {', '.join(names)}")

    def use_features(self, fs: FeatureSet, why: str = "requested") -> None:
        """Estimate feature set ``fs`` from now on: rows it shares with the current set
        keep what was learned, the others start from its A0; every sensor's next sample
        only records."""
        A = self.jacobian()
        keep = dict(zip(self.features, A, strict=True))
        old = self.features
        self._set_features(fs, keep=keep)
        self.estimator = self._build(self.method, self.A0, self.params)
        self._event("features", None, f"{why}: {old} → {self.features}")

    def _calibration(self, tr: SensorTrack, cal: str) -> None:
        if tr.calibration is not None and cal != tr.calibration:
            own = [r for r in tr.rows if self.owner[r] == tr.id]  # not a standby's rows
            self._changed(tr, own, f"calibration {tr.calibration} → {cal}", "recalibrated")
        tr.calibration = cal

    def _changed(self, tr: SensorTrack, rows: list[int], why: str, what: str) -> None:
        """A changed sensor: forget its rows' samples; inflate them (Kalman)."""
        if not rows:
            return
        self.estimator.forget(rows)
        tr.x_last = None
        self._x_whole = None
        inflated = self.estimator.can_inflate
        if inflated:
            self.estimator.inflate(rows)
            self.inflations += 1
        self._event(what, tr.id, why, rows=list(rows), inflated=inflated)

    def _event(self, what: str, sensor: str | None, why: str, **extra) -> None:
        self.events.append({"event": what, "sensor": sensor, "why": why, "t": self.t, **extra})

    # --------------------------------------------------------------- features
    def on_features(self, fs: Features) -> dict[str, Any] | None:
        """One features message; returns what it did (None if it only waits)."""
        tr = self._track(fs.sensor)
        tr.counts["messages"] += 1
        tr.last_received = fs.state_seq
        if tr.first_received is None:
            tr.first_received = fs.state_seq
        if self.announced_only and not (tr.alive and tr.informed):
            tr.counts["unannounced"] += 1
            return {"sensor": fs.sensor, "status": "unannounced"}
        if self.states:
            newest = next(reversed(self.states))
            if fs.state_seq > newest + 1:
                tr.counts["ahead"] += 1  # of any state the sim has published
                return {"sensor": fs.sensor, "status": "ahead"}
            if fs.state_seq < newest - self.seq_window:
                tr.counts["old"] += 1
                return {"sensor": fs.sensor, "status": "old"}
        if not self.announced_only:
            tr.alive = True  # in process: a sensor that sends is alive
        tr.last_wall = self.clock()
        if fs.state_seq not in self.states:
            if self.states and fs.state_seq < next(iter(self.states)):
                tr.counts["unpaired"] += 1  # older than the history
                return {"sensor": fs.sensor, "status": "unpaired"}
            self.waiting.append((self.clock(), fs))
            return None
        return self._apply(fs)

    def _rows(self, tr: SensorTrack, names: list[str]) -> list[int]:
        if names != tr.names:
            rows = [self.features.index(nm) for nm in names if nm in self.features]
            if len(rows) < len(names):
                tr.counts["unknown_features"] += 1
            tr.names, tr.rows = list(names), rows
        return tr.rows

    def _whole(self, r, y, var, seq: int, x):
        """Whole-vector methods: the vector (y, σ², x) to observe once rows ``r`` were
        measured as ``y`` at state ``seq``, or None while it is not complete.

        The newest state, since the last vector, at which every row was measured: rows
        of sensors of equal rates come from one state whatever order their messages
        arrive in.  (Over the bus the camera's messages reached the estimator a state
        behind the force's and the ultrasound's, in 2046 of 2281 vectors of one run:
        each vector paired ω of the state before with x of this one, and every probe
        of a rotation showed as a 10σ innovation, so that in 2 of 8 runs of the ω loop
        the structure-based model inflated and re-probed 100 times and more before it
        converged.)  Sensors of different rates may never share a state: once every row
        has been measured again, the latest of each, at the newest state among them (a
        slower sensor's rows are as old as its last message)."""
        self._y_latest[r], self._y_state[r] = y, seq
        if seq not in self._pending:
            self._pending[seq] = (np.full(self.m, np.nan), self.noise.copy(), x)
            while len(self._pending) > self.seq_window + 2:
                self._pending.popitem(last=False)
        ys, vs, _ = self._pending[seq]
        ys[r], vs[r] = y, var
        if np.isnan(self._y_latest).any():
            return None
        complete = [
            s
            for s, (values, _, _) in self._pending.items()
            if s > self._whole_state and not np.isnan(values).any()
        ]
        if complete:
            s = max(complete)
            ys, vs, xs = self._pending[s]
        elif (self._y_state > self._whole_state).all():
            s = int(self._y_state.max())
            ys, vs = self._y_latest, self.noise
            xs = self._pending[s][2] if s in self._pending else x
        else:
            return None
        for old in [k for k in self._pending if k <= s]:
            del self._pending[old]
        self._whole_state = s
        return ys.copy(), vs.copy(), xs

    def _apply(self, fs: Features) -> dict[str, Any]:
        tr = self.sensors[fs.sensor]
        if fs.state_seq <= tr.last_seq:
            tr.counts["out_of_order"] += 1
            return {"sensor": fs.sensor, "status": "out_of_order"}
        t, x = self.states[fs.state_seq]
        rows = self._rows(tr, fs.names)
        self._calibration(tr, fs.calibration)
        tr.last_t, tr.last_seq = t, fs.state_seq
        if fs.y is None:
            tr.counts["lost"] += 1
            return {"sensor": fs.sensor, "status": "lost", "reason": fs.reason}
        # Ownership: take free rows, or rows whose owner is stale or gone.
        now = self.clock()
        mine, taken = [], []
        for k, r in enumerate(rows):
            o = self.owner[r]
            if o == fs.sensor:
                mine.append(k)
            elif o is None:
                self.owner[r] = fs.sensor
                mine.append(k)
            elif self.sensors[o].stale(now, self.stale_after):
                self.owner[r] = fs.sensor  # taking over another sensor's rows
                mine.append(k)
                taken.append(r)
        if taken:
            self._changed(tr, taken, f"takes over {[self.features[r] for r in taken]}", "takeover")
        if not mine:
            tr.counts["standby"] += 1
            return {"sensor": fs.sensor, "status": "standby"}
        r = np.asarray([rows[k] for k in mine])
        y = np.asarray(fs.y, dtype=float)[mine] / self.fscale[r]
        var = np.maximum((np.asarray(fs.sigma, dtype=float)[mine] / self.fscale[r]) ** 2, 1e-12)
        self.noise[r] = var
        est = self.estimator
        if est.whole_vector:
            vector = self._whole(r, y, var, fs.state_seq, x)
            if vector is None:
                tr.counts["recorded"] += 1
                return {"sensor": fs.sensor, "status": "recorded"}
            yv, noise, x = vector
            u = _motion(x, self._x_whole)
            self._x_whole = x
            upd = est.observe(u, yv, x=x, noise=noise)
        else:
            u = _motion(x, tr.x_last)
            tr.x_last = x
            upd = est.observe(u, y, x=x, rows=r, noise=var)
        # recorded / updated / skipped / rejected
        tr.counts["updates" if upd.status == "updated" else upd.status] += 1
        if upd.status == "updated":
            self.updates += 1
            self.sample_seq = self._whole_state if est.whole_vector else fs.state_seq
        if upd.nis is not None:
            tr.nis = upd.nis
        if upd.inflated:
            self.inflations += 1
            self._event("inflated", fs.sensor, "sustained high NIS", rows=r.tolist())
        return {"sensor": fs.sensor, "status": upd.status, "t": t, "nis": upd.nis}

    # ----------------------------------------------------------------- methods
    def _build(self, method, A, params, y=None) -> Estimator:
        """An estimator in scaled features, from A in feature units."""
        s = self.fscale
        ys = None if y is None else y / s
        return estimation.build(
            method,
            A / s[:, None],
            priors=self.scene.priors,
            noise=self.noise,
            params=params,
            features=self.features,
            regressor=self.scene.regressor(self.feature_set),
            x=self.x,
            y=ys,
        )

    def unknown_columns(self) -> list[str]:
        """Task coordinates whose column of Â is unknown: it started at zero in a given
        A0 (from scratch, ``reset`` to ``"zeros"``; the scene's own A0 states its zeros
        as knowledge) and the estimator has seen no motion along it that the others'
        motions do not explain, by more than ``UNEXCITED_FRACTION`` of its box width.
        The controller explores them (``logic.servo``).

        A structure-based model's slopes are the physical parameters it is there to
        recover (the stiffness k = −∂φ/∂p_z), so every coordinate its structure names is
        unknown until seen alone, whatever A0 says: A0's value is a prior there, and a
        servo's approach moves its coordinates in lockstep (the probe presses in as it
        tilts), which leaves their effects unresolved."""
        structure = getattr(self.estimator, "regressor", None)
        if self.estimator.kind == "parametric" and hasattr(structure, "inputs_of"):
            blank = np.zeros(self.n, dtype=bool)
            blank[structure.inputs_of(np.arange(structure.m))] = True
        elif self.A0_source == "scene":
            return []
        else:
            blank = ~np.any(self.A_start != 0.0, axis=0)
        lo, hi = (np.asarray(b, dtype=float) for b in self.scene.priors.box)
        seen = np.sqrt(self.estimator.excitation())
        return [
            self.task[j]
            for j in range(self.n)
            if blank[j] and seen[j] < UNEXCITED_FRACTION * (hi[j] - lo[j])
        ]

    def jacobian(self, x=None) -> np.ndarray:
        """Â in feature units, shape (m, n): at configuration ``x`` (default the current
        one) for an estimator whose Â depends on it (``needs_x``), else its one Â."""
        x = self.x if x is None else np.asarray(x, dtype=float)
        if x is not None and self.estimator.needs_x:
            A = np.array(self.estimator.jacobian_at(x))
        else:
            A = np.array(self.estimator.jacobian)
        return A * self.fscale[:, None]

    def switch(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        """Change method, handing over the current Â (and, for the parametric model, the
        current y); every row's next sample only records.  ValueError leaves it as it was."""
        y = None if np.isnan(self._y_latest).any() else self._y_latest * self.fscale
        handed = self.jacobian()
        new = self._build(method, handed, params, y=y)
        old, self.estimator = self.method, new
        self.A_start = handed  # its columns learned so far are not unknown again
        self.method, self.params = method, dict(params or {})
        for s in self.sensors.values():
            s.x_last = None
        self._x_whole = None
        self.switches += 1
        self._event("switched", None, f"{old} → {method}")
        return {"ok": True, "op": "switch", "from": old, "method": method}

    def reset(self, A0=None) -> dict[str, Any]:
        """Start the method afresh, from ``A0``: None (the last one: the scene's crude
        guess unless set), ``"zeros"`` (from scratch), or an m × n matrix in feature units;
        it becomes the A0 of later resets.  ValueError naming A0, and nothing changes,
        when it is neither."""
        A = self.A0
        if A0 is not None:
            if isinstance(A0, str):
                if A0 != "zeros":
                    raise ValueError(
                        f'A0: expected "zeros" or an {self.m}×{self.n} matrix, got {A0!r}'
                    )
                A = np.zeros((self.m, self.n))
            else:
                try:
                    A = np.array(A0, dtype=float)
                except (TypeError, ValueError):
                    A = None
                if A is None or A.shape != (self.m, self.n) or not np.isfinite(A).all():
                    raise ValueError(
                        f"A0: expected {self.m}×{self.n} finite numbers "
                        f"({', '.join(self.features)} × {', '.join(self.task)})"
                    )
        self.estimator, self.A0 = self._build(self.method, A, self.params), A
        self.A_start = A
        if A0 is not None:
            self.A0_source = "given"
        for s in self.sensors.values():
            s.x_last = None
        self.updates, self.sample_seq = 0, None
        self._y_latest[:] = np.nan
        self._x_whole = None
        self._event("reset", None, "requested")
        return {
            "ok": True,
            "op": "reset",
            "method": self.method,
            "A0": self.A0.tolist(),
            "A0_source": self.A0_source,
        }

    def explore(self, action: str, shape=None) -> dict[str, Any]:
        """The paper's exploration phase for a method with units (distributed, combined):
        ``"start"`` keeps every sample from now on; ``"finish"`` places the units on the
        poses visited since, by Kohonen's map, and refits them from those samples
        (``shape``: the units' lattice, default as now).  ValueError naming what is wrong
        (another method, no exploration under way, nothing kept), and nothing changes."""
        est = self.estimator
        if not est.can_place:
            placing = ", ".join(m for m, spec in estimation.METHODS.items() if spec.cls.can_place)
            raise ValueError(f"op: explore places units; {self.method} has none (use {placing})")
        if action == "start":
            est.begin_exploration()
            self._event("exploring", None, "keeping samples to place the units")
            return {"ok": True, "op": "explore", "action": "start"}
        if action == "finish":
            placed = est.place(shape)
            self._event("placed", None, f"{placed['units']} units on {placed['samples']} samples")
            return {"ok": True, "op": "explore", "action": "finish", **placed}
        raise ValueError(f'action: expected "start" or "finish", got {action!r}')

    # ---------------------------------------------------------- snapshot/state
    def snapshot(self) -> dict[str, Any]:
        """Everything a restarted service needs to carry on (msgpack-serialisable)."""
        return {
            "scene": self.scene_name,
            "features": self.features,
            "method": self.method,
            "params": self.params,
            "updates": self.updates,
            "estimator": self.estimator.state(),
            "calibrations": {k: s.calibration for k, s in self.sensors.items()},
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Carry on from :meth:`snapshot`; ValueError if it is for another scene."""
        if not isinstance(snap, dict):
            raise ValueError("snapshot: expected a dict from Fusion.snapshot()")
        if snap.get("scene") == self.scene_name and snap.get("features") != self.features:
            try:  # a snapshot of another of the scene's feature sets: adopt it
                fs = self.scene.feature_set(snap.get("features"))
            except (TypeError, ValueError):
                fs = None
            if fs is not None and list(fs.names) == snap.get("features"):
                self._set_features(fs)
        if snap.get("scene") != self.scene_name or snap.get("features") != self.features:
            raise ValueError(
                f"snapshot: for scene {snap.get('scene')!r} features {snap.get('features')}, "
                f"not {self.scene_name!r} {self.features}"
            )
        method = snap.get("method")
        if method is not None and method not in METHODS:
            raise ValueError(
                f"snapshot.method: expected one of {', '.join(METHODS)}, got {method!r}"
            )
        est = estimation.from_state(snap["estimator"])
        if (est.m, est.n) != (self.m, self.n):
            raise ValueError(f"snapshot: estimator is {est.m}×{est.n}, not {self.m}×{self.n}")
        # finite after scaling too: Â entries of 1.7e308 restored, and then every publish
        # failed on Inf (the estimator exited five times before the file was moved aside)
        with np.errstate(over="ignore", invalid="ignore"):
            A = np.asarray(
                est.jacobian_at(self.x) if est.needs_x and self.x is not None else est.jacobian
            )
            scaled = A * self.fscale[:, None]
        if not np.isfinite(scaled).all():
            raise ValueError("snapshot.estimator: its Jacobian is not finite in feature units")
        calibrations = snap.get("calibrations") or {}
        if (
            not isinstance(calibrations, dict)
            or len(calibrations) > self.MAX_SENSORS
            or not all(
                isinstance(k, str)
                and isinstance(v, str)
                and len(k) <= MAX_NAME
                and len(v) <= MAX_TEXT
                for k, v in calibrations.items()
            )
        ):
            raise ValueError(
                f"snapshot.calibrations: expected a map of at most {self.MAX_SENSORS} sensor "
                "ids to their calibration ids"
            )
        # The robot has moved since: no old sample is differenced with a new one.
        est.forget()
        self.estimator = est
        self.A_start = self.jacobian()
        self._x_whole = None
        for s in self.sensors.values():
            s.x_last = None
        self.method = snap.get("method", est.kind)
        self.params = dict(snap.get("params") or {})
        self.updates = int(snap.get("updates", 0))
        for k, cal in calibrations.items():
            new = k not in self.sensors
            self._track(k).calibration = cal
            if new:
                self.sensors[k].alive = False  # until it is heard from
        self._event("restored", None, f"snapshot with {self.updates} updates")

    def conflicts(self, now: float | None = None) -> dict[str, list[str]]:
        """Features that more than one live, fresh sensor sends: feature → [its owner,
        the others].  Only the owner's samples are used (the others stand by)."""
        now = self.clock() if now is None else now
        out = {}
        for r, name in enumerate(self.features):
            others = sorted(
                s.id
                for s in self.sensors.values()
                if s.id != self.owner[r] and name in s.names and not s.stale(now, self.stale_after)
            )
            if others and self.owner[r] is not None:
                out[name] = [self.owner[r], *others]
        return out

    def report(self) -> dict[str, Any]:
        """The ``estimator/state`` answer."""
        now = self.clock()
        est = self.estimator
        out: dict[str, Any] = {
            "method": self.method,
            "kind": est.kind,
            "scene": self.scene_name,
            "features": self.features,
            "names": self.task,
            "jacobian": self.jacobian().tolist(),
            "A0": self.A0.tolist(),
            "A0_source": self.A0_source,
            "unknown_columns": self.unknown_columns(),
            "exploring": getattr(est, "exploring", None),
            "updates": self.updates,
            "counters": est.counters,
            "t": self.t,
            "x": None if self.x is None else self.x.tolist(),
            "owners": dict(zip(self.features, self.owner, strict=True)),
            "conflicts": self.conflicts(now),
            "sensors": {k: s.report(now, self.stale_after) for k, s in self.sensors.items()},
            "events": list(self.events),
            "inflations": self.inflations,
            "switches": self.switches,
            "waiting": len(self.waiting),
        }
        extra = est.report(self.x)
        if isinstance(extra.get("parameters"), dict):
            # the model's parameters back in feature units (it learns in y / scale), and
            # what they stand for physically
            scale = dict(zip(self.features, self.fscale.tolist(), strict=True))
            params = {
                k: v * scale.get(k.split(".", 1)[0], 1.0) for k, v in extra["parameters"].items()
            }
            extra["parameters"] = params
            extra["physical"] = self.scene.physical(params, self.x)
            cov = getattr(est, "parameter_covariance", lambda: None)()
            if cov is not None and extra["physical"]:
                # their standard deviations, propagated from π̂'s covariance (back in
                # feature units: π̂ is learned in y / scale, row by row)
                names = list(params)
                d = np.array([scale.get(k.split(".", 1)[0], 1.0) for k in names])

                def physical(p, names=names):
                    return self.scene.physical(dict(zip(names, p, strict=True)), self.x)

                extra["physical_sd"] = propagated_sd(
                    physical, [params[k] for k in names], cov * np.outer(d, d)
                )
        out.update(extra)
        return out
