"""Sensors against ground truth: the camera's depth pipeline against the scene's true
geometry, noise statistics against the declared σ, rate, dropout, loss, relocation."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from sensorimotor.logic.loop import world_state
from sensorimotor.maths import rotmat
from sensorimotor.perception.shape import curvature_and_angle
from sensorimotor.scenes import make_scene
from sensorimotor.sensors import IncompatibleWorld, SensorSpec, make_sensor


def world_of(sc, seq: int = 1, **override):
    """The decoded ``world_state`` the sim would publish for scene ``sc`` now."""
    return world_state(sc, seq, "test", **override)


def beam_shapes(count: int, seed: int = 3):
    """(scene, world) after random grip motions inside the workspace."""
    sc = make_scene("beam")
    rng = np.random.default_rng(seed)
    for i in range(count):
        sc.reset()
        target = rng.uniform(-1, 1, 4) * np.array([0.04, 0.06, 0.07, 0.5])
        for _ in range(12):
            sc.command(np.clip(target - (sc.x_target - sc._home_x), -0.01, 0.01))
            sc.step()
        for _ in range(10):
            sc.step()  # settle
        yield sc, world_of(sc, seq=i + 1)


@pytest.fixture(scope="module")
def beam_camera():
    cam = make_sensor("camera", "beam", SensorSpec(noise=[0.0]))
    yield cam
    cam.close()


# ----------------------------------------------------------------- accuracy
def test_camera_beam_features_match_true_geometry_over_a_sweep(beam_camera):
    """Depth render → cloud → backbone → (κ, θ) within 10% + 0.15 1/m and 0.09 rad of the
    true backbone (the sim's ground truth) over a sweep of beam shapes; θ within 0.04 rad
    on average.  (At 320×240 the beam covers ~600 pixels; measured over 20 shapes:
    κ error mean 0.076, max 0.20 1/m; θ error mean 0.022, max 0.079 rad.)"""
    kappas, errs = [], []
    for sc, world in beam_shapes(12):
        r = beam_camera.sample(world)
        assert r.valid, r.reason
        truth = sc.features()
        kappas.append(truth[0])
        errs.append(r.y - truth)
        assert abs(r.y[0] - truth[0]) <= 0.10 * abs(truth[0]) + 0.15, (r.y, truth)
        assert abs(r.y[1] - truth[1]) <= 0.09, (r.y, truth)
    assert np.abs(errs).mean(axis=0)[1] <= 0.04
    assert np.ptp(kappas) > 5.0, "the sweep should span a range of curvatures"


def _probe_poses(cam, seed: int, turn: float, poses: int = 6):
    """The ultrasound scene at ``poses`` probe rotations (each coordinate commanded up to
    4·``turn`` from home) and the camera's valid reading there."""
    sc = make_scene("ultrasound")
    try:
        rng = np.random.default_rng(seed)
        for i in range(poses):
            sc.reset()
            u = np.zeros(6)
            u[3:] = rng.uniform(-turn, turn, 3)
            for _ in range(4):
                sc.command(u)
                sc.step()
            r = cam.sample(world_of(sc, seq=i + 1))
            assert r.valid, r.reason
            yield sc, r
    finally:
        cam.close()


def test_camera_ultrasound_orientation_matches_true_geometry_over_probe_poses():
    cam = make_sensor("camera", "ultrasound", SensorSpec(noise=[0.0]))
    for sc, r in _probe_poses(cam, seed=1, turn=0.03):
        assert r.y[0] == pytest.approx(sc.features()[2], abs=1e-3)


def test_camera_ultrasound_3d_orientation_matches_true_geometry_over_probe_poses():
    """``output="orientation"``: the phantom's plane and fiducial give its whole frame;
    (ω_x, ω_y, ω_z) against the truth, probe rotations commanded up to 0.1 rad about
    every axis: within 1 mrad for the plane's two angles, 6 mrad for the fiducial's (a
    line 8 cm long at 2 mm pixels)."""
    cam = make_sensor("camera", "ultrasound", SensorSpec(noise=[0.0]), output="orientation")
    assert list(cam.feature_names) == ["omega_x", "omega_y", "omega_z"]
    for sc, r in _probe_poses(cam, seed=2, turn=0.025):
        truth = sc.orientation()
        assert np.abs(truth).max() > 0.02  # (a real rotation: the wrist lags its command)
        np.testing.assert_allclose(r.y[:2], truth[:2], atol=1e-3)
        assert abs(r.y[2] - truth[2]) < 6e-3, (r.y, truth)


def test_tracker_is_exact_without_noise_and_shares_the_cameras_names(beam_camera):
    tracker = make_sensor("tracker", "beam", SensorSpec(noise=[0.0]))
    assert tracker.feature_names == beam_camera.feature_names
    assert tracker.modality == beam_camera.modality
    for sc, world in beam_shapes(3, seed=5):
        np.testing.assert_allclose(tracker.sample(world).y, sc.features(), atol=1e-12)


def test_force_reads_the_contact_force_and_its_bias():
    sc = make_scene("ultrasound")
    f = make_sensor("force", "ultrasound", SensorSpec(noise=[0.0]), bias=0.5)
    for _ in range(10):
        sc.step()
    y = f.sample(world_of(sc)).y[0]
    assert y - 0.5 == pytest.approx(sc.contact_force(), rel=0.03)


def test_ultrasound_reports_loss_never_a_stale_value():
    sc = make_scene("ultrasound")
    us = make_sensor("ultrasound", "ultrasound", SensorSpec(noise=[0.0]))
    r = us.sample(world_of(sc))
    assert r.valid and r.y[0] == pytest.approx(sc.features()[0], abs=1e-9)
    for _ in range(4):  # 4 × 5 mm sideways, out of the ±3 mm slice
        sc.command([0.0, 0.005, 0.0, 0, 0, 0])
        sc.step()
    r = us.sample(world_of(sc, seq=2))
    assert not r.valid and r.y is None and "view" in r.reason
    assert us.counts["lost"] == 1


# -------------------------------------------------------------------- noise
@pytest.mark.parametrize("kind,scene", [("tracker", "beam"), ("ultrasound", "ultrasound")])
def test_noise_statistics_match_the_declared_sigma(kind, scene):
    sc = make_scene(scene)
    sigma = [0.03, 0.004] if scene == "beam" else [1.5]
    s = make_sensor(kind, scene, SensorSpec(noise=sigma, seed=7))
    truth = sc.features()[: len(sigma)] if scene == "beam" else sc.features()[:1]
    w = world_of(sc)
    e = np.array([s.sample(w).y - truth for _ in range(4000)])
    # the mean within 4 standard errors, σ within 5% (4000 samples: se of σ is ~1.1%)
    np.testing.assert_array_less(np.abs(e.mean(0)), 4 * np.array(sigma) / np.sqrt(len(e)))
    np.testing.assert_allclose(e.std(0), sigma, rtol=0.05)
    if kind == "ultrasound":  # speckle: Rayleigh, skewed to the right
        z = (e[:, 0] - e[:, 0].mean()) / e[:, 0].std()
        assert np.mean(z**3) > 0.4


def test_noise_is_seeded_and_reproducible():
    sc = make_scene("beam")
    w = world_of(sc)
    a = make_sensor("tracker", "beam", SensorSpec(seed=3))
    b = make_sensor("tracker", "beam", SensorSpec(seed=3))
    c = make_sensor("tracker", "beam", SensorSpec(seed=4))
    ya = [a.sample(w).y for _ in range(5)]
    assert all(np.array_equal(p, b.sample(w).y) for p in ya)
    assert not np.array_equal(ya[0], c.sample(w).y)


def test_dropouts_are_reported_at_the_declared_rate():
    sc = make_scene("beam")
    s = make_sensor("tracker", "beam", SensorSpec(dropout=0.3, seed=1))
    w = world_of(sc)
    readings = [s.sample(w) for _ in range(2000)]
    lost = [r for r in readings if not r.valid]
    assert all(r.reason == "dropout" and r.y is None for r in lost)
    assert len(lost) / 2000 == pytest.approx(0.3, abs=0.035)
    assert s.counts["dropouts"] == len(lost)


def test_rate_is_honoured_in_sim_time():
    sc = make_scene("beam", control_period=0.01)
    s = make_sensor("tracker", "beam", SensorSpec(rate=20.0))
    got = 0
    for i in range(100):  # 1 s of sim time at 100 Hz
        sc.step()
        got += s.sample(world_of(sc, seq=i + 1)) is not None
    assert got == 20


# ---------------------------------------------------------------- relocation
def test_relocating_the_camera_changes_the_features_as_geometry_predicts(beam_camera):
    """Orbit the camera 0.7 rad about the vertical through the beam's centre: the
    projection foreshortens, κ nearly doubles, and the features follow the geometry."""
    sc, world = next(beam_shapes(1, seed=11))
    before = beam_camera.sample(world).y
    calib = beam_camera.calibration_id
    (R0, t0), (p0, q0) = beam_camera.frame(), beam_camera.pose
    c = sc.backbone().mean(axis=0)
    Q = rotmat([0.0, 0.0, 0.7])
    R1, t1 = Q @ R0, c + Q @ (t0 - c)
    q1 = np.empty(4)
    mujoco.mju_mat2Quat(q1, (Q @ R0).ravel())  # the "view" camera is a child of the world
    beam_camera.relocate({"pos": (p0 + t1 - t0).tolist(), "quat": q1.tolist()})
    try:
        assert beam_camera.calibration_id != calib
        after = beam_camera.sample(world_of(sc, seq=2)).y
        predicted = curvature_and_angle(sc.backbone(), R1, t1)
        assert abs(after[0] - before[0]) > 0.5  # noticeably different
        assert after[0] == pytest.approx(predicted[0], rel=0.10, abs=0.15)
        assert after[1] == pytest.approx(predicted[1], abs=0.09)
    finally:
        beam_camera.relocate({"pos": p0.tolist(), "quat": q0.tolist()})


def test_a_silent_bump_keeps_the_calibration_id():
    s = make_sensor("tracker", "beam", SensorSpec())
    calib = s.calibration_id
    out = s.control({"op": "relocate", "shift": [0.0, 0.0, 0.05], "announce": False})
    assert out["announced"] is False and s.calibration_id == calib
    with pytest.raises(ValueError, match="shift"):
        s.control({"op": "relocate", "shift": [0.0, "x"]})
    with pytest.raises(ValueError, match="op"):
        s.control({"op": "explode"})


# --------------------------------------------------------------- bad input
def test_incompatible_world_states_are_rejected_and_counted():
    sc = make_scene("beam")
    s = make_sensor("tracker", "beam", SensorSpec())
    with pytest.raises(IncompatibleWorld, match="model"):
        s.sample(world_of(sc, model="0" * 16))
    with pytest.raises(IncompatibleWorld, match="qpos"):
        s.sample(world_of(sc, qpos=np.zeros(3)))
    other = make_scene("ultrasound")
    with pytest.raises(IncompatibleWorld, match="scene"):
        s.sample(world_of(other))
    assert s.counts["rejected"] == 3


def test_an_empty_view_is_an_explicit_no_measurement_never_nan(beam_camera):
    sc = make_scene("beam")
    beam_camera.relocate({"rotate": [np.pi, 0.0, 0.0], "announce": False})
    try:
        r = beam_camera.sample(world_of(sc))
    finally:
        beam_camera.relocate({"rotate": [-np.pi, 0.0, 0.0], "announce": False})
    assert r.y is None and r.reason and "point" in r.reason


def test_bad_sensor_settings_name_the_field():
    with pytest.raises(ValueError, match="sensor.dropout"):
        SensorSpec(dropout=1.5)
    with pytest.raises(ValueError, match="sensor.noise"):
        make_sensor("tracker", "beam", SensorSpec(noise=[1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="sensor"):
        make_sensor("sonar", "beam", SensorSpec())
    with pytest.raises(ValueError, match="scene"):
        make_sensor("force", "beam", SensorSpec())


def test_the_cameras_declared_sigma_covers_its_pipeline_error(beam_camera):
    """Over a random walk of the grip, the camera's frame-to-frame error against the true
    features is within its declared σ (which adds the pipeline's own error to the added
    noise): a consumer that trusts σ is not misled."""
    sc = make_scene("beam")
    rng = np.random.default_rng(0)
    E = []
    for k in range(120):
        if k % 30 == 0:
            d = rng.uniform(-1, 1, 4) * [0.004, 0.004, 0.004, 0.02]
        sc.command(d if np.all(np.abs(sc.x_target + d - sc._home_x) < 0.04) else -d)
        sc.step()
        E.append(beam_camera.sample(world_of(sc, seq=k + 1)).y - sc.features())
    jitter = np.diff(np.array(E), axis=0).std(axis=0) / np.sqrt(2)
    assert np.all(jitter <= beam_camera.declared_sigma), (jitter, beam_camera.declared_sigma)
    assert np.all(jitter >= 0.3 * beam_camera.declared_sigma)  # and not wildly pessimistic


@pytest.mark.parametrize(
    ("request_", "match"),
    [
        ({"op": "set", "rat": 10}, "rat: not a field of 'set'"),
        ({"op": "relocate", "rotat": [0, 0, 0.1]}, "rotat: not a field of 'relocate'"),
        ({"op": "recalibrate"}, "op: expected set or relocate"),
        ({"op": "relocate", "shift": [0, 0, 0.1], "announce": "yes"}, "announce: expected"),
    ],
)
def test_a_bad_control_request_names_the_field_and_changes_nothing(request_, match):
    tr = make_sensor("tracker", "beam", SensorSpec())
    before = tr.pose, tr.spec, tr.calibration_id
    with pytest.raises(ValueError, match=match):
        tr.control(request_)
    after = tr.pose, tr.spec, tr.calibration_id
    np.testing.assert_array_equal(before[0][0], after[0][0])
    np.testing.assert_array_equal(before[0][1], after[0][1])
    assert before[1:] == after[1:]
