"""Real services as processes on loopback, with a real router; torn down with SIGINT."""

from __future__ import annotations

import time

import pytest

from tests.harness import ROOT, LocalStack, NoReply, wait_for

Procs = LocalStack  # the tests' name for it

__all__ = ["ROOT", "Procs", "converged", "sim_answered", "sim_status", "wait_for"]


@pytest.fixture
def procs(request):
    robot = "t" + str(abs(hash(request.node.nodeid)) % 10**8)
    p = Procs(robot)
    p.start("router")
    yield p
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed:  # what each service said, in the failure's report
        rep.sections.append(("services' output (tails)", p.output(tail=3000)))
    p.close()


def converged(procs, timeout: float = 60.0, fraction: float = 0.05, context=lambda: ""):
    """Wait until the controller's ‖y − y*‖ ≤ fraction · ‖e₀‖ in the median of 5
    readings; the last state.  A failed query (a service restarting) is retried."""
    import numpy as np

    deadline = time.monotonic() + timeout
    recent, st = [], None
    while time.monotonic() < deadline:
        try:
            ok, st = procs.query("controller/state?format=json")
        except NoReply:  # no reply yet
            ok = False
        if ok and st["error_norm"] is not None and st["initial_error_norm"]:
            recent = [*recent[-4:], st["error_norm"] / st["initial_error_norm"]]
            if len(recent) == 5 and np.median(recent) <= fraction:
                return st
        elif not ok:
            time.sleep(0.3)
        time.sleep(0.2)
    raise AssertionError(f"not converged in {timeout} s: ratios {recent}; last {st}; {context()}")


def sim_status(procs, timeout: float = 10.0) -> dict:
    """The sim's ``status`` reply (it must answer)."""
    import json

    ok, st = procs.query("sim/control?format=json", json.dumps({"op": "status"}), timeout)
    assert ok, st
    return st


def sim_answered(procs, timeout: float = 2.0) -> dict | None:
    """The sim's status, or None while it does not answer (draining a flood, say)."""
    try:
        return sim_status(procs, timeout)
    except (NoReply, AssertionError):
        return None
