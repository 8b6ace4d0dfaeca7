"""Zenoh session helpers: configuration, connecting with retries, clean shutdown.

The only module of the library (with the services) that imports zenoh.
"""

from __future__ import annotations

import faulthandler
import json
import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import NoReturn

import zenoh

from sensorimotor.config import BusSettings

log = logging.getLogger("sensorimotor.transport.bus")


#: Zenoh's own variable naming a configuration file (its CLI and examples read it too).
ZENOH_CONFIG = "ZENOH_CONFIG"


def config_file(bus: BusSettings) -> str | None:
    """The Zenoh JSON5 file this session starts from: ``bus.zenoh_config``, else
    ``$ZENOH_CONFIG``, else None."""
    return bus.zenoh_config or os.environ.get(ZENOH_CONFIG) or None


def zenoh_config(bus: BusSettings) -> zenoh.Config:
    """A Zenoh config for ``bus``: the file of :func:`config_file` if any (TLS,
    credentials, access control), then the project's settings on top: its mode and
    endpoints, multicast scouting off.

    Multicast does not cross Docker bridge networks, and tests must not find each other
    by accident, so peers are always named explicitly.

    Raises
    ------
    ValueError
        When the file cannot be read or is not a Zenoh configuration, naming it.
    """
    path = config_file(bus)
    if path is None:
        conf = zenoh.Config()
    else:
        if not os.path.isfile(path):
            raise ValueError(f"bus.zenoh_config: no such file {path!r}")
        try:
            conf = zenoh.Config.from_file(path)
        except (zenoh.ZError, OSError, ValueError) as exc:
            raise ValueError(f"bus.zenoh_config: {path!r} is not a Zenoh config: {exc}") from exc
    conf.insert_json5("mode", json.dumps(bus.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if bus.connect:
        conf.insert_json5("connect/endpoints", json.dumps(bus.connect))
    if bus.listen:
        conf.insert_json5("listen/endpoints", json.dumps(bus.listen))
    return conf


def open_session(bus: BusSettings) -> zenoh.Session:
    """Open a session, retrying until the router answers or ``connect_timeout`` passes.

    Raises
    ------
    ConnectionError
        When no router answered in time (the caller exits non-zero, so that a supervisor
        restarts it).
    """
    deadline = time.monotonic() + bus.connect_timeout
    delay = 0.1
    while True:
        try:
            return zenoh.open(zenoh_config(bus))
        except zenoh.ZError as exc:
            if bus.mode == "router":
                # a router waits for no one: what fails is its own listening (the port
                # is another's), and retrying it would only hide that for 30 s
                raise ConnectionError(f"bus.listen: cannot listen on {bus.listen}: {exc}") from exc
            if time.monotonic() >= deadline:
                raise ConnectionError(
                    f"bus.connect: no Zenoh router answered at {bus.connect} within "
                    f"{bus.connect_timeout:g} s ({exc})"
                ) from exc
            log.info("waiting for the router at %s (%s)", bus.connect, exc)
            time.sleep(delay)
            delay = min(2 * delay, 1.0)


class _StopEvent(threading.Event):
    """The stop event, whose waits wake every 0.2 s however long they are.

    A process-directed signal may land on any thread that does not block it, one of
    Zenoh's say; Python then runs its handler only when the main thread next wakes.  A
    main thread asleep in ``wait()`` with no (or a long) timeout slept through SIGTERM
    for good (the router did, and outlived a killed ``sensorimotor up``)."""

    SLICE = 0.2

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = self.SLICE if deadline is None else min(self.SLICE, deadline - time.monotonic())
            if left <= 0:
                return self.is_set()
            if super().wait(left):
                return True


class StopSignal:
    """A ``threading.Event`` set by SIGINT or SIGTERM while the context is active.

    The signal is acted on by a thread of its own, woken through the interpreter's
    wakeup fd, not by a Python handler: those run only on the main thread, once it next
    runs bytecode, and a main thread stuck in a call that never returns would never see
    the stop.  The loops' waits wake every 0.2 s (see _StopEvent), so they do.

    Stopping is bounded: ``grace`` seconds after the signal (or at a second signal) the
    process exits with code 1 however far its shutdown got (a session closing towards a
    router that died with it must not keep a service alive); 2 s later, if a call that
    holds the GIL kept even that from running, faulthandler dumps the stacks and exits;
    2 s after that the kernel ends it with SIGALRM, if the hang came after the
    interpreter had finalised (faulthandler's watchdog is gone by then).  What none of
    them can end is a thread that holds the GIL for good before the signal came: then
    even the thread that takes the signal cannot run."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, grace: float = 10.0):
        self.event = _StopEvent()
        self.grace = grace
        self._old = {}

    @staticmethod
    def _on_signal(_signum, _frame) -> None:
        """The Python handler: none of the work (see _listen), but installed, so the
        signal does not kill the process and its number reaches the wakeup fd."""

    def _listen(self, fd: int) -> None:
        while data := os.read(fd, 64):  # empty: the write end closed (__exit__)
            for signum in data:  # one byte per signal, whatever handler it has
                if signum in self.SIGNALS:
                    self._stop(signum)
        os.close(fd)

    def _stop(self, signum: int) -> None:
        if self.event.is_set():
            os._exit(1)  # asked twice
        # Every backstop is armed before the event is set: once the main thread wakes,
        # a shutdown that holds the GIL may never give this thread another turn.
        t = threading.Timer(self.grace, self._overdue, args=(signum,))
        t.daemon = True
        t.start()
        # The backstop: faulthandler's watchdog is a C thread that needs no GIL, so it
        # also ends a shutdown stuck in a call that holds the GIL, where the timer above
        # never gets to run.  It prints every thread's stack first: where it was stuck.
        try:
            faulthandler.dump_traceback_later(self.grace + 2.0, exit=True, file=sys.stderr)
        except (AttributeError, OSError, ValueError):  # stderr without a file descriptor
            self._null = open(os.devnull, "w")  # open until the process ends
            faulthandler.dump_traceback_later(self.grace + 2.0, exit=True, file=self._null)
        # The last resort is the kernel's: SIGALRM's default action (set in __enter__)
        # ends the process with no thread and no GIL, and an interval timer outlives the
        # interpreter's finalisation, so it also ends a hang in a C exit handler.
        signal.setitimer(signal.ITIMER_REAL, self.grace + 4.0)
        self.event.set()

    def _overdue(self, signum) -> None:
        log.error("still stopping %.0f s after signal %d: exiting", self.grace, signum)
        logging.shutdown()
        os._exit(1)

    def __enter__(self) -> threading.Event:
        r, self._wake = os.pipe()
        os.set_blocking(self._wake, False)  # a full pipe drops bytes, never blocks
        self._old_wakeup = signal.set_wakeup_fd(self._wake, warn_on_full_buffer=False)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        for sig in self.SIGNALS:
            self._old[sig] = signal.signal(sig, self._on_signal)
        threading.Thread(target=self._listen, args=(r,), daemon=True, name="stop").start()
        return self.event

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        signal.set_wakeup_fd(self._old_wakeup)
        os.close(self._wake)  # the listener reads EOF and ends


def run_and_exit(main: Callable[[], int | str | None]) -> NoReturn:
    """A service's ``__main__``: run ``main`` and end the process with its result (an
    exit code, or a message for stderr and code 1, as ``sys.exit`` takes them), flushing
    the logs and standard streams but skipping the interpreter's finalisation.

    By then the service has closed its session and written its files.  Finalisation
    only tears down what the process is about to lose anyway, with Zenoh's threads still
    alive, and a hang there is past faulthandler's watchdog (cancelled during it): one
    way a service could outlive a SIGKILLed ``sensorimotor up`` for good, as one did
    by 20 s in CI (not reproduced here).  Skipping finalisation rules that way out."""
    message = None  # for stderr
    try:
        code = main()
    except SystemExit as exc:
        code = exc.code
    except BaseException:  # an unexpected error: its traceback, then code 1
        message, code = traceback.format_exc(), 1
    if isinstance(code, str):
        message, code = code + "\n", 1
    logging.shutdown()
    for stream, text in ((sys.stdout, None), (sys.stderr, message)):
        try:  # (neither may fail: a pipe whose reader died with `up` must not stop the exit)
            if text:
                stream.write(text)
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(0 if code is None else int(code))


class RateLimitedLog:
    """Log the first ``first`` events, then one in ``every``: bad input cannot flood logs."""

    def __init__(self, logger: logging.Logger, first: int = 10, every: int = 100):
        self.logger, self.first, self.every, self.count = logger, first, every, 0

    def warning(self, msg: str, *args) -> None:
        self.count += 1
        if self.count <= self.first or self.count % self.every == 0:
            self.logger.warning(
                msg
                + ("" if self.count <= self.first else f" (and {self.every - 1} more not logged)"),
                *args,
            )


class SummaryLog:
    """A repeated event logged once, then summarised per window: the first time a text
    comes in a window it is logged at once; its repeats are counted, and when the window
    ends (at the next event, or :meth:`flush` from the service's loop) one line says how
    many: ``command clipped: step ×153 in the last 10 s``.  A converged robot pushing at
    a bound logged that line 8 times a second, two thirds of a 13-minute log."""

    def __init__(
        self,
        logger: logging.Logger,
        window: float = 10.0,
        level: int = logging.INFO,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.logger, self.window, self.level, self.clock = logger, window, level, clock
        self._start = clock()
        self._counts: dict[str, int] = {}

    def event(self, text: str) -> None:
        self.flush()
        if text in self._counts:
            self._counts[text] += 1
        else:
            self._counts[text] = 1
            self.logger.log(self.level, "%s", text)

    def flush(self) -> None:
        """Summarise the window if it has ended."""
        now = self.clock()
        if now - self._start < self.window:
            return
        for text, n in self._counts.items():
            if n > 1:
                self.logger.log(self.level, "%s ×%d in the last %g s", text, n, self.window)
        self._counts, self._start = {}, now
