"""Invalid hyperparameters fail at construction, before any training (algorithms.*Config)."""

import gymnasium as gym
import numpy as np
import pytest

from algorithms import (
    DDPG,
    SAC,
    TD3,
    DDPGConfig,
    EnvSpec,
    GymVectorEnv,
    SACConfig,
    TargetMatchVectorEnv,
    TD3Config,
    config_class,
    make_learner,
)


class UnboundedActions(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)


if "rostrack-test/UnboundedActions-v0" not in gym.registry:
    gym.register("rostrack-test/UnboundedActions-v0", entry_point=UnboundedActions)


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("actor_lr", 0.0, r"\(0\.0, inf\]"),
        ("critic_lr", -1e-4, r"\(0\.0, inf\]"),
        ("actor_lr", float("nan"), "finite"),
        ("tau", 0.0, r"\(0\.0, 1\.0\]"),
        ("tau", 1.5, r"\(0\.0, 1\.0\]"),
        ("gamma", 1.01, r"\[0\.0, 1\.0\]"),
        ("num_envs", 0, ">= 1"),
        ("updates_per_round", 0, ">= 1"),
        ("update_every_episodes", 2.5, "integer"),
        ("buffer_size", True, "integer"),
        ("multi_agent", "maddpg", "'shared', 'centralised'"),
        ("delay_unit", "epoch", "'gradient_step', 'update_round'"),
        ("actor_hidden_sizes", (64, 0), "integers >= 1"),
        ("actor_hidden_sizes", 64, "integers >= 1"),
        ("critic_hidden_sizes", "64", "integers >= 1"),
        ("max_grad_norm", 0.0, r"\(0\.0, inf\]"),
    ],
)
@pytest.mark.parametrize("config_cls", [DDPGConfig, TD3Config, SACConfig])
def test_invalid_shared_fields_name_the_field_and_range(config_cls, field, value, allowed):
    with pytest.raises(ValueError, match=rf"{field}=.*allowed: .*{allowed}"):
        config_cls(**{field: value})


def test_batch_larger_than_buffer():
    with pytest.raises(ValueError, match="batch_size reaches 2048 but buffer_size=1000"):
        SACConfig(buffer_size=1000)
    with pytest.raises(ValueError, match="buffer_size"):
        TD3Config(buffer_size=100, batch_size=128)
    SACConfig(buffer_size=2048)


@pytest.mark.parametrize(
    ("config_cls", "field", "value"),
    [
        (DDPGConfig, "noise_type", "pink"),
        (DDPGConfig, "exploration_noise", -0.1),
        (DDPGConfig, "noise_decay", 0.0),
        (DDPGConfig, "noise_decay", 1.1),
        (TD3Config, "target_noise_clip", -0.5),
        (SACConfig, "alpha", 0.0),
        (SACConfig, "alpha_lr", 0.0),
        (SACConfig, "autotune_alpha", "yes"),
        (SACConfig, "target_entropy", float("inf")),
    ],
)
def test_invalid_algorithm_fields(config_cls, field, value):
    with pytest.raises(ValueError, match=field):
        config_cls(**{field: value})


def test_unknown_algorithm_name_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="unknown algorithm 'ppo'; allowed: ddpg, td3, sac"):
        make_learner("ppo")
    with pytest.raises(ValueError, match="allowed: ddpg, td3, sac"):
        config_class("maddpg")


def test_unknown_config_keys_are_rejected():
    with pytest.raises(ValueError, match=r"unknown SACConfig field\(s\) \['alpah'\]"):
        make_learner("sac", {"alpah": 0.1})


def test_registry_and_presets():
    env = TargetMatchVectorEnv(8, 1)
    assert isinstance(make_learner("TD3", {"env_id": "target-match", "buffer_size": 4096}, env), TD3)
    assert config_class("ddpg") is DDPGConfig
    assert (SACConfig.paper_constant().alpha, SACConfig.paper_constant().autotune_alpha) == (0.005, False)
    assert (SACConfig.paper_auto().alpha, SACConfig.paper_auto().autotune_alpha) == (0.05, True)
    public = TD3Config.public_code()
    assert (public.target_policy_noise, public.delay_unit, public.policy_delay) == (0.0, "update_round", 2)
    assert (public.noise_type, public.ou_sigma, public.max_grad_norm) == ("ou", 0.02, 0.5)
    assert TD3Config.public_code(target_policy_noise=0.1).target_policy_noise == 0.1
    assert (TD3Config().target_policy_noise, TD3Config().delay_unit, TD3Config().policy_delay) == (0.2, "gradient_step", 2)
    # Table I
    cfg = SACConfig()
    assert (cfg.gamma, cfg.tau, cfg.actor_lr, cfg.critic_lr, cfg.buffer_size) == (0.99, 0.01, 1e-3, 1e-4, 500_000)
    assert (cfg.num_envs, cfg.random_episodes, cfg.update_every_episodes, cfg.updates_per_round) == (8, 10_000, 30, 20)
    assert cfg.actor_hidden_sizes == cfg.critic_hidden_sizes == (64, 32)
    assert (DDPGConfig().exploration_noise, DDPGConfig().noise_decay) == (0.5, 0.9999)


def test_learner_checks_env_and_config_types():
    spec = EnvSpec(obs_dim=2, action_dim=1, num_agents=1)
    with pytest.raises(TypeError, match="needs a SACConfig"):
        SAC(TD3Config(), spec=spec)
    with pytest.raises(ValueError, match="num_envs=4 but config.num_envs=8"):
        DDPG(DDPGConfig(buffer_size=4096), TargetMatchVectorEnv(4, 1))
    with pytest.raises(ValueError, match="total_episodes"):
        SAC(SACConfig(buffer_size=4096), TargetMatchVectorEnv(8, 1)).learn(0)


def test_train_checks_its_arguments():
    learner = SAC(SACConfig(buffer_size=4096), spec=EnvSpec(obs_dim=2, action_dim=1, num_agents=1))
    for steps in (0, 2.0, True):
        with pytest.raises(ValueError, match=rf"gradient_steps={steps!r} is invalid; allowed: an integer >= 1"):
            learner.train(steps)
    with pytest.raises(ValueError, match=r"batch_size=0 is invalid; allowed: an integer >= 1 or None"):
        learner.train(1, 0)


def test_env_without_the_vector_interface_is_named():
    with pytest.raises(ValueError, match=r"lacks num_envs, num_agents.*wrap it in algorithms\.envs\.GymVectorEnv"):
        SAC(SACConfig(buffer_size=4096), gym.make("Pendulum-v1"))


def test_gym_adapter_rejects_unbounded_actions():
    with pytest.raises(ValueError, match="action bounds .* allowed: finite bounds"):
        GymVectorEnv("rostrack-test/UnboundedActions-v0", 2)


@pytest.mark.parametrize(
    ("field", "value"),
    [("num_envs", 0), ("num_agents", 0), ("episode_length", 0), ("episode_length", 2.5), ("gain", 1.5), ("terminate_miss", 0.0)],
)
def test_target_match_env_checks_its_arguments(field, value):
    with pytest.raises(ValueError, match=rf"{field}=.*allowed: "):
        TargetMatchVectorEnv(**{field: value})
