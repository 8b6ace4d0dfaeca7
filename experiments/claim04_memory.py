"""Claim 4: the instantaneous estimators keep no knowledge of past configurations; the
distributed units do.

The planar arm's tip in its camera (m = n = 2, the scene's kinematic map), σ = 1 px
noise, in the estimators' scaled features (y / 20 px, as the estimator service runs
them).  A tour: a random walk of 0.02 rad steps inside region A for :data:`PHASE`
steps, then inside region B (the other end of the workspace, where the Jacobian
differs by ~60%), then back in A.  What each method holds for A on the return, before
it sees A again, is ‖Â(x) − A(x)‖/‖A(x)‖ averaged over a 5×5 grid of poses in A (a
global method's Â is the same everywhere); then its error at the current pose over the
return.

Tuned on the tuning seeds: Broyden's Γ and the units' grid (each its best); Kalman runs
its defaults with the noise declared.
"""

from __future__ import annotations

from itertools import chain

import numpy as np

from experiments._common import (
    Context,
    Number,
    Result,
    band,
    bars,
    pyplot,
    relative_error,
    save_figure,
    spread,
)
from experiments._maps import PlanarMap, crude, random_walk
from sensorimotor import estimation
from sensorimotor.scenes import PlanarScene

NUMBER, SLUG = 4, "04-memory"
CLAIM = (
    "Instantaneous estimators keep no knowledge of past configurations: the error on "
    "returning to a region, against the distributed units."
)
SCALE, SIGMA, STEP = 20.0, 1.0, 0.02
PHASE = 400
#: Regions (q1, q2) ± half-width, inside the planar workspace box.
REGIONS = {"A": ((-0.25, 0.75), 0.2), "B": ((0.85, 1.75), 0.2)}
METHODS = ("broyden", "kalman", "distributed", "combined")
GRID = {"broyden": ("gain", (0.1, 0.3, 1.0)), "distributed": ("grid", (3, 5, 8))}
GRID["combined"] = GRID["distributed"]


def region(name):
    c, w = REGIONS[name]
    return np.asarray(c) - w, np.asarray(c) + w


def make(method: str, param, A0):
    """The method's estimator from the registry; ``param`` is its tuned value, or a dict
    of parameters."""
    if isinstance(param, dict):
        params = dict(param)
    else:
        params = {} if param is None else {GRID[method][0]: param}
    return estimation.build(
        method,
        A0 / SCALE,
        priors=PlanarScene.priors,
        noise=np.full(2, (SIGMA / SCALE) ** 2),
        params=params,
    )


def held_error(est, pm: PlanarMap, tests) -> float:
    """Mean error over ``tests`` of the Jacobian ``est`` holds there now."""
    errs = []
    for x in tests:
        A = est.jacobian_at(x)
        errs.append(relative_error(np.asarray(A) * SCALE, pm.jacobian(x)))
    return float(np.mean(errs))


def tours(specs, seed: int, schedule=("A", "B", "A"), roll_at=None) -> list[dict]:
    """A tour of each (method, param) of ``specs``: walk the regions of ``schedule``,
    :data:`PHASE` steps each; ``roll_at`` (a step) rolls the camera 20° there.  Each
    run holds the error at the current pose per step, and what is held for A at the
    start of each phase.

    All on one walk: the walk and the noise draw from the seed's generator alone, never
    from an estimator, so each sees exactly what a tour of its own would have shown it
    (and the map and its truth are evaluated once a step, not once each)."""
    pm = PlanarMap(1)
    rng = np.random.default_rng(seed)
    lo, hi = region(schedule[0])
    x = 0.5 * (lo + hi)
    A_true = pm.jacobian(x)
    ests = [make(method, param, crude(A_true)) for method, param in specs]
    g = np.linspace(0, 1, 5)
    lo_a, hi_a = region("A")
    tests = [lo_a + (hi_a - lo_a) * np.array([a, b]) for a in g for b in g]

    def observe(u, x):
        y = pm.features(x) + SIGMA * rng.standard_normal(2)
        for est in ests:
            est.observe(u, y / SCALE, x=x)

    observe(np.zeros(2), x)
    errors, held, t = [[] for _ in ests], [[] for _ in ests], 0
    for name in schedule:
        lo, hi = region(name)
        if not np.all((x >= lo) & (x <= hi)):  # move into the region first
            target = 0.5 * (lo + hi)
            while np.linalg.norm(target - x) > 1e-9:
                d = target - x
                u = d * min(1.0, STEP / np.linalg.norm(d))
                x = x + u
                observe(u, x)
        for h, est in zip(held, ests, strict=True):
            h.append(held_error(est, pm, tests))
        for u, x_t in random_walk(rng, x, lo, hi, STEP, PHASE):
            x = x_t
            if roll_at is not None and t == roll_at:
                pm.rotate = np.radians(20.0)
            observe(u, x)
            A = pm.jacobian(x)
            for e, est in zip(errors, ests, strict=True):
                e.append(relative_error(np.asarray(est.jacobian_at(x)) * SCALE, A))
            t += 1
    return [
        {"method": method, "param": param, "seed": seed, "errors": e, "held": h}
        for (method, param), e, h in zip(specs, errors, held, strict=True)
    ]


def score(run: dict) -> float:
    """What tuning minimises: the units' error held for A on return; a global method's
    mean error over the tour (its best on its own terms)."""
    return run["held"][-1] if run["method"] != "broyden" else float(np.mean(run["errors"]))


def tune(ctx: Context, score) -> dict:
    """Each tunable method's best parameter on the tuning seeds, by ``score(run)``."""
    specs = [(m, v) for m in METHODS if m in GRID for v in GRID[m][1]]
    runs = [*chain(*ctx.map(tours, [(specs, s) for s in ctx.tune_seeds], "tuning"))]
    best = {}
    for method in METHODS:
        if method not in GRID:
            best[method] = None
            continue
        values = GRID[method][1]
        mine = [r for r in runs if r["method"] == method]
        means = {v: np.mean([score(r) for r in mine if r["param"] == v]) for v in values}
        best[method] = min(means, key=means.get)
    return best


def run(ctx: Context) -> Result:
    best = tune(ctx, score)
    specs = [(m, best[m]) for m in METHODS]
    runs = [*chain(*ctx.map(tours, [(specs, s) for s in ctx.report_seeds], "tours"))]
    by = {m: [r for r in runs if r["method"] == m] for m in METHODS}
    held = {m: spread([r["held"][-1] for r in by[m]]) for m in METHODS}
    first = {
        m: spread([np.mean(r["errors"][2 * PHASE : 2 * PHASE + 20]) for r in by[m]])
        for m in METHODS
    }
    learned = {
        m: spread([np.mean(r["errors"][PHASE - 50 : PHASE]) for r in by[m]]) for m in METHODS
    }

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), gridspec_kw={"width_ratios": [2, 1.3]})
    ax = axes[0]
    k = np.arange(3 * PHASE)
    for m in METHODS:
        q1, med, q3 = band([r["errors"] for r in by[m]])
        # combined and distributed nearly coincide here: the one dashed over the other
        ax.semilogy(k, med, ls="--" if m == "combined" else "-", label=m)
        ax.fill_between(k, q1, q3, alpha=0.2)
    for p, name in enumerate(("A", "B", "A again")):
        ax.axvline(p * PHASE, color="k", lw=0.8, ls=":")
        ax.text(p * PHASE + 5, 0.9, name, transform=ax.get_xaxis_transform())
    ax.set(
        xlabel="step of the tour",
        ylabel="‖Â − A‖/‖A‖ at the current pose",
        title=f"tour A → B → A, σ = {SIGMA:g} px (median, IQR)",
    )
    ax.legend(loc="upper right")
    ax = axes[1]
    labels = [f"{m}\n({GRID[m][0]} {best[m]})" if best[m] else m for m in METHODS]
    bars(ax, held, labels, fontsize=7)
    ax.set(ylabel="error of the Â held for A, on return", title="what is remembered of A")
    figure = save_figure(fig, ctx.figure_path(SLUG))

    numbers = {
        f"held_{m}": Number(held[m]["median"], "", f"{m}: error of Â held for A on return", (0, 5))
        for m in METHODS
    }
    numbers.update(
        {
            f"return_{m}": Number(
                first[m]["median"], "", f"{m}: error over the first 20 steps back in A", (0, 5)
            )
            for m in METHODS
        }
    )
    numbers.update(
        {
            f"learned_{m}": Number(
                learned[m]["median"], "", f"{m}: error at the end of the first visit", (0, 5)
            )
            for m in METHODS
        }
    )
    d, b, kf = held["distributed"]["median"], held["broyden"]["median"], held["kalman"]["median"]
    criteria = [
        (
            f"the instantaneous methods come back to A with B's Jacobian: Broyden's held "
            f"error {b:.3g} and Kalman's {kf:.3g}, against {learned['broyden']['median']:.3g} "
            f"and {learned['kalman']['median']:.3g} when they left A",
            b > 2 * learned["broyden"]["median"] and kf > 2 * learned["kalman"]["median"],
        ),
        (
            f"the distributed units keep A: held error {d:.3g} (IQR "
            f"{held['distributed']['q1']:.3g}–{held['distributed']['q3']:.3g}), under half "
            "of Broyden's and Kalman's",
            d < 0.5 * min(b, kf),
        ),
        (
            f"and so start the return better: {first['distributed']['median']:.3g} over its "
            f"first 20 steps, against {first['broyden']['median']:.3g} (Broyden) and "
            f"{first['kalman']['median']:.3g} (Kalman)",
            first["distributed"]["median"]
            < min(first["broyden"]["median"], first["kalman"]["median"]),
        ),
    ]
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="planar arm tip (m = n = 2), kinematic map, σ = 1 px",
        method=(
            f"tour A → B → A, {PHASE} random-walk steps of {STEP} rad in each; tuned on "
            f"seeds {list(ctx.tune_seeds)} (Broyden Γ = {best['broyden']}, grid "
            f"{best['distributed']} for distributed, {best['combined']} for combined), "
            f"reported on {len(ctx.report_seeds)} others"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        extra={"best": best},
    )
