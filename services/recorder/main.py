"""The recorder service: everything of one robot on the bus → MCAP files.

    python -m services.recorder.main --folder recordings           # records at once
    python -m services.recorder.main --path run.mcap --max-seconds 600
    python -m services.recorder.main --no-autostart                # waits for "start"

- subscribes to ``sensorimotor/<robot>/**`` and to the liveliness of ``alive/*``; writes
  each key's raw msgpack on its own channel, and JSON views of the main streams
  (:mod:`sensorimotor.recording`);
- samples replies the bus does not carry as puts: ``sim/jacobian`` (the ground truth,
  for evaluation only), ``controller/state``, ``estimator/state`` and each sensor's
  ``sensors/<id>/info`` when it appears;
- answers ``recorder/control``: ``{"op": "start", "name": "run.mcap"}`` (a name in the
  recording folder; none: ``run-<time>.mcap``), ``{"op": "stop"}``, ``{"op": "status"}``,
  ``{"op": "split"}`` (close this file, go on in the next);
- rotates by size (``max_bytes``) or time (``max_seconds``); closes a chunk every
  ``flush_every`` s, so a killed recorder leaves a file readable to its last chunk.
"""

from __future__ import annotations

import dataclasses
import logging
import re
import time
from pathlib import Path
from typing import Any

from sensorimotor import config, keys, scenes
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.messages import check_request
from sensorimotor.recording import mcapfile
from sensorimotor.recording.recorder import Recording, Sampler, open_recording, sampled_every
from sensorimotor.scenes import SCENES
from sensorimotor.transport.bus import run_and_exit
from sensorimotor.transport.service import Endpoints, request_of, serve
from sensorimotor.transport.tap import Tap

log = logging.getLogger("recorder")
#: A recording's name in the folder: no separator, no leading dot (so no "..").
NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")
VERSION = "1"


@dataclasses.dataclass
class RecorderSettings:
    """Settings of the recorder service.

    Attributes
    ----------
    scene : str
        The scene (written into the recording's metadata, for replay).
    folder : str
        Where recordings go; ``recorder/control`` names files in it, nowhere else.
    path : str
        The first recording's file ("": ``run-<time>.mcap`` in ``folder``); a path of
        its own, set by whoever starts the service (``sensorimotor up --record PATH``).
    autostart : bool
        Record from the start (else wait for ``{"op": "start"}``).
    max_bytes, max_seconds : int, float
        Rotate to the next file after this many bytes, or seconds (0: never).
    truth_every, controller_every, estimator_every : float
        Seconds between samples of ``sim/jacobian``, ``controller/state`` and
        ``estimator/state`` (0: none).
    flush_every : float
        Seconds after which an open chunk is written even if not full.
    control : bool
        Serve ``recorder/control`` and hold ``alive/recorder`` (``sensorimotor record``
        runs one without, beside a stack's own).
    """

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    folder: str = "recordings"
    path: str = ""
    autostart: bool = True
    max_bytes: int = 0
    max_seconds: float = 0.0
    truth_every: float = 0.5
    controller_every: float = 0.2
    estimator_every: float = 1.0
    flush_every: float = 1.0
    control: bool = True

    def __post_init__(self):
        mcapfile.Rotation(self.max_bytes, self.max_seconds)  # a ValueError naming them
        for name in ("truth_every", "controller_every", "estimator_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected seconds >= 0, got {getattr(self, name)!r}")
        if self.flush_every <= 0:
            raise ValueError(f"flush_every: expected seconds > 0, got {self.flush_every!r}")


Settings = RecorderSettings


class RecorderService(Tap):
    #: The ops of ``recorder/control`` and the fields each takes.
    OPS = keys.ops("recorder/control")

    def __init__(self, settings: RecorderSettings, session):
        self.settings = settings
        super().__init__(
            Keys(settings.bus.robot),
            Endpoints(session, maxsize=20000, logger=log),
            Sampler(sampled_every(settings)),
        )
        self.recording: Recording | None = None
        self.finished: list[str] = []  # files of recordings stopped
        self._started_wall: float | None = None

    def declare(self) -> None:
        k = self.keys
        self.declare_tap()
        if self.settings.control:
            self.ep.queryable(k.recorder_control, lambda q: self.control(request_of(q)))
            self.ep.token(k.alive("recorder"))
        if self.settings.autostart:
            self.start(None, path=self.settings.path or None)

    # -------------------------------------------------------------- recordings
    def _file(self, name) -> Path:
        """The recording ``name`` in the folder (None: ``run-<time>.mcap``); ValueError
        for anything else (an absolute path, a separator, ``..``)."""
        if name is None:
            name = time.strftime("run-%Y%m%dT%H%M%S.mcap")
        if not isinstance(name, str) or not NAME.fullmatch(name):
            raise ValueError(
                "name: expected a file name in the recording folder (letters, digits, '.', "
                f"'_', '-', not starting with '.'), got {repr(name)[:80]}"
            )
        if not name.endswith(".mcap"):
            name += ".mcap"
        return Path(self.settings.folder) / name

    def start(self, name, path: str | None = None) -> dict[str, Any]:
        if self.recording is not None:
            raise ValueError(f"start: already recording to {self.recording.sink.current}")
        target = Path(path) if path else self._file(name)
        if target.exists() and path is None and name is not None:
            raise ValueError(f"name: {target} exists; a recording never overwrites one")
        # (at start-up, a file that exists, a restarted recorder's own, is carried on in
        # its next free part, <stem>_NNNN.mcap: the sink never writes over a file)
        s = self.settings
        meta = {
            "robot": s.bus.robot,
            "prefix": self.keys.prefix,
            "scene": s.scene,
            "recorder": VERSION,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        try:
            self.recording = open_recording(
                target, meta, mcapfile.Rotation(s.max_bytes, s.max_seconds), s.flush_every
            )
        except OSError as exc:
            raise ValueError(f"name: cannot write {target}: {exc}") from exc
        self._started_wall = time.monotonic()
        self.sampler.restart()  # sample each at once
        # every sensor's announcement, now (the liveliness history re-arrives only at
        # declaration; ask again on each start)
        self.ep.get(self.keys.all_info, self._reply, context="info")
        log.info("recording to %s", target)
        return {"ok": True, "op": "start", "path": str(target)}

    def stop(self) -> dict[str, Any]:
        if self.recording is None:
            raise ValueError("stop: not recording")
        status = self.recording.status()
        self.recording.close()
        self.finished.extend(status["files"])
        self.recording = None
        log.info("stopped: %s, %d messages", status["files"], status["messages"])
        return {"ok": True, "op": "stop", **status}

    def status(self) -> dict[str, Any]:
        rec = self.recording
        return {
            "ok": True,
            "op": "status",
            "recording": rec is not None,
            **(rec.status() if rec is not None else {}),
            "seconds": None
            if rec is None or self._started_wall is None
            else time.monotonic() - self._started_wall,
            "finished": list(self.finished[-20:]),
            "overruns": self.ep.overruns,
            "refused": self.refused,
            "folder": str(Path(self.settings.folder).resolve()),
        }

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        op = check_request(request, self.OPS)
        if op == "start":
            return self.start(request.get("name"))
        if op == "stop":
            return self.stop()
        if op == "split":
            if self.recording is None:
                raise ValueError("split: not recording")
            return {"ok": True, "op": "split", "path": self.recording.sink.split()}
        return self.status()

    # ------------------------------------------------------------------ inputs
    def on_put(self, topic: str, payload: bytes, log_ns: int) -> None:
        if self.recording is not None:
            self.recording.message(topic, payload, log_ns)

    def on_alive(self, name: str, alive: bool, log_ns: int) -> None:
        if self.recording is not None:
            self.recording.alive(name, alive, log_ns)
        if alive:
            self.ask_info(name)

    def on_reply(self, topic: str, payload: bytes, log_ns: int) -> None:
        if self.recording is not None:
            self.recording.reply(topic, payload, log_ns)

    def tick(self) -> None:
        if self.recording is None:
            return
        super().tick()  # the sampled replies
        try:
            if self.recording.sink.tick():
                log.info("rotated to %s", self.recording.sink.current)
        except OSError as exc:  # a full disk: stop, keep what was written
            log.error("recording: %s; stopping", exc)
            try:
                self.stop()
            except OSError:
                self.recording = None

    def describe(self) -> str:
        s = self.settings
        where = self.recording.sink.current if self.recording else f"{s.folder} (waiting)"
        return f"recording {self.keys.prefix}/** to {where}"

    def summary(self) -> str:
        rec = self.recording
        n = rec.counts["messages"] if rec else 0
        return f"{n} messages in the current recording; finished {self.finished}"

    def close(self) -> None:
        self.ep.undeclare()
        if self.recording is not None:
            self.stop()


def parse(argv=None) -> RecorderSettings:
    ap = config.service_arguments("sensorimotor recorder", SCENES)
    ap.add_argument("--folder", help="the recording folder")
    ap.add_argument("--path", help="the first recording's file")
    ap.add_argument("--no-autostart", action="store_true", help="wait for a start request")
    ap.add_argument("--max-bytes", type=int, help="rotate after this many bytes")
    ap.add_argument("--max-seconds", type=float, help="rotate after this many seconds")
    ap.add_argument("--no-control", action="store_true", help="no recorder/control queryable")
    a = ap.parse_args(argv)
    return config.load(
        RecorderSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "folder": a.folder,
            "path": a.path,
            "autostart": False if a.no_autostart else None,
            "max_bytes": a.max_bytes,
            "max_seconds": a.max_seconds,
            "control": False if a.no_control else None,
        },
        service="recorder",
    )


def main(argv=None) -> int:
    return serve("recorder", parse, RecorderService, argv)


if __name__ == "__main__":
    run_and_exit(main)
