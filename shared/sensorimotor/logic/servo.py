"""The controller service's logic, with no zenoh: the latest features and Jacobian in,
the motor action u = −λ Â⁺ sat(y − y*) out, or zero and the reason when it must hold.

Features come from several sensors, each carrying some of the named features; the
controller keeps the latest value of each name with its age.  The error is scaled per
feature before saturating, ē = sat((y − y*)/s, limit)·s, so that one ``limit`` serves
features in different units (κ in 1/m, θ in rad; μ in px, φ in N); ``s`` defaults to
the scene's ``feature_scale``.  The direction of e is kept, as ``sat`` promises.

Status, as ``controller/state`` reports it:

- ``converging``: acting;
- ``converged``: relatively, ‖y − y*‖ ≤ ``converged_fraction`` · ‖e₀‖ (e₀: the error
  when the target was set), or absolutely, every |yᵢ − yᵢ*| ≤ its ``tolerance`` (in the
  feature's units; default ``NOISE_FLOOR`` × its declared σ: a target set where the
  robot nearly stands is reached when the error is noise), still acting (the law's own
  u is then small); it stays converged until both are exceeded twice over.  A target
  re-sent unchanged changes nothing (e₀ included).  ``controller/state`` reports both
  tests (``converged_relative``, ``within_tolerance``; the judge:
  :class:`~sensorimotor.logic.convergence.Convergence`).  While converging, an error that
  has not improved by 1% in ``stall_after`` actions gets the reason ``no progress for N
  actions`` (with the workspace bound it is pinned at, if any): an unreachable target
  says so;
- ``holding``: a feature the target needs is lost (its sensor said so, or went), or
  there is no usable Jacobian: u = 0;
- ``recovering``: a feature has been lost (by its sensor's own account, not because the
  sensor went) for ``recover_after`` robot states in a row: u = x_good − x, back towards
  the last pose x_good at which every feature was measured (the robot's position
  interface bounds each step).  Holding still would wait for good: the robot, or a push,
  moved the features out of the sensor's view (the ultrasound target out of the image
  slice) and nothing brings them back.  Back at x_good with the feature still lost, it
  holds.
- ``stale``: features or Jacobian ``stale_periods`` control periods old (robot states:
  a feature's ``state_seq``, the Jacobian's sim time), or ``stale_after`` wall
  seconds, or the estimator gone (its liveliness): u = 0.  So the robot stops within
  ``stale_periods`` periods of losing the estimator or a sensor, whatever the wall clock
  does (in lockstep a period may take long).

Each feature has one source, the first sensor to send it, and goes stale by robot
states and by the wall clock: :class:`~sensorimotor.logic.features.FeatureBook` keeps
them, and says why.
- ``exploring``: some columns of Â are unknown, and the law would never move their
  coordinates to learn them: the robot probes each, in turn, and steps back
  (:class:`~sensorimotor.logic.explore.Explorer`), or it tours key poses (below).

``conditioning`` reports Â's condition number at each action.  Beyond
``control.NEAR_SINGULAR`` the status stays what it is and ``reason`` says so (counted
in ``near_singular``); u is never longer than the workspace box in any coordinate, scaled
as a whole so that its direction is kept.

**A tour** (:meth:`Servo.start_tour`, the paper's exploration phase, for the estimator
to place its units: :class:`~sensorimotor.logic.tour.Tour`) takes the actions, with
status ``exploring``, until it is done; then the law resumes.  Features must be fresh
(stale ones hold it, as ever); a lost one does not stop it (a pose may be out of view).

At the position interface's workspace bounds (when the robot states them), ``reason``
and ``at_bounds`` name each task coordinate that sits at a bound while the law's u
would push it beyond; the coordinate is held and the law solved again for the free
ones, and a stay pinned without progress gets one probe inwards
(:mod:`sensorimotor.logic.bounds`, which says why).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from sensorimotor import _validate as check
from sensorimotor import defaults
from sensorimotor.control import action, action_in_box
from sensorimotor.logic.bounds import BoundProbe, blocked, pinned
from sensorimotor.logic.convergence import Convergence
from sensorimotor.logic.explore import Explorer
from sensorimotor.logic.features import FeatureBook, Latest
from sensorimotor.logic.tour import Tour
from sensorimotor.logic.tour import check as tour_settings
from sensorimotor.maths import sat
from sensorimotor.messages import Features
from sensorimotor.scenes import FeatureSet, scene_class

_D = defaults.CONTROLLER
#: Bounds of the gains: λ beyond 2 overshoots even with the true Jacobian; a damping of
#: 1e300 or a limit of 1e-300 gave u = 0 while the status said converging.
GAIN_LIMITS = {"gain": (0.0, 2.0), "damping": (0.0, 1e3), "limit": (1e-6, 1e6)}
#: The largest |yᵢ − yᵢ*| / sᵢ, and |yᵢ*| / sᵢ, taken (sᵢ: feature i's scale): beyond it a
#: target or a measurement is absurd, and the law's arithmetic would overflow (a target
#: of 1e308 raised in sat() outside any error boundary, and, kept in the state file,
#: stopped the controller at every restart).
MAX_SCALED = 1e6


class Servo:
    """Target, gains and the latest inputs; :meth:`action` gives (u, status).

    Parameters
    ----------
    scene : str
        Scene name: features, task coordinates, default target and error scale (its
        default feature set, until the Jacobian's rows are another of its sets).
    target : array_like, optional
        y* (default: the scene's reachable default target).
    gain : float
        λ.
    limit : float or None
        Saturation of the scaled error (see the module notes); None disables it.
    damping : float
        μ of damped least squares (0: the exact pseudo-inverse, an error if Â is
        singular; see :mod:`sensorimotor.defaults` for the default's reasons).
    stale_after : float
        Wall seconds after which features or the Jacobian are stale.
    stale_periods : int
        Control periods (robot states) of age at which they are stale (module notes);
        0: by the wall clock alone.
    announced_only : bool
        Use only the features of sensors that hold a liveliness token
        (:meth:`on_sensor_alive`), as the service does (the default); False in process,
        where the caller vouches for its sensors.
    converged_fraction : float
        ‖e‖ / ‖e₀‖ below which the status is ``converged``.
    tolerance : list of float, optional
        Per feature, in its units: |yᵢ − yᵢ*| within which it is reached (the absolute
        test); default ``NOISE_FLOOR`` × its declared σ.
    stall_after : int
        Actions without a 1% improvement after which ``reason`` says so (0: never).
    recover_after : int
        Robot states with a feature lost before going back to the last pose where all
        were measured (module notes); 0 holds instead.  (With 30% dropout, 10 losses in
        a row come once in ~170 000 states.)
    probe_after : int
        Actions pinned at a workspace bound, the error not improving, before a probe
        inwards (module notes); 0 never probes.
    probe_fraction : float
        The probe's step, as a fraction of the coordinate's box width.
    explore_fraction : float
        An unknown column's probe, as a fraction of the coordinate's box width
        (:class:`~sensorimotor.logic.explore.Explorer`); 0 never explores.
    explore_tries : int
        Probes of one unknown column, each twice the last, before it counts as zero.
    explore_wait : int
        Actions between rounds of probes, for the estimate to catch up.
    """

    def __init__(
        self,
        scene: str,
        target=None,
        gain: float = _D["gain"],
        limit: float | None = _D["limit"],
        damping: float = _D["damping"],
        stale_after: float = _D["stale_after"],
        stale_periods: int = _D["stale_periods"],
        announced_only: bool = defaults.CONTROLLER["announced_only"],
        converged_fraction: float = _D["converged_fraction"],
        tolerance=None,
        stall_after: int = _D["stall_after"],
        recover_after: int = _D["recover_after"],
        probe_after: int = _D["probe_after"],
        probe_fraction: float = _D["probe_fraction"],
        explore_fraction: float = _D["explore_fraction"],
        explore_tries: int = _D["explore_tries"],
        explore_wait: int = _D["explore_wait"],
        clock=time.monotonic,
    ):
        cls = scene_class(scene)
        self.scene = cls
        self.task = list(cls.task_names)
        self.n = len(self.task)
        self.clock = clock
        self.A: np.ndarray | None = None
        self.A_wall: float | None = None
        self.A_method: str | None = None
        self.counts = dict.fromkeys(
            (
                "commands",
                "holds",
                "recovering",
                "probes",
                "explorations",
                "tour_steps",
                "tour_skipped",
                "tours",
                "near_singular",
                "held_at_bounds",
                "rejected_targets",
                "rejected_jacobians",
                "errors",
                "ahead",
                "unannounced",
                "conflicts",
                "unknown_features",
            ),
            0,
        )
        # the latest of every feature any of the scene's sets has (logic/features.py)
        self.book = FeatureBook(
            (n for fs in cls.feature_sets for n in fs.names),
            stale_after,
            stale_periods,
            announced_only,
            clock,
            self.counts,
        )
        self.A_t: float | None = None  # the Jacobian's sim time
        self.recover_after = check.count("recover_after", recover_after)
        self.probe_after = check.count("probe_after", probe_after)
        self.probe_fraction = check.positive("probe_fraction", probe_fraction)
        # the unknown columns' probes (logic/explore.py)
        self.explorer = Explorer(self.task, explore_fraction, explore_tries, explore_wait)
        self._tour: Tour | None = None  # a tour under way (start_tour)
        self._bound_probe = BoundProbe(self.probe_after, self.probe_fraction)  # pinned at a bound
        self.x: np.ndarray | None = None  # the robot's commanded pose (x_target) now
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None  # its workspace box
        self.at_bounds: dict[str, str] = {}  # at a bound u pushes beyond: "lower"/"upper"
        self.x_good: np.ndarray | None = None  # the last pose with every feature measured
        self._lost_for = 0
        self.status, self.reason = "holding", "no features yet"
        self.last_u = np.zeros(self.n)
        # (x, u) of the last action that was the law's, for what the interface did with it
        self._law_from: tuple[np.ndarray, np.ndarray] | None = None
        self.conditioning: dict[str, Any] | None = None  # of Â at the last action
        self.gain = self.limit = self.damping = None
        self.set_gains(gain=gain, limit=limit, damping=damping)
        self.convergence = Convergence(converged_fraction, tolerance, stall_after)
        self._targets: dict[tuple[str, ...], np.ndarray] = {}  # y* set per feature set
        self._use(cls.feature_set())
        if target is not None:
            self.set_target(target)

    def _use(self, fs: FeatureSet) -> None:
        """Servo the features of ``fs``, to the target last set for them, or its default."""
        self.feature_set = fs
        self.features = list(fs.names)
        self.m = len(self.features)
        self.scale = np.asarray(fs.scale, dtype=float)
        self.target = self._targets.get(fs.names, np.asarray(fs.target, dtype=float))
        self.convergence.restart()

    # ------------------------------------------------------------- settings
    def set_target(self, target) -> np.ndarray:
        """Set y* of the features servoed now, or of the one other feature set of the scene
        with that many features (kept until the servo uses that set: a stack started with
        the planar tracker's two points gets its 4-number target before the estimator's
        Jacobian has 4 rows).  ValueError naming the field when it is neither."""
        try:
            y = np.asarray(target, dtype=float)
        except (TypeError, ValueError):
            y = None
        fs = self.feature_set
        if y is not None and y.ndim == 1 and y.size != self.m:
            others = [f for f in self.scene.feature_sets if f.m == y.size]
            fs = others[0] if len(others) == 1 else fs
        if y is None or y.shape != (fs.m,) or not np.isfinite(y).all():
            got = "non-numbers" if y is None else f"shape {y.shape}"
            if y is not None and y.shape == (fs.m,):
                got = "non-finite values"
            self.counts["rejected_targets"] += 1
            raise ValueError(
                f"target: expected {self.m} finite numbers ({', '.join(self.features)}), got {got}"
            )
        try:
            _within_scale("target", y, fs)
        except ValueError:
            self.counts["rejected_targets"] += 1
            raise
        same = fs is self.feature_set and np.array_equal(y, self.target)
        self._targets[fs.names] = y
        self.target_features = list(fs.names)
        if fs is self.feature_set and not same:  # (re-sent unchanged: nothing changes)
            self.target = y
            self.convergence.restart(stall=True)  # e₀ measured at the next features
            self._bound_probe.reset()  # its best error was the old target's
        return y

    def targets(self) -> dict[str, list[float]]:
        """Every target set, by its feature set: ``"kappa,theta"`` → y* (what
        :meth:`restore_targets` takes back)."""
        return {",".join(names): y.tolist() for names, y in self._targets.items()}

    def restore_targets(self, kept) -> None:
        """Targets from :meth:`targets` (a restart's); ValueError, changing nothing,
        unless each is a feature set of the scene with as many finite numbers."""
        if not isinstance(kept, dict):
            raise ValueError(f"targets: expected a map, got {type(kept).__name__}")
        sets = {",".join(fs.names): fs for fs in self.scene.feature_sets}
        new = {}
        for key, y in kept.items():
            if key not in sets:
                raise ValueError(f"targets: {key!r} is not a feature set of {self.scene.name}")
            fs = sets[key]
            new[fs.names] = _within_scale(
                f"targets[{key}]", check.vector(f"targets[{key}]", y, fs.m), fs
            )
        self._targets.update(new)
        if self.feature_set.names in new:
            self.target = new[self.feature_set.names]
            self.target_features = list(self.feature_set.names)
            self.convergence.restart()

    def set_gains(self, **changes) -> dict[str, Any]:
        """Set any of ``gain`` (λ), ``limit`` (the saturation; None: none) and ``damping``
        (μ); one left out stays as it is.  ValueError naming the first bad one, before
        anything changes."""
        unknown = sorted(set(changes) - {"gain", "limit", "damping"})
        if unknown:
            raise ValueError(f"{unknown[0]}: not a gain (expected gain, limit, damping)")
        new = {}
        for name, value in changes.items():
            if name == "limit" and value is None:
                new[name] = None  # no saturation
                continue
            new[name] = check.positive(name, value, zero=name != "limit")
            lo, hi = GAIN_LIMITS[name]
            if not lo <= new[name] <= hi:
                raise ValueError(f"{name}: expected a number in [{lo:g}, {hi:g}], got {value!r}")
        for name, value in new.items():
            setattr(self, name, value)
        return self.gains()

    def start_tour(self, **settings) -> dict[str, Any]:
        """Begin a tour from where the robot stands (:class:`~sensorimotor.logic.tour.Tour`
        and its settings: poses, amplitude, step, seed, key_poses, settle).  ValueError
        naming a setting out of range, or when the robot's pose and box are not known
        yet."""
        tour_settings(**settings)  # (what is wrong with them first)
        if self.bounds is None or self.x is None:
            raise ValueError("explore: the robot's pose and workspace box are not known yet")
        tour = Tour(self.x, self.bounds, self.task, **settings)
        self.explorer.back = None  # the tour starts where the robot stands, and ends there
        self._tour = tour
        return {"ok": True, "op": "explore", "poses": tour.poses, "waypoints": len(tour.waypoints)}

    def cancel_tour(self) -> dict[str, Any]:
        """End a tour where the robot stands (the law resumes)."""
        was = self._tour is not None
        self._tour = None
        return {"ok": True, "op": "explore", "cancelled": was}

    def tour(self) -> dict[str, Any] | None:
        """Where a tour under way stands, or None."""
        return None if self._tour is None else self._tour.where()

    def _tour_step(self):
        """The tour's next action, or, once it is done, a hold and the law from here."""
        t = self._tour
        skipped = t.skipped
        move = t.next(self.x)
        self.counts["tour_skipped"] += t.skipped - skipped
        if move is None:
            self._tour = None
            self.counts["tours"] += 1
            self.convergence.restart()  # the law resumes from here: e₀ measured afresh
            return self._hold(np.zeros(self.n), "holding", "tour done; the law resumes")
        u, why = move
        return self._emit(u, "exploring", why, "tour_steps")

    def gains(self) -> dict[str, Any]:
        return {"gain": self.gain, "limit": self.limit, "damping": self.damping}

    # --------------------------------------------------------------- inputs
    def on_features(self, fs: Features) -> None:
        """The latest value of each feature a sensor measured (every name of the scene's
        feature sets is kept: the Jacobian may later be of another of them), from its
        one source (:class:`~sensorimotor.logic.features.FeatureBook`).  ValueError for
        a sample ahead of every robot state."""
        self.book.take(fs)

    def conflicts(self, now: float | None = None) -> dict[str, list[str]]:
        """Features another sensor also sends: feature → [its source, the others]."""
        return self.book.conflicts(now)

    def stale_bound(self, lt: Latest) -> int:
        """Robot states after the one measured at which a feature is stale."""
        return self.book.stale_bound(lt)

    def on_sensor_alive(self, sensor: str) -> None:
        """Liveliness: ``sensor`` holds its token (``announced_only`` uses its features)."""
        self.book.sensor_alive(sensor)

    def on_estimator_gone(self) -> None:
        """Liveliness: the estimator went; its Jacobian is stale at once."""
        self.A_wall = float("-inf")

    def on_sensor_gone(self, sensor: str) -> None:
        """Liveliness: a sensor's features are lost at once (not after a timeout)."""
        self.book.sensor_gone(sensor)

    # (the book's state, as the report, the service and the tests read it)
    latest = property(lambda self: self.book.latest)
    alive = property(lambda self: self.book.alive)
    state_seq = property(lambda self: self.book.state_seq)
    stale_after = property(lambda self: self.book.stale_after)
    stale_periods = property(lambda self: self.book.stale_periods)

    def on_jacobian(self, features, names, A, method=None, unknown=None, t=None) -> None:
        """The estimator's Â (rows ``features`` × columns ``names``), and the columns it
        knows nothing of (``unknown``, names; None: it does not say).  Rows that are
        another of the scene's feature sets switch the servo to it (the estimator follows
        what its sensors announce); anything else is refused."""
        A = np.asarray(A, dtype=float)
        if list(features) != self.features and list(names) == self.task:
            try:
                fs = self.scene.feature_set(features)
            except (TypeError, ValueError):
                fs = None
            if fs is not None and list(fs.names) == list(features):
                self._use(fs)
        if list(features) != self.features or list(names) != self.task:
            self.counts["rejected_jacobians"] += 1
            raise ValueError(
                f"jacobian: rows {list(features)} × columns {list(names)}, expected "
                f"{self.features} × {self.task}"
            )
        if A.shape != (self.m, self.n) or not np.isfinite(A).all():
            self.counts["rejected_jacobians"] += 1
            raise ValueError(f"jacobian: expected {self.m}×{self.n} finite values")
        stray = sorted(set(unknown or ()) - set(self.task))
        if stray:
            self.counts["rejected_jacobians"] += 1
            raise ValueError(f"unknown: {stray} are not task coordinates {self.task}")
        self.A, self.A_wall, self.A_method = A, self.clock(), method
        self.A_t = None if t is None else float(t)
        self.explorer.reported = (
            None if unknown is None else [self.task.index(nm) for nm in unknown]
        )

    def on_state(self, x, x_min=None, x_max=None, seq=None, t=None) -> None:
        """The robot's pose (its ``x_target``) at the state the next action answers, and
        the box its position interface keeps it in, when it states one; the state's
        ``seq`` and sim time ``t`` date the inputs (module notes)."""
        x = check.vector("x", x, self.n).copy()
        if seq is not None:
            self.book.on_state(seq, t)  # (a seq gone back: the sim restarted)
        bounds = None
        if (x_min is None) != (x_max is None):
            raise ValueError("x_min, x_max: expected both or neither")
        if x_min is not None:
            lo, hi = check.vector("x_min", x_min, self.n), check.vector("x_max", x_max, self.n)
            if not np.all(lo <= hi):
                raise ValueError(f"x_min, x_max: expected x_min <= x_max, got {lo} and {hi}")
            bounds = (lo.copy(), hi.copy())
        self.x, self.bounds = x, bounds

    def sim_restarted(self) -> None:
        """The sim restarted (its seq went back, or another took over): what was
        measured is of before, and the period is measured again."""
        self.book.restarted()

    def features_seen_since(self, state_seq: int) -> bool:
        """Whether every feature has been measured at or after robot state ``state_seq``."""
        return self.book.seen_since(self.features, state_seq)

    # --------------------------------------------------------------- output
    def y(self) -> np.ndarray | None:
        return self.book.values(self.features)

    def error_norm(self) -> float | None:
        y = self.y()
        return None if y is None else float(np.linalg.norm(y - self.target))

    def action(self) -> tuple[np.ndarray, str]:
        """The motor command now, and the status (see the module notes): a hold, a tour's
        step or a recovery when the inputs call for one (:meth:`_gate`), else a probe of
        an unknown column (:meth:`_explore`), else the law (:meth:`_law`)."""
        self.at_bounds = {}
        early = self._gate(self.clock())
        if early is not None:
            return early
        e = self.y() - self.target
        with np.errstate(over="ignore", invalid="ignore"):
            far = ~(np.abs(e / self.scale) <= MAX_SCALED)
        if far.any():
            # a measurement beyond any sense (1.7e308 once overflowed the law and stopped
            # the controller): hold, and say which
            self.counts["errors"] += 1
            names = ", ".join(n for n, f in zip(self.features, far, strict=True) if f)
            return self._hold(
                np.zeros(self.n),
                "holding",
                f"y − y* beyond {MAX_SCALED:g} × the feature's scale: {names}",
            )
        self.convergence.begin(e)
        return self._explore() or self._law(e)

    def _gate(self, now: float):
        """What the inputs call for before any law: a hold (features or Â missing or
        stale), a tour's step, or the loss of a feature (:meth:`_lost`); None: none."""
        u = np.zeros(self.n)
        missing = [n for n in self.features if n not in self.latest]
        lost = [n for n in self.features if n in self.latest and self.latest[n].value is None]
        old = [
            n for n in self.features if n in self.latest and self.book.stale(self.latest[n], now)
        ]
        if missing:
            return self._hold(u, "holding", f"no measurement yet of {', '.join(missing)}")
        if old:
            return self._hold(u, "stale", f"features stale: {', '.join(old)}")
        if self._tour is not None and self.bounds is not None and self.x is not None:
            return self._tour_step()
        if lost:
            why = "; ".join(f"{n}: {self.latest[n].reason}" for n in lost)
            return self._lost(lost, why)
        self._lost_for = 0
        if self.A is None:
            return self._hold(u, "holding", "no Jacobian yet")
        if self.book.jacobian_stale(self.A_wall, self.A_t, now):
            return self._hold(u, "stale", "Jacobian stale (or the estimator gone)")
        return None

    def _explore(self):
        """The return from the last probe, or the next probe of an unknown column
        (:class:`~sensorimotor.logic.explore.Explorer`); None: nothing to explore."""
        ex = self.explorer
        if ex.back is not None:
            # back from the last probe: the robot explores where it stands, and a probe
            # that took a feature out of view (the inclusion out of its slice) undone
            return self._emit(ex.take_back(), "exploring", "back from the probe", "explorations")
        if unknown := ex.due(self.A, self.scale):
            u, why = ex.next(unknown, self.x, self.bounds)
            if u is None:
                return self._hold(np.zeros(self.n), "exploring", why)
            if self.x is not None:
                self.x_good = self.x.copy()  # every feature was measured here
            return self._emit(u, "exploring", why, "explorations")
        return None

    def _law(self, e: np.ndarray):
        """u = −λ Â⁺ ē, held at the bounds it would push beyond (or a probe out of
        them, :mod:`~sensorimotor.logic.bounds`), and its status and reasons."""
        # ē = sat(e / s, limit) · s: the saturation in scaled units, direction kept
        e_bar = sat(e / self.scale, self.limit) * self.scale
        # No action longer than the box in any coordinate, its direction kept: near a
        # singular Â the law's u is huge, and clipping each coordinate would turn it.
        width = None if self.bounds is None else self.bounds[1] - self.bounds[0]
        bound = None if width is None or not (width > 0).all() else width
        held = None
        try:
            if self.bounds is None or self.x is None:
                act = action(self.A, e_bar, np.zeros(self.m), self.gain, None, self.damping, bound)
            else:
                # the coordinates at a bound that u would push beyond are held, and the
                # law solved again for the others (control.action_in_box)
                act, held = action_in_box(
                    self.A, e_bar, np.zeros(self.m), self.gain, self.x, *self.bounds,
                    damping=self.damping, bound=bound,
                )  # fmt: skip
        except ValueError as exc:
            self.counts["errors"] += 1
            return self._hold(np.zeros(self.n), "holding", str(exc))
        u = act.u
        self.conditioning = {
            "condition": act.condition,
            "near_singular": act.near_singular,
            "bounded": act.bounded,
        }
        self.counts["near_singular"] += act.near_singular
        sides = None
        if held is not None:
            # pinned: held at a bound, or (when the law could not do without it) pushed
            sides = pinned(held, self.x, u, *self.bounds)
            self.counts["held_at_bounds"] += bool(held.any())
            self.at_bounds = {
                self.task[j]: "upper" if sides[j] > 0 else "lower" for j in np.flatnonzero(sides)
            }
        norm = float(np.linalg.norm(e))
        # converged relatively or within the sensors' noise, with hysteresis
        done = self.convergence.judge(e, self._sigma(), self.status == "converged")
        cut = blocked(self._law_from, self.x)
        if sides is not None and not sides.any() and cut.any():
            # pinned by a bound the box does not state (the beam's reach sphere, a joint
            # limit): the interface did not move these coordinates as the law asked
            sides = cut
        if sides is None:
            self._bound_probe.reset()
        elif (probe := self._bound_probe.step(sides, *self.bounds, norm, done)) is not None:
            j = int(np.flatnonzero(probe)[0])
            name = self.task[j]
            where = self.at_bounds.get(name) or (
                "the interface did not move it as asked: a bound it does not state"
            )
            why = f"pinned at a workspace bound: probing inwards on {name} ({where})"
            return self._emit(probe, "converging", why, "probes")
        self.status = "converged" if done else "converging"
        kept = set() if held is None else {self.task[j] for j in np.flatnonzero(held)}
        self.reason = self._reasons(act, kept, self.convergence.stalled(norm, done))
        self.counts["commands"] += 1
        self.last_u = u
        self._law_from = None if self.x is None else (self.x.copy(), u.copy())
        if self.x is not None:
            self.x_good = self.x.copy()  # every feature was measured here
        return u, self.status

    def _reasons(self, act, kept: set[str], stalled: int) -> str | None:
        """What the law's action is reported with: no progress, a near-singular Â, and
        the bounds it is held at (``kept``) or clipped by."""
        at = ", ".join(f"{k} ({v})" for k, v in self.at_bounds.items() if k in kept)
        clipped = ", ".join(f"{k} ({v})" for k, v in self.at_bounds.items() if k not in kept)
        reasons = []
        if stalled:
            reasons.append(f"no progress for {stalled} actions")
        if act.near_singular:
            reasons.append(
                f"Â is near-singular (condition number {act.condition:.3g})"
                + ("; the action is scaled down to the box" if act.bounded else "")
            )
        if at:
            reasons.append(
                f"at a workspace bound that the law would push beyond (held there, the "
                f"others solved without it): {at}"
            )
        if clipped:
            reasons.append(f"at a workspace bound that u pushes beyond (clipped): {clipped}")
        return "; ".join(reasons) or None

    def _lost(self, lost: list[str], why: str):
        """Hold while a feature is lost; after ``recover_after`` states, go back."""
        self._lost_for += 1
        gone = all(self.latest[n].reason == "sensor gone" for n in lost)
        if (
            gone  # a sensor being swapped says nothing about the pose: wait for the next
            or not self.recover_after
            or self._lost_for < self.recover_after
            or self.x_good is None
            or self.x is None
        ):
            return self._hold(np.zeros(self.n), "holding", f"lost {why}")
        back = self.x_good - self.x
        if not np.any(np.abs(back) > 1e-12):
            return self._hold(
                np.zeros(self.n),
                "holding",
                f"lost {why}; at the last pose where every feature was measured",
            )
        self.status = "recovering"
        self.reason = f"lost {why}; going back to the last pose where every feature was measured"
        self.counts["recovering"] += 1
        self.last_u, self._law_from = back, None
        return back, self.status

    def _sigma(self) -> np.ndarray:
        """The declared σ of each feature servoed (KeyError: one not measured yet)."""
        return self.book.sigma(self.features)

    def _tolerance_report(self) -> list[float] | None:
        try:
            return self.tolerances().tolist()
        except KeyError:  # a feature not measured yet
            return None

    def tolerances(self) -> np.ndarray:
        """The absolute test's |yᵢ − yᵢ*| per feature (:meth:`Convergence.tolerances`)."""
        return self.convergence.tolerances(self._sigma())

    # (the judge's state, as the report and the tests read it)
    e0_norm = property(lambda self: self.convergence.e0)
    converged_relative = property(lambda self: self.convergence.relative)
    within_tolerance = property(lambda self: self.convergence.within)

    def _emit(self, u, status: str, reason: str | None, counter: str):
        """Act with u: the status and reason it is reported with, counted in ``counter``."""
        self.status, self.reason = status, reason
        self.counts[counter] += 1
        self.last_u = u
        self._law_from = None
        return u, status

    def _hold(self, u, status, reason):
        return self._emit(u, status, reason, "holds")

    def report(self) -> dict[str, Any]:
        """The ``controller/state`` answer."""
        now = self.clock()
        y = self.y()
        return {
            "status": self.status,
            "reason": self.reason,
            "target": self.target.tolist(),
            "features": None if y is None else y.tolist(),
            "names": self.features,
            "error_norm": self.error_norm(),
            "initial_error_norm": self.e0_norm,
            "gains": self.gains(),
            "error_scale": self.scale.tolist(),
            "stale_after": self.stale_after,
            "stale_periods": self.stale_periods,
            "conflicts": self.conflicts(now),
            "converged_fraction": self.convergence.fraction,
            "converged_relative": self.converged_relative,
            "within_tolerance": self.within_tolerance,
            "tolerance": self._tolerance_report(),
            "u": self.last_u.tolist(),
            "recover_after": self.recover_after,
            "probe_after": self.probe_after,
            "explored": {self.task[j]: k for j, k in self.explorer.explored.items()},
            "unknown_columns": None
            if self.explorer.reported is None
            else [self.task[j] for j in self.explorer.reported],
            "tour": self.tour(),
            "pose": None if self.x is None else self.x.tolist(),
            "last_good_pose": None if self.x_good is None else self.x_good.tolist(),
            "at_bounds": dict(self.at_bounds),
            "conditioning": self.conditioning,
            "jacobian_method": self.A_method,
            "jacobian_age": None
            if self.A_wall is None or not math.isfinite(self.A_wall)
            else now - self.A_wall,
            "inputs": {
                n: {
                    "sensor": lt.sensor,
                    "t": lt.t,
                    "age": now - lt.wall,
                    "periods": None if self.state_seq is None else self.state_seq - lt.state_seq,
                    "lost": lt.value is None,
                }
                for n, lt in self.latest.items()
            },
            "counts": dict(self.counts),
        }


def _within_scale(name: str, y: np.ndarray, fs: FeatureSet) -> np.ndarray:
    """``y`` (a target of ``fs``) if every |yᵢ| / sᵢ <= MAX_SCALED; ValueError naming it."""
    with np.errstate(over="ignore", invalid="ignore"):
        far = ~(np.abs(y / np.asarray(fs.scale, dtype=float)) <= MAX_SCALED)
    if far.any():
        names = ", ".join(n for n, f in zip(fs.names, far, strict=True) if f)
        raise ValueError(
            f"{name}: {names} beyond {MAX_SCALED:g} times the feature's scale "
            f"({', '.join(f'{v:g}' for v in fs.scale)})"
        )
    return y
