"""The range-only EKF (rostrack_mpe.estimators.ekf): hand-checked algebra, consistency, restarts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rostrack_mpe import TrackingConfig, tracking_v0
from rostrack_mpe.estimators import ekf as ekf_module
from rostrack_mpe.estimators.ekf import ExtendedKalmanFilter
from rostrack_mpe.policies import PredefinedPath


def _filter(num_envs: int = 1, **overrides) -> ExtendedKalmanFilter:
    cfg = TrackingConfig(estimator="ekf", **overrides)
    est = ExtendedKalmanFilter(cfg, num_envs)
    est.reset_rows(np.arange(num_envs), np.zeros((num_envs, 2)), [np.random.default_rng(0)] * num_envs)
    return est


def _start(est: ExtendedKalmanFilter, mean: np.ndarray, cov: np.ndarray) -> None:
    """Put every row's track at ``mean`` [B, 5] with covariance ``cov`` [B, 5, 5], as after a fix."""
    est.mean[:, 0] = mean
    est.cov[:, 0] = cov
    est.active[:] = True
    est.has_estimate[:] = True


def test_two_steps_match_the_textbook_equations():
    """Predict + update twice, against F, Q, H and K written out as matrices."""
    accel_mps2, range_std_m = 0.002, 2.0
    est = _filter(filter_accel_std_mps2=accel_mps2, filter_range_std_m=range_std_m)
    x = np.array([0.10, -0.05, 0.004, 0.002, 0.01])
    p = np.diag([4e-4, 9e-4, 1e-5, 2e-5, 1e-4])
    p[0, 1] = p[1, 0] = 1e-4
    _start(est, x, p[None])
    a = accel_mps2 * 30.0**2 / 1000.0
    f = np.eye(5)
    f[0, 2] = f[1, 3] = 1.0
    g = np.zeros((5, 2))
    g[0, 0] = g[1, 1] = 0.5
    g[2, 0] = g[3, 1] = 1.0
    q = a * a * g @ g.T
    r = (range_std_m / 1000.0) ** 2
    for observer, z in (((0.0, 0.0), 0.118), ((0.05, 0.02), 0.1)):
        x = f @ x
        p = f @ p @ f.T + q
        distance = math.hypot(x[0] - observer[0], x[1] - observer[1])
        h = np.array([(1 + x[4]) * (x[0] - observer[0]) / distance, (1 + x[4]) * (x[1] - observer[1]) / distance, 0, 0, distance])
        s = h @ p @ h + r
        k = p @ h / s
        x = x + k * (z - (1 + x[4]) * distance)
        p = (np.eye(5) - np.outer(k, h)) @ p
        ranges = np.full((1, 1, 1), z)
        est.update(np.array([0]), np.array([[observer]], dtype=float), ranges)
        np.testing.assert_allclose(est.mean[0, 0], x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(est.cov[0, 0], p, rtol=1e-7, atol=1e-15)
    np.testing.assert_allclose(est.position[0, 0], x[:2])
    np.testing.assert_allclose(est.velocity[0, 0], x[2:4])
    np.testing.assert_allclose(est.covariance()[0, 0], p[:2, :2], rtol=1e-7, atol=1e-15)


def test_several_trackers_are_fused_in_one_step():
    """Two trackers' ranges in one update equal two sequential one-range updates."""
    fused, sequential = _filter(num_trackers=2), _filter()
    mean = np.array([0.2, 0.1, 0.003, -0.001, 0.0])
    cov = np.diag([1e-3, 1e-3, 1e-5, 1e-5, 1e-4])[None]
    _start(fused, mean, cov)
    _start(sequential, mean, cov)
    observers = np.array([[[0.0, 0.0], [0.3, -0.1]]])
    fused.update(np.array([0]), observers, np.array([[[0.22], [0.25]]]))
    sequential.update(np.array([0]), observers[:, :1], np.array([[[0.22]]]))
    ekf_module._range_update(sequential.mean, sequential.cov, 0, 0, 0.3, -0.1, 0.25,
                             sequential.config.filter_range_std_km**2, ekf_module.GATE_SIGMAS**2)  # fmt: skip
    np.testing.assert_allclose(fused.mean, sequential.mean, rtol=1e-12)
    np.testing.assert_allclose(fused.cov, sequential.cov, rtol=1e-10, atol=1e-18)


def test_nees_is_inside_its_95_percent_band_when_the_model_is_true():
    """Targets drawn from the filter's own model (white acceleration, Gaussian ranges, scale error
    0), ranged by three trackers circling 120 degrees apart (well observed, so the linearisation
    holds): the NEES averaged over 400 runs stays inside its chi-square 95% band."""
    runs, steps, trackers, accel_mps2 = 400, 60, 3, 0.002
    est = _filter(runs, num_trackers=trackers, filter_accel_std_mps2=accel_mps2, range_bias=0.0)
    rng = np.random.default_rng(7)
    a = accel_mps2 * 30.0**2 / 1000.0
    p0 = np.diag([0.01**2, 0.01**2, 0.005**2, 0.005**2, 1e-8])
    truth = np.zeros((runs, 5))
    truth[:, :4] = rng.normal(0.0, np.sqrt(np.diag(p0)[:4]), (runs, 4))
    _start(est, truth + rng.multivariate_normal(np.zeros(5), p0, runs), np.broadcast_to(p0, (runs, 5, 5)))
    r = est.config.filter_range_std_km
    half = 1.96 * math.sqrt(8 / runs)  # chi2(4 runs) / runs has mean 4 and std sqrt(8 / runs)
    inside = 0
    for t in range(steps):
        w = rng.normal(0.0, a, (runs, 2))
        truth[:, :2] += truth[:, 2:4] + 0.5 * w
        truth[:, 2:4] += w
        angle = 0.1 * t + 2 * np.pi / trackers * np.arange(trackers)
        observers = truth[:, None, :2] * 0.0 + 0.3 * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        z = np.linalg.norm(truth[:, None, :2] - observers, axis=-1) + rng.normal(0.0, r, (runs, trackers))
        est.update(np.arange(runs), observers, z[..., None])
        error = est.mean[:, 0, :4] - truth[:, :4]
        nees = np.einsum("bi,bij,bj->b", error, np.linalg.inv(est.cov[:, 0, :4, :4]), error).mean()
        inside += 4 - half <= nees <= 4 + half
    assert inside >= 0.85 * steps, f"NEES inside its 95% band on only {inside} of {steps} steps"


def test_first_fix_comes_from_the_ls_and_before_it_the_tracker_position():
    venv = tracking_v0.vector_env(4, estimator="ekf", autoreset=False)
    obs, info = venv.reset(seed=3)
    est = venv.world.estimator
    assert not est.has_estimate.any()
    np.testing.assert_array_equal(est.position[:, 0], venv.world.state.tracker_pos[:, 0])
    for _ in range(3):
        obs, *_ , info = venv.step(np.ones((4, 1, 1)))
    assert est.has_estimate.all()
    assert np.all(info["error_m"] < 100.0)
    assert obs.shape[-1] == venv.config.obs_dim == 7 + 3


@pytest.mark.parametrize("case", [{}, {"target_preset": "medium"}])
def test_tracks_with_the_predefined_path(case):
    """A 100-episode check of what the EKF achieves (docs/performance.md has the full tables)."""
    cfg = TrackingConfig(estimator="ekf", **case)
    venv = tracking_v0.vector_env(100, cfg, autoreset=False)
    policy = PredefinedPath(cfg)
    obs, _ = venv.reset(seed=1_000_000)
    errors = []
    for _ in range(200):
        obs, *_, info = venv.step(policy(obs))
        errors.append(info["error_m"][:, 0])
    steady = np.array(errors[125:])
    assert np.isfinite(steady).all()
    if not case:
        assert np.median(steady) < 2.0
    else:
        assert np.median(steady) < 60.0
