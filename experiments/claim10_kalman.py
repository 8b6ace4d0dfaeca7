"""Claim 10 (the design card's): the Kalman variant of Broyden's update smooths noisy,
asynchronous multi-sensor estimation.

The planar arm's tip in its camera (the scene's kinematic map), measured by two
asynchronous sensors of unequal noise: sensor a gives the pixel's u every step with
σ_a = σ; sensor b gives its v every third step with σ_b = 2σ.  Each row learns from the
motion since its own last measurement, as the estimator service pairs them.  The robot
explores by a random walk of 0.02 rad steps; features in the service's scaled units
(y / 20 px).

- Broyden: Γ tuned per σ on the tuning seeds (its best Jacobian error);
- Kalman: the library's defaults, the noise declared as it is (σ_a², σ_b²), and
  under-declared by 4× in σ (16× in variance).

Jacobian error ‖Â − A‖/‖A‖ against the true Jacobian at the current pose, averaged over
the steps after :data:`WARMUP`; jitter, the RMS change of Â per step relative to ‖A‖.
"""

from __future__ import annotations

from itertools import chain

import numpy as np

from experiments._common import Context, Number, Result, pyplot, relative_error, save_figure, spread
from experiments._maps import PlanarMap, crude, random_walk
from sensorimotor import estimation
from sensorimotor.scenes import PlanarScene

NUMBER, SLUG = 10, "10-kalman"
CLAIM = (
    "The Kalman variant smooths noisy multi-sensor estimation: Jacobian error and jitter "
    "against Broyden at σ = 0.25, 1 and 2 px, two asynchronous sensors of unequal noise, "
    "noise declared correctly and under-declared."
)
SIGMAS = (0.25, 1.0, 2.0)
SCALE, STEP, STEPS, WARMUP = 20.0, 0.02, 1500, 300
QUICK_STEPS = 700  # --quick (still the figure's 300 steps after the warm-up)
B_EVERY, B_NOISE = 3, 2.0  # sensor b: every third step, twice the noise
GAINS = (0.03, 0.1, 0.3, 1.0)
UNDER = 4.0  # under-declared: σ / 4
VARIANTS = ("broyden", "kalman", "kalman, under-declared")


def walk(specs, seed: int, steps: int = STEPS) -> list[dict]:
    """A walk of ``steps`` steps, two sensors (b: every third step, twice the noise)
    measuring with noise sigma and each (variant, sigma, gain) of ``specs`` fusing them.

    One walk for all: the walk and the noise's draws come from the seed's generator
    alone (σ scales the same draws), so each sees exactly what a walk of its own would
    have shown it, and the map and its truth are evaluated once a step, not once each."""
    pm = PlanarMap(1)
    rng = np.random.default_rng(seed)
    x0 = pm.home.copy()
    A0 = crude(pm.jacobian(x0)) / SCALE
    runs = []
    for variant, sigma, gain in specs:
        sig = np.array([sigma, B_NOISE * sigma]) / SCALE  # per row, scaled
        declared = (sig / UNDER) ** 2 if "under" in variant else sig**2
        if variant == "broyden":
            est = estimation.build(
                "broyden",
                A0.copy(),
                priors=PlanarScene.priors,
                noise=declared,
                params={"gain": gain},
            )
        else:
            est = estimation.build("kalman", A0.copy(), priors=PlanarScene.priors, noise=declared)
        runs.append(
            {
                "est": est,
                "sig": sig,
                "declared": declared,
                "errors": [],
                "jumps": [],
                "A_prev": np.array(est.jacobian),
            }
        )
    last = [x0.copy(), x0.copy()]  # each sensor's pose at its last measurement
    for t, (_, x) in enumerate(random_walk(rng, x0, pm.lower, pm.upper, STEP, steps)):
        y = pm.features(x) / SCALE
        for i in (0, 1):
            if i == 1 and t % B_EVERY:
                continue
            n = rng.standard_normal()
            for r in runs:
                z = y[i] + r["sig"][i] * n
                r["est"].observe(x - last[i], [z], rows=[i], noise=[r["declared"][i]])
            last[i] = x.copy()
        A_true = pm.jacobian(x) / SCALE
        for r in runs:
            A = np.array(r["est"].jacobian)
            if t >= WARMUP:
                r["errors"].append(relative_error(A, A_true))
                r["jumps"].append(np.linalg.norm(A - r["A_prev"]) / np.linalg.norm(A_true))
            r["A_prev"] = A
    return [
        {
            "variant": variant,
            "sigma": sigma,
            "seed": seed,
            "gain": gain,
            "error": float(np.mean(r["errors"])),
            "jitter": float(np.sqrt(np.mean(np.square(r["jumps"])))),
            "trace": r["errors"][:300],
        }
        for (variant, sigma, gain), r in zip(specs, runs, strict=True)
    ]


def run(ctx: Context) -> Result:
    steps = ctx.pick(STEPS, QUICK_STEPS)
    tuning = [("broyden", sigma, g) for sigma in SIGMAS for g in GAINS]
    tuned = [*chain(*ctx.map(walk, [(tuning, s, steps) for s in ctx.tune_seeds], "tuning"))]
    gains = {}
    for sigma in SIGMAS:
        runs = [r for r in tuned if r["sigma"] == sigma]
        score = {g: np.mean([r["error"] for r in runs if r["gain"] == g]) for g in GAINS}
        gains[sigma] = min(score, key=score.get)
    specs = [(v, sg, gains[sg]) for v in VARIANTS for sg in SIGMAS]
    runs = [*chain(*ctx.map(walk, [(specs, s, steps) for s in ctx.report_seeds], "runs"))]

    def stat(v, sg, key):
        return spread([r[key] for r in runs if r["variant"] == v and r["sigma"] == sg])

    err = {(v, sg): stat(v, sg, "error") for v in VARIANTS for sg in SIGMAS}
    jit = {(v, sg): stat(v, sg, "jitter") for v in VARIANTS for sg in SIGMAS}

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14.5, 3.8))
    fig.subplots_adjust(wspace=0.32)
    width = 0.27
    for ax, table, label in (
        (axes[0], err, "Jacobian error ‖Â − A‖/‖A‖"),
        (axes[1], jit, "jitter: RMS ‖ΔÂ‖/‖A‖ per step"),
    ):
        for i, v in enumerate(VARIANTS):
            med = [table[(v, sg)]["median"] for sg in SIGMAS]
            lo = [table[(v, sg)]["median"] - table[(v, sg)]["q1"] for sg in SIGMAS]
            hi = [table[(v, sg)]["q3"] - table[(v, sg)]["median"] for sg in SIGMAS]
            name = (
                f"broyden (Γ tuned: {', '.join(f'{gains[s]:g}' for s in SIGMAS)})"
                if v == "broyden"
                else v
            )
            ax.bar(np.arange(3) + (i - 1) * width, med, width, yerr=[lo, hi], capsize=3, label=name)
        ax.set_xticks(np.arange(3), [f"σ = {s:g} px" for s in SIGMAS])
        ax.set(ylabel=label, yscale="log")
    axes[0].legend(loc="upper left")
    axes[0].set_title("error (median, IQR)")
    axes[1].set_title("jitter (median, IQR)")
    ax = axes[2]
    k = np.arange(WARMUP, WARMUP + 300)
    for v in VARIANTS:
        tr = [r["trace"] for r in runs if r["variant"] == v and r["sigma"] == 1.0]
        ax.semilogy(k, np.median(tr, axis=0), label=v)
    ax.set(xlabel="step", ylabel="Jacobian error (median of seeds)", title="σ = 1 px, a stretch")
    ax.legend()
    figure = save_figure(fig, ctx.figure_path(SLUG))

    numbers = {}
    for sg in SIGMAS:
        for v, key in zip(VARIANTS, ("broyden", "kalman", "kalman_under"), strict=True):
            numbers[f"error_{key}_s{sg:g}"] = Number(
                err[(v, sg)]["median"], "", f"{v}: Jacobian error, σ = {sg:g} px", (0, 10)
            )
            numbers[f"jitter_{key}_s{sg:g}"] = Number(
                jit[(v, sg)]["median"], "", f"{v}: jitter, σ = {sg:g} px", (0, 10)
            )

    def ratio(a, b, table, sg):
        return table[(a, sg)]["median"] / table[(b, sg)]["median"]

    e_r = {sg: ratio("kalman", "broyden", err, sg) for sg in SIGMAS}
    j_r = {sg: ratio("kalman", "broyden", jit, sg) for sg in SIGMAS}
    u_r = {sg: ratio("kalman, under-declared", "broyden", err, sg) for sg in SIGMAS}
    criteria = [
        (
            "declared correctly, Kalman's Jacobian error is below tuned Broyden's at every σ: "
            + ", ".join(f"{e_r[s]:.2f}× at {s:g} px" for s in SIGMAS),
            all(e_r[s] < 1.0 for s in SIGMAS),
        ),
        (
            "and its Â jitters less: " + ", ".join(f"{j_r[s]:.2f}× at {s:g} px" for s in SIGMAS),
            all(j_r[s] < 1.0 for s in SIGMAS),
        ),
        (
            f"under-declared {UNDER:g}× in σ, it still is no worse than tuned Broyden: "
            + ", ".join(f"{u_r[s]:.2f}× at {s:g} px" for s in SIGMAS),
            all(u_r[s] <= 1.0 for s in SIGMAS),
        ),
    ]
    why = []
    if not criteria[1][1]:
        q = PlanarScene.priors.Q
        why.append(
            "The filter lets Â wander each step by the process noise the scene's priors "
            f"declare (Q = {q[0]:g} per step and column, in the scaled units), which a tuned "
            "small Γ does not: it is more accurate and less smooth. A smaller Q would "
            "smooth it; the experiment runs the library's defaults untuned, as stated."
        )
    if not criteria[2][1]:
        why.append(
            f"Declared {UNDER:g}× too small in σ, the noise makes the filter trust each "
            f"sample {UNDER**2:g}× too much: its update nears Broyden's at Γ = 1."
        )
    why = " ".join(why)
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="planar arm tip (m = n = 2), kinematic map, two asynchronous sensors",
        method=(
            f"random walk of {STEP} rad × {steps} steps (error from step {WARMUP}); sensor "
            f"a: u every step, σ; sensor b: v every {B_EVERY} steps, {B_NOISE:g}σ; Broyden's "
            f"Γ tuned per σ over {list(GAINS)} on seeds {list(ctx.tune_seeds)}; Kalman "
            f"untuned (library defaults); {len(ctx.report_seeds)} report seeds"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
        extra={"broyden_gain": {str(k): v for k, v in gains.items()}},
    )
