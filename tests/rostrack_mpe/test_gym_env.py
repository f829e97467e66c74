"""The single-tracker Gymnasium face passes Gymnasium's checker and matches the PettingZoo face."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rostrack_mpe
from rostrack_mpe import tracking_v0
from rostrack_mpe.gym_env import TrackingGymEnv


def test_gymnasium_checker_passes():
    check_env(TrackingGymEnv(), skip_render_check=True)


def test_registered_and_equal_to_the_parallel_env():
    env = gymnasium.make(rostrack_mpe.GYM_ENV_ID, depth_m=40.0)
    parallel = tracking_v0.parallel_env(depth_m=40.0)
    obs, _ = env.reset(seed=5)
    pobs, _ = parallel.reset(seed=5)
    np.testing.assert_array_equal(obs, pobs["tracker_0"])
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        obs, reward, term, trunc, info = env.step(action)
        pobs, prew, pterm, ptrunc, pinfo = parallel.step({"tracker_0": action})
        np.testing.assert_array_equal(obs, pobs["tracker_0"])
        assert reward == prew["tracker_0"] and term == pterm["tracker_0"] and trunc == ptrunc["tracker_0"]
        np.testing.assert_array_equal(info["error_m"], pinfo["tracker_0"]["error_m"])
        if term or trunc:
            break


def test_several_trackers_are_refused():
    with pytest.raises(ValueError, match="num_trackers=2"):
        TrackingGymEnv(num_trackers=2)


def test_np_random_is_the_generator_that_drives_the_episode():
    env = gymnasium.make(rostrack_mpe.GYM_ENV_ID)
    inner = env.unwrapped
    env.reset(seed=3)
    assert env.np_random is inner._env.np_random is inner._env.world.rngs[0]
    assert env.unwrapped.np_random_seed == inner._env.np_random_seed
    env.np_random = np.random.default_rng(8)
    obs, _ = env.reset()
    parallel = tracking_v0.parallel_env()
    parallel.np_random = np.random.default_rng(8)
    pobs, _ = parallel.reset()
    np.testing.assert_array_equal(obs, pobs["tracker_0"])
    assert env.unwrapped.np_random_seed == -1
