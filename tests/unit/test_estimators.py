"""Every estimator against known Jacobians."""

import msgpack
import numpy as np
import pytest

from sensorimotor.estimation import (
    AffineRegressor,
    Broyden,
    Distributed,
    GradientDescent,
    KalmanBroyden,
    KalmanBroydenReference,
    Parametric,
    from_state,
    grid_centres,
    kohonen_centres,
    load,
    random_centres,
)
from sensorimotor.problems import LinearMap, PlanarArmCamera, explore
from sensorimotor.scenes import UltrasoundScene

A_TRUE = np.array([[1.0, -2.0, 0.5], [0.3, 0.8, -1.2]])


def ultrasound_regressor():
    """The ultrasound scene's structured regressor (the scene owns its structure)."""
    return UltrasoundScene.regressor(UltrasoundScene.feature_set())


def rel_error(A_hat, A):
    return np.linalg.norm(A_hat - A) / np.linalg.norm(A)


def feed(est, problem, steps, step, seed=0, sigma=0.0, x0=None):
    """Explore the problem, feeding the estimator; returns the final x."""
    rng = np.random.default_rng(seed + 1000)
    start = 0.5 * (problem.lower + problem.upper) if x0 is None else np.asarray(x0, float)
    x = start
    est.observe(
        np.zeros(problem.n), problem.features(x) + sigma * rng.standard_normal(problem.m), x=x
    )
    for u, x in explore(problem, steps, step, seed, x0=start):
        est.observe(u, problem.features(x) + sigma * rng.standard_normal(problem.m), x=x)
    return x


def make_all(m, n):
    centres = grid_centres(-np.ones(n), np.ones(n), 3)
    return {
        "broyden": Broyden(m, n, gain=0.5),
        "gradient": GradientDescent(m, n, rate=1.0),
        "kalman": KalmanBroyden(m, n, process_noise=1e-8, measurement_noise=1e-8, P0=100.0),
        "kalman_diff": KalmanBroyden(
            m, n, process_noise=1e-8, measurement_noise=1e-8, P0=100.0, filter_features=False
        ),
        "distributed": Distributed(centres, m, rate=1.0),
        "distributed_lstsq": Distributed(centres, m, solver="lstsq"),
        "combined": Distributed(centres, m, rate=1.0, combined=True),
    }


@pytest.mark.parametrize("name", list(make_all(2, 3)))
def test_converges_on_a_linear_map(name):
    est = make_all(2, 3)[name]
    problem = LinearMap(A_TRUE)
    x = feed(est, problem, 600, 0.1)
    assert rel_error(est.jacobian_at(x), A_TRUE) < 1e-3
    assert est.counters["updates"] == 600


@pytest.mark.parametrize("name", ["broyden", "kalman", "kalman_diff"])
def test_tracks_a_nonlinear_planar_arm_seen_by_a_rotated_camera(name):
    problem = PlanarArmCamera()
    est = {
        "broyden": Broyden(2, 2, gain=0.5),
        "kalman": KalmanBroyden(
            2, 2, process_noise=10.0, measurement_noise=1e-4, P0=1e5, gate_probability=1.0
        ),
        "kalman_diff": KalmanBroyden(
            2,
            2,
            process_noise=10.0,
            measurement_noise=1e-4,
            P0=1e5,
            filter_features=False,
            gate_probability=1.0,
        ),
    }[name]
    x = feed(est, problem, 800, 0.01)
    A = problem.jacobian(x)
    assert np.abs(A).max() > 50  # pixels per radian: the map is far from the identity
    assert rel_error(est.jacobian, A) < 0.03


@pytest.mark.parametrize("filter_features", [True, False])
def test_one_kalman_update_is_broyden_with_unit_gain(filter_features):
    rng = np.random.default_rng(3)
    A0 = rng.normal(size=(3, 4))
    kb = KalmanBroyden(
        3,
        4,
        process_noise=0.0,
        measurement_noise=1e-14,
        A0=A0,
        P0=2.5,
        filter_features=filter_features,
        gate_probability=1.0,
        inflate_after=0,
    )
    br = Broyden(3, 4, gain=1.0, A0=A0)
    y0, u, y1 = rng.normal(size=3), rng.normal(size=4), rng.normal(size=3)
    for est in (kb, br):
        est.observe(np.zeros(4), y0)
        est.observe(u, y1)
    want = A0 + np.outer(y1 - y0 - A0 @ u, u) / (u @ u)
    np.testing.assert_allclose(br.jacobian, want, rtol=1e-12)
    np.testing.assert_allclose(kb.jacobian, want, rtol=1e-9, atol=1e-12)


def test_second_order_kalman_learns_the_hessian_of_a_quadratic_map():
    """y = (x₀² + 2x₀x₁, 3x₁² − x₀): constant Hessians, a Jacobian that moves with x."""

    class Quadratic:
        n, m = 2, 2
        lower, upper = -np.ones(2), np.ones(2)

        def features(self, x):
            return np.array([x[0] ** 2 + 2 * x[0] * x[1], 3 * x[1] ** 2 - x[0]])

        def jacobian(self, x):
            return np.array([[2 * x[0] + 2 * x[1], 2 * x[0]], [-1.0, 6 * x[1]]])

    est = KalmanBroyden(
        2,
        2,
        process_noise=0.0,
        measurement_noise=1e-10,
        P0=10.0,
        order=2,
        gate_probability=1.0,
        inflate_after=0,
    )
    first = KalmanBroyden(
        2,
        2,
        process_noise=0.0,
        measurement_noise=1e-10,
        P0=10.0,
        gate_probability=1.0,
        inflate_after=0,
    )
    x = feed(est, Quadratic(), 300, 0.05)
    feed(first, Quadratic(), 300, 0.05)
    np.testing.assert_allclose(est.hessians, [[[2, 2], [2, 0]], [[0, 0], [0, 6]]], atol=1e-4)
    np.testing.assert_allclose(est.jacobian, Quadratic().jacobian(x), atol=1e-4)
    # A random walk with no process noise cannot follow the moving Jacobian.
    assert rel_error(first.jacobian, Quadratic().jacobian(x)) > 0.1
    with pytest.raises(ValueError, match="order: the second-order model needs filter_features"):
        KalmanBroyden(2, 2, order=2, filter_features=False, **KB)


def test_kalman_with_rI_is_broyden_with_the_adaptive_gain():
    # Differenced features: δ has variance 2r, so the gain is p‖u‖² / (p‖u‖² + 2r).
    rng = np.random.default_rng(4)
    p, r = 0.7, 0.05
    A0 = rng.normal(size=(2, 3))
    kb = KalmanBroyden(
        2,
        3,
        process_noise=0.0,
        measurement_noise=r,
        A0=A0,
        P0=p,
        filter_features=False,
        gate_probability=1.0,
        inflate_after=0,
    )
    y0, u, y1 = rng.normal(size=2), rng.normal(size=3), rng.normal(size=2)
    kb.observe(np.zeros(3), y0)
    kb.observe(u, y1)
    g = p * (u @ u) / (p * (u @ u) + 2 * r)
    np.testing.assert_allclose(kb.jacobian, A0 + g * np.outer(y1 - y0 - A0 @ u, u) / (u @ u))


@pytest.mark.parametrize(("filter_features", "order"), [(True, 1), (False, 1), (True, 2)])
def test_filterpy_reference_agrees_with_the_fast_path(filter_features, order):
    """Two sensors, asynchronous, with an outlier and a sudden change of the map."""
    m, n = 5, 3
    kwargs = dict(
        process_noise=1e-4,
        measurement_noise=[1e-2] * 3 + [4e-2] * 2,
        P0=3.0,
        filter_features=filter_features,
        feature_process_noise=1e-5,
        order=order,
        hessian_process_noise=1e-6,
    )
    fast, ref = KalmanBroyden(m, n, **kwargs), KalmanBroydenReference(m, n, **kwargs)
    rng = np.random.default_rng(5)
    A = rng.normal(size=(m, n))
    groups = [np.array([0, 1, 2]), np.array([3, 4])]
    x = np.zeros(n)
    since = [np.zeros(n), np.zeros(n)]
    statuses = []
    for t in range(300):
        u = 0.2 * rng.normal(size=n)
        x += u
        if t == 150:
            A = A + 2.0 * rng.normal(size=(m, n))  # the sensor was moved
        for g, rows in enumerate(groups):
            since[g] += u
            if t % (g + 2):  # sensor g samples every (g + 2)th step
                continue
            y = A[rows] @ x + np.sqrt(fast.measurement_noise[rows]) * rng.normal(size=rows.size)
            if t == 40 and g == 0:
                y[1] += 50.0  # an outlier
            a = fast.observe(since[g], y, rows=rows)
            b = ref.observe(since[g], y, rows=rows)
            since[g] = np.zeros(n)
            assert a.status == b.status
            if a.status != "recorded":
                np.testing.assert_allclose(a.innovation, b.innovation, rtol=1e-7, atol=1e-9)
                np.testing.assert_allclose(a.innovation_var, b.innovation_var, rtol=1e-7)
                assert a.nis == pytest.approx(b.nis, rel=1e-7)
            statuses.append(a.status)
        np.testing.assert_allclose(fast.jacobian, ref.jacobian, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(fast.row_covariance, ref.row_covariance, rtol=1e-6, atol=1e-12)
    assert fast.counters == ref.counters
    assert fast.counters["rejected"] >= 1 and fast.counters["inflations"] >= 1
    if order == 1:  # (the second-order model, with 3x the states, re-learns more slowly)
        assert rel_error(fast.jacobian, A) < 0.05


def _unexcited_run(max_variance, steps=2000, q=0.1):
    """A line map seen through 2 features while the robot only ever moves along x₀."""
    A = np.array([[1.0, -2.0, 0.5], [0.3, 1.0, 2.0]])
    est = KalmanBroyden(
        2,
        3,
        process_noise=q,
        measurement_noise=1e-4,
        P0=1.0,
        max_variance=max_variance,
        gate_probability=1.0,
        inflate_after=0,
    )
    rng = np.random.default_rng(3)
    x = np.zeros(3)
    est.observe(np.zeros(3), A @ x)
    for _ in range(steps):
        u = np.array([0.05 * rng.normal(), 0.0, 0.0])
        x += u
        est.observe(u, A @ x + 1e-2 * rng.normal(size=2))
    return est, A, x


def test_covariance_in_directions_never_excited_stays_bounded():
    """P += Q every step along x₁ and x₂, which nothing ever observes: without the bound
    their variance is P0 + 2000 Q = 201; with it, at most max_variance × P0."""
    free, *_ = _unexcited_run(max_variance=0.0)
    held, A, x = _unexcited_run(max_variance=10.0)
    var_free = np.diag(free.covariance(0))[1:]  # [y, a₀, a₁, a₂]: the Jacobian part
    var_held = np.diag(held.covariance(0))[1:]
    assert var_free[1:].min() > 190.0
    assert var_held.max() <= 10.0 + 0.1 + 1e-9  # the bound, then one step's Q
    assert held.counters["bounded"] > 0 and free.counters["bounded"] == 0
    # What was excited is learned the same either way.
    np.testing.assert_allclose(held.jacobian[:, 0], free.jacobian[:, 0], atol=1e-6)
    np.testing.assert_allclose(held.jacobian[:, 0], A[:, 0], atol=0.1)
    np.testing.assert_allclose(var_held[0], var_free[0], rtol=1e-6)
    # The first tiny motion along x₂ then meets noise: the wound-up filter jumps far more.
    assert np.linalg.eigvalsh(held.covariance(0)).min() > 0
    u = np.array([0.0, 0.0, 1e-3])
    y = A @ (x + u) + np.array([1e-2, -1e-2])
    jump = []
    for est in (free, held):
        before = est.jacobian[:, 2].copy()
        est.observe(u, y)
        jump.append(np.abs(est.jacobian[:, 2] - before).max())
    assert jump[1] < jump[0] / 3


def test_the_bound_agrees_with_the_filterpy_reference():
    m, n = 4, 3
    kwargs = dict(
        process_noise=0.05,
        measurement_noise=[1e-2, 1e-2, 4e-2, 4e-2],
        P0=1.0,
        max_variance=2.0,
        order=2,
        hessian_process_noise=1e-3,
    )
    fast, ref = KalmanBroyden(m, n, **kwargs), KalmanBroydenReference(m, n, **kwargs)
    rng = np.random.default_rng(8)
    A = rng.normal(size=(m, n))
    x = np.zeros(n)
    groups = [np.array([0, 1]), np.array([2, 3])]
    for t in range(300):
        u = np.array([0.1 * rng.normal(), 0.1 * rng.normal(), 0.0])  # never along x₂
        x += u
        rows = groups[t % 2]
        y = A[rows] @ x + 0.1 * rng.normal(size=2)
        a, b = fast.observe(u, y, rows=rows), ref.observe(u, y, rows=rows)
        assert a.status == b.status
    np.testing.assert_allclose(fast.jacobian, ref.jacobian, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(fast.row_covariance, ref.row_covariance, rtol=1e-6, atol=1e-12)
    assert fast.counters == ref.counters and fast.counters["bounded"] > 0


def test_two_asynchronous_sensors_fuse_into_one_jacobian():
    """Sensor 0 sees rows 0-1 at every step; sensor 1 sees row 2 every 5th step, noisier."""
    A = np.vstack([A_TRUE, [[0.5, 0.5, 2.0]]])
    est = KalmanBroyden(3, 3, process_noise=1e-8, measurement_noise=[1e-4, 1e-4, 1e-2], P0=10.0)
    rng = np.random.default_rng(6)
    x, since = np.zeros(3), np.zeros(3)
    for t in range(1500):
        u = 0.1 * rng.normal(size=3)
        x += u
        since += u
        est.observe(u, A[:2] @ x + 1e-2 * rng.normal(size=2), rows=[0, 1])
        if t % 5 == 0:
            est.observe(since, A[2:] @ x + 0.1 * rng.normal(size=1), rows=[2], noise=1e-2)
            since = np.zeros(3)
    assert rel_error(est.jacobian[:2], A[:2]) < 0.01
    assert rel_error(est.jacobian[2:], A[2:]) < 0.03
    groups = {tuple(g["rows"]) for g in est.covariance_summary()}
    assert groups == {(0, 1), (2,)}  # one shared covariance per sensor


def test_nis_is_chi_squared_with_m_degrees_of_freedom_when_the_model_fits():
    m, n, r = 4, 3, 0.01
    rng = np.random.default_rng(8)
    A = rng.normal(size=(m, n))
    est = KalmanBroyden(m, n, process_noise=0.0, measurement_noise=r, P0=1.0)
    x = np.zeros(n)
    est.observe(np.zeros(n), A @ x + np.sqrt(r) * rng.normal(size=m))
    nis = []
    for _ in range(3000):
        u = 0.3 * rng.normal(size=n)
        x += u
        nis.append(est.observe(u, A @ x + np.sqrt(r) * rng.normal(size=m)).nis)
    assert np.mean(nis[100:]) == pytest.approx(m, rel=0.08)


def test_an_untuned_random_walk_follows_the_filters_own_consistency():
    """No ``process_noise`` given: Q's multiplier follows the running mean of NIS/k.  On
    a fixed map the innovations are all noise, the walk shrinks to its floor and Â
    averages more (error 0.013 against the fixed walk's 0.030); on a map that drifts
    by about what the fixed walk assumes, it is no worse than that walk."""

    def run(adapt, drift, seed=3):
        rng = np.random.default_rng(seed)
        A = np.array([[2.0, -1.0], [0.5, 3.0]])
        est = KalmanBroyden(2, 2, measurement_noise=1e-2, A0=A, adapt_process_noise=adapt)
        y = np.zeros(2)
        est.observe(np.zeros(2), y)
        errs = []
        for t in range(1500):
            u = 0.1 * rng.standard_normal(2)
            A = A + drift * rng.standard_normal(A.shape)
            y = y + A @ u
            est.observe(u, y + 0.1 * rng.standard_normal(2))
            if t > 500:
                errs.append(rel_error(est.jacobian, A))
        return float(np.mean(errs)), float(est.report()["process_noise_scale"])

    assert KalmanBroyden(2, 2, measurement_noise=1.0, A0=np.eye(2)).adapt_process_noise
    assert not KalmanBroyden(2, 2, 1e-4, measurement_noise=1.0, A0=np.eye(2)).adapt_process_noise
    fixed, scale = run(False, 0.0)
    adapted, adapted_scale = run(True, 0.0)
    assert scale == 1.0 and adapted_scale == KalmanBroyden.ADAPT_RANGE[0]
    assert adapted < 0.6 * fixed
    fixed, _ = run(False, 0.02)
    adapted, _ = run(True, 0.02)
    assert adapted < 1.1 * fixed


def test_a_single_outlier_is_gated_and_a_moved_sensor_inflates():
    rng = np.random.default_rng(9)
    est = KalmanBroyden(2, 3, process_noise=1e-8, measurement_noise=1e-4, P0=10.0)
    x = np.zeros(3)
    A = A_TRUE.copy()

    def step(A, jump=0.0):
        nonlocal x
        u = 0.1 * rng.normal(size=3)
        x = x + u
        return est.observe(u, A @ x + 1e-2 * rng.normal(size=2) + jump)

    for _ in range(200):
        step(A)
    before = est.jacobian.copy()
    out = step(A, jump=5.0)
    assert out.status == "rejected" and est.counters["rejected"] == 1
    np.testing.assert_allclose(est.jacobian, before)  # nothing learned from the outlier
    step(A)  # the next sample is consistent again...
    assert est.counters["rejected"] == 1
    # ...but a changed map keeps the NIS high: the covariance is inflated and Â re-learns.
    A2 = A + np.array([[2.0, 0.0, 0.0], [0.0, -2.0, 1.0]])
    for _ in range(60):
        step(A2)
    assert est.counters["inflations"] >= 1
    assert rel_error(est.jacobian, A2) < 0.01


@pytest.mark.slow
def test_distributed_remembers_a_region_that_broyden_forgets():
    """y = (x₀²/2, x₁(1 + 0.3x₀)): the Jacobian differs between the two halves of the box."""

    class Bowl:
        n, m = 2, 2
        lower, upper = np.array([-3.0, -1.0]), np.array([3.0, 1.0])

        def features(self, x):
            return np.array([0.5 * x[0] ** 2, x[1] * (1 + 0.3 * x[0])])

        def jacobian(self, x):
            return np.array([[x[0], 0.0], [0.3 * x[1], 1 + 0.3 * x[0]]])

    left, right = Bowl(), Bowl()
    left.upper = np.array([-1.0, 1.0])
    right.lower = np.array([1.0, -1.0])
    dist = Distributed(grid_centres(Bowl.lower, Bowl.upper, (13, 5)), 2, combined=True)
    broyden = Broyden(2, 2, gain=0.5)
    for est in (dist, broyden):
        feed(est, left, 3000, 0.05, seed=1)
    probe = np.array([-2.0, 0.5])
    truth = Bowl().jacobian(probe)
    learned = dist.jacobian_at(probe).copy()
    assert rel_error(learned, truth) < 0.25
    for est in (dist, broyden):
        feed(est, right, 3000, 0.05, seed=2)
    np.testing.assert_array_equal(dist.jacobian_at(probe), learned)  # remembered
    assert rel_error(broyden.jacobian_at(probe), truth) > 1.0  # forgotten
    assert rel_error(dist.jacobian_at([2.0, 0.5]), Bowl().jacobian([2.0, 0.5])) < 0.25


def test_centre_placements():
    g = grid_centres([0, 0], [1, 2], (2, 3))
    assert g.shape == (6, 2) and {tuple(c) for c in g} >= {(0.0, 0.0), (1.0, 2.0)}
    r = random_centres([0, 0], [1, 2], 50, seed=1)
    assert r.shape == (50, 2) and (r >= 0).all() and (r[:, 1] <= 2).all()
    samples = np.random.default_rng(0).uniform([0, 0], [4, 1], size=(400, 2))
    k = kohonen_centres(samples, (4, 2), epochs=5)
    # The self-organised map spreads its units over the data: every quarter of the long
    # axis holds at least one.
    assert sorted(set(np.floor(k[:, 0]).astype(int))) == [0, 1, 2, 3]


def test_parametric_recovers_the_ultrasound_parameters_despite_bad_scaling():
    reg = ultrasound_regressor()
    # μ in pixels, φ in newtons (k = 800 N/m), ω in radians: columns differ by 1e4.
    pi_true = np.array(
        [
            320.0,
            4000,
            30,
            200,  # μ: offset, p_x, p_z, r_y
            40.0,
            -800.0,
            4.0,
            9.6,  # φ = k (z_s − p_z + b|r_x| + a|r_y|), b = 5 mm, a = 12 mm
            0.1,
            0.9,  # ω: offset, r_y
        ]
    )
    est = Parametric(reg, np.zeros(reg.p), window=80, iterations=20)
    rng = np.random.default_rng(10)
    for _ in range(400):
        x = rng.uniform([-0.05, -0.05, 0.03, -0.2, -0.2, -0.2], [0.05, 0.05, 0.05, 0.2, 0.2, 0.2])
        est.observe(np.zeros(6), reg(x) @ pi_true, x=x)
    np.testing.assert_allclose(est.parameters, pi_true, rtol=2e-3, atol=2e-3)
    x = np.array([0.0, 0.01, 0.04, 0.05, 0.0, -0.1])
    want = np.zeros((3, 6))
    want[0, [0, 2, 4]] = pi_true[1:4]
    want[1, 2:5] = [-800.0, 4.0, 0.0]  # sign(r_x) = 1; r_y = 0: the two sides' mean
    want[2, 4] = pi_true[9]
    np.testing.assert_allclose(est.jacobian_at(x), want, rtol=2e-3, atol=0.5)


def test_parametric_finite_difference_jacobian_matches_the_analytic_one():
    def L(x):  # y = (π₀ x₀², π₁ sin x₁)
        return np.array([[x[0] ** 2, 0.0], [0.0, np.sin(x[1])]])

    est = Parametric(L, [2.0, 3.0], n=2)
    x = np.array([0.7, 0.4])
    np.testing.assert_allclose(est.jacobian_at(x), [[2.8, 0.0], [0.0, 3 * np.cos(0.4)]], rtol=1e-6)


#: A declared noise and prior for the filters whose values do not matter to a test.
KB = {"measurement_noise": 1e-4, "P0": 1.0}


def every_estimator():
    reg = ultrasound_regressor()
    return [
        Broyden(2, 3),
        GradientDescent(2, 3),
        KalmanBroyden(2, 3, **KB),
        KalmanBroyden(2, 3, filter_features=False, **KB),
        KalmanBroydenReference(2, 3, **KB),
        Distributed(random_centres(-np.ones(3), np.ones(3), 8), 2),
        Parametric(reg, np.ones(reg.p)),
    ]


@pytest.mark.parametrize("est", every_estimator(), ids=lambda e: e.kind)
def test_state_round_trips_through_msgpack_and_carries_on_identically(est, tmp_path):
    rng = np.random.default_rng(11)
    n, m = est.n, est.m
    A = rng.normal(size=(m, n))
    x = np.zeros(n)
    for _ in range(30):
        u = 0.1 * rng.normal(size=n)
        x += u
        est.observe(u, A @ x, x=x)
    state = msgpack.unpackb(msgpack.packb(est.state()), strict_map_key=False)
    twin = from_state(state)
    est.save(tmp_path / "snap.msgpack")
    loaded = load(tmp_path / "snap.msgpack")
    u = 0.1 * rng.normal(size=n)
    for e in (est, twin, loaded):
        e.observe(u, A @ (x + u), x=x + u)
    np.testing.assert_array_equal(twin.jacobian_at(x), est.jacobian_at(x))
    np.testing.assert_array_equal(loaded.jacobian_at(x), est.jacobian_at(x))
    assert twin.counters == est.counters
    est.reset()
    assert est.counters["updates"] == 0


@pytest.mark.parametrize("est", every_estimator(), ids=lambda e: e.kind)
def test_flooding_with_nan_never_corrupts_an_estimator(est):
    n, m = est.n, est.m
    est.observe(np.zeros(n), np.ones(m), x=np.zeros(n))
    est.observe(0.1 * np.ones(n), 1.1 * np.ones(m), x=0.1 * np.ones(n))
    before = est.jacobian_at(np.zeros(n)).copy()
    bad = [np.nan, np.inf, -np.inf]
    for value in bad * 20:
        for args, field in [
            ((np.full(n, value), np.ones(m), np.zeros(n)), "u"),
            ((np.zeros(n), np.full(m, value), np.zeros(n)), "y"),
            ((np.zeros(n), np.ones(m), np.full(n, value)), "x"),
        ]:
            with pytest.raises(ValueError, match=f"{field}: contains NaN or Inf"):
                est.observe(args[0], args[1], x=args[2])
    np.testing.assert_array_equal(est.jacobian_at(np.zeros(n)), before)
    assert np.isfinite(est.jacobian_at(np.zeros(n))).all()


def test_broyden_skips_tiny_motions_and_carries_them_into_the_next():
    est = Broyden(2, 3, gain=1.0, min_step=1e-3)
    est.observe(np.zeros(3), A_TRUE @ np.zeros(3))
    u1 = np.array([1e-4, 0.0, 0.0])
    assert est.observe(u1, A_TRUE @ u1).status == "skipped"
    u2 = np.array([0.0, 0.2, 0.0])
    est.observe(u2, A_TRUE @ (u1 + u2))
    # The update used the whole motion u1 + u2 against the whole change since the start.
    u = u1 + u2
    np.testing.assert_allclose(est.jacobian, np.outer(A_TRUE @ u, u) / (u @ u))
    assert est.counters["skipped"] == 1 and est.counters["updates"] == 1


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Broyden(0, 3), "m: expected a positive integer"),
        (lambda: Broyden(2, 3, gain=0.0), "gain: expected a number > 0"),
        (lambda: Broyden(2, 3, gain=1.5), "gain: expected 0 < gain <= 1"),
        (lambda: Broyden(2, 3, A0=np.ones((3, 2))), r"A0: expected shape \(2, 3\)"),
        (lambda: GradientDescent(2, 3, rate=-1.0), "rate: expected a number > 0"),
        (lambda: GradientDescent(2, 3, rate=2.0), "rate: expected 0 < rate < 2"),
        (lambda: KalmanBroyden(2, 3), "measurement_noise: declare each feature's noise"),
        (lambda: KalmanBroyden(2, 3, measurement_noise=1.0), "P0: A0 is zero"),
        (
            lambda: KalmanBroyden(2, 3, process_noise=-1.0, **KB),
            "process_noise: expected a number >= 0",
        ),
        (
            lambda: KalmanBroyden(2, 3, measurement_noise=[1.0], P0=1.0),
            r"measurement_noise: expected shape \(2,\)",
        ),
        (
            lambda: KalmanBroyden(2, 3, measurement_noise=0.0, P0=1.0),
            "measurement_noise: variances must be > 0",
        ),
        (
            lambda: KalmanBroyden(2, 3, measurement_noise=1e-4, P0=np.ones((2, 2))),
            r"P0: expected shape \(3, 3\)",
        ),
        (
            lambda: KalmanBroyden(
                2, 3, measurement_noise=1e-4, P0=[[1, 2, 0], [2, 1, 0], [0, 0, 1]]
            ),
            "P0: expected a positive semi-definite",
        ),
        (
            lambda: KalmanBroyden(2, 3, gate_probability=1.5, **KB),
            "gate_probability: expected a probability",
        ),
        (
            lambda: KalmanBroyden(2, 3, inflate_after=-1, **KB),
            "inflate_after: expected an integer >= 0",
        ),
        (
            lambda: KalmanBroyden(2, 3, max_variance=-1.0, **KB),
            "max_variance: expected a number >= 0",
        ),
        (lambda: Distributed(np.ones(3), 2), r"centres: expected shape \(k, k\)"),
        (lambda: Distributed(np.eye(2), 2, solver="newton"), "solver: expected one of"),
        (lambda: Distributed(np.eye(2), 2, sigma=0.0), "sigma: expected a number > 0"),
        (lambda: Parametric(lambda x: np.eye(2), [1.0, 2.0]), "n: required"),
        (lambda: Parametric(ultrasound_regressor(), np.ones(3)), r"pi0: expected shape \(10,\)"),
        (lambda: Parametric("unknown", np.ones(3)), "regressor: expected a spec naming one of"),
        (
            lambda: Parametric(ultrasound_regressor(), np.ones(10), rate=2.0),
            "rate: expected 0 < rate < 2",
        ),
        (
            lambda: Parametric(
                ultrasound_regressor(), np.ones(10), solver="rls", x_scale=[0.0] * 6
            ),
            "x_scale: expected positive ranges",
        ),
        (
            lambda: AffineRegressor(2, [[0]], folded=[[2]]),
            r"folded\[0\]: indices must lie in \[0, 2\)",
        ),
    ],
)
def test_bad_constructor_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda e: e.observe(np.zeros(2), np.zeros(2)), r"u: expected shape \(3,\)"),
        (lambda e: e.observe(np.zeros(3), np.zeros(3)), r"y: expected shape \(2,\)"),
        (
            lambda e: e.observe(np.zeros(3), np.zeros(1), rows=[1, 1]),
            "rows: indices must be distinct",
        ),
        (
            lambda e: e.observe(np.zeros(3), np.zeros(1), rows=[5]),
            r"rows: indices must lie in \[0, 2\)",
        ),
        (lambda e: e.observe(np.zeros(3), np.zeros(1), rows=[0.5]), "rows: expected a non-empty"),
        (lambda e: e.observe(np.zeros(3), np.zeros(2), noise=-1.0), "noise: variances must be > 0"),
        (lambda e: e.observe(np.zeros(3), np.zeros(2), x=np.zeros(2)), r"x: expected shape \(3,\)"),
        (lambda e: e.observe("up", np.zeros(2)), "u: expected a numeric vector"),
        (lambda e: e.jacobian_at([1.0]), r"x: expected shape \(3,\)"),
    ],
)
def test_bad_observations(call, match):
    est = KalmanBroyden(2, 3, **KB)
    with pytest.raises(ValueError, match=match):
        call(est)
    assert est.counters["recorded"] == 0


def test_position_dependent_estimators_need_x():
    with pytest.raises(ValueError, match=r"x: Distributed needs the configuration, shape \(2,\)"):
        Distributed(np.eye(2), 2).observe(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="rows: Distributed learns from whole feature vectors"):
        Distributed(np.eye(2), 2).observe(np.zeros(2), np.zeros(1), x=np.zeros(2), rows=[0])


def test_from_state_rejects_malformed_snapshots(tmp_path):
    good = Broyden(2, 3).state()
    with pytest.raises(ValueError, match="state.type: expected one of"):
        from_state({**good, "type": "magic"})
    bad = {**good, "arrays": {**good["arrays"], "A": {"shape": [2, 2], "data": [0.0] * 4}}}
    with pytest.raises(ValueError, match=r"state.arrays.A: expected shape \(2, 3\)"):
        from_state(bad)
    (tmp_path / "junk").write_bytes(b"\xc1\xc1")
    with pytest.raises(ValueError, match="not an estimator snapshot"):
        load(tmp_path / "junk")


@pytest.mark.parametrize("est", every_estimator(), ids=lambda e: e.kind)
def test_absurd_but_finite_inputs_never_leave_a_non_finite_estimate(est):
    n, m = est.n, est.m
    est.observe(np.zeros(n), np.zeros(m), x=np.zeros(n))
    for k in range(50):
        big = 1e150 * (k + 1)
        est.observe(np.full(n, 1e-150), np.full(m, big * (-1) ** k), x=np.zeros(n))
    assert np.isfinite(est.jacobian_at(np.zeros(n))).all()
    c = est.counters
    assert c["recorded"] + c["updates"] + c["skipped"] + c["rejected"] == 51  # every call counted


def test_gradient_descent_follows_the_scale_of_the_motions_and_never_overshoots():
    """γ_t = rate / max(ū², uᵀu): the same relative step at every scale of u, and a
    motion far larger than the typical one moves Â by at most Broyden's step."""
    for scale in (1e-3, 1.0, 1e3):
        est = GradientDescent(1, 1, rate=0.5)
        est.observe([0.0], [0.0])
        est.observe([scale], [2.0 * scale])  # first motion: ū² = uᵀu, Â = 0 + 0.5·2
        assert est.jacobian[0, 0] == pytest.approx(1.0)
        est.observe([scale], [4.0 * scale])  # δ/u = 2: Â ← 1 + 0.5 (2 − 1)
        assert est.jacobian[0, 0] == pytest.approx(1.5)
        est.observe([0.5 * scale], [5.0 * scale])  # uᵀu = ū²/4: a quarter of that step
        assert est.jacobian[0, 0] == pytest.approx(1.5 + 0.125 * (2.0 - 1.5))
        a = est.jacobian[0, 0]
        est.observe([100.0 * scale], [5.0 * scale + 200.0 * scale])  # γ uᵀu capped at 0.5
        assert est.jacobian[0, 0] == pytest.approx(a + 0.5 * (2.0 - a))


def test_motions_far_below_the_typical_one_are_carried_not_learned_from():
    """min_step=None: after convergence the law's steps shrink; noise over a tiny ‖u‖²
    must not move Â.  Below 5% of the RMS motion a step is skipped, and carried."""
    est = Broyden(1, 1, gain=1.0)
    est.observe([0.0], [0.0])
    est.observe([0.1], [0.2])
    assert est.jacobian[0, 0] == pytest.approx(2.0)
    up = est.observe([0.001], [0.2 + 0.05])  # noise 0.048 over u = 1e-3: Â would be 50
    assert up.status == "skipped" and est.jacobian[0, 0] == pytest.approx(2.0)
    est.observe([0.099], [0.2 + 0.2])  # the carried motion, 0.1 in all, is learned from
    assert est.jacobian[0, 0] == pytest.approx(2.0)


def test_a_gating_filter_needs_no_import_at_its_first_update():
    """scipy.stats (a second to import without a bytecode cache) is imported when the
    filter is built, not by its first update inside a service's loop."""
    import subprocess
    import sys

    script = (
        "import sys, numpy as np\n"
        "from sensorimotor.estimation import KalmanBroyden\n"
        "kf = KalmanBroyden(2, 3, measurement_noise=1e-2, P0=1.0)\n"
        "built = 'scipy.stats' in sys.modules\n"
        "kf.observe(np.zeros(3), [0.0, 0.0])\n"
        "before = set(sys.modules)\n"
        "kf.observe(np.array([0.1, 0.0, 0.0]), [0.1, 0.2])\n"
        "print(built, sorted(set(sys.modules) - before))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True []"


def test_the_lstsq_solver_reaches_the_minimum_of_u_over_its_window():
    """π̂ equals numpy's least-squares solution of U over the window, once every
    direction is excited (a random affine map, noisy, its window full)."""
    rng = np.random.default_rng(4)
    n, m = 3, 2
    reg = AffineRegressor(n, [range(n)] * m)
    pi_true = rng.normal(size=reg.p)
    est = Parametric(reg, np.zeros(reg.p), window=40, min_excitation=1e-6)
    X = rng.uniform(-1, 1, size=(60, n))
    Y = np.array([reg(x) @ pi_true for x in X]) + 0.01 * rng.normal(size=(60, m))
    for x, y in zip(X, Y, strict=True):
        est.observe(np.zeros(n), y, x=x)
    Phi = np.concatenate([reg(x) for x in X[-40:]])
    want = np.linalg.lstsq(Phi, Y[-40:].ravel(), rcond=None)[0]
    np.testing.assert_allclose(est.parameters, want, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize(
    "solver, kwargs, tol",
    [
        ("lstsq", {"min_excitation": 1e-4}, 1e-6),
        # (no random walk: the recursive minimum over all 50; P0's pull is what is left)
        ("rls", {"measurement_noise": 1e-8, "process_noise": 0.0, "x_scale": [0.027]}, 1e-3),
        ("rls", {"measurement_noise": 1e-8, "process_noise": 0.0}, 1e-3),
    ],
    ids=["lstsq", "rls", "rls-no-scale"],
)
def test_a_plain_hooke_model_is_exact_after_fifty_noise_free_samples(solver, kwargs, tol):
    """φ = k (z_s − z) on z ∈ [0.09, 0.098] m: the condition number of [1, z] is near
    6e4; the minimum recovers k and z_s to far better than 1% (descent was 42% off)."""
    k, z_s = 3000.0, 0.1
    reg = AffineRegressor(1, [[0]], features=["phi"])
    est = Parametric(reg, np.array([0.0, -1000.0]), window=50, solver=solver, **kwargs)
    for z in np.linspace(0.09, 0.098, 50):
        est.observe(np.zeros(1), [k * (z_s - z)], x=[z])
    offset, slope = est.parameters
    assert abs(-slope - k) / k < tol and abs(offset / -slope - z_s) < tol * 1e-3


def test_the_rls_covariance_is_the_least_squares_one_and_propagates_to_the_stiffness():
    """With no random walk and a prior far wider than the data, the filter's Cov(π̂) is
    ordinary least squares', σ² (ΦᵀΦ)⁻¹, in the plain (uncentred) parameters; and the
    stiffness k = −π₁ and contact height z_s = −π₀/π₁ get their first-order sd from it."""
    from sensorimotor.maths import propagated_sd

    rng = np.random.default_rng(5)
    k, z_s, sigma = 3000.0, 0.1, 0.05
    reg = AffineRegressor(1, [[0]], features=["phi"])
    est = Parametric(
        reg,
        [0.0, -1000.0],
        solver="rls",
        measurement_noise=sigma**2,
        process_noise=0.0,
        offset_drift=0.0,
    )
    zs = rng.uniform(0.09, 0.098, 80)
    for z in zs:
        est.observe(np.zeros(1), [k * (z_s - z) + sigma * rng.standard_normal()], x=[z])
    Phi = np.stack([np.ones_like(zs), zs], axis=1)
    want = sigma**2 * np.linalg.inv(Phi.T @ Phi)
    np.testing.assert_allclose(est.parameter_covariance(), want, rtol=1e-3)
    assert Parametric(reg, [0.0, -1000.0]).parameter_covariance() is None  # lstsq keeps none

    def physical(p):
        return {"stiffness": -p[1], "contact_height": -p[0] / p[1]}

    pi, C = est.parameters, est.parameter_covariance()
    sd = propagated_sd(physical, pi, C)
    assert sd["stiffness"] == pytest.approx(np.sqrt(C[1, 1]), rel=1e-9)
    g = np.array([-1.0 / pi[1], pi[0] / pi[1] ** 2])  # ∂z_s/∂π
    assert sd["contact_height"] == pytest.approx(np.sqrt(g @ C @ g), rel=1e-6)


@pytest.mark.parametrize("relocate", [0.02, 0.0])
def test_rls_slopes_are_local_and_re_open_where_the_robot_comes_to_rest(relocate):
    """y = 1000 z + 1e4 z² + 50 r: the slope in z is 1000 at z = 0 and 1200 at z = 0.01.
    Probed alone at 0, moved in lockstep to z = 0.01, at rest there: the slopes of both
    coordinates re-open and count as unexcited (the controller would probe them), and
    a probe of z there gives the local slope; without ``relocate`` the old one stays."""

    def y(x):
        return [1000.0 * x[0] + 1e4 * x[0] ** 2 + 50.0 * x[1]]

    reg = AffineRegressor(2, [[0, 1]], features=["phi"])
    est = Parametric(
        reg,
        [0.0, 0.0, 0.0],
        solver="rls",
        measurement_noise=1e-2,
        x_scale=[0.027, 0.8],
        relocate=relocate,
        offset_drift=1.0,  # (the offset at rest follows the curve's misfit at once)
    )
    path = [(0, 0), (1e-3, 0), (0, 0), (0, 0.02), (0, 0)]  # probes alone, back home
    path += [(0.002 * i, 0.004 * i) for i in range(1, 6)]  # in lockstep to z = 0.01
    path += [(0.01, 0.02)] * Parametric.REST_OBSERVATIONS  # at rest there
    x_prev = np.zeros(2)
    for x in map(np.array, path):
        est.observe(x - x_prev, y(x), x=x)
        x_prev = x
    assert est.counters["relocalised"] == (2 if relocate else 0)  # both coordinates
    if relocate:
        np.testing.assert_allclose(est.excitation(), 0.0, atol=1e-15)  # both unknown again
    for x in map(np.array, [(0.0105, 0.02), (0.01, 0.02)]):  # a probe of z, here
        est.observe(x - x_prev, y(x), x=x)
        x_prev = x
    local = 1000.0 + 2e4 * 0.01025  # the probe's secant
    slope = est.parameters[1]
    if relocate:
        assert slope == pytest.approx(local, rel=1e-3)
    else:
        assert abs(slope / local - 1) > 0.05  # (1093: home's, mixed with the approach's)


def test_a_direction_the_window_does_not_excite_keeps_its_value():
    """A coordinate that never moved: its slope stays at the prior, the offset absorbs
    nothing of it, and the coordinates that did move are fitted."""
    reg = AffineRegressor(2, [[0, 1]], features=["y"])
    est = Parametric(reg, np.array([0.0, 1.0, 7.0]), window=30, min_excitation=1e-3)
    for x0 in np.linspace(-0.1, 0.1, 30):
        x = np.array([x0, 0.5])  # x1 never moves
        est.observe(np.zeros(2), [2.0 + 3.0 * x0 + 7.0 * 0.5], x=x)
    offset, a0, a1 = est.parameters
    np.testing.assert_allclose([offset, a0, a1], [2.0, 3.0, 7.0], atol=1e-9)


def test_offsets_unknown_at_construction_are_seeded_by_the_first_sample():
    reg = AffineRegressor(2, [[0], [1]], features=["a", "b"])
    est = Parametric(reg, np.array([0.0, 2.0, 0.0, -1.0]), seed=True)
    est.observe(np.zeros(2), [5.0, 1.0], x=[1.0, 2.0])
    np.testing.assert_allclose(est.predict([1.0, 2.0]), [5.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(est.parameters[[1, 3]], [2.0, -1.0])  # the slopes kept
    with pytest.raises(ValueError, match="solver: expected one of lstsq, gradient"):
        Parametric(reg, np.zeros(4), solver="newton")


def test_a_sample_no_unit_reaches_is_counted_as_such_and_teaches_nothing():
    from sensorimotor.estimation import Distributed

    d = Distributed([[0.0, 0.0], [1.0, 0.0]], 1, sigma=0.1, A0=[[1.0, 1.0]])
    d.observe(np.zeros(2), [0.0], x=[10.0, 10.0])
    up = d.observe(np.array([0.01, 0.0]), [5.0], x=[10.01, 10.0])
    assert up.status == "unreached" and d.counters["unreached"] == 1
    assert d.counters["updates"] == 0
    np.testing.assert_array_equal(d.units, [[[1.0, 1.0]], [[1.0, 1.0]]])


def test_the_neighbourhood_weighs_each_coordinate_by_its_own_length():
    """Metres and radians: with scale (0.1 m, 1 rad) a unit 0.05 m away in x is as near
    as one 0.5 rad away in the angle; unscaled, the angle's unit would be far nearer."""
    from sensorimotor.estimation import Distributed

    d = Distributed([[0.05, 0.0], [0.0, 0.6]], 1, sigma=1.0, scale=[0.1, 1.0])
    assert d.winner([0.0, 0.0]) == 0
    plain = Distributed([[0.05, 0.0], [0.0, 0.6]], 1, sigma=1.0)
    assert plain.winner([0.0, 0.0]) == 0
    assert d.winner([0.0, 0.4]) == 1 and plain.winner([0.06, 0.4]) == 1
    with pytest.raises(ValueError, match="scale: expected 2 lengths > 0"):
        Distributed([[0.0, 0.0]], 1, scale=[1.0, 0.0])


@pytest.mark.parametrize("solver", ["lstsq", "gradient"])
def test_combined_is_the_minimiser_or_gradient_step_of_h_equals_v_plus_w(solver):
    """Hʷ = γ_V/2‖Âu − δ‖² + Σ_j hʲ/2 ‖Âu_j − δ_j‖²: its closed-form minimiser (lstsq, with
    the ridge towards A0) or one curvature-normalised gradient step on it, by hand."""
    from sensorimotor.estimation import Distributed

    rng = np.random.default_rng(3)
    A0 = np.array([[1.0, 0.0], [0.0, 1.0]])
    kw = dict(sigma=0.5, A0=A0, solver=solver, forget=1.0, rate=0.5, instant_weight=2.0)
    d = Distributed([[0.0, 0.0]], 2, combined=True, **kw)
    x = np.zeros(2)
    y = np.zeros(2)
    d.observe(np.zeros(2), y, x=x)
    A_true = np.array([[2.0, -1.0], [0.5, 3.0]])
    M, B, uus = np.zeros((2, 2)), np.zeros((2, 2)), []
    for _ in range(4):
        u = 0.1 * rng.standard_normal(2)
        y_new = y + A_true @ u + 0.01 * rng.standard_normal(2)
        x, delta, y = x + u, y_new - y, y_new
        A_before = d.units[0].copy()
        d.observe(u, y, x=x)
        h = np.exp(-((x - 0.5 * u) ** 2).sum() / (2 * 0.5**2))
        M += h * np.outer(u, u)
        B += h * np.outer(delta, u)
        uus.append(u @ u)
        MH = M + 2.0 * np.outer(u, u)
        BH = B + 2.0 * np.outer(delta, u)
        if solver == "lstsq":
            rho = 0.01 * np.mean(uus)
            want = np.linalg.solve(MH + rho * np.eye(2), (BH + rho * A0).T).T
        else:
            want = A_before - 0.5 / np.trace(MH) * (A_before @ MH - BH)
        np.testing.assert_allclose(d.units[0], want, rtol=1e-10, atol=1e-12)


def test_a_robot_standing_still_teaches_nothing_and_carries_nothing():
    """u = 0: what the features did meanwhile (a beam settling) was not the robot's
    doing; the next secant starts from the newest y, not from before the stillness."""
    for est in (Broyden(1, 1, gain=1.0), Distributed([[0.0]], 1, sigma=1.0, rate=1.0)):
        est.observe([0.0], [0.0], x=[0.0])
        est.observe([0.1], [0.3], x=[0.1])  # Â = 3
        est.observe([0.0], [0.5], x=[0.1])  # settling: +0.2 with no motion
        assert est.counters["skipped"] == 1
        est.observe([0.1], [0.8], x=[0.2])  # δ = 0.3 from the settled 0.5: Â stays 3
        np.testing.assert_allclose(est.jacobian_at([0.2]), [[3.0]], rtol=1e-9)


def test_rls_recovers_a_tilted_flat_probe_from_probes_its_servo_approach_cannot_tell_apart():
    """φ = k (z_s − p_z + a|r_y|): an approach that presses in as it tilts moves p_z and
    |r_y| in lockstep, which leaves k and a unresolved; one probe of each, out and back,
    resolves them, and the recursive solver keeps them once the probes are behind it
    (k to 0.1%, a to 1%, noise-free), while the approach and 300 steps at rest follow."""
    k, z_s, a = 3000.0, 0.1, 0.012
    reg = AffineRegressor(2, [[0]], features=["phi"], folded=[[1]])
    est = Parametric(
        reg,
        [0.0, -1500.0, 0.0],
        solver="rls",
        seed=True,
        x_scale=[0.027, 0.8],
        measurement_noise=1e-6,
    )

    def see(x):
        est.observe(np.zeros(2), np.array([k * (z_s - x[0] + a * abs(x[1]))]), x=np.asarray(x))

    home = np.array([0.097, 0.0])
    dz, dr, pressed = np.array([5e-4, 0]), np.array([0, 0.016]), np.array([-1e-3, -0.05])
    for x in (home, home + dz, home, home + dr, home):  # probes
        see(x)
    for s in np.linspace(0, 1, 8):  # the approach: p_z and r_y in lockstep
        see(home + s * pressed)
    rng = np.random.default_rng(0)
    for _ in range(300):  # at rest, jittering by far less than min_motion
        see(home + pressed + rng.normal(0, 1e-6, 2))
    kk, aa = -est.parameters[1], est.parameters[2] / -est.parameters[1]
    assert abs(kk / k - 1) < 1e-3 and abs(aa / a - 1) < 1e-2


def test_rls_follows_a_doubled_stiffness_after_one_probe():
    """A changed world (k doubles) inflates φ's covariance (an inflation, counted); the
    observation that saw it does not anchor the offset, and one probe out and back gives
    the new k exactly (noise-free)."""
    reg = AffineRegressor(1, [[0]], features=["phi"])
    est = Parametric(
        reg, [0.0, 0.0], solver="rls", seed=True, x_scale=[0.027], measurement_noise=1e-6
    )
    k = 3000.0
    for x in (0.097, 0.0975, 0.097, 0.097):
        est.observe(np.zeros(1), np.array([k * (0.1 - x)]), x=np.array([x]))
    assert abs(-est.parameters[1] / k - 1) < 5e-3  # (P0's pull: 0.15%)
    k = 6000.0
    # mid-change, then settled at the same pose, then the probe
    est.observe(np.zeros(1), np.array([4500.0 * (0.1 - 0.097)]), x=np.array([0.097]))
    for x in (0.097, 0.0975, 0.097):
        est.observe(np.zeros(1), np.array([k * (0.1 - x)]), x=np.array([x]))
    assert est.state()["counters"]["inflations"] >= 1
    assert abs(-est.parameters[1] / k - 1) < 1e-3


def test_an_rls_state_round_trips_and_one_from_before_it_starts_from_p0():
    reg = AffineRegressor(1, [[0]], features=["phi"])
    est = Parametric(reg, [0.0, -1000.0], solver="rls", seed=True, x_scale=[0.027])
    for x in (0.097, 0.0975, 0.097, 0.0972):
        est.observe(np.zeros(1), np.array([3000.0 * (0.1 - x)]), x=np.array([x]))
    back = Parametric.from_state(est.state())
    np.testing.assert_array_equal(back._P, est._P)
    np.testing.assert_array_equal(back.parameters, est.parameters)
    old = est.state()
    for key in ("P", "x_ref", "x_ref_set", "reopen"):
        del old["arrays"][key]
    fresh = Parametric.from_state(old)
    np.testing.assert_array_equal(fresh.parameters, est.parameters)
    np.testing.assert_array_equal(fresh._P, np.diag(fresh._P0))


def test_rls_on_a_plain_callable_inflates_everything_on_a_change():
    """A regressor that says nothing of its structure: a 6σ change inflates every
    parameter and unexcites every coordinate (it raised AttributeError, asking the
    callable for its inputs)."""
    est = Parametric(lambda x: np.array([[1.0, x[0]]]), [0.0, 1.0], n=1, solver="rls")
    for x in (0.0, 1.0, 2.0):
        est.observe(np.zeros(1), np.array([2.0 * x]), x=np.array([x]))
    est.observe(np.zeros(1), np.array([1e4]), x=np.array([3.0]))
    assert est.counters["inflations"] == 1
    assert np.all(est.excitation() == 0.0)
