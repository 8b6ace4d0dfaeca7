"""Shared fixtures: unique loopback ports and real Zenoh sessions, scouting off."""

from __future__ import annotations

import os

# Headless rendering; MuJoCo reads this when it is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from tests.harness import client_config, free_port

__all__ = ["client_config", "free_port"]

# Each pytest-xdist worker its own block of ports, below the kernel's ephemeral range, so
# that no two workers' stacks (nor a connection's source port) ever take the same one.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit():
    _lo = 20000 + 1000 * (int(_worker[2:]) % 12)
    os.environ["SENSORIMOTOR_PORTS"] = f"{_lo}-{_lo + 999}"


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    """Keep each phase's report on the item (``item.rep_call``), for fixtures that add
    what they know to a failure."""
    rep = yield
    setattr(item, f"rep_{rep.when}", rep)
    return rep


def pytest_collection_modifyitems(config, items):
    """Every system test is slow.  Under pytest-xdist (``--dist loadgroup``), the tests
    that share a module-scoped fixture (one stack for the module) go to one worker
    together, so that the stack starts once; the rest spread one test at a time.

    The system tests all go to one worker, and first (their chain takes minutes); then
    the other long ones, the slow, and the rest, each in the order collected: workers
    take tests in this order, and a long one taken last is a tail alone."""

    def rank(item) -> int:
        if item.get_closest_marker("system"):
            return 0
        slow = item.get_closest_marker("slow")
        if slow is not None:
            return 1 if "minutes" in slow.args else 2  # @pytest.mark.slow("minutes")
        return 3

    items.sort(key=rank)
    for item in items:
        if item.get_closest_marker("system"):
            # one worker runs them all, one compose stack at a time: three realtime stacks
            # at once took most of both cores, and the realtime tests beside them failed
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group("system"))
            continue
        defs = getattr(item, "_fixtureinfo", None)
        scopes = {d.scope for ds in defs.name2fixturedefs.values() for d in ds} if defs else set()
        if "module" in scopes:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


@pytest.fixture(scope="session", autouse=True)
def _state_home(tmp_path_factory):
    """``sensorimotor up`` keeps what a stack learnt under $XDG_STATE_HOME: the tests'
    stacks keep it in a folder of the run's own, never in the user's home."""
    old = os.environ.get("XDG_STATE_HOME")
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("state"))
    yield
    if old is None:
        os.environ.pop("XDG_STATE_HOME", None)
    else:
        os.environ["XDG_STATE_HOME"] = old


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture(scope="session")
def secrets(tmp_path_factory):
    """The secure profile's files (deploy/secure/make-secrets.sh), made once a run and
    read by every test worker, integration and system alike (4.5 CPU-seconds each time
    they are made): under pytest-xdist in the folder above the workers' own, under a
    lock."""
    import fcntl
    import subprocess

    from tests.harness import ROOT

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # (shared by the workers of this run)
    out = root / "secrets"
    with open(root / "secrets.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # (released when the file closes)
        if not (out / ".made").exists():
            done = subprocess.run(
                [str(ROOT / "deploy" / "secure" / "make-secrets.sh"), str(out)],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert done.returncode == 0, done.stderr
            (out / ".made").touch()
    return out


def pytest_addoption(parser):
    parser.addoption(
        "--timings",
        metavar="FILE",
        help="write each test's wall and CPU seconds (its own process and the children "
        "it waited for) to FILE as JSON lines, for finding where the suite's time goes",
    )


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    path = item.config.getoption("--timings")
    if not path:
        return (yield)
    import json
    import resource
    import time

    def cpu():
        own = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime

    t0, (s0, c0) = time.monotonic(), cpu()
    out = yield
    t1, (s1, c1) = time.monotonic(), cpu()
    with open(path, "a") as f:
        f.write(
            json.dumps(
                {
                    "test": item.nodeid,
                    "wall": round(t1 - t0, 3),
                    "cpu_self": round(s1 - s0, 3),
                    "cpu_children": round(c1 - c0, 3),
                }
            )
            + "\n"
        )
    return out
