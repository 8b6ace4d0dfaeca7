"""The controller service: features + Â → u = −λ Â⁺ sat(y − y*), on ``robot/command``.

    python -m services.controller.main --scene beam --gain 0.3
    python -m services.controller.main --scene ultrasound --target 160,12,-0.05

- subscribes to ``sensors/*/features``, ``estimator/jacobian`` and ``robot/state``; acts
  once per robot state, as soon as every feature has been measured at that state (or
  after ``lockstep_wait`` s in lockstep, ``realtime_wait`` s in realtime, with the
  latest), so each command answers the state it follows; the command's ``t`` is that
  state's sim time;
- ``controller/target``: a put of ``{"target": [...]}`` (JSON or msgpack) sets y*; a
  query reads it, or sets it when it carries a payload (and answers errors);
- ``controller/state`` (``?format=json``): target, features, error_norm, status, gains;
- ``controller/control``: ``{"gain": .., "limit": .., "damping": ..}`` at run time (op
  ``gains``, the default); ``{"op": "explore", "poses": 6, "amplitude": 0.05, "step":
  0.05, "seed": 0}`` tours the workspace for the estimator's exploration (``"cancel":
  true`` ends a tour);
- holds (commands zero) when features or the Jacobian are stale or a feature is lost;
  after ``recover_after`` states with a feature lost it goes back to the last pose where
  every feature was measured (status ``recovering``, see :mod:`sensorimotor.logic.servo`);
  pinned at a workspace bound without progress, it probes inwards (``probe_after``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

import numpy as np
import zenoh

from sensorimotor import config, defaults, keys, scenes
from sensorimotor.config import BusSettings
from sensorimotor.estimation import load_state, save_state
from sensorimotor.keys import NOT_SENSORS, Keys
from sensorimotor.logic.roster import Roster, sensors_argument, stack_sensors
from sensorimotor.logic.servo import Servo
from sensorimotor.logic.simlock import ForeignSim, SimLock
from sensorimotor.messages import (
    INPUT_ERRORS,
    Features,
    MessageError,
    check_request,
    decode,
    encode,
    parse_request,
)
from sensorimotor.probation import Probation
from sensorimotor.scenes import SCENES, scene_class
from sensorimotor.transport.bus import RateLimitedLog, run_and_exit
from sensorimotor.transport.service import Endpoints, name_of, request_of, serve

log = logging.getLogger("controller")
_D = defaults.CONTROLLER


@dataclasses.dataclass
class ControllerSettings:
    """Settings of the controller service.

    Attributes
    ----------
    scene : str
        Scene: features, task coordinates, the default target and error scale.
    target : list of float, optional
        y*; default the scene's reachable default target.
    gain, limit, damping : float
        λ, the saturation of the scaled error (none: no saturation), damped least
        squares μ (:mod:`sensorimotor.defaults` says why 1e-3).
    stale_after : float
        Seconds after which features or the Jacobian are stale (hold).
    stale_periods : int
        Control periods (robot states) after which they are stale (hold): the robot
        stops within this many periods of losing the estimator or a sensor.
    announced_only : bool
        Use a sensor's features only while it holds its liveliness token.
    converged_fraction : float
        ‖e‖/‖e₀‖ below which the status is converged.
    tolerance : list of float, optional
        Per feature, in its units, |yᵢ − yᵢ*| within which the target is reached (the
        absolute test; default 3 × each feature's declared σ).
    stall_after : int
        Actions without 1% progress after which the reason says ``no progress``.
    state_file : str
        Where the controller keeps the targets it was given, so that a restart servoes
        to them, not to the default ("" for nowhere); a file it cannot read is moved
        aside (``<name>.bad-<time>``) and the defaults apply.
    lockstep_wait, realtime_wait : float
        Seconds to wait for features of the latest state before acting with the latest
        there are, in lockstep and in realtime mode.
    recover_after : int
        Robot states with a feature lost before the robot goes back to the last pose
        where every feature was measured (0: hold until it comes back).
    probe_after, probe_fraction : int, float
        Actions pinned at a workspace bound without progress before one probe inwards,
        and its step as a fraction of the box (0: never probe; see
        :mod:`sensorimotor.logic.servo`).
    explore_fraction, explore_tries, explore_wait : float, int, int
        The probe of a column of Â that is unknown (exactly zero), as a fraction of the
        box, how many doubling probes it gets (0: never explore), and the actions
        between rounds of them.
    sensors : list of str, optional
        The sensors that are part of the stack (sensorimotor.logic.roster): only their
        features are used, and others join by the ``adopt`` op; default the scene's
        sensor services.
    """

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    target: list[float] | None = None
    gain: float = _D["gain"]
    limit: float | None = _D["limit"]
    damping: float = _D["damping"]
    stale_after: float = _D["stale_after"]
    stale_periods: int = _D["stale_periods"]
    announced_only: bool = _D["announced_only"]
    converged_fraction: float = _D["converged_fraction"]
    tolerance: list[float] | None = None
    stall_after: int = _D["stall_after"]
    state_file: str = ""
    lockstep_wait: float = _D["lockstep_wait"]
    realtime_wait: float = _D["realtime_wait"]
    recover_after: int = _D["recover_after"]
    probe_after: int = _D["probe_after"]
    probe_fraction: float = _D["probe_fraction"]
    explore_fraction: float = _D["explore_fraction"]
    explore_tries: int = _D["explore_tries"]
    explore_wait: int = _D["explore_wait"]
    sensors: list[str] | None = None

    def __post_init__(self):
        scene_class(self.scene)  # a known scene, or a ValueError naming it
        config.check_bounds(self, BOUNDS)


#: The settings' ranges that the logic's own checks leave open (seconds, counts, and
#: converged_fraction, a share of the error).
BOUNDS = {
    "stale_after": (1e-2, 60.0),
    "stale_periods": (0, 1000),
    "converged_fraction": (1e-6, 1.0),
    "stall_after": (0, 100_000),
    "lockstep_wait": (0.0, 10.0),
    "realtime_wait": (0.0, 1.0),
    "recover_after": (0, 100_000),
    "probe_after": (0, 100_000),
    "explore_tries": (0, 100),
    "explore_wait": (0, 100_000),
}


def make_servo(s: ControllerSettings) -> Servo:
    """The controller's logic from its settings (which it checks: ValueError naming the
    first bad one, before anything starts)."""
    return Servo(
        s.scene,
        s.target,
        gain=s.gain,
        limit=s.limit,
        damping=s.damping,
        stale_after=s.stale_after,
        stale_periods=s.stale_periods,
        announced_only=s.announced_only,
        converged_fraction=s.converged_fraction,
        tolerance=s.tolerance,
        stall_after=s.stall_after,
        recover_after=s.recover_after,
        probe_after=s.probe_after,
        probe_fraction=s.probe_fraction,
        explore_fraction=s.explore_fraction,
        explore_tries=s.explore_tries,
        explore_wait=s.explore_wait,
    )


#: This service's settings (``sensorimotor up`` checks the environment against them).
Settings = ControllerSettings


class ControllerService:
    def __init__(self, settings: ControllerSettings, session):
        self.settings = settings
        self.keys = Keys(settings.bus.robot)
        self.servo = make_servo(settings)
        self.ep = Endpoints(session, logger=log)
        self.seq = 0
        self.rejected = {"features": 0, "jacobian": 0, "state": 0, "target": 0, "foreign": 0}
        # the one sim followed (of this stack): its states, and what measured it
        self.lock = SimLock(stack=settings.bus.stack)
        self.roster = Roster(stack_sensors(settings.scene, settings.sensors))
        self._tokens: set[str] = set()  # sensors' tokens alive now, members or not
        self._unsaved, self._saved_at = False, float("-inf")
        self._load_targets()
        self._bad = RateLimitedLog(log)
        # (seq, sim time, wall time, mode, the sim's rejected count) of the state to act on
        self._pending: tuple[int, float, float, str, int] | None = None
        self._acted_seq = -1
        self._acted_rejected = 0  # the sim's rejected count at the state acted on
        self._last_status = None

    def declare(self) -> None:
        k, ep = self.keys, self.ep
        ep.subscribe(k.all_features, self.on_features)
        ep.subscribe(k.estimator_jacobian, self.on_jacobian)
        ep.subscribe(k.robot_state, self.on_state)
        ep.subscribe(k.controller_target, self.on_target_put)
        ep.liveliness(k.all_alive, self.on_alive, history=True)  # (the sensors alive now first)
        ep.queryable(k.controller_target, self.target_query)
        ep.queryable(k.controller_state, lambda _query: self.report())
        ep.queryable(k.controller_control, lambda q: self.control(request_of(q)))
        self._pub = ep.publisher(k.robot_command)
        ep.token(k.alive("controller"))

    def on_alive(self, sample) -> None:
        """Liveliness: a sensor's token makes its features usable (``announced_only``),
        its loss loses them at once; the estimator's loss makes Â stale at once."""
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        if sample.kind == zenoh.SampleKind.DELETE:
            if name == "sim":
                self.lock.gone()  # a restarted sim (a new boot) is followed at once
            if name == "estimator":
                self.servo.on_estimator_gone()
            self.servo.on_sensor_gone(name)
            self._tokens.discard(name)
        elif name not in NOT_SENSORS:
            if len(self._tokens) < 256:
                self._tokens.add(name)  # (an adopt op takes a sensor alive already)
            if self.roster.admits(name):
                self.servo.on_sensor_alive(name)

    def _reject(self, what: str, exc: Exception) -> None:
        if isinstance(exc, ForeignSim):  # another sim's: counted, logged once per sim
            self.rejected["foreign"] += 1
            if exc.first:
                log.warning("%s: refused, and counted in controller/state's 'sim'", exc)
            return
        self.rejected[what] += 1
        self._bad.warning("rejected %s #%d: %.200s", what, self.rejected[what], exc)

    # ---------------------------------------------------------------- inputs
    def on_features(self, sample) -> None:
        try:
            sensor = self.keys.sensor_of(sample.key_expr)
            if not self.roster.admits(sensor):
                return  # not part of the stack: counted in the roster, not decoded
            msg = decode("features", sample.payload.to_bytes())
            if msg["sensor"] != sensor:
                raise MessageError(f"sensor: {msg['sensor']!r} published on {sensor!r}'s key")
            self.lock.check("features", msg["boot"])
            self.servo.on_features(Features.of(msg))
        except INPUT_ERRORS as exc:
            return self._reject("features", exc)

    def on_jacobian(self, sample) -> None:
        try:
            msg = decode("jacobian", sample.payload.to_bytes())
            self.lock.check("a Jacobian", msg["boot"])
            self.servo.on_jacobian(
                msg["features"],
                msg["names"],
                msg["jacobian"],
                msg["method"],
                msg["unknown"],
                t=msg.t,
            )
        except INPUT_ERRORS as exc:
            self._reject("jacobian", exc)

    def on_state(self, sample) -> None:
        try:
            msg = decode("robot_state", sample.payload.to_bytes())
            verdict = self.lock.state(msg["boot"], msg["stack"])
            if not verdict.use:
                raise ForeignSim("a robot state", msg["boot"], self.lock.boot, verdict.first)
        except INPUT_ERRORS as exc:
            return self._reject("state", exc)
        if verdict.new:  # another sim took over: nothing measured of the last one holds
            self._acted_seq = -1
            self.servo.sim_restarted()
            log.info("following sim %s (the last went silent)", msg["boot"])
        if msg.seq < self._acted_seq:
            self._acted_seq = -1  # the sim restarted
        # A new state; or, in lockstep, the last one re-published after the sim rejected
        # a command (it publishes no state for one): if the rejected one was ours, no
        # state would ever come, so the controller acts on it again.
        again = msg.seq == self._acted_seq and msg["rejected"] > self._acted_rejected
        if msg.seq > self._acted_seq or again:
            self._pending = (msg.seq, msg.t, time.monotonic(), msg["mode"], msg["rejected"])
            try:
                self.servo.on_state(
                    msg["x_target"], msg["x_min"], msg["x_max"], seq=msg.seq, t=msg.t
                )
            except INPUT_ERRORS as exc:
                self._reject("state", exc)

    def _load_targets(self) -> None:
        """The targets kept in ``state_file`` by an earlier run, if any (on trial: one
        that a start did not survive is moved aside at the next, see
        sensorimotor.probation)."""
        path = self.settings.state_file
        self.trial = Probation(path) if path else None
        if self.trial is None:
            return
        restored, why = self.trial.restore(
            lambda: self.servo.restore_targets(load_state(path, max_bytes=1 << 20).get("targets"))
        )
        if restored:
            log.info("targets kept from the last run: %s", self.servo.targets())
        elif why:  # moved aside: the defaults apply
            log.warning("state file %s: %s", path, why)

    #: Seconds between writes of the state file (a flood of targets is not a flood of
    #: fsyncs); the last one is written on the next loop after, and at close.
    SAVE_EVERY = 0.5

    def _save_targets(self, force: bool = False) -> None:
        if not self.settings.state_file or not self._unsaved:
            return
        if not force and time.monotonic() - self._saved_at < self.SAVE_EVERY:
            return
        self._unsaved, self._saved_at = False, time.monotonic()
        try:
            save_state({"targets": self.servo.targets()}, self.settings.state_file)
        except OSError as exc:
            log.warning("state file %s: cannot write: %s", self.settings.state_file, exc)

    def set_target(self, request: dict[str, Any]) -> dict[str, Any]:
        if "target" not in request:
            raise ValueError(
                f'target: missing; expected {{"target": [{", ".join(self.servo.features)}]}}'
            )
        kept = self.servo.targets()
        y = self.servo.set_target(request["target"])
        names = self.servo.target_features
        if self.servo.targets() != kept:  # (re-sent unchanged: nothing to say or keep)
            log.info("target %s (%s)", np.round(y, 6).tolist(), ", ".join(names))
            self._unsaved = True
            self._save_targets()
        return {"ok": True, "target": y.tolist(), "features": names}

    def on_target_put(self, sample) -> None:
        try:
            self.set_target(parse_request(sample.payload.to_bytes()))
        except INPUT_ERRORS as exc:
            self._reject("target", exc)

    def target_query(self, query) -> dict[str, Any]:
        request = request_of(query)
        if request:
            return self.set_target(request)
        return {"target": self.servo.target.tolist(), "features": self.servo.features}

    #: The ops of ``controller/control`` and the fields each takes.
    OPS = keys.ops("controller/control")

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """``{"gain": .., "limit": .., "damping": ..}`` (op ``gains``, the default): what is
        given changes, what is left out stays; ``"limit": null`` turns the saturation off.
        ``{"op": "explore", ...}`` begins a tour (:meth:`Servo.start_tour`), or ends one
        with ``"cancel": true``."""
        request = {"op": "gains", **request}
        op = check_request(request, self.OPS)
        fields = {k: v for k, v in request.items() if k != "op"}
        if op == "adopt":  # an operator's swap: this sensor is part of the stack now
            sensor = fields.get("sensor")
            new = self.roster.adopt(sensor)
            if new and sensor in self._tokens:
                self.servo.on_sensor_alive(sensor)
            log.info("adopted sensor %s", sensor)
            return {"ok": True, "op": "adopt", "sensor": sensor, "new": new}
        if op == "explore":
            if fields.pop("cancel", False) is True:
                if fields:
                    raise ValueError(f"{sorted(fields)[0]}: not a field of a cancel")
                out = self.servo.cancel_tour()
            else:
                out = self.servo.start_tour(**fields)
            log.info("explore: %s", out)
            return out
        gains = self.servo.set_gains(**fields)
        log.info("gains %s", gains)
        return {"ok": True, "gains": gains}

    def report(self) -> dict[str, Any]:
        return {
            **self.servo.report(),
            "rejected_messages": dict(self.rejected),
            "sim": self.lock.report(),
            "roster": self.roster.report(),
            "commands_sent": self.seq,
        }

    # ------------------------------------------------------------------ act
    def maybe_act(self) -> None:
        if self._pending is None:
            return
        seq, t, since, mode, rejected = self._pending
        if not self.servo.features_seen_since(seq):
            wait = (
                self.settings.lockstep_wait if mode == "lockstep" else self.settings.realtime_wait
            )
            if time.monotonic() - since < wait:
                return
        self._pending = None
        self._acted_seq, self._acted_rejected = seq, rejected
        try:
            u, status = self.servo.action()
        except Exception as exc:  # a bug must hold the robot, not end the loop
            self.servo.counts["errors"] += 1
            self._bad.warning("the law failed (%s: %.200s): holding", type(exc).__name__, exc)
            u, status = np.zeros(self.servo.n), "holding"
        self.seq += 1
        self._pub.put(
            encode("command", t=t, seq=self.seq, source="controller", u=u, boot=self.lock.boot)
        )
        if status != self._last_status:
            log.info("status %s%s", status, f": {self.servo.reason}" if self.servo.reason else "")
            self._last_status = status

    def run(self, stop) -> None:
        while not stop.is_set():
            for handler, item in self.ep.drain(timeout=0.01):
                try:
                    handler(item)
                except Exception as exc:  # every input inside the error boundary
                    self.servo.counts["errors"] += 1
                    self._bad.warning("%s: %s: %.200s", name_of(handler), type(exc).__name__, exc)
                self.maybe_act()
            self.maybe_act()
            self._save_targets()
            if self.trial is not None:
                self.trial.tick()

    def describe(self) -> str:
        sv = self.servo
        return (
            f"{self.settings.scene}: target {sv.target.tolist()} ({', '.join(sv.features)}), "
            f"gain {sv.gain:g}, limit {sv.limit}, damping {sv.damping:g}"
        )

    def summary(self) -> str:
        return f"{self.seq} commands, {self.servo.counts}"

    def close(self) -> None:
        if self.trial is not None:
            self.trial.passed()
        self._save_targets(force=True)
        self.ep.undeclare()


def parse(argv=None) -> ControllerSettings:
    ap = config.service_arguments("sensorimotor controller", SCENES)
    ap.add_argument("--target", help="y*, comma-separated")
    ap.add_argument("--gain", type=float)
    ap.add_argument(
        "--limit", type=config.number_or_none, help="saturation of the scaled error (none: off)"
    )
    ap.add_argument("--damping", type=float)
    ap.add_argument("--stale-after", type=float)
    ap.add_argument("--state-file", help="keep the targets there across restarts")
    sensors_argument(ap)
    a = ap.parse_args(argv)
    target = config.float_list("--target", a.target) if a.target else None
    settings = config.load(
        ControllerSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "target": target,
            "gain": a.gain,
            "limit": a.limit,
            "damping": a.damping,
            "stale_after": a.stale_after,
            "state_file": a.state_file,
            "sensors": a.sensors,
        },
        service="controller",
    )
    make_servo(settings)  # the target, gains and bounds, checked before the network
    return settings


def main(argv=None) -> int:
    return serve("controller", parse, ControllerService, argv)


if __name__ == "__main__":
    run_and_exit(main)
