"""Helpers shared by the benchmarks: one core, tables, JSON results."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def one_core() -> None:
    """Pin this process to one CPU and keep BLAS single-threaded (call before numpy)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def table(title: str, header: list[str], rows: list[list]) -> str:
    """Render a plain-text table and print it."""
    cells = [header] + [[f"{c:.4g}" if isinstance(c, float) else str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    line = "  ".join("-" * w for w in widths)
    out = [title, line, "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)), line]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells[1:]]
    text = "\n".join([*out, line, ""])
    print(text, flush=True)
    return text


def write(name: str, payload: dict) -> Path:
    """Write ``bench/results/<name>.json`` with the machine it ran on."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    payload = {
        "benchmark": name,
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": {
            "python": sys.version.split()[0],
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
        },
        **payload,
    }
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {path}", flush=True)
    return path


def progress(msg: str) -> None:
    print(f"  … {msg}", file=sys.stderr, flush=True)


def quick_arguments(doc: str, seeds: int = 5, quick_seeds: int = 2, runs: bool = False, argv=None):
    """The ``--quick`` flag every benchmark takes: (quick, the seeds to run); ``runs``:
    also ``--runs N``, the seeds when not quick (``seeds`` by default)."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer seeds and steps (a smoke run)")
    if runs:
        ap.add_argument("--runs", type=int, default=seeds, help=f"runs ({seeds})")
    a = ap.parse_args(argv)
    return a.quick, range(quick_seeds if a.quick else a.runs if runs else seeds)


def lockstep_rate(stack, seconds: float, warmup: float = 3.0) -> float:
    """Lockstep cycles per second of a running stack (a LocalStack, connected): the
    robot states' sequence numbers a subscriber sees over ``seconds``, after ``warmup``."""
    import msgpack

    seqs: list[tuple[float, int]] = []
    sub = stack.client.declare_subscriber(
        stack.key("robot/state"),
        lambda s: seqs.append((time.monotonic(), msgpack.unpackb(bytes(s.payload))["seq"])),
    )
    try:
        time.sleep(warmup)
        seqs.clear()
        time.sleep(seconds)
    finally:
        sub.undeclare()
    (t0, s0), (t1, s1) = seqs[0], seqs[-1]
    return (s1 - s0) / (t1 - t0)
