"""A small third scene: a 2-link planar arm seen by a fixed camera that tracks points.

Both case studies are n > m.  This one exercises the paper's other two laws: with the tip
tracked, m = n = 2 (the square case, u = −λ Â⁻¹ e); with the tip and the elbow,
m = 4 > n = 2 (the normal equation, u = −λ (ÂᵀÂ)⁻¹Âᵀ e).  The second is a tracker option,
``points=2``.  x = (q1, q2), the joint angles; y = pixel coordinates (u, v) of each
tracked point in the camera "view", by a pinhole model:

    p_c = Rᵀ (p − t),    u = c_u + f p_c,x / (−p_c,z),    v = c_v − f p_c,y / (−p_c,z)

(MuJoCo's cameras look along their −z, with y up; image v grows downwards).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np

from sensorimotor.scenes.base import EstimatorPriors, FeatureSet, Scene, SensorSetup

#: The image the pixel coordinates live in: width, height.
IMAGE = (640, 480)
#: The tracked points, in feature order: the tip, then the elbow.
POINTS = ("tip", "elbow")


def _names(k: int) -> tuple[str, ...]:
    return tuple(f"{c}{i}" for i in range(1, k + 1) for c in "uv")


# Truth at home ≈ [[-118, -82], [-74, -4]] (the tip); the elbow adds [[-41, 0], [-90, 0]].
# The targets are the points' pixels at q = (0.65, 0.9): reachable, so with both points
# (m > n) the normal equation's residual η can reach 0.
TIP = FeatureSet(
    names=_names(1),
    units=("px",) * 2,
    scale=(20.0,) * 2,
    A0=((-100.0, -50.0), (-50.0, 0.0)),
    target=(340.72, 172.66),
)
TIP_AND_ELBOW = FeatureSet(
    names=_names(2),
    units=("px",) * 4,
    scale=(20.0,) * 4,
    A0=((-100.0, -50.0), (-50.0, 0.0), (-50.0, 0.0), (-80.0, 0.0)),
    target=(340.72, 172.66, 341.64, 232.65),
)

PRIORS = EstimatorPriors(
    P0=(100.0, 100.0),
    Q=(0.1, 0.1),
    min_step=5e-3,
    box=((-0.5, 0.4), (1.1, 2.0)),
)


def _in_camera(points, R, t, fovy: float) -> tuple[np.ndarray, float]:
    """The points in the camera's frame, a row each (p_c = Rᵀ (p − t)), and the focal
    length f in pixels of a vertical field of view ``fovy`` (degrees) over the image."""
    f = 0.5 * IMAGE[1] / np.tan(0.5 * np.radians(fovy))
    return (np.atleast_2d(points) - t) @ R, f


def project(points: np.ndarray, R: np.ndarray, t: np.ndarray, fovy: float) -> np.ndarray:
    """Pixel coordinates (u1, v1, u2, v2, ...) of world ``points`` (k, 3) seen by a
    pinhole camera at (R, t) (columns of R: its axes in the world) with vertical field of
    view ``fovy`` (degrees), in an image of :data:`IMAGE` pixels."""
    w, h = IMAGE
    P, f = _in_camera(points, R, t, fovy)
    s = f / -P[:, 2]  # f / depth
    uv = np.empty((P.shape[0], 2))
    uv[:, 0] = 0.5 * w + s * P[:, 0]
    uv[:, 1] = 0.5 * h - s * P[:, 1]
    return uv.ravel()


def project_jacobian(points: np.ndarray, R: np.ndarray, t: np.ndarray, fovy: float):
    """∂(u, v)/∂p of :func:`project` for each world point, shape (k, 2, 3).

    With p_c = Rᵀ(p − t), depth d = −z_c and s = f/d:  u = w/2 + s·x_c, v = h/2 − s·y_c,
    so ∂u/∂p_c = s·(1, 0, x_c/d) and ∂v/∂p_c = −s·(0, 1, y_c/d) (∂(1/d)/∂z_c = 1/d²),
    and ∂p_c/∂p = Rᵀ."""
    P, f = _in_camera(points, R, t, fovy)
    d = -P[:, 2]
    s = f / d
    D = np.zeros((P.shape[0], 2, 3))
    D[:, 0, 0] = s
    D[:, 0, 2] = s * P[:, 0] / d
    D[:, 1, 1] = -s
    D[:, 1, 2] = -s * P[:, 1] / d
    return D @ R.T


def tracker_setup(points: int = 1) -> SensorSetup:
    """The camera's point tracker: the tip (``points=1``, m = 2) or the tip and the elbow
    (``points=2``, m = 4), each with the tracker's marker noise, projected through its
    actual frame."""
    if points not in (1, 2):
        raise ValueError(
            f"tracker.points: expected 1 (the tip) or 2 (and the elbow), got {points!r}"
        )
    sites = POINTS[:points]

    def measure(tr) -> np.ndarray:
        d = tr.scene.data
        P = tr.markers(np.array([d.site(s).xpos for s in sites]))
        R, t = tr.frame()
        return project(P, R, t, tr.scene.model.cam_fovy[tr.camera_id])

    return SensorSetup("points", _names(points), ("px",) * (2 * points), (0.5,), measure)


class PlanarScene(Scene):
    """A 2-link planar arm (n = 2) whose tip, and optionally elbow, a camera tracks."""

    name = "planar"
    xml = "planar.xml"
    task_names = ("q1", "q2")
    arm_joints = ("q1", "q2")
    max_step = (0.05, 0.05)
    workspace = ((-0.8, -0.8), (0.8, 0.8))
    fd_step = (1e-4, 1e-4)
    PARAMS: ClassVar[dict[str, float]] = {}
    feature_sets = (TIP, TIP_AND_ELBOW)
    priors = PRIORS
    sensors: ClassVar[dict[str, Callable[..., SensorSetup]]] = {"tracker": tracker_setup}
    services = ("tracker",)
    #: Home: the elbow bent, well away from the straight-arm singularity.
    home = (0.3, 1.2)

    def _apply_params(self) -> None:
        pass  # no parameters

    def _home_task(self) -> np.ndarray:
        return np.array(self.home)

    def task(self, data=None) -> np.ndarray:
        d = self.data if data is None else data
        return d.qpos[self._qadr].copy()

    def features(self, data=None, points: int = 1) -> np.ndarray:
        """Pixel coordinates of the tracked points from the true geometry and the model's
        camera, shape (2·points,)."""
        d = self.data if data is None else data
        cam = d.cam("view")
        P = np.array([d.site(s).xpos for s in POINTS[:points]])
        fovy = self.model.cam_fovy[self.model.camera("view").id]
        return project(P, cam.xmat.reshape(3, 3), cam.xpos, fovy)
