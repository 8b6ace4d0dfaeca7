"""The table of defaults: the library classes and the services' settings both read it,
so the in-process loop, the benchmarks and the stack run the same controller and estimator.

Namespaced by what they configure.  The estimator's pairing (``stale_after`` to
``announced_only``) is not here: it is a frozen section of its own,
:class:`~sensorimotor.logic.fusion.Pairing`, with its defaults and checks, which the
service's settings of those names default to and a recording's settings rebuild.  A
scene's own facts (its A0, priors, target, error scale) are not here either: they live
with the scene (:mod:`sensorimotor.scenes`).

Conventions, one each:

- ``limit`` (the saturation of the scaled feature error): a number > 0, or ``0`` for no
  saturation, in every place it is set (settings file, environment, command line, a
  ``controller/control`` request, :class:`~sensorimotor.logic.servo.Servo`); a request
  that leaves a gain out leaves it unchanged.
- ``damping`` μ of damped least squares is 1e-3, in feature units per task unit.  The
  scenes' Jacobians have singular values from about 1 (θ per metre) to thousands (pixels
  per metre), so μ² = 1e-6 changes the law by at most 1e-6 relative wherever Â is
  well-conditioned, and where Â is singular (a column never excited, a rank-deficient
  A0) the action stays finite and small instead of the exact pseudo-inverse refusing.
  The stack has run 1e-3 from the start; the library's Servo defaulted to 0 (exact),
  so the in-process loop and the stack differed.  Now both use 1e-3.
"""

from __future__ import annotations

#: The sim: :class:`~sensorimotor.scenes.Scene` and the sim service.
SIM = {
    "mode": "lockstep",  # or realtime
    "control_period": 0.05,  # s of physics per command (a whole number of time steps)
    "command_timeout": 0.5,  # s without a command before a realtime sim holds
    "republish": 0.5,  # s between re-publications of an idle lockstep sim's state
    "speed": 1.0,  # realtime pacing: sim seconds per wall second (0: unpaced)
}

#: The controller: :class:`~sensorimotor.logic.servo.Servo` and the controller service.
CONTROLLER = {
    "gain": 0.3,  # λ
    "limit": 1.0,  # saturation of the scaled error; 0: none
    "damping": 1e-3,  # μ of damped least squares (see above)
    "stale_after": 1.0,  # s: features or Jacobian older than this hold the robot (wall)
    "stale_periods": 3,  # control periods (robot states) after which they hold it too
    "converged_fraction": 0.05,  # ‖e‖/‖e₀‖ below which the status is converged
    "stall_after": 40,  # actions without 1% progress before the reason says so
    "recover_after": 10,  # robot states with a feature lost before going back
    "probe_after": 10,  # actions pinned at a bound without progress before a probe
    "probe_fraction": 0.05,  # the probe's step, a fraction of the box width
    "explore_fraction": 0.04,  # an unknown column's probe, a fraction of the box width
    "explore_tries": 3,  # probes of one column (doubling) before it counts as zero
    "explore_wait": 10,  # actions between rounds of probes, for the estimate to catch up
    "lockstep_wait": 0.5,  # s to wait for features of the latest state (lockstep)
    "realtime_wait": 0.02,  # ... (realtime)
    # a sensor's features count only once it holds its liveliness token (in process, with
    # no bus, a Servo is built with False: a sensor that sends is a sensor)
    "announced_only": True,
}

#: The estimator: :class:`~sensorimotor.logic.fusion.Fusion` and the estimator service.
ESTIMATOR = {
    "method": "kalman",
    # (the pairing's settings, stale_after to announced_only: logic.fusion.Pairing)
    "heartbeat": 0.2,  # s between Jacobian publications while nothing updates (and no state)
    "snapshot_every": 5.0,  # s between snapshots
}

#: Each estimation method's own parameters (``min_step`` comes from the scene's priors,
#: ``P0`` and ``process_noise`` of the Kalman method too, and the units' ``grid``).
METHODS = {
    "broyden": {"gain": 0.3},
    "gradient": {"rate": 0.5},
    "kalman": {
        "order": 1,
        "inflate_after": 3,
        "gate_probability": 0.9999,
        "feature_process_noise": 0.0,
    },
    "distributed": {"rate": 0.5},
    "combined": {"rate": 0.5, "instant_weight": 1.0},
    "parametric": {"solver": "rls", "rate": 1.0, "window": 50},
}
