"""PettingZoo's own conformance checks over the configs users are likely to run."""

import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, seed_test, state_test

import pettingzoo
from rostrack_mpe import tracking_v0

CONFIGS = {
    "1x1": {},
    "3trackers_2targets": {"num_trackers": 3, "num_targets": 2},
    "moving_targets": {"target_motion": "constant_velocity", "max_target_speed_mps": 0.5},
    "levy_targets": {"target_motion": "levy", "max_target_speed_mps": 0.3, "num_targets": 2},
    "dropouts_max_range": {"range_dropout": 0.2, "max_range_km": 0.9},
    "uniform_noise": {"range_noise": "uniform"},
    "reference_reward": {"reward_form": "reference", "observation_layout": "reference", "max_range_km": 0.9},
    "current_yaw_noise_depths": {"max_current_mps": 0.3, "yaw_noise_std_rad": 0.05, "max_depth_m": 300.0},
    "ekf_easy": {"estimator": "ekf", "target_preset": "easy"},
    "ekf_3x2_medium": {"estimator": "ekf", "target_preset": "medium", "num_trackers": 3, "num_targets": 2},
    "pf_hard": {"estimator": "pf", "pf_particles": 128, "target_preset": "hard"},
    "pf_2x2_expert_reference": {
        "estimator": "pf", "pf_particles": 64, "target_preset": "expert", "num_trackers": 2, "num_targets": 2,
        "observation_layout": "reference",
    },  # fmt: skip
}


@pytest.mark.parametrize("name", CONFIGS)
def test_parallel_api(name):
    parallel_api_test(tracking_v0.parallel_env(**CONFIGS[name]), num_cycles=250)


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("factory", [tracking_v0.env, tracking_v0.raw_env], ids=["env", "raw_env"])
def test_aec_api(name, factory):
    api_test(factory(**CONFIGS[name]), num_cycles=60)


@pytest.mark.parametrize("name", CONFIGS)
def test_seed(name):
    seed_test(lambda **kw: tracking_v0.env(**{**CONFIGS[name], **kw}), num_cycles=60)


@pytest.mark.parametrize("name", CONFIGS)
def test_state(name):
    state_test(tracking_v0.env(**CONFIGS[name]), tracking_v0.parallel_env(**CONFIGS[name]))


def test_max_cycles():
    max_cycles_test(tracking_v0)


def test_registered_with_pettingzoo():
    parallel = pettingzoo.make("parallel", "rostrack/tracking-v0", num_trackers=2)
    assert parallel.possible_agents == ["tracker_0", "tracker_1"]
    aec = pettingzoo.make("aec", "rostrack/tracking-v0")
    aec.reset(seed=1)
    assert aec.agent_selection == "tracker_0"
