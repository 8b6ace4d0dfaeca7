"""The live view: the stack's JSON views and a depth image, on a Foxglove WebSocket.

    python -m services.viz.main --scene beam                 # ws://127.0.0.1:8765
    python -m services.viz.main --host 0.0.0.0 --port 8765    # in a container

Open the Foxglove app, "Open connection", ``ws://localhost:8765``: it lists the channels
``/view/...`` (the same views a recording holds, :mod:`sensorimotor.recording.views`)
and ``/camera/depth`` (a 32FC1 depth image in metres, rendered from the world state at
``image_every`` s on the scene's camera; none on a scene without one).

- subscribes to ``sensorimotor/<robot>/**`` and ``alive/*``; samples ``sim/jacobian``,
  ``controller/state`` and ``estimator/state`` like the recorder;
- sends nothing on the bus: it is a viewer (no control reaches the robot through it);
- holds ``alive/viz``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import dataclasses
import logging
import time
from typing import Any

import numpy as np

from sensorimotor import config, scenes
from sensorimotor.config import BusSettings
from sensorimotor.keys import Keys
from sensorimotor.messages import INPUT_ERRORS, decode, decode_any
from sensorimotor.recording import views
from sensorimotor.recording.recorder import Sampler, sampled_every
from sensorimotor.scenes import SCENES
from sensorimotor.transport.bus import RateLimitedLog, run_and_exit
from sensorimotor.transport.service import Endpoints, serve
from sensorimotor.transport.tap import Tap

log = logging.getLogger("viz")


@dataclasses.dataclass
class VizSettings:
    """Settings of the live view.

    Attributes
    ----------
    scene : str
        The scene (its camera renders the depth image).
    host, port : str, int
        Where the Foxglove WebSocket server listens (loopback by default).
    image_every : float
        Seconds between depth images (0: none).
    image_width, image_height : int
        The depth image's size.
    truth_every, controller_every, estimator_every : float
        Seconds between samples of the replies the views need (0: none).
    """

    bus: BusSettings = dataclasses.field(default_factory=BusSettings)
    scene: str = scenes.DEFAULT
    host: str = "127.0.0.1"
    port: int = 8765
    image_every: float = 1.0
    image_width: int = 160
    image_height: int = 120
    truth_every: float = 0.5
    controller_every: float = 0.2
    estimator_every: float = 1.0

    def __post_init__(self):
        if not 0 < self.port < 65536:
            raise ValueError(f"port: expected 1-65535, got {self.port!r}")
        if not (8 <= self.image_width <= 1280 and 8 <= self.image_height <= 960):
            raise ValueError(
                f"image_width, image_height: expected 8-1280 × 8-960, got "
                f"{self.image_width} × {self.image_height}"
            )
        for name in ("image_every", "truth_every", "controller_every", "estimator_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: expected seconds >= 0, got {getattr(self, name)!r}")


Settings = VizSettings


class VizService(Tap):
    def __init__(self, settings: VizSettings, session):
        import foxglove

        self.fox = foxglove
        self.settings = settings
        super().__init__(
            Keys(settings.bus.robot),
            Endpoints(session, maxsize=5000, logger=log),
            Sampler(sampled_every(settings)),
        )
        self.views = views.Views()
        self.channels: dict[str, Any] = {}
        self.counts = {"views": 0, "images": 0, "undecodable": 0}
        self._bad = RateLimitedLog(log)
        self._camera = None
        self._next_image = 0.0
        try:
            self.server = foxglove.start_server(
                name=f"sensorimotor {settings.bus.robot}", host=settings.host, port=settings.port
            )
        except Exception as exc:  # the SDK raises its own error for a port in use
            where = f"{settings.host}:{settings.port}"
            raise ValueError(f"port: cannot listen on {where}: {exc}") from exc
        if settings.image_every:
            self._camera = self._make_camera()

    def _make_camera(self):
        from sensorimotor.scenes import scene_class
        from sensorimotor.sensors import SensorSpec, make_sensor

        s = self.settings
        if "camera" not in scene_class(s.scene).sensors:
            log.info("no depth image: the %s scene has no camera", s.scene)
            return None
        try:
            from foxglove.channels import RawImageChannel

            cam = make_sensor(
                "camera",
                s.scene,
                SensorSpec(id="viz"),
                width=s.image_width,
                height=s.image_height,
            )
        except ValueError as exc:
            log.warning("no depth image: %s", exc)
            return None
        self._image_channel = RawImageChannel("/camera/depth")
        return cam

    def declare(self) -> None:
        self.declare_tap()
        self.ep.token(self.keys.alive("viz"))

    # -------------------------------------------------------------- outputs
    def _log(self, topic: str, body: dict) -> None:
        ch = self.channels.get(topic)
        if ch is None:
            if len(self.channels) >= 256:  # (sensor ids invented by a client: bounded)
                return
            found = views.schema_of(topic)
            schema = None
            if found is not None:
                name, text = found
                schema = self.fox.Schema(name=name, encoding="jsonschema", data=text.encode())
            ch = self.fox.Channel("/" + topic, schema=schema, message_encoding="json")
            self.channels[topic] = ch
        ch.log(body, log_time=time.time_ns())
        self.counts["views"] += 1

    def _image(self, world) -> None:
        from foxglove.messages import RawImage, Timestamp

        cam = self._camera
        try:
            cam.mirror.apply(world)
        except ValueError as exc:  # another model: no image, said once in a while
            self._bad.warning("no depth image: %.200s", exc)
            return
        depth = np.ascontiguousarray(cam.render(), dtype="<f4")
        h, w = depth.shape
        sec, nsec = divmod(int(world.t * 1e9), 1_000_000_000)
        self._image_channel.log(
            RawImage(
                timestamp=Timestamp(sec, nsec),
                frame_id="camera",
                width=w,
                height=h,
                encoding="32FC1",
                step=4 * w,
                data=depth.tobytes(),
            )
        )
        self.counts["images"] += 1

    # --------------------------------------------------------------- inputs
    def on_put(self, topic: str, payload: bytes, log_ns: int) -> None:
        kind = views.message_kind(topic)
        if kind not in views.VIEWED and not (kind == "world_state" and self._camera is not None):
            return
        try:
            msg = decode(kind, payload)
        except INPUT_ERRORS:
            self.counts["undecodable"] += 1
            return
        for vt, body in self.views.of_message(topic, msg):
            self._log(vt, body)
        if kind == "world_state" and self._camera is not None:
            now = time.monotonic()
            if now >= self._next_image:
                self._next_image = now + self.settings.image_every
                self._image(msg)

    def on_alive(self, name: str, alive: bool, log_ns: int) -> None:
        event = views.Views.event(name, "alive" if alive else "gone", "liveliness", self.views.t)
        self._log(*event)

    def on_reply(self, topic: str, payload: bytes, log_ns: int) -> None:
        for vt, body in self.views.of_reply(topic, decode_any(payload)):
            self._log(vt, body)

    def describe(self) -> str:
        s = self.settings
        image = "a depth image" if self._camera is not None else "no image"
        return f"Foxglove live view on ws://{s.host}:{s.port} ({image})"

    def summary(self) -> str:
        return f"{self.counts}"

    def close(self) -> None:
        self.ep.undeclare()
        self.server.stop()
        if self._camera is not None:
            self._camera.close()


def parse(argv=None) -> VizSettings:
    ap = config.service_arguments("sensorimotor viz", SCENES)
    ap.add_argument("--host", help="the WebSocket server's address (127.0.0.1)")
    ap.add_argument("--port", type=int, help="its port (8765)")
    ap.add_argument("--image-every", type=float, help="seconds between depth images (0: none)")
    a = ap.parse_args(argv)
    return config.load(
        VizSettings,
        a.config,
        {
            **config.bus_overrides(a),
            "host": a.host,
            "port": a.port,
            "image_every": a.image_every,
        },
        service="viz",
    )


def main(argv=None) -> int:
    return serve("viz", parse, VizService, argv)


if __name__ == "__main__":
    run_and_exit(main)
