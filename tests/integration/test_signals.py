"""SIGTERM stops every service, whichever of its threads the kernel hands the signal to.

A process-directed signal goes to any thread that does not block it; when that is one of
Zenoh's threads, Python runs the handler only once the main thread next wakes.  A main
thread asleep in an untimed wait never does (the router did exactly that, and outlived a
killed ``sensorimotor up``).  Here the signal is sent to a Zenoh thread on purpose."""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import free_port
from tests.integration.conftest import ROOT

pytestmark = pytest.mark.integration

SYS_TGKILL = {"x86_64": 234, "aarch64": 131}.get(os.uname().machine)


def _start(name: str, *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'shared'}")
    return subprocess.Popen(
        [sys.executable, "-m", f"services.{name}.main", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def _zenoh_thread(pid: int, timeout: float = 30.0) -> int:
    """A thread of ``pid`` that is not its main thread, once Zenoh has started them."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                comm = f.read().strip()
            if comm in ("rx-0", "tx-0", "acc-0", "net-0", "app-0"):
                time.sleep(1.0)  # past start-up: the service is in its loop
                return int(tid)
        time.sleep(0.1)
    raise TimeoutError(f"no Zenoh thread in {pid}")


@pytest.mark.skipif(SYS_TGKILL is None, reason="tgkill's syscall number is known here")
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
def test_sigterm_on_a_zenoh_thread_still_stops_the_service(service, args, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _start("router", "--listen", endpoint)
    procs = [router]
    try:
        if service == "router":
            target = router
        else:
            extra = ("--snapshot", str(tmp_path / "s.msgpack")) if service == "estimator" else ()
            target = _start(service, "--connect", endpoint, *args, *extra)
            procs.append(target)
        tid = _zenoh_thread(target.pid)
        libc = ctypes.CDLL(None, use_errno=True)
        assert libc.syscall(SYS_TGKILL, target.pid, tid, signal.SIGTERM) == 0
        # an orderly stop: well within the 10 s grace, and exit code 0
        assert target.wait(20) == 0
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
                p.wait()
