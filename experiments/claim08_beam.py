"""Claim 8, case 1: the beam's shape (κ, θ) servoed with distributed estimation, from
scratch.

The beam in MuJoCo seen by its depth camera (the camera service's pipeline: depth
image → backbone → κ, θ), the controller and the estimator as the stack runs them
(:class:`~sensorimotor.logic.loop.Loop`), the distributed units starting from Â = 0:
no model at all.  The servo explores the unknown columns itself (its orthogonal probes)
and then servos.  Targets are the (κ, θ) of random poses reached through the position
interface (reachable by construction), 60% of the box about home.

The oracle (the sim's true Jacobian every step) runs at the same gain and at its own
best gain, tuned on the tuning seeds; the estimated runs are not tuned.  Convergence: the
*true* error ‖(y − y*)/s‖ (the simulator's κ, θ, not the camera's) stays within
:data:`BOUND` for 5 steps.  The noise floor is measured: the oracle's own true error over
its last 50 steps.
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
from experiments._scenes import against_oracle
from sensorimotor import defaults
from sensorimotor.perception.shape import curvature_and_angle
from sensorimotor.scenes import make_scene

NUMBER, SLUG = 8, "08-beam"
CLAIM = (
    "Case 1: the beam's shape (κ, θ) servoed with distributed estimation, from scratch; "
    "its backbone at the start, along the way and at the target."
)
BOUND = 1.0  # scaled: κ in 1/m, θ in tenths of a radian
GAIN = defaults.CONTROLLER["gain"]
ORACLE_GAINS = (0.3, 0.5, 0.7, 1.0)
SENSORS = ["camera"]


def run(ctx: Context) -> Result:
    steps = ctx.pick(200, 80)
    tune_steps = ctx.pick(120, 60)
    best, runs = against_oracle(
        ctx,
        "beam",
        SENSORS,
        "distributed",
        "distributed, from Â = 0",
        BOUND,
        steps,
        tune_steps,
        ORACLE_GAINS,
        GAIN,
        keep_backbone=True,
    )
    names = list(runs)
    conv = {k: spread([settled(r["errors"], BOUND) for r in runs[k]]) for k in names}
    floor = spread([np.median(r["errors"][-50:]) for r in runs[names[1]]])
    e0 = spread([r["errors"][0] for r in runs[names[0]]])

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    case_panel(
        axes[0], runs, conv, BOUND, floor["median"], "true ‖(y − y*)/s‖ (κ in 1/m, θ in 0.1 rad)"
    )
    ax = axes[1]
    # the first report seed whose run converged (or the first, if none did)
    r0 = next(
        (r for r in runs[names[0]] if settled(r["errors"], BOUND) is not None), runs[names[0]][0]
    )
    shapes = np.array(r0["backbones"])
    home = make_scene("beam")
    start = home.backbone()
    R, t = home.view()

    def shape(P):  # (κ, θ) of a backbone, in the camera's frame (the scene's features)
        kappa, theta = curvature_and_angle(np.asarray(P), R, t)
        return f"κ = {kappa:.1f} 1/m, θ = {theta:.2f} rad"

    s_conv = settled(r0["errors"], BOUND)
    end = s_conv + 5 if s_conv is not None else steps
    mid = max(1, end // 2)
    for P, label, style in (
        (start, "start (home)", "-"),
        (shapes[mid - 1], f"step {mid}", "-"),
        (
            shapes[end - 1],
            f"step {end}" + (" (converged)" if s_conv is not None else " (the end: not converged)"),
            "-",
        ),
        (np.array(r0["target_backbone"]), "the target pose's", "--"),
    ):
        ax.plot(P[:, 0], P[:, 2], style, marker="o", ms=2.5, label=f"{label}: {shape(P)}")
    ax.set(
        xlabel="x (m, world)",
        ylabel="z (m, world)",
        aspect="equal",
        title=f"the backbone, side view (seed {r0['seed']}, from Â = 0)\n"
        "(κ, θ) are servoed, not the shape: n = 4 > m = 2",
    )
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    figure = save_figure(fig, ctx.figure_path(SLUG))

    d, o, ob = (conv[n] for n in names)
    n_seeds = len(ctx.report_seeds)
    numbers = {
        "steps_distributed": Number(
            d["median"], "steps", "distributed from Â = 0: steps to converge (median)", (1, steps)
        ),
        "reached_distributed": Number(
            d["n"], "targets", "distributed: targets reached", (0, n_seeds)
        ),
        "steps_oracle": Number(o["median"], "steps", f"oracle at λ = {GAIN:g}", (1, steps)),
        "steps_oracle_best": Number(ob["median"], "steps", f"oracle at λ = {best:g}", (1, steps)),
        "oracle_best_gain": Number(best, "", "the oracle's best gain (tuning seeds)", (0.3, 1)),
        "floor": Number(
            floor["median"], "", "noise floor: the oracle's true error at rest", (0, BOUND)
        ),
        "e0": Number(e0["median"], "", "initial true error (median)", (0, 50)),
        "explorations": Number(
            float(np.median([r["counts"]["explorations"] for r in runs[names[0]]])),
            "probes",
            "distributed: exploring probes per run (median)",
            (0, steps),
        ),
    }
    ratio = None if d["median"] is None or o["median"] is None else d["median"] / o["median"]
    criteria = [
        (
            f"from Â = 0 the units reach {d['n']} of {n_seeds} targets (true error ≤ "
            f"{BOUND:g}, {floor['median']:.2g} the floor), median {d['median']} steps "
            f"(IQR {d['q1']}–{d['q3']})",
            d["n"] >= 0.9 * n_seeds,
        ),
        (
            f"within 3× the oracle at the same gain ({o['median']} steps; "
            f"{ratio if ratio is None else round(ratio, 2)}×) ; the oracle at its best "
            f"λ = {best:g} takes {ob['median']}",
            ratio is not None and ratio <= 3.0,
        ),
    ]
    why = []
    missed = [r for r in runs[names[0]] if settled(r["errors"], BOUND) is None]
    if missed:
        pinned = sum(r["counts"]["probes"] > 0 for r in missed)
        why.append(
            f"Of the {len(missed)} target{'s' * (len(missed) != 1)} the units did not "
            f"reach, {pinned} ended pinned at "
            "a workspace bound (the servo's probes inwards, counted, did not free it): "
            "there a coordinate cannot move, so its column of Â, learned from scratch, is "
            "never corrected, and a wrong-signed one keeps pushing the robot into the "
            "bound."
            + (
                " The oracle, with the true Jacobian, reached every target."
                if conv[names[1]]["n"] == len(ctx.report_seeds)
                else ""
            )
        )
    if ratio is not None and ratio < 1:
        why.append(
            "Faster than the oracle at the same gain: the units' Â from scratch "
            "under-scales the true Jacobian, so the same λ takes longer steps."
        )
    why = " ".join(why)
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="beam (n = 4, m = 2: κ, θ), MuJoCo, depth camera",
        method=(
            f"the stack's loop in process (camera → estimator → controller), λ = {GAIN:g} "
            f"and the library's defaults, distributed units from Â = 0; the oracle's gain "
            f"tuned over {list(ORACLE_GAINS)} on seeds {list(ctx.tune_seeds)}; "
            f"{n_seeds} report seeds; bound {BOUND:g} (scaled), noise floor measured"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
        extra={"oracle_best_gain": best},
    )
