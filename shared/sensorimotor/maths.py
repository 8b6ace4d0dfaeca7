"""Small maths shared by the layers: the direction-keeping saturation and rotations.

Pure functions of arrays; the rotations use MuJoCo's own conversions, so that every
layer agrees with the simulator to the last bit.
"""

from __future__ import annotations

import numpy as np

from sensorimotor import _validate as check
from sensorimotor._lazy import mujoco


def sat(v, limit: float | None) -> np.ndarray:
    """Scale ``v`` down so that ``max|vᵢ| <= limit``, keeping its direction.

    Parameters
    ----------
    v : array_like, shape (k,)
    limit : float or None
        Bound on the largest component; ``None`` returns ``v`` unchanged.

    Returns
    -------
    ndarray, shape (k,)
    """
    v = check.vector("v", v)
    if limit is None:
        return v
    limit = check.scalar("limit", limit, strict=True)
    peak = np.abs(v).max(initial=0.0)
    # Scale the whole vector, not each component, so the direction is kept.
    return v * (limit / peak) if peak > limit else v


def rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis · angle) of a rotation matrix, shape (3,)."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).ravel())
    v = np.empty(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def rotmat(v) -> np.ndarray:
    """The rotation matrix of a rotation vector, shape (3, 3)."""
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    q = np.array([1.0, 0.0, 0.0, 0.0])
    if angle > 0:
        mujoco.mju_axisAngle2Quat(q, v / angle, angle)
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def quat2mat(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z), shape (3, 3)."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def propagated_sd(f, p, cov, rel_step: float = 1e-4) -> dict[str, float]:
    """First-order standard deviations of the named outputs of ``f`` (a map of name to
    value) at parameters ``p`` (k,) with covariance ``cov`` (k, k)::

        sd_q = √(g_qᵀ Σ g_q),    g_q = ∂f_q/∂p   (central differences)

    Each parameter steps by ``rel_step`` of its own standard deviation (or of its size,
    when its variance is zero), so the differences stay where f is smooth.  An output
    that is missing or not finite on either side of a step gets no entry.
    """
    p = np.asarray(p, dtype=float)
    cov = np.asarray(cov, dtype=float)
    base = f(p)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    G = {q: np.zeros(p.size) for q in base}
    for j in range(p.size):
        h = rel_step * (sd[j] if sd[j] > 0 else max(abs(p[j]), 1.0))
        e = np.zeros(p.size)
        e[j] = h
        hi, lo = f(p + e), f(p - e)
        for q in list(G):
            a, b = hi.get(q), lo.get(q)
            if a is None or b is None or not np.isfinite(a - b):
                del G[q]
            else:
                G[q][j] = (a - b) / (2.0 * h)
    return {q: float(np.sqrt(max(g @ cov @ g, 0.0))) for q, g in G.items()}
