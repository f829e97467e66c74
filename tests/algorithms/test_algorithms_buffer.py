"""Replay buffer, TD target and the terminated/truncated distinction (algorithms.buffer, algorithms.updates)."""

import numpy as np
import torch

from algorithms import SAC, SACConfig, TargetMatchVectorEnv
from algorithms.updates import td_target
from algorithms.buffer import ReplayBuffer


def _rows(start, n, obs_dim=2):
    idx = np.arange(start, start + n, dtype=np.float32)
    return (
        np.repeat(idx[:, None], obs_dim, 1),
        idx[:, None] / 100,
        idx,
        np.repeat(idx[:, None] + 0.5, obs_dim, 1),
        idx % 2 == 0,
        idx % 3 == 0,
    )


def test_wrap_around_overwrites_the_oldest_rows():
    buf = ReplayBuffer(5, (2,), (1,), seed=0)
    buf.add(*_rows(0, 3))
    assert (len(buf), buf.pos) == (3, 3)
    buf.add(*_rows(3, 4))  # rows 3, 4 fill the end, rows 5, 6 overwrite slots 0, 1
    assert (len(buf), buf.pos) == (5, 2)
    assert buf.rewards.tolist() == [5, 6, 2, 3, 4]
    assert buf.obs[:, 0].tolist() == [5, 6, 2, 3, 4]
    assert buf.next_obs[:, 1].tolist() == [5.5, 6.5, 2.5, 3.5, 4.5]
    assert buf.terminated.tolist() == [0, 1, 1, 0, 1]
    assert buf.truncated.tolist() == [0, 1, 0, 1, 0]
    buf.add(*_rows(7, 5))  # exactly one capacity from pos 2
    assert buf.rewards.tolist() == [10, 11, 7, 8, 9] and buf.pos == 2


def test_sample_only_filled_rows_with_own_seeded_generator():
    a, b = ReplayBuffer(100, (2,), (1,), seed=7), ReplayBuffer(100, (2,), (1,), seed=7)
    for buf in (a, b):
        buf.add(*_rows(0, 10))
    np.random.seed(0)
    first = a.sample(256)
    np.random.seed(1)  # the global numpy state plays no part
    second = b.sample(256)
    for x, y in zip(first, second):
        assert np.array_equal(x, y)
    assert first.rewards.max() <= 9 and first.obs.shape == (256, 2) and first.terminated.dtype == np.float32
    # every field of a sampled row belongs to the same transition
    assert np.array_equal(first.obs[:, 0], first.rewards) and np.array_equal(first.next_obs[:, 0], first.rewards + 0.5)


def test_state_dict_round_trip_continues_sampling_identically():
    a = ReplayBuffer(8, (2,), (1,), seed=3)
    a.add(*_rows(0, 6))
    a.add(*_rows(6, 5))
    a.sample(4)
    b = ReplayBuffer(8, (2,), (1,), seed=99)
    b.load_state_dict(a.state_dict())
    assert (b.pos, len(b)) == (a.pos, len(a))
    for x, y in zip(a.sample(16), b.sample(16)):
        assert np.array_equal(x, y)


def test_td_target_bootstraps_truncation_not_termination():
    rewards = torch.tensor([1.0, 1.0, 1.0])
    terminated = torch.tensor([1.0, 0.0, 0.0])  # row 1 truncated (time limit), row 2 running
    next_value = torch.tensor([10.0, 10.0, 10.0])
    assert td_target(rewards, terminated, next_value, 0.9).tolist() == [1.0, 10.0, 10.0]


def test_loop_stores_terminations_truncations_and_real_final_observations():
    """On the toy env (length 5, early terminations under random play): truncated rows carry the
    last observation of the episode (progress 5/5) as next_obs, not the reset observation."""
    env = TargetMatchVectorEnv(8, 1, episode_length=5)
    cfg = SACConfig(env_id="target-match", buffer_size=10_000, batch_size=32, random_episodes=10_000, update_every_episodes=10_000)
    learner = SAC(cfg, env)
    learner.learn(400)
    buf = learner.replay_buffer
    n = len(buf)
    term, trunc = buf.terminated[:n].astype(bool), buf.truncated[:n].astype(bool)
    assert term.any() and trunc.any() and not (term & trunc).any()
    assert np.allclose(buf.next_obs[:n][trunc, 1], 1.0)
    assert np.all(buf.next_obs[:n][~(term | trunc), 1] < 1.0)
    # the row after a finished episode starts a new one (progress 0): per-env auto-reset
    step_rows = buf.obs[:n, 1].reshape(-1, 8)
    ended = (term | trunc).reshape(-1, 8)
    assert np.all(step_rows[1:][ended[:-1]] == 0.0)
    # terminations cut only their own row short: other rows keep their progress
    assert np.any(step_rows[1:][~ended[:-1]] > 0.0)
