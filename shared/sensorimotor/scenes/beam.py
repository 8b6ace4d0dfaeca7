"""Case 1: shape servoing of an elastic beam by a 4-DOF arm, seen by a 3-D camera.

Everything the other layers know of this scene is stated here: the MJCF (``beam.xml``
beside this file), the task coordinates and the position interface, the feature sets
(κ and θ of the backbone; or, with the camera's ``output="samples"``, points of the
backbone: m > n), the estimators' priors, the sensors the scene has and what each
measures in it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np

from sensorimotor import defaults
from sensorimotor._lazy import mujoco
from sensorimotor.perception import depth as depthcam
from sensorimotor.perception.shape import curvature_and_angle, fit_backbone
from sensorimotor.scenes.base import EstimatorPriors, FeatureSet, Scene, SensorSetup

# Truth at home ≈ [[-255, 1.9, -11, 3.9], [5.7, 0.5, 1.9, -1.2]].
SHAPE = FeatureSet(
    names=("kappa", "theta"),
    units=("1/m", "rad"),
    scale=(1.0, 0.1),
    A0=((-100.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, -0.5)),
    target=(-6.5, -0.3),
)

#: Backbone points at 1/4, 2/4, 3/4 and 4/4 of its length in the camera frame (m > n):
#: the camera's ``output="samples"``.  The truth at home is dominated by p_x and p_z
#: (columns ≈ [0.24, −1.0, 0.44, −1.8, 0.63, −0.87, 0.91, −0.03] and
#: [−0.03, 0.12, −0.09, 0.43, −0.04, 0.81, 0, 0.94]); p_y and the pitch move the points
#: 1% as much, so the crude guess leaves them at zero.  The default target is what the
#: camera's own pipeline (noise-free, 320×240) measures after (+3 cm, 0, +3 cm, 0) from
#: home: reachable, so the residual η can reach 0.  (The true centreline's points differ
#: from the depth surface's by up to 4 mm: a target from the geometry left η ≈ 6% of e₀.)
SAMPLES = FeatureSet(
    names=tuple(f"{c}{i}" for i in range(1, 5) for c in "xy"),
    units=("m",) * 8,
    scale=(0.01,) * 8,
    A0=(
        (0.2, 0.0, 0.0, 0.0),
        (-1.0, 0.0, 0.1, 0.0),
        (0.4, 0.0, -0.1, 0.0),
        (-2.0, 0.0, 0.4, 0.0),
        (0.6, 0.0, 0.0, 0.0),
        (-1.0, 0.0, 0.8, 0.0),
        (1.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.0),
    ),
    target=(0.1168, -0.098, 0.0336, -0.116, -0.0427, -0.0739, -0.1166, -0.032),
)

PRIORS = EstimatorPriors(
    P0=(1e4, 1e4, 1e4, 1e2),
    Q=(10.0, 10.0, 10.0, 0.1),
    min_step=1e-3,
    box=((0.42, -0.08, 0.2, -0.55), (0.6, 0.08, 0.4, 0.75)),
    # 5⁴ = 625 units, σ a quarter of the box: ∂κ/∂p_x goes from −255 at home to −30
    # within the box, and with 3 per axis (σ half the box) every unit learnt from
    # every region and held none (bench/memory.py)
    grid=5,
)


# ------------------------------------------------------------------ sensors
def _camera_backbone(cam) -> np.ndarray:
    """The beam's backbone in the camera frame, from the segmented depth cloud: a first
    pass from the clamp, then a principal-curve refinement."""
    P = cam.cloud()
    R, t = cam.frame()
    start = (cam.scene.clamp_position() - t) @ R
    backbone = depthcam.backbone_from_cloud(P, start[:2], bins=30)
    return depthcam.refine_backbone(P, backbone, bins=30)


def camera_setup(output: str = "shape", samples: int = 4) -> SensorSetup:
    """The depth camera: (κ, θ) of the backbone, or with ``output="samples"`` the fitted
    backbone at ``samples`` points (2·samples features, for m > n)."""
    if output not in ("shape", "samples"):
        raise ValueError(f"camera.output: expected shape or samples, got {output!r}")
    if output == "shape":
        return SensorSetup(
            modality="shape",
            features=SHAPE.names,
            units=SHAPE.units,
            noise=(0.02, 0.002),
            measure=lambda cam: curvature_and_angle(_camera_backbone(cam)),
            # Frame-to-frame error of (κ, θ) at 320×240 over a random walk of the grip,
            # with a 10% margin (measured 0.051–0.054 1/m, 0.018–0.020 rad; the beam
            # covers ~600 pixels); about halved at 640×480.
            pipeline_sigma=(0.06, 0.022),
        )
    k = int(samples)
    if not 1 <= k <= 32:
        raise ValueError(f"camera.samples: expected 1..32 points, got {samples!r}")
    s = np.arange(1, k + 1) / k

    def measure(cam) -> np.ndarray:
        coef = fit_backbone(_camera_backbone(cam)[:, :2])
        V = np.vander(s, coef.shape[0], increasing=True)
        return (V @ coef).ravel()  # x1, y1, x2, y2, ...

    return SensorSetup(
        modality="shape",
        features=tuple(f"{c}{i}" for i in range(1, k + 1) for c in "xy"),
        units=("m",) * (2 * k),
        noise=(2e-4,),
        measure=measure,
    )


def tracker_setup() -> SensorSetup:
    """Markers on the backbone (the 13 segment origins), seen in the tracker's frame,
    then the same (κ, θ) fit as the camera's."""

    def measure(tr) -> np.ndarray:
        P = tr.markers(tr.scene.backbone())
        R, t = tr.frame()
        return curvature_and_angle(P, R, t)

    return SensorSetup(
        modality="shape",
        features=SHAPE.names,
        units=SHAPE.units,
        noise=(0.05, 0.005),
        measure=measure,
    )


# -------------------------------------------------------------------- scene
class BeamScene(Scene):
    """A 4-DOF arm bending an elastic beam clamped at its far end (n = 4, m = 2).

    x = (p_x, p_y, p_z, pitch) of the gripper; y = (κ, θ) of the beam's backbone in the
    camera "view".  Parameters: the beam hinges' ``stiffness`` (N·m/rad) and ``damping``.
    """

    name = "beam"
    xml = "beam.xml"
    task_names = ("px", "py", "pz", "pitch")
    arm_joints = ("yaw", "shoulder", "elbow", "wrist")
    max_step = (0.01, 0.01, 0.01, 0.04)
    workspace = ((-0.02, -0.08, -0.1, -0.8), (0.12, 0.08, 0.1, 0.5))
    fd_step = (1e-4, 1e-4, 1e-4, 4e-4)
    PARAMS: ClassVar[dict[str, float]] = {"stiffness": 2.0, "damping": 0.08}
    feature_sets = (SHAPE, SAMPLES)
    priors = PRIORS
    sensors: ClassVar[dict[str, Callable[..., SensorSetup]]] = {
        "camera": camera_setup,
        "tracker": tracker_setup,
    }
    services = ("camera",)
    #: Largest grip-to-clamp distance: the beam is inextensible.
    reach_margin = 0.002

    def __init__(self, params=None, control_period=defaults.SIM["control_period"]):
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

    def clamp_position(self) -> np.ndarray:
        """Where the beam is clamped, world frame, shape (3,) (a child of the world)."""
        self._body_ids()
        return self.model.body_pos[self._clamp].copy()

    def view(self, data=None):
        """The camera "view" frame: (R, t), columns of R its axes in the world."""
        d = self.data if data is None else data
        cam = d.cam("view")
        return cam.xmat.reshape(3, 3).copy(), cam.xpos.copy()

    def features(self, data=None) -> np.ndarray:
        R, t = self.view(data)
        return curvature_and_angle(self.backbone(data), R, t)
