"""The motor action: minimise J = ‖Â u + λ sat(y − y*)‖² over u.

With e = sat(y − y*) and the estimate Â (m × n), the paper's three cases are

    n > m:  u = −λ Âᵀ(ÂÂᵀ)⁻¹ e      right pseudo-inverse, minimum-norm exact solution
    m > n:  u = −λ (ÂᵀÂ)⁻¹Âᵀ e      normal equation, least-squares solution
    n = m:  u = −λ Â⁻¹ e

and damped least squares (damping μ > 0) replaces ÂÂᵀ by ÂÂᵀ + μ²I, ÂᵀÂ by ÂᵀÂ + μ²I.
Applied on the position interface x_{t+1} = x_t + u_t.
"""

from __future__ import annotations

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.maths import sat

#: Smallest singular value, relative to the largest, below which Â counts as singular.
SINGULAR_RCOND = 1e-10


def motor_action(A, y, y_star, gain: float, limit: float | None = None, damping: float = 0.0):
    """The motor command u = −λ Â⁺ sat(y − y*).

    Parameters
    ----------
    A : array_like, shape (m, n)
        Estimated sensorimotor Jacobian Â.
    y, y_star : array_like, shape (m,)
        Current features and their target y*.
    gain : float
        λ ≥ 0.
    limit : float or None
        Saturation bound of the feature error (see :func:`sat`).
    damping : float
        μ ≥ 0 for damped least squares; 0 gives the exact pseudo-inverse.

    Returns
    -------
    u : ndarray, shape (n,)

    Raises
    ------
    ValueError
        For wrong shapes, non-finite values, a negative gain or damping, or, with
        ``damping == 0``, a rank-deficient Â (``"A: matrix is singular ..."``).
    """
    A = check.matrix("A", A, (None, None))
    m, n = A.shape
    y = check.vector("y", y, m)
    y_star = check.vector("y_star", y_star, m)
    gain = check.scalar("gain", gain)
    damping = check.scalar("damping", damping)
    e = sat(y - y_star, limit)

    if damping > 0.0:
        # Damped least squares through the SVD Â = U diag(s) Vᵀ: both damped forms,
        # Âᵀ(ÂÂᵀ + μ²I)⁻¹ and (ÂᵀÂ + μ²I)⁻¹Âᵀ, equal V diag(s / (s² + μ²)) Uᵀ, and the
        # SVD stays well-conditioned where forming ÂÂᵀ would not.
        try:
            U, s, Vt = np.linalg.svd(A, full_matrices=False)
        except np.linalg.LinAlgError as exc:
            raise ValueError("A: the SVD did not converge") from exc
        with np.errstate(over="ignore", invalid="ignore"):
            u = -gain * (Vt.T @ ((s / (s * s + damping * damping)) * (U.T @ e)))
        if not np.isfinite(u).all():
            raise ValueError("A: entries too large for a finite motor action")
        return u

    s = np.linalg.svd(A, compute_uv=False)
    if s[0] == 0.0 or s[-1] <= SINGULAR_RCOND * s[0]:
        with np.errstate(over="ignore"):
            cond = np.inf if s[-1] == 0.0 else s[0] / s[-1]
        raise ValueError(f"A: matrix is singular (condition number {cond:.3g}); pass damping > 0")
    if n > m:
        # u = −λ Âᵀ (ÂÂᵀ)⁻¹ e
        u = -gain * (A.T @ np.linalg.solve(A @ A.T, e))
    elif m > n:
        # u = −λ (ÂᵀÂ)⁻¹ Âᵀ e
        u = -gain * np.linalg.solve(A.T @ A, A.T @ e)
    else:
        # u = −λ Â⁻¹ e
        u = -gain * np.linalg.solve(A, e)
    if not np.isfinite(u).all():
        raise ValueError("A: entries too large for a finite motor action")
    return u
