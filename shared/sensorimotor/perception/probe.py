"""Ultrasound-case features: image location μ, normal force φ, probe orientation ω.

Frames: the probe's image plane is its x (lateral) – z plane, with depth along −z (into
the tissue); y is the elevation axis (the slice's thickness).  ``R`` arguments are
rotation matrices whose columns are a frame's axes in the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensorimotor.perception.shape import NoMeasurement

FEATURES = ("mu", "phi", "omega")
UNITS = ("px", "N", "rad")


@dataclass(frozen=True)
class UltrasoundImage:
    """Geometry of the B-mode image: lateral pixels, field of view and slice thickness."""

    width_px: int = 256
    pixel_m: float = 2e-4  # 0.2 mm per lateral pixel: a 51 mm wide image
    depth_m: float = 0.06
    slice_m: float = 0.006  # elevation thickness: the target must lie within ±3 mm

    @property
    def half_width_m(self) -> float:
        return 0.5 * self.width_px * self.pixel_m


def image_location(target, R, t, image: UltrasoundImage = UltrasoundImage()) -> float:
    """μ: the lateral pixel of ``target`` (world point, (3,)) in the probe's image.

    Parameters
    ----------
    target : array_like, shape (3,)
    R, t : the probe image frame (3, 3) and origin (3,) in the world.

    Raises
    ------
    NoMeasurement
        When the target lies outside the image: beside it, too deep, behind the probe or
        out of the slice.
    """
    c = (np.asarray(target, float) - np.asarray(t, float)) @ np.asarray(R, float)
    depth = -c[2]
    if not 0.0 <= depth <= image.depth_m:
        raise NoMeasurement(
            f"target out of view: depth {1e3 * depth:.1f} mm outside "
            f"[0, {1e3 * image.depth_m:.0f}] mm"
        )
    if abs(c[1]) > 0.5 * image.slice_m:
        raise NoMeasurement(f"target out of view: {1e3 * c[1]:.1f} mm out of the slice")
    if abs(c[0]) > image.half_width_m:
        raise NoMeasurement(f"target out of view: {1e3 * c[0]:.1f} mm beside the image")
    # μ = x / pixel + width / 2
    return float(c[0] / image.pixel_m + 0.5 * image.width_px)


def image_location_unchecked(target, R, t, image: UltrasoundImage = UltrasoundImage()) -> float:
    """μ without the field-of-view checks (for ground-truth derivatives)."""
    c = (np.asarray(target, float) - np.asarray(t, float)) @ np.asarray(R, float)
    return float(c[0] / image.pixel_m + 0.5 * image.width_px)


def normal_force(force, normal) -> float:
    """φ = −F·n: the push of the probe on a surface of outward normal n, from the force F
    the surface exerts on the probe (both (3,), world frame)."""
    n = np.asarray(normal, float)
    return float(-(np.asarray(force, float) @ n) / np.linalg.norm(n))


def probe_orientation(R, normal) -> float:
    """ω: the probe's tilt from the surface normal, in its image plane (rad).

    The inward normal −n in the probe frame is n_p = Rᵀ(−n); ω = atan2(n_p,x, −n_p,z),
    zero when the probe looks straight into the surface, positive when it leans so that
    the surface turns towards +x of the image.
    """
    n = np.asarray(normal, float)
    n_p = np.asarray(R, float).T @ (-n / np.linalg.norm(n))
    return float(np.arctan2(n_p[0], -n_p[2]))


def surface_normal(points) -> np.ndarray:
    """Outward (+z-ish) unit normal of a plane fitted to surface points (k, 3) by PCA.

    Raises
    ------
    NoMeasurement
        Fewer than 3 points, or points that do not span a plane.
    """
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 3:
        raise NoMeasurement(f"surface: need at least 3 points (k, 3), got {P.shape}")
    if not np.isfinite(P).all():
        raise NoMeasurement("surface: points contain NaN or Inf")
    C = P - P.mean(axis=0)
    _, s, Vt = np.linalg.svd(C, full_matrices=False)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        raise NoMeasurement("surface: points are collinear")
    n = Vt[-1]
    return n if n[2] >= 0 else -n


def body_frame(points, inlier_m: float = 1.5e-3, rise_m: float = 1.5e-3) -> np.ndarray:
    """The phantom's frame from its point cloud (k, 3): columns x, y, z of a rotation.

    z is the outward normal of the surface's plane (:func:`depth.fit_plane`, oriented
    towards the camera); the fiducial is every point more than ``rise_m`` above that
    plane, a bar and a block on one line: x is that line's direction in the plane (its
    principal axis), signed from the fiducial's centroid towards the middle of its
    extent (the block's side: the bar holds most of the points); y = z × x.

    Raises
    ------
    NoMeasurement
        Too few surface or fiducial points, or a fiducial with no extent.
    """
    from sensorimotor.perception.depth import fit_plane

    P = np.asarray(points, dtype=float)
    n = fit_plane(P, inlier_m=inlier_m)
    h = P @ n
    h = h - np.median(h)  # heights above the surface (most points are on it)
    F = P[h > rise_m]
    if F.shape[0] < 20:
        raise NoMeasurement(f"fiducial: {F.shape[0]} points above the surface, need 20")
    Q = F - np.outer(F @ n, n)  # onto the plane
    Q = Q - Q.mean(axis=0)
    _, s, Vt = np.linalg.svd(Q, full_matrices=False)
    if s[0] <= 1e-9:
        raise NoMeasurement("fiducial: no extent")
    a = Vt[0] - (Vt[0] @ n) * n
    a /= np.linalg.norm(a)
    t = Q @ a
    if 0.5 * (t.min() + t.max()) < 0.0:  # the middle of the extent lies on the block's side
        a = -a
    return np.column_stack([a, np.cross(n, a), n])


def relative_orientation(R_probe, R_body, R_ref) -> np.ndarray:
    """ω = rotvec(R_bodyᵀ R_probe R_refᵀ), shape (3,): the probe's orientation in the
    body's frame, from ``R_ref``, the same at the scene's home (so ω ≈ 0 there and, for
    a body aligned with the world, ω ≈ the probe's rotation vector from home)."""
    from sensorimotor.maths import rotvec

    M = np.asarray(R_body, float).T @ np.asarray(R_probe, float) @ np.asarray(R_ref, float).T
    return np.asarray(rotvec(M), dtype=float)
