"""The CLI's recording commands: ``record``, ``recorder``, ``info``, ``replay``, ``report``
(registered by :func:`add_parsers`; :mod:`services.cli.app` holds the rest)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path


def add_parsers(sub, bus_arguments) -> None:
    rec = sub.add_parser(
        "record",
        help="record the bus to an MCAP file, from this host (Ctrl-C or --duration stops)",
    )
    rec.add_argument("out", help="the MCAP file to write (never overwritten)")
    rec.add_argument("--duration", type=float, help="seconds to record (default: until Ctrl-C)")
    rec.add_argument("--max-bytes", type=int, default=0, help="rotate after this many bytes")
    rec.add_argument("--max-seconds", type=float, default=0.0, help="rotate after this long")
    rec.add_argument(
        "--service",
        action="store_true",
        help="have the stack's recorder service record instead (OUT names the file in its "
        "folder), for --duration, then stop it",
    )
    bus_arguments(rec)
    rec.set_defaults(func=cmd_record)

    rc = sub.add_parser("recorder", help="control the stack's recorder service")
    rc.add_argument("op", choices=("start", "stop", "status", "split"))
    rc.add_argument("--name", help="start: the file's name in the recorder's folder")
    bus_arguments(rc)
    rc.set_defaults(func=cmd_recorder)

    inf = sub.add_parser("info", help="what an MCAP recording holds (as `mcap info` shows)")
    inf.add_argument("path")
    inf.add_argument("--json", action="store_true")
    inf.set_defaults(func=cmd_info)

    rp = sub.add_parser(
        "replay", help="feed a recording into estimators offline; their error against truth"
    )
    rp.add_argument("path", help="the recording (its rotated parts are read with it)")
    rp.add_argument(
        "--method",
        default="",
        help="comma-separated methods (default: the live one, then kalman, broyden, distributed)",
    )
    rp.add_argument("--json", action="store_true", help="the table as JSON")
    rp.set_defaults(func=cmd_replay)

    rr = sub.add_parser("report", help="figures and an index.html of a recording")
    rr.add_argument("path")
    rr.add_argument("-o", "--out", required=True, help="folder for the figures and page")
    rr.add_argument("--method", default="", help="methods to replay beside the live one")
    rr.set_defaults(func=cmd_report)


def _methods(text: str, live: str | None) -> list[str]:
    from sensorimotor.estimation import METHODS

    wanted = [m.strip() for m in text.split(",") if m.strip()] if text else []
    if not wanted:
        wanted = [m for m in dict.fromkeys([live, "kalman", "broyden", "distributed"]) if m]
    bad = [m for m in wanted if m not in METHODS]
    if bad:
        raise SystemExit(
            f"sensorimotor: --method: unknown {', '.join(bad)}; expected of {', '.join(METHODS)}"
        )
    return wanted


class _Until:
    """The recorder's stop event for ``record``: set after ``seconds`` (None: never),
    printing progress every 5 s."""

    def __init__(self, svc, seconds: float | None):
        self.svc, self.t0 = svc, time.monotonic()
        self.end = None if seconds is None else self.t0 + seconds
        self._shown = self.t0

    def is_set(self) -> bool:
        now = time.monotonic()
        if now - self._shown >= 5.0:
            self._shown = now
            self.show(now)
        return self.end is not None and now >= self.end

    def show(self, now: float) -> None:
        rec = self.svc.recording
        if rec is not None:
            s = rec.status()
            print(
                f"[record] {now - self.t0:.0f} s: {s['messages']} messages on "
                f"{s['channels']} channels, {s['bytes'] / 1e6:.2f} MB in {s['path']}",
                file=sys.stderr,
                flush=True,
            )


def cmd_record(a) -> int:
    from services.cli import bus as cli_bus

    if a.service:
        with cli_bus.client(a) as session:
            from sensorimotor.keys import Keys

            key = Keys(a.robot).recorder_control
            ok, body = cli_bus.query(
                session, key, json.dumps({"op": "start", "name": a.out}).encode()
            )
            if not ok:
                print(f"sensorimotor record: {body.get('error')}", file=sys.stderr)
                return 1
            print(f"[record] the recorder service records to {body['path']}", file=sys.stderr)
            try:
                time.sleep(a.duration if a.duration is not None else 1e9)
            except KeyboardInterrupt:
                pass
            ok, body = cli_bus.query(session, key, json.dumps({"op": "stop"}).encode())
            print(json.dumps(body))
            return 0 if ok else 1
    from sensorimotor.config import BusSettings
    from sensorimotor.transport.bus import open_session
    from services.recorder.main import RecorderService, RecorderSettings

    out = Path(a.out)
    if out.exists():
        print(
            f"sensorimotor record: {out} exists; a recording never overwrites one", file=sys.stderr
        )
        return 2
    try:
        settings = RecorderSettings(
            bus=BusSettings(
                robot=a.robot,
                connect=[a.router],
                connect_timeout=a.connect_timeout,
                zenoh_config=a.zenoh_config or "",
            ),
            path=str(out),
            control=False,
            max_bytes=a.max_bytes,
            max_seconds=a.max_seconds,
        )
    except ValueError as exc:
        print(f"sensorimotor record: {exc}", file=sys.stderr)
        return 2
    with open_session(settings.bus) as session:
        svc = RecorderService(settings, session)
        svc.declare()
        until = _Until(svc, a.duration)
        try:
            svc.run(until)
        except KeyboardInterrupt:
            pass
        finally:
            status = svc.recording.status() if svc.recording else {}
            svc.close()
    print(
        json.dumps(
            {
                "files": status.get("files"),
                "messages": status.get("messages"),
                "refused": {k: status.get(k) for k in ("too_large", "too_many_keys")},
            }
        )
    )
    return 0


def cmd_recorder(a) -> int:
    from sensorimotor.keys import Keys
    from services.cli import bus as cli_bus

    body = {"op": a.op, **({"name": a.name} if a.name else {})}
    with cli_bus.client(a) as session:
        ok, reply = cli_bus.query(
            session, Keys(a.robot).recorder_control, json.dumps(body).encode()
        )
    print(json.dumps(reply, indent=1))
    return 0 if ok else 1


def cmd_info(a) -> int:
    from sensorimotor.recording import mcapfile

    try:
        i = mcapfile.info(a.path)
    except (OSError, ValueError) as exc:
        print(f"sensorimotor info: {exc}", file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps(i, indent=1))
        return 0
    print(
        f"{i['path']}: {i['bytes'] / 1e6:.2f} MB, {i['messages']} messages, {i['duration']:.1f} s"
    )
    for k, v in i["metadata"].items():
        print(f"  {k}: {v}")
    if i["truncated"]:
        print(f"  torn: {i['truncated']} (read to its last complete chunk)")
    width = max((len(t) for t in i["channels"]), default=0)
    for topic, n in sorted(i["channels"].items()):
        rate = n / i["duration"] if i["duration"] else 0.0
        print(f"  {topic:<{width}}  {n:>7}  {rate:7.1f} Hz")
    return 0


def cmd_replay(a) -> int:
    from sensorimotor.recording import mcapfile, replay

    try:
        contents = mcapfile.read_all(mcapfile.parts_of(a.path))
        live = replay.live_of(contents)
    except (OSError, ValueError) as exc:
        print(f"sensorimotor replay: {exc}", file=sys.stderr)
        return 1
    methods = _methods(a.method, live.method)
    times = [r.log_ns for r in contents.records]
    duration = (max(times) - min(times)) / 1e9 if times else 0.0
    rows = []
    for m in methods:
        print(f"[replay] {m}...", file=sys.stderr, flush=True)
        rows.append(replay.replay_method(contents, live, m).summary())
    if a.json:
        print(
            json.dumps(
                {
                    "scene": live.scene,
                    "live_method": live.method,
                    "duration": duration,
                    "results": rows,
                },
                indent=1,
            )
        )
        return 0
    print(f"{a.path}: scene {live.scene}, live method {live.method}, {duration:.1f} s recorded")
    if contents.truncated:
        print(f"  (torn: {contents.truncated}; read to its last complete chunk)")
    head = (
        f"{'method':<12}{'updates':>8}{'skipped':>8}{'err med':>9}{'err 2nd½':>9}"
        f"{'err end':>9}{'NIS med':>9}{'vs live':>10}{'speed':>8}"
    )
    print(head)
    for r in rows:

        def f(v, spec=".3f"):
            return "–" if v is None else format(v, spec)

        speed = duration / r["seconds"] if r["seconds"] else float("inf")
        print(
            f"{r['method']:<12}{r['updates']:>8}{r['statuses'].get('skipped', 0):>8}"
            f"{f(r['error_median']):>9}{f(r['error_second_half']):>9}{f(r['error_final']):>9}"
            f"{f(r['nis_median'], '.2f'):>9}{f(r['live_match'], '.1e'):>10}{speed:>7.0f}×"
        )
    for r in rows:
        if r["live_note"]:
            print(f"  {r['method']}: {r['live_note']}")
    print(
        "err: ‖Â − A‖_F/‖A‖_F against the sampled truth; vs live: max |Â − Â_live| over "
        "the live estimator's published Jacobians; speed: recorded s per replay s"
    )
    return 0


def cmd_report(a) -> int:
    from sensorimotor.recording import report

    methods = [m.strip() for m in a.method.split(",") if m.strip()]
    try:
        out = report.write(a.path, a.out, methods)
    except (OSError, ValueError) as exc:
        print(f"sensorimotor report: {exc}", file=sys.stderr)
        return 1
    print(f"[report] {len(out['figures'])} figures and index.html in {out['out']}")
    return 0
