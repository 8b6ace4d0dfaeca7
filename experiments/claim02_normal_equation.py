"""Claim 2: with more features than controls (m > n), the normal equation
u = −λ (ÂᵀÂ)⁻¹Âᵀ sat(y − y*) only reaches a local minimum of ‖y − y*‖², with a
residual η > 0.

The planar arm (n = 2) seen by its camera, tracking 1 to 6 points along its links
(m = 2 … 12: the tip, the elbow, then points between), through the scene's own pinhole
model (:class:`experiments._maps.PlanarMap`), with the true Jacobian and noise-free
features: the law alone.  Targets y* are the points' pixels at a random pose plus an
offset of σ_t = 15 px per coordinate (a target the arm cannot match exactly once
m > n), and, for contrast, with no offset (reachable).  η = ‖y − y*‖ where the law
stops, started from a random pose in the box; the global minimum of ‖y − y*‖ over the
workspace box comes from a dense grid search refined by Gauss–Newton.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from experiments._common import Context, Number, Result, pyplot, save_figure, spread
from experiments._maps import PlanarMap
from sensorimotor import defaults
from sensorimotor.control import motor_action

NUMBER, SLUG = 2, "02-normal-equation"
CLAIM = (
    "m > n: the normal equation only reaches a local minimum, with a residual η > 0 "
    "(η against the number of features)."
)
POINTS = (1, 2, 3, 4, 5, 6)
OFFSET = 15.0  # px, per coordinate of an unreachable target
SCALE = 20.0  # px: the planar scene's error scale
GAIN, LIMIT = defaults.CONTROLLER["gain"], defaults.CONTROLLER["limit"]


def servo(pm: PlanarMap, target, x, steps: int):
    for _ in range(steps):
        A, y = pm.jacobian(x), pm.features(x)
        u = motor_action(A / SCALE, y / SCALE, target / SCALE, GAIN, LIMIT)
        x = np.clip(x + u, pm.lower, pm.upper)
    return x


def global_minimum(pm: PlanarMap, target, grid: int) -> float:
    q1 = np.linspace(pm.lower[0], pm.upper[0], grid)
    q2 = np.linspace(pm.lower[1], pm.upper[1], grid)
    best = min(
        ((a, b) for a in q1 for b in q2), key=lambda q: np.sum((pm.features(q) - target) ** 2)
    )
    x = np.array(best)
    for _ in range(30):  # Gauss–Newton from the best grid point, kept in the box
        A, e = pm.jacobian(x), pm.features(x) - target
        x = np.clip(x - np.linalg.lstsq(A, e, rcond=None)[0], pm.lower, pm.upper)
    return float(np.linalg.norm(pm.features(x) - target))


def one(points: int, seed: int, steps: int, grid: int) -> dict:
    pm = PlanarMap(points)
    rng = np.random.default_rng(seed)
    x_star = rng.uniform(pm.lower + 0.1, pm.upper - 0.1)
    y_star = pm.features(x_star)
    out = {"points": points, "m": pm.m, "seed": seed}
    for label, offset in (("offset", OFFSET), ("reachable", 0.0)):
        target = y_star + offset * rng.standard_normal(pm.m)
        x = servo(pm, target, rng.uniform(pm.lower, pm.upper), steps)
        A, e = pm.jacobian(x), pm.features(x) - target
        inside = bool(np.all((x > pm.lower) & (x < pm.upper)))
        out[label] = {
            "eta": float(np.linalg.norm(e)),
            # stationarity: the gradient Aᵀe of ½‖e‖², relative to its scale ‖A‖‖e‖
            "gradient": (
                float(np.linalg.norm(A.T @ e) / (np.linalg.norm(A) * np.linalg.norm(e)))
                if np.linalg.norm(e) > 1e-9
                else 0.0
            ),
            "inside": inside,
        }
        if label == "offset":
            out[label]["eta_global"] = global_minimum(pm, target, grid)
    return out


def run(ctx: Context) -> Result:
    steps, grid = ctx.pick(300, 150), ctx.pick(120, 40)
    jobs = [(p, s, steps, grid) for p in POINTS for s in ctx.report_seeds]
    runs = ctx.map(one, jobs, "targets")
    by = {p: [r for r in runs if r["points"] == p] for p in POINTS}
    ms = [2 * p for p in POINTS]
    eta = {p: spread([r["offset"]["eta"] for r in by[p]]) for p in POINTS}
    eta_g = {p: spread([r["offset"]["eta_global"] for r in by[p]]) for p in POINTS}
    reach = {p: spread([r["reachable"]["eta"] for r in by[p]]) for p in POINTS}
    # at interior stopping points, the gradient of ½‖e‖² (a minimum: zero)
    grads = [r["offset"]["gradient"] for r in runs if r["points"] > 1 and r["offset"]["inside"]]
    local = [
        r
        for r in runs
        if r["points"] > 1 and r["offset"]["eta"] > r["offset"]["eta_global"] * 1.01 + 1e-6
    ]
    over = [r for r in runs if r["points"] > 1]

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    ax = axes[0]
    for label, s, style in (
        (f"target offset {OFFSET:g} px/coord: η reached", eta, "o-"),
        ("global minimum over the box", eta_g, "s--"),
        ("reachable target: η reached", reach, "^-"),
    ):
        med = [s[p]["median"] for p in POINTS]
        lo = [s[p]["median"] - s[p]["q1"] for p in POINTS]
        hi = [s[p]["q3"] - s[p]["median"] for p in POINTS]
        ax.errorbar(ms, med, yerr=[lo, hi], fmt=style, capsize=3, label=label)
    ax.set_xlabel("number of features m (n = 2)")
    ax.set_ylabel("residual η = ‖y − y*‖ at rest (px)")
    ax.set_title("residual against the number of features")
    ax.legend()
    ax = axes[1]
    top = max(r["offset"]["eta"] for r in runs)
    ax.plot([0, top], [0, top], "k--", lw=1, label="η = η* (the global minimum)")
    for p in POINTS[1:]:
        ax.plot(
            [r["offset"]["eta_global"] for r in by[p]],
            [r["offset"]["eta"] for r in by[p]],
            "o",
            ms=3,
            label=f"m = {2 * p}",
        )
    ax.set_xlabel("global minimum η* over the box (px)")
    ax.set_ylabel("η where the law stopped (px)")
    ax.set_title("each unreachable target: above the line is a local minimum")
    ax.legend()
    figure = save_figure(fig, ctx.figure_path(SLUG))

    n_seeds = len(ctx.report_seeds)
    g_max = max(grads) if grads else None
    numbers = {
        f"eta_m{2 * p}": Number(
            eta[p]["median"], "px", f"η, unreachable target, m = {2 * p} (median)", (0, 500)
        )
        for p in POINTS
    }
    numbers["eta_reachable_max"] = Number(
        max(reach[p]["median"] for p in POINTS),
        "px",
        "η, reachable targets, worst median",
        (0, 500),
    )
    numbers["gradient_max"] = Number(
        g_max, "", "largest ‖Aᵀe‖/(‖A‖‖e‖) where the law stopped inside the box", (0, 1)
    )
    numbers["local_fraction"] = Number(
        len(local) / len(over),
        "",
        "fraction of m > n runs stopped above the global minimum",
        (0, 1),
    )
    rising = all(eta[p]["median"] < eta[q]["median"] for p, q in pairwise(POINTS[1:]))
    criteria = [
        (
            f"η > 0 for every unreachable target with m > n (smallest "
            f"{min(r['offset']['eta'] for r in over):.3g} px over {len(over)} runs), and "
            "its median grows with m: "
            + ", ".join(f"m = {2 * p}: {eta[p]['median']:.3g} px" for p in POINTS),
            min(r["offset"]["eta"] for r in over) > 1e-3 and rising,
        ),
        (
            "where it stops inside the box the law is at a stationary point of ½‖y − y*‖² "
            f"(relative gradient ≤ {g_max:.2g})",
            g_max is not None and g_max < 1e-4,
        ),
        (
            f"it stops at the least-squares minimum, not at a zero: η = η* (the box's "
            f"global minimum, to 1%) in {len(over) - len(local)} of {len(over)} m > n runs; "
            f"with m = n = 2 the residual is {eta[1]['median']:.2g} px, and reachable "
            f"targets end at η ≤ {numbers['eta_reachable_max'].value:.2g} px",
            len(over) - len(local) >= 0.9 * len(over) and numbers["eta_reachable_max"].value < 1e-3,
        ),
    ]
    why = (
        "No run stopped in a minimum other than the global one: from random starts over "
        "the whole box, this map's ‖y − y*‖² has one basin, so that the law's minimum is "
        "only local is true but not visible here."
        if not local
        else ""
    )
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="planar arm (n = 2), 1–6 tracked points (m = 2–12), kinematic map",
        method=(
            f"true Jacobian and noise-free features, λ = {GAIN}, saturation {LIMIT} at "
            f"{SCALE:g} px scale, {steps} steps from a random pose; {n_seeds} targets per m: a "
            f"random pose's pixels plus N(0, {OFFSET:g}² px²) per coordinate, and without "
            f"the offset; global minimum by a {grid}×{grid} grid and Gauss–Newton; "
            "nothing tuned"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
    )
