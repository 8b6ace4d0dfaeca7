"""The exploration of unknown columns of Â: one part of the controller's policy
(:class:`~sensorimotor.logic.servo.Servo` asks it before each action of the law).

Some columns of Â are unknown, and the law would never move their coordinates to learn
them: the estimator says so (``unknown`` in its Jacobian: zero in A0 and never excited
since, as from scratch, A0 = 0, or a column no motion of the law has touched), or, from
an estimator that does not say, Â is rank-deficient (rank below min(m, n)) with columns
exactly zero.  An episode of exploration then probes every such column: that coordinate
alone steps by ``fraction`` of its box width, inwards from the nearer bound, and the
next action steps back (the robot explores where it stands, and a probe that took a
feature out of view, the inclusion out of its slice, is undone): from A0 = 0, n
orthogonal probes, back to back.  After ``wait`` actions for the estimate to catch up, a
column still unknown is probed again with twice the step, ``tries`` times at most; then
it counts as truly zero.  An episode, once begun, probes every unknown column: stopping
at rank m left the beam's other columns at zero, and it diverged.

    explorer = Explorer(("q1", "q2"), fraction=0.04, tries=3, wait=10)
    if explorer.back is not None: ...             # the return from the last probe
    elif unknown := explorer.due(A, scale):
        u, why = explorer.next(unknown, x, bounds)  # u None: waiting for the estimate

No Zenoh, no clock.
"""

from __future__ import annotations

import numpy as np

from sensorimotor import _validate as check
from sensorimotor.logic.tour import inwards


def rank_deficient(A: np.ndarray, scale: np.ndarray) -> bool:
    """Whether Â (scaled: rows in comparable units) has rank below min(m, n)."""
    s = np.linalg.svd(A / scale[:, None], compute_uv=False)
    return int(np.sum(s > 1e-9 * max(float(s[0]), 1e-300))) < min(A.shape)


class Explorer:
    """Which columns of Â to probe, and the probes (module notes).  ValueError naming a
    setting that is not a number >= 0 (``fraction``; 0 never explores) or a count."""

    def __init__(self, task, fraction: float, tries: int, wait: int):
        self.task = list(task)
        self.n = len(self.task)
        self.fraction = check.positive("explore_fraction", fraction, zero=True)
        self.tries = check.count("explore_tries", tries)
        self.wait = check.count("explore_wait", wait)
        #: the columns the estimator says are unknown (None: it does not say)
        self.reported: list[int] | None = None
        self.explored: dict[int, int] = {}  # probes so far of each unknown column
        self.back: np.ndarray | None = None  # the return from the last probe, due next
        self._known: set[int] = set()  # columns seen non-zero
        self._since_probe = 0  # actions since the last probe
        self._active = False  # in an episode of exploration

    def due(self, A: np.ndarray, scale: np.ndarray) -> list[int]:
        """The unknown columns still to probe now, in order ([] when there are none, or
        exploring is off); the episode goes on while there are some."""
        if not self.fraction > 0 or not (
            self._active
            or bool(self.reported)
            or (self.reported is None and rank_deficient(A, scale))
        ):
            return []
        unknown = self._unknown(A)
        self._active = bool(unknown)
        return unknown

    def _unknown(self, A: np.ndarray) -> list[int]:
        """Columns of Â that are unknown and not yet probed ``tries`` times: those the
        estimator says are, or, when it does not say, those exactly zero.  (An estimator
        that has seen a column at work and still holds it at zero knows it is zero: the
        ultrasound model's structure gives μ no elevation term.)  A column that was
        known and is unknown again (the estimator was reset) starts afresh."""
        if self.reported is None:
            unknown = ~np.any(A != 0.0, axis=0)
        else:
            unknown = np.zeros(self.n, dtype=bool)
            unknown[self.reported] = True
        self._known |= {int(j) for j in np.flatnonzero(~unknown)}
        for j in np.flatnonzero(unknown):
            if int(j) in self._known:
                self._known.discard(int(j))
                self.explored.pop(int(j), None)
        return [
            int(j) for j in np.flatnonzero(unknown) if self.explored.get(int(j), 0) < self.tries
        ]

    def next(self, unknown: list[int], x=None, bounds=None) -> tuple[np.ndarray | None, str]:
        """The next probe of the ``unknown`` columns (:meth:`due`) from pose ``x`` in the
        box ``bounds`` (either None: a step of ``fraction`` itself), and its reason; u
        None while the estimate catches up.  In rounds: the first probes each column
        once, back to back; before each later one, ``wait`` actions let the estimate
        catch up (over the bus it lags the probe), then the columns still zero get twice
        the step.  The probe's return is :attr:`back`, due at the next action."""
        tries = {j: self.explored.get(j, 0) for j in unknown}
        r = min(tries.values())
        if r > 0 and self._since_probe < self.wait:
            self._since_probe += 1
            return None, "waiting for an estimate that has seen the probes"
        j = next(j for j in unknown if tries[j] == r)
        self.explored[j] = r + 1
        self._since_probe = 0
        step = self.fraction * 2.0**r
        u = np.zeros(self.n)
        if bounds is not None and x is not None:
            lo, hi = bounds
            u[j] = inwards(x, j, step * (hi[j] - lo[j]), lo, hi)
        else:
            u[j] = step
        self.back = -u
        why = f"probing {self.task[j]}: its column of Â is unknown (probe {r + 1} of "
        return u, why + f"{self.tries})"

    def take_back(self) -> np.ndarray:
        """The return from the last probe, now (it is due once)."""
        back, self.back = self.back, None
        return back
