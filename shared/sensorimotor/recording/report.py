"""A recording drawn: PNG figures and one ``index.html`` (``sensorimotor report``).

- ``error.png``: ‖y − y*‖ (scaled, as the controller measures it) and each feature
  against its target, over sim time;
- ``action.png``: the action u per task coordinate, and when the sim clipped it (step,
  workspace, joints) or held the robot;
- ``jacobian.png``: ‖Â − A‖_F / ‖A‖_F against the sampled truth, for the live estimate
  and for each replayed method;
- ``nis.png``: the live method's NIS per update (replayed through the same code), with
  the χ² band it should lie in;
- every time axis carries the run's events (liveliness, estimator events such as a
  takeover or recalibration, the controller's status changes) as marks.
"""

from __future__ import annotations

import html
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sensorimotor.recording import mcapfile, replay

#: Events drawn as marks (others are listed in the page only).
_MARKED = (
    "gone",
    "alive",
    "takeover",
    "recalibrated",
    "sim-restart",
    "status",
    "placed",
    "exploring",
    "inflated",
    "switched",
    "reset",
    "features",
)


def _views(contents: mcapfile.Contents) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = defaultdict(list)
    for r in contents.records:
        if r.topic.startswith("view/"):
            try:
                out[r.topic].append(json.loads(r.data))
            except ValueError:
                continue
    return out


def _events(views: dict[str, list[dict]]) -> list[dict]:
    evs = [e for e in views.get("view/events", []) if isinstance(e.get("t"), int | float)]
    return sorted(evs, key=lambda e: e["t"])


def _marked(events: list[dict]) -> list[dict]:
    """The events worth a mark: not a service's first appearance (every run starts with
    a burst of them), nor a sensor first seen by the estimator."""
    seen: set[str] = set()
    out = []
    for e in events:
        kind = e["event"].split(" ", 1)[0]
        if kind == "alive" and e["source"] not in seen:
            seen.add(e["source"])
            continue
        if kind in ("sensor-appeared", "sensor-alive") and e["t"] < 1.0:
            continue
        if any(kind.startswith(m) for m in _MARKED):
            out.append(e)
    return out


def _marks(ax, events: list[dict], label: bool = False) -> None:
    colours = {"gone": "tab:red", "alive": "tab:green", "status": "tab:gray"}
    for i, e in enumerate(_marked(events)):
        kind = e["event"].split(" ", 1)[0]
        c = colours.get(kind, "tab:purple")
        ax.axvline(e["t"], color=c, lw=0.8, ls=":", alpha=0.8)
        if label:
            text = e["event"].removeprefix("status ")
            ax.annotate(
                f"{e['source'].removeprefix('estimator:')}: {text}",
                (e["t"], 0.98 - 0.22 * (i % 3)),  # staggered: close events stay legible
                xycoords=("data", "axes fraction"),
                rotation=90,
                fontsize=6,
                va="top",
                ha="right",
                color=c,
            )


def _series(rows: list[dict], field: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """name → (t, value) of a view's map field (y, x, u, error...)."""
    acc: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
    for row in rows:
        for name, v in (row.get(field) or {}).items():
            if v is not None:
                acc[name][0].append(row["t"])
                acc[name][1].append(v)
    return {k: (np.asarray(t), np.asarray(v)) for k, (t, v) in acc.items()}


def write(path, out_dir, methods: list[str] | None = None) -> dict[str, Any]:
    """Draw the recording at ``path`` (and its parts) into ``out_dir``; returns what it
    wrote, with the replay's table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    contents = mcapfile.read_all(mcapfile.parts_of(path))
    views = _views(contents)
    events = _events(views)
    live = replay.live_of(contents)
    methods = list(dict.fromkeys([m for m in [live.method, *(methods or [])] if m]))
    replays = [replay.replay_method(contents, live, m) for m in methods]
    figures: list[tuple[str, str]] = []

    # --- error and features against targets
    ctrl = views.get("view/controller/state", [])
    feats = [r for k, v in views.items() if k.startswith("view/sensors/") for r in v]
    names = list(_series(ctrl, "target"))
    fig, axes = plt.subplots(
        1 + max(len(names), 1), 1, figsize=(9, 2.2 * (1 + len(names))), sharex=True, squeeze=False
    )
    ax = axes[0, 0]
    if ctrl:
        t = np.array([r["t"] for r in ctrl])
        e = np.array([np.nan if r["error_norm"] is None else r["error_norm"] for r in ctrl])
        ax.semilogy(t, e, color="k", lw=1)
    ax.set_ylabel("‖y − y*‖ (scaled)")
    ax.set_title("Error, and each feature against its target")
    _marks(ax, events, label=True)
    y_by_name = _series(feats, "y")
    for i, name in enumerate(names, start=1):
        ax = axes[i, 0]
        if name in y_by_name:
            ax.plot(*y_by_name[name], lw=0.8, label=f"{name} measured")
        tt, target = _series(ctrl, "target")[name]
        ax.step(tt, target, where="post", color="tab:red", lw=1, label=f"{name}*")
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=7)
        _marks(ax, events)
    axes[-1, 0].set_xlabel("sim time (s)")
    fig.tight_layout()
    fig.savefig(out / "error.png", dpi=110)
    plt.close(fig)
    figures.append(("error.png", "‖y − y*‖ and each feature against its target"))

    # --- action and clipping
    cmd = views.get("view/robot/command", [])
    st = views.get("view/robot/state", [])
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(9, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    for name, (t, u) in _series(cmd, "u").items():
        a1.plot(t, u, lw=0.8, label=name)
    a1.set_ylabel("u (task units per period)")
    a1.set_title("Action u, and when the sim clipped it or held the robot")
    a1.legend(loc="upper right", fontsize=7, ncol=4)
    _marks(a1, events, label=True)
    kinds = sorted({k for r in st for k in (r.get("clipped") or {})})
    rows = [*kinds, "holding"]
    for i, kind in enumerate(rows):
        t = np.array([r["t"] for r in st])
        on = np.array(
            [
                bool(r.get("holding"))
                if kind == "holding"
                else bool((r.get("clipped") or {}).get(kind))
                for r in st
            ]
        )
        if on.any():
            a2.plot(t[on], np.full(on.sum(), i), "|", ms=8)
    a2.set_yticks(range(len(rows)), rows)
    a2.set_ylim(-0.5, len(rows) - 0.5)
    a2.set_xlabel("sim time (s)")
    _marks(a2, events)
    fig.tight_layout()
    fig.savefig(out / "action.png", dpi=110)
    plt.close(fig)
    figures.append(("action.png", "the action u, and clipping"))

    # --- Jacobian error against truth
    truth = views.get("view/sim/jacobian", [])
    fig, ax = plt.subplots(figsize=(9, 3.5))
    live_err = [(r["t"], r["estimate_error"]) for r in truth if r.get("estimate_error") is not None]
    if live_err:
        t, v = np.array(live_err).T
        ax.semilogy(t, v, color="k", lw=1.5, label=f"live ({live.method})")
    for res in replays:
        if res.errors:
            t, v = np.array(res.errors).T
            ax.semilogy(t, v, lw=0.9, ls="--", label=f"replayed {res.method}")
    ax.set_ylabel("‖Â − A‖_F / ‖A‖_F")
    ax.set_xlabel("sim time (s)")
    ax.set_title("The Jacobian estimate's error against the simulator's truth (sampled)")
    ax.legend(fontsize=7)
    _marks(ax, events, label=True)
    fig.tight_layout()
    fig.savefig(out / "jacobian.png", dpi=110)
    plt.close(fig)
    figures.append(("jacobian.png", "the Jacobian error against the truth"))

    # --- NIS
    fig, ax = plt.subplots(figsize=(9, 3.2))
    first = replays[0] if replays else None
    if first is not None and first.nis:
        t, v = np.array(first.nis).T
        ax.semilogy(t, v, ".", ms=2, color="tab:blue", label=f"NIS ({first.method}, per update)")
        dof = len(live_rows(views)) or 1
        from sensorimotor.estimation.kalman import chi2_quantile

        lo, hi = chi2_quantile(0.025, dof), chi2_quantile(0.975, dof)
        ax.axhspan(lo, hi, color="tab:green", alpha=0.15, label=f"χ²({dof}) 95%")
        ax.legend(fontsize=7)
    else:
        ax.text(
            0.5,
            0.5,
            "no NIS: the live method is not a Kalman filter",
            ha="center",
            transform=ax.transAxes,
        )
    ax.set_ylabel("NIS")
    ax.set_xlabel("sim time (s)")
    ax.set_title("Normalised innovation squared")
    _marks(ax, events, label=True)
    fig.tight_layout()
    fig.savefig(out / "nis.png", dpi=110)
    plt.close(fig)
    figures.append(("nis.png", "NIS"))

    table = [r.summary() for r in replays]
    _page(out, path, contents, live, figures, events, table)
    return {
        "out": str(out),
        "figures": [f for f, _ in figures],
        "replay": table,
        "events": len(events),
    }


def live_rows(views: dict[str, list[dict]]) -> list[str]:
    """Feature names of the first features message (a sample's rows), from the views."""
    for k, rows in views.items():
        if k.startswith("view/sensors/") and rows:
            return list(rows[0].get("y") or {})
    return []


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}"
    return html.escape(str(v))


def _page(out: Path, path, contents, live, figures, events, table) -> None:
    times = [r.log_ns for r in contents.records]
    dur = (max(times) - min(times)) / 1e9 if times else 0.0
    head = [
        "method",
        "updates",
        "error_median",
        "error_final",
        "nis_median",
        "live_match",
        "live_compared",
    ]
    rows = "".join(
        "<tr>" + "".join(f"<td>{_fmt(r.get(h))}</td>" for h in head) + "</tr>" for r in table
    )
    evs = "".join(
        f"<tr><td>{e['t']:.2f}</td><td>{html.escape(e['source'])}</td>"
        f"<td>{html.escape(e['event'])}</td><td>{html.escape(e['detail'])}</td></tr>"
        for e in events
    )
    figs = "".join(
        f'<h2>{html.escape(cap)}</h2><img src="{name}" alt="{html.escape(cap)}">'
        for name, cap in figures
    )
    torn = (
        f"<p><b>The file ends torn</b> ({html.escape(contents.truncated)}): read up to its "
        "last complete chunk.</p>"
        if contents.truncated
        else ""
    )
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>sensorimotor run: {html.escape(str(path))}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}}
img{{max-width:100%}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;font-size:13px}}</style></head><body>
<h1>Run {html.escape(Path(str(path)).name)}</h1>
<p>Scene <b>{html.escape(live.scene)}</b>, robot {html.escape(live.robot)}, live estimator
<b>{html.escape(str(live.method))}</b>; {dur:.1f} s, {len(contents.records)} messages.</p>
{torn}
<h2>Replay (through the live estimator's code)</h2>
<table><tr>{"".join(f"<th>{h}</th>" for h in head)}</tr>{rows}</table>
<p>live_match: the largest |Â<sub>replay</sub> − Â<sub>live</sub>| over the live estimator's
published Jacobians of the same update count and time (live_compared of them).</p>
{figs}
<h2>Events</h2>
<table><tr><th>t (s)</th><th>source</th><th>event</th><th>detail</th></tr>{evs}</table>
</body></html>
"""
    (out / "index.html").write_text(page)
