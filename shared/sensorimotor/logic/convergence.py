"""The convergence judge: one part of the controller's policy
(:class:`~sensorimotor.logic.servo.Servo` asks it at each action of the law).

- **Relatively**: ‖e‖ ≤ ``fraction`` · ‖e₀‖, e₀ the error at the first action after the
  target was set (or after a tour: :meth:`Convergence.restart`).
- **Absolutely**: every |eᵢ| ≤ its tolerance, in the feature's units: ``tolerance`` as
  given, else ``NOISE_FLOOR`` × the feature's declared σ (a target set where the robot
  nearly stands is reached when the error is noise, not 5% of it).
- **Hysteresis**: once converged, it stays so until both tests are exceeded twice over,
  so that noise at the threshold does not flap the status.
- **No progress**: while converging, the actions in a row that did not bring ‖e‖ 1%
  below its best; reported once they reach ``stall_after`` (0: never).

    judge = Convergence(fraction=0.05, stall_after=40)
    judge.begin(e)                                # e₀, at the first action (any action)
    done = judge.judge(e, sigma, converged=was)   # e = y − y*, sigma per feature
    stalled = judge.stalled(np.linalg.norm(e), done)

No Zenoh, no clock.
"""

from __future__ import annotations

import numpy as np

from sensorimotor import _validate as check
from sensorimotor import defaults

#: |yᵢ − yᵢ*| within this many times feature i's declared σ is reached (the default tolerance).
NOISE_FLOOR = 3.0


class NoProgress:
    """Actions that did not bring the error 1% below its best so far: counted since the
    last :meth:`reset`, or, ``consecutive``, since the last one that did."""

    def __init__(self, consecutive: bool):
        self.consecutive = consecutive
        self.reset()

    def reset(self) -> None:
        self.count, self.best = 0, np.inf

    def step(self, norm: float) -> int:
        if norm < 0.99 * self.best:
            self.best = norm
            if self.consecutive:
                self.count = 0
        else:
            self.count += 1
        return self.count


class Convergence:
    """Whether the error is reached, and whether it stopped improving (module notes).
    ValueError naming a setting that is not a number > 0 (``fraction``), positive
    numbers (``tolerance``) or a count (``stall_after``)."""

    def __init__(
        self,
        fraction: float = defaults.CONTROLLER["converged_fraction"],
        tolerance=None,
        stall_after: int = defaults.CONTROLLER["stall_after"],
    ):
        self.fraction = check.positive("converged_fraction", fraction)
        self.tolerance = None if tolerance is None else check.vector("tolerance", tolerance)
        if self.tolerance is not None and not (self.tolerance > 0).all():
            raise ValueError(f"tolerance: expected positive numbers, got {self.tolerance}")
        self.stall_after = check.count("stall_after", stall_after)
        self.e0: float | None = None  # ‖e₀‖, None until the first action after a restart
        self.relative: bool | None = None  # the last judgement's two tests
        self.within: bool | None = None
        self._stall = NoProgress(consecutive=True)

    def restart(self, stall: bool = False) -> None:
        """Measure e₀ afresh at the next action (a new target, a tour done); ``stall``:
        the no-progress count too (its best error was the old target's)."""
        self.e0 = None
        if stall:
            self._stall.reset()

    def tolerances(self, sigma) -> np.ndarray:
        """The absolute test's |eᵢ| per feature: ``tolerance`` when it has one per
        feature, else ``NOISE_FLOOR`` × ``sigma`` (0 where a sensor declares none: then
        only the relative test)."""
        sigma = np.asarray(sigma, dtype=float)
        if self.tolerance is not None and self.tolerance.shape == sigma.shape:
            return self.tolerance
        return NOISE_FLOOR * sigma

    def begin(self, e) -> None:
        """The error at an action: e₀, if none is measured since the restart."""
        if self.e0 is None:
            self.e0 = float(np.linalg.norm(e))

    def judge(self, e, sigma, converged: bool) -> bool:
        """Whether the error ``e`` (y − y*) is reached, given the status was
        ``converged`` or not (the hysteresis); e₀ is measured first (:meth:`begin`)."""
        e = np.asarray(e, dtype=float)
        self.begin(e)
        norm = float(np.linalg.norm(e))
        slack = 2.0 if converged else 1.0
        self.relative = norm <= slack * self.fraction * self.e0
        self.within = bool(np.all(np.abs(e) <= slack * self.tolerances(sigma)))
        return self.relative or self.within

    def stalled(self, norm: float, done: bool) -> int:
        """Actions in a row, while converging, that did not bring the error 1% below its
        best; that count once it reaches ``stall_after``, else 0."""
        if done or not self.stall_after:
            self._stall.reset()
            return 0
        count = self._stall.step(norm)
        return count if count >= self.stall_after else 0
