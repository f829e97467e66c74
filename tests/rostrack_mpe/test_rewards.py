"""Every reward branch against hand-computed values: the paper's terms, its terminal penalties
(far, near, tracker collision), the public code's form and the log-error form, for one and several
targets. Each case is small enough to check with pencil and paper."""

import math

import numpy as np
import pytest

from rostrack_mpe import _kernels, scenario
from rostrack_mpe.scenario import FAR_PENALTY, NEAR_PENALTY, TRACKER_COLLISION_PENALTY

LAM, D_TH, E_TH, D_MAX, D_MIN, COLLISION = 0.01, 0.3, 0.0003, 1.5, 0.02, 0.08


ONE_ROW = np.zeros(1, dtype=np.int64)  # the kernels' rows to compute: env 0 of a batch of one


def _arrays(trackers, estimates, errors_m):
    tracker_pos = np.array([trackers], dtype=np.float64)
    estimate = np.array([estimates], dtype=np.float64)
    error_km = np.array([errors_m], dtype=np.float64) / 1000.0
    has_estimate = np.ones(estimate.shape[:2], dtype=np.bool_)
    return tracker_pos, estimate, has_estimate, error_km


def _paper(trackers, estimates, errors_m):
    reward, terminated = np.empty(1), np.empty(1, dtype=np.bool_)
    _kernels.paper_reward(
        ONE_ROW, *_arrays(trackers, estimates, errors_m), LAM, D_TH, E_TH, D_MAX, D_MIN, COLLISION,
        FAR_PENALTY, NEAR_PENALTY, TRACKER_COLLISION_PENALTY, reward, terminated,
    )  # fmt: skip
    return float(reward[0]), bool(terminated[0])


def _log_error(trackers, estimates, errors_m, floor_m=0.1):
    reward, terminated = np.empty(1), np.empty(1, dtype=np.bool_)
    _kernels.log_error_reward(
        ONE_ROW, *_arrays(trackers, estimates, errors_m), floor_m / 1000.0, D_MAX, D_MIN, COLLISION,
        FAR_PENALTY, NEAR_PENALTY, TRACKER_COLLISION_PENALTY, reward, terminated,
    )  # fmt: skip
    return float(reward[0]), bool(terminated[0])


def test_paper_reward_terms_one_target():
    # error 2 m > e_th: lambda (0.5 - 0.002); nearest tracker 0.5 km > d_th: lambda (0.5 - 0.5) = 0
    assert _paper([[0.0, 0.0]], [[0.5, 0.0]], [2.0]) == pytest.approx((LAM * (0.5 - 0.002), False), abs=1e-12)
    # error 0.1 m <= e_th: +1; nearest 0.2 km <= d_th: +1
    assert _paper([[0.0, 0.0]], [[0.2, 0.0]], [0.1]) == pytest.approx((2.0, False))


def test_paper_reward_terminal_penalties():
    far = _paper([[0.0, 0.0]], [[1.6, 0.0]], [0.1])  # 1 + lambda (0.5 - 1.6) - 100
    assert far == pytest.approx((1.0 + LAM * (0.5 - 1.6) - FAR_PENALTY, True))
    near = _paper([[0.0, 0.0]], [[0.01, 0.0]], [0.1])  # 1 + 1 - 1
    assert near == pytest.approx((2.0 - NEAR_PENALTY, True))
    assert NEAR_PENALTY == 1.0 and FAR_PENALTY == 100.0 and TRACKER_COLLISION_PENALTY == 10.0


def test_paper_reward_collision_of_two_trackers_and_two_targets():
    trackers = [[0.0, 0.0], [0.05, 0.0]]  # 50 m apart < 80 m
    estimates = [[0.2, 0.0], [0.0, 0.25]]
    # target 0: error 0.1 m -> 1, nearest tracker 0.15 km -> 1; target 1: error 5 m -> lambda
    # (0.5 - 0.005), nearest tracker 0.25 km -> 1; collision -10
    expected = 1.0 + 1.0 + LAM * (0.5 - 0.005) + 1.0 - TRACKER_COLLISION_PENALTY
    assert _paper(trackers, estimates, [0.1, 5.0]) == pytest.approx((expected, True))
    apart = [[0.0, 0.0], [0.1, 0.0]]  # 100 m apart: no collision; nearest to target 0: 0.1 km
    assert _paper(apart, estimates, [0.1, 5.0]) == pytest.approx((expected + TRACKER_COLLISION_PENALTY, False))


def test_log_error_reward_one_and_two_targets():
    # log(d_max / e) = log(1500 m / 2 m) = log 750
    assert _log_error([[0.0, 0.0]], [[0.5, 0.0]], [2.0]) == pytest.approx((math.log(750.0), False))
    # below the floor the error counts as the floor: log(1500 / 0.1); beyond d_max it earns 0, never less
    assert _log_error([[0.0, 0.0]], [[0.5, 0.0]], [0.05]) == pytest.approx((math.log(15000.0), False))
    assert _log_error([[0.0, 0.0]], [[0.5, 0.0]], [4000.0]) == pytest.approx((0.0, False))
    # two targets: the mean of log 750 and log 37.5; no distance term however close the tracker is
    two = _log_error([[0.0, 0.0]], [[0.03, 0.0], [0.0, 0.5]], [2.0, 40.0])
    assert two == pytest.approx(((math.log(750.0) + math.log(37.5)) / 2.0, False))


def test_log_error_reward_keeps_the_terminal_penalties():
    assert _log_error([[0.0, 0.0]], [[1.6, 0.0]], [2.0]) == pytest.approx((math.log(750.0) - FAR_PENALTY, True))
    assert _log_error([[0.0, 0.0]], [[0.01, 0.0]], [2.0]) == pytest.approx((math.log(750.0) - NEAR_PENALTY, True))
    collided = _log_error([[0.0, 0.0], [0.05, 0.0]], [[0.5, 0.0]], [2.0])
    assert collided == pytest.approx((math.log(750.0) - TRACKER_COLLISION_PENALTY, True))


def test_reference_reward_constants_and_terms():
    tracker_pos = np.array([[[0.0, 0.0]]])
    target_pos = np.array([[[0.5, 0.0]]])
    origin = np.zeros((1, 1, 2))
    error_km = np.array([[0.002]])
    reward, terminated = np.empty(1), np.empty(1, dtype=np.bool_)
    _kernels.reference_reward(
        ONE_ROW, tracker_pos, target_pos, origin, error_km, LAM, D_TH, E_TH, scenario.REFERENCE_ERROR_OFFSET_KM,
        scenario.REFERENCE_DISTANCE_OFFSET_KM, 0.0, D_MAX, D_MIN, COLLISION, FAR_PENALTY,
        scenario.REFERENCE_OUT_OF_RANGE_PENALTY, NEAR_PENALTY, TRACKER_COLLISION_PENALTY, reward, terminated,
    )  # fmt: skip
    # lambda (0.004 - 0.002) + lambda (0.7 - 0.5), one tracker
    assert scenario.REFERENCE_ERROR_OFFSET_KM == 0.004 and scenario.REFERENCE_DISTANCE_OFFSET_KM == 0.7
    assert float(reward[0]) == pytest.approx(LAM * 0.002 + LAM * 0.2)
    assert not terminated[0]


def test_log_error_env_reward_matches_the_info_errors():
    from rostrack_mpe import tracking_v0

    env = tracking_v0.vector_env(num_envs=4, autoreset=False, reward_form="log_error", target_preset="medium", estimator="ekf")
    env.reset(seed=5)
    for _ in range(20):
        _, reward, terminated, _, info = env.step(np.full((4, 1, 1), 0.4))
        live = ~terminated[:, 0]
        expected = np.log(1500.0 / np.clip(info["error_m"][:, 0], 0.1, 1500.0))
        np.testing.assert_allclose(reward[live, 0], expected[live], rtol=1e-5)


def test_terminal_tests_without_ending_the_episode():
    """terminal_ends_episode=False: two trackers flown on top of each other pay the collision penalty
    on every step, the same reward as with the default, and the episode does not end."""
    from rostrack_mpe import tracking_v0

    rewards = {}
    for ends in (True, False):
        env = tracking_v0.vector_env(
            num_envs=1, autoreset=False, num_trackers=2, reward_form="log_error", terminal_ends_episode=ends
        )
        env.reset(seed=3)
        state = env.world.state
        state.tracker_pos[:, 1] = state.tracker_pos[:, 0]
        state.heading[:, 1] = state.heading[:, 0]
        _, reward, terminated, _, _ = env.step(np.zeros((1, 2, 1)))
        assert bool(terminated[0, 0]) is ends
        rewards[ends] = float(reward[0, 0])
        if not ends:
            _, again, terminated, _, _ = env.step(np.zeros((1, 2, 1)))
            assert not terminated[0, 0] and float(again[0, 0]) < 0.0  # log(1500 m / 0.1 m) < 10, the penalty
    assert rewards[False] == rewards[True] < 0.0
