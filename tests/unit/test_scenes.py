"""The MuJoCo scenes and their position interface, against physics and geometry."""

import numpy as np
import pytest

from sensorimotor.maths import rotmat, rotvec
from sensorimotor.perception import NoMeasurement, curvature_and_angle
from sensorimotor.scenes import BeamScene, UltrasoundScene, make_scene

#: Tracking tolerance of the position interface after one control period: position (m)
#: and angle (rad).  The beam pushes back on the gripper; the tissue on the probe.
TRACK_POS, TRACK_ANG = 1e-3, 5e-3


@pytest.fixture(scope="module")
def beam():
    return BeamScene()


@pytest.fixture(scope="module")
def ultrasound():
    return UltrasoundScene()


def test_curvature_and_angle_of_a_parabola():
    """y = a x² on x ∈ [0, L]: κ(x) = 2a / (1 + 4a²x²)^{3/2}, θ = atan(2aL)."""
    a, L = 0.8, 0.4
    x = np.linspace(0, L, 400)
    pts = np.stack([x, a * x**2, np.zeros_like(x)], axis=1)
    kappa, theta = curvature_and_angle(pts)
    # the midpoint in arc length
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    xm = x[np.searchsorted(np.concatenate([[0], np.cumsum(seg)]), seg.sum() / 2)]
    assert kappa == pytest.approx(2 * a / (1 + 4 * a**2 * xm**2) ** 1.5, rel=3e-3)
    assert theta == pytest.approx(np.arctan(2 * a * L), rel=1e-3)


def test_curvature_and_angle_of_a_circular_arc():
    """An arc of radius R turning by φ, 13 points as on the beam: κ = 1/R, θ = φ."""
    R, phi = 0.5, 0.8
    s = np.linspace(0, phi, 13)
    pts = np.stack([R * np.sin(s), R * (1 - np.cos(s)), np.zeros_like(s)], axis=1)
    kappa, theta = curvature_and_angle(pts)
    assert kappa == pytest.approx(1 / R, rel=1e-3)
    assert theta == pytest.approx(phi, rel=1e-3)
    # Seen from a camera turned by 180° about its y axis, the arc bends the other way.
    flip = np.diag([-1.0, 1.0, -1.0])
    k2, t2 = curvature_and_angle(pts, flip, np.zeros(3))
    assert (k2, t2) == pytest.approx((-kappa, -theta))


def test_degenerate_backbones_are_no_measurement_never_nan():
    with pytest.raises(NoMeasurement, match="too few"):
        curvature_and_angle(np.zeros((3, 3)))
    with pytest.raises(NoMeasurement, match="no length"):
        curvature_and_angle(np.zeros((10, 3)))
    with pytest.raises(NoMeasurement, match="NaN"):
        curvature_and_angle(np.full((10, 3), np.nan))


def test_rotation_vector_round_trip():
    v = np.array([0.1, -0.3, 0.2])
    np.testing.assert_allclose(rotvec(rotmat(v)), v, atol=1e-12)


def test_beam_bends_monotonically_with_the_grip_displacement(beam):
    beam.reset()
    kappas, thetas = [], []
    for _ in range(10):  # push the grasped end towards the clamp, 5 mm a period
        beam.command([0.005, 0.0, 0.0, 0.0])
        for _ in range(4):
            beam.step()
        k, t = beam.features()
        kappas.append(k)
        thetas.append(t)
    for f in (kappas, thetas):  # each feature moves one way only
        d = np.diff(f)
        assert np.all(d > 0) or np.all(d < 0), f
    assert abs(kappas[-1] - kappas[0]) > 1.0  # it really bends: by more than 1/m


def test_stiffer_beam_is_a_scene_parameter():
    soft, stiff = BeamScene({"stiffness": 1.0}), BeamScene({"stiffness": 6.0})
    for s in (soft, stiff):
        for _ in range(5):
            s.command([0.0, 0.0, 0.0, 0.05])
            s.step()
        for _ in range(10):
            s.step()
    assert soft.params["stiffness"] == 1.0 and stiff.params["stiffness"] == 6.0
    # Under gravity the softer beam sags more: its shape differs.
    assert abs(soft.features()[0] - stiff.features()[0]) > 0.05


def test_ultrasound_force_follows_hookes_law(ultrasound):
    ultrasound.reset()
    top = ultrasound.data.site("surface").xpos[2] + ultrasound.data.joint("tissue").qpos[0]
    indent, force = [], []
    for _ in range(12):  # press 0.5 mm deeper a step, and let it settle
        ultrasound.command([0, 0, -0.0005, 0, 0, 0])
        for _ in range(6):
            ultrasound.step()
        indent.append(top - ultrasound.task()[2])
        force.append(ultrasound.features()[1])
    slope, offset = np.polyfit(indent, force, 1)
    fit = slope * np.asarray(indent) + offset
    r2 = 1 - np.sum((force - fit) ** 2) / np.sum((force - np.mean(force)) ** 2)
    assert r2 > 0.999
    assert slope == pytest.approx(ultrasound.params["tissue_stiffness"], rel=0.05)
    assert force[0] > 5.0  # the scene starts in contact


def test_ultrasound_starts_in_contact_with_the_inclusion_in_view(ultrasound):
    from sensorimotor.perception import image_location

    ultrasound.reset()
    R, t = ultrasound.probe_frame()
    mu = image_location(ultrasound.data.geom("inclusion").xpos, R, t, ultrasound.image)
    assert 0 < mu < ultrasound.image.width_px
    mu_, phi, omega = ultrasound.features()
    assert mu_ == pytest.approx(mu) and phi > 5.0 and abs(omega) < 1e-3


@pytest.mark.parametrize("name", ["beam", "ultrasound"])
def test_position_interface_tracks_commanded_displacements(name):
    scene = make_scene(name)
    rng = np.random.default_rng(0)
    exact = 0
    for _ in range(30):
        u = 0.3 * np.asarray(scene.max_step) * rng.uniform(-1, 1, scene.n)
        before = scene.x_target.copy()
        report = scene.command(u)
        scene.step()
        # a step within max_step is never reported clipped by it (the beam's home lies
        # on its reach sphere, which may clip it: then it moves less than u)
        assert not report.clipped["step"], report.clipped
        if not any(report.clipped.values()):
            np.testing.assert_allclose(scene.x_target - before, u, atol=1e-12)
            exact += 1
        err = scene.task() - scene.x_target
        assert np.abs(err[:3]).max() < TRACK_POS, err
        assert np.abs(err[3:]).max() < TRACK_ANG, err
    assert exact >= 25  # (beam: 29 of the 30) most steps were checked as taken


def test_a_large_step_is_scaled_as_a_whole_and_reported(beam):
    beam.reset()
    before = beam.x_target.copy()
    report = beam.command([0.05, 0.0, 0.02, 0.0])
    assert report.clipped["step"] and not report.clipped["workspace"]
    # scaled to the largest allowed component, direction kept
    np.testing.assert_allclose(beam.x_target - before, [0.01, 0.0, 0.004, 0.0], atol=1e-12)


def test_workspace_and_joint_limits_clip_and_report():
    scene = UltrasoundScene()
    for _ in range(20):  # 20 × 2 mm down: past the 12 mm the workspace allows
        report = scene.command([0, 0, -0.002, 0, 0, 0])
    assert report.clipped["workspace"] and not report.clipped["joints"]
    assert scene.x_target[2] == pytest.approx(scene._home_x[2] - 0.012)
    # With the workspace opened wide, the wrist's joint limit (±0.8 rad) is what stops it.
    scene.workspace = ((-1, -1, -1, -2, -2, -2), (1, 1, 1, 2, 2, 2))
    for _ in range(40):
        report = scene.command([0, 0, 0, 0, 0.03, 0])
    assert report.clipped["joints"]
    assert scene.inverse_kinematics(scene.x_target, scene.joint_positions)[1] < 1e-6


def test_beam_workspace_keeps_the_inextensible_beam_from_stretching(beam):
    beam.reset()
    for _ in range(30):
        report = beam.command([-0.01, 0.0, 0.0, 0.0])  # pull away from the clamp
    assert report.clipped["workspace"]
    clamp = beam.model.body_pos[beam.model.body("clamp").id]
    assert np.linalg.norm(beam.x_target[:3] - clamp) <= beam.beam_length


@pytest.mark.parametrize("name", ["beam", "ultrasound", "planar"])
def test_lockstep_runs_are_bitwise_deterministic(name):
    runs = []
    for _ in range(2):
        scene = make_scene(name)
        rng = np.random.default_rng(1)
        for _ in range(15):
            scene.command(0.5 * np.asarray(scene.max_step) * rng.uniform(-1, 1, scene.n))
            scene.step()
        runs.append((scene.data.qpos.tobytes(), scene.data.qvel.tobytes(), scene.features()))
    assert runs[0][0] == runs[1][0] and runs[0][1] == runs[1][1]
    assert runs[0][2].tobytes() == runs[1][2].tobytes()


@pytest.mark.parametrize("name", ["beam", "ultrasound", "planar"])
def test_ground_truth_jacobian_matches_finite_differences_of_the_features(name):
    """Columns of sim/jacobian against features after ±5h steps on the live scene."""
    scene = make_scene(name)
    J = scene.ground_truth_jacobian()
    state = scene.data.qpos.copy(), scene.data.qvel.copy(), scene.x_target.copy()
    for j in range(scene.n):
        h = 5 * scene.fd_step[j]
        cols = []
        for sign in (1, -1):
            scene.data.qpos[:], scene.data.qvel[:] = state[0], state[1]
            scene.data.ctrl[scene._act] = scene.joint_positions  # as at the state
            scene.x_target = state[2].copy()
            u = np.zeros(scene.n)
            u[j] = sign * h
            scene.command(u)
            scene.step()
            cols.append(scene.features())
        fd = (cols[0] - cols[1]) / (2 * h)
        scale = np.abs(J).max(axis=1) + 1e-9
        # (6%: the ultrasound's ∂ω/∂p_x, −0.07 rad/m, is the contact's drag tilting the
        # wrist, Coulomb friction that does not scale with the step: −0.024 at 5h)
        np.testing.assert_array_less(np.abs(fd - J[:, j]) / scale, 0.06)


def test_unknown_scene_parameters_are_named():
    with pytest.raises(ValueError, match="params.stifness: unknown parameter of scene 'beam'"):
        make_scene("beam", {"stifness": 3.0})
    with pytest.raises(ValueError, match="params.stiffness: expected a number > 0"):
        make_scene("beam", {"stiffness": -1.0})
    with pytest.raises(ValueError, match="scene: expected one of"):
        make_scene("pendulum")
    with pytest.raises(ValueError, match="control_period: expected a multiple"):
        make_scene("beam", control_period=0.0031)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0], [0, 0, 0], "left", [1e307, 0, 0, 0]])
def test_bad_commands_raise_and_leave_the_robot_alone(beam, bad):
    beam.reset()
    before = beam.x_target.copy(), beam.data.ctrl.copy()
    with pytest.raises(ValueError, match="u: "):
        beam.command(bad)
    np.testing.assert_array_equal(beam.x_target, before[0])
    np.testing.assert_array_equal(beam.data.ctrl, before[1])


def test_perturbation_pushes_and_then_ends(beam):
    beam.reset()
    y0 = beam.features()
    beam.perturb("seg6", force=[0, 0, 3.0], duration=0.05)
    beam.step()
    assert not np.allclose(beam.features(), y0, atol=1e-3)
    for _ in range(20):
        beam.step()
    np.testing.assert_allclose(beam.features(), y0, atol=2e-3)
    assert not beam.data.xfrc_applied.any()
    with pytest.raises(ValueError, match="body: no body named 'seg99'"):
        beam.perturb("seg99", force=[0, 0, 1])


def _subnormal(a: np.ndarray) -> int:
    a = np.abs(np.asarray(a, dtype=float).ravel())
    return int(np.count_nonzero((a > 0) & (a < np.finfo(float).tiny)))


@pytest.mark.parametrize("name", ["beam", "ultrasound", "planar"])
def test_a_resting_robot_never_decays_into_subnormal_numbers(name):
    """The ultrasound arm's servoed-to-zero joints decay geometrically; without the flush
    their positions and velocities are subnormal after ~12 s of sim time (and every
    period costs six times as much).  30 s of rest must leave none anywhere."""
    scene = make_scene(name)
    for _ in range(round(30.0 / scene.control_period)):
        scene.step()
    d = scene.data
    for field in (
        "qpos",
        "qvel",
        "qacc",
        "qacc_warmstart",
        "qfrc_actuator",
        "efc_force",
        "cdof",
        "cacc",
        "actuator_force",
        "actuator_velocity",
        "sensordata",
    ):
        assert _subnormal(getattr(d, field)) == 0, field
    # ... and the flush only ever zeroes what is physically nothing.
    assert np.all((d.qpos == 0) | (np.abs(d.qpos) > 1e-90))


@pytest.mark.parametrize("name", ["beam", "ultrasound", "planar"])
def test_no_command_moves_x_target_by_more_than_max_step_in_any_coordinate(name):
    """Random commands up to twice the box's width, many driving into the workspace's edges
    and the beam's reach sphere (whose projection once moved p_z by 0.0112 m against a
    step of 0.01): every period's change of x_target is within max_step."""
    scene = make_scene(name)
    lo, hi = scene.workspace_bounds()
    step = np.asarray(scene.max_step)
    rng = np.random.default_rng(5)
    worst = 0.0
    for k in range(300):
        u = rng.uniform(-2.0, 2.0, scene.n) * (hi - lo)
        before = scene.x_target.copy()
        report = scene.command(u)
        moved = np.abs(scene.x_target - before)
        worst = max(worst, float(np.max(moved / step)))
        np.testing.assert_allclose(report.u, scene.x_target - before, atol=1e-15)
        assert np.all(scene.x_target >= lo - 1e-12) and np.all(scene.x_target <= hi + 1e-12)
        if k % 10 == 0:
            scene.step()
    assert worst <= 1.0 + 1e-9, worst
    with pytest.raises(ValueError, match="u: larger than 2 × the workspace box in"):
        scene.command(2.01 * (hi - lo))


def test_a_perturbation_is_bounded_and_an_unstable_step_restarts_cleanly(tmp_path, monkeypatch):
    from sensorimotor.scenes.base import PERTURB_LIMITS

    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT where it runs

    beam = BeamScene()
    for kwargs, match in (
        ({"body": -1}, "body: expected a body's name, got int"),
        ({"body": "seg6", "force": [0, 0, 1e12]}, "force: 1e.12 beyond the bound 200"),
        ({"body": "seg6", "torque": [0, 50.0, 0]}, "torque: 50 beyond the bound 20"),
        ({"body": "seg6", "duration": 1e9}, "duration: 1e.09 beyond the bound 5"),
    ):
        with pytest.raises(ValueError, match=match):
            beam.perturb(**kwargs)
    assert beam._perturbation is None and PERTURB_LIMITS["force"] == 200.0
    beam.command([0.005, 0.0, 0.0, 0.0])
    beam.step()
    beam.perturb("seg6", force=[0, 0, 3.0], duration=5.0)
    beam.data.qvel[:] = np.inf  # what a blown-up integration leaves
    assert beam.step() is False and beam.instabilities == 1
    assert beam.time == 0.0 and beam._perturbation is None
    np.testing.assert_allclose(beam.x_target, BeamScene().x_target, atol=1e-9)  # home
    assert beam.step() is True and np.isfinite(beam.data.qpos).all()
    # a blow-up at time 0, where MuJoCo's own reset leaves the time past where it started:
    # its warning counts it
    fresh = BeamScene()
    assert fresh.time == 0.0
    fresh.data.qpos[0] = np.nan
    assert fresh.step() is False and fresh.instabilities == 1 and fresh.time == 0.0
    np.testing.assert_allclose(fresh.x_target, BeamScene().x_target, atol=1e-9)
    assert fresh.step() is True and fresh.instabilities == 1


def _phantom_cloud(R, rng, flip=False):
    """A plane of surface points and a fiducial (a bar and, at its +x end, a block) 3 mm
    proud, in the phantom's frame, then rotated by R (columns: the frame's axes)."""

    def grid(x0, x1, y0, y1, z, step=2e-3):  # (a regular grid: symmetric about the axis)
        X, Y = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
        return np.c_[X.ravel(), Y.ravel(), np.full(X.size, z)]

    surface = np.c_[rng.uniform(-0.1, 0.1, (2000, 2)), np.zeros(2000)]
    P = np.vstack(
        [surface, grid(-0.1, -0.02, -0.004, 0.004, 3e-3), grid(0, 0.012, -0.004, 0.004, 3e-3)]
    )
    if flip:  # the block at the other end: the frame's x is the other way
        P[:, 0] = -P[:, 0]
    return P @ R.T


def test_the_phantoms_frame_comes_from_its_plane_and_fiducial():
    from sensorimotor.perception.probe import body_frame

    rng = np.random.default_rng(3)
    for _ in range(5):
        R = rotmat(rng.uniform(-0.4, 0.4, 3))
        np.testing.assert_allclose(body_frame(_phantom_cloud(R, rng)), R, atol=1e-9)
    R = rotmat([0.1, -0.2, 0.3])
    flipped = body_frame(_phantom_cloud(R, rng, flip=True))
    np.testing.assert_allclose(flipped, R @ np.diag([-1.0, -1.0, 1.0]), atol=1e-9)
    with pytest.raises(NoMeasurement, match="fiducial: 0 points above the surface"):
        body_frame(np.c_[rng.uniform(-0.1, 0.1, (500, 2)), np.zeros(500)])


def test_the_relative_orientation_is_the_probes_rotation_in_the_phantoms_frame():
    """ω = rotvec(R_bᵀ R_p R_refᵀ): zero at home; a probe turned by r (world frame) in a
    phantom turned by R_b reads R_bᵀ r, exactly."""
    from sensorimotor.perception.probe import relative_orientation

    R_home = rotmat([np.pi, 0.0, 0.0])  # looking down
    R_b = rotmat([0.05, -0.1, 0.2])
    R_ref = R_b.T @ R_home
    np.testing.assert_allclose(relative_orientation(R_home, R_b, R_ref), 0.0, atol=1e-12)
    r = np.array([0.03, -0.02, 0.01])
    omega = relative_orientation(rotmat(R_b @ r) @ R_home, R_b, R_ref)
    np.testing.assert_allclose(omega, r, atol=1e-12)
