"""PettingZoo's own conformance checks over the configs users are likely to run."""

import functools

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


class _SeededFaces:
    """``tracking_v0``'s two constructors with ``reset()`` and the action spaces seeded.

    PettingZoo's ``max_cycles_test`` resets without a seed and samples random actions; on about 2% of
    draws the first LS fix lands beyond ``max_distance_km`` (seed 70: 998 m off at step 3) and eq. 8
    ends the episode, as it does in the paper and the public code, which judge d_max from the
    estimate. We keep that rule (every reproduced number depends on it) and run the
    test on fixed seeds instead."""

    def __init__(self, seed: int):
        self.seed = seed

    def _seeded(self, env):
        env.reset = functools.partial(env.reset, seed=self.seed)
        for agent in env.possible_agents:
            env.action_space(agent).seed(self.seed)
        return env

    def parallel_env(self, **kwargs):
        return self._seeded(tracking_v0.parallel_env(**kwargs))

    def env(self, **kwargs):
        return self._seeded(tracking_v0.env(**kwargs))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_max_cycles(seed):
    max_cycles_test(_SeededFaces(seed))


def test_an_implausible_first_fix_beyond_d_max_ends_the_episode():
    """That rule, pinned: on seed 70 the first LS fix (step 3) is about 1 km off and ends the episode."""
    env = tracking_v0.parallel_env(max_cycles=4)
    env.action_space("tracker_0").seed(70)
    env.reset(seed=70)
    for step in range(1, 4):
        _, _, terminations, _, infos = env.step({"tracker_0": env.action_space("tracker_0").sample()})
        assert terminations["tracker_0"] == (step == 3)
    assert infos["tracker_0"]["error_m"][0] > 900.0
