"""Closed-loop benchmark: convergence, a relocated camera and a sensor swap, Broyden
against Kalman, in the deterministic in-process loop (the services' pieces).

    python bench/loop.py [--quick]

For each method and seed: steps until the error ‖y − y*‖ is within 5% of its initial
value (median of the next 5 steps; after an event, within 5% of the error it caused or
twice the steady error before it, whichever is larger), then after the camera orbits
0.3 rad about the beam (an announced relocation), then after camera → tracker; the
steady-state error and the Jacobian's relative error against the ground truth; and the
ultrasound scene.
Writes bench/results/loop.json.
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

from sensorimotor.logic.loop import Loop  # noqa: E402
from sensorimotor.sensors import SensorSpec  # noqa: E402


def jacobian_error(loop: Loop) -> float:
    A, T = loop.fusion.jacobian(), loop.scene.ground_truth_jacobian()
    s = loop.fusion.fscale[:, None]  # compare in scaled features: rows weigh alike
    return float(np.linalg.norm((A - T) / s) / np.linalg.norm(T / s))


def beam_run(method: str, seed: int, gain: float, phase: int) -> dict:
    spec = SensorSpec(seed=seed)
    with Loop("beam", [("camera", spec, {})], method=method, servo={"gain": gain}) as L:
        L.run(phase)
        first = L.steps_to_converge(0)
        pre = float(np.median(L.errors[phase - 20 : phase]))
        c = L.scene.backbone().mean(axis=0)
        L.sensor("camera").relocate({"rotate": [0.0, 0.0, 0.3], "about": c.tolist()})
        L.run(phase)
        floor = 2.0 * pre  # twice the steady error: the noise floor
        reloc = L.steps_to_converge(phase, floor=floor)
        jump_reloc = L.errors[phase]
        L.swap("camera", "tracker", SensorSpec(seed=seed + 100))
        L.run(phase)
        swap = L.steps_to_converge(2 * phase, floor=floor)
        return {
            "method": method,
            "seed": seed,
            "gain": gain,
            "initial_error": L.errors[0],
            "steps_initial": first,
            "steady_error": pre,
            "relocation_error": jump_reloc,
            "steps_relocation": reloc,
            "swap_error": L.errors[2 * phase],
            "steps_swap": swap,
            "final_error": float(np.median(L.errors[-20:])),
            "jacobian_error": jacobian_error(L),
            "inflations": L.fusion.inflations,
        }


def ultrasound_run(method: str, seed: int, gain: float, steps: int) -> dict:
    sensors = [
        (k, SensorSpec(seed=seed + i), {}) for i, k in enumerate(("camera", "force", "ultrasound"))
    ]
    with Loop("ultrasound", sensors, method=method, servo={"gain": gain}) as L:
        L.run(steps)
        return {
            "method": method,
            "seed": seed,
            "gain": gain,
            "initial_error": L.errors[0],
            "steps_initial": L.steps_to_converge(0),
            "final_ratio": float(np.median(L.errors[-20:]) / L.errors[0]),
            "jacobian_error": jacobian_error(L),
        }


METHODS = ("oracle", "broyden", "gradient", "kalman", "distributed", "combined", "parametric")


def methods_run(scene: str, method: str, seed: int, steps: int) -> dict:
    kinds = ("camera",) if scene == "beam" else ("camera", "force", "ultrasound")
    sensors = [(k, SensorSpec(seed=seed + i), {}) for i, k in enumerate(kinds)]
    with Loop(scene, sensors, method=method) as L:
        L.run(steps)
        tail = [e for e in L.errors[-20:] if e is not None]
        return {
            "scene": scene,
            "method": method,
            "seed": seed,
            "steps": L.steps_to_converge(0),
            # None: the loop ended holding, a feature lost (the probe left the slice)
            "final_ratio": float(np.median(tail) / L.errors[0]) if tail else None,
            "ended": L.statuses[-1],
            "reason": L.servo.reason,
        }


def mean(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None]
    return (float(np.mean(v)) if v else None), sum(r.get(key) is None for r in rows)


def main() -> int:
    quick, seeds = quick_arguments(__doc__)
    phase = 80 if quick else 120
    beam, us = [], []
    for gain in (0.3, 0.6):
        for method in ("broyden", "kalman"):
            for seed in seeds:
                progress(f"beam {method} gain {gain} seed {seed}")
                beam.append(beam_run(method, seed, gain, phase))
            for seed in seeds:
                progress(f"ultrasound {method} gain {gain} seed {seed}")
                us.append(ultrasound_run(method, seed, gain, phase))
    rows = []
    for gain in (0.3, 0.6):
        for method in ("broyden", "kalman"):
            sel = [r for r in beam if r["method"] == method and r["gain"] == gain]
            cells = [method, gain]
            for key in ("steps_initial", "steps_relocation", "steps_swap"):
                m, miss = mean(sel, key)
                cells.append(
                    "never" if m is None else f"{m:.1f}" + (f" ({miss} never)" if miss else "")
                )
            cells += [mean(sel, "steady_error")[0], mean(sel, "jacobian_error")[0]]
            rows.append(cells)
    ideal = {g: float(np.log(0.05) / np.log(1 - g)) for g in (0.3, 0.6)}
    t_beam = table(
        f"beam, camera: mean steps to within 5% of the error (ideal exact-Jacobian steps: "
        f"{ideal[0.3]:.1f} at λ=0.3, {ideal[0.6]:.1f} at λ=0.6), {len(seeds)} seeds",
        ["method", "λ", "initial", "relocated", "swapped", "steady ‖e‖", "‖Â−A‖/‖A‖"],
        rows,
    )
    rows = []
    for gain in (0.3, 0.6):
        for method in ("broyden", "kalman"):
            sel = [r for r in us if r["method"] == method and r["gain"] == gain]
            m, miss = mean(sel, "steps_initial")
            rows.append(
                [
                    method,
                    gain,
                    "never" if m is None else f"{m:.1f}",
                    mean(sel, "final_ratio")[0],
                    mean(sel, "jacobian_error")[0],
                ]
            )
    t_us = table(
        "ultrasound, camera + force + ultrasound: steps to within 5%",
        ["method", "λ", "steps", "final ‖e‖/‖e0‖", "‖Â−A‖/‖A‖"],
        rows,
    )
    every = []
    for scene in ("beam", "ultrasound"):
        for method in METHODS:
            for seed in seeds:
                progress(f"{scene} {method} seed {seed}")
                every.append(methods_run(scene, method, seed, phase))
    rows, ratios = [], {}
    for scene in ("beam", "ultrasound"):
        of_scene = [r for r in every if r["scene"] == scene]
        oracle = mean([r for r in of_scene if r["method"] == "oracle"], "steps")[0]
        for method in METHODS:
            sel = [r for r in of_scene if r["method"] == method]
            m, miss = mean(sel, "steps")
            ratio = None if m is None or not oracle else m / oracle
            ratios[f"{scene}/{method}"] = ratio
            steps = "never" if m is None else f"{m:.1f}" + (f" ({miss} never)" if miss else "")
            rows.append(
                [
                    scene,
                    method,
                    steps,
                    "—" if ratio is None else f"{ratio:.2f}",
                    mean(sel, "final_ratio")[0],
                ]
            )
    t_every = table(
        "every method from the crude A0, λ=0.3: steps to within 5% (oracle: true Jacobian)",
        ["scene", "method", "steps", "× oracle", "final ‖e‖/‖e0‖"],
        rows,
    )
    met = all(
        ratios[f"{sc}/kalman"] is not None and ratios[f"{sc}/kalman"] <= 1.4
        for sc in ("beam", "ultrasound")
    )
    write(
        "loop",
        {
            "phase": phase,
            "seeds": len(seeds),
            "ideal_steps": ideal,
            "beam": beam,
            "ultrasound": us,
            "methods": every,
            "steps_over_oracle": ratios,
            "kalman_within_1_4x_oracle": met,
            "tables": [t_beam, t_us, t_every],
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
