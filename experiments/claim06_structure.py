"""Claim 6: structure-based estimation recovers physical parameters, and breaks under
unmodelled changes until it re-adapts.

The ultrasound probe in MuJoCo, its three sensors as the services run them, the
parametric model y = L(x)π (the scene's structure: Hooke's law for φ, μ affine in the
in-plane motion, ω affine in the rotation) from Â = 0, fed by an exploration: small
random motions about home (a third of ``max_step`` per coordinate, pulled back towards
home so that the inclusion stays in the slice).  Two unmodelled changes:

- at step :data:`STIFFEN` the tissue's stiffness doubles (6000 N/m nominal);
- at step :data:`RELOCATE` the camera is turned 3° about the world's y axis without
  telling anyone: the ω it measures, through its old calibration, is off by that much.

Every :data:`EVERY` steps, and at each change, the recovered stiffness k = −π_φ is
compared with the truth, −∂φ/∂p_z (the sim's finite differences over one control
period); after the relocation, the model's prediction of ω with what the camera
measures.
"""

from __future__ import annotations

import numpy as np

from experiments._common import Context, Number, Result, band, pyplot, save_figure, spread
from experiments._scenes import explore_step, seeded
from sensorimotor.logic.loop import Loop
from sensorimotor.scenes import UltrasoundScene

NUMBER, SLUG = 6, "06-structure"
CLAIM = (
    "Structure-based estimation recovers physical parameters (stiffness, feature "
    "location, transforms), and breaks under unmodelled changes (a changed tissue, a "
    "relocated sensor) until it re-adapts."
)
STIFFEN, RELOCATE, END, EVERY = 300, 600, 900, 10
TILT = np.radians(3.0)
WITHIN = 0.2  # stiffness counted as recovered within 20% of the truth


def one(seed: int, stiffen: int, relocate: int, end: int) -> dict:
    sensors = seeded(["camera", "force", "ultrasound"], seed)
    rng = np.random.default_rng(seed)
    step = np.asarray(UltrasoundScene.max_step) / 3
    with Loop("ultrasound", sensors, method="parametric", A0="zeros") as L:
        sc, f = L.scene, L.fusion
        home = sc.x_target.copy()
        lo, hi = sc.workspace_bounds()
        k_est, k_true, at, omega_err = [], [], [], []
        for t in range(end):
            if t == stiffen:
                sc.set_params({"tissue_stiffness": 2 * UltrasoundScene.PARAMS["tissue_stiffness"]})
            if t == relocate:
                L.sensor("camera").relocate({"rotate": [0.0, TILT, 0.0], "announce": False})
            # a random step, pulled back towards home by a tenth of the way
            u = step * rng.uniform(-1, 1, 6) - 0.1 * (sc.x_target - home)
            # (and at each change: what the model predicted when it first showed)
            check = t % EVERY == EVERY - 1 or t in (stiffen, relocate)
            if check:  # the model's prediction here, before it learns from this step
                y_hat = f.estimator.predict(sc.x_target) * f.fscale
            y = explore_step(L, np.clip(u, lo - sc.x_target, hi - sc.x_target))
            if check:
                phys = f.report().get("physical", {})
                k_est.append(phys.get("stiffness", np.nan))
                k_true.append(float(-sc.ground_truth_jacobian()[1, 2]))
                at.append(t + 1)
                # against the camera's (noisy) ω, where it measured it
                omega_err.append(float(y_hat[2] - y.get("omega", np.nan)))
        phys = f.report().get("physical", {})
    return {
        "seed": seed,
        "at": at,
        "k_est": k_est,
        "k_true": k_true,
        "omega_err": omega_err,
        "physical": phys,
    }


def run(ctx: Context) -> Result:
    s, r, e = ctx.pick((STIFFEN, RELOCATE, END), (150, 300, 450))
    runs = ctx.map(one, [(seed, s, r, e) for seed in ctx.report_seeds], "explorations")
    at = np.array(runs[0]["at"])
    rel = [np.array(x["k_est"]) / np.array(x["k_true"]) - 1.0 for x in runs]
    before = at <= s
    during = (at > s) & (at <= r)

    def segment_end(mask):
        return spread([abs(v[mask][-1]) for v in rel])

    k1, k2 = segment_end(before), segment_end(during)
    jump = spread([abs(v[during][0]) for v in rel])

    def back(v):
        idx = np.flatnonzero(during)
        for i in idx:
            if np.all(np.abs(v[i : idx[-1] + 1]) <= WITHIN):
                return int(at[i] - s)
        return None

    readapt = spread([back(v) for v in rel])
    om = [np.array(x["omega_err"]) for x in runs]
    after = at > r
    om_before = spread([np.median(np.abs(v[during][-10:])) for v in om])
    om_jump = spread([np.abs(v[after][0]) for v in om])
    om_end = spread([np.median(np.abs(v[after][-10:])) for v in om])
    truth_k = spread([x["k_true"][np.flatnonzero(before)[-1]] for x in runs])

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    ax = axes[0]
    q1, med, q3 = band([x["k_est"] for x in runs])
    ax.plot(at, med, label="recovered k = −π_φ (median)")
    ax.fill_between(at, q1, q3, alpha=0.25)
    q1, med, q3 = band([x["k_true"] for x in runs])
    ax.plot(at, med, "k--", label="truth −∂φ/∂p_z")
    for t, label in ((s, "tissue ×2 stiffer"), (r, "camera turned 3°")):
        ax.axvline(t, color="grey", ls=":")
        ax.text(t + 5, 0.95, label, transform=ax.get_xaxis_transform(), fontsize=7)
    ax.set(
        xlabel="step (50 ms)",
        ylabel="stiffness (N/m)",
        title=f"Hooke's slope, {len(runs)} seeds (median, IQR)",
    )
    ax.set_ylim(0, 1.5 * np.nanmax(med))
    ax.legend(fontsize=7, loc="lower right")
    ax = axes[1]
    q1, med, q3 = band([1e3 * np.abs(v) for v in om])
    ax.semilogy(at, med, label="|ω̂ − ω measured| (median)")
    ax.fill_between(at, q1, q3, alpha=0.25)
    for t in (s, r):
        ax.axvline(t, color="grey", ls=":")
    ax.axhline(1e3 * TILT, color="k", ls="--", lw=1, label="the camera's turn, 3°")
    ax.set(
        xlabel="step (50 ms)",
        ylabel="ω prediction error (mrad)",
        title="the orientation model, through the camera's calibration",
    )
    ax.legend(fontsize=7)
    figure = save_figure(fig, ctx.figure_path(SLUG))

    numbers = {
        "truth_k": Number(
            truth_k["median"], "N/m", "true stiffness −∂φ/∂p_z before the change", (500, 20000)
        ),
        "k_error_before": Number(k1["median"], "", "|k̂/k − 1| before the change", (0, 10)),
        "k_error_jump": Number(
            jump["median"], "", "|k̂/k − 1| just after the tissue stiffened", (0, 10)
        ),
        "k_error_after": Number(k2["median"], "", "|k̂/k − 1| before the relocation", (0, 10)),
        "k_readapt": Number(
            readapt["median"] if readapt["median"] is not None else float(r - s),
            "steps",
            "steps to re-adapt within 20%",
            (0, r - s),
        ),
        "omega_before": Number(om_before["median"], "rad", "|ω̂ − ω| before the relocation", (0, 1)),
        "omega_jump": Number(om_jump["median"], "rad", "|ω̂ − ω| just after it", (0, 1)),
        "omega_end": Number(om_end["median"], "rad", "|ω̂ − ω| at the end", (0, 1)),
    }
    criteria = [
        (
            f"from Â = 0 the stiffness is recovered to {100 * k1['median']:.0f}% (median "
            f"|k̂/k − 1|, IQR {100 * k1['q1']:.0f}–{100 * k1['q3']:.0f}%) of the truth "
            f"{truth_k['median']:.0f} N/m",
            k1["median"] < WITHIN,
        ),
        (
            f"the stiffened tissue breaks it (error {100 * jump['median']:.0f}% just after) "
            f"until it re-adapts: within 20% after {readapt['median']} steps "
            f"({readapt['missing']} runs never), {100 * k2['median']:.0f}% at the next change",
            jump["median"] > 2 * k1["median"]
            and readapt["median"] is not None
            and k2["median"] < WITHIN,
        ),
        (
            f"the silently turned camera breaks the orientation model (|ω̂ − ω| from "
            f"{1e3 * om_before['median']:.1f} to {1e3 * om_jump['median']:.1f} mrad) until "
            f"it re-adapts ({1e3 * om_end['median']:.1f} mrad at the end)",
            om_jump["median"] > 3 * om_before["median"]
            and om_end["median"] < 2 * om_before["median"],
        ),
    ]
    why = ""
    if not criteria[0][1] or not (criteria[1][1]):
        why = (
            "Hooke's slope is fitted from φ over the presses' p_z: the force noise "
            f"({UltrasoundScene.sensors['force']().noise[0]:g} N) over presses of a "
            "millimetre bounds it."
        )
    return Result(
        NUMBER,
        SLUG,
        CLAIM,
        scene="ultrasound probe (n = 6, m = 3: μ, φ, ω), MuJoCo, three sensors",
        method=(
            f"parametric model from Â = 0 (library defaults: recursive least squares, "
            f"inflated on a 6σ innovation), random exploration about home; tissue ×2 at "
            f"step {s}, camera turned 3° unannounced at step {r}, {e} steps; "
            f"{len(runs)} report seeds; nothing tuned; "
            "the inclusion's location and the image scale are recovered in claim 9"
        ),
        criteria=criteria,
        numbers=numbers,
        figure=figure,
        why=why,
    )
