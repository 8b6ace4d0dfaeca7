"""The recorder's cost, a recording's size, and the replay's speed.

    python bench/recording.py [--quick] [--seconds 10] [--rounds 4] [--minute 60]

1. **Cost.**  Each round starts the planar stack in lockstep twice, with and without the
   recorder (alternating which comes first), every service its own process; the rate is
   the lockstep cycles per second a subscriber sees over ``--seconds`` after a warm-up.
   The ratio is with / without per round.  The recorder's CPU is its process's user +
   system time over the window, in % of one core.
2. **Size and replay.**  The beam stack in realtime (20 Hz, the camera, Kalman), recorded
   for ``--minute`` s with ``sensorimotor up --record``'s recorder: the file's size per
   minute; then ``replay`` of each method on it: recorded seconds per replay second
   (the best of 3, after one warm-up replay, so that imports are not counted), and the
   live method's largest difference from the live estimator's Jacobians.

Writes bench/results/recording.json.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import lockstep_rate, progress, table, write

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "shared"))
sys.path.insert(0, str(ROOT))  # (tests.harness: the local stack)
from sensorimotor.recording import mcapfile, replay  # noqa: E402
from tests.harness import LocalStack  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime + stime


def cycle_rate(record: Path | None, seconds: float, warmup: float = 3.0) -> tuple[float, float]:
    """(lockstep cycles/s, the recorder's CPU % of one core) of one fresh planar stack."""
    stack = LocalStack("benchr" + ("r" if record else "p"), quiet=True)
    try:
        stack.start("router")
        names = ["sim", "tracker", "estimator", "controller"]
        if record is not None:
            stack.start("recorder", "--folder", str(record.parent), "--path", str(record))
            names.append("recorder")
        stack.start("sim", "--scene", "planar", "--mode", "lockstep")
        for name in ("tracker", "estimator", "controller"):
            stack.start(name, "--scene", "planar")
        stack.connect(timeout=30)
        stack.wait_alive(*names, timeout=60)
        pid = stack.procs["recorder"].pid if record is not None else None
        c0, w0 = (cpu_seconds(pid), time.monotonic()) if pid else (0.0, 0.0)
        rate = lockstep_rate(stack, seconds, warmup)
        cpu = 100.0 * (cpu_seconds(pid) - c0) / (time.monotonic() - w0) if pid else 0.0
        return rate, cpu
    finally:
        stack.close()


def beam_recording(path: Path, seconds: float) -> float:
    """Record the beam stack in realtime for ``seconds``; returns the recorder's CPU %."""
    stack = LocalStack("benchrb", quiet=True)
    try:
        stack.start("router")
        stack.start(
            "recorder", "--scene", "beam", "--folder", str(path.parent), "--path", str(path)
        )
        stack.connect(timeout=30)
        stack.wait_alive("recorder", timeout=30)
        stack.start("sim", "--scene", "beam", "--mode", "realtime")
        for name in ("camera", "estimator", "controller"):
            stack.start(name, "--scene", "beam")
        stack.wait_alive("sim", "camera", "estimator", "controller", timeout=90)
        pid = stack.procs["recorder"].pid
        c0, w0 = cpu_seconds(pid), time.monotonic()
        for k in range(int(seconds)):
            time.sleep(1.0)
            if k % 10 == 9:
                progress(f"recording the beam: {k + 1}/{seconds:.0f} s")
        return 100.0 * (cpu_seconds(pid) - c0) / (time.monotonic() - w0)
    finally:
        stack.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 rounds of 5 s, 20 s of the beam")
    ap.add_argument("--seconds", type=float, default=10.0, help="window per stack (10 s)")
    ap.add_argument("--rounds", type=int, default=4, help="with/without pairs (4)")
    ap.add_argument("--minute", type=float, default=60.0, help="seconds of the beam (60)")
    a = ap.parse_args(argv)
    rounds, seconds, minute = (2, 5.0, 20.0) if a.quick else (a.rounds, a.seconds, a.minute)
    with tempfile.TemporaryDirectory() as tmp:
        rows, ratios, cpus = [], [], []
        for r in range(rounds):
            order = [False, True] if r % 2 == 0 else [True, False]
            rate = {}
            for with_recorder in order:
                kind = "with" if with_recorder else "without"
                progress(f"round {r + 1}/{rounds}: {kind} the recorder")
                path = Path(tmp) / f"planar{r}.mcap" if with_recorder else None
                rate[kind], cpu = cycle_rate(path, seconds)
                if with_recorder:
                    cpus.append(cpu)
            ratios.append(rate["with"] / rate["without"])
            rows.append([r + 1, rate["without"], rate["with"], ratios[-1], cpus[-1]])
        median = statistics.median(ratios)
        rows.append(
            [
                "median",
                *(statistics.median(row[k] for row in rows) for k in (1, 2)),
                median,
                statistics.median(cpus),
            ]
        )
        cost = table(
            "Lockstep cycles per second (planar), with and without the recorder",
            ["round", "without /s", "with /s", "with / without", "recorder CPU %"],
            rows,
        )

        beam = Path(tmp) / "beam.mcap"
        beam_cpu = beam_recording(beam, minute)
        contents = mcapfile.read(beam)
        info = mcapfile.info(beam)
        per_minute = info["bytes"] / info["duration"] * 60.0
        live = replay.live_of(contents)
        replay.replay_method(contents, live, live.method)  # warm-up: imports, caches
        speeds = []
        for method in ("kalman", "broyden", "distributed", "parametric"):
            progress(f"replaying {method}")
            # best of 3: the machine is shared, and the least disturbed run is the cost
            res = min(
                (replay.replay_method(contents, live, method) for _ in range(3)),
                key=lambda r: r.seconds,
            )
            match = "–" if res.live_match is None else f"{res.live_match:.1e}"
            speeds.append(
                [
                    method,
                    res.updates,
                    info["duration"],
                    res.seconds,
                    info["duration"] / res.seconds,
                    f"{match} ({res.live_compared})",
                ]
            )
        size = table(
            f"The beam in realtime, recorded {info['duration']:.0f} s: "
            f"{info['bytes'] / 1e6:.2f} MB, {per_minute / 1e6:.2f} MB per minute, "
            f"{info['messages']} messages on {len(info['channels'])} channels; "
            f"the recorder's CPU {beam_cpu:.1f}% of one core",
            ["replayed", "updates", "recorded s", "replay s", "× real time", "vs live (compared)"],
            speeds,
        )
    write(
        "recording",
        {
            "seconds": seconds,
            "rounds": [
                {"without_hz": w, "with_hz": x, "ratio": q, "recorder_cpu_percent": c}
                for _, w, x, q, c in rows[:-1]
            ],
            "median_ratio": median,
            "median_recorder_cpu_percent": statistics.median(cpus),
            "beam": {
                "seconds": info["duration"],
                "bytes": info["bytes"],
                "bytes_per_minute": per_minute,
                "messages": info["messages"],
                "channels": info["channels"],
                "recorder_cpu_percent": beam_cpu,
                "replay": [
                    {"method": m, "updates": u, "seconds": s, "speed": x, "vs_live": v}
                    for m, u, _, s, x, v in speeds
                ],
            },
            "table": cost + "\n" + size,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
