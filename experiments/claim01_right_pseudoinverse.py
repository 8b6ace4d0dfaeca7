"""Claim 1: with more controls than features (n > m), the right pseudo-inverse
u = −λ Âᵀ(ÂÂᵀ)⁻¹ sat(y − y*) drives ‖y − y*‖ → 0 when the features are independent.

The law alone: the controller is given the true Jacobian (the sim's finite differences,
every step) and noise-free features, so nothing but the law decides.  The beam (n = 4,
m = 2: κ, θ) to reachable targets; beside it, the planar arm's square case (n = m = 2,
u = −λ Â⁻¹ e) to reachable targets, the same way.  Independence is measured, not
assumed: the smallest singular value of the true Jacobian (scaled features) along the
way.
"""

from __future__ import annotations

import numpy as np

from experiments._common import Context, Number, Result, band, pyplot, save_figure, settled
from experiments._common import spread as _spread
from experiments._scenes import loop_errors, reachable_target
from sensorimotor import defaults
from sensorimotor.scenes import scene_class
from sensorimotor.sensors import SensorSpec

NUMBER, SLUG = 1, "01-right-pseudoinverse"
CLAIM = "n > m: the right pseudo-inverse drives ‖y − y*‖ → 0 when the features are independent."
#: Convergence: the true error within this fraction of the initial error (the features
#: are noise-free: the floor is the finite-difference Jacobian's error, ~1e-6).
BOUND = 1e-3
GAIN = defaults.CONTROLLER["gain"]


def one(scene: str, seed: int, steps: int) -> dict:
    rng = np.random.default_rng(seed)
    target, _ = reachable_target(scene, rng)
    cls = scene_class(scene)
    scale = np.asarray(cls.feature_set().scale)
    smin, pinned = [], []

    def record(L, k):
        # u pushed at a bound, or the interface clipped it to the box or the beam's reach
        if L.servo.at_bounds or L.report.clipped["workspace"]:
            pinned.append(k)
        if k % 10 == 0:
            A = L.scene.ground_truth_jacobian() / scale[:, None]
            smin.append(float(np.linalg.svd(A, compute_uv=False)[-1]))

    tracker = ("tracker", SensorSpec(seed=seed, noise=[0.0]), {})
    e, _ = loop_errors(scene, [tracker], "oracle", target, steps, seed, every=record)
    rel = e / e[0]
    return {
        "at_bound": bool(pinned),
        "relative": rel.tolist(),
        "e0": float(e[0]),
        "final": float(rel[-1]),
        "steps": settled(rel, BOUND),
        "sigma_min": float(min(smin)),
    }


def run(ctx: Context) -> Result:
    steps = ctx.pick(150, 60)
    out = {}
    for scene in ("beam", "planar"):
        jobs = [(scene, s, steps) for s in ctx.report_seeds]
        out[scene] = ctx.map(one, jobs, f"{scene}, oracle")
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    titles = {
        "beam": "beam: n = 4 > m = 2, right pseudo-inverse",
        "planar": "planar arm: n = m = 2, inverse",
    }
    for ax, scene in zip(axes, ("beam", "planar"), strict=True):
        q1, med, q3 = band([r["relative"] for r in out[scene]])
        k = np.arange(len(med))
        ax.fill_between(k, q1, q3, alpha=0.3, label="interquartile range")
        ax.semilogy(k, med, lw=2, label=f"median of {len(out[scene])} targets")
        ax.axhline(BOUND, color="k", ls="--", lw=1, label=f"bound {BOUND:g}·‖e₀‖")
        ax.set_title(titles[scene])
        ax.set_xlabel("step (control periods of 50 ms)")
        ax.legend(loc="lower left")
    axes[0].set_ylabel("‖y − y*‖ / ‖y₀ − y*‖ (scaled features)")
    figure = save_figure(fig, ctx.figure_path(SLUG))

    def spread(scene, key):
        return _spread([r[key] for r in out[scene]])

    b_steps, p_steps = spread("beam", "steps"), spread("planar", "steps")
    b_final, p_final = spread("beam", "final"), spread("planar", "final")
    b_smin = min(r["sigma_min"] for r in out["beam"])
    inside = [r for r in out["beam"] if not r["at_bound"]]
    inside_ok = sum(r["steps"] is not None for r in inside)
    lost = [r for r in out["beam"] if r["steps"] is None]
    lost_at_bound = sum(r["at_bound"] for r in lost)
    n_seeds = len(ctx.report_seeds)
    numbers = {
        "beam_final": Number(b_final["median"], "", "beam: final ‖e‖/‖e₀‖, median", (0, 1)),
        "beam_steps": Number(
            b_steps["median"], "steps", f"beam: steps to {BOUND:g}·‖e₀‖, median", (1, steps)
        ),
        "beam_settled": Number(b_steps["n"], "targets", "beam: targets reached", (0, n_seeds)),
        "beam_sigma_min": Number(
            b_smin, "", "beam: smallest singular value of the true Jacobian", (0, None)
        ),
        "beam_lost_at_bound": Number(
            lost_at_bound, "targets", "beam: of those, at a bound or the reach", (0, n_seeds)
        ),
        "beam_lost": Number(len(lost), "targets", "beam: targets not reached", (0, n_seeds)),
        "planar_final": Number(p_final["median"], "", "planar: final ‖e‖/‖e₀‖", (0, 1)),
        "planar_steps": Number(
            p_steps["median"], "steps", "planar: steps to the bound, median", (1, steps)
        ),
        "planar_settled": Number(p_steps["n"], "targets", "planar: targets reached", (0, n_seeds)),
    }
    criteria = [
        (
            f"every beam target whose path stayed clear of the box's bounds and the beam's "
            f"reach was reached to "
            f"{BOUND:g}·‖e₀‖ ({inside_ok} of {len(inside)}; median {b_steps['median']} "
            f"steps), the features independent all along (smallest singular value "
            f"≥ {b_smin:.3g})",
            inside_ok == len(inside) and len(inside) > 0 and b_smin > 0,
        ),
        (
            f"every beam target was reached ({n_seeds - len(lost)} of {n_seeds}; of those "
            f"not, {lost_at_bound} were pushing at a bound or the reach); "
            f"{len(out['beam']) - len(inside)} paths touched one on the way",
            not lost,
        ),
        (
            f"‖e‖/‖e₀‖ kept falling: after {steps} steps median {b_final['median']:.2g} "
            f"(IQR {b_final['q1']:.2g}–{b_final['q3']:.2g}) on the beam, "
            f"{p_final['median']:.2g} on the planar arm (square case)",
            b_final["median"] < 1e-4 and p_final["median"] < 1e-4,
        ),
    ]
    why = (
        "The law is the minimum-norm step: it knows nothing of the workspace box or of "
        "the beam's reach (it is inextensible: the grip stays within its length of the "
        "clamp). The position interface clips a step that would go beyond either, so "
        "where the minimum-norm path runs into one the step taken is not the step asked "
        "for, the null-space motion stops, and the error stalls "
        f"({lost_at_bound} of the {len(lost)} targets not reached were at a bound or the "
        "reach). The paper's convergence argument has no bounds; with them the claim "
        "holds for the paths that stay clear of them."
        if lost
        else ""
    )
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="beam (n = 4, m = 2); planar arm (n = m = 2)",
        method=(
            f"true Jacobian every step, noise-free tracker, λ = {GAIN}, defaults otherwise; "
            f"{n_seeds} reachable targets (random poses within 60% of the box); converged "
            f"= true error ≤ {BOUND:g}·‖e₀‖ for 5 steps (noise floor 0; nothing tuned)"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
    )
