"""The whole closed loop in one process, with no zenoh: scene, sensors, fusion, servo.

The services run exactly these pieces (a sensor's :meth:`~sensorimotor.sensors.Sensor.
sample`, :class:`~sensorimotor.logic.fusion.Fusion`, :class:`~sensorimotor.logic.servo.Servo`) with
Zenoh between them; this runs them in lockstep with the messages encoded and decoded as
on the bus, for tests and benchmarks that must be deterministic::

    loop = Loop("beam", ["tracker"], method="kalman")
    errors = loop.run(200)          # ‖y − y*‖ per step
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sensorimotor.logic.fusion import Fusion, Pairing
from sensorimotor.logic.servo import Servo
from sensorimotor.messages import decode, encode
from sensorimotor.scenes import make_scene
from sensorimotor.sensors import SensorSpec, make_sensor


def world_state(scene, seq: int, source: str = "loop", **override):
    """The ``world_state`` message the sim would publish for ``scene`` now, encoded and
    decoded as on the bus; ``override`` replaces fields (tests of bad input).

    ``mj_forward`` first: after ``mj_step`` the positions (xpos) lag qpos by one physics
    step, and what the sensors and the ground truth see must be that of the qpos sent."""
    mujoco.mj_forward(scene.model, scene.data)
    fields = {**scene.world_fields(), **override}
    return decode(
        "world_state", encode("world_state", t=scene.time, seq=seq, source=source, **fields)
    )


def steps_to_within(
    errors, start: int = 0, fraction: float = 0.05, window: int = 5, floor: float = 0.0
) -> int | None:
    """Steps after ``start`` until the median error of the next ``window`` steps is
    within max(``fraction`` of the error at ``start``, ``floor``) (the median, so that
    one noisy sample neither ends nor delays it; the floor, so that a small jump is not
    measured against the sensor's noise); None if it never is.  A None error (no
    measurement) counts as infinite."""
    e = np.array([np.inf if v is None else v for v in errors])
    bound = max(fraction * e[start], floor)
    for k in range(start, len(e) - window + 1):
        if np.median(e[k : k + window]) <= bound:
            return k - start
    return None


class Loop:
    """Lockstep closed loop: each step measures, estimates, acts, and steps the physics.

    Parameters
    ----------
    scene : str
    sensors : list of str or (kind, SensorSpec, options)
        Sensor kinds (default specs, seeded by position) or full specifications.
    method, params : as :class:`~sensorimotor.logic.fusion.Fusion`; or ``method="oracle"``: the
        controller is fed the scene's true Jacobian (finite differences) every step, the
        baseline of the benchmarks.
    servo : dict
        Keyword arguments of :class:`~sensorimotor.logic.servo.Servo` (target, gain, ...).
    """

    def __init__(self, scene: str, sensors, method="kalman", params=None, servo=None, A0=None):
        self.scene = make_scene(scene)
        self.sensors = []
        self.oracle = method == "oracle"
        # (in process: no liveliness and no info; a sensor that sends is a sensor)
        self.fusion = Fusion(
            scene, "broyden" if self.oracle else method, params, A0, Pairing(announced_only=False)
        )
        for i, s in enumerate(sensors):
            kind, spec, options = (s, SensorSpec(seed=i), {}) if isinstance(s, str) else s
            self._add(make_sensor(kind, scene, spec, **options))
        self.servo = Servo(scene, **{"announced_only": False, **(servo or {})})  # (in process)
        self.seq = 0
        self.errors: list[float | None] = []
        self.statuses: list[str] = []
        #: What the position interface did with the last command (its clips).
        self.report = None

    def step(self) -> tuple[np.ndarray, str]:
        sc = self.scene
        self.seq += 1
        world = world_state(sc, self.seq)  # (its mj_forward first: current positions)
        self.fusion.on_state(sc.time, self.seq, sc.x_target.copy())
        self.servo.on_state(sc.x_target, *sc.workspace_bounds())
        for s in self.sensors:
            r = s.sample(world)
            if r is None:
                continue
            fs = s.features(r)
            self.fusion.on_features(fs)
            self.servo.on_features(fs)
        f = self.fusion
        A = sc.ground_truth_jacobian() if self.oracle else f.jacobian()
        self.servo.on_jacobian(
            f.features,
            f.task,
            A,
            "oracle" if self.oracle else f.method,
            None if self.oracle else f.unknown_columns(),
        )
        u, status = self.servo.action()
        self.errors.append(self.servo.error_norm())
        self.statuses.append(status)
        self.report = sc.command(u)
        sc.step()
        return u, status

    def run(self, steps: int) -> list[float | None]:
        for _ in range(steps):
            self.step()
        return self.errors[-steps:]

    def steps_to_converge(
        self, start: int, fraction: float = 0.05, window: int = 5, floor: float = 0.0
    ) -> int | None:
        """:func:`steps_to_within` of this loop's errors."""
        return steps_to_within(self.errors, start, fraction, window, floor)

    def restart(self) -> None:
        """The sim restarts at home, as a restarted sim service does (its states numbered
        from 0 again, its time from 0): the estimator keeps what it learned and drops its
        pairing (Fusion's sim restart), the sensors measure the new state at once."""
        self.scene.reset()
        self.seq = 0

    def swap(self, old: str, kind: str, spec: SensorSpec | None = None, **options) -> None:
        """Stop sensor ``old`` (its liveliness goes, as when its service stops) and start a
        ``kind`` sensor in its place."""
        gone = self.sensor(old)
        self.sensors.remove(gone)
        gone.close()
        self.fusion.on_alive(old, False)
        self.servo.on_sensor_gone(old)
        self._add(make_sensor(kind, self.scene.name, spec or SensorSpec(), **options))

    def _add(self, sensor) -> None:
        """A sensor starts: it announces itself (its ``info``, as on the bus)."""
        self.sensors.append(sensor)
        self.fusion.on_info(sensor.id, sensor.info())

    def sensor(self, sensor_id: str):
        return next(s for s in self.sensors if s.id == sensor_id)

    def close(self) -> None:
        for s in self.sensors:
            s.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def summary(self) -> dict[str, Any]:
        return {"steps": len(self.errors), "final_error": self.errors[-1], **self.fusion.report()}
