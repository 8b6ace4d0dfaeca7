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

Ownership.  One live sensor owns each feature row.  Another sensor with the same features
(a tracker swapped in for the camera) takes over when the owner goes (liveliness) or
falls silent (``stale_after``).  A takeover or an announced recalibration (a new
``calibration`` id) is a changed sensor: its rows forget their last sample (readings of
two calibrations are never differenced) and, for the Kalman method, their covariance is
inflated so the new mapping is learned fast.  Sustained high NIS does the same from inside
``KalmanBroyden``: an unannounced bump.
"""

from __future__ import annotations

import inspect
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sensorimotor import estimation
from sensorimotor.estimation import (
    AffineRegressor,
    Broyden,
    Distributed,
    Estimator,
    GradientDescent,
    KalmanBroyden,
    Parametric,
    grid_centres,
    ultrasound_regressor,
)

#: Method names the service takes, and what they build (see :func:`build`).
METHODS = ("broyden", "gradient", "kalman", "distributed", "parametric", "combined")


@dataclass
class SceneDefaults:
    """What the estimator and controller assume of a scene, before learning anything.

    Units: ``A0`` is in feature units; ``P0`` and ``Q`` are in scaled features (divided
    by ``feature_scale``).  ``A0`` is a crude guess, not the truth: the signs of the
    dominant couplings and their sizes to within a factor of 2–3 (what an integrator
    knows of how the robot bends the beam or presses the probe); the rest is zero.
    ``P0`` and ``Q`` are the diagonal, per task coordinate, of one row's prior and
    process-noise covariance (KalmanBroyden).
    ``box`` bounds the task-space region the distributed method tiles, about home.
    """

    features: tuple[str, ...]
    task: tuple[str, ...]
    A0: list[list[float]]
    P0: list[float]
    Q: list[float]
    target: list[float]
    box: tuple[list[float], list[float]]
    #: A typical working size of each feature's error.  The estimator learns in features
    #: divided by it (rows of comparable size, so one prior P0 fits every row), and the
    #: controller saturates the error in these units.
    feature_scale: tuple[float, ...] = ()
    #: Smallest ‖u‖ the secant methods learn from (smaller motions accumulate): below
    #: it the features' noise outweighs the motion's effect, and Â would be driven by noise.
    min_step: float = 1e-3


SCENE_DEFAULTS: dict[str, SceneDefaults] = {
    # truth at home ≈ [[-255, 1.9, -11, 3.9], [5.7, 0.5, 1.9, -1.2]]
    "beam": SceneDefaults(
        features=("kappa", "theta"),
        task=("px", "py", "pz", "pitch"),
        A0=[[-100.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, -0.5]],
        P0=[1e4, 1e4, 1e4, 1e2],
        Q=[10.0, 10.0, 10.0, 0.1],
        target=[-6.5, -0.3],
        box=([0.42, -0.08, 0.2, -0.55], [0.6, 0.08, 0.4, 0.75]),
        feature_scale=(1.0, 0.1),
        min_step=1e-3,
    ),
    # truth at home ≈ [[-4600, 0, 0, 0, 180, 0], [0, 0, -3500, 0, 0, 0], [0, 0, 0, 0, 0.87, 0]]
    "ultrasound": SceneDefaults(
        features=("mu", "phi", "omega"),
        task=("px", "py", "pz", "rx", "ry", "rz"),
        A0=[
            [-2000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1500.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 0.4, 0.0],
        ],
        P0=[1e6, 1e6, 1e6, 1e3, 1e3, 1e3],
        Q=[1e3, 1e3, 1e3, 1.0, 1.0, 1.0],
        target=[168.0, 12.0, -0.05],
        box=([0.45, -0.05, 0.085, -0.4, -0.4, -0.4], [0.55, 0.05, 0.112, 0.4, 0.4, 0.4]),
        feature_scale=(10.0, 2.0, 0.05),
        min_step=5e-4,
    ),
}


#: Constructor arguments the service sets itself, never from ``params``.
_OWN = {"self", "m", "n", "A0", "measurement_noise", "centres", "regressor", "pi0", "combined"}


def _params(method: str, given: dict[str, Any], defaults: dict[str, Any], cls) -> dict[str, Any]:
    """``defaults`` overridden by ``given``; ValueError naming any that ``cls`` does not
    take (the service's own extras, such as ``grid``, are in ``defaults``)."""
    allowed = (set(inspect.signature(cls).parameters) - _OWN) | set(defaults)
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(
            f"params: {', '.join(unknown)} not parameters of {method} "
            f"(expected some of {', '.join(sorted(allowed))})"
        )
    return {**defaults, **given}


def build(
    method: str,
    scene: SceneDefaults,
    A0,
    noise: np.ndarray,
    params: dict[str, Any] | None = None,
    x=None,
    y=None,
) -> Estimator:
    """An estimator for ``method``, starting from the Jacobian ``A0`` (m, n).

    ``noise`` is the measurement variance per feature (KalmanBroyden's default);
    ``params`` overrides the method's own defaults (ValueError naming an unknown one);
    ``x`` and ``y`` (the configuration and features now) seed the parametric model so that
    L(x)π = y and ∂(Lπ)/∂x = A0.
    """
    A0 = np.asarray(A0, dtype=float)
    m, n = A0.shape
    params = dict(params or {})
    if method == "broyden":
        p = _params(method, params, {"gain": 0.3, "min_step": scene.min_step}, Broyden)
        return Broyden(m, n, A0=A0, **p)
    if method == "gradient":
        p = _params(method, params, {"rate": 100.0, "min_step": scene.min_step}, GradientDescent)
        return GradientDescent(m, n, A0=A0, **p)
    if method == "kalman":
        p = _params(
            method,
            params,
            {
                "order": 1,
                "P0": list(scene.P0),
                "process_noise": list(scene.Q),
                "inflate_after": 3,
                "gate_probability": 0.9999,
                "feature_process_noise": 0.0,
            },
            KalmanBroyden,
        )
        for k in ("P0", "process_noise"):
            if isinstance(p[k], list):
                p[k] = np.diag(np.asarray(p[k], dtype=float))
        return KalmanBroyden(m, n, measurement_noise=noise, A0=A0, **p)
    if method in ("distributed", "combined"):
        p = _params(
            method,
            params,
            {"grid": 3, "rate": 0.5, "instant_gain": 0.3, "min_step": scene.min_step},
            Distributed,
        )
        lo, hi = (np.asarray(b, dtype=float) for b in scene.box)
        centres = grid_centres(lo, hi, [int(p.pop("grid"))] * n)
        if method == "distributed":
            p.pop("instant_gain")
        return Distributed(centres, m, A0=A0, combined=method == "combined", **p)
    if method == "parametric":
        p = _params(method, params, {"rate": 1.0, "window": 50}, Parametric)
        # The scene's structure: which coordinates each feature depends on (the
        # ultrasound model: Hooke's law for φ, ω from the rotation); else all of them.
        if tuple(scene.features) == tuple(ultrasound_regressor().features):
            reg = ultrasound_regressor()
        else:
            reg = AffineRegressor(n, [range(n)] * m, features=list(scene.features))
        # π per feature: [offset, A_i,S_i], the offset making L(x)π = y now.
        x = np.zeros(n) if x is None else np.asarray(x, dtype=float)
        y = A0 @ x if y is None else np.asarray(y, dtype=float)
        pi0 = np.concatenate(
            [[y[i] - A0[i, S] @ x[S], *A0[i, S]] for i, S in enumerate(reg.inputs)]
        )
        return Parametric(reg, pi0, **p)
    raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")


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
    alive: bool = True
    last_t: float | None = None  # sim time of its last features
    last_seq: int = -1  # state_seq of its last features
    last_wall: float | None = None  # monotonic time of its last features
    x_last: np.ndarray | None = None  # x at its last observation
    counts: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(
            (
                "messages",
                "updates",
                "recorded",
                "skipped",
                "rejected",
                "lost",
                "standby",
                "unpaired",
                "out_of_order",
                "unknown_features",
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
            **self.counts,
        }


@dataclass
class FeatureSample:
    """One decoded features message, as the fusion needs it."""

    sensor: str
    t: float
    state_seq: int
    names: list[str]
    y: np.ndarray | None
    sigma: np.ndarray
    calibration: str
    reason: str | None = None


class Fusion:
    """Sensor features + robot states → one online Jacobian estimate.

    Parameters
    ----------
    scene : str
        Scene name (its :data:`SCENE_DEFAULTS` give features, task names, A0, P0, Q).
    method : str
        One of :data:`METHODS`.
    params : dict, optional
        The method's own parameters.
    A0 : array_like, optional
        Initial Jacobian (default: the scene's crude guess).
    stale_after : float
        Wall seconds without features after which a sensor is stale.
    pair_timeout : float
        Wall seconds a message waits for its robot state.
    history : int
        Robot states kept for pairing.
    """

    def __init__(
        self,
        scene: str,
        method: str = "kalman",
        params: dict[str, Any] | None = None,
        A0=None,
        stale_after: float = 1.0,
        pair_timeout: float = 2.0,
        history: int = 4096,
        clock=time.monotonic,
    ):
        if scene not in SCENE_DEFAULTS:
            raise ValueError(f"scene: expected one of {sorted(SCENE_DEFAULTS)}, got {scene!r}")
        self.scene_name = scene
        self.scene = SCENE_DEFAULTS[scene]
        self.features = list(self.scene.features)
        self.task = list(self.scene.task)
        self.m, self.n = len(self.features), len(self.task)
        A0 = self.scene.A0 if A0 is None else A0
        self.A0 = np.asarray(A0, dtype=float)
        if self.A0.shape != (self.m, self.n):
            raise ValueError(f"A0: expected shape ({self.m}, {self.n}), got {self.A0.shape}")
        self.stale_after, self.pair_timeout = float(stale_after), float(pair_timeout)
        # The estimator works in scaled features y / s (see SceneDefaults.feature_scale).
        self.fscale = np.asarray(self.scene.feature_scale, dtype=float)
        self.clock = clock
        # measurement variance per row (scaled): the owner's declared σ², 1e-4 until known
        self.noise = np.full(self.m, 1e-4)
        self.x: np.ndarray | None = None
        self.t: float | None = None
        self.method = method
        self.params = dict(params or {})
        self.estimator = self._build(method, self.A0, self.params)
        self.states: OrderedDict[int, tuple[float, np.ndarray]] = OrderedDict()
        self.history = int(history)
        self.sensors: dict[str, SensorTrack] = {}
        self.owner: list[str | None] = [None] * self.m
        self.events: deque[dict[str, Any]] = deque(maxlen=200)
        self.waiting: deque[tuple[float, FeatureSample]] = deque()
        self.updates = 0
        self.switches = 0
        self.inflations = 0
        self._y_latest = np.full(self.m, np.nan)  # whole-vector methods: latest y per row
        self._y_fresh = np.zeros(self.m, dtype=bool)  # ... measured since the last use
        self._x_whole: np.ndarray | None = None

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
            # The sim restarted (seq went back): the old history no longer applies.
            self.states.clear()
            for s in self.sensors.values():
                s.x_last, s.last_seq = None, -1
            self.estimator.forget()
            self._x_whole = None
            self._event("sim-restart", None, f"robot state seq went back to {seq}")
        self.states[seq] = (float(t), x)
        while len(self.states) > self.history:
            self.states.popitem(last=False)
        self.x, self.t = x, float(t)
        return self.retry()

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
            self.sensors[sensor] = SensorTrack(sensor)
            self._event("sensor-appeared", sensor, "first seen")
        return self.sensors[sensor]

    def on_alive(self, sensor: str, alive: bool) -> None:
        """Liveliness of ``alive/<sensor>``: a sensor that goes releases its rows."""
        tr = self._track(sensor)
        if tr.alive != alive:
            self._event("sensor-alive" if alive else "sensor-gone", sensor, "liveliness")
        tr.alive = alive  # a sensor that is not alive is stale: its rows can be taken

    def on_info(self, sensor: str, info: dict[str, Any]) -> None:
        """A sensor's announcement (``sensors/<id>/info``)."""
        tr = self._track(sensor)
        tr.kind = info.get("kind") or info.get("modality")
        cal = info.get("calibration")
        cal = cal.get("id") if isinstance(cal, dict) else cal
        if isinstance(cal, str):
            self._calibration(tr, cal)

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
        inflated = isinstance(self.estimator, KalmanBroyden)
        if inflated:
            self.estimator.inflate(rows)
            self.inflations += 1
        self._event(what, tr.id, why, rows=list(rows), inflated=inflated)

    def _event(self, what: str, sensor: str | None, why: str, **extra) -> None:
        self.events.append({"event": what, "sensor": sensor, "why": why, "t": self.t, **extra})

    # --------------------------------------------------------------- features
    def on_features(self, fs: FeatureSample) -> dict[str, Any] | None:
        """One features message; returns what it did (None if it only waits)."""
        tr = self._track(fs.sensor)
        tr.counts["messages"] += 1
        tr.alive = True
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

    def _apply(self, fs: FeatureSample) -> dict[str, Any]:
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
        if isinstance(est, Parametric | Distributed):
            # Whole-vector methods: one observation of every row's latest value, once
            # each row has been measured again since the last one, at the newest state
            # among them (rows from sensors of equal rates then come from one state;
            # a slower sensor's rows are as old as its last message).
            self._y_latest[r] = y
            self._y_fresh[r] = True
            if np.isnan(self._y_latest).any() or not self._y_fresh.all():
                tr.counts["recorded"] += 1
                return {"sensor": fs.sensor, "status": "recorded"}
            self._y_fresh[:] = False
            u = _motion(x, self._x_whole)
            self._x_whole = x
            upd = est.observe(u, self._y_latest.copy(), x=x)
        else:
            u = _motion(x, tr.x_last)
            tr.x_last = x
            upd = est.observe(u, y, x=x, rows=r, noise=var)
        # recorded / updated / skipped / rejected
        tr.counts["updates" if upd.status == "updated" else upd.status] += 1
        if upd.status == "updated":
            self.updates += 1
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
        return build(method, self.scene, A / s[:, None], self.noise, params, x=self.x, y=ys)

    def jacobian(self) -> np.ndarray:
        """Â in feature units, at the current configuration, shape (m, n)."""
        if self.x is not None and self.estimator.needs_x:
            A = np.array(self.estimator.jacobian_at(self.x))
        else:
            A = np.array(self.estimator.jacobian)
        return A * self.fscale[:, None]

    def switch(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        """Change method, handing over the current Â (and, for the parametric model, the
        current y); every row's next sample only records.  ValueError leaves it as it was."""
        y = None if np.isnan(self._y_latest).any() else self._y_latest * self.fscale
        new = self._build(method, self.jacobian(), params, y=y)
        old, self.estimator = self.method, new
        self.method, self.params = method, dict(params or {})
        for s in self.sensors.values():
            s.x_last = None
        self._x_whole = None
        self.switches += 1
        self._event("switched", None, f"{old} → {method}")
        return {"ok": True, "op": "switch", "from": old, "method": method}

    def reset(self) -> dict[str, Any]:
        self.estimator = self._build(self.method, self.A0, self.params)
        for s in self.sensors.values():
            s.x_last = None
        self.updates = 0
        self._y_latest[:] = np.nan
        self._x_whole = None
        self._event("reset", None, "requested")
        return {"ok": True, "op": "reset", "method": self.method}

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
        if snap.get("scene") != self.scene_name or snap.get("features") != self.features:
            raise ValueError(
                f"snapshot: for scene {snap.get('scene')!r} features {snap.get('features')}, "
                f"not {self.scene_name!r} {self.features}"
            )
        est = estimation.from_state(snap["estimator"])
        if (est.m, est.n) != (self.m, self.n):
            raise ValueError(f"snapshot: estimator is {est.m}×{est.n}, not {self.m}×{self.n}")
        # The robot has moved since: no old sample is differenced with a new one.
        est.forget()
        self.estimator = est
        self._x_whole = None
        for s in self.sensors.values():
            s.x_last = None
        self.method = snap.get("method", est.kind)
        self.params = dict(snap.get("params") or {})
        self.updates = int(snap.get("updates", 0))
        for k, cal in (snap.get("calibrations") or {}).items():
            self._track(k).calibration = cal
            self.sensors[k].alive = False  # until it is heard from
        self._event("restored", None, f"snapshot with {self.updates} updates")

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
            "updates": self.updates,
            "counters": est.counters,
            "t": self.t,
            "x": None if self.x is None else self.x.tolist(),
            "owners": dict(zip(self.features, self.owner, strict=True)),
            "sensors": {k: s.report(now, self.stale_after) for k, s in self.sensors.items()},
            "events": list(self.events),
            "inflations": self.inflations,
            "switches": self.switches,
            "waiting": len(self.waiting),
        }
        if isinstance(est, KalmanBroyden):
            out["covariance"] = est.covariance_summary()
        if isinstance(est, Distributed):
            out["units"] = {
                "centres": est.centres.tolist(),
                "jacobians": est.units.tolist(),
                "winner": None if self.x is None else int(est.winner(self.x)),
            }
        if isinstance(est, Parametric):
            out["parameters"] = est.parameters.tolist()
        return out
