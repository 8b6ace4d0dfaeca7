"""Claim 7: the combined cost H = V + W adapts on current feedback while keeping the
units' memory.

Two tours of claim 4's setting (the planar arm's tip, σ = 1 px, scaled features):

- **memory**: A → B → A, as in claim 4: what each method holds for A on its return;
- **adaptation**: A for :data:`~experiments.claim04_memory.PHASE` steps, then the camera
  rolls 20° about its optical axis and the walk stays in A: the lag (steps until the
  error at the current pose, a 5-step running median, is back within
  :data:`~experiments._common.RECOVERED` × its level over the 50 steps before the roll;
  the whole phase if it never is) and the mean error over the 100 steps after the roll.

Grids and Broyden's Γ are claim 4's, tuned the same way on the tuning seeds.
"""

from __future__ import annotations

import inspect
from itertools import chain

import numpy as np

from experiments import claim04_memory as c4
from experiments._common import (
    Context,
    Number,
    Result,
    band,
    bars,
    pyplot,
    recovery,
    save_figure,
    spread,
)
from sensorimotor.estimation import Distributed

NUMBER, SLUG = 7, "07-combined"
CLAIM = "Combined H = V + W adapts on current feedback while keeping the units' memory."
#: The units' forgetting factor: the library's default.
FORGET = inspect.signature(Distributed).parameters["forget"].default
METHODS = ("broyden", "distributed", "combined", "combined, γ_V tuned")
#: γ_V/γ (instant_weight) tried for the tuned combined: the paper's H = V + W is 1.
WEIGHTS = (1.0, 10.0, 100.0, 1000.0)


def lag(errors, at: int) -> int:
    """:func:`~experiments._common.recovery` from the level over the 50 steps before
    the roll; the rest of the phase if it never recovers."""
    back = recovery(errors, at, float(np.mean(errors[at - 50 : at])))
    return len(errors) - at if back is None else back


def run(ctx: Context) -> Result:
    best = c4.tune(ctx, c4.score)
    P = c4.PHASE
    # γ_V/γ, tuned: the mean error after the roll plus that held for A on return
    grid = best["combined"]
    specs = [("combined", {"grid": grid, "instant_weight": w}) for w in WEIGHTS]
    mem = [*chain(*ctx.map(c4.tours, [(specs, s) for s in ctx.tune_seeds], "tuning γ_V"))]
    ada = [*chain(*ctx.map(c4.tours, [(specs, s, ("A", "A"), P) for s in ctx.tune_seeds]))]
    score = {}
    for w in WEIGHTS:

        def of(runs, w=w):
            return [r for r in runs if r["param"]["instant_weight"] == w]

        score[w] = np.mean([r["held"][-1] for r in of(mem)]) + np.mean(
            [np.mean(r["errors"][P : P + 100]) for r in of(ada)]
        )
    weight = min(score, key=score.get)
    params = {m: best.get(m) for m in METHODS}
    params["combined, γ_V tuned"] = {"grid": grid, "instant_weight": weight}
    kind = {m: m.split(",")[0] for m in METHODS}

    def tours(*extra):
        specs = [(kind[m], params[m]) for m in METHODS]
        jobs = [(specs, s, *extra) for s in ctx.report_seeds]
        walks = ctx.map(c4.tours, jobs, "adaptation tours" if extra else "memory tours")
        for w in walks:
            for m, r in zip(METHODS, w, strict=True):
                r["method"] = m
        return [*chain(*walks)]

    memory, adapt = tours(), tours(("A", "A"), P)
    held = {m: spread([r["held"][-1] for r in memory if r["method"] == m]) for m in METHODS}
    lags = {m: spread([lag(r["errors"], P) for r in adapt if r["method"] == m]) for m in METHODS}
    after = {
        m: spread([np.mean(r["errors"][P : P + 100]) for r in adapt if r["method"] == m])
        for m in METHODS
    }

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    k = np.arange(-100, P)
    for m in METHODS:
        q1, med, q3 = band([r["errors"][P - 100 :] for r in adapt if r["method"] == m])
        style = "--" if m == "combined" else "-"  # it and the units alone nearly coincide
        axes[0].semilogy(k, med, ls=style, label=f"{m} (lag {lags[m]['median']:g} steps)")
        axes[0].fill_between(k, q1, q3, alpha=0.2)
    axes[0].axvline(0, color="k", lw=0.8, ls=":")
    axes[0].set(
        xlabel="steps from a 20° camera roll (in region A)",
        ylabel="‖Â − A‖/‖A‖ at the current pose",
        title="adaptation: current feedback (median, IQR)",
    )
    axes[0].legend()
    bars(axes[1], held, [m.replace(", ", "\n") for m in METHODS])
    axes[1].set(ylabel="error of the Â held for A, on return", title="memory: tour A → B → A")
    figure = save_figure(fig, ctx.figure_path(SLUG))

    T = "combined, γ_V tuned"
    h = {m: held[m]["median"] for m in METHODS}
    lg = {m: lags[m]["median"] for m in METHODS}
    numbers = {}
    for m in METHODS:
        key = m.replace(", γ_V tuned", "_tuned")
        numbers[f"held_{key}"] = Number(h[m], "", f"{m}: error of Â held for A on return", (0, 5))
        numbers[f"lag_{key}"] = Number(lg[m], "steps", f"{m}: lag after the roll", (0, P))
        numbers[f"after_{key}"] = Number(
            after[m]["median"], "", f"{m}: mean error over 100 steps after the roll", (0, 5)
        )
    numbers["weight"] = Number(weight, "", "γ_V/γ tuned for the combined cost", (1, 1000))
    criteria = [
        (
            f"combined keeps the units' memory: held error {h['combined']:.3g} against "
            f"{h['distributed']:.3g} for the units alone and {h['broyden']:.3g} for Broyden",
            h["combined"] <= 1.25 * h["distributed"] and h["combined"] < 0.5 * h["broyden"],
        ),
        (
            f"combined adapts faster than the units alone: lag {lg['combined']:g} steps "
            f"against {lg['distributed']:g} (Broyden: {lg['broyden']:g}); mean error after "
            f"the roll {after['combined']['median']:.3g} against "
            f"{after['distributed']['median']:.3g}",
            lg["combined"] < 0.8 * lg["distributed"]
            and after["combined"]["median"] <= after["distributed"]["median"],
        ),
        (
            f"with V weighted γ_V/γ = {weight:g} (tuned), combined both adapts (lag "
            f"{lg[T]:g} steps, error after the roll {after[T]['median']:.3g}) and keeps A "
            f"(held error {h[T]:.3g})",
            lg[T] < 0.8 * lg["distributed"]
            and after[T]["median"] <= after["distributed"]["median"]
            and h[T] <= 1.25 * h["distributed"],
        ),
    ]
    why = ""
    if not criteria[1][1]:
        why = (
            "With H = V + W as written (γ_V = γ), V counts only the newest sample once "
            "more, against the winner's statistics of hundreds of samples (they forget "
            f"{FORGET:g} per unit of weight), so it hardly speeds the winner's response: the "
            "units forget the old map no faster than W's forgetting lets them. "
            + (
                "Weighting V more (tuned γ_V/γ) buys the adaptation and keeps the memory."
                if criteria[2][1]
                else "Weighting V more (tuned γ_V/γ) does not buy both either."
            )
        )
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="planar arm tip (m = n = 2), kinematic map, σ = 1 px",
        method=(
            f"claim 4's tours and tuning (grid {best['distributed']} distributed, "
            f"{best['combined']} combined, Broyden Γ = {best['broyden']}); γ_V/γ tuned over "
            f"{list(WEIGHTS)} on the same tuning seeds; a 20° camera roll "
            f"after {P} steps in A; {len(ctx.report_seeds)} report seeds"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
        extra={"best": best},
    )
