"""A stack of local service processes on loopback, for tests and benchmarks.

    stack = LocalStack("bench")
    stack.start("router")
    stack.start("sim", "--scene", "beam", "--mode", "lockstep")
    stack.connect()
    stack.wait_alive("sim")
    ok, state = stack.query("sim/control?format=json", b'{"op": "status"}')
    stack.close()

Every session here is a client of one router on ``tcp/127.0.0.1:<free port>`` with
multicast scouting off, so that parallel stacks never meet.  ``LocalStack(robot,
secure=DIR)`` runs the secure profile instead (``deploy/secure/make-secrets.sh DIR``): the
router on ``tls/``, each service with its own identity's ``DIR/<service>.json5``, and
the client as the operator.
"""

from __future__ import annotations

import atexit
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import zenoh

from sensorimotor.transport.launch import launch

#: The checkout's root (services/ and shared/ beside each other), when run from one.
ROOT = Path(__file__).resolve().parents[1]


def python(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``python ARGS`` in the checkout (this interpreter), its output captured: the
    generated pages' ``--check`` runs."""
    return subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


class NoReply(LookupError):  # noqa: N818 (a condition, not an error of the caller)
    """A query that nothing answered."""


class StopFailed(RuntimeError):  # noqa: N818
    """A service that did not stop on SIGINT."""


#: ``SENSORIMOTOR_PORTS=LO-HI``: the ports :func:`free_port` gives, each process's own
#: range (a test worker's, so that parallel workers' stacks never meet on a port).
PORTS_ENV = "SENSORIMOTOR_PORTS"
_next_port: list[int] = []  # the range's next candidate, once drawn


def port_range(env=os.environ) -> tuple[int, int] | None:
    """``SENSORIMOTOR_PORTS`` as (lo, hi), inclusive; None when unset."""
    text = env.get(PORTS_ENV, "").strip()
    if not text:
        return None
    try:
        lo, hi = (int(v) for v in text.split("-"))
    except ValueError:
        raise ValueError(f"{PORTS_ENV}: expected LO-HI, like 20000-21999, got {text!r}") from None
    if not 1024 <= lo < hi <= 65535:
        raise ValueError(f"{PORTS_ENV}: expected 1024 <= LO < HI <= 65535, got {text!r}")
    return lo, hi


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now: the kernel's pick, or with
    ``SENSORIMOTOR_PORTS`` set, the next one of that range that binds (round-robin, from a
    random start, so that a child with the same range starts elsewhere).  A range below
    the kernel's ephemeral ports (32768 up, here) also keeps a port from being taken
    as the source port of some connection between this call and the router's listen."""
    bounds = port_range()
    if bounds is None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]
    lo, hi = bounds
    if not _next_port or not lo <= _next_port[0] <= hi:
        _next_port[:] = [lo + secrets.randbelow(hi - lo + 1)]
    for _ in range(hi - lo + 1):
        port = _next_port[0]
        _next_port[0] = lo if port >= hi else port + 1
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:  # taken: the next one
                continue
            return port
    raise OSError(f"{PORTS_ENV}={lo}-{hi}: no port of the range is free")


def client_config(endpoint: str, file: str | os.PathLike | None = None) -> zenoh.Config:
    """A Zenoh client configuration for ``endpoint``, multicast scouting off, read from
    ``file`` first if given (a secure identity's)."""
    conf = zenoh.Config() if file is None else zenoh.Config.from_file(str(file))
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


#: Stacks not yet closed: closed at exit, so that no service outlives its stack's
#: process, however that process ends short of SIGKILL.
_LIVE: weakref.WeakSet[LocalStack] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for stack in list(_LIVE):
        stack.close()


def _exit_on_sigterm() -> None:
    """On SIGTERM, stop the live stacks' services, then end by SIGTERM as the default
    would: a process left at the default ends with no ``finally`` and no atexit (a
    killed benchmark's services ran on for 50 minutes).  Only from the main thread, and
    never over a handler the program set itself."""
    if threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _stop_then_terminate)


def _stop_then_terminate(signum, frame) -> None:
    # (the services only: the client session may be mid-call in the interrupted code)
    for stack in list(_LIVE):
        stack.stop_services()
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


class LocalStack:
    """Services started as local processes around one router, for tests and benchmarks;
    ``client`` is a plain Zenoh client session (scouting off) once :meth:`connect`-ed.

    Each service runs as ``python -m services.<name>.main --robot <robot> --connect
    <endpoint>`` (the router: ``--listen``), its output written to a temporary file (or
    discarded, ``quiet``).  A file, not a pipe: a pipe nobody reads until the stop fills
    at 64 KiB and then blocks the service that logs into it.  :meth:`output` gives each
    service's exit code and the tail of its output, for a failure's message.
    """

    def __init__(self, robot: str, quiet: bool = False, secure: str | os.PathLike | None = None):
        #: quiet: discard the services' output (long runs must not fill a pipe)
        self.quiet = quiet
        self.port = free_port()
        #: the folder of the secure profile's files, or None: plain TCP
        self.secure = None if secure is None else Path(secure)
        self.endpoint = f"{'tcp' if secure is None else 'tls'}/127.0.0.1:{self.port}"
        self.robot = robot
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}  # name -> its output's open temporary file
        self.client = None
        _LIVE.add(self)
        _exit_on_sigterm()

    def start(self, service: str, *args: str, name: str | None = None, env=None):
        name = name or service
        extra = [] if service == "router" else ["--connect", self.endpoint]
        if service == "router":
            extra = ["--listen", self.endpoint]
        if self.secure is not None:
            extra += ["--zenoh-config", str(self.identity(service))]
        if not self.quiet:
            old = self._logs.pop(name, None)
            if old is not None:
                old.close()
            self._logs[name] = tempfile.TemporaryFile(prefix=f"{name}-")  # (binary)
        self.procs[name] = launch(
            service,
            ["--robot", self.robot, *extra, *args],
            env={**os.environ, **(env or {})},
            stdout=subprocess.DEVNULL if self.quiet else self._logs[name],
            stderr=subprocess.STDOUT,
            text=True,
        )
        return self.procs[name]

    def identity(self, name: str) -> Path | None:
        """The secure profile's configuration file of identity ``name`` (None: plain)."""
        return None if self.secure is None else self.secure / f"{name}.json5"

    def login(self, identity: str = "operator") -> zenoh.Session:
        """A new client session; in the secure profile, as ``identity`` (which must be
        one: a refused login raises zenoh.ZError after the connect timeout)."""
        return zenoh.open(client_config(self.endpoint, self.identity(identity)))

    def connect(self, timeout: float = 15.0):
        """Open the client (the operator, in the secure profile), retrying while the
        router starts."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.client = self.login()
                return self.client
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def wait_alive(self, *services: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            replies = self.client.liveliness().get(
                f"sensorimotor/{self.robot}/alive/*", timeout=1.0
            )
            have = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}
            if set(services) <= have:
                return
            time.sleep(0.1)
        raise TimeoutError(f"not alive after {timeout} s: {set(services) - have}; {self.output()}")

    def key(self, rest: str) -> str:
        return f"sensorimotor/{self.robot}/{rest}"

    def wait_converged(
        self, timeout: float, features=None, poll: float = 0.2, fraction: float = 0.05
    ) -> tuple[dict, dict]:
        """``controller/state`` once it servos ``features`` (any, if None) and
        ‖e‖/‖e₀‖ ≤ ``fraction`` in the median of 5 readings, or it says converged in 5
        readings running (within the features' noise: a target near where the robot
        stands has a small e₀); and its ``counts`` at the first reading that was within
        (or said converged).  TimeoutError, with the last readings, after ``timeout`` s."""
        import numpy as np

        deadline, recent, said, first, st = time.monotonic() + timeout, [], [], None, None
        while time.monotonic() < deadline:
            try:
                ok, st = self.query("controller/state?format=json", timeout=3.0)
            except NoReply:
                ok = False
            # (initial_error_norm is None until the controller's first action)
            if (
                ok
                and (features is None or st["names"] == list(features))
                and st["error_norm"] is not None
                and st["initial_error_norm"]
            ):
                recent = [*recent[-4:], st["error_norm"] / st["initial_error_norm"]]
                said = [*said[-4:], st["status"] == "converged"]
                if first is None and (recent[-1] <= fraction or said[-1]):
                    first = dict(st["counts"])
                if len(recent) == 5 and (np.median(recent) <= fraction or all(said)):
                    return st, first
            time.sleep(poll)
        raise TimeoutError(f"not converged on {features} in {timeout} s: {recent}; {st}")

    def query(self, rest: str, payload=None, timeout: float = 10.0):
        """One reply: (ok, body) with body parsed from JSON when ?format=json."""
        kwargs = {} if payload is None else {"payload": payload}
        replies = list(self.client.get(self.key(rest), timeout=timeout, **kwargs))
        if not replies:
            raise NoReply(f"no reply to {rest}")
        r = replies[0]
        raw = (r.ok or r.err).payload.to_bytes()
        try:
            body = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            import msgpack

            try:
                body = msgpack.unpackb(raw, raw=False)
            except Exception:  # a router's own error reply (a timeout): plain text
                body = {"error": raw.decode(errors="replace")}
        return r.ok is not None, body

    def log_of(self, name: str, tail: int | None = None) -> str:
        """What service ``name`` has written so far (its last ``tail`` characters);
        "" when quiet or never started."""
        f = self._logs.get(name)
        if f is None:
            return ""
        # pread, not seek and read: the service writes through the same open file, at
        # its offset, and a seek would move it back over what is there
        fd = f.fileno()
        size = os.fstat(fd).st_size
        start = 0 if tail is None else max(0, size - 4 * tail)  # (UTF-8: ≤ 4 bytes a char)
        text = os.pread(fd, size - start, start).decode(errors="replace")
        return text if tail is None else text[-tail:]

    def output(self, tail: int = 600) -> str:
        """Each service's exit code (None: running) and its output's last ``tail``
        characters."""
        parts = []
        for n, p in self.procs.items():
            text = self.log_of(n, tail).strip()
            parts.append(f"{n}: rc={p.poll()}" + (f"\n{text}" if text else ""))
        return "\n".join(parts)

    def stop(self, name: str, timeout: float = 10.0) -> str:
        """SIGINT to ``name``; its whole output once it exited.  StopFailed (after a
        SIGKILL) when it did not exit within ``timeout`` s."""
        p = self.procs.pop(name)
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
            raise StopFailed(f"{name} did not stop on SIGINT: {self.log_of(name, 2000)}") from None
        finally:
            out = self.log_of(name)
            f = self._logs.pop(name, None)
            if f is not None:
                f.close()
        return out

    def close(self) -> None:
        """Close the client and stop every service, the router last (again: nothing)."""
        _LIVE.discard(self)
        if self.client is not None:
            self.client.close()
            self.client = None
        self.stop_services()

    def stop_services(self) -> None:
        """Stop every service, the router last."""
        for name in [n for n in self.procs if n != "router"] + (
            ["router"] if "router" in self.procs else []
        ):
            try:
                self.stop(name)
            except StopFailed:
                pass


def rss_mb(pid: int) -> float:
    """The resident memory of process ``pid``, MB (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise LookupError(f"no VmRSS for process {pid}")


def queryables(sensor: str) -> list[str]:
    """Every queryable of a stack whose sensor is ``sensor`` (keys under the robot)."""
    from sensorimotor.keys import CONTROL_QUERYABLES, STATE_QUERYABLES

    return [q.replace("*", sensor) for q in (*STATE_QUERYABLES, *CONTROL_QUERYABLES)]


def features(sensor: str, state_seq: int, names, y, sigma=0.5) -> bytes:
    """A well-formed features message as a client (a fake sensor) would put it."""
    import numpy as np

    from sensorimotor.messages import encode

    y = np.asarray(y, dtype=float)
    return encode(
        "features",
        t=0.0,
        seq=1,
        source=sensor,
        sensor=sensor,
        modality="tracker",
        names=list(names),
        y=y,
        sigma=np.full(y.shape, float(sigma)),
        calibration="c0",
        state_seq=state_seq,
    )


def flood_payloads():
    """A flood's (key, payload) pairs, round-robin forever, on every key a client can
    put: commands, junk states and Jacobians, features stamped 10⁹ states ahead on the
    tracker's key and on ever new sensor ids, targets."""
    import itertools

    import numpy as np

    from sensorimotor.messages import encode

    def fake(sensor: str, seq: int) -> bytes:
        return features(sensor, seq, ["u1", "v1"], [1.0, 2.0])

    command = encode("command", t=0.0, seq=1, source="flood", u=np.array([0.01, -0.01]))
    target = json.dumps({"target": [300.0, 150.0]}).encode()
    junk = b"\x93\x01\x02"  # a msgpack array, not a map: refused by every decoder
    for k in itertools.count():
        yield "robot/command", command
        yield "robot/state", junk
        yield "world/state", junk
        yield "sensors/tracker/features", fake("tracker", 10**9)
        yield f"sensors/fake{k}/features", fake(f"fake{k}", 1)
        yield "controller/target", target
        yield "estimator/jacobian", junk


def wait_for(pred, timeout: float = 10.0, what: str = "condition"):
    """Poll ``pred`` until it returns something true (returned), or TimeoutError."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(0.005)
    raise TimeoutError(f"timed out waiting for {what}")
