"""The estimator service: sensors' features + robot states → Â, on Zenoh.

    python -m services.estimator.main --scene beam --method kalman
    python -m services.estimator.main --scene ultrasound --snapshot /data/estimator.msgpack

- subscribes to ``sensors/*/features`` and ``robot/state``; pairs them by sim time
  (``state_seq``) in :class:`sensorimotor.logic.fusion.Fusion`;
- publishes ``estimator/jacobian`` on every update and every new robot state (and a
  heartbeat while idle);
- answers ``estimator/state`` (msgpack, ``?format=json``; ``?x=0.5,0,0.2,0`` adds
  ``"at"``, Â at that configuration: the distributed units' own there) and
  ``estimator/control``:
  ``{"op": "reset"}``, ``{"op": "switch", "method": "broyden", "params": {...}}``,
  ``{"op": "save", "path": name}``, ``{"op": "load", "path": name}`` (a name in the
  snapshot folder, the configured snapshot's; none: that snapshot),
  ``{"op": "explore", "action": "start" | "finish", "shape": [...]}`` (the distributed
  units' exploration phase: keep samples, then place the units on the poses visited);
- follows sensors through ``alive/*`` and ``sensors/<id>/info``;
- saves a snapshot every ``snapshot_every`` s to ``snapshot`` and reloads it at start.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from pathlib import Path
from typing import Any

import zenoh

from sensorimotor import config, defaults, keys, scenes
from sensorimotor.config import BusSettings
from sensorimotor.estimation import load_state, save_state
from sensorimotor.keys import Keys
from sensorimotor.logic.fusion import METHODS, Fusion, Pairing
from sensorimotor.logic.ingest import Ingest
from sensorimotor.logic.roster import sensors_argument, stack_sensors
from sensorimotor.logic.simlock import ForeignSim
from sensorimotor.messages import (
    INPUT_ERRORS,
    check_request,
    configuration_parameter,
    encode,
    query_parameter,
)
from sensorimotor.probation import Probation
from sensorimotor.scenes import SCENES, scene_class
from sensorimotor.transport.bus import RateLimitedLog, run_and_exit
from sensorimotor.transport.service import Endpoints, name_of, request_of, serve

log = logging.getLogger("estimator")
#: A snapshot's name in the snapshot folder: no separator, no leading dot (so no "..").
SNAPSHOT_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")
_D = defaults.ESTIMATOR

#: Services whose liveliness tokens are not sensors.


#: The settings' ranges (seconds), beside the pairing's (fusion.PAIRING_BOUNDS).
BOUNDS = {
    "heartbeat": (1e-2, 60.0),
    "snapshot_every": (0.1, 3600.0),
}


@dataclasses.dataclass
class EstimatorSettings:
    """Settings of the estimator service ([bus] and the top level).

    Attributes
    ----------
    scene : str
        Scene: its features, task coordinates and crude initial guess A0.
    method : str
        broyden, gradient, kalman, distributed, parametric or combined.
    method_params : dict
        The method's own parameters (e.g. ``{"gain": 0.5}`` for broyden).  Not
        ``params``: that is the sim's (the scene's parameters), and one variable,
        ``SENSORIMOTOR_PARAMS``, meant both (``{"window": 1e8}`` stopped the sim).
    A0 : list of lists, optional
        Initial Jacobian (m × n); default the scene's crude guess.
    stale_after : float
        Seconds without features after which a sensor is stale (and replaceable).
    pair_timeout : float
        Seconds a features message waits for its robot state.
    seq_window : int
        Robot states a sample's ``state_seq`` may lag the newest (it may lead by one).
    history : int
        Robot states kept for pairing (a sample of a state older than these is unpaired).
    announced_only : bool
        Use a sensor's features only once it holds its liveliness token and has
        answered its info query (a client that merely publishes on a sensor's key is
        not a sensor).
    heartbeat : float
        Seconds between Jacobian publications while neither an update nor a new robot
        state happens (each new state gets one, so that the controller can tell the
        Jacobian's age in control periods).
    snapshot : str
        Snapshot file ("" for none); reloaded at start when it exists.
    snapshot_every : float
        Seconds between snapshots.
    motion : str
        ``command``: motion from the commanded pose x_target (the position interface's
        x_{t+1} = x_t + u_t); ``measured``: from the measured pose x.
    sensors : list of str, optional
        The sensors that are part of the stack (sensorimotor.logic.roster): only they
        are adopted, and others join by the ``adopt`` op; default the scene's sensor
        services.
    """

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    method: str = _D["method"]
    method_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    A0: list[list[float]] | None = None
    # (the pairing's: logic.fusion.Pairing holds their defaults and checks)
    stale_after: float = Pairing.stale_after
    pair_timeout: float = Pairing.pair_timeout
    seq_window: int = Pairing.seq_window
    announced_only: bool = Pairing.announced_only
    history: int = Pairing.history
    heartbeat: float = _D["heartbeat"]
    snapshot: str = ""
    snapshot_every: float = _D["snapshot_every"]
    motion: str = "command"
    sensors: list[str] | None = None

    def __post_init__(self):
        Pairing.of(self)  # (the pairing's settings: their checks are Pairing's)
        config.check_bounds(self, BOUNDS)
        if self.motion not in ("command", "measured"):
            raise ValueError(f"motion: expected command or measured, got {self.motion!r}")
        scene_class(self.scene)  # a known scene, or a ValueError naming it
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {self.method!r}")


#: This service's settings (``sensorimotor up`` checks the environment against them).
Settings = EstimatorSettings


class EstimatorService:
    def __init__(self, settings: EstimatorSettings, session):
        self.settings = settings
        self.keys = Keys(settings.bus.robot)
        self.fusion = Fusion(
            settings.scene,
            settings.method,
            settings.method_params,
            settings.A0,
            Pairing.of(settings),
        )
        self.ingest = Ingest(
            self.fusion,
            self.keys,
            settings.motion,
            settings.bus.stack,
            sensors=stack_sensors(settings.scene, settings.sensors),
        )
        self._tokens: set[str] = set()  # sensors' tokens alive now, members or not
        self.ep = Endpoints(session, logger=log)
        self.seq = 0
        self.rejected = {"features": 0, "state": 0, "foreign": 0}
        self._bad = RateLimitedLog(log)
        self._asked: dict[str, float] = {}  # sensor → when its info was last asked
        self._last_pub = 0.0
        self._new_state, self._state_seq = False, None  # a robot state since the last publish
        self._last_snap = time.monotonic()
        self.snapshots = {"saved": 0, "loaded": 0, "path": settings.snapshot or None}
        self.errors = 0  # faults of the loop's own (each logged, rate-limited; it goes on)
        self._faults = RateLimitedLog(log)
        self._last_save = float("-inf")  # of a save op (a quota in time)
        self.trial = Probation(settings.snapshot) if settings.snapshot else None
        if self.trial is not None:
            snapshot = settings.snapshot
            restored, why = self.trial.restore(lambda: self.fusion.restore(load_state(snapshot)))
            if restored:
                self.snapshots["loaded"] += 1
                log.info(
                    "restored %s: %s, %d updates", snapshot, self.fusion.method, self.fusion.updates
                )
            elif why:  # moved aside: the estimator starts fresh
                log.warning("snapshot %s: %s; starting fresh", snapshot, why)

    def _snapshot_file(self, name) -> Path:
        """The snapshot ``name`` (None: the configured one) in the snapshot folder, the
        configured snapshot's own; ValueError for anything else: an absolute path, a
        separator, ``..`` (a save once wrote outside it, and a load's error told which
        files exist elsewhere)."""
        if not self.settings.snapshot:
            raise ValueError("path: no snapshot folder is configured (set snapshot)")
        if name is None:
            return Path(self.settings.snapshot)
        if not isinstance(name, str) or not SNAPSHOT_NAME.fullmatch(name):
            shown = repr(name)[:80]
            raise ValueError(
                "path: expected a snapshot's name in the snapshot folder (letters, digits, "
                f"'.', '_', '-', not starting with '.'), got {shown}"
            )
        return Path(self.settings.snapshot).parent / name

    def declare(self) -> None:
        k, ep = self.keys, self.ep
        ep.subscribe(k.robot_state, self.on_state)
        ep.subscribe(k.all_features, self.on_features)
        ep.liveliness(k.all_alive, self.on_alive)
        ep.queryable(
            k.estimator_state, lambda q: self.report(at=query_parameter(q.parameters, "x"))
        )
        ep.queryable(k.estimator_control, lambda q: self.control(request_of(q)))
        self._pub = ep.publisher(k.estimator_jacobian)
        ep.token(k.alive("estimator"))

    # ---------------------------------------------------------------- inputs
    def _foreign(self, exc: ForeignSim) -> bool:
        """Another sim's message: counted, and logged once for each such sim."""
        self.rejected["foreign"] += 1
        if exc.first:
            log.warning("%s: refused, and counted in estimator/state's 'sim'", exc)
        return False

    def on_state(self, sample) -> bool:
        try:
            out, seq = self.ingest.state(sample.payload.to_bytes())
        except ForeignSim as exc:
            return self._foreign(exc)
        except INPUT_ERRORS as exc:
            self.rejected["state"] += 1
            self._bad.warning("rejected robot state #%d: %.200s", self.rejected["state"], exc)
            return False
        self._new_state |= seq != self._state_seq
        self._state_seq = seq
        return bool(out)

    def on_features(self, sample) -> bool:
        try:
            out = self.ingest.features(sample.key_expr, sample.payload.to_bytes())
            sensor = self.keys.sensor_of(sample.key_expr)
            tr = self.fusion.sensors.get(sensor)
            if tr is not None and tr.alive:  # (not every id that publishes: a flood of them)
                self._ask_info(sensor)
        except ForeignSim as exc:
            return self._foreign(exc)
        except INPUT_ERRORS as exc:
            self.rejected["features"] += 1
            self._bad.warning("rejected features #%d: %.200s", self.rejected["features"], exc)
            return False
        return bool(out and out["status"] == "updated")

    def _ask_info(self, sensor: str) -> None:
        """Ask a sensor for its info: once, and again every 2 s while it has not
        answered (its features are not used until it has: ``announced_only``)."""
        tr = self.fusion.sensors.get(sensor)
        if tr is not None and tr.informed:
            return
        now = time.monotonic()
        if now - self._asked.get(sensor, float("-inf")) > 2.0:
            self._asked[sensor] = now
            self.ep.get(self.keys.sensor_info(sensor), self.on_info, context=sensor)

    def on_alive(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        alive = sample.kind == zenoh.SampleKind.PUT
        if name == "sim" and not alive:
            self.ingest.lock.gone()  # a restarted sim (a new boot) is followed at once
        if alive and len(self._tokens) < 256:
            self._tokens.add(name)  # (an adopt op takes a sensor alive already)
        elif not alive:
            self._tokens.discard(name)
        if not self.ingest.alive(name, alive):
            return
        log.info("sensor %s %s", name, "appeared" if alive else "went away")
        if alive:
            self._asked.pop(name, None)  # a new instance: ask again
            if name in self.fusion.sensors:
                self.fusion.sensors[name].informed = False
            self._ask_info(name)

    def on_info(self, item) -> None:
        sensor, reply = item
        if reply.ok is None:
            return
        before = self.fusion.features
        try:
            self.ingest.info(sensor, reply.ok.payload.to_bytes())
        except INPUT_ERRORS as exc:
            log.warning("sensor %s: unreadable info: %.200s", sensor, exc)
            return
        if self.fusion.features != before:
            log.info("features %s → %s (%s announces them)", before, self.fusion.features, sensor)

    # --------------------------------------------------------------- outputs
    def publish(self) -> None:
        f = self.fusion
        self.seq += 1
        self._pub.put(
            encode(
                "jacobian",
                t=f.t or 0.0,
                seq=self.seq,
                source="estimator",
                method=f.method,
                features=f.features,
                names=f.task,
                jacobian=f.jacobian(),
                updates=f.updates,
                unknown=f.unknown_columns(),
                state_seq=next(reversed(f.states)) if f.states else None,
                sample_seq=f.sample_seq,
                boot=self.ingest.lock.boot,
            )
        )
        self._last_pub = time.monotonic()
        self._new_state = False

    def report(self, at: str | None = None) -> dict[str, Any]:
        """The ``estimator/state`` reply; with ``at`` (the query's ``x=`` selector
        parameter, n comma-separated numbers in task units) also ``"at"``: Â there, in
        feature units (the distributed units' own at x, a global method's one Â).
        ValueError naming ``x`` for a bad one: nothing changes."""
        f, s = self.fusion, self.settings
        x = configuration_parameter(at, f.n)
        where = {}
        if x is not None:
            where["at"] = {"x": x.tolist(), "jacobian": f.jacobian(x).tolist()}
            if hasattr(f.estimator, "winner"):  # the unit that holds it
                where["at"]["unit"] = int(f.estimator.winner(x))
        return {
            **f.report(),
            **where,
            # what a replay needs to run this estimator again (sensorimotor replay)
            "settings": {
                "method": f.method,
                "params": dict(f.params),
                "A0": s.A0,
                "motion": s.motion,
                **dataclasses.asdict(f.pairing),
                "sensors": self.ingest.roster.members,
            },
            "roster": self.ingest.roster.report(),
            "rejected_messages": dict(self.rejected),
            "errors": self.errors,
            "sim": self.ingest.lock.report(),
            # (on_trial: the snapshot restored at start is not trusted yet; a start
            # that does not survive it moves it aside, sensorimotor.probation)
            "snapshots": {**self.snapshots, "on_trial": bool(self.trial and self.trial.on_trial)},
            "overruns": self.ep.overruns,
            "oversized": self.ep.oversized,
        }

    #: The ops of ``estimator/control`` and the fields each takes.
    OPS = keys.ops("estimator/control")

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        op = check_request(request, self.OPS)
        if op == "reset":
            out = self.fusion.reset(request.get("A0"))
        elif op == "switch":
            method = request.get("method")
            if method not in METHODS:
                raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
            params = request.get("params") or {}
            if not isinstance(params, dict):
                raise ValueError("params: expected a map of the method's parameters")
            out = self.fusion.switch(method, params)
        elif op == "explore":
            out = self.fusion.explore(request.get("action"), request.get("shape"))
        elif op == "adopt":  # an operator's swap: this sensor is part of the stack now
            sensor = request.get("sensor")
            new = self.ingest.roster.adopt(sensor)
            if new and sensor in self._tokens:  # alive already: take it as it is
                self.ingest.alive(sensor, True)
                self._ask_info(sensor)
            out = {"ok": True, "op": "adopt", "sensor": sensor, "new": new}
        elif op in ("save", "load"):
            path = str(self._snapshot_file(request.get("path")))
            if op == "save":
                self.save_named(Path(path))
            else:
                try:
                    self.fusion.restore(load_state(path))
                except OSError as exc:
                    raise ValueError(
                        f"path: no readable snapshot named {Path(path).name!r} in the "
                        "snapshot folder"
                    ) from exc
                except INPUT_ERRORS as exc:
                    if isinstance(exc, ValueError):
                        raise
                    raise ValueError(f"path: not a snapshot ({type(exc).__name__})") from exc
                self.snapshots["loaded"] += 1
            out = {"ok": True, "op": op, "path": path, "updates": self.fusion.updates}
        log.info("control: %s", {k: v for k, v in out.items() if k != "A0"})
        self.publish()
        return out

    #: A save op's quota: at most one a second, and at most this many snapshots in the
    #: folder (40 saves once wrote 211 MB in 12 s).
    MAX_SAVED, SAVE_INTERVAL = 32, 1.0

    def save_named(self, path: Path) -> None:
        """A save op's snapshot, within the quota; ValueError saying which limit."""
        now = time.monotonic()
        if now - self._last_save < self.SAVE_INTERVAL:
            raise ValueError(f"path: at most one save a {self.SAVE_INTERVAL:g} s; ask again later")
        folder = path.parent
        kept = [p for p in folder.glob("*") if p.is_file() and not p.name.startswith(".")]
        if not path.exists() and len(kept) >= self.MAX_SAVED:
            raise ValueError(
                f"path: the snapshot folder holds {len(kept)} files, the most it may; "
                "remove some, or save over one"
            )
        if path.is_symlink():
            raise ValueError(f"path: {path.name!r} is a symbolic link; not written through")
        self._last_save = now
        self.save(str(path))

    def save(self, path: str) -> None:
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            save_state(self.fusion.snapshot(), path)
        except OSError as exc:
            raise ValueError(f"path: cannot write {path}: {exc}") from exc
        self.snapshots["saved"] += 1
        self._last_snap = time.monotonic()

    # ------------------------------------------------------------------ loop
    def run(self, stop) -> None:
        s = self.settings
        while not stop.is_set():
            updated = False
            for handler, item in self.ep.drain(timeout=0.05):
                try:
                    # (on_state and on_features say whether the estimate moved)
                    updated |= handler(item) is True
                except Exception as exc:  # every input inside the error boundary
                    self._fault(name_of(handler), exc)
            now = time.monotonic()
            try:
                if updated or self._new_state or now - self._last_pub > s.heartbeat:
                    self.publish()
                self.fusion.retry()
            except Exception as exc:  # a fault of ours must not end the loop
                self._fault("publish", exc)
            if s.snapshot and now - self._last_snap > s.snapshot_every:
                try:
                    self.save(s.snapshot)
                except ValueError as exc:
                    log.warning("snapshot: %s", exc)
                    self._last_snap = now
            if self.trial is not None:
                self.trial.tick()

    def _fault(self, where: str, exc: Exception) -> None:
        """A fault in the loop's own work (not a bad input's, which is refused where it
        comes in): counted, logged (rate-limited), and the loop goes on."""
        self.errors += 1
        self._faults.warning("%s: %s: %.200s", where, type(exc).__name__, exc)

    def describe(self) -> str:
        f = self.fusion
        return (
            f"{f.method} on {self.settings.scene}: features {f.features}, task {f.task}, "
            f"snapshot {self.settings.snapshot or 'off'}"
        )

    def summary(self) -> str:
        return f"{self.fusion.updates} updates, {self.fusion.inflations} inflations"

    def close(self) -> None:
        if self.trial is not None:
            self.trial.passed()  # it ran, and stops in order: trusted
        if self.settings.snapshot:
            try:
                self.save(self.settings.snapshot)
            except ValueError as exc:
                log.warning("final snapshot: %s", exc)
        self.ep.undeclare()


def parse(argv=None) -> EstimatorSettings:
    ap = config.service_arguments("sensorimotor estimator", SCENES)
    ap.add_argument("--method", choices=METHODS)
    ap.add_argument("--snapshot", help="snapshot file, reloaded at start")
    ap.add_argument("--snapshot-every", type=float)
    ap.add_argument("--stale-after", type=float)
    sensors_argument(ap)
    a = ap.parse_args(argv)
    return config.load(
        EstimatorSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "method": a.method,
            "snapshot": a.snapshot,
            "snapshot_every": a.snapshot_every,
            "stale_after": a.stale_after,
            "sensors": a.sensors,
        },
        service="estimator",
    )


def main(argv=None) -> int:
    return serve("estimator", parse, EstimatorService, argv)


if __name__ == "__main__":
    run_and_exit(main)
