"""Every feature set over the stack, started with ``sensorimotor up``: the planar arm's
square case (m = n = 2) and overdetermined case (m = 4 > n = 2), and the beam camera's
backbone samples (m = 8 > n = 4).  The estimator takes the features each sensor
announces; the controller follows the estimator's rows."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sensorimotor.scenes import scene_class
from sensorimotor.transport.local import LocalStack, NoReply

pytestmark = pytest.mark.integration


def _up(stack: LocalStack, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            *(sys.executable, "-m", "sensorimotor.cli", "up", "--lockstep"),
            *("--robot", stack.robot, "--router", stack.endpoint, *args),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _converged(stack: LocalStack, features: list[str], timeout: float):
    """The controller's state once it servos ``features`` and ‖e‖/‖e₀‖ ≤ 5% in the median
    of 5 readings; the estimator's state then."""
    deadline, recent, st = time.monotonic() + timeout, [], None
    while time.monotonic() < deadline:
        try:
            ok, st = stack.query("controller/state?format=json", timeout=3.0)
        except NoReply:
            ok = False
        if ok and st["names"] == features and st["error_norm"] is not None:
            recent = [*recent[-4:], st["error_norm"] / st["initial_error_norm"]]
            if len(recent) == 5 and np.median(recent) <= 0.05:
                return st, stack.query("estimator/state?format=json")[1]
        time.sleep(0.2)
    raise AssertionError(f"not converged on {features} in {timeout} s: {recent}; {st}")


@pytest.mark.parametrize(
    "args, index",
    [
        (["--scene", "planar", "--method", "broyden"], 0),
        (["--scene", "planar", "--option", "tracker.points=2"], 1),
        (["--scene", "beam", "--option", "camera.output=samples"], 1),
    ],
    ids=["planar-square", "planar-overdetermined", "beam-samples"],
)
def test_up_converges_on_every_feature_set(request, args, index):
    scene = scene_class(args[1])
    features = list(scene.feature_sets[index].names)
    stack = LocalStack("fs" + str(abs(hash(request.node.nodeid)) % 10**6))
    proc = _up(stack, *args)
    try:
        stack.connect(timeout=30)
        ctl, est = _converged(stack, features, timeout=90)
        assert est["features"] == features and ctl["names"] == features
        assert len(ctl["features"]) == len(features)
        if "--method" in args:
            assert est["method"] == args[args.index("--method") + 1]
        assert any(e["event"] == "features" for e in est["events"]) == (index > 0)
    finally:
        if stack.client is not None:
            stack.client.close()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out[-3000:]
