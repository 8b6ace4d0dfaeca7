"""Run every claim's experiment, write its figure and JSON, and render docs/results.md.

    python -m experiments                  # all ten, 20 report seeds: figures in docs/experiments/
    python -m experiments --only 3,10      # some of them (the page keeps the others' JSON)
    python -m experiments --quick          # a smoke run into build/experiments-quick/
    python -m experiments --quick --check  # ... and exit 1 unless every figure and number
                                           #     was produced and lies within its bound

Each claim's numbers come out of the run that drew its figure; the page is rendered from
the JSON (``python -m experiments.page`` renders it again, ``--check`` compares).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path

from experiments import page
from experiments._common import ROOT, VERDICTS, Context, write_result

CLAIMS = (
    "claim01_right_pseudoinverse",
    "claim02_normal_equation",
    "claim03_broyden_gain",
    "claim04_memory",
    "claim05_data",
    "claim06_structure",
    "claim07_combined",
    "claim08_beam",
    "claim09_ultrasound",
    "claim10_kalman",
)


def check(out: Path, numbers: list[int]) -> list[str]:
    """What is missing or out of bounds in ``out`` for claims ``numbers``."""
    problems = []
    for name in CLAIMS:
        mod = importlib.import_module(f"experiments.{name}")
        if mod.NUMBER not in numbers:
            continue
        path = out / f"{mod.SLUG}.json"
        if not path.is_file():
            problems.append(f"claim {mod.NUMBER}: no {path.name}")
            continue
        d = json.loads(path.read_text())
        fig = out / d["figure"]
        if not fig.is_file() or fig.read_bytes()[:8] != b"\x89PNG\r\n\x1a\n":
            problems.append(f"claim {mod.NUMBER}: no PNG figure {d['figure']}")
        for key, n in d["numbers"].items():
            v, (lo, hi) = n["value"], n["bound"]
            if v is None or not (lo is None or v >= lo) or not (hi is None or v <= hi):
                problems.append(f"claim {mod.NUMBER}: {key} = {v} outside [{lo}, {hi}]")
        if d["verdict"] not in VERDICTS:
            problems.append(f"claim {mod.NUMBER}: verdict {d['verdict']!r}")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, shorter runs: a smoke run")
    ap.add_argument("--only", default="", help="claim numbers, comma-separated (default: all)")
    ap.add_argument(
        "--out",
        type=Path,
        help="where figures and JSON go (default: "
        "docs/experiments, or build/experiments-quick with --quick)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="worker processes (default: 2)",
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="exit 1 unless every figure and number was produced within bounds",
    )
    a = ap.parse_args(argv)
    try:
        numbers = [int(x) for x in a.only.split(",") if x.strip()] or list(range(1, 11))
    except ValueError:
        ap.error(f"--only: expected claim numbers like 3,10, got {a.only!r}")
    if not set(numbers) <= set(range(1, 11)):
        ap.error(f"--only: claims are numbered 1 to 10, got {a.only!r}")
    out = a.out or (ROOT / ("build/experiments-quick" if a.quick else "docs/experiments"))
    ctx = Context(out, a.quick, max(1, a.workers))
    t_all = time.monotonic()
    for i, name in enumerate(CLAIMS):
        mod = importlib.import_module(f"experiments.{name}")
        if mod.NUMBER not in numbers:
            continue
        ctx.label = f"claim {mod.NUMBER}"
        print(f"[{i + 1}/{len(CLAIMS)}] claim {mod.NUMBER}: {mod.CLAIM}", flush=True)
        t0 = time.monotonic()
        result = mod.run(ctx)
        result.seconds = round(time.monotonic() - t0, 1)
        result.quick = a.quick
        write_result(out, result)
        print(f"    {result.verdict} ({result.seconds:.0f} s)", flush=True)
        for text, ok in result.criteria:
            print(f"      [{'x' if ok else ' '}] {text}", flush=True)
    total = time.monotonic() - t_all
    print(f"all done in {total / 60:.1f} min", flush=True)
    results_page = out / "results.md" if a.out or a.quick else ROOT / "docs" / "results.md"
    page.write(out, results_page)
    print(f"wrote {results_page}", flush=True)
    if a.check:
        problems = check(out, numbers)
        for p in problems:
            print(f"check: {p}", file=sys.stderr)
        return 1 if problems else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
