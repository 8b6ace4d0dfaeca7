"""Claim 5: the distributed units need more data but keep local knowledge, with no
prior model.

The beam in MuJoCo (n = 4: p_x, p_y, p_z, pitch; m = 2: κ, θ), explored from scratch
(Â = 0, no prior model) by a random walk: each step moves a random direction, half a
``max_step`` per coordinate, clipped by the position interface.  The features are the
beam's true (κ, θ) plus the tracker's noise (σ = 0.05 1/m, 0.005 rad), in the
estimator's scaled units.  Every :data:`EVERY` samples:

- **local error**: ‖Â(x) − A(x)‖/‖A(x)‖ (scaled features) at the pose the robot is at,
  A(x) the sim's finite differences there;
- **memory error**: the same, averaged over every pose visited at an earlier
  checkpoint, with the Jacobian the method holds for it now against the truth recorded
  when it was there (a global method's Â is the same at every pose).  The truth is
  taken on the run itself: the beam's shape depends on its history (it can snap
  between bent equilibria), so a pose's Jacobian is the one of the beam as it was.
"""

from __future__ import annotations

from itertools import chain

import numpy as np

from experiments._common import (
    Context,
    Number,
    Result,
    band,
    pyplot,
    relative_error,
    save_figure,
    spread,
)
from sensorimotor import estimation
from sensorimotor.scenes import BeamScene, make_scene

NUMBER, SLUG = 5, "05-data"
CLAIM = (
    "Distributed units need more data but keep local knowledge, with no prior model: "
    "data needed against error, on the beam."
)
METHODS = ("distributed", "broyden", "kalman")
EVERY = 100
NOISE = np.array([0.05, 0.005])  # the beam tracker's σ: 1/m, rad
LOCAL_BOUND = 0.3  # local error counted as learned


def walk(seed: int, samples: int) -> list[dict]:
    """One random walk of ``samples`` steps, every method of :data:`METHODS` learning
    from it.  The walk and the noise draw from the seed's generator alone, never from an
    estimator, so each method sees exactly what a walk of its own would have shown it
    (and the physics, the sensing and the ground truth are run once, not once each)."""
    sc = make_scene("beam")
    scale = np.asarray(BeamScene.feature_set().scale)
    rng = np.random.default_rng(seed)
    ests = {
        m: estimation.build(
            m,
            np.zeros((2, 4)),
            priors=BeamScene.priors,
            noise=(NOISE / scale) ** 2,
            features=["kappa", "theta"],
        )
        for m in METHODS
    }
    step = 0.5 * np.asarray(BeamScene.max_step)

    def measure():
        return (sc.features() + NOISE * rng.standard_normal(2)) / scale

    x = sc.x_target.copy()
    y = measure()
    for est in ests.values():
        est.observe(np.zeros(4), y, x=x)
    counts, visited = [], []
    glob = {m: [] for m in METHODS}
    local = {m: [] for m in METHODS}
    for k in range(1, samples + 1):
        d = rng.standard_normal(4)
        report = sc.command(step * d / np.abs(d).max())
        sc.step()
        x = sc.x_target.copy()
        y = measure()
        for est in ests.values():
            est.observe(report.u, y, x=x)
        if k % EVERY == 0:
            A = sc.ground_truth_jacobian()
            for m, est in ests.items():

                def held(xt, est=est):
                    return np.asarray(est.jacobian_at(xt))

                if visited:
                    glob[m].append(
                        float(
                            np.mean(
                                [
                                    relative_error(held(xv) * scale[:, None], Av, scale)
                                    for xv, Av in visited
                                ]
                            )
                        )
                    )
                local[m].append(relative_error(held(x) * scale[:, None], A, scale))
            visited.append((x, A))
            counts.append(k)
    out = []
    for m, est in ests.items():
        # How much the truth varies within one unit's cell: pairs of visited poses that
        # the same unit wins, their true Jacobians' relative difference (its limit).
        spread_in_cell = None
        if hasattr(est, "winner"):
            win = [est.winner(xv) for xv, _ in visited]
            d = [
                relative_error(visited[i][1], visited[j][1], scale)
                for i in range(len(visited))
                for j in range(i + 1, len(visited))
                if win[i] == win[j]
            ]
            spread_in_cell = float(np.median(d)) if d else None
        out.append(
            {
                "method": m,
                "seed": seed,
                "samples": counts,
                "global": glob[m],
                "local": local[m],
                "in_cell": spread_in_cell,
            }
        )
    return out


def run(ctx: Context) -> Result:
    samples = ctx.pick(2000, 1000)
    runs = [*chain(*ctx.map(walk, [(s, samples) for s in ctx.report_seeds], "walks"))]
    by = {m: [r for r in runs if r["method"] == m] for m in METHODS}
    counts = np.array(runs[0]["samples"])

    def need(r):  # samples until the local error stays under the bound
        e = np.array(r["local"])
        for i in range(len(e)):
            if np.all(e[i:] <= LOCAL_BOUND):
                return int(counts[i])
        return None

    g_end = {m: spread([r["global"][-1] for r in by[m]]) for m in METHODS}
    l_end = {m: spread([r["local"][-1] for r in by[m]]) for m in METHODS}
    needed = {m: spread([need(r) for r in by[m]]) for m in METHODS}

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, key, title in (
        (axes[0], "global", "at the poses visited before"),
        (axes[1], "local", "at the robot's pose"),
    ):
        for m in METHODS:
            q1, med, q3 = band([r[key] for r in by[m]])
            c = counts[-len(med) :]
            ax.plot(c, med, "o-", ms=3, label=m)
            ax.fill_between(c, q1, q3, alpha=0.2)
        ax.set(yscale="log", xlabel="samples (random-walk steps, from Â = 0)", title=title)
        ax.legend()
    axes[1].axhline(LOCAL_BOUND, color="k", ls="--", lw=1)
    axes[0].set_ylabel("Jacobian error ‖Â − A‖/‖A‖ (scaled)")
    figure = save_figure(fig, ctx.figure_path(SLUG))

    numbers = {}
    for m in METHODS:
        numbers[f"global_{m}"] = Number(
            g_end[m]["median"], "", f"{m}: memory error at the end", (0, 2)
        )
        numbers[f"local_{m}"] = Number(
            l_end[m]["median"], "", f"{m}: local error at the end", (0, 2)
        )
        numbers[f"needed_{m}"] = Number(
            needed[m]["median"] if needed[m]["median"] is not None else float(samples),
            "samples",
            f"{m}: samples until the local error stays ≤ {LOCAL_BOUND}",
            (0, samples),
        )
    d, b, k = (g_end[m]["median"] for m in METHODS)
    nd, nb = needed["distributed"]["median"], needed["broyden"]["median"]
    n_runs = len(by["distributed"])
    criteria = [
        (
            f"the units keep local knowledge: after {samples} samples their error at the "
            f"poses visited before is {d:.3g}, against {b:.3g} (Broyden) and {k:.3g} "
            "(Kalman), whose one Â fits only where the robot is",
            d < 0.75 * min(b, k),
        ),
        (
            f"they need more data: the units' local error comes to stay under {LOCAL_BOUND} "
            f"in {needed['distributed']['n']} of {n_runs} runs"
            + (f" (after {nd:g} samples, median of those)" if nd is not None else "")
            + f", Broyden's in {needed['broyden']['n']}"
            + (f" (after {nb:g})" if nb is not None else ""),
            nb is not None
            and needed["distributed"]["n"] <= needed["broyden"]["n"]
            and (nd is None or nd >= nb),
        ),
        (
            f"with no prior model (Â = 0 at the start) the units still learn the beam: "
            f"local error {l_end['distributed']['median']:.3g} at the end",
            l_end["distributed"]["median"] < LOCAL_BOUND,
        ),
    ]
    in_cell = spread([r["in_cell"] for r in by["distributed"]])
    numbers["in_cell"] = Number(
        in_cell["median"],
        "",
        "true Jacobian's relative change between poses one unit wins (median)",
        (0, 10),
    )
    why = ""
    if not criteria[2][1]:
        why = (
            "The beam's Jacobian changes a lot within one unit's cell: between two poses "
            "the same unit wins it differs by "
            + (f"{in_cell['median']:.2f}" if in_cell["median"] is not None else "(no such pair)")
            + " (median, relative), "
            "and a unit fits one Jacobian to all of them, weighted by its neighbourhood. "
            "As the walk covers the box, each unit's statistics span more of its cell and "
            "its local error grows; Broyden's one Â follows the robot."
        )
    g = BeamScene.priors.grid
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="beam (n = 4, m = 2: κ, θ), MuJoCo",
        method=(
            f"{samples} random-walk samples from Â = 0; noise as the tracker's; the "
            f"library's defaults for each method (grid {g}⁴ = {g**4} units); "
            f"{len(ctx.report_seeds)} report seeds; nothing tuned"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
    )
