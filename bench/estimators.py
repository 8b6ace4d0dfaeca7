"""Estimator benchmarks: (a) cost per update, (b) quality on the planar-arm camera map.

    python bench/estimators.py cost       # µs per update, one core
    python bench/estimators.py quality    # Jacobian error and closed-loop steps
    python bench/estimators.py            # both

Writes bench/results/estimators_cost.json and bench/results/estimators_quality.json.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import one_core, progress, table, write

one_core()

import numpy as np  # noqa: E402

from sensorimotor import defaults  # noqa: E402
from sensorimotor.control import motor_action, pushed_beyond  # noqa: E402
from sensorimotor.estimation import (  # noqa: E402
    Broyden,
    GradientDescent,
    KalmanBroyden,
    KalmanBroydenReference,
)
from sensorimotor.logic.bounds import BoundProbe  # noqa: E402
from sensorimotor.problems import PlanarArmCamera, explore  # noqa: E402

SIZES = [(2, 4), (5, 6), (50, 6), (200, 7), (1000, 7)]
#: The filterpy reference is O((m(n+1))³) a step: skip it beyond this state size.
REFERENCE_MAX_STATE = 400


# --------------------------------------------------------------------------- (a) cost
def _stream(m, n, T, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(m, n))
    U = 0.1 * rng.normal(size=(T, n))
    X = np.cumsum(U, axis=0)
    Y = X @ A.T + 0.01 * rng.normal(size=(T, m))
    return U, Y


def _pass(make, U, Y) -> float:
    """Seconds per ``observe`` for one pass of the stream through a fresh estimator."""
    est = make()
    est.observe(U[0], Y[0])
    t0 = time.perf_counter()
    for u, y in zip(U[1:], Y[1:], strict=True):
        est.observe(u, y)
    return (time.perf_counter() - t0) / (len(U) - 1)


def bench_cost(quick: bool = False, repeats: int = 7) -> dict:
    makers = {
        "broyden": lambda m, n: Broyden(m, n, gain=0.3),
        "gradient": lambda m, n: GradientDescent(m, n, rate=0.5),
        "kalman": lambda m, n: KalmanBroyden(m, n, 1e-6, 1e-4, P0=1.0),
        "kalman_diff": lambda m, n: KalmanBroyden(m, n, 1e-6, 1e-4, P0=1.0, filter_features=False),
        "kalman_filterpy": lambda m, n: KalmanBroydenReference(m, n, 1e-6, 1e-4, P0=1.0),
    }
    rows, results = [], []
    for m, n in SIZES:
        T = 500 if quick else 2000
        U, Y = _stream(m, n, T)
        use_ref = m * (n + 1) <= REFERENCE_MAX_STATE
        T_ref = 30 if m * (n + 1) > 100 else 300
        # Interleave the estimators within each repeat, so that the machine's load drifts
        # alike over all of them and their ratios stay meaningful; the first pass warms up.
        samples = {name: [] for name in makers}
        for rep in range(repeats + 1):
            for name, make in makers.items():
                if name == "kalman_filterpy":
                    if not use_ref or rep > 3:
                        continue
                    t = _pass(lambda make=make, m=m, n=n: make(m, n), U[:T_ref], Y[:T_ref])
                else:
                    t = _pass(lambda make=make, m=m, n=n: make(m, n), U, Y)
                if rep:
                    samples[name].append(t)
        cost = {k: (1e6 * float(np.median(v)) if v else None) for k, v in samples.items()}
        progress(f"({m},{n}) " + ", ".join(f"{k} {v:.1f} µs" for k, v in cost.items() if v))
        ratio = cost["kalman"] / cost["broyden"]
        speedup = (
            None if cost["kalman_filterpy"] is None else cost["kalman_filterpy"] / cost["kalman"]
        )
        results.append(
            {
                "m": m,
                "n": n,
                "us_per_update": cost,
                "kalman_over_broyden": ratio,
                "filterpy_over_kalman": speedup,
                "kalman_updates_per_s": 1e6 / cost["kalman"],
            }
        )
        rows.append(
            [
                f"({m},{n})",
                *[("skipped" if cost[k] is None else cost[k]) for k in makers],
                ratio,
                "-" if speedup is None else speedup,
                1e6 / cost["kalman"],
            ]
        )
    text = table(
        "(a) cost per update, µs (one core; median of repeated passes)",
        ["(m,n)", *makers, "kalman/broyden", "filterpy/kalman", "kalman upd/s"],
        rows,
    )
    by = {(r["m"], r["n"]): r for r in results}
    targets = {
        "fast path <= 3x Broyden (every size)": all(r["kalman_over_broyden"] <= 3 for r in results),
        "fast path >= 100x faster than filterpy at (50,6)": (
            by[(50, 6)]["filterpy_over_kalman"] or 0
        )
        >= 100,
        ">= 10000 updates/s at (200,7)": by[(200, 7)]["kalman_updates_per_s"] >= 10_000,
    }
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'NOT met'}")
    write("estimators_cost", {"results": results, "targets": targets, "table": text})
    return targets


# ------------------------------------------------------------------------ (b) quality
ARM = PlanarArmCamera()
SIGMAS = [0.0, 0.25, 1.0, 2.0]
GRID = {
    "broyden": [0.02, 0.05, 0.1, 0.2, 0.5, 1.0],
    "gradient": [0.05, 0.1, 0.2, 0.5, 1.0],  # relative to the mean ‖u‖² (0 < rate < 2)
    "kalman": [0.3, 1.0, 3.0, 10.0, 30.0],  # process noise, (px/rad)² per step
    "kalman_diff": [0.3, 1.0, 3.0, 10.0, 30.0],
    # order 2: (process noise of Â, of each Hessian entry)
    "kalman2": [(0.03, 1.0), (0.03, 3.0), (0.1, 3.0), (0.3, 10.0), (1.0, 30.0)],
}
#: Broyden and gradient descent skip motions below a quarter of the exploration step
#: (and carry them into the next): the clipped steps at the box's edges would otherwise
#: divide noise by a tiny ‖u‖².
MIN_STEP = 0.005
X0 = np.array([0.3, 1.2])


def make_estimator(name, param, sigma, A0=None):
    r = max(sigma, 0.1) ** 2  # the sensor's declared variance (floored: the map is nonlinear)
    if name == "broyden":
        return Broyden(2, 2, gain=param, A0=A0, min_step=MIN_STEP)
    if name == "gradient":
        return GradientDescent(2, 2, rate=param, A0=A0, min_step=MIN_STEP)
    if name == "kalman2":
        q_a, q_h = param
        return KalmanBroyden(
            2,
            2,
            process_noise=q_a,
            measurement_noise=r,
            A0=A0,
            P0=1e5,
            order=2,
            hessian_process_noise=q_h,
            P0_hessian=1e6,
        )
    return KalmanBroyden(
        2,
        2,
        process_noise=param,
        measurement_noise=r,
        A0=A0,
        P0=1e5,
        filter_features=(name == "kalman"),
    )


def _observe(est, u, y, x):
    return est.observe(u, y, x=x) if est.needs_x else est.observe(u, y)


def jacobian_error(name, param, sigma, seeds, steps=2000, step=0.02, make=None):
    """Mean over seeds of the mean relative error ‖Â − A‖/‖A‖ after 300 steps.

    Returns (mean, median) over the seeds: the per-path errors are heavy-tailed (a path
    that lingers where the map bends sharply can ruin a fixed-gain estimate for a while).
    ``make(sigma, A0)``, if given, builds the estimator instead of ``name``/``param``.
    """
    errs = []
    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        x = X0.copy()
        est = make(sigma, crude_guess(x)) if make else make_estimator(name, param, sigma)
        _observe(est, np.zeros(2), ARM.features(x) + sigma * rng.standard_normal(2), x)
        e = []
        for t, (u, x) in enumerate(explore(ARM, steps, step, seed, x0=X0)):
            _observe(est, u, ARM.features(x) + sigma * rng.standard_normal(2), x)
            if t >= 300:
                A = ARM.jacobian(x)
                e.append(np.linalg.norm(est.jacobian_at(x) - A) / np.linalg.norm(A))
        errs.append(np.mean(e))
    return float(np.mean(errs)), float(np.median(errs))


def crude_guess(x):
    """A0 for closed loop: the true Jacobian at x rotated by 35° and scaled by 0.6."""
    c, s = np.cos(0.6), np.sin(0.6)
    return 0.6 * np.array([[c, -s], [s, c]]) @ ARM.jacobian(x)


#: The position interface's bound on one step, per joint (rad), u scaled as a whole to it,
#: as every scene's ``max_step`` does: with the true Jacobian the aggressive law's steps
#: are 0.26 rad at the median and 0.66 at the 99th percentile.  Unbounded, a wrong Â sent
#: the arm several radians at once into a corner of its box, and the missed targets were
#: a lottery on those jumps (30 seeds of 6 targets: default Broyden missed 0–3, untuned
#: Kalman 4–5, each of those with Â within 30% of the truth, and the paired 95% intervals
#: of their difference in steps were ±100 wide).
MAX_STEP = 0.5
#: Closed-loop regimes: (name, gain λ, saturation limit in px).  In the gentle one the
#: error shrinks by a third a step and every estimator keeps up; in the aggressive one the
#: robot's steps are ~0.26 rad (the median with the true Jacobian), so that the Jacobian
#: changes a lot between samples.
REGIMES = [("gentle", 0.3, 30.0), ("aggressive", 1.0, 50.0)]


def closed_loop_steps(
    name, param, sigma, seed, gain, limit, targets=6, tol=5.0, cap=400, make=None, misses=None
):
    """Steps to reach each target of a sequence (true error < tol px), summed; and the
    number of targets not reached within ``cap`` steps.  ``make(sigma, A0)``, if given,
    builds the estimator instead of ``name``/``param``.

    The law, on a position interface that bounds each step (``MAX_STEP``) and clips at
    the box, with the controller's probe out of a joint bound (``BoundProbe`` with its
    defaults): pinned in a corner of the box by a wrong Â, a bare law stays there for
    good, for every estimator, and the missed targets measured that and not the
    estimate.  ``misses``, a list, gets the relative Jacobian error ‖Â − A‖/‖A‖ at the
    end of each missed target: small, the robot is in a local minimum at the joint
    limits that no estimate would get it out of; large, the estimate kept it there."""
    rng = np.random.default_rng(2000 + seed)
    goals = [ARM.features(q) for q in rng.uniform([-1.0, 0.6], [1.5, 2.2], size=(targets, 2))]
    x = X0.copy()
    if make is not None:
        est = make(sigma, crude_guess(x))
    else:
        est = None if name == "oracle" else make_estimator(name, param, sigma, crude_guess(x))
    y = ARM.features(x) + sigma * rng.standard_normal(2)
    if est is not None:
        _observe(est, np.zeros(2), y, x)
    total, failed = 0, 0
    c = defaults.CONTROLLER
    bound_probe = BoundProbe(c["probe_after"], c["probe_fraction"])
    for goal in goals:
        k = 0
        bound_probe.reset()
        while k < cap and np.linalg.norm(ARM.features(x) - goal) >= tol:
            k += 1
            A = ARM.jacobian(x) if est is None else est.jacobian_at(x)
            u = motor_action(A, y, goal, gain=gain, limit=limit, damping=1.0)
            sides = pushed_beyond(x, u, ARM.lower, ARM.upper)
            probe = bound_probe.step(sides, ARM.lower, ARM.upper, np.linalg.norm(y - goal), False)
            u = u if probe is None else probe
            u = u / max(1.0, float(np.max(np.abs(u))) / MAX_STEP)
            x_new = np.clip(x + u, ARM.lower, ARM.upper)
            u, x = x_new - x, x_new
            y = ARM.features(x) + sigma * rng.standard_normal(2)
            if est is not None:
                _observe(est, u, y, x)
        total += k
        failed += k == cap
        if k == cap and misses is not None:
            truth = ARM.jacobian(x)
            A = truth if est is None else est.jacobian_at(x)
            misses.append(float(np.linalg.norm(A - truth) / np.linalg.norm(truth)))
    return total, failed


def bench_quality(quick: bool = False) -> dict:
    seeds = range(3 if quick else 12)
    loop_seeds = range(3 if quick else 6)
    results = {}
    rows_err, rows_loop = [], []
    for sigma in SIGMAS:
        res = {"jacobian_error": {}, "closed_loop_steps": {}, "best_param": {}}
        for name, grid in GRID.items():
            scores = {p: jacobian_error(name, p, sigma, seeds) for p in grid}
            best = min(scores, key=lambda p: scores[p][0])
            res["jacobian_error"][name] = scores[best][0]
            res.setdefault("jacobian_error_median_of_seeds", {})[name] = scores[best][1]
            res["best_param"][name] = {"jacobian_error": best}
            progress(
                f"σ={sigma} {name}: error {scores[best][0]:.4f} (median {scores[best][1]:.4f})"
                f" at {best}"
            )
        for regime, gain, limit in REGIMES:
            out = res["closed_loop_steps"].setdefault(regime, {})
            for name in ["oracle", *GRID]:
                grid = [None] if name == "oracle" else GRID[name]
                best, best_score = None, None
                for p in grid:
                    runs = [closed_loop_steps(name, p, sigma, s, gain, limit) for s in loop_seeds]
                    score = (sum(r[1] for r in runs), float(np.mean([r[0] for r in runs])))
                    if best_score is None or score < best_score:
                        best, best_score = p, score
                out[name] = {"steps": best_score[1], "failed_targets": best_score[0]}
                if name != "oracle":
                    res["best_param"][name][f"closed_loop_{regime}"] = best
                progress(
                    f"σ={sigma} {regime} {name}: {best_score[1]:.1f} steps "
                    f"({best_score[0]} targets missed) at {best}"
                )
        je, jm = res["jacobian_error"], res["jacobian_error_median_of_seeds"]
        rows_err.append(
            [
                sigma,
                *[je[k] for k in GRID],
                je["kalman"] / je["broyden"],
                je["kalman2"] / je["broyden"],
                jm["kalman"] / jm["broyden"],
            ]
        )
        for regime, _, _ in REGIMES:
            cl = res["closed_loop_steps"][regime]
            rows_loop.append(
                [
                    sigma,
                    regime,
                    *[
                        f"{cl[k]['steps']:.1f}"
                        + (
                            f" ({cl[k]['failed_targets']} missed)"
                            if cl[k]["failed_targets"]
                            else ""
                        )
                        for k in ["oracle", *GRID]
                    ],
                    cl["kalman"]["steps"] / cl["oracle"]["steps"],
                    cl["kalman2"]["steps"] / cl["oracle"]["steps"],
                ]
            )
        results[str(sigma)] = res
    t1 = table(
        "(b1) mean relative Jacobian error under random exploration (best-tuned gain)",
        ["σ px", *GRID, "kalman/broyden", "kalman2/broyden", "(medians) k/b"],
        rows_err,
    )
    t2 = table(
        f"(b2) closed-loop steps to reach 6 targets, {len(loop_seeds)} seeds (best-tuned "
        "gain; a missed target counts 400 steps)",
        ["σ px", "regime", "oracle", *GRID, "kalman/oracle", "kalman2/oracle"],
        rows_loop,
    )
    r1 = results["1.0"]
    je = r1["jacobian_error"]
    targets = {}
    for k in ("kalman", "kalman2"):
        label = "order 1" if k == "kalman" else "order 2"
        targets[f"KalmanBroyden ({label}) Jacobian error <= 0.6x Broyden at σ=1"] = (
            je[k] <= 0.6 * je["broyden"]
        )
        for regime, _, _ in REGIMES:
            cl = r1["closed_loop_steps"][regime]
            targets[f"KalmanBroyden ({label}) {regime} closed loop <= 1.4x oracle at σ=1"] = (
                cl[k]["steps"] <= 1.4 * cl["oracle"]["steps"] and not cl[k]["failed_targets"]
            )
            targets[f"KalmanBroyden ({label}) {regime} closed loop < Broyden at σ=1"] = (
                cl[k]["steps"] < cl["broyden"]["steps"]
            )
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'NOT met'}")
    write(
        "estimators_quality",
        {
            "sigmas": SIGMAS,
            "grid": GRID,
            "results": results,
            "targets": targets,
            "tables": [t1, t2],
        },
    )
    return targets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", nargs="?", choices=["cost", "quality", "all"], default="all")
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    args = ap.parse_args()
    met = {}
    if args.which in ("cost", "all"):
        met.update(bench_cost(args.quick))
    if args.which in ("quality", "all"):
        met.update(bench_quality(args.quick))
    return 0 if all(met.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
