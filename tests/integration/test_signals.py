"""SIGTERM stops every service, whichever of its threads the kernel hands the signal to.

A process-directed signal goes to any thread that does not block it; when that is one of
Zenoh's threads, Python runs the handler only once the main thread next wakes.  A main
thread asleep in an untimed wait never does (the router did exactly that, and outlived a
killed ``sensorimotor up``).  Here the signal is sent to a Zenoh thread on purpose."""

from __future__ import annotations

import ctypes
import os
import signal
import time

import pytest

pytestmark = pytest.mark.integration

SYS_TGKILL = {"x86_64": 234, "aarch64": 131}.get(os.uname().machine)


def _zenoh_thread(pid: int, timeout: float = 30.0) -> int:
    """A thread of ``pid`` that is not its main thread, once Zenoh has started them."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                comm = f.read().strip()
            if comm in ("rx-0", "tx-0", "acc-0", "net-0", "app-0"):
                return int(tid)
        time.sleep(0.1)
    raise TimeoutError(f"no Zenoh thread in {pid}")


@pytest.mark.skipif(SYS_TGKILL is None, reason="no tgkill number for this CPU")
@pytest.mark.parametrize(
    ("service", "args"),
    [
        ("router", ()),
        ("sim", ("--scene", "beam")),
        ("controller", ("--scene", "beam")),
        ("estimator", ("--scene", "beam")),
        ("force", ("--scene", "ultrasound")),
    ],
)
def test_sigterm_on_a_zenoh_thread_still_stops_the_service(procs, service, args, tmp_path):
    procs.connect()
    if service != "router":
        extra = ("--snapshot", str(tmp_path / "s.msgpack")) if service == "estimator" else ()
        procs.start(service, *args, *extra)
    procs.wait_alive(service)  # in its loop
    target = procs.procs[service]
    tid = _zenoh_thread(target.pid)
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.syscall(SYS_TGKILL, target.pid, tid, signal.SIGTERM) == 0
    # an orderly stop: well within the 10 s grace, and exit code 0
    assert target.wait(20) == 0
