"""The sensor kinds: what each provides for a scene's measurement to work from.

=============  ===========  ====================================================
kind           modality     provides (what a scene's ``measure`` works from)
=============  ===========  ====================================================
camera         (scene's)    a MuJoCo depth render → segmented point cloud, frame
tracker        (scene's)    markers from geometry (+ marker noise), frame
force          force        the wrist F/T reading (+ a constant bias)
ultrasound     ultrasound   the probe's image (speckle noise)
=============  ===========  ====================================================

The table of which kinds each scene has, and what they measure there, is the scenes':
see ``sensors`` in each :mod:`sensorimotor.scenes` module.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sensorimotor.perception import depth as depthcam
from sensorimotor.sensors.base import Sensor, SensorSpec, _Extrinsics


# -------------------------------------------------------------------- camera
class Camera(_Extrinsics, Sensor):
    """A depth camera: MuJoCo's renderer (headless EGL/OSMesa), deprojection and
    segmentation (the object's geom group is the mask, as a colour key or a segmenter
    would give).  The scene's measurement turns :meth:`cloud` and :meth:`frame` into
    features.

    Options: ``width``, ``height`` (pixels), ``pos``, ``quat`` (its pose), and the scene's
    own (the beam's ``output``, ``samples``).
    """

    kind = "camera"
    own_options = ("width", "height", "pos", "quat")
    #: geom group of the segmented object (see the MJCF files)
    group = 1

    def __init__(
        self,
        scene: str,
        spec: SensorSpec,
        width: int = 320,
        height: int = 240,
        pos=None,
        quat=None,
        **options,
    ):
        if not (8 <= width <= 4096 and 8 <= height <= 4096):
            raise ValueError(f"camera.width, height: expected 8..4096 pixels, got {width}×{height}")
        super().__init__(scene, spec, **options)
        if self.setup.pipeline_sigma is not None:
            # the pipeline's error, measured at 320 pixels wide, shrinks with the width
            self.pipeline_sigma = np.array(self.setup.pipeline_sigma) * (320.0 / width)
        self._init_extrinsics(pos, quat)
        m = self.mirror.scene.model
        # Software rendering: no multisampling and no shadow map (a 4096² shadow pass
        # costs more than the frame), the same depth.
        m.vis.quality.offsamples = 0
        m.vis.quality.shadowsize = 0
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
        m.vis.global_.offheight = max(m.vis.global_.offheight, height)
        self.intrinsics = depthcam.Intrinsics(width, height, float(m.cam_fovy[self._cam]))
        self._rays = self.intrinsics.rays()
        self.renderer = mujoco.Renderer(m, height, width)
        self.renderer.enable_depth_rendering()
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
        ):
            self.renderer.scene.flags[flag] = 0
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        self._opt.geomgroup[self.group] = 1
        # and no sites: they are drawn (as spheres) by default, and the ultrasound's
        # force/torque site at the flange stood 11 cm above the phantom in its cloud
        self._opt.sitegroup[:] = 0
        self._far = 0.99 * m.vis.map.zfar * m.stat.extent

    def render(self) -> np.ndarray:
        """The depth image (h, w) in metres along the optical axis."""
        self.renderer.update_scene(self.mirror.scene.data, camera=self._cam, scene_option=self._opt)
        return self.renderer.render()

    def cloud(self) -> np.ndarray:
        """The segmented point cloud in the camera frame, shape (k, 3)."""
        depth = self.render()
        return depthcam.deproject(depth, depth < self._far, self._rays)

    def close(self) -> None:
        if getattr(self, "renderer", None) is not None:
            self.renderer.close()
            self.renderer = None


# -------------------------------------------------------------------- tracker
class Tracker(_Extrinsics, Sensor):
    """The camera's modality by another pipeline: markers from geometry, each with
    isotropic noise ``marker_noise`` (m), seen in the tracker's frame (the nominal "view"
    by default).  The scene's measurement says which markers and what fit.

    Options: ``marker_noise``, ``pos``, ``quat``, and the scene's own (the planar arm's
    ``points``).
    """

    kind = "tracker"
    own_options = ("marker_noise", "pos", "quat")

    def __init__(
        self,
        scene: str,
        spec: SensorSpec,
        marker_noise: float = 0.0,
        pos=None,
        quat=None,
        **options,
    ):
        if not (np.isfinite(marker_noise) and marker_noise >= 0):
            raise ValueError(f"tracker.marker_noise: expected metres >= 0, got {marker_noise!r}")
        self.marker_noise = float(marker_noise)
        super().__init__(scene, spec, **options)
        self._init_extrinsics(pos, quat)

    def markers(self, P: np.ndarray) -> np.ndarray:
        """Marker positions ``P`` (k, 3) as the tracker sees them: with its marker noise."""
        if self.marker_noise:
            P = P + self.marker_noise * self.rng.standard_normal(P.shape)
        return P


# ---------------------------------------------------------------------- force
class Force(Sensor):
    """A wrist force/torque sensor, with a constant ``bias`` (N) on its reading."""

    kind = "force"
    own_options = ("bias",)

    def __init__(self, scene: str, spec: SensorSpec, bias: float = 0.0, **options):
        if not np.isfinite(bias):
            raise ValueError(f"force.bias: expected a finite number of newtons, got {bias!r}")
        self.bias = float(bias)
        super().__init__(scene, spec, **options)

    def measure(self) -> np.ndarray:
        return super().measure() + self.bias


# ----------------------------------------------------------------- ultrasound
class Ultrasound(Sensor):
    """An ultrasound probe's B-mode image: the scene's measurement locates what it sees;
    its noise is speckle-like (the scene's setup says so)."""

    kind = "ultrasound"
