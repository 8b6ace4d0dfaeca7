"""The distributed units' memory, on the beam itself: tour three regions, come back to
the first, and compare what each method knows of it then, against the true Jacobian.

    python bench/memory.py [--quick]

From home, the targets are the features of three poses actually reached (A, B, C: the
beam bent three ways, with ∂κ/∂p_x of about −155, −78 and −28 where home has −255),
then the sim restarts at home (as a restarted sim service does: the estimators keep
what they learned), then A again: the return to A is the same leg as the first visit,
from the same pose, so that its steps compare the models alone.  (A return from C is a
longer path in feature space, 26 → 28 steps with the units and more with any model; a
return from "home" reached by servoing starts from another pose of the redundant arm,
and saved the true model 3 steps as well.)
For each method and seed:

- steps to within 5% of the error on each leg (median of the next 5 steps);
- on the return, before the robot moves: the relative error ‖Â(x_A) − A_true(x_A)‖ /
  ‖A_true(x_A)‖ of the Jacobian the method holds for region A: the units' own at x_A,
  the global methods' current one (learned last at C); A_true from sim's finite
  differences at the first visit's end;
- the oracle (the true Jacobian every step) gives each leg's steps with a perfect model.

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


def tour(method: str, seed: int, steps: int) -> dict:
    with Loop("beam", [("tracker", SensorSpec(seed=seed), {})], method=method) as L:
        visits, x_a, truth_a, held = [], None, None, None
        for k, region in enumerate(TOUR):
            if region == "restart":
                L.restart()
                continue
            if k == len(TOUR) - 1 and method != "oracle":  # back home: what is held for A?
                f = L.fusion
                if f.estimator.needs_x:
                    A = np.array(f.estimator.jacobian_at(x_a)) * f.fscale[:, None]
                else:
                    A = f.jacobian()
                held = relative_error(A, truth_a, f.fscale)
            L.servo.set_target(REGIONS[region])
            start = len(L.errors)
            L.run(steps)
            visits.append(steps_to_within(L.errors, start))
            if k == 0:
                x_a, truth_a = L.scene.x_target.copy(), L.scene.ground_truth_jacobian()
        return {
            "method": method,
            "seed": seed,
            "steps": dict(
                zip([f"{r}{i}" for i, r in enumerate(TOUR) if r != "restart"], visits, strict=True)
            ),
            "first_visit": visits[0],
            "return": visits[-1],
            "held_error_at_A": held,
            "final_x_distance_from_A": float(np.linalg.norm(L.scene.x_target - x_a)),
        }


def main() -> int:
    quick, seeds = quick_arguments(__doc__)
    steps = 60 if quick else 100
    rows, runs = [], []
    for method in METHODS:
        res = []
        for seed in seeds:
            progress(f"{method} seed {seed}")
            res.append(tour(method, seed, steps))
        runs += res

        def med(key, res=res):
            v = [r[key] for r in res if r[key] is not None]
            return (float(np.median(v)) if v else None), sum(r[key] is None for r in res)

        first, f_miss = med("first_visit")
        back, b_miss = med("return")
        held = med("held_error_at_A")[0]

        def cell(v, miss):
            return "never" if v is None else f"{v:.1f}" + (f" ({miss} never)" if miss else "")

        rows.append([method, cell(first, f_miss), cell(back, b_miss), held])
    text = table(
        f"beam, tracker: the tour {' → '.join(TOUR)} from home (the sim restarts at home "
        f"before the return), {len(seeds)} seeds (medians)",
        ["method", "steps, first visit to A", "steps, return to A", "error of Â held for A"],
        rows,
    )
    by = {r[0]: r for r in rows}
    first, back = (
        float(np.median([r[k] for r in runs if r["method"] == "distributed" and r[k] is not None]))
        for k in ("first_visit", "return")
    )
    claims = {
        "on the return the distributed units' Jacobian for A is nearer the truth than "
        "Broyden's and Kalman's": by["distributed"][3] < min(by["broyden"][3], by["kalman"][3]),
        "the distributed units' return to A takes fewer steps than their first visit": back < first,
    }
    for k, v in claims.items():
        print(f"  {k}: {'holds' if v else 'does NOT hold'}")
    write(
        "memory",
        {"seeds": len(seeds), "steps": steps, "runs": runs, "tables": [text], "targets": claims},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
