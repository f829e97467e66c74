"""Target motion presets (TrackingConfig.target_preset): speeds, turn intervals, turn shape."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rostrack_mpe import TrackingConfig, tracking_v0
from rostrack_mpe.config import TARGET_PRESETS
from rostrack_mpe.core import TURN_STEPS


def _target_track(preset: str, steps: int, num_envs: int = 64, **overrides) -> tuple[np.ndarray, TrackingConfig]:
    venv = tracking_v0.vector_env(num_envs, autoreset=False, target_preset=preset, num_targets=2, **overrides)
    venv.reset(seed=11)
    track = [venv.world.state.target_pos.copy()]
    for _ in range(steps):
        venv.step(np.zeros((num_envs, 1, 1)))
        track.append(venv.world.state.target_pos.copy())
    return np.array(track), venv.config  # [T + 1, B, M, 2]


@pytest.mark.parametrize("preset", TARGET_PRESETS)
def test_speeds_and_turn_intervals_follow_the_preset(preset):
    low, high, first, last = TARGET_PRESETS[preset]
    track, cfg = _target_track(preset, 400)
    step = np.diff(track, axis=0)  # [T, B, M, 2] km per step
    speed_mps = np.linalg.norm(step, axis=-1) * 1000.0 / cfg.dt_s
    # Constant speed per target and episode, inside U(low, high) x vehicle speed.
    np.testing.assert_allclose(speed_mps, np.broadcast_to(speed_mps[:1], speed_mps.shape), rtol=1e-9)
    assert speed_mps.min() >= low * cfg.speed_mps - 1e-9 and speed_mps.max() <= high * cfg.speed_mps + 1e-9
    assert np.ptp(speed_mps[0]) > 0.3 * (high - low) * cfg.speed_mps  # the speeds are spread, not one value
    heading = np.arctan2(step[..., 1], step[..., 0])
    turn = np.remainder(np.diff(heading, axis=0) + math.pi, 2 * math.pi) - math.pi  # [T - 1, B, M]
    turning = np.abs(turn) > 1e-9
    # Each heading change is a run of TURN_STEPS equal turns; runs start first..last steps apart.
    starts = []
    for b in range(turning.shape[1]):
        for m in range(turning.shape[2]):
            run_starts = np.flatnonzero(turning[:, b, m] & ~np.concatenate(([False], turning[:-1, b, m])))
            for s in run_starts:
                rates = turn[s : s + TURN_STEPS, b, m]
                assert np.allclose(rates, rates[0], atol=1e-9), rates
                assert not turning[s + TURN_STEPS : s + TURN_STEPS + 1, b, m].any()
            starts.append(np.diff(run_starts))
    gaps = np.concatenate(starts)
    assert gaps.size > 20
    # A gap can exceed `last` only when a drawn heading equalled the current one (never, in practice).
    assert gaps.min() >= first and gaps.max() <= last


def test_a_preset_is_deterministic_per_seed_and_differs_between_seeds():
    a, _ = _target_track("hard", 60, num_envs=4)
    b, _ = _target_track("hard", 60, num_envs=4)
    np.testing.assert_array_equal(a, b)
    venv = tracking_v0.vector_env(4, autoreset=False, target_preset="hard", num_targets=2)
    venv.reset(seed=12)
    assert not np.array_equal(venv.world.state.target_pos, a[0])


def test_a_preset_leaves_the_static_default_untouched():
    assert TrackingConfig().target_preset is None
    assert TrackingConfig().target_speed_range_mps == (0.0, 0.0)
    assert TrackingConfig(target_preset="medium", speed_mps=2.0).target_speed_range_mps == (0.4, 1.0)


@pytest.mark.parametrize(
    "overrides",
    [{"target_motion": "constant_velocity"}, {"max_target_speed_mps": 0.3}, {"target_motion": "levy", "max_target_speed_mps": 0.1}],
)
def test_a_preset_with_another_motion_is_one_clear_error(overrides):
    with pytest.raises(ValueError, match=r"^TrackingConfig\.target_preset='medium' is invalid; allowed: None when target_motion"):
        TrackingConfig(target_preset="medium", **overrides)
