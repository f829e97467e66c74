"""The particle filter (rostrack_mpe.estimators.pf.ParticleFilter, ``estimator="pf"``).

Units are km and steps, as inside the world. The accuracy bounds have margin over measurements:
over ten blocks of 16 seeded episodes the median error after 120 steps was at most 0.54 m on the
static task and 4.8 m on the medium preset.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

from rostrack_mpe import TrackingConfig, tracking_v0
from rostrack_mpe.estimators.pf import MIN_POINTS, ParticleFilter
from rostrack_mpe.policies import PredefinedPath


def fly(venv, steps, seed=0):
    """Reset with ``seed`` and fly the predefined path; returns the last infos."""
    policy = PredefinedPath(venv.config)
    obs, infos = venv.reset(seed=seed)
    for _ in range(steps):
        obs, _, _, _, infos = venv.step(policy(obs))
    return infos


@pytest.mark.parametrize(("preset", "bound_m"), [(None, 1.5), ("medium", 15.0)])
def test_predefined_path_tracks_the_target(preset, bound_m):
    venv = tracking_v0.vector_env(num_envs=16, estimator="pf", autoreset=False, target_preset=preset)
    infos = fly(venv, 120)
    assert infos["has_estimate"].all()
    assert np.median(infos["error_m"]) < bound_m


def run_estimates(venv, actions, seed):
    venv.reset(seed=seed)
    return [venv.step(a)[4]["estimate"].copy() for a in actions]


def test_same_seed_same_estimates_for_any_thread_count():
    config = TrackingConfig(estimator="pf", pf_particles=500, num_trackers=2, num_targets=2, target_preset="hard")
    actions = np.random.default_rng(1).uniform(-1, 1, (30, 8, 2, 1))
    first = run_estimates(tracking_v0.vector_env(8, config), actions, seed=5)
    second = run_estimates(tracking_v0.vector_env(8, config), actions, seed=5)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        single = run_estimates(tracking_v0.vector_env(8, config), actions, seed=5)
    finally:
        numba.set_num_threads(threads)
    for a, b, c in zip(first, second, single):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_kill_and_resume_is_bit_identical():
    config = TrackingConfig(estimator="pf", pf_particles=500, target_preset="medium")
    actions = np.random.default_rng(2).uniform(-1, 1, (20, 8, 1, 1))
    venv = tracking_v0.vector_env(8, config)
    venv.reset(seed=3)
    for a in actions[:10]:
        venv.step(a)
    state = venv.get_state()
    resumed = tracking_v0.vector_env(8, config)
    resumed.set_state(state)
    for a in actions[10:]:
        expected, got = venv.step(a)[4], resumed.step(a)[4]
        np.testing.assert_array_equal(expected["estimate"], got["estimate"])
        np.testing.assert_array_equal(expected["velocity"], got["velocity"])
    for key, value in venv.world.estimator.state_arrays().items():
        np.testing.assert_array_equal(value, resumed.world.estimator.state_arrays()[key], err_msg=key)


def circle_ranges(est, target, steps, radius=0.11, start=0):
    """Feed ``est`` (one env, one target at ``target``) exact ranges from a circle of ``radius``
    round the target; returns the observers."""
    observers = []
    for k in range(start, start + steps):
        angle = 0.3 * k
        observer = target + radius * np.array([[[np.cos(angle), np.sin(angle)]]])
        est.update(np.array([0]), observer, np.linalg.norm(observer - target, axis=-1)[..., None])
        observers.append(observer)
    return observers


def make_estimator(**overrides):
    config = TrackingConfig(estimator="pf", pf_particles=1000, **overrides)
    est = ParticleFilter(config, 1)
    est.reset_rows(np.array([0]), np.zeros((1, 2)), [np.random.default_rng(0)])
    return est


def test_no_estimate_before_four_ranges_and_position_is_tracker_zero():
    est = make_estimator()
    target = np.array([[0.3, -0.2]])
    observers = circle_ranges(est, target, MIN_POINTS - 1)
    assert not est.has_estimate.any()
    np.testing.assert_array_equal(est.position[0, 0], observers[-1][0, 0])
    assert est.num_points()[0, 0] == MIN_POINTS - 1
    circle_ranges(est, target, 40, start=MIN_POINTS - 1)
    assert est.has_estimate.all()
    assert np.linalg.norm(est.position[0, 0] - target[0]) < 0.005


def test_missing_ranges_before_the_first_keep_tracker_zero():
    est = make_estimator()
    for k in range(3):
        observer = np.array([[[0.01 * k, 0.0]]])
        est.update(np.array([0]), observer, np.full((1, 1, 1), -1.0))
        np.testing.assert_array_equal(est.position[0, 0], observer[0, 0])
    assert not est.has_estimate.any() and est.num_points()[0, 0] == 0


def test_an_absurd_range_restarts_the_cloud_and_stays_finite():
    est = make_estimator()
    target = np.array([[0.3, -0.2]])
    observers = circle_ranges(est, target, 40)
    assert est.has_estimate.all() and not est.degenerate.any()
    before = est.position.copy()
    est.update(np.array([0]), observers[-1], np.full((1, 1, 1), 5.0))  # 5 km from a target 110 m away
    assert est.degenerate.all()
    assert est.num_points()[0, 0] == 1
    for key, value in est.state_arrays().items():
        if value.dtype.kind == "f":
            assert np.isfinite(value).all(), key
    np.testing.assert_array_equal(est.position, before)  # held until the new cloud is localised
    assert np.isfinite(est.covariance()).all()
    circle_ranges(est, target, 40, start=41)  # the next range restarts it again, at the true range
    assert not est.degenerate.any()
    assert np.linalg.norm(est.position[0, 0] - target[0]) < 0.005


def test_covariance_shrinks_and_display_samples_surround_the_estimate():
    est = make_estimator()
    target = np.array([[0.3, -0.2]])
    circle_ranges(est, target, 5)
    early = est.spread_km()[0, 0]
    circle_ranges(est, target, 60, start=5)
    cov = est.covariance()[0, 0]
    assert np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() >= 0.0
    assert est.spread_km()[0, 0] < 0.2 * early
    samples = est.display_samples(0, 100)
    assert samples.shape == (1, 100, 2)
    assert np.linalg.norm(samples[0] - est.position[0, 0], axis=-1).max() < 0.05


_CACHE_PROBE = """
import hashlib, numpy as np
from rostrack_mpe import tracking_v0
from rostrack_mpe.policies import PredefinedPath
venv = tracking_v0.vector_env(num_envs=8, estimator="pf", pf_particles=500, autoreset=False, target_preset="medium")
policy, digest = PredefinedPath(venv.config), hashlib.sha256()
obs, _ = venv.reset(seed=3)
for _ in range(40):
    obs, _, _, _, infos = venv.step(policy(obs))
    digest.update(venv.world.estimator.particles.tobytes())
print(digest.hexdigest())
"""


@pytest.mark.slow
def test_compiled_and_cached_kernels_give_the_same_bits(tmp_path):
    """The first process compiles the filter into an empty numba cache, the second loads it: both
    must fly the same particles (a fastmath flag once made them differ, so results depended on
    whether the cache was warm)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    runs = [subprocess.run([sys.executable, "-c", _CACHE_PROBE], env=env, capture_output=True, text=True, check=True) for _ in range(2)]
    assert any((tmp_path / "numba-cache").rglob("*.nbi")), "the first run wrote no cache"
    assert runs[0].stdout == runs[1].stdout
