"""Camera pipeline benchmark: render, deproject, fit, on one core.

    python bench/camera.py [--quick]

For each scene and resolution (320×240, 640×480): the time of each stage of the depth
camera sensor (MuJoCo's headless renderer, EGL unless MUJOCO_GL says otherwise) and the
whole sample's rate, with the accuracy against the scene's true features on the same
shapes.  Target: >= 100 Hz at 320×240.  Writes bench/results/camera.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import one_core, progress, table, write

one_core()
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sensorimotor.logic.loop import world_state  # noqa: E402
from sensorimotor.perception import depth as depthcam  # noqa: E402
from sensorimotor.scenes import make_scene  # noqa: E402
from sensorimotor.sensors import SensorSpec, make_sensor  # noqa: E402

TARGET_HZ = 100.0


def worlds(scene: str, count: int, seed: int = 3):
    """Decoded world states of ``count`` random poses, with the true features."""
    sc = make_scene(scene)
    rng = np.random.default_rng(seed)
    scale = np.array([0.04, 0.06, 0.07, 0.5] if scene == "beam" else [0, 0, 0, 0.1, 0.1, 0.1])
    out = []
    for i in range(count):
        sc.reset()
        goal = rng.uniform(-1, 1, sc.n) * scale
        for _ in range(12):
            sc.command(np.clip(goal - (sc.x_target - sc._home_x), -sc._max_step, sc._max_step))
            sc.step()
        msg = world_state(sc, seq=i + 1, source="bench")
        out.append((msg, sc.features()))
    return out


def measure(scene: str, width: int, height: int, states, repeats: int) -> dict:
    cam = make_sensor("camera", scene, SensorSpec(noise=[0.0]), width=width, height=height)
    try:
        stage = {"render": [], "deproject": [], "fit": [], "sample": []}
        errors = []
        for _ in range(repeats):
            for world, truth in states:
                cam.mirror.apply(world)
                t0 = time.perf_counter()
                depth = cam.render()
                t1 = time.perf_counter()
                depthcam.deproject(depth, depth < cam._far, cam._rays)
                t2 = time.perf_counter()
                y = cam.measure()  # renders again: the fit's time is measure − render − deproject
                t3 = time.perf_counter()
                stage["render"].append(t1 - t0)
                stage["deproject"].append(t2 - t1)
                stage["sample"].append(t3 - t2)
                errors.append(np.abs(y - (truth[:2] if scene == "beam" else truth[2:])))
        r, d, s = (np.median(stage[k]) for k in ("render", "deproject", "sample"))
        return {
            "scene": scene,
            "width": width,
            "height": height,
            "render_ms": 1e3 * r,
            "deproject_ms": 1e3 * d,
            "fit_ms": 1e3 * max(s - r - d, 0.0),
            "sample_ms": 1e3 * s,
            "rate_hz": 1.0 / s,
            "mean_abs_error": np.mean(errors, axis=0).tolist(),
            "max_abs_error": np.max(errors, axis=0).tolist(),
            "gl": os.environ.get("MUJOCO_GL"),
        }
    finally:
        cam.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer shapes and repeats")
    a = ap.parse_args()
    count, repeats = (4, 3) if a.quick else (12, 10)
    rows = []
    for scene in ("beam", "ultrasound"):
        progress(f"{scene}: {count} poses")
        states = worlds(scene, count)
        for w, h in ((320, 240), (640, 480)):
            progress(f"{scene} {w}×{h}")
            rows.append(measure(scene, w, h, states, repeats))
    table(
        f"camera pipeline, one core, MUJOCO_GL={os.environ['MUJOCO_GL']} (median ms)",
        ["scene", "size", "render", "deproject", "fit", "sample", "Hz", "mean |err|", "ok"],
        [
            [
                r["scene"],
                f"{r['width']}×{r['height']}",
                r["render_ms"],
                r["deproject_ms"],
                r["fit_ms"],
                r["sample_ms"],
                r["rate_hz"],
                " ".join(f"{e:.3g}" for e in r["mean_abs_error"]),
                "yes" if r["rate_hz"] >= TARGET_HZ or r["width"] != 320 else "NO",
            ]
            for r in rows
        ],
    )
    met = all(r["rate_hz"] >= TARGET_HZ for r in rows if r["width"] == 320)
    write("camera", {"target_hz_320x240": TARGET_HZ, "target_met": met, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
