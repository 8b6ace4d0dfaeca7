"""The motor action: minimise J = ‖Â u + λ sat(y − y*)‖² over u.

With e = sat(y − y*) and the estimate Â (m × n), the paper's three cases are

    n > m:  u = −λ Âᵀ(ÂÂᵀ)⁻¹ e      right pseudo-inverse, minimum-norm exact solution
    m > n:  u = −λ (ÂᵀÂ)⁻¹Âᵀ e      normal equation, least-squares solution
    n = m:  u = −λ Â⁻¹ e

and damped least squares (damping μ > 0) replaces ÂÂᵀ by ÂÂᵀ + μ²I, ÂᵀÂ by ÂᵀÂ + μ²I.
Applied on the position interface x_{t+1} = x_t + u_t.

Near a singular Â the inverse is huge along the weak direction: at cond(Â) = 1e9 the
exact law asks for u ≈ 1e8 times the error.  :func:`action` therefore says how
conditioned Â is (``near_singular`` beyond ``NEAR_SINGULAR``) and, given a ``bound``
per coordinate, scales u down to it, keeping its direction (clipping each coordinate
alone, as a position interface does, would turn it).

**At a workspace bound.**  Where the robot stands at a bound of its box and u pushes
beyond it, the interface clips u_j to 0, and what is left of u is not the law's answer
for the coordinates that can move: on the redundant beam it can raise the error (the
minimum-norm u uses p_y for θ; with p_y clipped, its p_z and pitch parts alone took the
error from 0.26 to 1.9).  :func:`action_in_box` solves the law again with those
coordinates held, minimising ‖Â u + λ e‖ subject to u_j = 0 for every held j,

    u_F = −λ Â_F⁺ e,   u_H = 0,

Â_F the columns of the free coordinates (by the case that Â_F's shape gives: fewer free
coordinates than features makes it the normal equation), until no free coordinate is
pushed beyond its bound (the "saturation in the null space" of Flacco, De Luca and
Khatib, 2012, here with the bound a hard stop rather than a velocity limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.maths import sat

#: Smallest singular value, relative to the largest, below which Â counts as singular.
SINGULAR_RCOND = 1e-10
#: Condition number s_max/s_min beyond which Â counts as near-singular.
NEAR_SINGULAR = 1e6


@dataclass(frozen=True)
class Action:
    """A motor action and what was found computing it.

    Attributes
    ----------
    u : ndarray, shape (n,)
    condition : float
        s_max / s_min of Â over its min(m, n) singular values (inf when rank-deficient).
    near_singular : bool
        ``condition > NEAR_SINGULAR``.
    bounded : bool
        Whether u was scaled down to the ``bound``.
    """

    u: np.ndarray
    condition: float
    near_singular: bool
    bounded: bool


def action(
    A, y, y_star, gain: float, limit: float | None = None, damping: float = 0.0, bound=None
) -> Action:
    """:func:`motor_action`, with Â's conditioning, and u scaled (direction kept) so that
    |u_j| ≤ bound_j when a ``bound`` (a number, or one per coordinate, > 0) is given."""
    A = check.matrix("A", A, (None, None))
    u = motor_action(A, y, y_star, gain, limit, damping)
    s = np.linalg.svd(A, compute_uv=False)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    bounded = False
    if bound is not None:
        b = np.broadcast_to(np.asarray(bound, dtype=float), u.shape)
        if not (np.isfinite(b).all() and (b > 0).all()):
            raise ValueError(f"bound: expected numbers > 0, one or {u.size}")
        over = float(np.max(np.abs(u) / b))
        if over > 1.0:
            u, bounded = u / over, True
    return Action(u, condition, condition > NEAR_SINGULAR, bounded)


def pushed_beyond(x, u, lo, hi) -> np.ndarray:
    """Per coordinate: +1 at its upper bound with u pushing beyond it, −1 at its lower
    with u pushing below, else 0."""
    return np.where((x >= hi) & (u > 0), 1, 0) - np.where((x <= lo) & (u < 0), 1, 0)


def action_in_box(
    A, y, y_star, gain: float, x, lo, hi, limit=None, damping: float = 0.0, bound=None
) -> tuple[Action, np.ndarray]:
    """:func:`action` with the coordinates that stand at a bound of the box [lo, hi] and
    that u would push beyond it held (module notes): each time one is found, the law is
    solved again without it.  Returns the action and the held coordinates (bool, (n,)).

    When the free coordinates alone cannot solve the law (Â_F singular), or none is left
    free, the last action found is returned, pushing beyond its bound where it does (the
    interface then clips it, as it would have).  ValueError as :func:`action` for Â."""
    A = check.matrix("A", A, (None, None))
    n = A.shape[1]
    x, lo, hi = (check.vector(k, v, n) for k, v in (("x", x), ("lo", lo), ("hi", hi)))
    act = action(A, y, y_star, gain, limit, damping, bound)
    held = np.zeros(n, dtype=bool)
    b = None if bound is None else np.broadcast_to(np.asarray(bound, dtype=float), (n,))
    while True:
        push = (pushed_beyond(x, act.u, lo, hi) != 0) & ~held
        if not push.any() or (held | push).all():
            return act, held
        free = ~(held | push)
        try:
            bf = None if b is None else b[free]
            sub = action(A[:, free], y, y_star, gain, limit, damping, bf)
        except ValueError:
            return act, held
        held = ~free
        u = np.zeros(n)
        u[free] = sub.u
        act = Action(u, sub.condition, sub.near_singular, sub.bounded)


def motor_action(A, y, y_star, gain: float, limit: float | None = None, damping: float = 0.0):
    """The motor command u = −λ Â⁺ sat(y − y*) (see :func:`action` for its conditioning
    and a bound).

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
