"""The planar scene: a pinhole camera's exact projection, its tracker against the true
geometry, the square law (m = n = 2) and the normal equation (m = 4 > n = 2)."""

from __future__ import annotations

import numpy as np
import pytest

from sensorimotor.logic.loop import Loop, world_state
from sensorimotor.logic.servo import Servo
from sensorimotor.scenes import PlanarScene, make_scene
from sensorimotor.scenes.planar import IMAGE, TIP, TIP_AND_ELBOW, project, project_jacobian
from sensorimotor.sensors import SensorSpec, make_sensor
from tests.unit.test_fusion import in_process

#: The pose whose pixels are the default targets.
TARGET_POSE = np.array([0.65, 0.9])


def test_the_pinhole_projection_is_exact():
    """A camera at the origin looking along −z: a point on the optical axis lands on the
    principal point, and one offset (a, b) at depth d on (c_u + f a/d, c_v − f b/d)."""
    R, t, fovy = np.eye(3), np.zeros(3), 60.0
    f = 0.5 * IMAGE[1] / np.tan(np.radians(30.0))
    a, b, d = 0.1, -0.05, 2.0
    uv = project(np.array([[0, 0, -d], [a, b, -d]]), R, t, fovy)
    np.testing.assert_allclose(uv, [320, 240, 320 + f * a / d, 240 - f * b / d], rtol=1e-12)


def test_the_projections_jacobian_is_its_derivative():
    """At (a, b, −d) before a camera at the origin: ∂u/∂p = (f/d)(1, 0, a/d) and
    ∂v/∂p = −(f/d)(0, 1, b/d), exactly; turned and moved, it is central differences'."""
    f = 0.5 * IMAGE[1] / np.tan(np.radians(30.0))
    a, b, d = 0.1, -0.05, 2.0
    D = project_jacobian(np.array([[a, b, -d]]), np.eye(3), np.zeros(3), 60.0)
    np.testing.assert_allclose(D[0], [[f / d, 0, f * a / d**2], [0, -f / d, -f * b / d**2]])
    c, s = np.cos(0.7), np.sin(0.7)
    R, t = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]), np.array([0.3, -0.2, 1.5])
    P = t + (np.array([[0.2, 0.1, -2.0], [-0.4, 0.3, -1.2]]) @ R.T)
    D, h = project_jacobian(P, R, t, 45.0), 1e-6
    for i in range(2):
        for j in range(3):
            e = np.zeros((2, 3))
            e[i, j] = h
            fd = (project(P + e, R, t, 45.0) - project(P - e, R, t, 45.0)) / (2 * h)
            np.testing.assert_allclose(D[i, :, j], fd[2 * i : 2 * i + 2], rtol=1e-6, atol=1e-6)


def test_the_tracker_sees_the_true_geometry():
    sc = make_scene("planar")
    tr = make_sensor("tracker", "planar", SensorSpec(noise=[0.0]), points=2)
    y = tr.sample(world_state(sc, 1)).y
    np.testing.assert_allclose(y, sc.features(points=2), atol=1e-9)
    assert tr.feature_names == TIP_AND_ELBOW.names
    with pytest.raises(ValueError, match="tracker.points"):
        make_sensor("tracker", "planar", SensorSpec(), points=3)
    with pytest.raises(ValueError, match="scene: the planar scene has no camera sensor"):
        make_sensor("camera", "planar", SensorSpec())


def test_the_default_targets_are_the_pixels_of_one_reachable_pose():
    sc = make_scene("planar")
    for _ in range(10):
        sc.command(np.clip(TARGET_POSE - sc.x_target, -0.05, 0.05))
        sc.step()
    for _ in range(5):
        sc.command([0.0, 0.0])
        sc.step()
    np.testing.assert_allclose(sc.task(), TARGET_POSE, atol=1e-6)
    np.testing.assert_allclose(sc.features(points=2), TIP_AND_ELBOW.target, atol=0.01)
    np.testing.assert_allclose(sc.features(points=1), TIP.target, atol=0.01)


@pytest.mark.parametrize("points", [1, 2])
def test_both_laws_servo_the_arm_to_the_target_pose(points):
    """m = n: u = −λ Â⁻¹ e; m > n: u = −λ (ÂᵀÂ)⁻¹Âᵀ e.  The targets are consistent, so
    both reach the pose whose pixels they are (η = 0 up to the noise)."""
    with Loop("planar", [("tracker", SensorSpec(seed=3), {"points": points})]) as loop:
        loop.run(60)
        assert loop.fusion.features == list(PlanarScene.feature_sets[points - 1].names)
        assert loop.servo.m == 2 * points
        assert loop.steps_to_converge(0) is not None and loop.steps_to_converge(0) <= 30
        np.testing.assert_allclose(loop.scene.task(), TARGET_POSE, atol=0.01)


def test_the_estimator_takes_the_features_a_sensor_announces():
    f = in_process("planar", "broyden")
    assert f.features == ["u1", "v1"]
    learned = f.jacobian() + 1.0  # as if the tip's rows had been learned
    f.estimator._A[:] = learned / f.fscale[:, None]
    f.on_info("tracker", {"kind": "tracker", "features": ["u1", "v1", "u2", "v2"]})
    assert f.features == ["u1", "v1", "u2", "v2"] and f.m == 4
    A = f.jacobian()
    np.testing.assert_allclose(A[:2], learned)  # the tip's rows carried over
    np.testing.assert_allclose(A[2:], np.asarray(TIP_AND_ELBOW.A0)[2:])  # the elbow's: A0
    assert f.events[-1]["event"] == "features"
    # features no set of the scene holds change nothing, and are counted
    f.on_info("odd", {"features": ["kappa"]})
    assert f.features == ["u1", "v1", "u2", "v2"]
    assert f.sensors["odd"].counts["unknown_features"] == 1


def test_the_servo_follows_the_jacobians_rows_to_another_feature_set():
    s = Servo("planar")
    np.testing.assert_allclose(s.target, TIP.target)
    s.set_target([300.0, 200.0])
    s.on_jacobian(list(TIP_AND_ELBOW.names), ["q1", "q2"], np.asarray(TIP_AND_ELBOW.A0))
    assert s.features == list(TIP_AND_ELBOW.names)
    np.testing.assert_allclose(s.target, TIP_AND_ELBOW.target)
    s.on_jacobian(list(TIP.names), ["q1", "q2"], np.asarray(TIP.A0))
    np.testing.assert_allclose(s.target, [300.0, 200.0])  # the target set for the tip
    with pytest.raises(ValueError, match="jacobian"):
        s.on_jacobian(["kappa", "theta"], ["q1", "q2"], np.ones((2, 2)))
    # a target for the other set, given before the Jacobian has its rows, waits for it
    s = Servo("planar", target=[1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(s.target, TIP.target)
    s.on_jacobian(list(TIP_AND_ELBOW.names), ["q1", "q2"], np.asarray(TIP_AND_ELBOW.A0))
    np.testing.assert_allclose(s.target, [1.0, 2.0, 3.0, 4.0])
    with pytest.raises(ValueError, match="target: expected 4 finite numbers"):
        s.set_target([1.0, 2.0, 3.0])


def test_an_option_no_one_takes_is_named_with_the_options_there_are():
    with pytest.raises(
        ValueError,
        match=r"tracker.pionts: not an option of the tracker in the planar scene "
        r"\(its options: marker_noise, pos, quat, points\)",
    ):
        make_sensor("tracker", "planar", SensorSpec(), pionts=2)
