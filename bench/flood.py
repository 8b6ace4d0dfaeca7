"""Every service under a flood: the memory (RSS) of each before, at its peak, at the end
of ``--seconds`` (20) of flood and after it settles, and whether the loop still works.

    python bench/flood.py [--quick] [--seconds 20]

The planar stack runs in realtime (router, sim, tracker, estimator, controller, each
its own process).  One client then floods every input it can reach as fast as it can:
commands on robot/command, states on robot/state and world/state, features on the
tracker's key stamped 10⁹ states ahead and on ever new sensor ids, targets, Jacobians,
and queries on every queryable (answered or refused), none waited for.  Afterwards the
loop must still converge and every service must still be alive.

Writes bench/results/flood.json.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import progress, table, write

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "shared"))
sys.path.insert(0, str(ROOT))
from tests.harness import (  # noqa: E402
    LocalStack,
    flood_payloads,
    queryables,
    rss_mb,
    wait_for,
)

SERVICES = ("router", "sim", "tracker", "estimator", "controller")


def snapshot(stack) -> dict[str, float]:
    return {n: rss_mb(stack.procs[n].pid) for n in SERVICES}


def converged(stack, timeout: float) -> bool:
    def ok():
        try:
            good, st = stack.query("controller/state?format=json", timeout=2.0)
        except LookupError:
            return False
        return good and st["status"] == "converged"

    try:
        wait_for(ok, timeout, "convergence")
        return True
    except TimeoutError:
        return False


def flood(stack, seconds: float, samples: list[dict]) -> dict[str, int]:
    c = stack.client
    counts = {"puts": 0, "queries": 0}
    queries = itertools.cycle(queryables("tracker"))
    status = json.dumps({"op": "status"}).encode()
    end = time.monotonic() + seconds
    next_sample = time.monotonic()
    for key, payload in flood_payloads():
        c.put(stack.key(key), payload)
        counts["puts"] += 1
        if counts["puts"] % 7 == 0:
            c.get(stack.key(next(queries)), handler=lambda _r: None, payload=status, timeout=1.0)
            counts["queries"] += 1
        now = time.monotonic()
        if now >= next_sample:
            samples.append(snapshot(stack))
            next_sample = now + 0.5
            if now >= end:
                return counts
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 s of flood")
    ap.add_argument("--seconds", type=float, default=20.0, help="flood length (20 s)")
    a = ap.parse_args(argv)
    seconds = 5.0 if a.quick else a.seconds
    stack = LocalStack("flood", quiet=True)
    try:
        stack.start("router")
        stack.start("sim", "--scene", "planar")
        for name in SERVICES[2:]:
            stack.start(name, "--scene", "planar")
        stack.connect(timeout=30)
        stack.wait_alive(*SERVICES[1:], timeout=60)
        progress("converging before the flood")
        assert converged(stack, 60), "the loop did not converge before the flood"
        before = snapshot(stack)
        samples: list[dict] = []
        progress(f"flooding for {seconds:g} s")
        t0 = time.monotonic()
        counts = flood(stack, seconds, samples)
        took = time.monotonic() - t0
        end = snapshot(stack)
        progress("settling 5 s")
        time.sleep(5.0)
        settled = snapshot(stack)
        dead = [n for n, p in stack.procs.items() if p.poll() is not None]
        home = json.dumps({"target": [340.72, 172.66]}).encode()
        stack.client.put(stack.key("controller/target"), home)
        back = not dead and converged(stack, 60)
    finally:
        stack.close()
    peak = {n: max(s[n] for s in samples) for n in SERVICES}
    rows = [[n, before[n], peak[n], end[n], settled[n], n not in dead] for n in SERVICES]
    text = table(
        f"RSS (MB) of each service, {counts['puts']} puts and {counts['queries']} queries "
        f"in {took:.1f} s ({counts['puts'] / took:.0f} puts/s)",
        ["service", "before", "peak", "end", "settled +5 s", "alive"],
        rows,
    )
    text += f"loop converged again after the flood: {back}\n"
    print(text.splitlines()[-1])
    write(
        "flood",
        {
            "seconds": took,
            "counts": counts,
            "rss_mb": {
                n: {"before": before[n], "peak": peak[n], "end": end[n], "settled": settled[n]}
                for n in SERVICES
            },
            "dead": dead,
            "converged_after": back,
            "table": text,
        },
    )
    return 0 if back else 1


if __name__ == "__main__":
    sys.exit(main())
