"""Bounded stop (bus.StopSignal) in a real process: SIGTERM, then a shutdown that hangs."""

import signal
import subprocess
import sys
import time

import pytest

STUCK = r"""
import re, sys
from sensorimotor.transport.bus import StopSignal
with StopSignal(grace=1.0) as stop:
    print("ready", flush=True)
    stop.wait()
    print("stopping", flush=True)
    {hang}
print("finished", flush=True)
"""


def _sigterm(script: str):
    """Run ``script``, SIGTERM it once it prints "ready": (returncode, stdout, stderr,
    seconds from the signal to the end)."""
    p = subprocess.Popen(
        [sys.executable, "-c", script],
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
    return p.returncode, out, err, time.monotonic() - t0


@pytest.mark.slow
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
    code, out, err, took = _sigterm(STUCK.format(hang=hang))
    assert code == 1, err
    assert "stopping" in out and "finished" not in out
    assert took < 15  # grace 1 s, backstop 2 s later; generous for a loaded machine
    if "re.match" in hang:
        assert "Thread" in err and "<string>" in err  # faulthandler's stacks, to debug with


# A hang in a C exit handler, after the interpreter has finalised: libc's pause().
HANG_AT_EXIT = (
    "import ctypes; libc = ctypes.CDLL(None); "
    "libc.__cxa_atexit(ctypes.cast(libc.pause, ctypes.c_void_p), None, None)"
)


@pytest.mark.slow
def test_a_hang_after_finalisation_is_ended_by_the_kernel():
    """faulthandler's watchdog is cancelled during finalisation; only the interval
    timer's SIGALRM (grace + 4 s) is left to end the process."""
    code, out, err, took = _sigterm(STUCK.format(hang=HANG_AT_EXIT))
    assert "finished" in out  # the shutdown itself went through
    assert code == -signal.SIGALRM, err
    assert took < 15  # 5 s, generous for a loaded machine


@pytest.mark.parametrize(
    ("result", "code", "stderr"),
    [(0, 0, ""), (None, 0, ""), (3, 3, ""), ("sim: bad scene", 1, "sim: bad scene\n")],
)
def test_run_and_exit_skips_finalisation_but_not_the_output(result, code, stderr):
    script = (
        f"{HANG_AT_EXIT}\n"
        "from sensorimotor.transport.bus import run_and_exit\n"
        "def main():\n"
        "    print('written, not flushed')\n"  # a pipe: block-buffered
        f"    return {result!r}\n"
        "run_and_exit(main)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert out.returncode == code  # and at once: the exit handler that hangs never ran
    assert out.stdout == "written, not flushed\n"
    assert out.stderr == stderr


def test_run_and_exit_reports_an_unexpected_error_with_code_1():
    script = (
        "from sensorimotor.transport.bus import run_and_exit\n"
        "def main():\n"
        "    raise RuntimeError('boom')\n"
        "run_and_exit(main)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert out.returncode == 1
    assert "RuntimeError: boom" in out.stderr and "Traceback" in out.stderr


STUCK_BEFORE = r"""
import signal, threading
from sensorimotor.transport.bus import StopSignal
with StopSignal(grace=1.0) as stop:
    # The kernel must hand SIGTERM to another thread, and the main thread never wakes.
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    print("ready", flush=True)
    threading.Event().wait()
"""


def test_the_stop_does_not_need_the_main_thread():
    """A main thread stuck for good in a call that releases the GIL never runs a Python
    signal handler; the stop is still taken (its grace timer ends the process)."""
    code, _, err, took = _sigterm(STUCK_BEFORE)
    assert code == 1, err
    assert took < 15  # grace 1 s


def test_run_and_exit_ends_with_its_code_when_both_streams_are_broken_pipes():
    """`up` died: writing the message, or flushing, fails; the process still ends at
    once with its code, not through finalisation (whose exit handler here hangs)."""
    script = (
        f"{HANG_AT_EXIT}\n"
        "import os\n"
        "r, w = os.pipe(); os.close(r); os.dup2(w, 1); os.dup2(w, 2)\n"  # no reader left
        "from sensorimotor.transport.bus import run_and_exit\n"
        "def main():\n"
        "    print('lost')\n"
        "    return 'sim: bad scene'\n"
        "run_and_exit(main)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=30)
    assert out.returncode == 1 and out.stderr == b""  # no traceback of a BrokenPipeError
