"""The ultrasound's ω loop over Zenoh, with the paper's structure-based model: m = 5
(μ, φ, and ω_x, ω_y, ω_z, the probe's 3-D orientation in the phantom's frame from the
depth camera's point cloud), n = 6.

    python bench/omega.py [--quick] [--runs N]

Each run a fresh lockstep stack (sim, camera with ``output=orientation``, force,
ultrasound, estimator ``--method parametric``, controller), servoing to the feature
set's default target from the scene's start, with its own sensor noise seeds.  Once
converged (``LocalStack.wait_converged``: 5% of e₀, or the controller's converged, in
5 readings running), this client reads:

- the sim seconds it took, and the controller's commands and exploring actions then;
- the estimator's covariance inflations (a model that took a probe for a change of the
  world: the mixed-state pairing that issue 11's ω loop found inflated 108 times);
- ``physical`` and its ``physical_sd``: the stiffness against the sim's truth
  −∂φ/∂p_z (``sim/jacobian``, read at the same moment), the inclusion's offset across
  the image, and the phantom's rotation from the task frame (``body_rotation_*``; the
  truth is 0: the phantom sits square in the world, and the camera's calibration is
  exact).
- the coordinates whose slopes are re-opened at that moment (``unknown_columns``): the
  robot came to rest away from where they were probed (``Parametric._relocalise``), so
  their variance is back at P0 until the controller probes them here, and the sds of
  what they stand for are the prior's (7400 N/m for the stiffness, 2.7-6 rad for the body
  rotation) while the values are the last pose's.  The stiffness's sd is the prior's
  exactly when p_z is re-opened; the rotation's sds are of radians exactly when one of
  r_x, r_y, r_z is (its column of ∂ω/∂r fixes the rotation about the other two axes).

Writes bench/results/omega.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import progress, quick_arguments, table, write
from closed_loop import SENSORS, converged_then_read, stack_for

TIMEOUT = 120.0  # wall seconds to converge
ROTATIONS = ("body_rotation_x", "body_rotation_y", "body_rotation_z")


def run(seed: int) -> dict:
    t0 = time.monotonic()
    s = stack_for(
        "ultrasound",
        "lockstep",
        SENSORS["ultrasound"],
        "parametric",
        robot=f"omega{seed}",
        seed=seed,
        sensor_args={"camera": ["--option", "output=orientation"]},
    )
    st, first, est, truth = converged_then_read(s, TIMEOUT, 0.05)
    phys, sd = est.get("physical") or {}, est.get("physical_sd") or {}
    k_true = -float(np.asarray(truth["jacobian"])[1][2])
    k = phys.get("stiffness")
    return {
        "seed": seed,
        "converged": st is not None,
        "features": est.get("features"),
        "sim_s": None if st is None else float(truth["t"]),
        "commands": None if first is None else first.get("commands"),
        "explorations": None if first is None else first.get("explorations"),
        "inflations": est.get("inflations"),
        # coordinates whose slopes re-opened where the robot came to rest (their P back
        # to P0, to be probed there: the sds of what they stand for are the prior's)
        "relocalised": (est.get("counters") or {}).get("relocalised"),
        "unknown_columns": est.get("unknown_columns"),
        "stiffness": k,
        "stiffness_sd": sd.get("stiffness"),
        "stiffness_true": k_true,
        "stiffness_error": None if k is None else k / k_true - 1.0,
        "inclusion_offset": phys.get("inclusion_offset"),
        "inclusion_offset_sd": sd.get("inclusion_offset"),
        "body_rotation": [phys.get(r) for r in ROTATIONS],
        "body_rotation_sd": [sd.get(r) for r in ROTATIONS],
        "wall_s": time.monotonic() - t0,
    }


def fmt(v, sd=None, scale=1.0, digits=3) -> str:
    if v is None:
        return "–"
    out = f"{v * scale:.{digits}f}"
    return out if sd is None else f"{out} ± {sd * scale:.{digits}f}"


def main(argv=None) -> int:
    _, seeds = quick_arguments(__doc__, seeds=8, quick_seeds=2, runs=True, argv=argv)
    runs = []
    for seed in seeds:
        progress(f"the ω loop over Zenoh, run {seed + 1}")
        runs.append(run(seed))
    rows = [
        [
            r["seed"],
            "yes" if r["converged"] else "NO",
            fmt(r["sim_s"], digits=2),
            f"{r['commands']} + {r['explorations']}" if r["converged"] else "–",
            r["inflations"],
            f"{fmt(r['stiffness'], r['stiffness_sd'], digits=0)} "
            f"({fmt(r['stiffness_true'], digits=0)})",
            fmt(r["inclusion_offset"], r["inclusion_offset_sd"], 1e3, 2),
            ", ".join(
                fmt(v, d, digits=2)
                for v, d in zip(r["body_rotation"], r["body_rotation_sd"], strict=True)
            ),
            ", ".join(r["unknown_columns"] or []) or "none",
        ]
        for r in runs
    ]
    text = table(
        "the ultrasound's ω loop over Zenoh (lockstep; m = 5: μ, φ, ω_x, ω_y, ω_z; "
        "structure-based), from the scene's start to converged",
        [
            "seed",
            "converged",
            "sim s",
            "commands + exploring",
            "inflations",
            "stiffness ± sd, N/m (truth)",
            "inclusion offset ± sd, mm",
            "body rotation x, y, z ± sd, rad (truth 0)",
            "re-opened, to probe",
        ],
        rows,
    )
    done = [r for r in runs if r["converged"]]
    targets = {
        "every run converges on all five features": len(done) == len(runs)
        and all(len(r["features"] or []) == 5 for r in runs),
        "the stiffness is within 5% of the truth in every converged run": bool(done)
        and all(
            r["stiffness_error"] is not None and abs(r["stiffness_error"]) <= 0.05 for r in done
        ),
    }
    for k, v in targets.items():
        print(f"  {k}: {'holds' if v else 'does NOT hold'}")
    write("omega", {"runs": runs, "tables": [text], "targets": targets})
    return 0


if __name__ == "__main__":
    sys.exit(main())
