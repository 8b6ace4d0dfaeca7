"""Recovery from a lost feature, on the real ultrasound scene and sensors, in one process
(:class:`sensorimotor.loop.Loop`: the same Fusion and Servo the services run)."""

import numpy as np

from sensorimotor.loop import Loop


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
