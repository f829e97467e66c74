"""The learners learn: a task with a known optimum in seconds; Pendulum-v1 under ``-m slow``.

The toy task (``algorithms.envs.TargetMatchVectorEnv``): each tracker observes c ~ U(-1, 1) and the
optimal action is 0.8 c. An untrained policy misses it by ~0.8-1.1 somewhere on [-1, 1]; after 800
episodes (1,980 gradient steps, ~2-3 s) every algorithm misses by < 0.11 over the grid (3 seeds
measured), so the threshold 0.2 leaves margin without passing an untrained policy.
"""

import numpy as np
import pytest

from algorithms import DDPGConfig, GymVectorEnv, SACConfig, TargetMatchVectorEnv, TD3Config, config_class, make_learner

GRID = np.linspace(-1.0, 1.0, 41, dtype=np.float32)
FAST = {
    "env_id": "target-match",
    "buffer_size": 4096,
    "batch_size": 64,
    "random_episodes": 40,
    "update_every_episodes": 8,
    "gamma": 0.5,
    "critic_lr": 1e-3,
    "log_every_episodes": 40,
    "reward_window": 80,
}
CONFIGS = {
    "ddpg": ("ddpg", DDPGConfig),
    "td3": ("td3", TD3Config),
    "sac_constant": ("sac", SACConfig.paper_constant),
    "sac_auto": ("sac", SACConfig.paper_auto),
}


def _worst_miss(learner, num_agents=1):
    obs = np.stack([GRID, np.zeros_like(GRID)], axis=-1)[:, None, :].repeat(num_agents, axis=1)
    return float(np.abs(learner.predict(obs)[..., 0] - 0.8 * GRID[:, None]).max())


@pytest.mark.parametrize("name", CONFIGS)
def test_learns_the_target_matching_task(name):
    algo, make_config = CONFIGS[name]
    learner = make_learner(algo, make_config(**FAST), TargetMatchVectorEnv(8, 1))
    assert _worst_miss(learner) > 0.5
    rows = []
    learner.learn(800, callback=lambda _, row: rows.append(row))
    assert learner.num_gradient_steps >= 1900
    assert _worst_miss(learner) < 0.2
    # the training curve improves too: random play returns ~2.3 of the optimal 5
    assert rows[0]["rollout/episode_reward_mean"] < 3.5 < rows[-1]["rollout/episode_reward_mean"]


@pytest.mark.parametrize("multi_agent", ["shared", "centralised"])
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_three_trackers_train(algo, multi_agent):
    config = config_class(algo)(**{**FAST, "random_episodes": 16}, multi_agent=multi_agent)
    learner = make_learner(algo, config, TargetMatchVectorEnv(8, 3)).learn(160)
    rows_per_step = 3 * 8 if multi_agent == "shared" else 8
    assert len(learner.replay_buffer) == rows_per_step * learner.num_env_steps // 8
    assert learner.num_gradient_steps > 0
    obs = np.zeros((5, 3, 2), np.float32)
    assert learner.predict(obs).shape == (5, 3, 1)
    # per-tracker actors are separate networks: in the centralised layout their outputs differ
    outputs = learner.predict(obs)[0, :, 0]
    assert (len(np.unique(outputs)) == 3) == (multi_agent == "centralised")


@pytest.mark.parametrize("multi_agent", ["shared", "centralised"])
def test_three_trackers_train_on_the_tracking_env(multi_agent):
    tracking_v0 = pytest.importorskip("rostrack_mpe.tracking_v0")
    env = tracking_v0.vector_env(num_envs=8, num_trackers=3, num_targets=1, max_cycles=20)
    config = SACConfig(buffer_size=4096, batch_size=64, random_episodes=16, update_every_episodes=8, multi_agent=multi_agent)
    learner = make_learner("sac", config, env).learn(96)
    assert learner.num_gradient_steps > 0
    assert np.isfinite(learner.stats.error_window.mean())


def test_shared_policy_learns_with_three_trackers():
    learner = make_learner("sac", SACConfig(**FAST), TargetMatchVectorEnv(8, 3))
    learner.learn(800)
    assert _worst_miss(learner, num_agents=3) < 0.2


def _pendulum_return(learner, episodes=8):
    env = GymVectorEnv("Pendulum-v1", num_envs=episodes)
    obs, _ = env.reset(seed=12345)
    total = np.zeros(episodes)
    done = np.zeros(episodes, bool)
    while not done.all():
        obs, rewards, terminated, truncated, _ = env.step(learner.predict(obs))
        total += rewards[:, 0] * ~done
        done |= terminated[:, 0] | truncated[:, 0]
    return total.mean()


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_learns_pendulum(algo):
    """Pendulum-v1 (returns: random ~ -1200, solved ~ -150): mean deterministic return > -400 after
    120 episodes (24k env steps, one gradient step per env step, batch 256, lr 1e-3). Measured with
    seed 1: DDPG -165, TD3 -167, SAC -168; 35-80 s each on 2 cores."""
    config = config_class(algo)(
        env_id="Pendulum-v1",
        seed=1,
        buffer_size=100_000,
        batch_size=256,
        random_episodes=8,
        update_every_episodes=8,
        updates_per_round=1600,
        gamma=0.98,
        tau=0.01,
        actor_lr=1e-3,
        critic_lr=1e-3,
        actor_hidden_sizes=(64, 64),
        critic_hidden_sizes=(64, 64),
    )
    learner = make_learner(algo, config).learn(120)
    assert _pendulum_return(learner) > -400
