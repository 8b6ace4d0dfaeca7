"""The distributed units' memory, on the beam itself: tour three regions, come back to
the first, and compare what each method knows of it then, against the true Jacobian.

    python bench/memory.py [--quick]

From home, the targets are the features of three poses actually reached (A, B, C: the
beam bent three ways, with ∂κ/∂p_x of about −155, −78 and −28 where home has −255),
then the sim restarts at home (as a restarted sim service does: the estimators keep
what they learned), then A again: the return to A is the same leg as the first visit,
from the same pose, so that its steps compare the models alone.  The units are the
beam's default, 5⁴ on its box (σ a quarter of the box).  For each method and seed:

- steps to within 5% of the error on each leg (median of the next 5 steps), every
  action counted (the controller's exploring probes too);
- on the return, before the robot moves: the relative error ‖Â(x_A) − A_true(x_A)‖ /
  ‖A_true(x_A)‖ of the Jacobian the method holds for region A: the units' own at x_A,
  the global methods' current one (learned last at C); A_true from sim's finite
  differences at the first visit's end;
- at the end of the visit to C, the error of what the method holds for C against C's
  own truth (C's Jacobian differs from A's by 1.1, relative: a global estimate that
  has learned C holds A no better);
- the oracle (the true Jacobian every step) gives each leg's steps with a perfect model
  (not a lower bound: the arm is redundant, and another Jacobian takes another path).

Two protocols.

**Servoing only**, from the scene's A0: the law alone teaches the models, and it
excites little: no method learns the regions (at C, errors of 1 and more), and a
global estimate's "held" A is near A's truth because it never learned C; its number
then depends on how long each leg dwells (Broyden's degrades while it stands
converged: 0.26 with legs of 35 steps, 0.44–0.48 with 100).  The scene's A0 is near
the truth at home, so the first visit is nearly the oracle's already, and a return
can save only a few steps.

**From scratch, with local observations**, the paper's claim: A0 = 0 (the controller
explores before it servos), and at each region, once its leg is over, the
controller's tour of that one pose (n orthogonal probes, out and back), the "local
sensory observations" the paper places its units after.  Every method then learns
each region, and a global estimate that learned C has let A go; the first visit
builds the model from nothing, and the return shows what was kept of it.

Writes bench/results/memory.json.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import one_core, progress, quick_arguments, table, write

one_core()
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sensorimotor.logic.loop import Loop, steps_to_within  # noqa: E402
from sensorimotor.sensors import SensorSpec  # noqa: E402

#: The tour: features of poses reached from home by these offsets (px, py, pz, pitch).
REGIONS = {
    "A": (-13.686, -0.489),  # home + (0.06, 0, 0.06, 0.3)
    "B": (-6.935, 0.307),  # home + (0.08, 0.05, -0.06, -0.3)
    "C": (0.289, -0.6),  # home + (-0.01, -0.05, 0.08, 0.45)
}
#: Then the sim restarts at home, and A again, along the first leg.
TOUR = ("A", "B", "C", "restart", "A")
METHODS = ("distributed", "combined", "broyden", "kalman", "oracle")


def relative_error(A, T, scale) -> float:
    s = np.asarray(scale)[:, None]  # compare in scaled features: rows weigh alike
    return float(np.linalg.norm((A - T) / s) / np.linalg.norm(T / s))


#: The local observations of the second protocol: at each region, once the leg is over,
#: the controller's tour of that one pose (n orthogonal probes of this fraction of the
#: box, out and back), then the law again; at most this many actions for it.
PROBE_AMPLITUDE, PROBE_ACTIONS = 0.05, 300


#: The two protocols (module notes): (name, from scratch and probed at each region).
PROTOCOLS = (("servo", False), ("scratch", True))


def tour(method: str, seed: int, steps: int, probe: bool = False, params=None) -> dict:
    """One method's tour; ``probe``: from A0 = 0, with a one-pose tour at each region."""
    sensors = [("tracker", SensorSpec(seed=seed), {})]
    A0 = "zeros" if probe else None
    with Loop("beam", sensors, method=method, params=params, A0=A0) as L:
        visits, x_a, truth_a, held, at_c = [], None, None, None, None
        for k, region in enumerate(TOUR):
            if region == "restart":
                L.restart()
                continue
            if k == len(TOUR) - 1 and method != "oracle":  # back home: what is held for A?
                held = relative_error(L.fusion.jacobian(x_a), truth_a, L.fusion.fscale)
            L.servo.set_target(REGIONS[region])
            start = len(L.errors)
            L.run(steps)
            visits.append(steps_to_within(L.errors, start))
            if k == 0:
                x_a, truth_a = L.scene.x_target.copy(), L.scene.ground_truth_jacobian()
            if probe and k < len(TOUR) - 1:
                L.servo.start_tour(poses=1, amplitude=PROBE_AMPLITUDE)
                for _ in range(PROBE_ACTIONS):
                    if L.servo.tour() is None:
                        break
                    L.step()
            if region == "C" and method != "oracle":  # what it learned of C, there
                A = L.fusion.jacobian(L.scene.x_target.copy())
                at_c = relative_error(A, L.scene.ground_truth_jacobian(), L.fusion.fscale)
        return {
            "method": method,
            "protocol": "scratch" if probe else "servo",
            "seed": seed,
            "steps": dict(
                zip([f"{r}{i}" for i, r in enumerate(TOUR) if r != "restart"], visits, strict=True)
            ),
            "first_visit": visits[0],
            "return": visits[-1],
            "held_error_at_A": held,
            "error_at_C": at_c,
            "final_x_distance_from_A": float(np.linalg.norm(L.scene.x_target - x_a)),
        }


def median(runs: list[dict], key: str) -> tuple[float | None, int]:
    """The median of ``key`` over the runs that have one, and how many have none."""
    v = [r[key] for r in runs if r[key] is not None]
    return (float(np.median(v)) if v else None), len(runs) - len(v)


def steps_cell(runs: list[dict], key: str) -> str:
    """A median number of steps, with the runs that never converged."""
    v, never = median(runs, key)
    return "never" if v is None else f"{v:.1f}" + (f" ({never} never)" if never else "")


def memory_claims(runs: list[dict], held: dict, scratch: bool) -> dict[str, bool]:
    """The issue's two claims of one protocol: ``held`` the median error of Â held for A
    per method, ``runs`` every run (the units' first visits and returns in them)."""
    units = [r for r in runs if r["method"] == "distributed"]
    first, back = [r["first_visit"] for r in units], [r["return"] for r in units]
    tag = " (from scratch, with local observations)" if scratch else ""
    return {
        "on the return the distributed units' Jacobian for A is nearer the truth than "
        f"Broyden's and Kalman's{tag}": held["distributed"] < min(held["broyden"], held["kalman"]),
        # (a visit that never converged counts against it)
        f"the distributed units' return to A takes fewer steps than their first visit{tag}": (
            bool(units) and None not in first + back and bool(np.median(back) < np.median(first))
        ),
    }


def summarise(runs: list[dict], seeds: int, probe: bool) -> tuple[str, dict]:
    """The table of one protocol's runs (medians over seeds), and its claims."""
    rows = []
    for method in METHODS:
        res = [r for r in runs if r["method"] == method]
        rows.append(
            [
                method,
                steps_cell(res, "first_visit"),
                steps_cell(res, "return"),
                median(res, "held_error_at_A")[0],
                median(res, "error_at_C")[0],
            ]
        )
    how = (
        f"from A0 = 0, with local observations (at each region, n probes of "
        f"{PROBE_AMPLITUDE:g} of the box, out and back)"
        if probe
        else "from the scene's A0, servoing only"
    )
    text = table(
        f"beam, tracker, {how}: the tour {' → '.join(TOUR)} from home (the sim restarts at "
        f"home before the return), {seeds} seeds (medians)",
        [
            "method",
            "steps, first visit to A",
            "steps, return to A",
            "error of Â held for A",
            "error of Â at C, at its visit's end",
        ],
        rows,
    )
    held = {r[0]: r[3] for r in rows}
    return text, memory_claims(runs, held, probe)


def main() -> int:
    quick, seeds = quick_arguments(__doc__)
    steps = 60 if quick else 100
    runs, tables, claims = [], [], {}
    for name, probe in PROTOCOLS:
        these = []
        for method in METHODS:
            for seed in seeds:
                progress(f"{name}: {method} seed {seed}")
                these.append(tour(method, seed, steps, probe))
        text, held = summarise(these, len(seeds), probe)
        runs += these
        tables.append(text)
        claims |= held
    for k, v in claims.items():
        print(f"  {k}: {'holds' if v else 'does NOT hold'}")
    write(
        "memory",
        {"seeds": len(seeds), "steps": steps, "runs": runs, "tables": tables, "targets": claims},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
