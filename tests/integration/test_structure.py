"""The paper's structure-based estimator on the ultrasound probe, over Zenoh from a plain
client: ``sensorimotor up --scene ultrasound --method parametric`` servoing to the
default target; the stiffness in ``estimator/state`` → ``physical`` against the truth
−∂φ/∂p_z of ``sim/jacobian``, at nominal and after ``sim/control`` doubles it."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.harness import LocalStack, NoReply
from tests.integration.test_feature_sets import _up, controller_state_when

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _stiffness(stack: LocalStack) -> tuple[float, float, float, dict]:
    """(k̂, truth, sim time, physical) now."""
    ok, est = stack.query("estimator/state?format=json")
    ok2, truth = stack.query("sim/jacobian?format=json")
    assert ok and ok2, (est, truth)
    phys = est["physical"]
    return phys["stiffness"], -np.asarray(truth["jacobian"])[1][2], truth["t"], phys


def test_the_structure_based_model_reports_the_tissue_stiffness_and_follows_its_doubling(request):
    stack = LocalStack("k" + str(abs(hash(request.node.nodeid)) % 10**6))
    with _up(stack, "--scene", "ultrasound", "--method", "parametric"):
        controller_state_when(stack, lambda st: st["status"] == "converged", 90, "converged")
        # At rest away from home, where it probed first, the model re-opens its slopes
        # and the controller probes them here (Parametric._relocalise): wait for that
        _calibrated_here(stack, 1)
        k, truth, _, phys = _stiffness(stack)
        assert abs(k / truth - 1) < 0.05, (k, truth)
        # with its own uncertainty, propagated from the filter's covariance of π̂
        ok, est = stack.query("estimator/state?format=json")
        assert ok and 0.0 < est["physical_sd"]["stiffness"] < 0.1 * k, est.get("physical_sd")
        assert 0.09 < phys["contact_height"] < 0.11  # the surface at rest, 0.100 m
        # the face's half-length along the image, 12 mm in the MJCF (loose: the servo's
        # tilt barely moves while converged)
        assert 0.004 < phys["face_half_length"] < 0.02, phys
        body = json.dumps({"op": "set", "params": {"tissue_stiffness": 6000.0}})
        ok, out = stack.query("sim/control", body)
        assert ok, out
        # Doubled: within 5% in 20 s of sim time (issue 11: under 60 s), and staying.
        # (Before the slopes were local, the probes made at once, still pressed in at the
        # doubled tissue, were all it had: runs ended 4–11% off.)
        t0, within = _stiffness(stack)[2], None
        while True:
            k, truth, t, _ = _stiffness(stack)
            if abs(k / truth - 1) < 0.05:
                within = within if within is not None else t - t0
            else:
                within = None
            if t - t0 > 30.0:  # s of sim time (lockstep)
                break
            time.sleep(0.1)
        assert within is not None and within < 20.0, (k, truth, within)


def _calibrated_here(stack: LocalStack, times: int, timeout: float = 60.0) -> None:
    """Until the estimator has re-opened its slopes where the robot rests ``times`` times
    or more, knows every column again, and the controller says converged."""
    deadline, est = time.monotonic() + timeout, None
    while time.monotonic() < deadline:
        try:
            ok, est = stack.query("estimator/state?format=json", timeout=3.0)
            ok2, st = stack.query("controller/state?format=json", timeout=3.0)
        except NoReply:
            ok = ok2 = False
        if (
            ok
            and ok2
            and est["counters"]["relocalised"] >= times
            and not est["unknown_columns"]
            and st["status"] == "converged"
        ):
            return
        time.sleep(0.2)
    raise AssertionError(f"not calibrated where it rests in {timeout} s: {est}")
