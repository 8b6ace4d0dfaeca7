"""Render every benchmark's results (bench/results/*.json) into docs/benchmarks.md.

    python bench/report.py            # after running the benchmarks
    python bench/report.py --check    # exit 1 if docs/benchmarks.md is not what the JSON says

Nothing on that page is typed by hand: each table is the one its benchmark printed, or
is built here from the rows it wrote.  When the JSON and the page disagree, the test
suite says so (tests/unit/test_docs.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
PAGE = HERE.parent / "docs" / "benchmarks.md"

#: Each benchmark's command, and what it measures, in the page's order.
BENCHMARKS = {
    "estimators_cost": (
        "python bench/estimators.py cost",
        "µs per update of each estimator; the Kalman fast path against Broyden and filterpy",
    ),
    "estimators_quality": (
        "python bench/estimators.py quality",
        "Jacobian error and closed-loop steps on the planar arm map, against noise",
    ),
    "defaults": (
        "python bench/defaults.py",
        "the library's untuned defaults on a pixel-scale map, and the units' H = V + W "
        "against W alone",
    ),
    "sim": (
        "python bench/sim.py",
        "raw MuJoCo stepping against the sim service's loop; the lockstep round trip",
    ),
    "camera": (
        "python bench/camera.py",
        "the camera pipeline's rate and accuracy at 320×240 and 640×480, one core",
    ),
    "loop": (
        "python bench/loop.py",
        "the in-process closed loop: every method against the oracle, relocation, swap",
    ),
    "memory": (
        "python bench/memory.py",
        "the distributed units' memory on the beam: a tour of three regions and back",
    ),
    "memory_zenoh": (
        "python bench/memory_zenoh.py",
        "the same tour over Zenoh from a plain client, every service a process, measured "
        "from a recording of each run",
    ),
    "closed_loop": (
        "python bench/closed_loop.py",
        "over Zenoh, every service a process: cycles/s, features→command latency, steps",
    ),
    "secure": (
        "python bench/secure.py",
        "the secure profile's cost (TLS, mTLS, passwords, ACL) on the lockstep cycle rate, "
        "as a ratio against plain TCP in the same run",
    ),
    "stiffness": (
        "python bench/stiffness.py",
        "the ultrasound's tissue stiffness from the structure-based model over Zenoh, "
        "against the sim's truth, at nominal and doubled",
    ),
    "omega": (
        "python bench/omega.py",
        "the ultrasound's ω loop over Zenoh (m = 5, the probe's 3-D orientation), with the "
        "structure-based model: convergence and its physical parameters",
    ),
    "scratch": (
        "python bench/scratch.py",
        "from A0 = 0 over Zenoh, every scene: the controller's exploring probes, then the "
        "servo, and the columns learned",
    ),
    "recording": (
        "python bench/recording.py",
        "the recorder's cost on the lockstep cycle rate and its CPU, a recording's size "
        "per minute, and the replay's speed",
    ),
    "flood": (
        "python bench/flood.py",
        "every service's memory under a 20 s flood of every key and queryable, and the "
        "loop afterwards",
    ),
}


def _fence(text: str) -> str:
    return "```\n" + text.rstrip() + "\n```\n"


def _md(header: list[str], rows: list[list]) -> str:
    def cell(v) -> str:
        if v is None:
            return "—"
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    out = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _camera(d: dict) -> str:
    rows = [
        [
            r["scene"],
            f"{r['width']}×{r['height']}",
            r["render_ms"],
            r["sample_ms"],
            r["rate_hz"],
            ", ".join(f"{e:.3g}" for e in r["mean_abs_error"]),
            ", ".join(f"{e:.3g}" for e in r["max_abs_error"]),
        ]
        for r in d["rows"]
    ]
    head = ["scene", "size", "render ms", "sample ms", "rate Hz", "mean abs error", "max abs error"]
    return (
        _md(head, rows)
        + f"\nTarget ≥ {d['target_hz_320x240']:g} Hz at 320×240: "
        + ("met.\n" if d["target_met"] else "NOT met.\n")
    )


def _closed_loop(d: dict) -> str:
    rate = d["lockstep_cycles_per_s"]
    lat = d["latency"]
    out = _md(
        ["lockstep cycles/s (camera)", "(tracker)", "latency p50 ms", "p99 ms", "max ms"],
        [[rate["camera"], rate["tracker"], lat["p50_ms"], lat["p99_ms"], lat["max_ms"]]],
    )
    rows = [
        [
            r["scene"],
            r["method"],
            r["steps"],
            d["steps_over_oracle"].get(f"{r['scene']}/{r['method']}"),
            r["final_ratio"],
        ]
        for r in d["convergence"]
    ]
    return out + "\n" + _md(["scene", "method", "steps to 5%", "× oracle", "final ‖e‖/‖e0‖"], rows)


def section(name: str, d: dict) -> str:
    command, what = BENCHMARKS[name]
    m = d.get("machine", {})
    parts = [
        f"## {name}\n",
        f"`{command}`: {what}.  Run {d.get('when', '?')} on Python {m.get('python', '?')}, "
        f"{m.get('cpus', '?')} CPUs.\n",
    ]
    if name == "camera":
        parts.append(_camera(d))
    elif name == "closed_loop":
        parts.append(_closed_loop(d))
    else:
        tables = d.get("tables") or ([d["table"]] if "table" in d else [])
        parts += [_fence(t) for t in tables]
    targets = d.get("targets")
    if isinstance(targets, dict) and targets:
        parts.append(
            "Targets:\n\n"
            + "".join(f"- {k}: {'met' if v else '**not met**'}\n" for k, v in targets.items())
        )
    return "\n".join(parts)


def render() -> str:
    head = (
        "# Benchmarks\n\n"
        "Generated by `python bench/report.py` from `bench/results/*.json`: every number "
        "here is one a benchmark wrote.  Each benchmark prints its tables and writes its "
        "JSON; speed is measured as ratios against a baseline in the same run where it "
        "can be, as these machines are shared and noisy.\n\n"
    )
    body = []
    for name in BENCHMARKS:
        path = RESULTS / f"{name}.json"
        if path.exists():
            body.append(section(name, json.loads(path.read_text())))
        else:
            body.append(f"## {name}\n\nNo results yet: run `{BENCHMARKS[name][0]}`.\n")
    return head + "\n".join(body)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="compare, do not write")
    a = ap.parse_args(argv)
    text = render()
    if a.check:
        same = PAGE.exists() and PAGE.read_text() == text
        print(f"{PAGE}: {'up to date' if same else 'stale: run python bench/report.py'}")
        return 0 if same else 1
    PAGE.parent.mkdir(exist_ok=True)
    PAGE.write_text(text)
    print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
