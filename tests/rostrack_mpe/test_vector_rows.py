"""Several learners' envs in one batch (``TrackingVectorEnv.step(..., rows=)`` and ``rows()``):
a row steps, resets and checkpoints as it would in an env of its own, whatever the other rows do."""

import numpy as np
import pytest

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.vector import TrackingVectorEnv

PARTS, ROWS = 3, 3
CONFIGS = {
    "ls, paper reward": {},
    "pf, medium": {"target_preset": "medium", "estimator": "pf", "pf_particles": 200},
    "ekf, hard, 3 x 2": {"estimator": "ekf", "target_preset": "hard", "num_trackers": 3, "num_targets": 2},
    "reference reward, max range, dropout, yaw noise, shaping": {
        "reward_form": "reference", "max_range_km": 0.5, "range_dropout": 0.1, "yaw_noise_std_rad": 0.01, "error_shaping": 0.3,
    },
}  # fmt: skip


def split_env(config: TrackingConfig):
    """PARTS plain envs of ROWS rows and one shared env whose row ranges mirror them, reset alike."""
    own = [TrackingVectorEnv(ROWS, config) for _ in range(PARTS)]
    shared = TrackingVectorEnv(PARTS * ROWS, config)
    views = [shared.rows(k * ROWS, (k + 1) * ROWS) for k in range(PARTS)]
    for k in range(PARTS):
        obs, _ = own[k].reset(seed=100 * k)
        view_obs, _ = views[k].reset(seed=100 * k)
        np.testing.assert_array_equal(obs, view_obs)
    return own, shared, views


@pytest.mark.parametrize("name", list(CONFIGS))
def test_stepping_some_rows_equals_stepping_their_own_env(name):
    config = TrackingConfig(max_cycles=40, **CONFIGS[name])
    own, shared, views = split_env(config)
    rng = np.random.default_rng(0)
    trackers = config.num_trackers
    for _ in range(150):  # several auto-resets (40-step episodes), parts skipping steps at random
        stepping = np.flatnonzero(rng.random(PARTS) < 0.7)
        if not stepping.size:
            continue
        actions = rng.uniform(-1.0, 1.0, (PARTS * ROWS, trackers, 1))
        rows = np.concatenate([np.arange(k * ROWS, (k + 1) * ROWS) for k in stepping])
        obs, rewards, terminated, truncated, infos = shared.step(actions, rows=rows)
        for k in range(PARTS):
            part = slice(k * ROWS, (k + 1) * ROWS)
            if k in stepping:
                expected = own[k].step(actions[part])
                for got, want in zip((obs, rewards, terminated, truncated), expected[:4]):
                    np.testing.assert_array_equal(got[part], want)
                for key, want in expected[4].items():
                    np.testing.assert_array_equal(infos[key][part], want, err_msg=key)
            else:
                assert not rewards[part].any() and not terminated[part].any() and not truncated[part].any()
    for k in range(PARTS):
        alone, view = own[k].get_state(), views[k].get_state()
        for group in ("world", "tape", "estimator"):
            for key, value in alone[group].items():
                np.testing.assert_array_equal(view[group][key], value, err_msg=f"{group}.{key}")
        assert view["rngs"] == alone["rngs"]


def test_a_row_range_checkpoints_into_a_plain_env_and_back():
    config = TrackingConfig(max_cycles=40, target_preset="medium", estimator="pf", pf_particles=200)
    own, shared, views = split_env(config)
    actions = np.full((PARTS * ROWS, 1, 1), 0.3)
    for _ in range(7):
        shared.step(actions)
    plain = TrackingVectorEnv(ROWS, config)
    plain.set_state(views[1].get_state())  # a checkpoint taken through the view restores into a plain env
    twin = TrackingVectorEnv(ROWS, config)
    twin.set_state(plain.get_state())
    views[2].set_state(plain.get_state())  # ... and into another row range
    for _ in range(50):
        expected = plain.step(actions[:ROWS])
        np.testing.assert_array_equal(twin.step(actions[:ROWS])[0], expected[0])
        got = shared.step(actions, rows=np.arange(2 * ROWS, 3 * ROWS))
        np.testing.assert_array_equal(got[0][2 * ROWS :], expected[0])
        np.testing.assert_array_equal(got[1][2 * ROWS :], expected[1])


def test_bad_rows_are_one_line_errors():
    env = TrackingVectorEnv(4, TrackingConfig())
    env.reset(seed=0)
    actions = np.zeros((4, 1, 1))
    for rows in ([], [0, 0], [4], [-1], [0.5], [[0, 1]]):
        with pytest.raises(ValueError, match=r"rows=.* is invalid; allowed: None or distinct env indices in \[0, 3\]"):
            env.step(actions, rows=rows)
    for start, stop in ((0, 0), (2, 1), (0, 5), (-1, 2)):
        with pytest.raises(ValueError, match=r"rows\(.*\) is invalid; allowed: integers 0 <= start < stop <= num_envs \(4\)"):
            env.rows(start, stop)
    with pytest.raises(RuntimeError, match="do not step alone"):
        env.rows(0, 2).step(actions[:2])
    with pytest.raises(ValueError, match=r"state\['world'\]\['tracker_pos'\] has shape \(4, 1, 2\); expected shape \(2, 1, 2\) \(num_envs=2"):
        env.rows(0, 2).set_state(env.get_state())
