"""Algorithm-specific rules: TD3's smoothing and delays, SAC's entropy terms (algorithms.td3, algorithms.sac)."""

import math

import numpy as np
import pytest
import torch

from algorithms import DDPG, SAC, TD3, DDPGConfig, EnvSpec, SACConfig, TargetMatchVectorEnv, TD3Config

COLLECT_ONLY = {"env_id": "target-match", "buffer_size": 4096, "batch_size": 32, "update_every_episodes": 10**9}


def _filled(cls, config):
    """A learner whose buffer holds random-play transitions and that has not trained yet."""
    learner = cls(config, TargetMatchVectorEnv(8, config.env_kwargs.get("num_agents", 1)))
    learner.learn(80)
    assert learner.num_gradient_steps == 0 and len(learner.replay_buffer) > 32
    return learner


def _snapshot(learner):
    return {name: net.flat.data.clone() for name, net in learner._networks().items()}


def _changed(before, after):
    return {name for name in before if not torch.equal(before[name], after[name])}


def test_td3_target_noise_is_clipped():
    learner = TD3(TD3Config(**COLLECT_ONLY, target_policy_noise=1.0, target_noise_clip=0.5), spec=EnvSpec(2, 1, 1))
    noise = learner.target_policy_noise(torch.Size([20_000]))
    assert noise.abs().max() == 0.5
    assert 0.55 < (noise.abs() == 0.5).float().mean() < 0.67  # P(|N(0,1)| > 0.5) = 0.617
    default = TD3(TD3Config(**COLLECT_ONLY), spec=EnvSpec(2, 1, 1)).target_policy_noise(torch.Size([20_000]))
    assert default.abs().max() <= 0.5 and default.std().item() == pytest.approx(0.2, rel=0.05)
    # smoothed target actions stay in the action box
    obs = torch.randn(1, 4096, 2) * 10
    with torch.no_grad():
        learner.actor_target.net.layers[-1][0].zero_()
        learner.actor_target.net.layers[-1][1].fill_(10.0)  # mu_target = tanh(10) = 1 in float32
        actions = learner.smoothed_target_actions(obs)
    assert actions.max() == 1.0 and actions.min() == 0.5


def test_td3_policy_and_target_updates_are_delayed_by_two_gradient_steps():
    learner = _filled(TD3, TD3Config(**COLLECT_ONLY))
    for step in range(1, 7):
        before = _snapshot(learner)
        learner.train(1)
        changed = _changed(before, _snapshot(learner))
        if step % 2 == 0:
            assert changed == {"critic", "actor", "actor_target", "critic_target"}, step
        else:
            assert changed == {"critic"}, step


def test_td3_public_code_delay_counts_update_rounds():
    learner = _filled(TD3, TD3Config.public_code(**COLLECT_ONLY))
    for round_index in range(4):
        before = _snapshot(learner)
        learner.train(20)
        changed = _changed(before, _snapshot(learner))
        expected = {"critic", "actor_target", "critic_target"} | ({"actor"} if round_index % 2 == 0 else set())
        assert changed == expected, round_index


def test_td3_actor_steps_counted_in_losses():
    learner = _filled(TD3, TD3Config(**COLLECT_ONLY))
    learner.train(20)
    assert learner._loss_counts == {"critic_loss": 20, "actor_loss": 10}


def test_ddpg_updates_actor_and_targets_every_step():
    learner = _filled(DDPG, DDPGConfig(**COLLECT_ONLY))
    before = _snapshot(learner)
    learner.train(1)
    assert _changed(before, _snapshot(learner)) == {"critic", "actor", "actor_target", "critic_target"}


def test_sac_target_entropy_is_minus_action_dim():
    assert SAC(SACConfig.paper_auto(**COLLECT_ONLY), spec=EnvSpec(7, 1, 1)).target_entropy == -1.0
    assert SAC(SACConfig.paper_auto(**COLLECT_ONLY), spec=EnvSpec(7, 3, 1)).target_entropy == -3.0
    assert SAC(SACConfig.paper_auto(**COLLECT_ONLY, target_entropy=-0.5), spec=EnvSpec(7, 3, 1)).target_entropy == -0.5


def test_sac_constant_alpha_stays_and_auto_alpha_moves_towards_the_target_entropy():
    constant = _filled(SAC, SACConfig.paper_constant(**COLLECT_ONLY))
    constant.train(20)
    assert constant.alpha.item() == pytest.approx(0.005, rel=1e-6)
    assert "alpha_loss" not in constant._loss_counts

    auto = _filled(SAC, SACConfig.paper_auto(**COLLECT_ONLY))
    assert auto.alpha.item() == pytest.approx(0.05, rel=1e-6)
    obs = torch.from_numpy(auto.replay_buffer.obs[:256]).unsqueeze(0)
    _, log_prob = auto.actor.sample(obs, torch.Generator().manual_seed(0))
    entropy = -log_prob.mean().item()
    auto.train(20)
    # log_alpha's gradient is -(log pi + target_entropy) = entropy - target: alpha falls when the
    # policy's entropy exceeds the target (-1) and rises when it is below
    assert (auto.alpha.item() < 0.05) == (entropy > auto.target_entropy)
    assert auto._loss_counts["alpha_loss"] == 20


def test_sac_policy_delay_option_skips_actor_and_alpha():
    learner = _filled(SAC, SACConfig.public_code(**COLLECT_ONLY))
    before, alpha = _snapshot(learner), learner.alpha.clone()
    learner.train(20)  # round 0: actor round
    assert "actor" in _changed(before, _snapshot(learner)) and not torch.equal(alpha, learner.alpha)
    before, alpha = _snapshot(learner), learner.alpha.clone()
    learner.train(20)  # round 1: critic only
    assert _changed(before, _snapshot(learner)) == {"critic", "critic_target"}
    assert torch.equal(alpha, learner.alpha)


def test_sac_evaluation_is_tanh_of_the_mean():
    learner = SAC(SACConfig(**COLLECT_ONLY), spec=EnvSpec(2, 1, 1))
    obs = np.random.default_rng(0).normal(size=(5, 2)).astype(np.float32)
    mean, _ = learner.actor(torch.from_numpy(obs)[None])
    assert np.allclose(learner.predict(obs), torch.tanh(mean[0]).detach().numpy(), atol=1e-6)
    sampled = learner.predict(obs, deterministic=False)
    assert sampled.shape == (5, 1) and not np.array_equal(sampled, learner.predict(obs))


def test_predict_shapes():
    learner = SAC(SACConfig(**COLLECT_ONLY), spec=EnvSpec(2, 1, 3))
    rng = np.random.default_rng(0)
    assert learner.predict(rng.normal(size=2)).shape == (1,)
    assert learner.predict(rng.normal(size=(3, 2))).shape == (3, 1)
    assert learner.predict(rng.normal(size=(4, 3, 2))).shape == (4, 3, 1)
    with pytest.raises(ValueError, match="obs_dim=2"):
        learner.predict(rng.normal(size=(4, 3, 5)))
    central = TD3(TD3Config(**COLLECT_ONLY, multi_agent="centralised"), spec=EnvSpec(2, 1, 3))
    assert central.predict(rng.normal(size=(4, 3, 2))).shape == (4, 3, 1)
    with pytest.raises(ValueError, match="3 entries"):
        central.predict(rng.normal(size=(4, 2, 2)))


def test_ddpg_exploration_noise_is_independent_per_env_row_and_decays():
    learner = DDPG(DDPGConfig(**COLLECT_ONLY, random_episodes=0, noise_type="gaussian"), TargetMatchVectorEnv(8, 1))
    obs = np.zeros((8, 1, 2), np.float32)
    mu = learner.predict(obs)
    explored = learner._act(obs, "explore")
    assert len(np.unique(explored)) == 8 and not np.array_equal(explored, mu)
    assert learner.noise_scale(0) == 0.5
    learner.num_episodes = 20_000
    assert learner.noise_scale(learner.num_episodes) == pytest.approx(0.5 * 0.9999**20_000)
    assert math.isclose(learner._extra_scalars()["rollout/exploration_noise"], 0.5 * 0.9999**20_000)
