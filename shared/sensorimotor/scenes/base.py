"""What every scene is: MuJoCo physics behind a task-space position interface, and the
facts of its case study that the other layers need.

A :class:`Scene` owns a MuJoCo model (the MJCF file beside its module), the physics and
the position interface ``x_{t+1} = x_t + u_t``:

1. u is refused when not finite or larger than twice the workspace box in any
   coordinate (absurd), and otherwise bounded: scaled as a whole to the per-axis ``max_step``
   (direction kept);
2. x_target + u is clipped to the scene's workspace, and pulled back along the same
   segment should that clip move any coordinate beyond ``max_step``;
3. differential IK (damped Newton on the task map) gives joint targets, within limits
   (a pose the joints cannot reach within a step holds instead);
4. joint position servos track them for one control period.

Every clip is reported in the :class:`CommandReport`, never silent.  Elements are found by
name.  No zenoh here: the sim service and the sensors wrap these classes.

Each scene also states, as class attributes that need no physics to read:

- ``feature_sets``: the ways its sensors can describe it (:class:`FeatureSet`: names,
  units, error scale, the crude initial Jacobian A0, the default target), the default
  first;
- ``priors``: what the estimators assume per task coordinate (:class:`EstimatorPriors`);
- ``sensors``: the sensor kinds the scene has, each a function of the kind's per-scene
  options that returns its :class:`SensorSetup` (features, noise, the measurement);
- ``services``: the sensor services ``sensorimotor up`` starts for it;
- :meth:`Scene.regressor`: the structure of its parametric model, y = L(x) π.

:func:`sensorimotor.scenes.check_complete` checks that a scene states all of them.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from sensorimotor import _validate as check
from sensorimotor import defaults
from sensorimotor._lazy import mujoco
from sensorimotor.maths import sat


@dataclass(frozen=True)
class FeatureSet:
    """One way a scene's sensors describe it, and what is assumed before learning.

    Attributes
    ----------
    names, units : tuple of str, shape (m,)
        The features, in the order of the Jacobian's rows.
    scale : tuple of float, shape (m,)
        A typical working size of each feature's error.  The estimator learns in features
        divided by it (rows of comparable size, so that one prior fits every row), and the
        controller saturates the error in these units.
    A0 : tuple of tuples, shape (m, n)
        A crude initial Jacobian in feature units: the signs of the dominant couplings and
        their sizes to within a factor of 2–3 (what an integrator knows of the robot and
        the object); the rest zero.  Not the truth.
    target : tuple of float, shape (m,)
        A reachable default target y*.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    scale: tuple[float, ...]
    A0: tuple[tuple[float, ...], ...]
    target: tuple[float, ...]

    @property
    def m(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class EstimatorPriors:
    """What the estimators assume of a scene, per task coordinate.

    Attributes
    ----------
    P0, Q : tuple of float, shape (n,)
        Diagonals of one row's prior and process-noise covariance (KalmanBroyden), in
        scaled features (divided by the feature set's ``scale``).
    min_step : float
        Smallest ‖u‖ the secant methods learn from (smaller motions accumulate): below it
        the features' noise outweighs the motion's effect, and Â would be driven by noise.
    box : (tuple, tuple)
        Lower and upper corners, in task coordinates, of the region the distributed
        method tiles with its units.
    grid : int
        Units per coordinate of that tiling (``grid``ⁿ units, σ the spacing between
        them: 1 / (grid − 1) of the box).  Fine enough that a unit is local to the
        regions a tour visits, coarse enough that a from-scratch model generalises, and
        that ``estimator/state`` stays small (3⁶ units for the ultrasound's n = 6).
    """

    P0: tuple[float, ...]
    Q: tuple[float, ...]
    min_step: float
    box: tuple[tuple[float, ...], tuple[float, ...]]
    grid: int = 3


@dataclass(frozen=True)
class SensorSetup:
    """What one kind of sensor measures in one scene.

    Attributes
    ----------
    modality : str
        What it senses (``shape``, ``force``, ...); two kinds of one modality are swappable.
    features, units : tuple of str
        Its feature names, a subset of one of the scene's feature sets.
    noise : tuple of float
        Default σ of its added noise per feature (one value: all).
    measure : callable
        ``measure(sensor) -> y`` (m,): the noise-free features of the sensor's mirrored
        world, from what the sensor kind provides (a camera's ``cloud()`` and ``frame()``,
        a tracker's ``frame()``, the mirror's sensordata); raises ``NoMeasurement``.
    pipeline_sigma : tuple of float, optional
        σ of the pipeline's own error (fitting, quantisation), measured against the
        truth; for a camera, at 320 pixels wide (it scales inversely with the width).
    noise_model : str
        ``gaussian`` or ``speckle``.
    """

    modality: str
    features: tuple[str, ...]
    units: tuple[str, ...]
    noise: tuple[float, ...]
    measure: Callable[[Any], np.ndarray]
    pipeline_sigma: tuple[float, ...] | None = None
    noise_model: str = "gaussian"


#: A command larger than this many workspace boxes in any coordinate is absurd: refused.
ABSURD_STEP = 2.0
#: Bounds of a perturbation: ‖force‖ (N), ‖torque‖ (N·m), duration (s of sim time).
PERTURB_LIMITS = {"force": 200.0, "torque": 20.0, "duration": 5.0}


@dataclass
class CommandReport:
    """What the position interface did with one command."""

    u: np.ndarray  # the motion actually commanded, after bounding, shape (n,)
    clipped: dict[str, bool] = field(default_factory=dict)  # step, workspace, joints
    ik_residual: float = 0.0  # ‖x_target − task(q_target)‖ left by the IK


class Scene:
    """Base class: physics, position interface, features and ground truth.

    Parameters
    ----------
    params : dict, optional
        Scene parameters (see ``PARAMS`` of each scene); an unknown name is an error.
    control_period : float
        Seconds of physics per control period (a whole number of time steps).
    """

    name: ClassVar[str]
    xml: ClassVar[str]
    task_names: ClassVar[tuple[str, ...]]
    feature_names: ClassVar[tuple[str, ...]]
    feature_units: ClassVar[tuple[str, ...]]
    arm_joints: ClassVar[tuple[str, ...]]
    #: Largest motion per control period, per task coordinate.
    max_step: ClassVar[tuple[float, ...]]
    #: Workspace box, relative to the home pose.
    workspace: ClassVar[tuple[tuple[float, ...], tuple[float, ...]]]
    #: Scene parameters and their defaults.
    PARAMS: ClassVar[dict[str, float]]
    #: Central-difference step per task coordinate for the ground-truth Jacobian.
    fd_step: ClassVar[tuple[float, ...]]
    #: The ways its sensors describe it; the first is the default (``feature_names``).
    feature_sets: ClassVar[tuple[FeatureSet, ...]]
    #: What the estimators assume of it.
    priors: ClassVar[EstimatorPriors]
    #: Sensor kinds the scene has: kind -> (its per-scene options) -> SensorSetup.
    sensors: ClassVar[dict[str, Callable[..., SensorSetup]]]
    #: The sensor services ``sensorimotor up`` starts for the scene, in start order.
    services: ClassVar[tuple[str, ...]]

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # The default feature set names the features of the scene's own ground truth.
        if "feature_sets" in cls.__dict__:
            cls.feature_names = cls.feature_sets[0].names
            cls.feature_units = cls.feature_sets[0].units

    @classmethod
    def feature_set(cls, names=None) -> FeatureSet:
        """The first feature set that holds every one of ``names`` (default: the default
        set); ValueError naming the features when none does."""
        if names is None:
            return cls.feature_sets[0]
        wanted = set(names)
        for fs in cls.feature_sets:
            if wanted <= set(fs.names):
                return fs
        known = "; ".join(", ".join(fs.names) for fs in cls.feature_sets)
        raise ValueError(
            f"features: no feature set of scene {cls.name!r} holds {', '.join(names)} "
            f"(it has: {known})"
        )

    @classmethod
    def sensor_setup(cls, kind: str, own: tuple[str, ...] = (), **options) -> SensorSetup:
        """The setup of sensor ``kind`` in this scene, with the scene's ``options`` for it;
        ValueError naming the scene when it has no such sensor, or an option that neither
        the scene's setup nor the kind (its ``own`` options, for the message) takes."""
        if kind not in cls.sensors:
            raise ValueError(
                f"scene: the {cls.name} scene has no {kind} sensor "
                f"(it has {', '.join(sorted(cls.sensors))})"
            )
        make = cls.sensors[kind]
        takes = list(inspect.signature(make).parameters)
        unknown = sorted(set(options) - set(takes))
        if unknown:
            every = ", ".join([*own, *takes]) or "none"
            raise ValueError(
                f"{kind}.{unknown[0]}: not an option of the {kind} in the {cls.name} scene "
                f"(its options: {every})"
            )
        return make(**options)

    @classmethod
    def physical(cls, params: dict[str, float], x) -> dict[str, float]:
        """The physical quantities, in SI units, that the parametric model's parameters
        ``params`` (by name, in feature units) stand for at configuration ``x``; {} for a
        scene whose structure names none."""
        return {}

    @classmethod
    def regressor(cls, fs: FeatureSet):
        """The structure of the parametric model y = L(x) π for feature set ``fs``: an
        ``AffineRegressor``, or None for affine in every coordinate."""
        return None

    @classmethod
    def scene_dir(cls) -> Path:
        """The folder of the module that defines the scene: its MJCF lives there."""
        return Path(sys.modules[cls.__module__].__file__).resolve().parent

    def __init__(
        self,
        params: dict[str, float] | None = None,
        control_period: float = defaults.SIM["control_period"],
    ):
        self.path = self.scene_dir() / self.xml
        self.model = mujoco.MjModel.from_xml_path(str(self.path))
        self.model_hash = hashlib.sha256(self.path.read_bytes()).hexdigest()[:16]
        self.data = mujoco.MjData(self.model)
        self._kin = mujoco.MjData(self.model)
        self.n = len(self.task_names)
        self.m = len(self.feature_names)
        dt = self.model.opt.timestep
        control_period = check.scalar("control_period", control_period, strict=True)
        self.substeps = max(1, round(control_period / dt))
        if abs(self.substeps * dt - control_period) > 1e-9:
            raise ValueError(
                f"control_period: expected a multiple of the time step {dt:g} s, "
                f"got {control_period:g}"
            )
        self.control_period = self.substeps * dt
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in self.arm_joints])
        self._act = np.array([self.model.actuator(j).id for j in self.arm_joints])
        self._qlo = np.array([self.model.joint(j).range[0] for j in self.arm_joints])
        self._qhi = np.array([self.model.joint(j).range[1] for j in self.arm_joints])
        self._max_step = np.asarray(self.max_step, dtype=float)
        self.instabilities = 0  # times the physics went unstable and the scene restarted
        self.params = dict(self.PARAMS)
        self.set_params(params or {})
        self._home_q = self._solve_home()
        self.reset()

    # ------------------------------------------------------------ parameters
    #: How far a parameter may go from its nominal value, as a factor either way: a
    #: stiffness of 1e300 gave 35 physics resets, an indentation of 0.3 m a home pose out
    #: of reach (the experiments go to 3x).
    PARAM_RANGE: ClassVar[float] = 20.0

    def param_limits(self, key: str) -> tuple[float, float]:
        """The range parameter ``key`` may take: its nominal value / and x PARAM_RANGE."""
        nominal = self.PARAMS[key]
        return nominal / self.PARAM_RANGE, nominal * self.PARAM_RANGE

    def set_params(self, params: dict[str, float]) -> None:
        """Change scene parameters, all or none; raises ValueError naming an unknown or
        bad one (out of :meth:`param_limits`, or one the scene cannot be built with:
        the ground truth's twin is built with them first, so that a query after an
        absurd set cannot fail)."""
        new = dict(self.params)
        for key, value in params.items():
            if key not in self.PARAMS:
                known = ", ".join(sorted(self.PARAMS))
                raise ValueError(
                    f"params.{key}: unknown parameter of scene {self.name!r}; known: {known}"
                )
            lo, hi = self.param_limits(key)
            v = check.scalar(f"params.{key}", value, strict=True)
            if not lo <= v <= hi:
                raise ValueError(f"params.{key}: expected {lo:g} to {hi:g}, got {v:g}")
            new[key] = v
        if getattr(self, "_home_q", None) is not None and new != self.params:
            # a live scene: the twin must build (its home within reach) before anything
            # changes here
            try:
                twin = type(self)(new, self.control_period)
            except (RuntimeError, ValueError, ArithmeticError) as exc:
                raise ValueError(f"params: the scene cannot be built with {params}: {exc}") from exc
            self._twin_scene = twin
        self.params = new
        self._start_jacobian_of = None  # (no parameter moves the arm's kinematics: tidy)
        self._apply_params()

    def _apply_params(self) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------ task space
    def _home_task(self) -> np.ndarray:
        raise NotImplementedError

    def task(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """The task-space configuration x of ``data`` (the live data by default)."""
        raise NotImplementedError

    def _task_of_q(self, q: np.ndarray) -> np.ndarray:
        self._kin.qpos[:] = self.data.qpos
        self._kin.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self._kin)
        return self.task(self._kin)

    def _task_jacobian(self, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
        J = np.empty((self.n, q.size))
        for j in range(q.size):
            e = np.zeros(q.size)
            e[j] = h
            J[:, j] = (self._task_of_q(q + e) - self._task_of_q(q - e)) / (2 * h)
        return J

    def _start_jacobian(self, q: np.ndarray) -> np.ndarray:
        """:meth:`_task_jacobian` at ``q``, kept for the next solve from the same joints
        and state: the ground truth's 2n commands all start from one pose (it was most of
        the solves' cost there); anything else starts where the last command ended."""
        key = q.tobytes() + self.data.qpos.tobytes()
        cached = getattr(self, "_start_jacobian_of", None)
        if cached is None or cached[0] != key:
            cached = self._start_jacobian_of = (key, self._task_jacobian(q))
        return cached[1]

    def inverse_kinematics(self, x_target, q0, iterations: int = 25, tol: float = 1e-9):
        """Joint targets reaching ``x_target``, from ``q0``, by damped Newton steps.

        The task Jacobian is reused while the residual shrinks fast (a chord method: the
        steps of a position interface are small) and recomputed when it does not.

        Returns (q, residual, joints_clipped).
        """
        q = np.clip(np.array(q0, dtype=float), self._qlo, self._qhi)
        clipped = False
        J = None
        e = x_target - self._task_of_q(q)
        last = np.inf
        for _ in range(iterations):
            err = float(e @ e)
            if err < tol * tol:
                break
            if J is None:
                J = self._start_jacobian(q)
            elif err > 0.01 * last:
                J = self._task_jacobian(q)
            last = err
            # Δq = Jᵀ (J Jᵀ + μ²I)⁻¹ e   (damped least squares)
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(self.n), e)
            q_new = q + dq
            if (q_new < self._qlo).any() or (q_new > self._qhi).any():
                clipped = True
                q_new = np.clip(q_new, self._qlo, self._qhi)
            q = q_new
            e = x_target - self._task_of_q(q)
        return q, float(np.linalg.norm(e)), clipped

    def _start_task(self) -> np.ndarray:
        """Where the arm meets the world at qpos0 (the model's reference pose)."""
        return self._home_task()

    def _solve_home(self) -> np.ndarray:
        mujoco.mj_resetData(self.model, self.data)
        q = self.data.qpos[self._qadr].copy()
        out = []
        for x in (self._start_task(), self._home_task()):
            q, residual, _ = self.inverse_kinematics(x, q)
            if residual > 1e-6:
                raise RuntimeError(f"{self.name}: the home pose is out of reach ({residual:.2g})")
            out.append(q)
        self._start_q = out[0]
        return out[1]

    # ---------------------------------------------------------------- physics
    def reset(self) -> None:
        """Back to the home pose, at rest, time 0."""
        self._perturbation = None
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = self._start_q
        mujoco.mj_forward(self.model, self.data)
        # Ramp the joint targets from the reference pose to home, then let it settle.
        ramp = self._settle_steps()
        for k in range(2 * ramp):
            w = min(1.0, (k + 1) / ramp)
            self.data.ctrl[self._act] = (1 - w) * self._start_q + w * self._home_q
            mujoco.mj_step(self.model, self.data)
        self.data.time = 0.0
        self.x_target = self.task()

    def _settle_steps(self) -> int:
        return 250

    def command(self, u) -> CommandReport:
        """Apply the motion u (n,) through the position interface (joint targets only;
        :meth:`step` then runs the physics).

        No path moves ``x_target`` by more than ``max_step`` in any coordinate: the step
        is scaled to it, then the workspace (and a scene's reach) clips, then the joints;
        a clip that would move another coordinate further (the beam's reach sphere
        projects p_z as it pulls p_x in) is scaled back along the same segment, which
        stays inside the box and the reach.  ValueError, and no motion, for a u that is
        not finite or is absurd: larger than ``ABSURD_STEP`` × the workspace box in any
        coordinate (no controller has a reason to ask for it)."""
        u = check.vector("u", u, self.n)
        lo, hi = self.workspace_bounds()
        absurd = np.abs(u) > ABSURD_STEP * (hi - lo)
        if absurd.any():
            names = ", ".join(self.task_names[j] for j in np.flatnonzero(absurd))
            raise ValueError(
                f"u: larger than {ABSURD_STEP:g} × the workspace box in {names}: refused"
            )
        # Scale the whole step so that no coordinate exceeds its max_step.
        scaled = sat(u / self._max_step, 1.0) * self._max_step
        # (not ``scaled != u``: (u / m) · m differs from u in the last bit, which said
        # "clipped" of nearly every command, a converged robot's too)
        step_clipped = bool(np.max(np.abs(u) / self._max_step, initial=0.0) > 1.0)
        x_new, ws_clipped = self._limit_workspace(self.x_target + scaled)
        x_new = self._within_step(x_new)
        q, residual, joints_clipped = self.inverse_kinematics(x_new, self.data.ctrl[self._act])
        if joints_clipped:
            # Stay where the joints can actually take the robot, and say so.
            x_new = self._task_of_q(q)
            residual = 0.0
            if np.any(np.abs(x_new - self.x_target) > self._max_step * (1 + 1e-9)):
                # the joints' nearest pose is further than a step: hold instead
                x_new, q = self.x_target.copy(), self.data.ctrl[self._act].copy()
        actual = x_new - self.x_target
        self.x_target = x_new
        self.data.ctrl[self._act] = q
        return CommandReport(
            u=actual,
            clipped={"step": step_clipped, "workspace": ws_clipped, "joints": joints_clipped},
            ik_residual=residual,
        )

    def _within_step(self, x_new: np.ndarray) -> np.ndarray:
        """x_new pulled back towards x_target until no coordinate moves beyond max_step."""
        d = x_new - self.x_target
        over = float(np.max(np.abs(d) / self._max_step))
        # (rounding in the clips leaves a full step a hair over: not worth a pull-back)
        return x_new if over <= 1.0 + 1e-9 else self.x_target + d / over

    def hold(self) -> None:
        """Hold the last commanded pose: no new set-point until commands resume.

        The joint targets and ``x_target`` stay as they are.  (Resetting them to the
        measured pose instead would make x_target jump by the tracking error, in
        directions no command ever moved: motion the estimator would learn from.)"""

    def workspace_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box (lo, hi) the position interface keeps ``x_target`` in, in task
        coordinates: ``workspace`` about the home pose.  (A scene may clip further: the
        beam's reach.)"""
        return (
            self._home_x + np.asarray(self.workspace[0]),
            self._home_x + np.asarray(self.workspace[1]),
        )

    def _limit_workspace(self, x: np.ndarray) -> tuple[np.ndarray, bool]:
        lo, hi = self.workspace_bounds()
        y = np.clip(x, lo, hi)
        return y, bool(np.any(y != x))

    #: State entries smaller than this are flushed to exactly 0 after each control period.
    #: A joint that a position servo holds at exactly 0 with nothing else acting on it
    #: (the ultrasound arm's x, y, yaw, pitch and roll) decays towards 0 geometrically,
    #: and after ~12 s of sim time its position and velocity are subnormal numbers:
    #: subnormal arithmetic is slow on x86, and each control period cost 6x as much
    #: (175 us to 1.09 ms).  1e-100 m or rad is physically 0; products of up to three
    #: such numbers stay normal (the smallest normal double is 2.2e-308); and within one
    #: period such a value shrinks ~20-fold, nowhere near the 1e-208 it would take to
    #: turn subnormal before the next flush.
    FLUSH_BELOW = 1e-100

    def step(self) -> bool:
        """Advance one control period.  False when the physics went unstable: MuJoCo
        then resets its data by itself (time back to 0, a perturbation that would never
        expire), so the scene restarts cleanly from home instead, counted in
        ``instabilities``; the caller reports it."""
        d = self.data
        t0 = d.time
        warned = self._bad_state_warnings()
        for _ in range(self.substeps):
            if self._perturbation is not None:
                body, wrench, until = self._perturbation
                if d.time >= until:
                    d.xfrc_applied[body] = 0.0
                    self._perturbation = None
                else:
                    d.xfrc_applied[body] = wrench
            mujoco.mj_step(self.model, d)
            if d.time < t0:  # MuJoCo reset the data itself: the state was bad
                break
        # MuJoCo checks qpos, qvel and qacc on every step and, on a NaN, an Inf or a huge
        # value, resets the data and counts a warning: a changed count is a blow-up even
        # where time did not go back past t0 (early in a run).  Checking the state for
        # finiteness after every substep instead cost 40% of the physics.
        unstable = (
            d.time < t0
            or self._bad_state_warnings() != warned
            or not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())
        )
        if unstable:
            self.instabilities += 1
            self.reset()
            return False
        for a in (d.qpos, d.qvel, d.qacc_warmstart, d.act):
            a[np.abs(a) < self.FLUSH_BELOW] = 0.0
        return True

    def _bad_state_warnings(self) -> tuple[int, ...]:
        """MuJoCo's counts of a bad qpos, qvel and qacc so far."""
        w = mujoco.mjtWarning  # (looked up here: the module is imported at its first use)
        bad = (w.mjWARN_BADQPOS, w.mjWARN_BADQVEL, w.mjWARN_BADQACC)
        return tuple(int(self.data.warning[k].number) for k in bad)

    def perturb(
        self, body: str, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), duration: float = 0.1
    ) -> None:
        """Push ``body`` with a world-frame wrench for ``duration`` seconds of sim time,
        within ``PERTURB_LIMITS`` (‖force‖ N, ‖torque‖ N·m, duration s); ValueError naming
        what is out of them, and nothing applied."""
        if not isinstance(body, str):
            raise ValueError(f"body: expected a body's name, got {type(body).__name__}")
        try:
            bid = self.model.body(body).id
        except (KeyError, IndexError) as exc:
            raise ValueError(f"body: no body named {body!r} in scene {self.name!r}") from exc
        wrench = np.concatenate(
            [check.vector("force", force, 3), check.vector("torque", torque, 3)]
        )
        duration = check.scalar("duration", duration, strict=True)
        for name, value in (
            ("force", float(np.linalg.norm(wrench[:3]))),
            ("torque", float(np.linalg.norm(wrench[3:]))),
            ("duration", duration),
        ):
            if value > PERTURB_LIMITS[name]:
                raise ValueError(
                    f"{name}: {value:g} beyond the bound {PERTURB_LIMITS[name]:g} of a perturbation"
                )
        if self._perturbation is not None:
            self.data.xfrc_applied[self._perturbation[0]] = 0.0
        self._perturbation = (bid, wrench, self.data.time + duration)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    # -------------------------------------------------------------- features
    def features(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """The scene's features from true geometry, shape (m,)."""
        raise NotImplementedError

    def world_fields(self) -> dict[str, Any]:
        """The body of a ``world_state`` message: all a sensor needs to mirror the world."""
        return dict(
            scene=self.name,
            model=self.model_hash,
            params=dict(self.params),
            qpos=self.data.qpos.copy(),
            qvel=self.data.qvel.copy(),
            sensordata=self.sensordata(),
        )

    def sensordata(self, data: mujoco.MjData | None = None) -> dict[str, np.ndarray]:
        """MuJoCo sensor readings by name."""
        d = self.data if data is None else data
        if not hasattr(self, "_sensor_slices"):
            m = self.model
            self._sensor_slices = [
                (m.sensor(i).name, slice(m.sensor_adr[i], m.sensor_adr[i] + m.sensor_dim[i]))
                for i in range(m.nsensor)
            ]
        return {name: d.sensordata[sl].copy() for name, sl in self._sensor_slices}

    def ground_truth_jacobian(self) -> np.ndarray:
        """∂y/∂x by central differences through the position interface, shape (m, n).

        Each column runs one control period after a command ±h e_j, on a twin of this
        scene started from the current state (the live simulation is not touched).
        """
        twin = self._twin()
        J = np.empty((self.m, self.n))
        for j in range(self.n):
            cols = []
            for sign in (1.0, -1.0):
                mujoco.mj_copyData(twin.data, self.model, self.data)
                twin.x_target = self.x_target.copy()
                u = np.zeros(self.n)
                u[j] = sign * self.fd_step[j]
                twin.command(u)
                twin.step()
                cols.append(twin.features())
            J[:, j] = (cols[0] - cols[1]) / (2 * self.fd_step[j])
        return J

    def _twin(self) -> Scene:
        if getattr(self, "_twin_scene", None) is None or self._twin_scene.params != self.params:
            self._twin_scene = type(self)(self.params, self.control_period)
        return self._twin_scene

    @property
    def _home_x(self) -> np.ndarray:
        if not hasattr(self, "_home_x_cache"):
            self._home_x_cache = self._home_task()
        return self._home_x_cache
