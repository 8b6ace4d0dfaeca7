"""The planar scene's sensorimotor map, from its MJCF kinematics alone.

The laws and the estimators are claims about a map y(x); on the planar scene that map is
the camera's pinhole projection of points on the arm, exactly as its tracker measures
them (:func:`sensorimotor.scenes.planar.project`), without the joint servos' dynamics.
Evaluating it through ``mj_kinematics`` costs microseconds, so thousands of steps and
20 seeds are cheap, and its Jacobian is exact (the projection's, times MuJoCo's ``mj_jac``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sensorimotor.scenes import make_scene
from sensorimotor.scenes.planar import IMAGE, project, project_jacobian


class PlanarMap:
    """y(q): pixels of ``points`` points on the planar arm, spread along the links.

    ``points = 1`` is the tip (the tracker's m = n = 2); ``points = 2`` the tip and the
    elbow (its ``points=2``, m = 4); more add points at fractions of the links, for
    m = 2·points > n = 2.  ``rotate`` (rad) turns the image about its centre: the camera
    rolled about its optical axis (an unmodelled change of the map).
    """

    def __init__(self, points: int = 1):
        self.scene = make_scene("planar")
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.n = 2
        self.m = 2 * points
        # (body, offset along its link's x axis): tip, elbow, then midpoints, quarters...
        chain = [("link2", 0.4), ("link1", 0.5)]
        extra = [("link2", 0.2), ("link1", 0.25), ("link2", 0.1), ("link1", 0.125)]
        extra += [("link2", 0.3), ("link1", 0.375), ("link2", 0.05), ("link1", 0.45)]
        self.points = (chain + extra)[:points]
        if len(self.points) != points:
            raise ValueError(f"points: expected 1..{len(chain + extra)}, got {points}")
        self._body = [self.model.body(b).id for b, _ in self.points]
        # (each offset is along its link's x axis: R·(o, 0, 0) = o · R's first column)
        self._offset = np.array([[o] for _, o in self.points])
        cam = self.model.camera("view").id
        self.fovy = float(self.model.cam_fovy[cam])
        # the camera is fixed in the world: its frame once, from the scene's own data
        self._R = self.scene.data.cam_xmat[cam].reshape(3, 3).copy()
        self._t = self.scene.data.cam_xpos[cam].copy()
        self.lower, self.upper = self.scene.workspace_bounds()
        self.home = self.scene.x_target.copy()
        self.rotate = 0.0
        self._jacp = np.zeros((3, self.model.nv))

    def _points(self, q, com: bool = False) -> np.ndarray:
        """The tracked points in the world at ``q``, a row each (``com``: and the
        centres of mass ``mj_jac`` needs)."""
        d = self.data
        d.qpos[:2] = q
        mujoco.mj_kinematics(self.model, d)
        if com:
            mujoco.mj_comPos(self.model, d)
        # xmat rows are row-major 3×3: entries 0, 3, 6 are the first column
        return d.xpos[self._body] + d.xmat[self._body][:, 0::3] * self._offset

    def _roll(self) -> np.ndarray | None:
        """M of the image rolled about its centre c (uv' = (uv − c)·M + c), or None."""
        if not self.rotate:
            return None
        c, s = np.cos(self.rotate), np.sin(self.rotate)
        return np.array([[c, s], [-s, c]])

    def features(self, q) -> np.ndarray:
        uv = project(self._points(q), self._R, self._t, self.fovy)
        M = self._roll()
        if M is not None:
            centre = (0.5 * IMAGE[0], 0.5 * IMAGE[1])
            uv = ((uv.reshape(-1, 2) - centre) @ M + centre).ravel()
        return uv

    def jacobian(self, q) -> np.ndarray:
        """∂y/∂q, exactly: for each point p (on body b), ∂(u, v)/∂p of the projection
        (:func:`~sensorimotor.scenes.planar.project_jacobian`) times ∂p/∂q (MuJoCo's
        ``mj_jac`` at p), turned with the image when it is rolled.  (Central differences
        of :meth:`features` agree to ~1e-8 and cost 2n evaluations of the map.)"""
        m, d = self.model, self.data
        P = self._points(q, com=True)
        D = project_jacobian(P, self._R, self._t, self.fovy)
        A = np.empty((self.m, self.n))
        for i, b in enumerate(self._body):
            mujoco.mj_jac(m, d, self._jacp, None, P[i], b)
            A[2 * i : 2 * i + 2] = D[i] @ self._jacp[:, : self.n]
        M = self._roll()
        if M is not None:  # ∂uv'/∂q = Mᵀ ∂uv/∂q, a point at a time
            A = (M.T @ A.reshape(-1, 2, self.n)).reshape(self.m, self.n)
        return A


def crude(A) -> np.ndarray:
    """The experiments' crude A0: the true Jacobian ``A`` turned by 0.6 rad (34°) and
    scaled by 0.6, as the benchmarks' (a guess wrong in both direction and size)."""
    c, s = np.cos(0.6), np.sin(0.6)
    return 0.6 * np.array([[c, -s], [s, c]]) @ A


def random_walk(rng, x, lower, upper, step: float, steps: int):
    """Yields (u, x): motions of norm ``step`` in random directions, clipped to the box
    (u is the motion after clipping)."""
    for _ in range(steps):
        d = rng.standard_normal(x.size)
        x_new = np.clip(x + step * d / np.linalg.norm(d), lower, upper)
        u, x = x_new - x, x_new
        yield u, x
