"""The simulated robot and world: a MuJoCo scene behind a position interface, on Zenoh.

    python -m services.sim.main --scene beam --mode lockstep --connect tcp/127.0.0.1:7447

Publishes ``robot/state`` and ``world/state``, consumes ``robot/command``, answers
``sim/jacobian`` (ground truth, for evaluation) and ``sim/control`` (reset, set, perturb),
and holds ``alive/sim``.

- **lockstep**: each command advances exactly one control period, then the state is
  published; while no command comes the last state is re-published (same ``seq``) every
  ``republish`` seconds, so late joiners can start the loop.
- **realtime**: the physics runs at its own rate (1 / timestep), a state is published
  every control period, and a command applies at the next period.  With no command for
  ``command_timeout`` seconds the robot holds its position and the state says
  ``holding``.

No work happens in Zenoh callbacks: they only queue what arrives for the loop.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import secrets
import time

from sensorimotor import config, defaults, keys, scenes
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.messages import (
    INPUT_ERRORS,
    Encoder,
    MessageError,
    check_request,
    decode,
    parse_request,
)
from sensorimotor.scenes import SCENES, make_scene, scene_class
from sensorimotor.transport.bus import RateLimitedLog, SummaryLog, run_and_exit
from sensorimotor.transport.service import Endpoints, serve

log = logging.getLogger("sim")
_D = defaults.SIM
MODES = ("lockstep", "realtime")


#: The settings' ranges: seconds, and realtime pacing (sim seconds per wall second).
BOUNDS = {
    "control_period": (1e-4, 1.0),
    "command_timeout": (1e-3, 60.0),
    "republish": (1e-2, 60.0),
    "speed": (0.0, 100.0),
}


@dataclasses.dataclass
class SimSettings:
    """Settings of the sim service (section names as in TOML: [bus], params = {...})."""

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    mode: str = _D["mode"]
    control_period: float = _D["control_period"]
    command_timeout: float = _D["command_timeout"]
    republish: float = _D["republish"]
    #: realtime pacing: sim seconds per wall second (0: as fast as the machine goes)
    speed: float = _D["speed"]
    params: dict[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        scene_class(self.scene)  # a known scene, or a ValueError naming it
        if self.mode not in MODES:
            raise ValueError(f"mode: expected lockstep or realtime, got {self.mode!r}")
        config.check_bounds(self, BOUNDS)


#: This service's settings (``sensorimotor up`` checks the environment against them).
Settings = SimSettings


def call(entry) -> bool:
    """A queued (handler, item): the handler it was declared with, on its item."""
    handler, item = entry
    return handler(item)


class Sim:
    """The service: a scene, the session's endpoints, and the loop that drives them."""

    def __init__(self, settings: SimSettings, session):
        self.settings = settings
        self.scene = make_scene(settings.scene, settings.params, settings.control_period)
        self.keys = Keys(settings.bus.robot)
        self.ep = Endpoints(session, logger=log)
        self.source = "sim"
        #: this run's identity: consumers follow one sim (sensorimotor.logic.simlock)
        self.boot = secrets.token_hex(8)
        self.foreign = 0  # commands of another sim's controller, refused
        self.seq = 0
        self.commands = 0
        self.superseded = 0  # realtime: commands dropped for a later one in the same period
        self.busy = 0  # ground-truth queries refused over the budget
        self._budget, self._budget_at = self.JACOBIANS_PER_S, time.monotonic()
        self.rejected = 0
        self.holding = False
        self.watchdog_trips = 0
        self.last_clipped = {"step": False, "workspace": False, "joints": False}
        # The loops look at both every period with empty(), a cheap check where
        # get_nowait() raises.  Commands are a queue.Queue because lockstep waits on them:
        # SimpleQueue.get(timeout) blocks for good when a signal interrupts it near its
        # deadline (CPython 3.11; a SIGTERM then never stopped the sim).  Both are bounded
        # (a flood of commands once grew the sim from 81 to 701 MB): when full, the
        # oldest goes, counted in the endpoints' overruns.
        self._commands: queue.Queue = queue.Queue(maxsize=1000)
        self._queries: queue.Queue = queue.Queue(maxsize=200)
        self._reject_log = RateLimitedLog(log)
        self._clip_log = SummaryLog(log)
        self._state_payload = b""
        self._world_payload = b""
        # What never changes is packed once (see messages.Encoder): this runs every period.
        sc = self.scene
        x_min, x_max = sc.workspace_bounds()
        self._encode_state = Encoder(
            "robot_state",
            self.source,
            scene=sc.name,
            mode=settings.mode,
            names=list(sc.task_names),
            x_min=x_min,
            x_max=x_max,
            boot=self.boot,
            stack=settings.bus.stack,
        )
        self._encode_world = Encoder(
            "world_state",
            self.source,
            scene=sc.name,
            model=sc.model_hash,
            boot=self.boot,
            stack=settings.bus.stack,
        )

    # ----------------------------------------------------------- wiring
    def declare(self):
        k, ep = self.keys, self.ep
        # (express=True, unbatched, doubled the per-period cost and the lockstep latency)
        self._pub_state = ep.publisher(k.robot_state)
        self._pub_world = ep.publisher(k.world_state)
        # Callbacks only queue (onto the sim's own two queues): the loop does the work.
        ep.subscribe(k.robot_command, self.apply, into=self._commands)
        ep.queryable(k.sim_jacobian, self._jacobian_reply, into=self._queries)
        ep.queryable(k.sim_control, self._control, into=self._queries)
        ep.token(k.alive("sim"))

    def undeclare(self):
        self.ep.undeclare()

    def close(self):
        self.undeclare()

    def describe(self) -> str:
        sc = self.scene
        return (
            f"scene {sc.name} ({self.settings.mode}), n={sc.n}, features "
            f"{list(sc.feature_names)}, control period {sc.control_period:.3f} s, on "
            f"{self.settings.bus.connect}, boot {self.boot}, stack {self.settings.bus.stack!r}"
        )

    def summary(self) -> str:
        return f"{self.commands} commands ({self.rejected} rejected)"

    # ------------------------------------------------------------ state
    def publish(self, new: bool = True) -> None:
        sc = self.scene
        if new:
            self.seq += 1
            x = sc.task()
            e = x - sc.x_target
            self._state_payload = self._encode_state(
                t=sc.time,
                seq=self.seq,
                x=x,
                x_target=sc.x_target,
                q=sc.joint_positions,
                clipped=self.last_clipped,
                holding=self.holding,
                tracking_error=math.sqrt(e @ e),
                commands=self.commands,
                rejected=self.rejected,
            )
            world = sc.world_fields()
            del world["scene"], world["model"]
            self._world_payload = self._encode_world(t=sc.time, seq=self.seq, **world)
        # World first: a sensor that measures it has its features out when the state lands.
        self._pub_world.put(self._world_payload)
        self._pub_state.put(self._state_payload)
        self._last_publish = time.monotonic()

    # ---------------------------------------------------------- commands
    def apply(self, sample) -> bool:
        """Validate and apply one command; False (counted, logged) if rejected:
        malformed, not finite, or absurd (larger than the workspace box), and the robot
        holds.  Whatever is wrong with it, the loop goes on."""
        try:
            msg = decode("command", sample.payload.to_bytes())
            u = msg["u"]
            if msg["boot"] is not None and msg["boot"] != self.boot:
                self.foreign += 1
                raise MessageError(f"boot: a command for sim {msg['boot']!r}, not this one")
            if u.shape != (self.scene.n,):
                raise MessageError(f"u: expected shape ({self.scene.n},), got {u.shape}")
            report = self.scene.command(u)
        except Exception as exc:  # a bad command, or a fault of the interface's: it holds
            self.rejected += 1
            what = exc if isinstance(exc, INPUT_ERRORS) else f"{type(exc).__name__}: {exc}"
            self._reject_log.warning("rejected command #%d: %.200s", self.rejected, what)
            return False
        self.last_clipped = report.clipped
        if any(report.clipped.values()):
            clipped = ", ".join(k for k, v in report.clipped.items() if v)
            self._clip_log.event(f"command clipped: {clipped}")
        self.commands += 1
        self._last_command = time.monotonic()
        if self.holding:
            log.info("commands resumed")
        self.holding = False
        return True

    def step(self) -> None:
        """One control period; an unstable one restarts the scene from home, said loudly."""
        if not self.scene.step():
            log.error(
                "the physics went unstable (#%d): the scene restarted from home at t = 0",
                self.scene.instabilities,
            )

    # ----------------------------------------------------------- queries
    #: Queries served per loop iteration (the rest wait for the next), and, in realtime,
    #: the ground truth's budget per wall second: each costs 2n twin periods, and 6 000
    #: of them once stalled the sim into its watchdog.  (In lockstep time waits for the
    #: loop, and an oracle asks once a state.)
    QUERIES_PER_TURN, JACOBIANS_PER_S = 8, 20.0

    def serve_queries(self) -> None:
        for _ in range(self.QUERIES_PER_TURN):
            try:
                respond, query = self._queries.get_nowait()
            except queue.Empty:
                return
            respond(query)  # (answers it, errors included: Endpoints.queryable)

    def _jacobian_reply(self, _query) -> dict:
        now = time.monotonic()
        # a token bucket: JACOBIANS_PER_S a second, bursts of as many
        self._budget = min(
            self.JACOBIANS_PER_S,
            self._budget + (now - self._budget_at) * self.JACOBIANS_PER_S,
        )
        self._budget_at = now
        if self._budget < 1.0 and self.settings.mode == "realtime":
            self.busy += 1
            raise ValueError(
                f"sim/jacobian: busy (at most {self.JACOBIANS_PER_S:g} a second); ask again later"
            )
        self._budget = max(0.0, self._budget - 1.0)
        sc = self.scene
        return {
            "jacobian": sc.ground_truth_jacobian().tolist(),
            "features": list(sc.feature_names),
            "units": list(sc.feature_units),
            "y": sc.features().tolist(),
            "x": sc.task().tolist(),
            "names": list(sc.task_names),
            "t": sc.time,
            "seq": self.seq,
        }

    #: The ops of ``sim/control`` and the fields each takes.
    OPS = keys.ops("sim/control")

    def _control(self, query) -> dict:
        req = parse_request(query.payload.to_bytes() if query.payload is not None else b"")
        op = check_request(req, self.OPS)
        if op == "reset":
            self.scene.reset()
            self.publish()
            return {"ok": True, "op": "reset", "t": self.scene.time}
        if op == "set":
            params = req.get("params")
            if not isinstance(params, dict) or not params:
                raise MessageError("params: expected a map of scene parameters")
            self.scene.set_params(params)
            return {"ok": True, "op": "set", "params": dict(self.scene.params)}
        if op == "perturb":
            self.scene.perturb(
                req.get("body", ""),
                req.get("force", (0, 0, 0)),
                req.get("torque", (0, 0, 0)),
                req.get("duration", 0.1),
            )
            return {"ok": True, "op": "perturb"}
        if op == "status":
            return {
                "ok": True,
                "op": "status",
                "scene": self.scene.name,
                "mode": self.settings.mode,
                "boot": self.boot,
                "stack": self.settings.bus.stack,
                "foreign_commands": self.foreign,
                "t": self.scene.time,
                "seq": self.seq,
                "commands": self.commands,
                "rejected": self.rejected,
                "holding": self.holding,
                "watchdog_trips": self.watchdog_trips,
                "superseded": self.superseded,
                "overruns": self.ep.overruns,
                "oversized": self.ep.oversized,
                "busy": self.busy,
                "instabilities": self.scene.instabilities,
                "params": dict(self.scene.params),
            }
        raise MessageError(f"op: {op!r} has no handler")  # an op in OPS left unwritten

    # -------------------------------------------------------------- loops
    def run(self, stop) -> None:
        self._last_command = time.monotonic()
        self.publish()
        if self.settings.mode == "lockstep":
            self._lockstep(stop)
        else:
            self._realtime(stop)

    def _lockstep(self, stop) -> None:
        while not stop.is_set():
            try:
                item = self._commands.get(timeout=0.01)
            except queue.Empty:
                item = None
            self.serve_queries()
            self._clip_log.flush()
            if item is not None and call(item):
                self.step()
                self.publish()
            elif time.monotonic() - self._last_publish > self.settings.republish:
                # A rejected command publishes nothing (a flood of them would otherwise
                # be a flood of states), and the status op counts it; the heartbeat
                # re-publishes the last state every ``republish`` s whatever arrives (it
                # waited for a quiet 10 ms once, and a bridged stack's controller at
                # 250 Hz kept this sim silent, its own loop waiting for its first state).
                self.publish(new=False)

    def _realtime(self, stop) -> None:
        period = self.scene.control_period / self.settings.speed if self.settings.speed else 0.0
        deadline = time.monotonic()
        while not stop.is_set():
            # At most one command per control period: the latest (it answers the newest
            # state); the older ones are dropped and counted.  Applying each in turn let
            # a burst of 100 move x_target by 32 × max_step in one period.
            latest = None
            while not self._commands.empty():
                if latest is not None:
                    self.superseded += 1
                latest = self._commands.get_nowait()
            if latest is not None:
                call(latest)
            self._clip_log.flush()
            if (
                not self.holding
                and time.monotonic() - self._last_command > self.settings.command_timeout
            ):
                # Watchdog: no command for a while; the robot holds where it is.
                self.holding = True
                self.watchdog_trips += 1
                self.scene.hold()
                log.warning("no command for %.2f s: holding", self.settings.command_timeout)
            self.step()
            self.publish()
            self.serve_queries()
            if not period:
                continue
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            elif delay < -period:
                deadline = time.monotonic()  # fell behind: do not try to catch up in a burst


def parse(argv=None) -> SimSettings:
    ap = config.service_arguments("sensorimotor simulated robot", SCENES)
    ap.add_argument("--mode", choices=MODES)
    ap.add_argument("--control-period", type=float)
    ap.add_argument("--command-timeout", type=float)
    ap.add_argument("--speed", type=float, help="realtime pacing factor (0: unpaced)")
    config.name_value_argument(ap, "--param", "scene parameter, e.g. stiffness=3.0 (repeatable)")
    a = ap.parse_args(argv)

    def number(value: str) -> float:
        try:
            return float(value)
        except ValueError:
            raise ValueError(f"expected a number, got {value!r}") from None

    params = config.name_values("--param", a.param, number)
    settings = config.load(
        SimSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "mode": a.mode,
            "control_period": a.control_period,
            "command_timeout": a.command_timeout,
            "speed": a.speed,
            "params": params or None,
        },
        service="sim",
    )
    # The scene and its parameters, checked before the service touches the network.
    make_scene(settings.scene, settings.params, settings.control_period)
    return settings


def main(argv=None) -> int:
    return serve("sim", parse, Sim, argv)


if __name__ == "__main__":
    run_and_exit(main)
