"""Bounded stop (bus.StopSignal) in a real process: SIGTERM, then a shutdown that hangs."""

import signal
import subprocess
import sys
import time

import pytest

STUCK = r"""
import re, sys
from sensorimotor.bus import StopSignal
with StopSignal(grace=1.0) as stop:
    print("ready", flush=True)
    stop.wait()
    print("stopping", flush=True)
    {hang}
print("finished", flush=True)
"""


@pytest.mark.parametrize(
    "hang",
    [
        "import time; time.sleep(600)",  # releases the GIL: the grace timer ends it
        # holds the GIL for minutes (catastrophic backtracking in C): no Python thread
        # runs; only faulthandler's C watchdog can end it
        're.match(r"(a+)+$", "a" * 36 + "b")',
    ],
)
def test_a_stuck_shutdown_still_ends_soon_after_the_grace(hang):
    p = subprocess.Popen(
        [sys.executable, "-c", STUCK.format(hang=hang)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    finally:
        p.kill()
    took = time.monotonic() - t0
    assert p.returncode == 1, err
    assert "stopping" in out and "finished" not in out
    assert took < 15  # grace 1 s, backstop 2 s later; generous for a loaded machine
    if "re.match" in hang:
        assert "Thread" in err and "<string>" in err  # faulthandler's stacks, to debug with
