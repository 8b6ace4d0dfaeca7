"""The library's defaults as a direct user meets them, and the combined cost H = V + W,
on the planar-arm camera map (pixels against radians: a problem of its own scale).

    python bench/defaults.py [--quick]

(c1) Untuned: each estimator built with nothing but what a user must say (the sensor's
noise for the filter, A0 for all): ``Broyden(2, 2, A0=A0)``, ``GradientDescent(2, 2,
A0=A0)``, ``KalmanBroyden(2, 2, measurement_noise=σ², A0=A0)``.  Jacobian error under
random exploration, the share of samples the filter gated out, and closed-loop steps
over 6 targets in both regimes of bench/estimators.py (its loop: a position interface
that bounds each step and clips at the box, and the controller's probe out of a bound),
with the paired difference of Kalman and Broyden over the same seeds and its bootstrap
interval.

(c2) The distributed units on the same map, a 5 × 5 grid over the arm's box: W alone
(``distributed``) against H = V + W (``combined``), for both solvers, in closed loop,
against noise.  The gradient solver (the default) is where V earns its place: one
normalised step on W alone moves a unit slowly, and V's weight on the newest sample
speeds it up.  The least-squares solver already minimises W over every sample exactly,
so V only weighs the newest sample twice; under noise that costs nothing measurable.
(Before the loop bounded its steps, a few targets each run were lost to jumps of
several radians into a corner of the box, and which method lost them was chance: on 6
seeds combined (lstsq) looked worse, 207 steps with 2 missed against 73 at σ = 2.)

Writes bench/results/defaults.json.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import one_core, progress, quick_arguments, table, write

one_core()

import numpy as np  # noqa: E402
from estimators import ARM, REGIMES, closed_loop_steps, jacobian_error  # noqa: E402

from sensorimotor.estimation import (  # noqa: E402
    Broyden,
    Distributed,
    GradientDescent,
    KalmanBroyden,
    grid_centres,
)

SIGMAS = [0.25, 1.0, 2.0]


def _variance(sigma: float) -> float:
    return max(sigma, 0.1) ** 2  # what the sensor declares (as bench/estimators.py)


UNTUNED = {
    "broyden": lambda sigma, A0: Broyden(2, 2, A0=A0),
    "gradient": lambda sigma, A0: GradientDescent(2, 2, A0=A0),
    "kalman": lambda sigma, A0: KalmanBroyden(2, 2, measurement_noise=_variance(sigma), A0=A0),
}

CENTRES = grid_centres(ARM.lower, ARM.upper, 5)
SCALE = ARM.upper - ARM.lower


def _units(combined: bool, solver: str):
    return lambda sigma, A0: Distributed(
        CENTRES, 2, A0=A0, combined=combined, solver=solver, scale=SCALE, min_step=0.005
    )


UNITS = {
    f"{'combined' if c else 'distributed'} ({solver})": _units(c, solver)
    for solver in ("gradient", "lstsq")
    for c in (False, True)
}


def gated_share(sigma: float, seeds, steps: int = 2000) -> float:
    """Share of the untuned filter's samples rejected by its gate under exploration."""
    rejected = seen = 0
    for seed in seeds:
        from sensorimotor.problems import explore

        rng = np.random.default_rng(1000 + seed)
        x = np.array([0.3, 1.2])
        est = UNTUNED["kalman"](sigma, ARM.jacobian(x))
        est.observe(np.zeros(2), ARM.features(x) + sigma * rng.standard_normal(2))
        for u, x in explore(ARM, steps, 0.02, seed, x0=np.array([0.3, 1.2])):
            est.observe(u, ARM.features(x) + sigma * rng.standard_normal(2))
        rejected += est.counters["rejected"]
        seen += est.counters["updates"] + est.counters["rejected"]
    return rejected / max(seen, 1)


#: A missed target whose Â ends within this relative error of the truth (half the crude
#: A0's 0.61) was lost to a local minimum at the joint limits, not to the estimate.
ACCURATE = 0.3


def loop_runs(make, sigma, seeds, gain, limit, misses=None):
    """(steps, missed targets) of each seed's closed loop; ``misses`` gets the relative
    Jacobian error at the end of each missed target."""
    return [
        closed_loop_steps(None, None, sigma, s, gain, limit, make=make, misses=misses)
        for s in seeds
    ]


def loop_score(runs):
    """Mean steps over the seeds' runs, and the targets missed in all."""
    return float(np.mean([r[0] for r in runs])), int(sum(r[1] for r in runs))


def paired_interval(a, b, draws: int = 10000, level: float = 0.95):
    """The mean over seeds of a − b (the same seeds: the same targets and noise), and
    its bootstrap interval at ``level`` (seeds resampled; a fixed generator)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    rng = np.random.default_rng(0)
    means = d[rng.integers(0, d.size, size=(draws, d.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(d.mean()), float(lo), float(hi)


def main() -> int:
    quick, seeds = quick_arguments(__doc__, seeds=30, quick_seeds=2)
    err_seeds = range(3 if quick else 12)
    untuned, rows1 = {}, []
    for sigma in SIGMAS:
        res = {}
        for name, make in UNTUNED.items():
            mean, _ = jacobian_error(name, None, sigma, err_seeds, make=make)
            res[name] = {"jacobian_error": mean}
            for regime, gain, limit in REGIMES:
                misses: list[float] = []
                runs = loop_runs(make, sigma, seeds, gain, limit, misses)
                steps, missed = loop_score(runs)
                res[name][regime] = {
                    "steps": steps,
                    "failed_targets": missed,
                    "failed_at_accurate_jacobian": sum(e < ACCURATE for e in misses),
                    "jacobian_error_at_misses": misses,
                    "per_seed": [r[0] for r in runs],
                }
                progress(f"σ={sigma} {name} {regime}: {steps:.1f} steps, {missed} missed")
        res["kalman"]["gated_share"] = gated_share(sigma, err_seeds)
        for regime, _, _ in REGIMES:
            mean, lo, hi = paired_interval(
                res["kalman"][regime]["per_seed"], res["broyden"][regime]["per_seed"]
            )
            res["kalman"][regime]["minus_broyden"] = {"mean": mean, "ci95": [lo, hi]}
        untuned[str(sigma)] = res

        def interval(d):
            return f"{d['mean']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"

        def cell(name, regime, res=res):
            r = res[name][regime]
            missed = ""
            if r["failed_targets"]:
                n, good = r["failed_targets"], r["failed_at_accurate_jacobian"]
                missed = f" ({n} missed, {good} at an accurate Â)"
            return f"{r['steps']:.1f}{missed}"

        rows1.append(
            [
                sigma,
                *[res[k]["jacobian_error"] for k in UNTUNED],
                res["kalman"]["jacobian_error"] / res["broyden"]["jacobian_error"],
                res["kalman"]["gated_share"],
                *[cell(k, regime) for regime, _, _ in REGIMES for k in UNTUNED],
                *[interval(res["kalman"][regime]["minus_broyden"]) for regime, _, _ in REGIMES],
            ]
        )
    t1 = table(
        f"(c1) untuned defaults: Jacobian error under exploration ({len(err_seeds)} seeds), "
        f"share gated, closed-loop steps over 6 targets ({len(seeds)} seeds; a missed target "
        "counts 400, and 'at an accurate Â' if Â ended it within 30% of the truth; "
        "kalman − broyden: the mean over seeds of the paired difference, and its 95% "
        "bootstrap interval)",
        [
            "σ px",
            *[f"err {k}" for k in UNTUNED],
            "kalman/broyden",
            "kalman gated",
            *[f"{regime} {k}" for regime, _, _ in REGIMES for k in UNTUNED],
            *[f"{regime} kalman − broyden [95%]" for regime, _, _ in REGIMES],
        ],
        rows1,
    )

    units, rows2 = {}, []
    for sigma in [0.0, *SIGMAS]:
        res = {}
        for name, make in UNITS.items():
            res[name] = {}
            for regime, gain, limit in REGIMES:
                steps, missed = loop_score(loop_runs(make, sigma, seeds, gain, limit))
                res[name][regime] = {"steps": steps, "failed_targets": missed}
            progress(f"σ={sigma} {name}: {res[name]}")
        units[str(sigma)] = res
        for regime, _, _ in REGIMES:
            rows2.append(
                [
                    sigma,
                    regime,
                    *[
                        f"{res[k][regime]['steps']:.1f}"
                        + (
                            f" ({res[k][regime]['failed_targets']} missed)"
                            if res[k][regime]["failed_targets"]
                            else ""
                        )
                        for k in UNITS
                    ],
                ]
            )
    t2 = table(
        f"(c2) the units, W alone against H = V + W: closed-loop steps over 6 targets, "
        f"{len(seeds)} seeds (a missed target counts 400)",
        ["σ px", "regime", *UNITS],
        rows2,
    )

    def no_worse(a, b, slack=1.05):
        return a["failed_targets"] <= b["failed_targets"] and a["steps"] <= slack * b["steps"]

    targets = {
        "untuned KalmanBroyden Jacobian error <= default Broyden's at every σ": all(
            u["kalman"]["jacobian_error"] <= u["broyden"]["jacobian_error"]
            for u in untuned.values()
        ),
        "untuned KalmanBroyden gates out < 5% of samples at every σ": all(
            u["kalman"]["gated_share"] < 0.05 for u in untuned.values()
        ),
        **{
            f"untuned KalmanBroyden {regime} closed loop no worse than default Broyden (5%) "
            "at every σ": all(
                no_worse(u["kalman"][regime], u["broyden"][regime]) for u in untuned.values()
            )
            for regime, _, _ in REGIMES
        },
        **{
            f"combined ({v}) no worse than distributed ({v}) (5%) under noise (σ >= 1)": all(
                no_worse(
                    units[str(s)][f"combined ({v})"][regime],
                    units[str(s)][f"distributed ({v})"][regime],
                )
                for s in (1.0, 2.0)
                for regime, _, _ in REGIMES
            )
            for v in ("gradient", "lstsq")
        },
    }
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'NOT met'}")
    write(
        "defaults",
        {
            "quick": quick,
            "untuned": untuned,
            "units": units,
            "targets": targets,
            "tables": [t1, t2],
        },
    )
    return 0 if all(targets.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
