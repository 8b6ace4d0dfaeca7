"""What every simulated sensor shares: world state in, features out.  No zenoh here.

Every sensor keeps its own copy of the scene's model (a :class:`WorldMirror`), sets on it
the world state the sim publishes, and measures from it; then it adds its own noise
(seeded), drops a sample with its dropout probability, and honours its rate in sim time::

    sensor = make_sensor("camera", "beam", SensorSpec(id="camera"))
    reading = sensor.sample(world)       # None when not due at this sim time
    reading.y, reading.valid, reading.reason

What a kind measures in a scene is the scene's to say (its ``sensors``, a
:class:`~sensorimotor.scenes.SensorSetup` per kind: features, units, noise and the
measurement); the kinds in :mod:`sensorimotor.sensors.kinds` provide what a measurement
is made from (a depth cloud and a frame, markers, the mirrored sensordata).  Two kinds
of one modality (camera and tracker) are swappable, with no change anywhere else.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np

from sensorimotor import keys
from sensorimotor.maths import quat2mat, rotmat
from sensorimotor.messages import MAX_TEXT, Features, check_request
from sensorimotor.perception.shape import NoMeasurement
from sensorimotor.scenes import Scene, SensorSetup, make_scene, scene_class


class IncompatibleWorld(ValueError):  # noqa: N818 (as NoMeasurement)
    """A world state that does not fit this sensor's model (scene, model hash, sizes)."""


#: Bounds of a sensor's settings: σ (feature units), rate (per sim second), latency (s).
#: A σ of 1e200 once made every later measurement unpublishable; a latency of hours
#: would hold every measurement in memory.
LIMITS = {"noise": 1e6, "rate": 1e4, "latency": 10.0}


@dataclass
class SensorSpec:
    """What every sensor is configured with (the ``[sensor]`` settings section).

    Attributes
    ----------
    id : str
        The sensor's id: keys ``sensors/<id>/...`` and ``alive/<id>``.
    noise : list of float
        σ of the additive noise per feature, in feature units (one value: all features).
        Empty: the sensor's default.
    rate : float
        Measurements per second of sim time; 0 measures every world state.
    latency : float
        Wall-clock seconds between measuring and publishing.
    dropout : float
        Probability that a due measurement is lost (published as a dropout).
    seed : int
        Seed of the noise and dropout generator: runs are reproducible.
    """

    id: str = ""
    noise: list[float] = field(default_factory=list)
    rate: float = 0.0
    latency: float = 0.0
    dropout: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if any(not (np.isfinite(s) and 0 <= s <= LIMITS["noise"]) for s in self.noise):
            raise ValueError(
                f"sensor.noise: expected σ values in [0, {LIMITS['noise']:g}], got {self.noise!r}"
            )
        for name in ("rate", "latency"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 <= v <= LIMITS[name]):
                raise ValueError(
                    f"sensor.{name}: expected a number in [0, {LIMITS[name]:g}], got {v!r}"
                )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(
                f"sensor.dropout: expected a probability in [0, 1), got {self.dropout}"
            )


@dataclass(frozen=True)
class Reading:
    """One measurement: the features, or the reason there are none.

    Attributes
    ----------
    t : float
        Sim time of the world state measured.
    state_seq : int
        ``seq`` of that world state.
    y : ndarray, shape (m,), or None
        Noisy features; None when ``valid`` is False.
    reason : str or None
        Why there is no measurement: ``"dropout"`` or what the pipeline could not do.
    """

    t: float
    state_seq: int
    y: np.ndarray | None
    reason: str | None = None

    @property
    def valid(self) -> bool:
        return self.y is not None


class WorldMirror:
    """The sensor's own copy of the scene, set to each world state it receives."""

    def __init__(self, scene: str):
        self.scene: Scene = make_scene(scene)
        m = self.scene.model
        self.names = [m.sensor(i).name for i in range(m.nsensor)]

    def apply(self, world) -> None:
        """Set qpos and qvel of a decoded ``world_state`` message, then the kinematics.

        Raises
        ------
        IncompatibleWorld
            A different scene or model, or arrays of the wrong sizes.
        """
        sc, m = self.scene, self.scene.model
        if world["scene"] != sc.name:
            raise IncompatibleWorld(f"scene: expected {sc.name!r}, got {world['scene']!r}")
        if world["model"] != sc.model_hash:
            raise IncompatibleWorld(
                f"model: the world's model {world['model']!r} is not this sensor's "
                f"{sc.model_hash!r} (different scene files)"
            )
        for name, size in (("qpos", m.nq), ("qvel", m.nv)):
            if world[name].shape != (size,):
                raise IncompatibleWorld(
                    f"{name}: expected shape ({size},), got {world[name].shape}"
                )
        self.sensordata = world["sensordata"]
        missing = [n for n in self.names if n not in self.sensordata]
        if missing:
            raise IncompatibleWorld(f"sensordata: missing {', '.join(missing)}")
        sc.data.qpos[:] = world["qpos"]
        sc.data.qvel[:] = world["qvel"]
        sc.data.time = world.t
        mujoco.mj_kinematics(m, sc.data)
        mujoco.mj_camlight(m, sc.data)


class Sensor:
    """Base class: rate, dropout and noise around a noise-free :meth:`measure`.

    Parameters
    ----------
    scene : str
        The scene whose sensors this is one of; its setup for this kind says what the
        sensor measures (ValueError naming the scene if it has no such sensor).
    spec : SensorSpec
        Id, noise, rate, latency, dropout, seed.
    **options
        The kind's per-scene options (the camera's ``output`` on the beam, the tracker's
        ``points`` on the planar arm); ValueError naming one the scene does not take.
    """

    kind: ClassVar[str]
    #: The kind's own options (beside the scene's), named in an unknown option's error.
    own_options: ClassVar[tuple[str, ...]] = ()

    def __init__(self, scene: str, spec: SensorSpec, **options):
        setup: SensorSetup = scene_class(scene).sensor_setup(
            self.kind, own=self.own_options, **options
        )
        self.setup = setup
        self.modality = setup.modality
        self.feature_names, self.units = tuple(setup.features), tuple(setup.units)
        #: "gaussian", or "speckle" (zero-mean, unit-variance Rayleigh: skewed, heavy right)
        self.noise_model = setup.noise_model
        self.spec = spec
        self.id = spec.id or self.kind
        self.mirror = WorldMirror(scene)
        m = len(self.feature_names)
        sigma = spec.noise or list(setup.noise)
        if len(sigma) == 1:
            sigma = sigma * m
        if len(sigma) != m:
            raise ValueError(
                f"sensor.noise: expected 1 or {m} values (for {', '.join(self.feature_names)}), "
                f"got {len(sigma)}"
            )
        self.sigma = np.asarray(sigma, dtype=float)
        self.rng = np.random.default_rng(spec.seed)
        self._next_t = self._last_t = -np.inf
        self.counts = {"measured": 0, "published": 0, "dropouts": 0, "lost": 0, "rejected": 0}
        self.calibration = 0

    @property
    def scene(self) -> Scene:
        """The sensor's own copy of the scene, set to the last world state it measured."""
        return self.mirror.scene

    # --------------------------------------------------------------- interface
    def measure(self) -> np.ndarray:
        """Noise-free features of the mirrored world, shape (m,); NoMeasurement if none."""
        return self.setup.measure(self)

    def sample(self, world) -> Reading | None:
        """Measure a decoded ``world_state`` if due; None if not due at its sim time.

        Raises
        ------
        IncompatibleWorld
            Counted in ``counts["rejected"]``.
        """
        if world.t < self._last_t:
            self._next_t = -np.inf  # sim time went back (a reset): measure again now
        self._last_t = world.t
        if world.t < self._next_t:
            return None
        try:
            self.mirror.apply(world)
        except IncompatibleWorld:
            self.counts["rejected"] += 1
            raise
        # The next measurement is due one period after this one (a tolerance of 1e-9 s
        # keeps a 20 Hz sensor on a 20 Hz sim from skipping states to round-off).
        self._next_t = world.t + (1.0 / self.spec.rate if self.spec.rate else 0.0) - 1e-9
        self.counts["measured"] += 1
        # Draw the dropout and the noise every time, so that the sequence of random numbers
        # does not depend on which measurements fail.
        dropped = self.rng.random() < self.spec.dropout
        e = self._noise()
        if dropped:
            self.counts["dropouts"] += 1
            return Reading(world.t, world.seq, None, "dropout")
        try:
            y = self.measure()
        except NoMeasurement as exc:
            self.counts["lost"] += 1
            # (the schema holds a reason to MAX_TEXT: a longer one would lose the loss)
            return Reading(world.t, world.seq, None, str(exc)[:MAX_TEXT])
        if not np.isfinite(y).all():  # a pipeline bug must not leak NaN downstream
            self.counts["lost"] += 1
            return Reading(world.t, world.seq, None, "the pipeline produced a non-finite value")
        return Reading(world.t, world.seq, y + self.sigma * e)

    def features(self, reading: Reading) -> Features:
        """The ``features`` record of one reading: what the sensor service publishes (its
        fields, with ``seq`` and ``source``), and what the in-process loop hands on."""
        return Features(
            sensor=self.id,
            t=reading.t,
            state_seq=reading.state_seq,
            names=list(self.feature_names),
            y=reading.y,
            sigma=self.declared_sigma,
            calibration=self.calibration_id,
            reason=reading.reason,
            modality=self.modality,
            rate=float(self.spec.rate),
            latency=float(self.spec.latency),
        )

    def _noise(self) -> np.ndarray:
        z = self.rng.standard_normal(self.sigma.size)
        if self.noise_model == "speckle":
            # Rayleigh(1): mean √(π/2), variance (4 − π)/2; standardised
            r = self.rng.rayleigh(1.0, self.sigma.size)
            z = (r - np.sqrt(np.pi / 2)) / np.sqrt((4 - np.pi) / 2)
        return z

    #: σ of the pipeline's own error per feature (pixel quantisation, fitting), measured
    #: against ground truth; it adds to the configured noise in :attr:`declared_sigma`.
    pipeline_sigma: np.ndarray | None = None

    @property
    def declared_sigma(self) -> np.ndarray:
        """The σ a consumer should assume: √(noise² + pipeline²), per feature."""
        if self.pipeline_sigma is None:
            return self.sigma
        return np.sqrt(self.sigma**2 + self.pipeline_sigma**2)

    @property
    def calibration_id(self) -> str:
        """Changes whenever the sensor's calibration (its extrinsics) is announced changed."""
        return f"{self.id}:{self.kind}:{self.calibration}"

    def info(self) -> dict[str, Any]:
        """The announcement answered on ``sensors/<id>/info``."""
        return {
            "id": self.id,
            "kind": self.kind,
            "modality": self.modality,
            "scene": self.mirror.scene.name,
            "features": list(self.feature_names),
            "units": list(self.units),
            "noise": {
                "sigma": self.declared_sigma.tolist(),
                "added": self.sigma.tolist(),
                "model": self.noise_model,
            },
            "rate": self.spec.rate,
            "latency": self.spec.latency,
            "dropout": self.spec.dropout,
            "calibration": {"id": self.calibration_id, **self._calibration()},
            "counts": dict(self.counts),
        }

    def _calibration(self) -> dict[str, Any]:
        return {}

    def control(self, request: dict[str, Any]) -> dict[str, Any]:
        """Run-time changes (``sensors/<id>/control``); ValueError naming a bad field, an
        unknown op or field, before anything changes."""
        op = check_request(request, self.ops)
        if op == "set":
            changes = {}
            for name in ("rate", "latency", "dropout"):
                if name in request:
                    value = request[name]
                    if isinstance(value, bool) or not isinstance(value, int | float):
                        raise ValueError(f"{name}: expected a number, got {value!r}")
                    changes[name] = float(value)
            # Validate the whole new spec before changing anything.
            spec = SensorSpec(**{**self.spec.__dict__, **changes})
            if "noise" in request:
                sigma = np.broadcast_to(
                    np.asarray(request["noise"], dtype=float), self.sigma.shape
                ).copy()
                if not (np.isfinite(sigma).all() and (sigma >= 0).all()):
                    raise ValueError("noise: expected σ values >= 0")
                if (sigma > LIMITS["noise"]).any():
                    raise ValueError(f"noise: expected σ values <= {LIMITS['noise']:g}")
                self.sigma = sigma
            self.spec = spec
            return {"ok": True, "op": "set", "info": self.info()}
        raise ValueError(f"op: {op!r} has no handler")  # an op in ``ops`` left unwritten

    #: The ops of ``sensors/<id>/control`` and the fields each takes.
    ops = keys.ops("sensors/<sensor>/control", only=("set",))

    def close(self) -> None:
        """Release what the sensor holds (a renderer)."""


# ----------------------------------------------------------------- extrinsics
def _pose(request: dict[str, Any], pos0: np.ndarray, quat0: np.ndarray):
    """A new camera pose from a request: absolute ``pos`` (3) and ``quat`` (w, x, y, z),
    or relative ``shift`` (3, world) and ``rotate`` (rotation vector, world frame), the
    rotation about the camera itself or, with ``about`` (3, world), about that point (an
    orbit: the camera keeps looking at what sits there)."""
    pos, quat = pos0.copy(), quat0.copy()
    if "pos" in request:
        pos = _vec("pos", request["pos"], 3, REACH)
    if "quat" in request:
        q = _vec("quat", request["quat"], 4, 1e6)
        if np.linalg.norm(q) < 1e-9:
            raise ValueError("quat: expected a non-zero quaternion (w, x, y, z)")
        quat = q / np.linalg.norm(q)
    if "shift" in request:
        pos = pos + _vec("shift", request["shift"], 3, REACH)
    if "rotate" in request:
        Q = rotmat(_vec("rotate", request["rotate"], 3, 2 * np.pi))
        if "about" in request:
            c = _vec("about", request["about"], 3, REACH)
            pos = c + Q @ (pos - c)
        R = Q @ quat2mat(quat)
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, R.ravel())
    elif "about" in request:
        raise ValueError("about: only meaningful with rotate")
    if not (np.isfinite(pos).all() and np.linalg.norm(pos) <= REACH):
        raise ValueError(
            f"pos: the sensor would be {np.linalg.norm(pos):.3g} m out, past {REACH:g}"
        )
    return pos, quat


#: How far (m) from the scene's origin a sensor may be placed, and a shift or a centre
#: of rotation reach; a rotation turns at most once (2π): a rotate of 1e308 once left the
#: camera's pose NaN, and the camera blind.
REACH = 10.0


def _vec(name: str, value, size: int, bound: float) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected {size} numbers, got {str(value)[:80]!r}") from exc
    if v.shape != (size,) or not np.isfinite(v).all():
        raise ValueError(f"{name}: expected {size} finite numbers, got {str(value)[:80]!r}")
    if np.linalg.norm(v) > bound:
        raise ValueError(
            f"{name}: expected a length of at most {bound:g}, got {np.linalg.norm(v):g}"
        )
    return v


class _Extrinsics:
    """The camera "view" of the sensor's model copy: where it actually is (render pose)
    and where the sensor believes it is (its calibration)."""

    def _init_extrinsics(self, pos=None, quat=None):
        m = self.mirror.scene.model
        self._cam = m.camera("view").id
        if pos is not None or quat is not None:
            p, q = _pose(
                {k: v for k, v in (("pos", pos), ("quat", quat)) if v is not None},
                m.cam_pos[self._cam].copy(),
                m.cam_quat[self._cam].copy(),
            )
            m.cam_pos[self._cam], m.cam_quat[self._cam] = p, q
        self.believed = (m.cam_pos[self._cam].copy(), m.cam_quat[self._cam].copy())

    @property
    def camera_id(self) -> int:
        """The id of the camera "view" (the sensor's frame) in its model copy."""
        return self._cam

    @property
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.mirror.scene.model
        return m.cam_pos[self._cam].copy(), m.cam_quat[self._cam].copy()

    ops = keys.ops("sensors/<sensor>/control", only=("set", "relocate"))

    def control(self, request):
        if check_request(request, self.ops) == "relocate":
            return self.relocate(request)
        return super().control(request)

    def relocate(self, request: dict[str, Any]) -> dict[str, Any]:
        """Move the sensor.  ``announce`` (default true) updates its calibration (and so
        its calibration id); false is a silent bump the estimator must notice itself."""
        m = self.mirror.scene.model
        announce = request.get("announce", True)
        if not isinstance(announce, bool):  # checked before anything moves
            raise ValueError(f"announce: expected true or false, got {announce!r}")
        pos, quat = _pose(request, *self.pose)
        m.cam_pos[self._cam], m.cam_quat[self._cam] = pos, quat
        if announce:
            self.believed = (pos.copy(), quat.copy())
            self.calibration += 1
        return {"ok": True, "op": "relocate", "announced": announce, **self._calibration()}

    def _calibration(self) -> dict[str, Any]:
        pos, quat = self.pose
        return {
            "pos": pos.tolist(),
            "quat": quat.tolist(),
            "believed_pos": self.believed[0].tolist(),
            "believed_quat": self.believed[1].tolist(),
            "hash": hashlib.sha256(
                json.dumps([self.believed[0].tolist(), self.believed[1].tolist()]).encode()
            ).hexdigest()[:12],
        }

    def frame(self, believed: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) of the camera frame in the world: actual (from the mirrored kinematics)
        or believed (calibration)."""
        if believed:
            pos, quat = self.believed
            return quat2mat(quat), pos
        d = self.mirror.scene.data
        return d.cam_xmat[self._cam].reshape(3, 3).copy(), d.cam_xpos[self._cam].copy()
