"""The paper's two case studies in MuJoCo, behind a task-space position interface.

A :class:`Scene` owns a MuJoCo model (the MJCF file beside this module), the physics and
the position interface ``x_{t+1} = x_t + u_t``:

1. u is bounded: scaled as a whole to the per-axis ``max_step`` (direction kept);
2. x_target + u is clipped to the scene's workspace;
3. differential IK (damped Newton on the task map) gives joint targets, within limits;
4. joint position servos track them for one control period.

Every clip is reported in the :class:`CommandReport`, never silent.  Elements are found by
name.  No zenoh here: the sim service and the sensors wrap these classes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np

from sensorimotor import _validate as check
from sensorimotor.maths import rotvec, sat
from sensorimotor.perception import probe as probe_features
from sensorimotor.perception.shape import curvature_and_angle

HERE = Path(__file__).resolve().parent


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

    def __init__(self, params: dict[str, float] | None = None, control_period: float = 0.05):
        self.path = HERE / self.xml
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
        self.params = dict(self.PARAMS)
        self.set_params(params or {})
        self._home_q = self._solve_home()
        self.reset()

    # ------------------------------------------------------------ parameters
    def set_params(self, params: dict[str, float]) -> None:
        """Change scene parameters; raises ValueError naming an unknown or bad one."""
        for key, value in params.items():
            if key not in self.PARAMS:
                known = ", ".join(sorted(self.PARAMS))
                raise ValueError(
                    f"params.{key}: unknown parameter of scene {self.name!r}; known: {known}"
                )
            self.params[key] = check.scalar(f"params.{key}", value, strict=True)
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
            if J is None or err > 0.01 * last:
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
        :meth:`step` then runs the physics)."""
        u = check.vector("u", u, self.n)
        # Scale the whole step so that no coordinate exceeds its max_step.
        scaled = sat(u / self._max_step, 1.0) * self._max_step
        step_clipped = bool(np.any(scaled != u))
        x_new, ws_clipped = self._limit_workspace(self.x_target + scaled)
        q, residual, joints_clipped = self.inverse_kinematics(x_new, self.data.ctrl[self._act])
        if joints_clipped:
            # Stay where the joints can actually take the robot, and say so.
            x_new = self._task_of_q(q)
            residual = 0.0
        actual = x_new - self.x_target
        self.x_target = x_new
        self.data.ctrl[self._act] = q
        return CommandReport(
            u=actual,
            clipped={"step": step_clipped, "workspace": ws_clipped, "joints": joints_clipped},
            ik_residual=residual,
        )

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

    def step(self) -> None:
        """Advance one control period."""
        d = self.data
        for _ in range(self.substeps):
            if self._perturbation is not None:
                body, wrench, until = self._perturbation
                if d.time >= until:
                    d.xfrc_applied[body] = 0.0
                    self._perturbation = None
                else:
                    d.xfrc_applied[body] = wrench
            mujoco.mj_step(self.model, d)
        for a in (d.qpos, d.qvel, d.qacc_warmstart, d.act):
            a[np.abs(a) < self.FLUSH_BELOW] = 0.0

    def perturb(
        self, body: str, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), duration: float = 0.1
    ) -> None:
        """Push ``body`` with a world-frame wrench for ``duration`` seconds of sim time."""
        try:
            bid = self.model.body(body).id
        except KeyError as exc:
            raise ValueError(f"body: no body named {body!r} in scene {self.name!r}") from exc
        wrench = np.concatenate(
            [check.vector("force", force, 3), check.vector("torque", torque, 3)]
        )
        duration = check.scalar("duration", duration, strict=True)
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


class BeamScene(Scene):
    """A 4-DOF arm bending an elastic beam clamped at its far end (n = 4, m = 2).

    x = (p_x, p_y, p_z, pitch) of the gripper; y = (κ, θ) of the beam's backbone in the
    camera "view".  Parameters: the beam hinges' ``stiffness`` (N·m/rad) and ``damping``.
    """

    name = "beam"
    xml = "beam.xml"
    task_names = ("px", "py", "pz", "pitch")
    feature_names = ("kappa", "theta")
    feature_units = ("1/m", "rad")
    arm_joints = ("yaw", "shoulder", "elbow", "wrist")
    max_step = (0.01, 0.01, 0.01, 0.04)
    workspace = ((-0.02, -0.08, -0.1, -0.8), (0.12, 0.08, 0.1, 0.5))
    fd_step = (1e-4, 1e-4, 1e-4, 4e-4)
    PARAMS: ClassVar[dict[str, float]] = {"stiffness": 2.0, "damping": 0.08}
    #: Largest grip-to-clamp distance: the beam is inextensible.
    reach_margin = 0.002

    def __init__(self, params=None, control_period=0.05):
        self._segments = None
        super().__init__(params, control_period)

    def _apply_params(self) -> None:
        beam = [j for j in range(self.model.njnt) if self.model.joint(j).name.startswith("b")]
        self.model.jnt_stiffness[beam] = self.params["stiffness"]
        self.model.dof_damping[[self.model.jnt_dofadr[j] for j in beam]] = self.params["damping"]

    def _body_ids(self):
        if self._segments is None:
            names = [self.model.body(i).name for i in range(self.model.nbody)]
            segs = sorted((n for n in names if n.startswith("seg")), key=lambda n: int(n[3:]))
            self._segments = [self.model.body(n).id for n in [*segs, "tip"]]
            self._clamp = self.model.body("clamp").id
            L = 0.0
            for _a, b in zip(self._segments, self._segments[1:], strict=False):
                L += float(np.linalg.norm(self.model.body_pos[b]))
            self.beam_length = L
        return self._segments

    #: Home: the grasped end pushed towards the clamp and the gripper pitched down, so
    #: that the beam starts bent one known way (a straight, taut beam is singular).
    home_offset = (0.01, 0.0, 0.0, 0.25)

    def _start_task(self) -> np.ndarray:
        self._body_ids()
        d = self._kin
        mujoco.mj_resetData(self.model, d)
        mujoco.mj_kinematics(self.model, d)
        return np.array([*d.site("tip").xpos, 0.0])

    def _home_task(self) -> np.ndarray:
        return self._start_task() + np.asarray(self.home_offset)

    def task(self, data=None) -> np.ndarray:
        d = self.data if data is None else data
        if not hasattr(self, "_grip_id"):
            self._grip_id = self.model.site("grip").id
        g = self._grip_id
        ax = d.site_xmat[g].reshape(3, 3)[:, 0]  # the gripper's forward axis
        # pitch: positive when the gripper points down (rotation about the arm's y axis)
        x = np.empty(4)
        x[:3] = d.site_xpos[g]
        x[3] = np.arctan2(-ax[2], np.hypot(ax[0], ax[1]))
        return x

    def _limit_workspace(self, x):
        y, clipped = super()._limit_workspace(x)
        self._body_ids()
        clamp = self.model.body_pos[self._clamp]  # a child of the world: fixed there
        r = y[:3] - clamp
        reach = self.beam_length - self.reach_margin
        if np.linalg.norm(r) > reach:
            y[:3] = clamp + r * (reach / np.linalg.norm(r))
            clipped = True
        return y, clipped

    def backbone(self, data=None) -> np.ndarray:
        """Backbone points from the clamp to the grasped end, world frame, shape (13, 3)."""
        d = self.data if data is None else data
        return d.xpos[self._body_ids()].copy()

    def view(self, data=None):
        """The camera "view" frame: (R, t), columns of R its axes in the world."""
        d = self.data if data is None else data
        cam = d.cam("view")
        return cam.xmat.reshape(3, 3).copy(), cam.xpos.copy()

    def features(self, data=None) -> np.ndarray:
        R, t = self.view(data)
        return curvature_and_angle(self.backbone(data), R, t)


class UltrasoundScene(Scene):
    """A 6-DOF gantry arm pressing an ultrasound probe on soft tissue (n = 6, m = 3).

    x = (p_x, p_y, p_z, r_x, r_y, r_z): the probe face's position and its rotation
    vector from the home orientation (world frame); y = (μ, φ, ω): the inclusion's
    lateral pixel in the image, the normal force on the tissue, the probe's tilt from the
    surface normal in its image plane.  Parameter ``tissue_stiffness`` (N/m, nominal).
    """

    name = "ultrasound"
    xml = "ultrasound.xml"
    task_names = ("px", "py", "pz", "rx", "ry", "rz")
    feature_names = probe_features.FEATURES
    feature_units = probe_features.UNITS
    arm_joints = ("x", "y", "z", "yaw", "pitch", "roll")
    max_step = (0.005, 0.005, 0.002, 0.03, 0.03, 0.03)
    workspace = ((-0.05, -0.05, -0.012, -0.4, -0.4, -0.4), (0.05, 0.05, 0.015, 0.4, 0.4, 0.4))
    fd_step = (1e-4, 1e-4, 5e-5, 5e-4, 5e-4, 5e-4)
    PARAMS: ClassVar[dict[str, float]] = {"tissue_stiffness": 3000.0, "indentation": 0.003}
    image = probe_features.UltrasoundImage()

    def _apply_params(self) -> None:
        # Hooke's law: the surface's spring, N/m; damped near critically for its mass.
        j = self.model.joint("tissue")
        k = self.params["tissue_stiffness"]
        self.model.jnt_stiffness[j.id] = k
        mass = self.model.body_mass[self.model.body("surface").id]
        self.model.dof_damping[j.dofadr[0]] = 2.0 * np.sqrt(k * max(mass, 0.05)) * 4.0

    def _home_task(self) -> np.ndarray:
        d = self._kin
        mujoco.mj_resetData(self.model, d)
        mujoco.mj_kinematics(self.model, d)
        self._R_home = d.site("probe").xmat.reshape(3, 3).copy()
        top = d.site("surface").xpos[2]  # the surface at rest
        p = d.site("probe").xpos.copy()
        p[2] = top - self.params["indentation"]
        return np.array([*p, 0.0, 0.0, 0.0])

    def _settle_steps(self) -> int:
        return 500

    def task(self, data=None) -> np.ndarray:
        d = self.data if data is None else data
        if not hasattr(self, "_probe_id"):
            self._probe_id = self.model.site("probe").id
        p = self._probe_id
        R = d.site_xmat[p].reshape(3, 3)
        x = np.empty(6)
        x[:3] = d.site_xpos[p]
        x[3:] = rotvec(R @ self._R_home.T)
        return x

    def probe_frame(self, data=None):
        d = self.data if data is None else data
        s = d.site("probe")
        return s.xmat.reshape(3, 3).copy(), s.xpos.copy()

    def contact_force(self, data=None) -> float:
        """Total normal force between the probe and the tissue, N."""
        d = self.data if data is None else data
        tissue, tip = self.model.geom("tissue").id, self.model.geom("probe_tip").id
        f = np.zeros(6)
        total = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            if {c.geom1, c.geom2} == {tissue, tip}:
                mujoco.mj_contactForce(self.model, d, i, f)
                total += f[0]
        return total

    def features(self, data=None) -> np.ndarray:
        d = self.data if data is None else data
        R, t = self.probe_frame(d)
        mu = probe_features.image_location_unchecked(d.geom("inclusion").xpos, R, t, self.image)
        normal = d.site("surface").xmat.reshape(3, 3)[:, 2]
        phi = self.contact_force(d)
        omega = probe_features.probe_orientation(R, normal)
        return np.array([mu, phi, omega])


SCENES: dict[str, type[Scene]] = {"beam": BeamScene, "ultrasound": UltrasoundScene}


def make_scene(
    name: str, params: dict[str, float] | None = None, control_period: float = 0.05
) -> Scene:
    """A scene by name; ValueError naming the scene or an unknown parameter."""
    if name not in SCENES:
        raise ValueError(f"scene: expected one of {sorted(SCENES)}, got {name!r}")
    return SCENES[name](params, control_period)
