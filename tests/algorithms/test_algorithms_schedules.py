"""Batch-size and noise schedules (algorithms.schedules)."""

import pytest

from algorithms import BatchSizeSchedule, ExponentialDecay, SACConfig


@pytest.mark.parametrize(
    ("episodes", "expected"),
    [(0, 32), (199_999, 32), (200_000, 64), (399_999, 64), (400_000, 128), (1_000_000, 1024), (1_200_000, 2048), (4_000_000, 2048), (10**12, 2048)],
)
def test_paper_batch_schedule(episodes, expected):
    """32, doubling every 200,000 episodes up to 2048 (paper Table I footnote)."""
    assert BatchSizeSchedule()(episodes) == expected
    assert SACConfig().batch_size(episodes) == expected


def test_other_growth_rules():
    linear = BatchSizeSchedule(initial=32, growth="add", factor=32, every_episodes=100, maximum=128)
    assert [linear(e) for e in (0, 99, 100, 250, 300, 10_000)] == [32, 32, 64, 96, 128, 128]
    assert BatchSizeSchedule.constant(256)(10**9) == 256
    triple = BatchSizeSchedule(initial=10, factor=3.0, every_episodes=1, maximum=1000)
    assert [triple(e) for e in range(6)] == [10, 30, 90, 270, 810, 1000]
    assert BatchSizeSchedule(initial=8, factor=1.0, every_episodes=1, maximum=64)(10**9) == 8


def test_batch_size_config_accepts_int_dict_or_schedule():
    assert SACConfig(batch_size=64).batch_size == BatchSizeSchedule.constant(64)
    as_dict = BatchSizeSchedule(initial=16, every_episodes=50, maximum=64).to_dict()
    assert SACConfig(batch_size=as_dict).batch_size(100) == 64


@pytest.mark.parametrize(
    "kwargs",
    [{"growth": "exponential"}, {"initial": 0}, {"maximum": 16}, {"every_episodes": 0}, {"factor": 0.5}],
)
def test_invalid_batch_schedules(kwargs):
    with pytest.raises(ValueError, match="batch_size"):
        BatchSizeSchedule(**kwargs)


@pytest.mark.parametrize(
    ("value", "message"),
    [({"initial": 32, "bogus": 1}, r"unknown field\(s\) \['bogus'\]; allowed: \['initial'"), ({"factor": "2"}, "batch_size.factor must be a finite number")],
)
def test_invalid_batch_schedule_dicts_name_the_field(value, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(batch_size=value)


def test_exploration_noise_decay():
    """0.5 decaying by 0.9999 per episode (Table I); the public code decays once per 8 episodes."""
    paper = ExponentialDecay(0.5, 0.9999)
    assert paper(0) == 0.5
    assert paper(10_000) == pytest.approx(0.5 * 0.9999**10_000)
    public = ExponentialDecay(0.5, 0.9999, every_episodes=8)
    assert public(7) == 0.5 and public(8) == pytest.approx(0.5 * 0.9999)
