"""Pinned at the workspace's bounds, and the probe out: one part of the controller's
policy (:class:`~sensorimotor.logic.servo.Servo` asks it at each action of the law; the
bench's bare loops use :class:`BoundProbe` too).

At the position interface's workspace bounds (when the robot states them), ``reason``
and ``at_bounds`` name each task coordinate that sits at a bound while the law's u
would push it beyond.  The interface would clip that part of u to nothing, and what is
left is not the law's answer for the others (on the redundant beam it raised the
error from 0.26 to 1.9), so the coordinate is held and the law solved again for the
free ones (:func:`~sensorimotor.control.action_in_box`: min ‖Â u + λ ē‖ with u_j = 0
for the held).  Pinned there, Â's column for that coordinate is never corrected (the
coordinate does not move), and a wrong-signed one keeps the robot pinned for good.  So
once ``probe_after`` actions of one stay at the bound have not brought the error 1%
below its best, one action probes (:class:`BoundProbe`): one pinned coordinate steps
inwards by ``probe_fraction`` of its box width, the others stay, and the estimator sees
that column at work; pinned in several, the next probe takes the next of them, in turn.
(Stepping every pinned coordinate at once teaches Â only along their sum: on the
planar arm, a wrong Â that had pinned the robot in a corner of its box was right along
that sum, and took it back into the corner after every probe, for good.  Holding the
pinned coordinates alone gets a robot out of a corner no more often: that is the
probe's work.)  A bound the box does not state (the beam's reach sphere, inside the
box) pins the same way, seen as the law's last u that the interface did not carry out
(x moved by less than a tenth of it: x is the commanded pose, which moves by u exactly
unless clipped); with no coordinate at the box, those are the ones probed, against
the push.  (With the held law, the wrong-signed corner of ``test_recovery`` ended on
the reach sphere, unmoved for 700 actions at 0.8 e₀, until these probes got it out.)

    sides = pinned(held, x, u, lo, hi)                # held by the law, or pushed beyond
    if not sides.any(): sides = blocked(law_from, x) or sides   # a bound the box omits
    probe = bound_probe.step(sides, lo, hi, norm, done)        # u, or None

No Zenoh, no clock.
"""

from __future__ import annotations

import numpy as np

from sensorimotor.control import pushed_beyond
from sensorimotor.logic.convergence import NoProgress


def pinned(held: np.ndarray, x: np.ndarray, u: np.ndarray, lo, hi) -> np.ndarray:
    """Per coordinate, +1 pinned at its upper bound, −1 at its lower, else 0: held there
    by the law (:func:`~sensorimotor.control.action_in_box`), or, when the law could not
    do without it, pushed beyond it by u."""
    sides = np.where(held & (x >= hi), 1, 0) - np.where(held & (x <= lo), 1, 0)
    return np.where(sides != 0, sides, pushed_beyond(x, u, lo, hi))


def blocked(law_from: tuple[np.ndarray, np.ndarray] | None, x: np.ndarray | None) -> np.ndarray:
    """Per coordinate, the sign of the last law action's u (``law_from``: the pose it was
    taken at, and u) where the interface moved x by less than a tenth of what it did
    along u as a whole, else 0; zeros when there is no such action or no pose.  (x is
    the commanded pose: it moves by u exactly, or by u scaled down to the interface's
    step bound, direction kept, unless a bound clipped it; a coordinate cut out of the
    step moves by much less than that scale, and one that x did not move at all is cut
    wherever u moved it.)"""
    if law_from is None or x is None:
        return np.zeros(0 if x is None else len(x), dtype=int)
    x0, u0 = law_from
    asked = np.abs(u0) > 0
    if not asked.any():
        return np.zeros(len(x), dtype=int)
    # how far along u each coordinate went (1: as asked); the step bound scales all
    ratio = np.where(asked, (x - x0) * np.sign(u0) / np.where(asked, np.abs(u0), 1.0), 0.0)
    scale = min(1.0, float(ratio[asked].max()))
    cut = asked & (ratio < 0.1 * scale) if scale >= 0.1 else asked
    return np.where(cut, np.sign(u0), 0).astype(int)


class BoundProbe:
    """The probe out of a workspace bound (module notes), for any loop on a position
    interface that clips at its box (the bench's bare loops use it too).

    Over one stay pinned (it ends when nothing is pinned, or at convergence), count the
    actions that did not bring the error 1% below its best; at the ``after``-th, one
    pinned coordinate j steps inwards, u_j = ∓ ``fraction`` (hi_j − lo_j), and the next
    probe takes the next pinned coordinate, in turn.  ``after`` = 0 never probes."""

    def __init__(self, after: int, fraction: float):
        self.after, self.fraction = after, fraction
        self._count = NoProgress(consecutive=False)
        self._turn = 0  # probes so far: which pinned coordinate is next

    def reset(self) -> None:
        self._count.reset()

    def step(self, sides, lo, hi, norm: float, done: bool) -> np.ndarray | None:
        """The probe due now, or None: ``sides`` from :meth:`pinned` for the law's u,
        ``norm`` the error ‖e‖, ``done`` whether the target is reached."""
        if not np.any(sides) or done or not self.after:
            self._count.reset()
            return None
        if self._count.step(norm) < self.after:
            return None
        pins = np.flatnonzero(sides)
        j = int(pins[self._turn % pins.size])
        self._turn += 1
        u = np.zeros(len(sides))
        u[j] = -float(sides[j]) * self.fraction * (hi[j] - lo[j])
        self._count.reset()
        return u
