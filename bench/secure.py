"""The cost of the secure profile: TLS with client certificates, passwords and the
router's access control, on the lockstep cycle rate, as a ratio against plain TCP in
the same run.

    python bench/secure.py [--quick] [--seconds 10]

Each round starts the planar stack in lockstep twice, once plain and once secure (in
alternating order), every service its own process: router, sim, tracker, estimator and
controller.  A lockstep cycle is the whole loop: the sim publishes a state, the tracker
its features, the estimator its Jacobian, and the controller the next command, which the
sim waits for.  The rate is read off the sequence numbers of the states a subscriber
sees in a window of ``--seconds``, after a warm-up.  The ratio is secure / plain per
round; the table gives each round and the median.

Writes bench/results/secure.json.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import lockstep_rate, progress, table, write

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "shared"))
sys.path.insert(0, str(ROOT))  # (tests.harness: the local stack)
from tests.harness import LocalStack  # noqa: E402

SERVICES = ("sim", "tracker", "estimator", "controller")


def cycle_rate(secure: Path | None, seconds: float, warmup: float = 3.0) -> float:
    """Lockstep cycles per second of one fresh stack."""
    stack = LocalStack("bench" + ("s" if secure else "p"), quiet=True, secure=secure)
    try:
        stack.start("router")
        stack.start("sim", "--scene", "planar", "--mode", "lockstep")
        for name in SERVICES[1:]:
            stack.start(name, "--scene", "planar")
        stack.connect(timeout=30)
        stack.wait_alive(*SERVICES, timeout=60)
        return lockstep_rate(stack, seconds, warmup)
    finally:
        stack.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 rounds of 5 s")
    ap.add_argument("--seconds", type=float, default=10.0, help="window per stack (10 s)")
    ap.add_argument("--rounds", type=int, default=4, help="plain/secure pairs (4)")
    a = ap.parse_args(argv)
    rounds, seconds = (2, 5.0) if a.quick else (a.rounds, a.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [str(ROOT / "deploy" / "secure" / "make-secrets.sh"), tmp],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        rows, ratios = [], []
        for r in range(rounds):
            order = [None, Path(tmp)] if r % 2 == 0 else [Path(tmp), None]
            rate = {}
            for secure in order:
                kind = "secure" if secure else "plain"
                progress(f"round {r + 1}/{rounds}: {kind}")
                rate[kind] = cycle_rate(secure, seconds)
            ratios.append(rate["secure"] / rate["plain"])
            rows.append([r + 1, rate["plain"], rate["secure"], ratios[-1]])
    median = statistics.median(ratios)
    rows.append(["median", *(statistics.median(r[k] for r in rows) for k in (1, 2)), median])
    text = table(
        "Lockstep cycles per second, plain TCP against TLS + mTLS + usrpwd + ACL",
        ["round", "plain /s", "secure /s", "secure / plain"],
        rows,
    )
    write(
        "secure",
        {
            "seconds": seconds,
            "rounds": [
                {"plain_hz": p, "secure_hz": s, "ratio": q}
                for _, p, s, q in (row for row in rows[:-1])
            ],
            "median_ratio": median,
            "table": text,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
