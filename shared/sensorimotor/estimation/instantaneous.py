"""Instantaneous estimators: each observation (u, δ) updates one global Â.

δ = y_{t+1} − y_t is the change of the features produced by the motion u.

**Scale-free defaults.**  Neither rule may depend on the units of x or y by default:

- ``min_step=None`` (the default) skips a motion smaller than ``RELATIVE_MIN_STEP`` of
  the RMS ū of the motions learned from so far (an exponential average of weight
  ``STEP_AVERAGE``); its motion is carried into the next observation, as an absolute
  ``min_step`` does.  After convergence the law's steps shrink geometrically, and noise
  divided by a tiny ‖u‖² would otherwise drive Â.
- Gradient descent's rate is relative to ū² (see :class:`GradientDescent`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.estimation.base import Estimator, Update, readonly


def _initial(name: str, A0, m: int, n: int) -> np.ndarray:
    """A0 as a fresh float matrix; None means the zero matrix."""
    return np.zeros((m, n)) if A0 is None else check.matrix(name, A0, (m, n)).copy()


#: With ``min_step=None``, the smallest ‖u‖ learned from, as a fraction of ū.
RELATIVE_MIN_STEP = 0.05
#: Weight of the newest learned motion in ū² (an exponential average).
STEP_AVERAGE = 0.1


def step_floor(min_step: float | None, mean_uu) -> float:
    """The smallest uᵀu an estimator learns from: ``min_step``², or, with ``min_step``
    None, (``RELATIVE_MIN_STEP`` ū)² for the mean squared motion ū² learned from."""
    if min_step is not None:
        return min_step * min_step
    return RELATIVE_MIN_STEP * RELATIVE_MIN_STEP * float(mean_uu)


class _Secant(Estimator):
    """Shared by the estimators that learn one global Â from secants (u, δ)."""

    def __init__(self, m: int, n: int, A0=None, min_step: float | None = None):
        super().__init__(m, n)
        self._A0 = _initial("A0", A0, self.m, self.n)
        self._A = self._A0.copy()
        self.min_step = None if min_step is None else check.scalar("min_step", min_step)
        # ū², the mean squared motion learned from (0 before the first).
        self._uu_mean = np.zeros(())

    @property
    def jacobian(self) -> np.ndarray:
        return readonly(self._A)

    def update(self, u, delta) -> Update:
        """One update from the motion u (n,) and the feature change δ (m,) it produced."""
        u = check.vector("u", u, self.n)
        delta = check.vector("delta", delta, self.m)
        r = self._all_rows
        return self._step(np.broadcast_to(u, (self.m, self.n)), delta, r, consume=None)

    def _update(self, u, y, r, x, noise) -> Update:
        U, delta = self._secant(u, y, r)
        return self._step(U, delta, r, consume=y)

    def _step(self, U, delta, r, consume) -> Update:
        # Squared norm of each row's motion uᵀu.
        uu = np.einsum("ij,ij->i", U, U)
        # Innovation δ − Â u, per row.
        e = delta - np.einsum("ij,ij->i", self._A[r], U)
        ok = uu > step_floor(self.min_step, self._uu_mean)
        with np.errstate(over="ignore", invalid="ignore"):
            step = self._gain_rows(np.where(ok, uu, 1.0))[:, None] * e[:, None] * U
            finite = np.isfinite(step).all() and np.isfinite(self._A[r] + step).all()
        if not finite:
            # A diverging rule (gradient descent with too high a rate) must not poison Â.
            self._counters.bump("rejected")
            if consume is not None:
                self._consume(r, consume, U, True)
            return Update("rejected", r, innovation=e)
        if ok.any():
            # ū² ← ū² + w (mean uᵀu of the rows learned − ū²); the first motion sets it
            w = STEP_AVERAGE if self._uu_mean > 0 else 1.0
            self._uu_mean = self._uu_mean + w * (float(uu[ok].mean()) - self._uu_mean)
        if ok.all():
            self._A[r] += step
            used = True
        else:
            # Too small a motion carries no information (and Broyden would divide by ~0):
            # keep those rows' samples and add the motion to the next observation.  No
            # motion at all carries nothing: what changed while the robot stood still was
            # not its doing (a beam settling), and the next secant starts from the newest y.
            self._counters.bump("skipped")
            self._A[r[ok]] += step[ok]
            used = ok | (uu == 0.0)
        if consume is not None:
            self._consume(r, consume, U, used)
        if used is True or ok.any():
            self._counters.bump("updates")
            return Update("updated", r, innovation=e)
        return Update("skipped", r, innovation=e)

    def _gain_rows(self, uu: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    _ARRAYS = (*Estimator._ARRAYS, "_A", "_uu_mean")
    _OPTIONAL_ARRAYS = Estimator._OPTIONAL_ARRAYS | {"_uu_mean"}


class Broyden(_Secant):
    """Broyden's rule (Hosoda & Asada 1994).

        Â ← Â + Γ (δ − Â u) uᵀ / (uᵀu),   0 < Γ ≤ 1

    A high Γ is responsive but noisy, a low Γ smooth but slow.  Motions with
    ‖u‖ ≤ ``min_step`` are skipped (and counted): their motion is carried into the next.

    Parameters
    ----------
    m, n : int
        Number of features and of controls.
    gain : float
        Γ in (0, 1].
    A0 : array_like, shape (m, n), optional
        Initial estimate (zeros by default).
    min_step : float, optional
        Smallest ‖u‖ that updates; by default ``RELATIVE_MIN_STEP`` of the RMS motion.
    """

    kind = "broyden"

    def __init__(self, m: int, n: int, gain: float = 0.3, A0=None, min_step: float | None = None):
        self.gain = check.scalar("gain", gain, strict=True)
        if self.gain > 1.0:
            raise ValueError(f"gain: expected 0 < gain <= 1, got {self.gain:g}")
        super().__init__(m, n, A0, min_step)

    def _gain_rows(self, uu):
        # Γ / (uᵀu)
        return self.gain / uu

    def _config(self) -> dict[str, Any]:
        return {
            "m": self.m,
            "n": self.n,
            "gain": self.gain,
            "A0": self._A0.tolist(),
            "min_step": self.min_step,
        }


class GradientDescent(_Secant):
    """Gradient descent on V = γ/2 ‖Â u − δ‖².

        ∂V/∂Â = γ (Â u − δ) uᵀ,   so   Â ← Â − γ (Â u − δ) uᵀ

    γ has units of 1/‖u‖², and the step converges only for 0 < γ ‖u‖² < 2, so a fixed γ
    is right for one problem's scale and diverges or crawls on another.  Here the rate is
    dimensionless and γ follows the scale of the motions::

        γ_t = rate / max(ū², uᵀu)

    with ū² the mean squared motion learned from (see the module's docstring): a motion
    of the typical size moves Â by ``rate`` of its innovation, smaller ones by less (the
    gradient's own weighting, ∝ uᵀu), and none beyond Broyden's normalised step, so that
    γ uᵀu ≤ rate < 2 always converges.

    Parameters
    ----------
    m, n : int
    rate : float
        In (0, 2).
    A0 : array_like, shape (m, n), optional
    min_step : float, optional
        Smallest ‖u‖ that updates; by default ``RELATIVE_MIN_STEP`` of the RMS motion.
    """

    kind = "gradient"

    def __init__(self, m: int, n: int, rate: float = 0.5, A0=None, min_step: float | None = None):
        self.rate = check.scalar("rate", rate, strict=True)
        if self.rate >= 2.0:
            raise ValueError(f"rate: expected 0 < rate < 2 (relative to ū²), got {self.rate:g}")
        super().__init__(m, n, A0, min_step)

    def _gain_rows(self, uu):
        # γ_t = rate / max(ū², uᵀu), the same rule for every row
        return self.rate / np.maximum(float(self._uu_mean), uu)

    def _config(self) -> dict[str, Any]:
        return {
            "m": self.m,
            "n": self.n,
            "rate": self.rate,
            "A0": self._A0.tolist(),
            "min_step": self.min_step,
        }
