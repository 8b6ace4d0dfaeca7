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

from tests.integration.conftest import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]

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


STORM = r"""
import os, signal, sys, threading, time
from sensorimotor.transport.bus import open_session
from services.sim.main import Sim, parse

settings = parse(["--robot", sys.argv[1], "--connect", sys.argv[2], "--mode", sys.argv[3]])
with open_session(settings.bus) as session:
    sim = Sim(settings, session)
    sim.declare()
    signal.signal(signal.SIGUSR1, lambda *_: None)
    stop = threading.Event()
    pid = os.getpid()

    def storm():  # a signal every half millisecond: some land as a wait's deadline nears
        while not stop.is_set():
            time.sleep(0.0005)
            os.kill(pid, signal.SIGUSR1)

    threading.Thread(target=storm, daemon=True).start()
    threading.Timer(2.0, stop.set).start()
    sim.run(stop)
    sim.undeclare()
print("stopped", sim.seq, flush=True)
"""


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_sim_loop_still_sees_its_stop_under_a_storm_of_signals(procs, mode):
    """The loop's waits return on time however often signals interrupt them (a lockstep
    sim waiting on a SimpleQueue blocked for good after one that landed near the
    wait's deadline, and a SIGTERM then never stopped it)."""
    out = subprocess.run(
        [sys.executable, "-c", STORM, procs.robot, procs.endpoint, mode],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'shared'}"),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("stopped"), out.stderr


def test_a_terminated_stack_process_stops_its_services_first():
    """A benchmark or script holding a LocalStack, ended by SIGTERM: its services stop
    with it (they ran on for 50 minutes once), and it still ends by SIGTERM."""
    script = (
        "import sys, time\n"
        "from tests.harness import LocalStack\n"
        "s = LocalStack('sigstack', quiet=True)\n"
        "s.start('router'); s.start('sim', '--scene', 'planar', '--mode', 'lockstep')\n"
        "s.connect(); s.wait_alive('sim', timeout=60)\n"
        "print(*(p.pid for p in s.procs.values()), flush=True)\n"
        "time.sleep(120)\n"
    )
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{ROOT / 'shared'}")
    p = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    try:
        pids = [int(x) for x in p.stdout.readline().split()]
        assert len(pids) == 2 and all(_running(pid) for pid in pids)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == -signal.SIGTERM
        assert not any(_running(pid) for pid in pids)  # reaped by the stack, not orphaned
    finally:
        p.kill()
        p.wait()


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True
