"""Claim 9, case 2: the ultrasound task (μ, φ, ω) with the structure-based model learned
online: the tissue's stiffness, the inclusion's location, the image scale and the
orientation offset.

The probe on soft tissue in MuJoCo, measured by the three sensor services' pipelines
(the B-mode image's μ with speckle, the wrist force/torque sensor's φ, the depth
camera's ω through its calibration), the controller and the estimator as the stack runs
them, the parametric model y = L(x)π starting from Â = 0.  Targets: (μ, φ, ω) at random
poses reached through the position interface, 60% of the box about home.

The oracle runs at the same gain and at its best, tuned on the tuning seeds.
Convergence: the true (simulator) error ‖(y − y*)/s‖ within :data:`BOUND` for 5 steps
(s = 10 px, 2 N, 0.05 rad).  The recovered parameters are compared at the end of each
run with the truth there: the stiffness with −∂φ/∂p_z and the image scale with
−∂μ/∂p_x (the sim's finite differences over one control period), the inclusion's offset
with its true image location, the orientation offset with ω at the home orientation.
"""

from __future__ import annotations

import numpy as np

from experiments._common import (
    Context,
    Number,
    Result,
    case_panel,
    pyplot,
    save_figure,
    settled,
    spread,
)
from experiments._scenes import against_oracle, true_features
from sensorimotor import defaults
from sensorimotor.scenes import UltrasoundScene, make_scene

NUMBER, SLUG = 9, "09-ultrasound"
CLAIM = (
    "Case 2: the ultrasound task (μ, φ, ω) with online stiffness, feature location and transforms."
)
BOUND = 0.5  # scaled: 5 px, 1 N, 0.025 rad
GAIN = defaults.CONTROLLER["gain"]
ORACLE_GAINS = (0.3, 0.5, 0.7, 1.0)
SENSORS = ["camera", "force", "ultrasound"]
PARAMS = ("stiffness", "image_scale", "inclusion_offset", "omega_offset")
UNITS = {"stiffness": "N/m", "image_scale": "px/m", "inclusion_offset": "m", "omega_offset": "rad"}


def truth(L) -> dict:
    """What the structure's parameters stand for, from the simulator, at the end."""
    sc = L.scene
    A = sc.ground_truth_jacobian()
    y = true_features(sc)
    img = UltrasoundScene.image
    home = make_scene("ultrasound")
    return {
        "stiffness": float(-A[1, 2]),
        "image_scale": float(-A[0, 0]),
        "inclusion_offset": float((y[0] - 0.5 * img.width_px) * img.pixel_m),
        "omega_offset": float(true_features(home)[2]),
    }


def run(ctx: Context) -> Result:
    steps = ctx.pick(150, 80)
    tune_steps = ctx.pick(100, 60)
    best, runs = against_oracle(
        ctx,
        "ultrasound",
        SENSORS,
        "parametric",
        "parametric, from Â = 0",
        BOUND,
        steps,
        tune_steps,
        ORACLE_GAINS,
        GAIN,
        truth=truth,
    )
    names = list(runs)
    conv = {k: spread([settled(r["errors"], BOUND) for r in runs[k]]) for k in names}
    floor = spread(
        [
            np.median(r["errors"][-30:])
            for r in runs[names[1]]
            if settled(r["errors"], BOUND) is not None
        ]
    )
    # the targets the oracle itself reaches: the rest are out of the law's reach
    reachable = [settled(r["errors"], BOUND) is not None for r in runs[names[1]]]
    est = runs[names[0]]
    rel = {p: [] for p in PARAMS}
    for r in est:
        got, true = r["report"].get("physical", {}), r["truth"]
        for p in PARAMS:
            if p in got:
                if p in ("stiffness", "image_scale"):
                    rel[p].append(got[p] / true[p] - 1.0)
                else:
                    rel[p].append(got[p] - true[p])
    err = {p: spread(np.abs(rel[p])) for p in PARAMS}

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), gridspec_kw={"width_ratios": [2, 1, 1]})
    case_panel(
        axes[0],
        runs,
        conv,
        BOUND,
        floor["median"],
        "true ‖(y − y*)/s‖ (μ/10 px, φ/2 N, ω/0.05 rad)",
    )
    for ax, group, ylabel in (
        (axes[1], ("stiffness", "image_scale"), "estimate / truth − 1 (%)"),
        (axes[2], ("inclusion_offset", "omega_offset"), "estimate − truth (mm, mrad)"),
    ):
        labels = {
            "stiffness": "stiffness k",
            "image_scale": "image scale",
            "inclusion_offset": "inclusion\noffset (mm)",
            "omega_offset": "ω offset\n(mrad)",
        }
        ax.boxplot(
            [100 * np.array(rel[p]) if ax is axes[1] else 1e3 * np.array(rel[p]) for p in group],
            tick_labels=[labels[p] for p in group],
        )
        ax.axhline(0, color="k", lw=0.8)
        ax.set(ylabel=ylabel, title="recovered, at the end of each run")
    figure = save_figure(fig, ctx.figure_path(SLUG))

    n_seeds = len(ctx.report_seeds)
    d, o, ob = (conv[n] for n in names)
    reached_of_reachable = sum(
        settled(r["errors"], BOUND) is not None for r, ok in zip(est, reachable, strict=True) if ok
    )
    numbers = {
        "steps_parametric": Number(
            d["median"], "steps", "parametric from Â = 0: steps (median)", (1, steps)
        ),
        "reached_parametric": Number(
            d["n"], "targets", "parametric: targets reached", (0, n_seeds)
        ),
        "reached_oracle": Number(
            o["n"], "targets", f"oracle at λ = {GAIN:g}: targets reached", (0, n_seeds)
        ),
        "steps_oracle": Number(o["median"], "steps", f"oracle at λ = {GAIN:g}", (1, steps)),
        "steps_oracle_best": Number(ob["median"], "steps", f"oracle at λ = {best:g}", (1, steps)),
        "oracle_best_gain": Number(best, "", "the oracle's best gain (tuning seeds)", (0.3, 1)),
        "floor": Number(
            floor["median"], "", "noise floor: the oracle's true error at rest", (0, BOUND)
        ),
    }
    for p in PARAMS:
        numbers[f"error_{p}"] = Number(
            err[p]["median"],
            "" if p in ("stiffness", "image_scale") else UNITS[p],
            f"|{p} − truth|"
            + (" / truth" if p in ("stiffness", "image_scale") else "")
            + " (median)",
            (0, 10),
        )
    criteria = [
        (
            f"from Â = 0 the model reaches {reached_of_reachable} of the {sum(reachable)} "
            f"targets the oracle reaches (true error ≤ {BOUND:g}; floor "
            f"{floor['median'] or float('nan'):.2g}), median {d['median']} steps against "
            f"the oracle's {o['median']} at the same gain and {ob['median']} at λ = {best:g}",
            reached_of_reachable >= 0.9 * sum(reachable) and sum(reachable) > 0,
        ),
        (
            f"the stiffness is recovered within 20% (median |error| "
            f"{100 * err['stiffness']['median']:.0f}%, IQR "
            f"{100 * err['stiffness']['q1']:.0f}–{100 * err['stiffness']['q3']:.0f}%)",
            err["stiffness"]["median"] is not None and err["stiffness"]["median"] < 0.2,
        ),
        (
            f"the image scale within 20% ({100 * err['image_scale']['median']:.0f}%), the "
            f"inclusion's offset within 2 mm ({1e3 * err['inclusion_offset']['median']:.2f} "
            f"mm), the orientation offset within 20 mrad "
            f"({1e3 * err['omega_offset']['median']:.1f} mrad)",
            err["image_scale"]["median"] < 0.2
            and err["inclusion_offset"]["median"] < 2e-3
            and err["omega_offset"]["median"] < 0.02,
        ),
    ]
    why = []
    if not criteria[1][1]:
        why.append(
            "The servo's own motions are what the model learns from: once converged the "
            "probe barely moves along p_z, so Hooke's slope rests on the approach alone, and "
            f"a window of {defaults.METHODS['parametric']['window']} samples of millimetre "
            f"presses with {UltrasoundScene.sensors['force']().noise[0]:g} N of force noise "
            "leaves it loose. Claim 6 excites it on purpose and gets nearer."
        )
    if not criteria[2][1]:
        why.append(
            "The image scale comes out "
            + ("over" if np.median(rel["image_scale"]) > 0 else "under")
            + "-estimated; why is not established here (the same window sees little "
            "lateral motion once converged, and μ's speckle is Rayleigh, not Gaussian)."
        )
    if not criteria[0][1]:
        why.append("Targets the oracle reaches and the model does not are a defect to find.")
    why = " ".join(why)
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="ultrasound probe (n = 6, m = 3: μ, φ, ω), MuJoCo, three sensors",
        method=(
            f"the stack's loop in process (ultrasound, force and camera → estimator → "
            f"controller), λ = {GAIN:g}, the parametric model from Â = 0 with the "
            f"library's defaults; oracle gain tuned over {list(ORACLE_GAINS)} on seeds "
            f"{list(ctx.tune_seeds)}; {n_seeds} report seeds; bound {BOUND:g} (scaled)"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
        extra={"oracle_best_gain": best, "parameter_errors": rel},
    )
