"""The batched least-squares estimator (rostrack_mpe.estimators.ls.BatchedLeastSquares, paper III-E).

Units are km throughout, as inside the world.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rostrack_mpe import tracking_v0
from rostrack_mpe.estimators.ls import MIN_POINTS, PLAUSIBLE_MARGIN_KM, PLAUSIBLE_RANGE_FACTOR, BatchedLeastSquares

ALL = slice(None)


def planar(observer, targets):
    """Exact planar ranges [R, M] from observers [R, 2] to targets [R, M, 2]."""
    return np.linalg.norm(targets - observer[:, None, :], axis=-1)


def geometry(name, k, rng):
    """K observer positions [K, 2] km of a named shape."""
    t = np.arange(k)
    if name == "circle":
        a = 2 * math.pi * t / k
        return np.stack((0.3 + 0.11 * np.cos(a), -0.2 + 0.11 * np.sin(a)), axis=1)
    if name == "arc":  # a quarter circle of 300 m
        a = 0.5 * math.pi * t / max(k - 1, 1)
        return np.stack((0.3 * np.cos(a), 0.3 * np.sin(a)), axis=1)
    if name == "spiral":
        a = 0.4 * t
        return np.stack(((0.05 + 0.01 * t) * np.cos(a), (0.05 + 0.01 * t) * np.sin(a)), axis=1) + 1.5
    if name == "scatter":
        return rng.uniform(-1.0, 1.0, (k, 2))
    if name == "polygon":  # the path the env's tracker flies at a = 1, far from the origin
        psi = 0.3 * t
        steps = 0.03 * np.stack((np.cos(psi), np.sin(psi)), axis=1)
        return np.cumsum(steps, axis=0) + np.array([-3.0, 2.0])
    raise ValueError(name)


def lstsq_estimate(points):
    """The direct unconstrained LS: rows [2x, 2y, -1] . [qx, qy, |q|^2] = x^2 + y^2 - z^2."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    a = np.stack((2 * x, 2 * y, -np.ones_like(x)), axis=1)
    b = x * x + y * y - z * z
    theta = np.linalg.lstsq(a, b, rcond=None)[0]
    return theta[:2]


# --------------------------------------------------------------------------- exact recovery
@pytest.mark.parametrize("shape", ["circle", "arc", "spiral", "scatter", "polygon"])
@pytest.mark.parametrize("window", [4, 7, 30, None])
def test_noiseless_ranges_recover_the_targets_exactly(shape, window):
    rng = np.random.default_rng(0)
    num_envs, num_targets, k = 3, 3, 60
    est = BatchedLeastSquares(num_envs, num_targets, window, 1e-9)
    paths = np.stack([geometry(shape, k, rng) + 0.2 * row for row in range(num_envs)])  # [B, K, 2]
    targets = paths[:, :1, :] + rng.uniform(-0.8, 0.8, (num_envs, num_targets, 2))
    est.reset_rows(np.arange(num_envs), paths[:, 0, :])
    # 1e-9 km (1 um) everywhere except 4 points on 4.5 degrees of a 300 m arc: that window's
    # isotropy is 2e-4 and the running moments lose more digits (measured 7e-9 km, where lstsq on
    # the same rows gets 1.5e-12).
    tolerance = 1e-8 if (shape, window) == ("arc", 4) else 1e-9
    for i in range(k):
        observer = paths[:, i, :]
        est.add(ALL, observer, planar(observer, targets), np.ones((num_envs, num_targets), dtype=bool))
        est.solve(ALL, observer)
        if i + 1 >= MIN_POINTS:
            assert est.has_estimate.all() and not est.degenerate.any()
            np.testing.assert_allclose(est.estimate, targets, rtol=0, atol=tolerance)
        else:
            assert not est.has_estimate.any()
    expected_points = k if window is None else min(k, window)
    assert np.all(est.num_points() == expected_points)


# --------------------------------------------------------------------------- sliding window
def isotropy(points):
    """4 det / trace^2 of the observer covariance: 1 for an even spread, 0 for collinear."""
    x = points[:, :2] - points[:, :2].mean(axis=0)
    c = x.T @ x / len(x)
    return 4.0 * np.linalg.det(c) / np.trace(c) ** 2


@pytest.mark.parametrize("window", [4, 30, 300, None])
def test_sliding_window_matches_direct_lstsq(window):
    """Long noisy sequences with missing entries: the O(1) window equals lstsq on the same rows.

    The walk turns by U(-0.3, 0.3) rad per 30 m step, so short windows are sometimes nearly
    straight. Agreement is 1e-9 relative to |q| for well-spread windows; both methods are then
    exact to rounding (measured: < 1e-12). For a window whose isotropy is below 1e-3 the rounding
    is amplified by the conditioning, so the tolerance grows as 1e-3 / isotropy (measured with
    W = 4: 1.3e-9 relative at isotropy 7.5e-5). Where the estimator refuses the solution (too
    collinear, or farther from the newest observer than twice its range plus 100 m) it must keep
    the previous estimate, and the reference below applies the same rule.
    """
    rng = np.random.default_rng(window or 7)
    num_envs, num_targets = 4, 3
    steps = 3 * (window or 100) + 57
    est = BatchedLeastSquares(num_envs, num_targets, window, 1e-9)
    start = rng.uniform(-5.0, 5.0, (num_envs, 2))
    targets = start[:, None, :] + rng.uniform(-0.6, 0.6, (num_envs, num_targets, 2))
    est.reset_rows(np.arange(num_envs), start)
    history = [[[] for _ in range(num_targets)] for _ in range(num_envs)]  # valid (x, y, z) rows
    expected = np.repeat(start[:, None, :], num_targets, axis=1)
    solved = np.zeros((num_envs, num_targets), dtype=bool)
    heading = rng.uniform(0, 2 * math.pi, num_envs)
    position = start.copy()
    compared = refused = 0
    for step in range(steps):
        heading += rng.uniform(-0.3, 0.3, num_envs)
        position = position + 0.03 * np.stack((np.cos(heading), np.sin(heading)), axis=1)
        ranges = planar(position, targets) + 0.001 * rng.standard_normal((num_envs, num_targets))
        valid = rng.random((num_envs, num_targets)) > 0.25
        ranges = np.where(valid, ranges, -1.0)  # missing entries carry the env's -1
        # Some steps feed every env (a slice), others a random subset (an index array).
        if step % 3 == 0:
            sel = np.sort(rng.choice(num_envs, size=rng.integers(1, num_envs + 1), replace=False))
        else:
            sel = np.arange(num_envs)
        s = ALL if len(sel) == num_envs and step % 2 else sel
        est.add(s, position[sel], ranges[sel], valid[sel])
        est.solve(s, position[sel])
        for b in sel:
            for m in range(num_targets):
                if valid[b, m]:
                    history[b][m].append((*position[b], ranges[b, m]))
                rows = np.array(history[b][m][-window:] if window else history[b][m])
                if len(rows) < MIN_POINTS:
                    expected[b, m] = position[b]  # the fallback
                    continue
                q = lstsq_estimate(rows)
                iso = isotropy(rows)
                last = rows[-1]
                plausible = np.linalg.norm(q - last[:2]) <= PLAUSIBLE_RANGE_FACTOR * last[2] + PLAUSIBLE_MARGIN_KM
                if iso >= 1e-9 and plausible:
                    expected[b, m], solved[b, m] = q, True
                    tol = 1e-9 * max(1.0, np.abs(q).max()) * max(1.0, 1e-3 / iso)
                    np.testing.assert_allclose(est.estimate[b, m], q, rtol=0, atol=tol)
                    assert not est.degenerate[b, m]
                    compared += 1
                else:
                    if not solved[b, m]:
                        expected[b, m] = position[b]
                    np.testing.assert_array_equal(est.estimate[b, m], expected[b, m])
                    assert est.degenerate[b, m]
                    refused += 1
        for b in range(num_envs):
            for m in range(num_targets):
                n_rows = len(history[b][m])
                assert est.num_points()[b, m] == (n_rows if window is None else min(n_rows, window))
        assert np.array_equal(est.has_estimate, solved)
    assert compared > steps  # most solves were compared against lstsq


# --------------------------------------------------------------------------- Cramer-Rao
@pytest.mark.parametrize(
    "radius_m, depth_m, k",
    [(100.0, 15.0, 30), (300.0, 200.0, 30), (150.0, 15.0, 12), (283.0, 200.0, 60), (120.0, 100.0, 20)],
)
def test_error_on_a_centred_circle_meets_the_cramer_rao_bound(radius_m, depth_m, k):
    """RMS error of the LS on K equally spaced ranges of a circle centred on the target.

    Noise model as in the env: Gaussian noise of sigma = 1 m on the slant range
    s = sqrt(R^2 + h^2) (no bias), projected to the planar range z = sqrt(|s^2 - h^2|) with the
    known depth h. The planar noise is then sigma * s / R, and the Fisher information of the K
    equally spaced bearings is K / 2 (s^2 / R^2 sigma^2)^-1 times the identity, so the bound on
    E||q_hat - q||^2 is 4 sigma^2 (1 + h^2 / R^2) / K. "Error" here is the root of the Monte
    Carlo mean of ||q_hat - q||^2 over trials (the RMS of the 2-D error norm), compared with
    2 sigma / sqrt(K) * sqrt(1 + h^2 / R^2) within 15 %. The unconstrained LS is efficient for this
    symmetric geometry, so the two agree to a few per cent.
    """
    trials = 4000
    sigma, radius, depth = 0.001, radius_m / 1000.0, depth_m / 1000.0
    rng = np.random.default_rng(12345)
    target = np.array([0.4, -0.3])
    est = BatchedLeastSquares(trials, 1, k, 1e-9)
    angles = 2 * math.pi * np.arange(k) / k + rng.uniform(0, 2 * math.pi, (trials, 1))  # [T, K]
    est.reset_rows(np.arange(trials), np.tile(target, (trials, 1)))
    slant_true = math.sqrt(radius**2 + depth**2)
    for i in range(k):
        observer = target + radius * np.stack((np.cos(angles[:, i]), np.sin(angles[:, i])), axis=1)
        slant = slant_true + sigma * rng.standard_normal((trials, 1))
        z = np.sqrt(np.abs(slant * slant - depth * depth))
        est.add(ALL, observer, z, np.ones((trials, 1), dtype=bool))
    est.solve(ALL, np.zeros((trials, 2)))
    assert est.has_estimate.all()
    rms = math.sqrt(np.mean(np.sum((est.estimate[:, 0] - target) ** 2, axis=1)))
    bound = 2 * sigma / math.sqrt(k) * math.sqrt(1 + depth**2 / radius**2)
    print(f"R={radius_m} m h={depth_m} m K={k}: RMS {1000 * rms:.3f} m, CRB {1000 * bound:.3f} m")
    assert rms == pytest.approx(bound, rel=0.15)


# --------------------------------------------------------------------------- degenerate cases
def test_collinear_observers_are_flagged_and_keep_the_previous_estimate():
    num_targets, window = 2, 10
    est = BatchedLeastSquares(2, num_targets, window, 1e-9)
    targets = np.array([[[0.3, 0.4], [-0.2, 0.5]], [[0.1, -0.6], [0.7, 0.2]]])
    est.reset_rows(np.arange(2), np.zeros((2, 2)))
    valid = np.ones((2, num_targets), dtype=bool)
    # Row 0 first sees a circle (gets an estimate); row 1 only ever sees a line.
    for i in range(8):
        a = 2 * math.pi * i / 8
        observers = np.array([[0.1 * math.cos(a), 0.1 * math.sin(a)], [0.03 * i, 0.0]])
        est.add(ALL, observers, planar(observers, targets), valid)
        est.solve(ALL, observers)
    assert est.has_estimate[0].all() and not est.degenerate[0].any()
    np.testing.assert_allclose(est.estimate[0], targets[0], atol=1e-9)
    assert not est.has_estimate[1].any() and est.degenerate[1].all()
    # Now both fly a straight line (along a diagonal: not axis-aligned) until the window is all line.
    noise = np.random.default_rng(0)
    for i in range(3 * window):
        before = est.estimate[0].copy()
        observers = np.array([[0.5 + 0.021 * i, 0.5 + 0.021 * i], [0.03 * (i + 8), 0.0]])
        ranges = planar(observers, targets) + 0.001 * noise.standard_normal((2, num_targets))
        est.add(ALL, observers, ranges, valid)
        est.solve(ALL, observers)
        assert np.isfinite(est.estimate).all()
        if i >= window - 1:  # the window now holds line points only
            assert est.degenerate.all()
            np.testing.assert_array_equal(est.estimate[0], before)  # the previous estimate is kept
            np.testing.assert_array_equal(est.estimate[1], np.repeat(observers[1:2], num_targets, axis=0))  # fallback
    assert est.has_estimate[0].all() and not est.has_estimate[1].any()


def test_exactly_repeated_observer_is_degenerate_without_nan():
    est = BatchedLeastSquares(1, 1, None, 1e-9)
    est.reset_rows(np.array([0]), np.zeros((1, 2)))
    observer = np.array([[0.2, 0.1]])
    for _ in range(10):
        with np.errstate(all="raise"):
            est.add(ALL, observer, np.array([[0.3]]), np.ones((1, 1), dtype=bool))
            est.solve(ALL, observer)
    assert est.degenerate.all() and not est.has_estimate.any()
    assert np.isfinite(est.estimate).all()
    np.testing.assert_array_equal(est.estimate[0, 0], observer[0])


def test_fewer_than_four_points_give_no_estimate():
    est = BatchedLeastSquares(3, 2, 30, 1e-9)
    est.reset_rows(np.arange(3), np.zeros((3, 2)))
    targets = np.array([[[0.3, 0.4], [0.5, -0.1]]] * 3)
    rng = np.random.default_rng(1)
    # Row 2 sees target 1 only at every other step: it gets its 4th point later.
    for i in range(7):
        observers = rng.uniform(-0.5, 0.5, (3, 2))
        valid = np.ones((3, 2), dtype=bool)
        valid[2, 1] = i % 2 == 0
        fallback = observers + 0.01
        est.add(ALL, observers, planar(observers, targets), valid)
        est.solve(ALL, fallback)
        points = est.num_points()
        few = points < MIN_POINTS
        assert not est.has_estimate[few].any() and not est.degenerate[few].any()
        np.testing.assert_array_equal(est.estimate[few], np.broadcast_to(fallback[:, None, :], (3, 2, 2))[few])
        np.testing.assert_allclose(est.estimate[~few], targets[~few], atol=1e-9)
    assert est.num_points().tolist() == [[7, 7], [7, 7], [7, 4]]


def test_reset_rows_forgets_only_those_rows():
    est = BatchedLeastSquares(2, 1, 5, 1e-9)
    est.reset_rows(np.arange(2), np.zeros((2, 2)))
    target = np.array([[[0.2, 0.3]], [[0.2, 0.3]]])
    for i in range(6):
        a = 2 * math.pi * i / 6
        obs = np.array([[0.1 * math.cos(a), 0.1 * math.sin(a)]] * 2)
        est.add(ALL, obs, planar(obs, target), np.ones((2, 1), dtype=bool))
        est.solve(ALL, obs)
    est.reset_rows(np.array([1]), np.array([[5.0, 5.0]]))
    assert est.has_estimate.tolist() == [[True], [False]]
    assert est.num_points().tolist() == [[5], [0]]
    np.testing.assert_array_equal(est.estimate[1, 0], [5.0, 5.0])
    np.testing.assert_allclose(est.estimate[0, 0], target[0, 0], atol=1e-9)


# --------------------------------------------------------------------------- through the env
def test_straight_run_through_the_env_is_flagged_and_finite():
    venv = tracking_v0.vector_env(num_envs=50, autoreset=False, range_dropout=0.1)
    obs, info = venv.reset(seed=0)
    for step in range(1, 201):
        obs, reward, terminated, truncated, info = venv.step(np.zeros((50, 1, 1)))
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        for key in ("estimate", "error_m", "range_km"):
            assert np.isfinite(info[key]).all()
        assert not info["has_estimate"].any()
        enough = info["num_points"] >= MIN_POINTS
        assert np.array_equal(info["degenerate"], enough)
        if step >= 10:
            assert enough.all()
    assert truncated.all() and not terminated.any()
