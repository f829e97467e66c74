"""The optional potential-based error shaping (config.error_shaping) telescopes as it must."""

import numpy as np

from rostrack_mpe import tracking_v0


def _episode(**config):
    env = tracking_v0.vector_env(num_envs=8, autoreset=False, **config)
    env.reset(seed=3)
    # Half the rows wander at random (and terminate), half keep turning (and truncate).
    actions = np.random.default_rng(0).uniform(-1, 1, (200, 8, 1))
    actions[:, 4:] = 0.5 + 0.5 * np.abs(actions[:, 4:])
    rewards, last_error = [], np.zeros(8)
    ended, terminated = np.zeros(8, bool), np.zeros(8, bool)
    for a in actions:
        _, r, term, trunc, info = env.step(a)
        live = ~ended
        rewards.append(np.where(live, r[:, 0], 0.0))
        last_error = np.where(live, info["error_m"][:, 0], last_error)
        terminated |= live & term[:, 0]
        ended |= term[:, 0] | trunc[:, 0]
    return np.array(rewards, dtype=np.float64), last_error, terminated


def test_shaping_off_is_the_paper_reward():
    plain, _, _ = _episode()
    zero, _, _ = _episode(error_shaping=0.0)
    np.testing.assert_array_equal(plain, zero)


def test_shaping_adds_the_telescoping_potential_difference():
    coefficient, floor_m = 0.5, 0.1
    plain, last_error, terminated = _episode()
    shaped, _, _ = _episode(error_shaping=coefficient, shaping_gamma=1.0, shaping_error_floor_m=floor_m)
    # With gamma_s = 1 the shaping terms of an episode sum to Phi(s_T) - Phi(s_0).
    initial = tracking_v0.vector_env(num_envs=8, autoreset=False).reset(seed=3)[1]["error_m"][:, 0]

    def potential(error_m):
        return -coefficient * np.log(np.maximum(error_m, floor_m) / floor_m)

    final_potential = np.where(terminated, 0.0, potential(last_error))
    assert terminated.any() and not terminated.all()  # both endings are exercised
    np.testing.assert_allclose(
        (shaped - plain).sum(axis=0), final_potential - potential(initial), rtol=1e-6, atol=1e-4
    )
    assert not np.array_equal(shaped, plain)
