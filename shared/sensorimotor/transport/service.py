"""What every service shell shares: declared endpoints whose callbacks only queue, and
replies that turn errors into error replies.  (Services import this; algorithms never.)

    with open_session(settings.bus) as session, StopSignal() as stop:
        ep = Endpoints(session)
        ep.subscribe(keys.world_state, on_world)         # on_world(sample)
        ep.queryable(keys.sensor_info(id), info)         # info(query) -> the reply's dict
        ep.token(keys.alive(id))
        while not stop.is_set():
            for handler, item in ep.drain(timeout=0.05):
                handler(item)                            # in the loop, in order
        ep.undeclare()

Each declaration names its handler, bound where it is declared (as zenoh-python's
examples do): the queue carries the handler with the item, and the loop calls it, with
no second dispatch by name.
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import zenoh

from sensorimotor import config
from sensorimotor.messages import (
    INPUT_ERRORS,
    MSGPACK,
    parse_request,
    query_format,
    reply_encoding,
    reply_payload,
)
from sensorimotor.transport.bus import RateLimitedLog, StopSignal, open_session

log = logging.getLogger("sensorimotor.transport.service")


#: What a declaration's callback queues: the handler it was declared with, and the item
#: (a sample, a query, or (context, reply) of a get); the loop calls ``handler(item)``.
Handler = Callable[[Any], Any]


class Endpoints:
    """Zenoh declarations of one service; every callback puts (handler, item) on one
    queue, so the service's own loop does all the work, in order (no blocking in
    callbacks).  ``logger``: where refused requests are logged (the service's own)."""

    def __init__(self, session, maxsize: int = 1000, logger: logging.Logger = log):
        self.session = session
        self.log = logger
        self.queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self.overruns = 0
        self.oversized = 0  # requests over MAX_REQUEST, refused in the callback
        self._declared: list[Any] = []
        self._publishers: dict[str, Any] = {}

    def _put(self, q: queue.Queue, entry) -> None:
        """Never blocks (a Zenoh callback): when the loop is behind and ``q`` is full,
        the oldest entry goes, and is counted in ``overruns`` (a flood cannot grow the
        service without bound; the newest input is the one worth acting on)."""
        while True:
            try:
                q.put_nowait(entry)
                return
            except queue.Full:
                try:
                    q.get_nowait()
                    self.overruns += 1
                except queue.Empty:
                    pass

    def _sink(self, handler: Handler, into, stamped: bool = False) -> Callable[[Any], None]:
        """The callback: (handler, item) onto the shared queue, or onto ``into``, a
        bounded queue of the service's own (the sim waits on its commands alone);
        ``stamped``: the item is (wall time of arrival in ns, item), for the recorder."""
        _callable(handler)
        q = self.queue if into is None else into
        if stamped:
            return lambda item: self._put(q, (handler, (time.time_ns(), item)))
        return lambda item: self._put(q, (handler, item))

    def subscribe(self, key: str, handler: Handler, into=None, stamped: bool = False) -> None:
        """Samples put on ``key``, for ``handler(sample)``."""
        sink = self._sink(handler, into, stamped)
        self._declared.append(self.session.declare_subscriber(key, sink))

    #: The largest request a queryable takes: larger ones are refused in the callback (a
    #: length check and a constant short reply, no parsing), before they can queue (200
    #: queued 3 MB sim/jacobian queries took the sim from 87 to 466 MB, and the lockstep
    #: loop to 2.6 steps/s).
    MAX_REQUEST = 64 << 10

    def queryable(self, key: str, reply: Callable[[Any], dict[str, Any]], into=None) -> None:
        """Queries of ``key``, answered in the loop with ``reply(query)``, the reply's
        body, in the format the query asked for (:func:`answer`: a ValueError is an
        error reply that says what was wrong)."""

        _callable(reply)

        def respond(query) -> None:
            answer(query, key, lambda: reply(query), self.log)

        respond.__name__ = f"answer {key}"  # (what a fault in it is logged as)
        sink = self._sink(respond, into)

        def bounded(query) -> None:
            payload = query.payload
            if payload is not None and len(payload) > self.MAX_REQUEST:
                # refused here, with a constant short reply: no parsing, no queueing
                self.oversized += 1
                fmt = query_format(query.parameters)
                why = (
                    f"payload: {len(payload)} bytes, more than the {self.MAX_REQUEST} a "
                    "request may carry"
                )
                try:
                    query.reply_err(
                        reply_payload({"ok": False, "error": why}, fmt),
                        encoding=zenoh.Encoding(reply_encoding(fmt)),
                    )
                finally:
                    query.drop()
                return
            sink(query)

        self._declared.append(self.session.declare_queryable(key, bounded))

    def liveliness(
        self, key: str, handler: Handler, history: bool = True, stamped: bool = False
    ) -> None:
        """Liveliness changes under ``key`` (a wildcard), for ``handler(sample)``: samples
        whose kind is PUT (alive) or DELETE (gone); with ``history``, the tokens alive
        now arrive first."""
        sink = self._sink(handler, None, stamped)
        self._declared.append(
            self.session.liveliness().declare_subscriber(key, sink, history=history)
        )

    def get(self, key: str, handler: Handler, context=None, timeout: float = 5.0) -> None:
        """A query whose replies arrive on the queue for ``handler((context, reply))``:
        the loop never blocks on the network."""
        _callable(handler)
        self.session.get(
            key,
            handler=lambda reply: self._put(self.queue, (handler, (context, reply))),
            timeout=timeout,
        )

    def token(self, key: str) -> None:
        self._declared.append(self.session.liveliness().declare_token(key))

    def publisher(self, key: str):
        if key not in self._publishers:
            self._publishers[key] = self.session.declare_publisher(
                key, encoding=zenoh.Encoding(MSGPACK)
            )
            self._declared.append(self._publishers[key])
        return self._publishers[key]

    def drain(self, timeout: float) -> Iterator[tuple[Handler, Any]]:
        """What arrived, as (handler, item): waits up to ``timeout`` for the first, then
        takes the rest."""
        try:
            # (a timed get of 0 s still takes the condition-variable path: far slower)
            yield self.queue.get(timeout=timeout) if timeout > 0 else self.queue.get_nowait()
        except queue.Empty:
            return
        while True:
            try:
                yield self.queue.get_nowait()
            except queue.Empty:
                return

    def undeclare(self) -> None:
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception as exc:  # a closing session: nothing more to do
                log.debug("undeclare: %s", exc)
        self._declared.clear()
        self._publishers.clear()


def _callable(handler) -> None:
    if not callable(handler):  # (a tag of the old second dispatch, say)
        raise TypeError(f"handler: expected a function of the item, got {handler!r}")


def name_of(handler: Handler) -> str:
    """A handler's name, for a log line (a bound method's, or the queryable's key)."""
    return getattr(handler, "__name__", type(handler).__name__)


def request_of(query) -> dict[str, Any]:
    """The JSON or msgpack request a query carries ({} when it carries none)."""
    return parse_request(query.payload.to_bytes() if query.payload is not None else b"")


#: One rate-limited log of refused requests per key: 156 refused 1 MB requests once wrote
#: 156 MB of log.
_REFUSALS: dict[str, RateLimitedLog] = {}


#: Queryables (by their key's last part) that answer only a query of their own key: the
#: ones that change something.
EXACT_ONLY = frozenset({"control", "target"})


def answer(query, key: str, handler: Callable[[], dict[str, Any]], logger=log) -> bool:
    """Reply to ``query`` on ``key`` with ``handler()``, in the format it asked for; a
    ValueError (MessageError included) becomes an error reply that says what was wrong.
    Returns whether the request succeeded.

    The query is finalised (dropped) here: a query object still referenced, e.g. by the
    service loop's variable, would keep the querier waiting for more replies until its
    timeout."""
    fmt = query_format(query.parameters)
    encoding = zenoh.Encoding(reply_encoding(fmt))
    size = 0 if query.payload is None else len(query.payload.to_bytes())
    try:
        try:
            if str(query.key_expr) != key and key.rsplit("/", 1)[-1] in EXACT_ONLY:
                # one wildcard query `*/control {"op": "reset"}` reset the sim and the
                # estimator at once: a control request names its service
                raise ValueError(
                    f"key: a {key.rsplit('/', 1)[-1]} request goes to {key} itself, not "
                    f"through the wildcard {query.key_expr}"
                )
            body = handler()
        except INPUT_ERRORS as exc:
            # what was wrong, short (a 1 MB request must not come back, or be logged, whole)
            why = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            why = why[:500]
            if key not in _REFUSALS:
                _REFUSALS[key] = RateLimitedLog(logger)
            _REFUSALS[key].warning("%s: request refused (%d bytes): %.200s", key, size, why)
            query.reply_err(reply_payload({"ok": False, "error": why}, fmt), encoding=encoding)
            return False
        except Exception as exc:
            # a fault of ours, not of the request: the service's error boundary all the
            # same (a RuntimeError from the ultrasound twin's rebuild once ended the sim);
            # the request's effects are the handler's to keep whole
            why = f"internal error: {type(exc).__name__}: {exc}"[:500]
            if key not in _REFUSALS:
                _REFUSALS[key] = RateLimitedLog(logger)
            _REFUSALS[key].warning("%s: %s", key, why)
            query.reply_err(reply_payload({"ok": False, "error": why}, fmt), encoding=encoding)
            return False
        query.reply(key, reply_payload(body, fmt), encoding=encoding)
        return True
    finally:
        query.drop()


def serve(name: str, parse: Callable, make: Callable, argv=None) -> int:
    """The ``main`` of a service: its settings from ``parse(argv)``, a session, the
    service from ``make(settings, session)``, then ``declare()``, ``run(stop)`` until
    SIGINT/SIGTERM, and ``close()``.  Bad settings exit 2 with the reason; the service
    logs ``describe()`` when it starts and ``summary()`` when it stops."""
    logger = logging.getLogger(name)
    try:
        logging.basicConfig(level=config.log_level(), format=f"{name}: %(message)s")
        settings = parse(argv)  # (--log-level sets the level as it is parsed)
    except ValueError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    try:
        session_cm = open_session(settings.bus)
    except ConnectionError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # a Zenoh config file that cannot be read: a bad setting
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    with session_cm as session, StopSignal() as stop:
        try:
            svc = make(settings, session)
        except (TypeError, ValueError) as exc:  # TypeError: an option the service lacks
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        svc.declare()
        logger.info("%s", svc.describe())
        watched = Watchdog(stop, settings.bus.watchdog, name)
        try:
            svc.run(watched)
        finally:
            watched.disarm()
            svc.close()
        logger.info("stopped: %s", svc.summary())
    return 0


class Watchdog:
    """The stop event as the service loop sees it; each ``is_set()`` is a heartbeat.  A
    loop that stops asking for ``seconds`` has stalled: the process exits with code 3
    (the supervisor restarts it).  ``wait`` passes through, and counts as a heartbeat."""

    def __init__(self, stop: threading.Event, seconds: float, name: str):
        self._stop, self.seconds, self.name = stop, seconds, name
        self._beat = time.monotonic()
        self._armed = seconds > 0
        if self._armed:
            threading.Thread(target=self._watch, daemon=True, name="watchdog").start()

    def is_set(self) -> bool:
        self._beat = time.monotonic()
        return self._stop.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        self._beat = time.monotonic()
        return self._stop.wait(timeout)

    def disarm(self) -> None:
        self._armed = False

    def _watch(self) -> None:
        while self._armed and not self._stop.is_set():
            time.sleep(min(1.0, self.seconds / 4))
            stalled = time.monotonic() - self._beat
            if self._armed and stalled > self.seconds:
                log.error("%s: watchdog: the loop stalled for %.0f s; exiting", self.name, stalled)
                logging.shutdown()
                os._exit(3)
