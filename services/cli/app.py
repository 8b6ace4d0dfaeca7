"""The ``sensorimotor`` command.

    sensorimotor up [--scene beam|ultrasound|planar] [--method M] [--target y1,y2,...]
                    [--option KIND.NAME=VALUE] [--services a,b,...] [--lockstep|--realtime]
                    [--robot ID] [--router tcp/127.0.0.1:7447] [--no-router]
                    [--secure DIR]   (TLS, passwords, ACL: deploy/secure/make-secrets.sh)
    sensorimotor status [--json] [--watch [S]]    what runs, the error, the estimate
    sensorimotor target 160,12,-0.05              set y* (JSON over Zenoh; errors shown)
    sensorimotor relocate camera --rotate 0,0,0.3 [--about 0.64,0,0.3] [--silent]
    sensorimotor swap camera tracker              docker compose: stop one, start the other
    sensorimotor echo robot/state [--count N]     any key, decoded, one JSON line a message
    sensorimotor hz robot/state [--seconds 5]     how often a key is published
    sensorimotor schemas [--out docs/schemas] [--check]   each message kind's JSON Schema

With no router at ``--router`` a bus command says so in one line and exits 1.  Every
bus command takes ``--zenoh-config FILE`` (default ``$ZENOH_CONFIG``), a Zenoh JSON5
file read first, for TLS and credentials (``--router tls/...``).

The application layer: above the library and the services' shells, it may import both
(the library imports neither it nor them).

``up`` runs the stack as local processes: a Zenoh router on ``--router`` and then each
service, as ``python -m services.<name>.main``, every line of their output prefixed with
the service's name.  Ctrl-C (SIGINT) or SIGTERM stops them all: SIGINT to each service,
the router last, then SIGKILL to any still running after ``--grace`` seconds.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from sensorimotor.transport import launch
from services.cli import bus as cli_bus

#: The repository root when run from a checkout (services/ beside shared/), else None:
#: an installed package has ``services`` importable on its own.
CHECKOUT = launch.CHECKOUT


def _services_dir() -> Path:
    """services/, this package's parent (in a checkout and in an installed package)."""
    return Path(__file__).resolve().parents[1]


def scene_services(scene: str) -> list[str]:
    """What ``up`` starts for ``scene``, in start order (the router comes first, always):
    the sim, the scene's sensor services, the estimator and the controller."""
    from sensorimotor.scenes import scene_class

    return ["sim", *scene_class(scene).services, "estimator", "controller"]


def available_services() -> list[str]:
    """Services that exist here: services/<name>/main.py (the router and the generic
    sensor shell aside)."""
    return sorted(
        p.parent.name
        for p in _services_dir().glob("*/main.py")
        if p.parent.name not in ("router", "sensor")
    )


def _endpoint_address(endpoint: str) -> tuple[str, int]:
    """``tcp/host:port`` or ``tls/host:port`` → (host, port); ValueError naming the
    endpoint otherwise."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError(f"--router: expected tcp/<host>:<port> or tls/..., got {endpoint!r}")
    return host.strip("[]"), int(port)


def port_answers(host: str, port: int) -> bool:
    """Whether something accepts a TCP connection on host:port now."""
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


def wait_for_port(host: str, port: int, timeout: float) -> bool:
    """Poll until a TCP connection to host:port succeeds, or ``timeout`` passes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if port_answers(host, port):
            return True
        time.sleep(0.1)
    return False


_UP_PID = os.getpid()


def _die_with_parent() -> None:
    """In the child: SIGTERM when `up` dies, even by SIGKILL, so no service is orphaned."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:  # not Linux: the orderly shutdown still applies
        return
    if os.getppid() != _UP_PID:
        os._exit(1)  # `up` died between fork and prctl: the signal will never come


class Stack:
    """The processes started by ``up``, and their orderly shutdown."""

    def __init__(self, grace: float = 5.0):
        self.procs: list[tuple[str, subprocess.Popen]] = []
        self.grace = grace
        self._threads: list[threading.Thread] = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        # A session of its own: the terminal's Ctrl-C reaches only `up`, which then stops
        # the services in order instead of all at once.
        proc = launch.launch(
            name,
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
        t = threading.Thread(target=self._relay, args=(name, proc), daemon=True)
        t.start()
        self._threads.append(t)
        self.procs.append((name, proc))
        print(f"[up] started {name} (pid {proc.pid})", flush=True)
        return proc

    @staticmethod
    def _relay(name: str, proc: subprocess.Popen) -> None:
        for line in iter(proc.stdout.readline, b""):
            sys.stdout.write(f"[{name}] {line.decode(errors='replace')}")
            sys.stdout.flush()

    def poll(self) -> list[tuple[str, int]]:
        """Services that have exited, with their codes."""
        return [(n, p.returncode) for n, p in self.procs if p.poll() is not None]

    def stop(self) -> None:
        """SIGINT the services, then the router (so services can still close their
        sessions cleanly); SIGKILL whatever is still running ``grace`` seconds later."""
        services = [(n, p) for n, p in self.procs if n != "router"]
        routers = [(n, p) for n, p in self.procs if n == "router"]
        for group in (services, routers):
            for _name, proc in reversed(group):
                _signal(proc, signal.SIGINT)
            deadline = time.monotonic() + self.grace
            for name, proc in group:
                if not _wait(proc, max(0.0, deadline - time.monotonic())):
                    print(
                        f"[up] {name} did not stop within {self.grace:g} s: killing it", flush=True
                    )
                    _signal(proc, signal.SIGKILL)
                    proc.wait()
        for t in self._threads:
            t.join(timeout=1.0)
        print(
            "[up] stopped: " + ", ".join(f"{n} ({p.returncode})" for n, p in self.procs), flush=True
        )


class Restarts:
    """When to restart each service that exited: after 1 s, doubling to at most 30 s
    while it keeps exiting, back to 1 s once it has run for a minute (as compose's
    ``restart: unless-stopped`` does, with its backoff)."""

    FIRST, LONGEST, STEADY = 1.0, 30.0, 60.0

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.count: dict[str, int] = {}
        self._wait: dict[str, float] = {}
        self._started: dict[str, float] = {}
        self._at: dict[str, float] = {}
        self.last: dict[str, tuple[int, float]] = {}  # name → (exit code, when)

    def exited(self, name: str) -> float:
        """Record an exit; the seconds until the restart."""
        now = self.clock()
        ran = now - self._started.get(name, float("-inf"))
        wait = (
            self.FIRST
            if ran >= self.STEADY
            else min(self.LONGEST, 2.0 * self._wait.get(name, self.FIRST / 2.0))
        )
        self._wait[name] = wait
        self.count[name] = self.count.get(name, 0) + 1
        self._at[name] = now + wait
        return wait

    def record(self, name: str, code: int) -> None:
        """The exit code of ``name``'s last exit (for ``up/state``)."""
        self.last[name] = (code, self.clock())

    def report(self, procs: list[tuple[str, subprocess.Popen]], wanted: list[str]) -> dict:
        """``up/state``: each service's process, restarts and last exit."""
        now, running = self.clock(), dict(procs)
        out = {}
        for name in dict.fromkeys([*running, *wanted, *self.count]):
            p = running.get(name)
            code, when = self.last.get(name, (None, None))
            out[name] = {
                "pid": None if p is None else p.pid,
                "running": p is not None and p.poll() is None,
                "restarts": self.count.get(name, 0),
                "last_exit": code,
                "exited_ago": None if when is None else round(now - when, 1),
                "restart_in": None
                if name not in self._at
                else round(max(0.0, self._at[name] - now), 1),
            }
        return {"ok": True, "services": out}

    def due(self) -> list[str]:
        """The services whose restart is due now (each is then taken as started)."""
        now = self.clock()
        names = [n for n, at in self._at.items() if at <= now]
        for n in names:
            del self._at[n]
            self._started[n] = now
        return names


def _signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass


def _wait(proc: subprocess.Popen, timeout: float) -> bool:
    try:
        proc.wait(timeout=timeout)
        return True
    except subprocess.TimeoutExpired:
        return False


def _up_arguments(a: argparse.Namespace) -> dict[str, list[str]]:
    """Each service's own arguments from ``up``'s: ``--method`` for the estimator,
    ``--target`` for the controller, ``--option KIND.NAME=VALUE`` for sensor KIND, the
    mode for the sim.  ValueError naming the flag otherwise."""
    per: dict[str, list[str]] = {"sim": ["--mode", a.mode]}
    if a.method:
        from sensorimotor.estimation import METHODS

        if a.method not in METHODS:
            raise ValueError(f"--method: expected one of {', '.join(METHODS)}, got {a.method!r}")
        per["estimator"] = ["--method", a.method]
    if a.target:
        per["controller"] = ["--target", a.target]
    for item in a.option:
        kind, dot, rest = item.partition(".")
        if not dot or "=" not in rest or not kind or not rest.partition("=")[0]:
            raise ValueError(
                f"--option: expected KIND.NAME=VALUE (camera.output=samples), got {item!r}"
            )
        per.setdefault(kind, []).extend(["--option", rest])
    return per


def _scene_of(a: argparse.Namespace) -> str:
    """``--scene``, else ``SENSORIMOTOR_SCENE``, else the beam; ValueError naming where a
    bad one came from."""
    from sensorimotor.scenes import DEFAULT, SCENES

    if a.scene is not None:
        where, scene = "--scene", a.scene
    else:
        where, scene = "SENSORIMOTOR_SCENE", os.environ.get("SENSORIMOTOR_SCENE", DEFAULT)
    if scene not in SCENES:
        raise ValueError(f"{where}: expected one of {', '.join(sorted(SCENES))}, got {scene!r}")
    return scene


def _secure_configs(folder: str | None, names: list[str]) -> dict[str, list[str]]:
    """Each service's ``--zenoh-config`` from ``up --secure FOLDER`` (the files that
    deploy/secure/make-secrets.sh writes: ``<service>.json5``, the router's too), or no
    arguments without it; ValueError naming a missing file."""
    if folder is None:
        return {n: [] for n in names}
    files = {n: Path(folder).resolve() / f"{n}.json5" for n in names}
    missing = [str(f) for f in files.values() if not f.is_file()]
    if missing:
        raise ValueError(
            f"--secure: no {', '.join(missing)} (deploy/secure/make-secrets.sh {folder})"
        )
    return {n: ["--zenoh-config", str(f)] for n, f in files.items()}


def cmd_up(a: argparse.Namespace) -> int:
    try:
        a.scene = _scene_of(a)
        per_service = _up_arguments(a)
    except ValueError as exc:
        print(f"sensorimotor up: {exc}", file=sys.stderr)
        return 2
    have = available_services()
    if a.services is not None:
        wanted = [s.strip() for s in a.services.split(",") if s.strip()]
        unknown = [s for s in wanted if s not in have]
        if unknown:
            print(
                f"sensorimotor up: --services: unknown service(s) {', '.join(unknown)}; "
                f"available: {', '.join(have) or 'none'}",
                file=sys.stderr,
            )
            return 2
    else:
        wanted = [s for s in scene_services(a.scene) if s in have]
        missing = [s for s in scene_services(a.scene) if s not in have]
        if missing:
            print(f"[up] not in this checkout yet: {', '.join(missing)}", flush=True)
    if a.record:
        # first after the router: subscribed before any other service says a word, so
        # that a replay sees the estimator from its first update
        if Path(a.record).exists():
            print(f"sensorimotor up: --record: {a.record} exists", file=sys.stderr)
            return 2
        wanted = ["recorder", *(s for s in wanted if s != "recorder")]
        per_service["recorder"] = ["--path", str(Path(a.record).resolve())]
    if a.viz is not None:
        if "viz" not in wanted:
            wanted.append("viz")
        per_service.setdefault("viz", []).extend(["--port", str(a.viz)])
    try:
        import importlib

        from sensorimotor.config import unknown_environment

        classes = [
            importlib.import_module(f"services.{n}.main").Settings for n in ["router", *wanted]
        ]
    except (ImportError, AttributeError) as exc:
        print(f"sensorimotor up: cannot read the services' settings: {exc}", file=sys.stderr)
        return 2
    unknown = unknown_environment(classes)
    if unknown:
        print("sensorimotor up: " + "\n  ".join(["the environment:", *unknown]), file=sys.stderr)
        return 2
    stray = sorted(set(per_service) - set(wanted))
    if stray:
        print(
            f"sensorimotor up: arguments for {', '.join(stray)}, which this stack does not "
            f"start (it starts {', '.join(wanted)})",
            file=sys.stderr,
        )
        return 2
    try:
        host, port = _endpoint_address(a.router)
        secure = _secure_configs(a.secure, ["router", *wanted])
    except ValueError as exc:
        print(f"sensorimotor up: {exc}", file=sys.stderr)
        return 2

    if a.log_level:  # for every service started (and restarted) from here
        from sensorimotor.config import LOG_LEVEL

        os.environ[LOG_LEVEL] = a.log_level
    # The stack's id, for every service it starts: they follow only its own sim, even on
    # a bus another stack reached (sensorimotor.logic.simlock).  The router's port names
    # it, so that an `up --no-router` joining the same router joins the same stack.
    os.environ.setdefault("SENSORIMOTOR_BUS_STACK", f"up{port}")
    # Every service's arguments, checked as each service will check them, before
    # anything starts: a refused setting once left `up` running the rest without it.
    arguments: dict[str, list[str]] = {}
    if not a.no_router:
        arguments["router"] = ["--listen", a.router, "--robot", a.robot, *secure["router"]]
    folder = lock = None
    if "estimator" in wanted or "controller" in wanted:
        try:
            folder, lock = claim_state_folder(a.robot, a.state_dir, a.fresh)
        except ValueError as exc:
            print(f"sensorimotor up: {exc}", file=sys.stderr)
            return 2
    # What a restarted service must not forget: the estimator's snapshot, the
    # controller's targets, in the robot's state folder (kept across runs).
    kept = {}
    if folder is not None:
        kept = {
            "estimator": ["--snapshot", str(folder / "estimator.msgpack")],
            "controller": ["--state-file", str(folder / "controller.state")],
        }
    # The sensors that are part of this stack: the ones it starts (a stranger that
    # holds a token and streams features is not adopted; see sensorimotor.logic.roster)
    from sensorimotor.keys import NOT_SENSORS

    members = ",".join(n for n in wanted if n not in NOT_SENSORS)
    for name in ("estimator", "controller"):
        if name in wanted and members:
            kept.setdefault(name, []).extend(["--sensors", members])
    common = ["--robot", a.robot, "--connect", a.router]
    for name in wanted:
        arguments[name] = [
            *common,
            "--scene",
            a.scene,
            *secure[name],
            *kept.get(name, []),
            *per_service.get(name, []),
        ]
    problems = check_settings(arguments)
    if problems:
        if lock is not None:
            lock.close()
        print(
            "sensorimotor up: nothing started; " + "\n  ".join(["bad settings:", *problems]),
            file=sys.stderr,
        )
        return 2
    if not a.no_router and port_answers(host, port):
        if lock is not None:
            lock.close()
        print(
            f"sensorimotor up: {a.router} is held by another process (another stack's "
            "router?); choose a free port with --router, or join it with --no-router",
            file=sys.stderr,
        )
        return 1
    stack = Stack(grace=a.grace)
    stopping = threading.Event()

    def on_signal(signum, _frame):
        stopping.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    board = None
    try:
        if folder is not None:
            print(f"[up] state folder {folder} (what the estimator learnt, the targets)")
        if not a.no_router:
            router = stack.start("router", arguments["router"])
            if not _router_listens(router, host, port, 15.0):
                print(
                    f"sensorimotor up: the router did not listen on {a.router}"
                    + (f" (it exited with code {router.returncode})" if router.poll() else ""),
                    file=sys.stderr,
                )
                return 1
        for name in wanted:
            stack.start(name, arguments[name])
        print(
            f"[up] running {', '.join(['router'] * (not a.no_router) + wanted)} for robot "
            f"{a.robot!r}, scene {a.scene}, {a.mode}; Ctrl-C stops everything",
            flush=True,
        )
        restarts = Restarts()
        operator = _secure_configs(a.secure, ["operator"])["operator"]  # [] or its flag
        board = _Board(a, operator[-1] if operator else "")
        while not stopping.wait(0.1):
            board.serve(lambda: restarts.report(stack.procs, ["router", *wanted]))
            for name, rc in stack.poll():
                stack.procs = [(n, p) for n, p in stack.procs if n != name]
                restarts.record(name, rc)
                if rc == 2:  # bad settings, which a restart repeats: the stack stops
                    print(
                        f"[up] {name} refused its settings (exit code 2): stopping the stack",
                        flush=True,
                    )
                    code = 2
                    stopping.set()
                    break
                if a.no_restart:
                    print(f"[up] {name} exited with code {rc}; not restarted", flush=True)
                    code = code or (rc if rc else 0)
                    continue
                wait = restarts.exited(name)
                print(
                    f"[up] {name} exited with code {rc}; restarting it in {wait:g} s "
                    f"(restart {restarts.count[name]})",
                    flush=True,
                )
            for name in restarts.due():
                stack.start(name, arguments[name])
    finally:
        if board is not None:
            board.close()
        stack.stop()
        if lock is not None:
            lock.close()
        for s, h in old.items():
            signal.signal(s, h)
    return code


def _router_listens(router: subprocess.Popen, host: str, port: int, timeout: float) -> bool:
    """Whether ``router`` came up listening on host:port within ``timeout``: the port
    answers while the process still runs (a router that could not bind exits, and the
    port that answers then is someone else's)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if router.poll() is not None:
            return False
        if port_answers(host, port):
            time.sleep(0.3)  # a router that lost the race to bind exits at once
            return router.poll() is None
        time.sleep(0.1)
    return False


def state_folder(robot: str, given: str | None = None, environ=None) -> Path:
    """Where ``up`` keeps what a robot's stack learnt: ``given``, else
    ``$XDG_STATE_HOME/sensorimotor/<robot>``, else ``~/.local/state/sensorimotor/<robot>``."""
    if given:
        return Path(given).expanduser().resolve()
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base).expanduser().resolve() / "sensorimotor" / robot


#: The files of a state folder, each a service's (moved aside together by --fresh).
STATE_FILES = ("estimator.msgpack", "controller.state")


def claim_state_folder(robot: str, given: str | None, fresh: bool):
    """The state folder, made and locked for this ``up`` (the lock is the open file
    returned; closing it releases the folder); with ``fresh`` its files are first moved
    into ``previous-<time>/`` beside them (nothing learnt is deleted).  ValueError when
    another ``up`` holds it: two estimators writing one snapshot would each restore the
    other's."""
    import fcntl

    folder = state_folder(robot, given)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = open(folder / "up.lock", "a+")
    except OSError as exc:
        raise ValueError(f"--state-dir: cannot use {folder}: {exc}") from exc
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.seek(0)
        holder = lock.read().strip() or "?"
        lock.close()
        raise ValueError(
            f"the state folder {folder} is held by another sensorimotor up (pid {holder}); "
            "give this stack its own with --state-dir, or another --robot"
        ) from None
    lock.seek(0)
    lock.truncate()
    lock.write(str(os.getpid()))
    lock.flush()
    if fresh:
        present = [folder / f for f in STATE_FILES if (folder / f).exists()]
        if present:
            aside = folder / f"previous-{time.strftime('%Y%m%dT%H%M%S')}"
            aside.mkdir(exist_ok=True)
            for f in present:
                f.rename(aside / f.name)
            names = ", ".join(f.name for f in present)
            print(f"[up] --fresh: the last run's {names} moved to {aside}")
    return folder, lock


def check_settings(arguments: dict[str, list[str]]) -> list[str]:
    """Each service's arguments parsed as the service itself parses them (its settings
    from the same environment and files): what each refuses, by service."""
    import contextlib
    import importlib
    import io

    problems = []
    for name, args in arguments.items():
        try:
            module = importlib.import_module(f"services.{name}.main")
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                if hasattr(module, "parse"):
                    module.parse(args)
                else:  # a sensor kind: the shared sensor shell's
                    from services.sensor.main import parse as sensor_parse

                    sensor_parse(name, args)
        except SystemExit:  # argparse's own error
            said = err.getvalue().strip().splitlines() or [f"bad arguments {args}"]
            problems.append(f"{name}: {said[-1]}")
        except (ValueError, ImportError) as exc:
            problems.append(f"{name}: {exc}")
    return problems


class _Board:
    """``up``'s own queryable, ``up/state``: its processes, their restarts and last
    exits, for ``sensorimotor status``.  Queries queue in Zenoh's channel and are
    answered from ``up``'s loop (no work in a Zenoh callback).  Without a router that
    answers, ``up`` runs on without it, and says so."""

    def __init__(self, a, config: str):
        """``config``: the Zenoh file ``up`` logs in with ("": none, or $ZENOH_CONFIG)."""
        from sensorimotor.config import BusSettings
        from sensorimotor.keys import Keys
        from sensorimotor.transport.bus import open_session

        self.key = Keys(a.robot).up_state
        self.session = self.queryable = None
        try:
            bus = BusSettings(
                robot=a.robot, connect=[a.router], connect_timeout=10.0, zenoh_config=config
            )
            self.session = open_session(bus)
            self.queryable = self.session.declare_queryable(self.key)
        except (ConnectionError, ValueError) as exc:
            print(f"[up] no {self.key} queryable: {exc}", flush=True)

    def serve(self, report) -> None:
        import logging

        from sensorimotor.transport.service import answer

        while self.queryable is not None and (query := self.queryable.try_recv()) is not None:
            answer(query, self.key, report, logging.getLogger("sensorimotor.up"))

    def close(self) -> None:
        if self.queryable is not None:
            self.queryable.undeclare()
        if self.session is not None:
            self.session.close()


# ------------------------------------------------------------- bus commands
def _floats(name: str, text: str, size: int | None = None) -> list[float]:
    from sensorimotor.config import float_list

    try:
        v = float_list(name, text)
    except ValueError as exc:
        raise SystemExit(f"sensorimotor: {exc}") from None
    if size is not None and len(v) != size:
        raise SystemExit(f"sensorimotor: {name}: expected {size} numbers, got {len(v)}")
    return v


def cmd_status(a) -> int:
    """The stack's state once, or with ``--watch`` refreshed in place until Ctrl-C (a
    router that goes away ends it, in one line, as when there is none)."""
    import contextlib
    import io

    from sensorimotor.transport.bus import StopSignal

    with cli_bus.client(a) as session:
        if a.watch is None:
            return _status(a, session)
        # Ctrl-C sets an event, checked between frames: a KeyboardInterrupt raised in the
        # middle of a Zenoh query once left the CLI spinning, deaf to the signal, for 30 s
        # (its queries time out in 5 s each, inside the grace)
        with StopSignal(grace=30.0) as stop:
            while not stop.is_set():
                text = io.StringIO()
                with contextlib.redirect_stdout(text):
                    _status(a, session)
                stamp = time.strftime("%H:%M:%S")
                # home the cursor and clear the screen, then the whole frame at once
                frame = f"\033[H\033[J{text.getvalue()}({stamp}, every {a.watch:g} s)\n"
                sys.stdout.write(frame)
                sys.stdout.flush()
                stop.wait(a.watch)
        return 130


def _restarts(services: dict) -> str:
    """``up/state``'s services in one line: who was restarted, how often, and why."""
    said = []
    for name, sv in services.items():
        if sv["restarts"] or not sv["running"]:
            what = f"{name} restarted ×{sv['restarts']}"
            if sv["last_exit"] is not None:
                what += f" (last exit {sv['last_exit']}, {sv['exited_ago']:g} s ago)"
            if not sv["running"]:
                what += " — down" + (
                    f", back in {sv['restart_in']:g} s" if sv["restart_in"] is not None else ""
                )
            said.append(what)
    return "; ".join(said) or f"{len(services)} processes, none restarted"


def _status(a, session) -> int:
    import json

    from sensorimotor.keys import Keys

    k = Keys(a.robot)
    alive = sorted(
        str(r.ok.key_expr).rsplit("/", 1)[-1]
        for r in session.liveliness().get(k.all_alive, timeout=3.0)
        if r.ok is not None
    )
    ok_c, ctl = cli_bus.query(session, k.controller_state)
    ok_e, est = cli_bus.query(session, k.estimator_state)
    ok_u, up = cli_bus.query(session, k.up_state, timeout=1.0)  # only `sensorimotor up` answers
    if a.json:
        out = {"alive": alive, "controller": ctl, "estimator": est, "up": up if ok_u else None}
        print(json.dumps(out, indent=2))
        return 0
    print(f"robot {a.robot!r} via {a.router}: alive {', '.join(alive) or 'nothing'}")
    if ok_u:
        print("up: " + _restarts(up["services"]))
    if ok_c:
        y = ctl["features"]
        print(
            f"controller: {ctl['status']}{' (' + ctl['reason'] + ')' if ctl.get('reason') else ''}"
            f"; y = {_fmt(y)}, y* = {_fmt(ctl['target'])} ({', '.join(ctl['names'])}), "
            f"‖y − y*‖ = {_fmt(ctl['error_norm'])} of {_fmt(ctl['initial_error_norm'])}"
        )
    else:
        print(f"controller: {ctl.get('error')}")
    if ok_e:
        print(
            f"estimator: {est['method']}, {est['updates']} updates, "
            f"{est['inflations']} inflations, owners {est['owners']}"
        )
        for sid, s in est["sensors"].items():
            print(
                f"  {sid:<12} {s['kind'] or '?':<10} {'stale' if s['stale'] else 'fresh':<6} "
                f"updates {s['updates']:<6} rejected {s['rejected']:<4} lost {s['lost']:<4} "
                f"nis {_fmt(s['nis'])}"
            )
        for row, name in zip(est["jacobian"], est["features"], strict=True):
            print(f"  ∂{name}/∂x = {_fmt(row)}")
    else:
        print(f"estimator: {est.get('error')}")
    return 0


def _bus_key(a, key: str) -> str:
    """``key`` under the robot's prefix (``robot/state``), or whole when it names one."""
    from sensorimotor.keys import ROOT, Keys

    return key if key.startswith(ROOT + "/") else f"{Keys(a.robot).prefix}/{key}"


def _samples(a, key: str, seconds: float | None, count: int | None):
    """(wall time, key, encoding, payload) of each sample on ``key``, as they come, for
    ``seconds`` (None: until Ctrl-C) or ``count`` samples.  The subscriber's callback
    only queues: the printing happens here."""
    import queue

    q: queue.Queue = queue.Queue(maxsize=10_000)

    def on_sample(s):
        try:
            q.put_nowait((time.monotonic(), str(s.key_expr), str(s.encoding), s.payload.to_bytes()))
        except queue.Full:  # a reader too slow for the stream: drop, never block zenoh
            pass

    with cli_bus.client(a) as session:
        sub = session.declare_subscriber(_bus_key(a, key), on_sample)
        try:
            end = None if seconds is None else time.monotonic() + seconds
            n = 0
            while (end is None or time.monotonic() < end) and (count is None or n < count):
                try:
                    item = q.get(timeout=0.1)
                except queue.Empty:
                    continue
                n += 1
                yield item
        finally:
            sub.undeclare()


def cmd_echo(a) -> int:
    """One JSON line per message on KEY, decoded (msgpack or JSON)."""
    import json

    from sensorimotor.messages import decode_any

    for _, key, encoding, payload in _samples(a, a.key, a.seconds, a.count):
        line = {"key": key, "encoding": encoding, "message": decode_any(payload)}
        print(json.dumps(line, default=str), flush=True)
    return 0


def cmd_hz(a) -> int:
    """How often KEY is published: messages per second over a window, and the intervals."""
    import numpy as np

    times = [t for t, *_ in _samples(a, a.key, a.seconds, None)]
    if len(times) < 2:
        print(f"{a.key}: {len(times)} messages in {a.seconds:g} s (too few for a rate)")
        return 1
    dt = np.diff(times)
    rate = (len(times) - 1) / (times[-1] - times[0])
    print(
        f"{a.key}: {rate:.1f} Hz over {len(times)} messages; interval mean "
        f"{1e3 * dt.mean():.1f} ms, min {1e3 * dt.min():.1f}, max {1e3 * dt.max():.1f}, "
        f"std {1e3 * dt.std():.1f}"
    )
    return 0


def cmd_schemas(a) -> int:
    """Write (or ``--check``) the JSON Schema of every message kind in ``--out``, and of
    every queryable's reply in ``--out``/replies."""
    import json

    from sensorimotor.messages import SCHEMAS, json_schema
    from sensorimotor.replies import REPLIES, reply_schema

    out = Path(a.out)
    files = {out / f"{kind}.schema.json": json_schema(kind) for kind in SCHEMAS}
    for key in REPLIES:
        name = key.replace("/", ".").replace("<sensor>", "sensor")
        files[out / "replies" / f"{name}.schema.json"] = reply_schema(key)
    stale = []
    for path, schema in files.items():
        text = json.dumps(schema, indent=2, ensure_ascii=False) + "\n"
        if a.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(str(path))
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    if stale:
        print(
            f"sensorimotor schemas: not what messages.py and replies.py say: {', '.join(stale)}",
            file=sys.stderr,
        )
        return 1
    if not a.check:
        print(f"wrote {len(files)} schemas in {out}")
    return 0


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return f"{v:.4g}"


def cmd_target(a) -> int:
    import json

    from sensorimotor.keys import Keys

    target = _floats("target", a.values)
    with cli_bus.client(a) as session:
        ok, out = cli_bus.query(
            session, Keys(a.robot).controller_target, json.dumps({"target": target}).encode()
        )
    print(json.dumps(out))
    return 0 if ok else 1


def _adopt(a, sensor: str) -> int:
    """Make ``sensor`` part of the stack: the adopt op of the estimator and the
    controller, which use no stranger's features (sensorimotor.logic.roster)."""
    import json

    from sensorimotor.keys import Keys

    keys = Keys(a.robot)
    body = json.dumps({"op": "adopt", "sensor": sensor}).encode()
    code = 0
    with cli_bus.client(a) as session:
        for key in (keys.estimator_control, keys.controller_control):
            ok, out = cli_bus.query(session, key, body)
            print(f"{key.rsplit('/', 2)[-2]}: {json.dumps(out)}", flush=True)
            code = code or (0 if ok else 1)
    return code


def cmd_adopt(a) -> int:
    return _adopt(a, a.sensor)


def cmd_relocate(a) -> int:
    import json

    from sensorimotor.keys import Keys

    req: dict = {"op": "relocate", "announce": not a.silent}
    for name in ("rotate", "about", "shift", "pos"):
        if getattr(a, name):
            req[name] = _floats(f"--{name}", getattr(a, name), 3)
    with cli_bus.client(a) as session:
        ok, out = cli_bus.query(
            session, Keys(a.robot).sensor_control(a.sensor), json.dumps(req).encode()
        )
    print(json.dumps(out))
    return 0 if ok else 1


def cmd_explore(a) -> int:
    """The paper's exploration phase: the estimator keeps samples, the controller tours
    the workspace, then the estimator places its units on the poses visited."""
    import json
    import time

    from sensorimotor.keys import Keys

    k = Keys(a.robot)
    tour = {"op": "explore", "poses": a.poses, "amplitude": a.amplitude, "step": a.step}
    tour["seed"] = a.seed
    with cli_bus.client(a) as session:

        def ask(key, body, what):
            ok, out = cli_bus.query(session, key, json.dumps(body).encode())
            if not ok:
                raise SystemExit(f"sensorimotor explore: {what}: {out.get('error', out)}")
            return out

        # The tour starts from the pose the robot stands at: wait for the controller's
        # first robot state (a stack just started may not have sent it yet).
        deadline = time.monotonic() + min(a.timeout, 30.0)
        while True:
            ok, st = cli_bus.query(session, k.controller_state)
            if ok and st.get("pose") is not None:
                break
            if time.monotonic() > deadline:
                why = "no robot state yet (is the sim running?)" if ok else st.get("error")
                raise SystemExit(f"sensorimotor explore: controller: {why}")
            time.sleep(0.2)
        ask(k.estimator_control, {"op": "explore", "action": "start"}, "estimator")
        out = ask(k.controller_control, tour, "controller")
        print(f"touring {a.poses} key poses, {out['waypoints']} waypoints", flush=True)
        deadline, last, shown = time.monotonic() + a.timeout, None, 0

        def passed(upto: int) -> None:
            # key poses the tour went through between two polls: said, not skipped
            nonlocal shown
            for p in range(shown + 1, upto):
                print(f"  key pose {p}/{a.poses}: passed", flush=True)
            shown = max(shown, upto - 1)

        while True:
            ok, st = cli_bus.query(session, k.controller_state)
            where = st.get("tour") if ok else None
            if ok and where is None:
                passed(a.poses + 1)
                break
            if where and where != last:
                passed(where["pose"])
                print(
                    f"  key pose {where['pose']}/{where['poses']}: {where['doing']} "
                    f"(waypoint {where['waypoint']}/{where['waypoints']})",
                    flush=True,
                )
                shown, last = max(shown, where["pose"]), where
            if time.monotonic() > deadline:
                cli_bus.query(
                    session,
                    k.controller_control,
                    json.dumps({"op": "explore", "cancel": True}).encode(),
                )
                raise SystemExit(f"sensorimotor explore: the tour did not end in {a.timeout} s")
            time.sleep(0.5)
        body = {"op": "explore", "action": "finish"}
        if a.shape:
            body["shape"] = [int(v) for v in _floats("--shape", a.shape)]
        placed = ask(k.estimator_control, body, "estimator")
    print(json.dumps(placed))
    return 0


def compose_command() -> list[str]:
    """``docker compose`` (v2) when it works, else Debian's ``docker-compose`` (1.29)."""
    try:
        if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
            return ["docker", "compose"]
    except FileNotFoundError:
        pass
    return ["docker-compose"]


def cmd_swap(a) -> int:
    """Stop one sensor container and start another (the tracker is in profile ``alt``).
    Only a compose stack has containers: against a stack of ``sensorimotor up`` (or
    none) it says so and changes nothing, rather than starting a stray project."""
    compose = compose_command()
    try:
        running = subprocess.run(
            [*compose, "ps", "-q", a.old], cwd=CHECKOUT, capture_output=True, text=True
        )
    except FileNotFoundError:
        print("sensorimotor swap: no docker compose here", file=sys.stderr)
        return 2
    if running.returncode or not running.stdout.strip():
        print(
            f"sensorimotor swap: no running compose container for {a.old!r} here; swap works "
            "on a docker compose stack (under `sensorimotor up`, start the stack with "
            f"--services naming {a.new!r} instead)",
            file=sys.stderr,
        )
        return 2
    # the new sensor is part of the stack from now: an operator's act, which the
    # estimator and the controller are told (a sensor they were not would be ignored)
    if _adopt(a, a.new):
        print(f"sensorimotor swap: {a.new!r} was not adopted; nothing swapped", file=sys.stderr)
        return 1
    steps = [
        [*compose, "stop", a.old],
        [*compose, "--profile", "alt", "up", "-d", "--no-deps", a.new],
    ]
    for cmd in steps:
        print("+ " + " ".join(cmd), flush=True)
        rc = subprocess.run(cmd, cwd=CHECKOUT).returncode
        if rc:
            return rc
    return 0


def _bus_arguments(p) -> None:
    p.add_argument("--robot", default="robot", help="robot id")
    p.add_argument("--router", default="tcp/127.0.0.1:7447", help="router endpoint")
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="seconds to wait for the router before saying there is no stack (default 5)",
    )
    from sensorimotor.config import zenoh_config_argument

    zenoh_config_argument(p)


def build_parser() -> argparse.ArgumentParser:
    from sensorimotor.config import LOG_LEVELS

    ap = argparse.ArgumentParser(prog="sensorimotor", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="run the stack as local processes")
    up.add_argument(
        "--scene", help="beam, ultrasound or planar (default: SENSORIMOTOR_SCENE, else beam)"
    )
    up.add_argument("--method", help="the estimator's method (kalman, broyden, distributed, ...)")
    up.add_argument("--target", help="the controller's y*, comma-separated")
    up.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KIND.NAME=VALUE",
        help="an option of one sensor service, e.g. camera.output=samples (repeatable)",
    )
    up.add_argument("--services", help="comma-separated services to start (default: the scene's)")
    mode = up.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="mode", action="store_const", const="lockstep")
    mode.add_argument("--realtime", dest="mode", action="store_const", const="realtime")
    up.set_defaults(mode="realtime", func=cmd_up)
    up.add_argument("--robot", default="robot", help="robot id (keys sensorimotor/<robot>/...)")
    up.add_argument("--router", default="tcp/127.0.0.1:7447", help="router endpoint")
    up.add_argument("--no-router", action="store_true", help="use a router that already runs")
    up.add_argument(
        "--secure",
        metavar="DIR",
        help="TLS, passwords and access control: each service's DIR/<name>.json5, as "
        "deploy/secure/make-secrets.sh DIR writes them (with --router tls/...)",
    )
    up.add_argument(
        "--record",
        metavar="PATH",
        help="record the run to this MCAP file (the recorder service, from the start)",
    )
    up.add_argument(
        "--viz",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="the live view for the Foxglove app on ws://127.0.0.1:PORT (default 8765)",
    )
    up.add_argument(
        "--state-dir",
        metavar="DIR",
        help="where the estimator's snapshot and the controller's targets are kept across "
        "runs and crashes (default: $XDG_STATE_HOME/sensorimotor/<robot>)",
    )
    up.add_argument(
        "--fresh",
        action="store_true",
        help="start from A0 and the default target: the state folder's files are moved "
        "aside, into its previous-<time>/",
    )
    up.add_argument("--grace", type=float, default=5.0, help="seconds to stop before SIGKILL")
    up.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        help="every service's log level (default: $SENSORIMOTOR_LOG_LEVEL, else info)",
    )
    up.add_argument(
        "--no-restart",
        action="store_true",
        help="leave a service that exits down (by default it is restarted, with a backoff)",
    )

    st = sub.add_parser("status", help="what runs, the controller's error, the estimate")
    _bus_arguments(st)
    st.add_argument("--json", action="store_true", help="the raw states as JSON")
    st.add_argument(
        "--watch",
        type=float,
        nargs="?",
        const=1.0,
        metavar="S",
        help="refresh in place every S seconds (default 1) until Ctrl-C",
    )
    st.set_defaults(func=cmd_status)

    tg = sub.add_parser("target", help="set the target y*")
    tg.add_argument("values", help="y*, comma-separated, e.g. -5.0,-0.2")
    _bus_arguments(tg)
    tg.set_defaults(func=cmd_target)

    rl = sub.add_parser("relocate", help="move a camera or tracker at run time")
    rl.add_argument("sensor", help="sensor id, e.g. camera")
    for name, what in (
        ("rotate", "rotation vector, rad, world frame"),
        ("about", "point to rotate about (an orbit), m"),
        ("shift", "translation, m, world frame"),
        ("pos", "absolute position, m"),
    ):
        rl.add_argument(f"--{name}", help=f"x,y,z: {what}")
    rl.add_argument("--silent", action="store_true", help="a bump: do not announce it")
    _bus_arguments(rl)
    rl.set_defaults(func=cmd_relocate)

    ex = sub.add_parser(
        "explore", help="tour the workspace, then place the distributed estimator's units"
    )
    ex.add_argument("--poses", type=int, default=6, help="key poses to visit (default 6)")
    ex.add_argument(
        "--amplitude", type=float, default=0.05, help="probe, fraction of the box (0.05)"
    )
    ex.add_argument("--step", type=float, default=0.05, help="most motion per action (0.05)")
    ex.add_argument("--seed", type=int, default=0, help="seed of the key poses")
    ex.add_argument("--shape", help="the units' lattice, e.g. 6 or 3,3 (default: as now)")
    ex.add_argument("--timeout", type=float, default=600.0, help="seconds for the tour")
    _bus_arguments(ex)
    ex.set_defaults(func=cmd_explore)

    ec = sub.add_parser("echo", help="print each message on a key, decoded, one JSON line each")
    ec.add_argument("key", help="e.g. robot/state, sensors/*/features (under the robot)")
    ec.add_argument("--count", type=int, help="stop after this many messages")
    ec.add_argument("--seconds", type=float, help="stop after this long (default: Ctrl-C)")
    _bus_arguments(ec)
    ec.set_defaults(func=cmd_echo)

    hz = sub.add_parser("hz", help="how often a key is published")
    hz.add_argument("key", help="e.g. robot/state (under the robot)")
    hz.add_argument("--seconds", type=float, default=5.0, help="window (default 5 s)")
    _bus_arguments(hz)
    hz.set_defaults(func=cmd_hz)

    sc = sub.add_parser(
        "schemas", help="write the JSON Schema of every message kind and queryable reply"
    )
    sc.add_argument("--out", default="docs/schemas", help="folder (default docs/schemas)")
    sc.add_argument("--check", action="store_true", help="exit 1 unless they are up to date")
    sc.set_defaults(func=cmd_schemas)

    from services.cli.recording import add_parsers

    add_parsers(sub, _bus_arguments)

    sw = sub.add_parser("swap", help="docker compose: stop a sensor container, start another")
    sw.add_argument("old", help="service to stop, e.g. camera")
    sw.add_argument("new", help="service to start, e.g. tracker")
    _bus_arguments(sw)
    sw.set_defaults(func=cmd_swap)
    ad = sub.add_parser(
        "adopt", help="make a sensor part of the stack (the estimator and controller use it)"
    )
    ad.add_argument("sensor", help="the sensor's id, e.g. tracker")
    _bus_arguments(ad)
    ad.set_defaults(func=cmd_adopt)
    return ap


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return a.func(a)
    except BrokenPipeError:  # `sensorimotor status | head`
        sys.stderr.close()
        return 0
    except ConnectionError as exc:  # no router: one line, not a traceback
        print(
            f"sensorimotor {a.command}: no stack at {getattr(a, 'router', '?')}: {exc}",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:  # Ctrl-C ends an echo or hz
        return 130


if __name__ == "__main__":
    sys.exit(main())
