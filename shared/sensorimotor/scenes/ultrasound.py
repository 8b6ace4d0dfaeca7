"""Case 2: an ultrasound probe on soft tissue, with a force/torque sensor and a camera.

Everything the other layers know of this scene is stated here: the MJCF
(``ultrasound.xml`` beside this file), the probe's task coordinates and the position
interface, the features (the inclusion's image location μ, the normal force φ, the
probe's tilt ω), the estimators' priors, the structure of the parametric model, the
sensors the scene has and what each measures in it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np

from sensorimotor._lazy import mujoco
from sensorimotor.estimation.parametric import AffineRegressor
from sensorimotor.maths import rotvec
from sensorimotor.perception import depth as depthcam
from sensorimotor.perception import probe as probe_features
from sensorimotor.scenes.base import EstimatorPriors, FeatureSet, Scene, SensorSetup

# Truth at home ≈ [[-4600, 0, 0, 0, 180, 0], [0, 0, -3500, 0, 0, 0], [0, 0, 0, 0, 0.87, 0]].
FEATURES = FeatureSet(
    names=probe_features.FEATURES,
    units=probe_features.UNITS,
    scale=(10.0, 2.0, 0.05),
    A0=(
        (-2000.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, -1500.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.4, 0.0),
    ),
    target=(168.0, 12.0, -0.05),
)

#: The probe's 3-D orientation in the phantom's frame (the camera's
#: ``output="orientation"``): m = 5.  At home ω ≈ 0 and ∂ω/∂r ≈ I (the phantom is
#: aligned with the world).
ORIENTATION_NAMES = ("omega_x", "omega_y", "omega_z")
ORIENTATION = FeatureSet(
    names=("mu", "phi", *ORIENTATION_NAMES),
    units=("px", "N", "rad", "rad", "rad"),
    scale=(10.0, 2.0, 0.05, 0.05, 0.05),
    A0=(
        (-2000.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, -1500.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.5, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.5, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.5),
    ),
    target=(168.0, 12.0, 0.0, -0.05, 0.03),
)

PRIORS = EstimatorPriors(
    P0=(1e6, 1e6, 1e6, 1e3, 1e3, 1e3),
    Q=(1e3, 1e3, 1e3, 1.0, 1.0, 1.0),
    min_step=5e-4,
    box=((0.45, -0.05, 0.085, -0.4, -0.4, -0.4), (0.55, 0.05, 0.112, 0.4, 0.4, 0.4)),
)


# ------------------------------------------------------------------ sensors
def camera_setup(output: str = "tilt") -> SensorSetup:
    """The depth camera: the tissue's surface plane, then the probe's tilt ω from it, the
    normal reaching the world through the camera's believed extrinsics; or, with
    ``output="orientation"``, the phantom's whole frame (its plane and its fiducial,
    :func:`~sensorimotor.perception.probe.body_frame`) and the probe's 3-D orientation
    in it, (ω_x, ω_y, ω_z)."""
    if output not in ("tilt", "orientation"):
        raise ValueError(f"camera.output: expected tilt or orientation, got {output!r}")
    if output == "orientation":

        def measure3(cam) -> np.ndarray:
            R_cal, _ = cam.frame(believed=True)
            R_body = R_cal @ probe_features.body_frame(cam.cloud())
            R_probe, _ = cam.scene.probe_frame()
            return probe_features.relative_orientation(R_probe, R_body, cam.scene.R_ref)

        return SensorSetup(
            "orientation", ORIENTATION_NAMES, ("rad",) * 3, (0.002, 0.002, 0.004), measure3
        )

    def measure(cam) -> np.ndarray:
        n_cam = depthcam.fit_plane(cam.cloud())
        R_cal, _ = cam.frame(believed=True)
        R_probe, _ = cam.scene.probe_frame()
        return np.array([probe_features.probe_orientation(R_probe, R_cal @ n_cam)])

    return SensorSetup("orientation", ("omega",), ("rad",), (0.002,), measure)


def tracker_setup() -> SensorSetup:
    """Probe and surface markers: ω directly from geometry."""

    def measure(tr) -> np.ndarray:
        sc = tr.scene
        R_probe, _ = sc.probe_frame()
        return np.array([probe_features.probe_orientation(R_probe, sc.surface_normal())])

    return SensorSetup("orientation", ("omega",), ("rad",), (0.004,), measure)


def force_setup() -> SensorSetup:
    """φ from the wrist force/torque sensor.  MuJoCo's force sensor gives the force on the
    probe's body from its parent, in the sensor site's frame; at rest that balances the
    tissue's push, so the push along the surface normal n is φ = −(R_ft f)·n."""

    def measure(ft) -> np.ndarray:
        sc = ft.scene
        f = ft.mirror.sensordata["ft_force"]
        R = sc.data.site("ft").xmat.reshape(3, 3)
        return np.array([-(R @ f) @ sc.surface_normal()])

    return SensorSetup("force", ("phi",), ("N",), (0.05,), measure)


def ultrasound_setup() -> SensorSetup:
    """μ: the inclusion's lateral pixel in the probe's B-mode image, with speckle-like
    (Rayleigh) noise; when the inclusion leaves the image it reports the loss."""

    def measure(us) -> np.ndarray:
        sc = us.scene
        R, t = sc.probe_frame()
        target = sc.data.geom("inclusion").xpos
        return np.array([probe_features.image_location(target, R, t, sc.image)])

    return SensorSetup("ultrasound", ("mu",), ("px",), (1.0,), measure, noise_model="speckle")


# -------------------------------------------------------------------- scene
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
    arm_joints = ("x", "y", "z", "yaw", "pitch", "roll")
    max_step = (0.005, 0.005, 0.002, 0.03, 0.03, 0.03)
    workspace = ((-0.05, -0.05, -0.012, -0.4, -0.4, -0.4), (0.05, 0.05, 0.015, 0.4, 0.4, 0.4))
    fd_step = (1e-4, 1e-4, 5e-5, 5e-4, 5e-4, 5e-4)
    PARAMS: ClassVar[dict[str, float]] = {"tissue_stiffness": 3000.0, "indentation": 0.003}
    image = probe_features.UltrasoundImage()
    feature_sets = (FEATURES, ORIENTATION)
    priors = PRIORS
    sensors: ClassVar[dict[str, Callable[..., SensorSetup]]] = {
        "camera": camera_setup,
        "tracker": tracker_setup,
        "force": force_setup,
        "ultrasound": ultrasound_setup,
    }
    services = ("camera", "force", "ultrasound")

    @classmethod
    def regressor(cls, fs: FeatureSet) -> AffineRegressor:
        """The ultrasound case, for x = (p_x, p_y, p_z, r_x, r_y, r_z), the probe's
        position and small rotation, all in the tissue's frame (z along the outward
        surface normal):

        - μ, the inclusion's image location: affine in the motions within the image plane
          (p_x, p_z, r_y).  The others (the elevation p_y, the tilt r_x, the turn r_z) move
          the slice, not the image: the inclusion leaves the ±3 mm slice long before
          its lateral location changes (at second order), so the structure has no such
          term, and a model built from scratch never learns one from speckle;
        - φ, the normal force: Hooke's law on the depth of the probe face's lowest edge.
          The face is flat, 2a × 2b (a along the image's lateral axis x): tilted by r_y
          (r_x) its edge goes a|r_y| (b|r_x|) deeper than its centre p_z, whichever way
          it tilts.  So φ = k (z_s − p_z + b|r_x| + a|r_y|) = π₀ + π₁ p_z + π₂|r_x| +
          π₃|r_y|, linear in π, and the model gives k, z_s, a and b.  (Without the
          tilt terms, the approach to the default target, which tilts the probe by
          −0.05 rad as it presses in, read k·a|r_y| ≈ 1.7 N as stiffness: 4950 N/m for
          a spring of 2818.)
        - ω, the probe's tilt from the surface normal in its image plane: affine in the
          rotation about the image plane's normal, r_y.  A tilt out of the plane (r_x)
          moves the slice, and a turn about the normal (r_z) leaves the tilt as it is,
          so neither is in the structure: learned from a probe, the camera's noise gave
          each a slope of ±0.2, and the law then turned r_x until the inclusion left
          the slice.
        """
        inputs = {"mu": [0, 2, 4], "phi": [2], "omega": [4]}
        # (ω in 3-D: each component affine in the rotation, the phantom's frame unknown)
        inputs.update({w: [3, 4, 5] for w in ORIENTATION_NAMES})
        folded = {"mu": [], "phi": [3, 4], "omega": []}
        folded.update({w: [] for w in ORIENTATION_NAMES})
        return AffineRegressor(
            6,
            [inputs[f] for f in fs.names],
            features=list(fs.names),
            folded=[folded[f] for f in fs.names],
        )

    @classmethod
    def physical(cls, params: dict[str, float], x) -> dict[str, float]:
        """What the structure's parameters stand for (``params`` in feature units):

        - ``stiffness`` (N/m): Hooke's φ = k (z_s − p_z) = π₀ + π₁ p_z gives k = −π₁, the
          tissue's normal stiffness as the probe feels it (the truth is −∂φ/∂p_z);
        - ``contact_height`` (m): z_s = π₀ / k, where the probe face meets the tissue at
          rest (φ = 0);
        - ``face_half_length``, ``face_half_width`` (m): a = π₃ / k and b = π₂ / k, the
          probe face's half-extents along and across the image (the edge that presses
          in as it tilts; 12 and 5 mm in the MJCF);
        - ``inclusion_offset`` (m): where the inclusion lies across the probe's image,
          from its axis, (μ̂(x) − w/2)·(m per pixel), with μ̂ the model's image location;
        - ``image_scale`` (px/m): −∂μ/∂p_x, the image's lateral scale as the probe moves
          (1/(m per pixel) when the image plane holds the x axis);
        - ``omega_offset`` (rad): the model's ω at the home orientation: the tissue
          surface's tilt, as the camera sees it through its calibration, relative to
          the probe's home orientation in its image plane;
        - with the 3-D orientation (the camera's ``output="orientation"``):
          ``body_rotation_{x,y,z}`` (rad), the rotation vector of the phantom's frame
          from the task frame as the camera sees it (the nearest rotation to the slope
          matrix ∂ω/∂r, which is R_bᵀ), and ``omega_offset_{x,y,z}``.
        """
        out: dict[str, float] = {}
        x = None if x is None else np.asarray(x, dtype=float)
        k = -params.get("phi.x2", np.nan)
        if np.isfinite(k):
            out["stiffness"] = float(k)
            if k > 0 and "phi.1" in params:
                out["contact_height"] = float(params["phi.1"] / k)
            for name, j in (("face_half_length", 4), ("face_half_width", 3)):
                if k > 0 and f"phi.|x{j}|" in params:
                    out[name] = float(params[f"phi.|x{j}|"] / k)
        if "mu.1" in params and x is not None:
            mu = params["mu.1"] + sum(params.get(f"mu.x{j}", 0.0) * x[j] for j in range(6))
            out["inclusion_offset"] = float((mu - 0.5 * cls.image.width_px) * cls.image.pixel_m)
        if "mu.x0" in params:
            out["image_scale"] = float(-params["mu.x0"])
        if "omega.1" in params:
            out["omega_offset"] = float(params["omega.1"])
        if all(f"{w}.x{j}" in params for w in ORIENTATION_NAMES for j in (3, 4, 5)):
            # ω ≈ ω₀ + M r with M ≈ R_bᵀ: the phantom's rotation R_b from the task frame,
            # as the camera sees it through its calibration (M's nearest rotation)
            M = np.array([[params[f"{w}.x{j}"] for j in (3, 4, 5)] for w in ORIENTATION_NAMES])
            if np.isfinite(M).all():
                U, _, Vt = np.linalg.svd(M)
                R = U @ Vt
                if np.linalg.det(R) > 0:
                    for a, v in zip("xyz", rotvec(R.T), strict=True):
                        out[f"body_rotation_{a}"] = float(v)  # rad, a rotation vector
            for a, w in zip("xyz", ORIENTATION_NAMES, strict=True):
                out[f"omega_offset_{a}"] = float(params[f"{w}.1"])
        return out

    def _apply_params(self) -> None:
        # Hooke's law: the surface's spring, N/m; damped critically for its mass, so it
        # settles in a few ms.  (At 4× critical its slow pole was 30 s⁻¹: one control
        # period after a step the force was still 18% viscous, and the sim's one-period
        # truth −∂φ/∂p_z read 3493 N/m for a 3000 N/m spring that settles at 2875.)
        j = self.model.joint("tissue")
        k = self.params["tissue_stiffness"]
        self.model.jnt_stiffness[j.id] = k
        mass = self.model.body_mass[self.model.body("surface").id]
        self.model.dof_damping[j.dofadr[0]] = 2.0 * np.sqrt(k * max(mass, 0.05))

    def _home_task(self) -> np.ndarray:
        d = self._kin
        mujoco.mj_resetData(self.model, d)
        mujoco.mj_kinematics(self.model, d)
        self._R_home = d.site("probe").xmat.reshape(3, 3).copy()
        # the probe's orientation in the phantom's frame at home: ω's zero
        self._R_ref = d.site("surface").xmat.reshape(3, 3).T @ self._R_home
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

    @property
    def R_ref(self) -> np.ndarray:
        """The probe's orientation in the phantom's frame at home (ω = 0 there)."""
        self._home_x  # noqa: B018  (computed with the home pose)
        return self._R_ref

    def orientation(self, data=None) -> np.ndarray:
        """(ω_x, ω_y, ω_z) from true geometry: the probe's orientation in the phantom's
        frame (the surface site's), from home."""
        d = self.data if data is None else data
        R_probe, _ = self.probe_frame(d)
        R_body = d.site("surface").xmat.reshape(3, 3)
        return probe_features.relative_orientation(R_probe, R_body, self.R_ref)

    def surface_normal(self, data=None) -> np.ndarray:
        """The tissue surface's outward normal, world frame, shape (3,)."""
        d = self.data if data is None else data
        return d.site("surface").xmat.reshape(3, 3)[:, 2]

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
