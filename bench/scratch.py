"""From scratch over Zenoh, from a plain client: every scene's loop with the estimator
started from A0 = 0.

    python bench/scratch.py [--quick]

Every service a process on this machine, lockstep (sim, the scene's sensors, the
estimator with the method named, the controller), the estimator's A0 all zeros (its
setting ``A0``, from the environment).  The controller explores the columns the
estimator calls unknown, then servos to the scene's default target.  This client polls
``controller/state`` until ‖e‖/‖e₀‖ ≤ 5% in the median of 5 readings, or the controller
says converged in 5 readings running (a small e₀ is reached within the sensors' noise),
and reads:

- at the first reading within 5% (every ``POLL`` s; lockstep runs on meanwhile, so
  this is an upper bound), the controller's actions: commands, exploring probes and
  their returns, and holds (u = 0 while a feature or Â is missing or stale);
- once converged, robot states since the sim started (its ``seq``, from
  ``sim/jacobian``), and from ``estimator/state`` and ``sim/jacobian`` (the truth at the
  same pose): the
  relative error ‖Â − A‖/‖A‖, and the columns of A with an entry above 5% of its
  largest that Â still holds at exactly 0, its A0 (issue 11: none may).

Writes bench/results/scratch.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import progress, quick_arguments, table, write
from closed_loop import converged_then_read, stack_for

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from sensorimotor.scenes import scene_class  # noqa: E402

#: (scene, sensors, method): the Kalman extension on the planar arm and the beam, the
#: paper's distributed units on the beam, its structure-based model on the ultrasound.
CASES = [
    ("planar", ["tracker"], "kalman"),
    ("beam", ["camera"], "kalman"),
    ("beam", ["camera"], "distributed"),
    ("ultrasound", ["camera", "force", "ultrasound"], "parametric"),
]
TIMEOUT = 120.0  # wall seconds to converge
POLL = 0.05  # s between readings of controller/state (the loop runs on meanwhile)


def run(scene: str, sensors: list[str], method: str, robot: str) -> dict:
    cls = scene_class(scene)
    m, n = cls.feature_set().m, len(cls.task_names)
    zeros = json.dumps([[0.0] * n] * m)
    s = stack_for(
        scene, "lockstep", sensors, method, robot=robot, estimator_env={"SENSORIMOTOR_A0": zeros}
    )
    st, first, est, truth = converged_then_read(s, TIMEOUT, POLL)
    A, T = np.asarray(est["jacobian"], dtype=float), np.asarray(truth["jacobian"], dtype=float)
    big = np.abs(T) > 0.05 * np.abs(T).max()
    stuck = [cls.task_names[j] for j in range(n) if big[:, j].any() and not A[:, j].any()]
    out = {
        "scene": scene,
        "method": method,
        "converged": st is not None,
        "robot_states": truth.get("seq"),
        "A0_source": est.get("A0_source"),
        "relative_error": float(np.linalg.norm(A - T) / np.linalg.norm(T)),
        "columns_left_at_A0": stuck,
    }
    if st is not None:
        out |= {
            "commands": first["commands"],
            "explorations": first["explorations"],
            "holds": first["holds"],
            "explored": st.get("explored"),
            "final_ratio": st["error_norm"] / st["initial_error_norm"],
        }
    return out


def main() -> int:
    quick, _ = quick_arguments(__doc__, seeds=1, quick_seeds=1)
    cases = CASES[:1] if quick else CASES
    runs = []
    for i, (scene, sensors, method) in enumerate(cases):
        r = run(scene, sensors, method, robot=f"scratch{i}")
        progress(f"{scene} {method}: {r}")
        runs.append(r)
    rows = [
        [
            r["scene"],
            r["method"],
            "yes" if r["converged"] else "NO",
            r.get("commands", "–"),
            r.get("explorations", "–"),
            r.get("holds", "–"),
            r["robot_states"],
            r["relative_error"],
            ", ".join(r["columns_left_at_A0"]) or "none",
        ]
        for r in runs
    ]
    t = table(
        "from A0 = 0 over Zenoh (lockstep): the controller's actions at the first reading "
        "within 5% of e₀ (commands, exploring probes with their returns, holds); once "
        "converged, robot states since the sim started, and Â against the truth",
        [
            "scene",
            "method",
            "converged",
            "commands",
            "explorations",
            "holds",
            "robot states",
            "‖Â − A‖/‖A‖",
            "columns left at A0",
        ],
        rows,
    )
    targets = {
        "every scene converges from A0 = 0": all(r["converged"] for r in runs),
        "no column of A above 5% of its largest entry left at A0": all(
            not r["columns_left_at_A0"] for r in runs
        ),
    }
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'NOT met'}")
    write("scratch", {"quick": quick, "runs": runs, "targets": targets, "table": t})
    return 0 if all(targets.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
