"""TensorBoard scalars, the JSONL copy (and its rollback on a resume), the callback and the progress bar (algorithms.logger)."""

import json

import numpy as np
import pytest

from algorithms import DDPG, SAC, DDPGConfig, GymVectorEnv, SACConfig, TargetMatchVectorEnv
from algorithms import checkpoint as ckpt
from algorithms.logger import SCALARS, Progress, RollingWindow, truncate_jsonl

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
        "train/actor_loss", "train/alpha", "train/alpha_loss", "train/batch_size", "time/sps", "time/elapsed_s",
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
    import sys

    SAC(SACConfig(**SMALL), TargetMatchVectorEnv(8, 1)).learn(80, progress_bar=Progress(80, bar=True, stream=sys.stderr))
    err = capsys.readouterr().err
    assert "ep" in err and "reward" in err


def test_without_a_terminal_progress_is_a_line_every_interval():
    import io

    stream = io.StringIO()  # not a TTY: lines, as in a log file or CI
    SAC(SACConfig(**SMALL), TargetMatchVectorEnv(8, 1)).learn(200, progress_bar=Progress(200, interval_s=0.0, stream=stream))
    lines = stream.getvalue().splitlines()
    assert len(lines) > 10 and all(line.startswith("progress: ") for line in lines)
    assert "of 200 episodes" in lines[-1] and "reward" in lines[-1] and "\r" not in stream.getvalue()


def test_with_a_budget_progress_counts_seconds_against_it():
    progress = Progress(1_000_000, budget_s=1800.0, stream=None)
    progress.scalars = {"rollout/episode_reward_mean": -300.5, "rollout/estimate_error_m_mean": 20.25, "time/sps": 68.0}
    assert progress.line(116, 131.0) == (
        "progress: 116 episodes, 2:11 elapsed of 30:00 budget, reward -300.5, error 20.25 m, env-steps/s 68"
    )


def test_rolling_window_keeps_the_last_values():
    window = RollingWindow(3)
    assert np.isnan(window.mean())
    window.extend(np.array([1.0, 2.0, 3.0, 4.0]))
    assert len(window) == 3 and window.mean() == 3.0 and window.std() == pytest.approx(np.std([2, 3, 4]))


# --------------------------------------------------------------------------- metrics.jsonl after a resume
WALL_TIME = ("time/sps", "time/gradient_steps_per_s", "time/elapsed_s")


def _rows(path):
    return [{k: v for k, v in json.loads(line).items() if k not in WALL_TIME} for line in path.read_text().splitlines()]


def _learner():
    return SAC(SACConfig(**{**SMALL, "checkpoint_every_episodes": 80}), TargetMatchVectorEnv(8, 1))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp("reference")
    _learner().learn(240, log_dir=log_dir)
    return _rows(log_dir / "metrics.jsonl")


@pytest.mark.parametrize("kept", [1, 0], ids=["from a checkpoint", "without a checkpoint"])
def test_a_resume_rolls_metrics_back_to_the_checkpoint_and_equals_an_uninterrupted_run(tmp_path, reference, kept):
    """A killed session is simulated by removing its newest checkpoints (all of them for a kill
    before the first) and adding the torn row a kill mid-write leaves: the rows it logged after
    the checkpoint the resume starts from are dropped, and the resumed run logs them again."""
    _learner().learn(240, log_dir=tmp_path, checkpoint_dir=tmp_path / "ckpt")
    for path in ckpt.list_checkpoints(tmp_path / "ckpt")[kept:]:
        path.unlink()
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"episodes": 25')
    messages = []
    _learner().learn(240, log_dir=tmp_path, checkpoint_dir=tmp_path / "ckpt", resume=True, on_message=messages.append)
    assert _rows(tmp_path / "metrics.jsonl") == reference
    assert len(messages) == 1 and "metrics.jsonl: dropped 1 line(s) that are not log rows (line " in messages[0], messages


def test_truncation_drops_lines_that_are_not_rows_and_names_them(tmp_path):
    path = tmp_path / "metrics.jsonl"
    good = ['{"episodes": 10, "x": 1}', '{"episodes": 20.0}', '{"episodes": 30}']
    bad = ["[1, 2]", '{"episodes": "ten"}', '{"episodes": true}', "{}", "not json", '"a string"', '{"episodes": NaN}']
    path.write_bytes(("\n".join([good[0], *bad, good[1], good[2]]) + "\n").encode() + b'{"episodes": 5, "bad": "\xff\xfe"}\n\xff\n')
    with pytest.warns(UserWarning, match=r"metrics.jsonl: dropped 8 line\(s\) that are not log rows \(line 2, 3, 4, 5, 6 \.\.\.\) while rolling back to episode 20"):
        truncate_jsonl(path, 20)
    lines = path.read_text().splitlines()
    assert lines[:2] == good[:2] and json.loads(lines[2])["episodes"] == 5 and len(lines) == 3


def test_read_metrics_skips_lines_that_are_not_rows_and_says_so(tmp_path):
    from experiments.training import read_metrics

    (tmp_path / "metrics.jsonl").write_bytes(
        b'{"episodes": 50, "rollout/episode_reward_mean": 1.0}\n[1, 2]\n"text"\n\xff\xfe\n{"episodes": 100}\n{"torn": '
    )
    with pytest.warns(UserWarning, match=r"skipped 4 line\(s\) that are not log rows \(line 2, 3, 4, 6\)"):
        _, data, _ = read_metrics(tmp_path)
    assert data["episode"].tolist() == [50.0, 100.0]
