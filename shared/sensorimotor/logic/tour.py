"""A tour of key poses: the paper's exploration phase, for the estimator to place its
units, as one part of the controller's policy (:class:`~sensorimotor.logic.servo.Servo`
starts one on the ``explore`` op and asks it for each action while it runs).

The robot visits ``poses`` key poses, the first where it stands and the others drawn in
the workspace box (or given), and at each makes n orthogonal probes of ``amplitude`` of
the box's width, out and back, moving at most ``step`` of the box's width per action;
then it goes back to the first pose.  At each waypoint it stands still for ``settle``
actions, so that each probe starts from a settled body (an elastic beam rings after a
sharp move, and the estimator starts the next secant from the features of a robot at
rest).  A waypoint it cannot reach in :data:`PATIENCE` actions (a joint limit short of
the box) is skipped, and counted.

    tour = Tour(x, (lo, hi), ("q1", "q2"), poses=3, amplitude=0.05)
    while (move := tour.next(x)) is not None:
        u, why = move                 # u: zeros while it settles
        x = x + u                     # (the position interface)

No Zenoh, no clock: a plan and a cursor over it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sensorimotor.logic.convergence import NoProgress

#: Actions without progress towards a waypoint before it is skipped.
PATIENCE = 20
#: Bounds of a tour's settings: key poses, and the probe and step as box fractions.
LIMITS = {"poses": (1, 100), "amplitude": (1e-4, 0.25), "step": (1e-4, 0.5)}


def inwards(x: np.ndarray, j: int, size: float, lo: np.ndarray, hi: np.ndarray) -> float:
    """A step of ``size`` along coordinate j from x, towards its farther bound and never
    past it (signed)."""
    up = hi[j] - x[j] >= x[j] - lo[j]
    room = (hi[j] - x[j]) if up else (x[j] - lo[j])
    return min(size, max(room, 0.0)) * (1.0 if up else -1.0)


def check(poses=6, amplitude=0.05, step=0.05, seed=0, settle=3, key_poses=None) -> None:
    """A tour's settings within :data:`LIMITS` (``key_poses`` are checked against the
    robot's pose and box by :class:`Tour`); ValueError naming the first that is not."""
    for name, value in (("poses", poses), ("amplitude", amplitude), ("step", step)):
        lo, hi = LIMITS[name]
        ok = isinstance(value, int) if name == "poses" else isinstance(value, int | float)
        if isinstance(value, bool) or not ok or not lo <= value <= hi:
            kind = "an integer" if name == "poses" else "a number"
            raise ValueError(f"{name}: expected {kind} in [{lo:g}, {hi:g}], got {value!r}")
    for name, value, top in (("seed", seed, 2**32), ("settle", settle, 100)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= top:
            raise ValueError(f"{name}: expected an integer in [0, {top}], got {value!r}")


class Tour:
    """A planned tour and where it stands.  ValueError naming a setting out of
    :data:`LIMITS`, or a key pose that is not n finite numbers inside the box."""

    def __init__(
        self,
        x,
        bounds: tuple[np.ndarray, np.ndarray],
        task: tuple[str, ...] | list[str],
        poses: int = 6,
        amplitude: float = 0.05,
        step: float = 0.05,
        seed: int = 0,
        key_poses=None,
        settle: int = 3,
    ):
        check(poses=poses, amplitude=amplitude, step=step, seed=seed, settle=settle)
        lo, hi = (np.asarray(b, dtype=float) for b in bounds)
        x = np.asarray(x, dtype=float)
        n = len(x)
        self.width = w = hi - lo
        rng = np.random.default_rng(seed)
        margin = min(0.45, amplitude + 0.05) * w  # room for the probes
        keys = [x.copy()]
        if key_poses is not None:
            try:
                given = np.array(key_poses, dtype=float).reshape(-1, n)
            except (TypeError, ValueError):
                given = None
            if given is None or not np.isfinite(given).all() or len(given) >= poses:
                raise ValueError(
                    f"key_poses: expected fewer than {poses} poses of {n} finite numbers"
                )
            if not ((given >= lo) & (given <= hi)).all():
                raise ValueError("key_poses: expected poses inside the workspace box")
            keys += list(given)
        keys += [rng.uniform(lo + margin, hi - margin) for _ in range(poses - len(keys))]
        #: (pose, which key pose, what the robot is doing on the way there)
        self.waypoints: list[tuple[np.ndarray, int, str]] = []
        for k, p in enumerate(keys):
            self.waypoints.append((p, k, "moving"))
            for j in range(n):
                out = p.copy()
                out[j] += inwards(p, j, amplitude * w[j], lo, hi)
                self.waypoints += [(out, k, f"probing {task[j]}"), (p, k, "back")]
        self.waypoints.append((keys[0], 0, "returning"))
        self.poses, self.step, self.settle = poses, float(step), settle
        self.index = 0
        self.skipped = 0  # waypoints given up (unreachable)
        self._stall = NoProgress(consecutive=True)  # towards the current waypoint
        self._resting = 0

    def where(self) -> dict[str, Any]:
        """Where it stands: the key pose, the waypoint, and what the robot is doing."""
        i = min(self.index, len(self.waypoints) - 1)
        _, k, what = self.waypoints[i]
        return {
            "pose": k + 1,
            "poses": self.poses,
            "waypoint": self.index + 1,
            "waypoints": len(self.waypoints),
            "doing": what,
        }

    def next(self, x) -> tuple[np.ndarray, str] | None:
        """The next action from pose ``x`` and the reason to report, or None once the
        tour is done: towards the waypoint, at most ``step`` of the box's width in any
        coordinate (scaled as a whole), the next waypoint once there; zeros while the
        robot stands still at one."""
        x = np.asarray(x, dtype=float)
        w = self.width
        settling = (np.zeros(len(x)), "tour: standing still, for the body to settle")
        if self._resting > 0:
            self._resting -= 1
            return settling
        while self.index < len(self.waypoints):
            d = self.waypoints[self.index][0] - x
            gap = float(np.max(np.abs(d) / np.where(w > 0, w, 1.0)))
            if gap <= 1e-6:
                self._advance()
                if self.settle:
                    self._resting = self.settle - 1
                    return settling
                continue
            if self._stall.step(gap) < PATIENCE:
                break
            self.skipped += 1  # unreachable (a joint limit short of the box)
            self._advance()
        else:
            return None
        over = float(np.max(np.abs(d) / (self.step * np.where(w > 0, w, np.inf))))
        at = self.where()
        why = (
            f"tour: key pose {at['pose']} of {at['poses']}, {at['doing']} "
            f"(waypoint {at['waypoint']} of {at['waypoints']})"
        )
        return d / max(1.0, over), why

    def _advance(self) -> None:
        self.index += 1
        self._stall.reset()
