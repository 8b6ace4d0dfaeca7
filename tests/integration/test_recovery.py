"""Recovery from a lost feature and from a workspace bound, on the real scenes and
sensors, in one process (:class:`sensorimotor.logic.loop.Loop`: the same Fusion and Servo the
services run)."""

import numpy as np
import pytest

from sensorimotor.logic.loop import Loop
from sensorimotor.sensors import SensorSpec

pytestmark = pytest.mark.slow


def test_the_probe_pushed_out_of_the_image_slice_comes_back_and_reconverges():
    with Loop("ultrasound", ["camera", "force", "ultrasound"], method="kalman") as loop:
        loop.run(30)
        assert loop.statuses[-1] == "converged"
        settled = loop.servo.error_norm()
        good = loop.scene.x_target.copy()
        # Jog the probe 5 mm along its elevation axis: the inclusion leaves the slice
        # (±3 mm), and μ is lost for as long as nothing moves the probe back.
        loop.scene.command(np.array([0.0, 0.005, 0.0, 0.0, 0.0, 0.0]))
        loop.scene.step()
        loop.run(loop.servo.recover_after - 1)
        assert set(loop.statuses[-(loop.servo.recover_after - 1) :]) == {"holding"}
        assert "out of the slice" in loop.servo.reason
        jogged = loop.scene.x_target.copy()
        loop.run(1)
        assert loop.statuses[-1] == "recovering"
        # Back to the pose of the last action that saw every feature.
        np.testing.assert_allclose(loop.servo.last_u, loop.servo.x_good - jogged, atol=1e-12)
        assert abs(loop.servo.x_good[1] - good[1]) < 1e-3
        last = loop.run(15)[-5:]
        assert None not in last  # μ is back
        # Converged again: as close as before the jog (the median, as noise on μ is 1 px).
        assert np.median(last) <= max(2 * settled, 0.05 * loop.errors[0])
        assert abs(loop.scene.x_target[1] - good[1]) < 1e-3


def _pinned_beam(probe_after: int) -> Loop:
    """The beam with Â's pitch column wrong-signed and doubled, driven first to the
    corner where pz and pitch are at their upper bounds: a law that believes more pitch
    helps pushes it further into the corner, where its column never moves to be learned.
    The exact law (damping 0): with the default μ = 1e-3 the same start pins pz alone
    (0.90 e₀ after 400 steps without the probe, 0.009 e₀ with it)."""
    from sensorimotor.scenes import make_scene

    A0 = make_scene("beam").ground_truth_jacobian()
    A0[:, 3] *= -2.0
    loop = Loop(
        "beam",
        ["camera"],
        method="kalman",
        A0=A0,
        servo={"target": [-5.0, -0.2], "probe_after": probe_after, "damping": 0.0},
    )
    for _ in range(40):
        loop.scene.command(np.array([0.0, 0.0, 0.01, 0.04]))
        loop.scene.step()
    _, hi = loop.scene.workspace_bounds()
    assert loop.scene.x_target[2] == hi[2] and loop.scene.x_target[3] == hi[3]
    return loop


@pytest.mark.slow("minutes")  # (run first: a long test taken last is a tail)
@pytest.mark.parametrize("probe_after", [0, 5, 10, 20])
def test_probing_inwards_gets_a_wrong_signed_column_out_of_a_workspace_corner(probe_after):
    """How soon it gets out is chaotic: a 0.6% pull-back of one step at the reach sphere
    (the position interface's step bound) moved probe_after = 10 from 0.003 e₀ at 400
    steps to 0.57 e₀, and 0.0 at 800; 5 and 20 are out by 200.  So: out within 800 for
    each, and never without probing (probe_after = 0: never probes, pinned for good)."""
    with _pinned_beam(probe_after=probe_after) as loop:
        if probe_after == 0:
            errors = loop.run(400)
            assert errors[-1] > 0.5 * loop.servo.e0_norm
            assert "pitch" in loop.servo.report()["at_bounds"]
        else:
            errors = loop.run(800)
            assert errors[-1] <= 0.05 * loop.servo.e0_norm, probe_after
            assert loop.servo.counts["probes"] >= 1


@pytest.mark.parametrize(
    "scene, sensors, method, n",
    [
        ("beam", ["camera"], "kalman", 4),
        ("beam", ["camera"], "broyden", 4),
        ("planar", [("tracker", SensorSpec(), {"points": 1})], "kalman", 2),
        ("planar", [("tracker", SensorSpec(), {"points": 2})], "kalman", 2),
        # (the structure names 4 coordinates: p_x, p_z, r_x, r_y; p_y and r_z move no
        # feature it models, and their columns stay zero, which is what they are)
        ("ultrasound", ["camera", "force", "ultrasound"], "parametric", 4),
    ],
    ids=["beam-kalman", "beam-broyden", "planar-square", "planar-overdetermined", "ultrasound"],
)
def test_from_scratch_the_robot_explores_then_reaches_its_target(scene, sensors, method, n):
    """A0 = 0: n orthogonal probes and back (the structure's coordinates, for the
    structure-based model), then the law; no column of the true
    Jacobian above 5% of its largest entry is left at zero.  The ultrasound probe needs
    the paper's structure-based model: a global estimate learns speckle as ∂μ/∂p_y from
    the 2 mm elevation probe, and the law then takes the inclusion out of the slice."""
    with Loop(scene, sensors, method=method) as loop:
        loop.fusion.reset("zeros")
        loop.run(150)
        # (and, for the structure-based model, a structured coordinate again where the
        # robot came to rest away from where it was probed: its slopes are local)
        again = loop.fusion.estimator.counters["relocalised"]
        assert loop.servo.counts["explorations"] == 2 * (n + again), scene
        assert again == 0 or method == "parametric"
        assert loop.steps_to_converge(0) is not None, scene
        T, A = loop.scene.ground_truth_jacobian(), loop.fusion.jacobian()
        if loop.fusion.features == list(loop.scene.feature_names):
            big = np.abs(T).max(axis=0) > 0.05 * np.abs(T).max()
            assert not np.any(big & ~np.any(A != 0.0, axis=0)), scene
