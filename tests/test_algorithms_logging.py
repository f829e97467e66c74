"""TensorBoard scalars, the JSONL copy, the callback and the progress bar (algorithms.logger)."""

import json

import numpy as np
import pytest

from algorithms import DDPG, SAC, DDPGConfig, GymVectorEnv, SACConfig, TargetMatchVectorEnv
from algorithms.logger import SCALARS, RollingWindow

SMALL = {"env_id": "target-match", "buffer_size": 4096, "batch_size": 32, "random_episodes": 16, "update_every_episodes": 8, "log_every_episodes": 40}


def test_rows_use_the_documented_names_in_tensorboard_and_jsonl(tmp_path):
    rows = []
    SAC(SACConfig.paper_auto(**SMALL), TargetMatchVectorEnv(8, 1)).learn(200, lambda _, row: rows.append(row), log_dir=tmp_path)
    lines = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [row["episodes"] for row in lines] == [row["episodes"] for row in rows] and len(lines) == 5
    assert lines == [{k: v for k, v in row.items()} for row in rows]
    names = set(lines[-1]) - {"episodes"}
    assert names <= set(SCALARS)
    expected = {
        "rollout/episode_reward_mean", "rollout/episode_reward_std", "rollout/episode_length_mean",
        "rollout/estimate_error_m_mean", "rollout/estimate_error_m_std", "train/critic_loss",
        "train/actor_loss", "train/alpha", "train/alpha_loss", "train/batch_size", "time/sps",
    }
    assert expected <= names
    assert all(np.isfinite(lines[-1][name]) for name in expected)
    assert lines[-1]["train/batch_size"] == 32
    assert list(tmp_path.glob("events.out.tfevents.*"))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert expected <= set(events.Tags()["scalars"])
    steps = [e.step for e in events.Scalars("rollout/episode_reward_mean")]
    assert steps == [row["episodes"] for row in lines]


def test_error_statistics_are_optional_and_noise_is_logged(tmp_path):
    rows = []
    config = DDPGConfig(**{**SMALL, "env_id": "Pendulum-v1", "log_every_episodes": 8, "random_episodes": 0})
    DDPG(config, GymVectorEnv("Pendulum-v1", 8, max_episode_steps=20)).learn(16, lambda _, row: rows.append(row))
    assert "rollout/estimate_error_m_mean" not in rows[-1]
    assert rows[-1]["rollout/exploration_noise"] == pytest.approx(0.5 * 0.9999**16)
    assert rows[-1]["rollout/episode_length_mean"] == 20


def test_callback_returning_false_stops_training():
    learner = SAC(SACConfig(**SMALL), TargetMatchVectorEnv(8, 1))
    learner.learn(10_000, lambda _, row: row["episodes"] < 80)
    assert 80 <= learner.num_episodes < 88


def test_progress_bar_runs(capsys):
    SAC(SACConfig(**SMALL), TargetMatchVectorEnv(8, 1)).learn(80, progress_bar=True)
    err = capsys.readouterr().err
    assert "ep" in err and "reward" in err


def test_rolling_window_keeps_the_last_values():
    window = RollingWindow(3)
    assert np.isnan(window.mean())
    window.extend(np.array([1.0, 2.0, 3.0, 4.0]))
    assert len(window) == 3 and window.mean() == 3.0 and window.std() == pytest.approx(np.std([2, 3, 4]))
