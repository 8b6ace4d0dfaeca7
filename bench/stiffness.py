"""The ultrasound's tissue stiffness over Zenoh, from a plain client: the paper's
structure-based estimator on the case it was written for.

    python bench/stiffness.py [--quick] [--mode lockstep|realtime]

Every service a process on this machine (sim, camera, force, ultrasound, estimator with
``--method parametric``, controller), servoing to the scene's default target.  This
client reads ``physical.stiffness`` from ``estimator/state`` and the truth −∂φ/∂p_z from
``sim/jacobian`` (the response through the position interface after one control
period), at the same moment, every ``EVERY`` seconds of sim time:

- nominal: the error once the controller first says it converged, and over the rest
  of ``SERVO`` seconds;
- doubled: ``sim/control {"op": "set", "params": {"tissue_stiffness": 2k}}``, then the
  sim seconds until the estimate is within 5% of the new truth and stays there for the
  rest of ``SERVO`` s.

Target (issue 11): within 5% at nominal; after the doubling, within 5% in under 60 s of
servoing.  Writes bench/results/stiffness.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import progress, table, write
from closed_loop import SENSORS, stack_for

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from sensorimotor.scenes import UltrasoundScene  # noqa: E402

SERVO = 60.0  # s of sim time in each phase
EVERY = 0.5  # s of sim time between readings
WITHIN = 0.05


def reading(s) -> dict:
    """The estimate and the truth now, with the sim time they were read at."""
    ok, est = s.query("estimator/state?format=json")
    ok2, truth = s.query("sim/jacobian?format=json")
    if not (ok and ok2):
        raise RuntimeError(f"no state: {est} {truth}")
    k_true = -float(np.asarray(truth["jacobian"])[1][2])
    phys = est.get("physical") or {}
    k = phys.get("stiffness")
    return {
        "t": float(truth["t"]),
        "k": k,
        "k_true": k_true,
        "error": None if k is None else k / k_true - 1.0,
        "k_sd": (est.get("physical_sd") or {}).get("stiffness"),
        "relocalised": est.get("counters", {}).get("relocalised"),
        "face_half_length": phys.get("face_half_length"),
    }


def servo_for(s, seconds: float, label: str) -> list[dict]:
    """Readings every EVERY s of sim time for ``seconds`` of it."""
    out = [reading(s)]
    t_end = out[0]["t"] + seconds
    while out[-1]["t"] < t_end:
        t_next = out[-1]["t"] + EVERY
        while True:
            r = reading(s)
            if r["t"] >= t_next:
                break
            time.sleep(0.02)
        out.append(r)
        if len(out) % 20 == 0:
            progress(f"{label}: {r['t'] - out[0]['t']:.0f}/{seconds:g} s, k̂ {r['k']:.0f}")
    return out


def converged(s, timeout: float = 120.0) -> None:
    """Until the controller says converged and the estimator knows every column: the
    structure-based model re-probes where the robot comes to rest away from where it
    probed (its slopes are local), and the controller converges again after."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ok, st = s.query("controller/state?format=json")
        ok2, est = s.query("estimator/state?format=json")
        if (
            ok
            and ok2
            and st["status"] == "converged"
            and est["counters"].get("relocalised", 0) > 0
            and not est["unknown_columns"]
        ):
            return
        time.sleep(0.1)
    raise RuntimeError(f"the controller did not converge in {timeout} s: {st}")


def settled_after(rows: list[dict], t0: float) -> float | None:
    """Sim seconds after t0 from which every reading is within WITHIN (None: never)."""
    for i, r in enumerate(rows):
        if all(x["error"] is not None and abs(x["error"]) <= WITHIN for x in rows[i:]):
            return r["t"] - t0
    return None


def run(seed: int, mode: str, servo: float) -> dict:
    s = stack_for(
        "ultrasound", mode, SENSORS["ultrasound"], "parametric", robot=f"k{seed}", seed=seed
    )
    try:
        converged(s)
        nominal = servo_for(s, servo, f"seed {seed} nominal")
        k2 = 2.0 * UltrasoundScene.PARAMS["tissue_stiffness"]
        body = json.dumps({"op": "set", "params": {"tissue_stiffness": k2}})
        ok, out = s.query("sim/control", body)
        if not ok:
            raise RuntimeError(f"sim/control refused the doubling: {out}")
        t0 = reading(s)["t"]
        doubled = servo_for(s, servo, f"seed {seed} doubled")
    finally:
        s.close()
    errs = [abs(r["error"]) for r in nominal if r["error"] is not None]
    return {
        "seed": seed,
        "nominal_first": nominal[0],
        "nominal_max_error": max(errs),
        "nominal_median_error": float(np.median(errs)),
        "doubled_within_after_s": settled_after(doubled, t0),
        "doubled_end": doubled[-1],
        "nominal": nominal,
        "doubled": doubled,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one run of 20 s per phase")
    ap.add_argument("--mode", default="lockstep", choices=("lockstep", "realtime"))
    a = ap.parse_args()
    runs = 1 if a.quick else 3
    servo = 20.0 if a.quick else SERVO
    results = [run(i, a.mode, servo) for i in range(runs)]

    def pct(v):
        return "—" if v is None else f"{100 * v:+.1f}%"

    def sd(r):
        return "—" if r["k_sd"] is None else f"{100 * r['k_sd'] / r['k']:.1f}%"

    rows = [
        [
            r["seed"],
            f"{r['nominal_first']['k']:.0f} / {r['nominal_first']['k_true']:.0f}",
            pct(r["nominal_first"]["error"]),
            sd(r["nominal_first"]),
            f"{100 * r['nominal_max_error']:.1f}%",
            "never" if (w := r["doubled_within_after_s"]) is None else f"{w:.1f}",
            f"{r['doubled_end']['k']:.0f} / {r['doubled_end']['k_true']:.0f}",
            pct(r["doubled_end"]["error"]),
            sd(r["doubled_end"]),
        ]
        for r in results
    ]
    text = table(
        f"Ultrasound stiffness over Zenoh ({a.mode}, parametric, {servo:g} s per phase)",
        [
            "run",
            "k̂ / truth at convergence",
            "error",
            "its sd",
            "max |error| nominal",
            "doubled: within 5% after (sim s)",
            "k̂ / truth at the end",
            "error",
            "its sd",
        ],
        rows,
    )
    targets = {
        "within 5% of the truth while servoing at nominal stiffness": all(
            r["nominal_max_error"] <= WITHIN for r in results
        ),
        "doubled: within 5% in under 60 s of servoing, and staying there": all(
            (w := r["doubled_within_after_s"]) is not None and w < 60.0 for r in results
        ),
    }
    for k, v in targets.items():
        print(f"{k}: {'met' if v else 'NOT met'}")
    met = all(targets.values())
    write(
        "stiffness",
        {
            "mode": a.mode,
            "servo_s": servo,
            "every_s": EVERY,
            "within": WITHIN,
            "met": met,
            "targets": targets,
            "runs": results,
            "table": text,
        },
    )


if __name__ == "__main__":
    main()
