"""Claim 3: Broyden's rule with Γ ≈ 1 satisfies the secant condition Â_{t+1}u = δ but
gives a noisy Â; a small Γ smooths it but responds slowly.

The planar arm's tip in its camera (m = n = 2, :class:`experiments._maps.PlanarMap`),
explored by a random walk of 0.02 rad steps; the features carry N(0, σ²) noise per
pixel.  Â starts from the true Jacobian rotated by 35° and scaled by 0.6.  At step
:data:`CHANGE` the camera rolls by 30° about its optical axis: the map changes at once.

- **Jacobian error**: ‖Â − A‖/‖A‖ against the true Jacobian at the current pose,
  averaged over the :data:`STEADY` steps before the change (learned, not yet changed);
- **lag**: steps after the change until the error (a 5-step running median) is back
  within :data:`~experiments._common.RECOVERED` × its own steady level
  (:func:`~experiments._common.recovery`);
- **secant residual**: ‖Â_{t+1}u − δ‖/‖δ‖ right after each update.
"""

from __future__ import annotations

from itertools import chain, pairwise

import numpy as np

from experiments._common import (
    Context,
    Number,
    Result,
    pyplot,
    recovery,
    relative_error,
    save_figure,
    spread,
)
from experiments._maps import PlanarMap, crude, random_walk
from sensorimotor.estimation import Broyden

NUMBER, SLUG = 3, "03-broyden-gain"
CLAIM = (
    "Broyden with Γ ≈ 1 satisfies the secant condition but gives a noisy Â; a small Γ "
    "smooths it but responds slowly (Γ against noise: Jacobian error and lag)."
)
GAINS = (0.03, 0.1, 0.3, 0.6, 1.0)
SIGMAS = (0.0, 0.25, 1.0, 2.0)
STEP = 0.02  # rad per exploration step
CHANGE, STEADY, AFTER = 800, 300, 400
#: ``--quick``: the change sooner and fewer steps after it (still a steady window before
#: it and the curve's 200 steps after)
QUICK_CHANGE, QUICK_AFTER = 450, 250
ROLL = np.radians(30.0)


def walk(specs, seed: int, change: int = CHANGE, after: int = AFTER) -> list[dict]:
    """A walk of ``change + after`` steps (the camera rolled at ``change``), Broyden's
    rule at each (gain, sigma) of ``specs`` learning from features with noise sigma.

    One walk for all: the walk and the noise's draws come from the seed's generator
    alone (σ scales the same draws), so each sees exactly what a walk of its own would
    have shown it, and the map and its truth are evaluated once a step, not once each."""
    pm = PlanarMap(1)
    rng = np.random.default_rng(seed)
    x0 = pm.home.copy()
    A0 = crude(pm.jacobian(x0))
    ests = [Broyden(2, 2, gain=gain, A0=A0.copy(), min_step=0.0) for gain, _ in specs]
    sigmas = np.array([sigma for _, sigma in specs])
    # every spec's features: the truth plus its σ times the step's draw, one row each
    y = pm.features(x0) + sigmas[:, None] * rng.standard_normal(2)
    errors = [[] for _ in specs]
    secant = [[] for _ in specs]
    for t, (u, x) in enumerate(random_walk(rng, x0, pm.lower, pm.upper, STEP, change + after)):
        if t == change:
            pm.rotate = ROLL
        y_new = pm.features(x) + sigmas[:, None] * rng.standard_normal(2)
        delta, y = y_new - y, y_new
        A = pm.jacobian(x)
        for i, est in enumerate(ests):
            if u @ u > 0:
                est.update(u, delta[i])
                secant[i].append(
                    float(np.linalg.norm(est.jacobian @ u - delta[i]) / np.linalg.norm(delta[i]))
                )
            errors[i].append(relative_error(est.jacobian, A))
    out = []
    for (gain, sigma), e, sec in zip(specs, errors, secant, strict=True):
        e = np.array(e)
        steady = float(e[change - STEADY : change].mean())
        out.append(
            {
                "gain": gain,
                "sigma": sigma,
                "error": steady,
                "lag": recovery(e, change, steady),
                "secant": float(np.median(sec)),
                "curve": e[change - 100 : change + 200].tolist(),
            }
        )
    return out


def run(ctx: Context) -> Result:
    change, after = ctx.pick((CHANGE, AFTER), (QUICK_CHANGE, QUICK_AFTER))
    specs = [(g, s) for s in SIGMAS for g in GAINS]
    jobs = [(specs, seed, change, after) for seed in ctx.report_seeds]
    runs = [*chain(*ctx.map(walk, jobs, "walks"))]

    def pick(g, s, key):
        return spread([r[key] for r in runs if r["gain"] == g and r["sigma"] == s])

    err = {(g, s): pick(g, s, "error") for g in GAINS for s in SIGMAS}
    lag = {(g, s): pick(g, s, "lag") for g in GAINS for s in SIGMAS}
    sec = {(g, s): pick(g, s, "secant") for g in GAINS for s in SIGMAS}

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14.5, 3.8))
    fig.subplots_adjust(wspace=0.3)
    for s in SIGMAS:
        for ax, table in ((axes[0], err), (axes[1], lag)):
            med = [table[(g, s)]["median"] for g in GAINS]
            lo = [table[(g, s)]["median"] - table[(g, s)]["q1"] for g in GAINS]
            hi = [table[(g, s)]["q3"] - table[(g, s)]["median"] for g in GAINS]
            ax.errorbar(GAINS, med, yerr=[lo, hi], fmt="o-", capsize=3, label=f"σ = {s:g} px")
    axes[0].set(
        xscale="log",
        yscale="log",
        xlabel="Broyden gain Γ",
        ylabel="Jacobian error ‖Â − A‖/‖A‖ (steady)",
        title="noise: a high Γ passes it into Â",
    )
    axes[1].set(
        xscale="log",
        xlabel="Broyden gain Γ",
        ylabel="lag after a 30° camera roll (steps)",
        title="response: a low Γ is slow",
    )
    axes[0].legend()
    axes[1].legend()
    ax = axes[2]
    k = np.arange(-100, 200)
    for g in (0.03, 0.3, 1.0):
        curves = [r["curve"] for r in runs if r["gain"] == g and r["sigma"] == 1.0]
        ax.semilogy(k, np.median(curves, axis=0), label=f"Γ = {g:g}")
    ax.axvline(0, color="k", lw=0.8, ls=":")
    ax.set(
        xlabel="steps from the camera roll",
        ylabel="Jacobian error (median of seeds)",
        title="σ = 1 px: the roll at step 0",
    )
    ax.legend()
    figure = save_figure(fig, ctx.figure_path(SLUG))

    secant_one = max(sec[(1.0, s)]["median"] for s in SIGMAS)
    noisy = [s for s in SIGMAS if s >= 1.0]
    best_small = {s: min(GAINS[:-1], key=lambda g, s=s: err[(g, s)]["median"]) for s in noisy}
    lags = [lag[(g, 1.0)]["median"] for g in GAINS]
    numbers = {
        "secant_gamma1": Number(
            secant_one, "", "median secant residual ‖Âu − δ‖/‖δ‖ after an update, Γ = 1", (0, 1)
        )
    }
    for s in SIGMAS:
        numbers[f"error_g1_s{s:g}"] = Number(
            err[(1.0, s)]["median"], "", f"Jacobian error, Γ = 1, σ = {s:g} px", (0, 10)
        )
        numbers[f"error_g0.03_s{s:g}"] = Number(
            err[(0.03, s)]["median"], "", f"Jacobian error, Γ = 0.03, σ = {s:g} px", (0, 10)
        )
    for g in GAINS:
        numbers[f"lag_g{g:g}"] = Number(
            lag[(g, 1.0)]["median"], "steps", f"lag, Γ = {g:g}, σ = 1 px", (0, after)
        )
    criteria = [
        (
            f"Γ = 1 satisfies the secant condition: residual ≤ {secant_one:.1e} after each "
            "update, at every noise level",
            secant_one < 1e-9,
        ),
        (
            "under noise Γ = 1 gives the noisiest Â: its error is "
            + ", ".join(
                f"{err[(1.0, s)]['median']:.3g} at σ = {s:g} px against "
                f"{err[(best_small[s], s)]['median']:.3g} for Γ = {best_small[s]:g}"
                for s in noisy
            ),
            all(err[(1.0, s)]["median"] > 1.5 * err[(best_small[s], s)]["median"] for s in noisy),
        ),
        (
            "a small Γ responds slowly: at σ = 1 px the lag falls with Γ, "
            + ", ".join(f"{lg:g} steps at Γ = {g:g}" for g, lg in zip(GAINS, lags, strict=True)),
            all(a is not None for a in lags)
            and all(a >= b for a, b in pairwise(lags))
            and lags[0] > 3 * lags[-1],
        ),
    ]
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="planar arm tip (m = n = 2), kinematic map",
        method=(
            f"random walk of {STEP} rad steps, {change} steps then a 30° camera roll and "
            f"{after} more; Γ ∈ {list(GAINS)}, σ ∈ {list(SIGMAS)} px, "
            f"{len(ctx.report_seeds)} seeds each; a sweep, nothing tuned"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
    )
