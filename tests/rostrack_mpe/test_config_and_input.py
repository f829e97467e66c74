"""Config validation, action input checks and reward sanity (paper form, eqs. 6-8)."""

from __future__ import annotations

import dataclasses
import datetime
import math
import warnings

import numpy as np
import pytest

from rostrack_mpe import tracking_v0
from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.policies import split_observation

NAN = float("nan")

# field -> (bad values, the allowed range the message must name)
BAD_VALUES = {
    "num_trackers": ([0, -1, 65, 1.5, True, "2", NAN], "an integer in [1, 64]"),
    "num_targets": ([0, 65, 2.0, False, "1", NAN], "an integer in [1, 64]"),
    "max_cycles": ([0, -5, 1.0, True, "200"], "an integer in [1, 10000000]"),
    "dt_s": ([0.0, -30.0, 3601.0, True, "30", NAN], "a number in (0.0, 3600.0]"),
    "speed_mps": ([0.0, -1.0, 1e39, 10**400, False, "1", NAN], "a number in (0.0, 100.0]"),
    "max_yaw_step_rad": ([0.0, -0.3, 4.0, True, NAN], "a number in (0.0, 3.14159"),
    "yaw_noise_std_rad": ([-0.01, 4.0, True, "0", NAN], "a number in [0.0, 3.14159"),
    "clip_actions": ([1, 0, "true", None, NAN], "True or False"),
    "terminal_ends_episode": ([1, 0, "false", None], "True or False"),
    "max_current_mps": ([-0.1, 1e39, True, "0.3", NAN], "a number in [0.0, 100.0]"),
    "depth_m": ([-1.0, -15, 11_001.0, True, "15", NAN], "a number in [0.0, 11000.0]"),
    "max_depth_m": ([-1.0, 12_000.0, True, "300", NAN], "a number in [0.0, 11000.0]"),
    "target_motion": (["nope", "Static", 0, None], "'static', 'constant_velocity', 'random_heading', 'levy'"),
    "max_target_speed_mps": ([-0.5, 1e39, True, "0.5", NAN], "a number in [0.0, 100.0]"),
    "init_min_distance_km": ([-0.04, 1e39, True, NAN], "a number in [0.0, 1000.0]"),
    "init_max_distance_km": ([-1.0, 1e39, True, NAN], "a number in [0.0, 1000.0]"),
    "init_area_km": ([-1.0, 1e39, True, "1", NAN], "a number in [0.0, 1000.0]"),
    "range_noise": (["laplace", "", 1, None], "'gaussian', 'uniform'"),
    "range_noise_m": ([-1.0, -1e-9, 1e39, True, "1", NAN], "a number in [0.0, 1000000.0]"),
    "range_bias": ([-0.6, 0.51, True, "0.01", NAN], "a number in [-0.5, 0.5]"),
    "max_range_km": ([0.0, -0.9, 1e39, True, "0.9", NAN], "a number in (0.0, 1000.0]"),
    "range_dropout": ([1.0, 1.5, -0.1, True, "0.1", NAN], "a number in [0.0, 1.0)"),
    "ls_window": ([3, 0, -30, 30.0, True, "30", NAN], "an integer in [4, 1000000]"),
    "ls_min_isotropy": ([-1e-9, 1.5, True, NAN], "a number in [0.0, 1.0]"),
    "estimator": (["kalman", "LS", "", 0, None], "'ls', 'ekf', 'pf'"),
    "filter_accel_std_mps2": ([-0.01, 11.0, True, "0.01", NAN, math.inf], "a number in [0.0, 10.0]"),
    "filter_speed_std_mps": ([0.0, -0.5, 101.0, True, "0.5", NAN], "a number in (0.0, 100.0]"),
    "filter_range_std_m": ([0.0, -1.0, 20_000.0, True, "1", NAN], "a number in (0.0, 10000.0]"),
    "pf_particles": ([0, 15, 2_000_000, 2000.0, True, "2000", NAN], "an integer in [16, 1000000]"),
    "pf_resample_threshold": ([-0.1, 1.5, True, "0.5", NAN], "a number in [0.0, 1.0]"),
    "target_preset": (["fast", "Medium", "", 0], "'easy', 'medium', 'hard', 'expert'"),
    "observation_layout": (["jan22", "PAPER", 7, None], "'paper', 'reference'"),
    "reward_form": (["code", "", 0, None], "'paper', 'reference', 'log_error'"),
    "reward_lambda": ([-0.01, 1e39, True, "0.01", NAN], "a number in [0.0, 1000.0]"),
    "distance_threshold_km": ([-0.3, 1e39, True, NAN], "a number in [0.0, 1000.0]"),
    "error_threshold_m": ([-0.3, 1e39, True, "0.3", NAN], "a number in [0.0, 1000000.0]"),
    "max_distance_km": ([0.0, -1.5, 1e39, True, NAN], "a number in (0.0, 1000.0]"),
    "min_distance_km": ([-0.02, 1e39, True, NAN], "a number in [0.0, 1000.0]"),
    "tracker_collision_km": ([-0.08, 1e39, True, "0.08", NAN], "a number in [0.0, 1000.0]"),
    "error_shaping": ([-0.1, 1e39, True, "0.1", NAN, math.inf], "a number in [0.0, 1000.0]"),
    "shaping_gamma": ([-0.1, 1.5, True, NAN], "a number in [0.0, 1.0]"),
    "shaping_error_floor_m": ([0.0, -1.0, True, NAN], "a number in (0.0, 1000000.0]"),
    "reward_error_floor_m": ([0.0, -1.0, True, "0.1", NAN], "a number in (0.0, 1000000.0]"),
    "render_size_px": ([63, 5000, 512.0, True, "512"], "an integer in [64, 4096]"),
}


def test_every_field_has_bad_value_cases():
    assert set(BAD_VALUES) == {f.name for f in dataclasses.fields(TrackingConfig)}


@pytest.mark.parametrize(
    "field, value",
    [(field, value) for field, (values, _) in BAD_VALUES.items() for value in values],
    ids=lambda v: repr(v) if not isinstance(v, str) or v not in BAD_VALUES else v,
)
def test_bad_values_are_rejected_with_field_and_range(field, value):
    allowed = BAD_VALUES[field][1]
    with pytest.raises(ValueError) as raised:
        TrackingConfig(**{field: value})
    message = str(raised.value)
    assert f"TrackingConfig.{field}=" in message
    assert "allowed:" in message and allowed in message, message


@pytest.mark.parametrize(
    "values, low, high",
    [
        ({"init_min_distance_km": 2.0}, "init_min_distance_km", "init_max_distance_km"),
        ({"init_max_distance_km": 0.01}, "init_min_distance_km", "init_max_distance_km"),
        ({"min_distance_km": 1.6}, "min_distance_km", "max_distance_km"),
        ({"max_depth_m": 14.99}, "depth_m", "max_depth_m"),
    ],
)
def test_ordered_pairs_name_both_fields(values, low, high):
    with pytest.raises(ValueError) as raised:
        TrackingConfig(**values)
    message = str(raised.value)
    assert f"TrackingConfig.{low}=" in message and f"allowed: {low} <= {high}" in message, message


def test_largest_accepted_values_stay_finite():
    """The upper bounds keep every observation and reward finite in float32."""
    from rostrack_mpe import tracking_v0

    env = tracking_v0.vector_env(
        num_envs=2, speed_mps=100.0, dt_s=3600.0, reward_lambda=1000.0, error_shaping=1000.0,
        init_max_distance_km=1000.0, max_distance_km=1000.0, max_target_speed_mps=100.0,
        target_motion="constant_velocity", range_noise_m=1e6,
    )  # fmt: skip
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, reward, *_ = env.step(np.ones((2, 1, 1)))
        assert np.isfinite(obs).all() and np.isfinite(reward).all()


def test_good_edge_values_are_accepted():
    TrackingConfig(depth_m=0.0, range_noise_m=0.0, range_dropout=0.0, ls_window=4, yaw_noise_std_rad=0.0)
    TrackingConfig(ls_window=None, max_range_km=None, max_depth_m=None)
    TrackingConfig(depth_m=15.0, max_depth_m=15.0, range_dropout=0.999, min_distance_km=1.5)
    TrackingConfig(num_trackers=64, num_targets=64, max_yaw_step_rad=math.pi)


def test_replace_and_from_dict_validate_too():
    cfg = TrackingConfig()
    with pytest.raises(ValueError, match=r"TrackingConfig\.depth_m"):
        cfg.replace(depth_m=-1.0)
    with pytest.raises(ValueError, match=r"TrackingConfig\.ls_window"):
        TrackingConfig.from_dict({"ls_window": 2})
    assert TrackingConfig.from_dict(cfg.to_dict()) == cfg


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match=r"unknown TrackingConfig field\(s\) \['depht_m'\]") as raised:
        TrackingConfig.from_dict({"depht_m": 15.0, "num_trackers": 2})
    assert "depth_m" in str(raised.value)  # the allowed names are listed


def test_unknown_keyword_overrides_list_the_allowed_fields():
    for make in (lambda: tracking_v0.parallel_env(num_tracker=2), lambda: tracking_v0.vector_env(2, foo=1)):
        with pytest.raises(ValueError, match=r"unknown TrackingConfig field\(s\) \['(num_tracker|foo)'\]; allowed: .*num_trackers"):
            make()


@pytest.mark.parametrize("config", [{"depth_m": 15.0}, {}, "test1", 0])
def test_a_config_that_is_not_a_tracking_config_is_refused(config):
    for make in (lambda: tracking_v0.parallel_env(config), lambda: tracking_v0.vector_env(2, config)):
        with pytest.raises(ValueError, match=r"config=\w+ is invalid; allowed: None or a TrackingConfig"):
            make()


def test_presets():
    with pytest.raises(ValueError, match="unknown preset 'nope'; allowed: test1, test2a, test2b"):
        TrackingConfig.preset("nope")
    assert TrackingConfig.preset("test1").error_threshold_m == 0.0
    assert TrackingConfig.preset("test2a").error_threshold_m == 1.0
    assert TrackingConfig.preset("test2b").error_threshold_m == 0.3
    assert TrackingConfig.preset("test2a", depth_m=200.0).depth_m == 200.0
    with pytest.raises(ValueError, match=r"TrackingConfig\.depth_m"):
        TrackingConfig.preset("test1", depth_m=-3.0)


@pytest.mark.parametrize("field", ["dt_s", "speed_mps", "range_noise_m", "max_distance_km", "max_current_mps"])
def test_infinite_values_are_rejected(field):
    with pytest.raises(ValueError, match=f"TrackingConfig.{field}"):
        TrackingConfig(**{field: math.inf})


@pytest.mark.parametrize("change", [{"num_trackers": np.int64(2)}, {"depth_m": np.float32(15.0)}, {"ls_window": np.int32(30)}])
def test_numpy_scalars_are_accepted(change):
    TrackingConfig(**change)


# --------------------------------------------------------------------------- actions
B, N = 3, 2


@pytest.fixture
def venv():
    env = tracking_v0.vector_env(num_envs=B, num_trackers=N)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("shape", [(B, N, 2), (B + 1, N, 1), (B, N + 1, 1), (N, 1), (B,), (), (B, N, 1, 1)])
def test_vector_env_rejects_wrong_action_shapes(venv, shape):
    with pytest.raises(ValueError, match=r"actions have shape .*expected \(3, 2, 1\)"):
        venv.step(np.zeros(shape))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_vector_env_rejects_non_finite_actions(venv, bad):
    actions = np.zeros((B, N, 1))
    actions[1, 0, 0] = bad
    with pytest.raises(ValueError, match="NaN or inf"):
        venv.step(actions)
    with pytest.raises(ValueError, match=r"first at env 1, tracker 0"):
        venv.step(actions)


@pytest.mark.parametrize("bad", [np.full((B, N, 1), 0.5 + 0.5j), np.full((B, N, 1), "0.5"), np.full((B, N, 1), None)])
def test_vector_env_rejects_actions_that_are_not_real_numbers(venv, bad):
    with pytest.raises(ValueError, match="actions have dtype .*allowed: real numbers"):
        venv.step(bad)


def test_vector_env_accepts_and_clips(venv):
    other = tracking_v0.vector_env(num_envs=B, num_trackers=N)
    other.reset(seed=0)
    for step in range(30):
        sign = 1.0 if step % 10 < 6 else -1.0
        big = np.full((B, N, 1), 5.0 * sign)  # float64, out of range
        unit = np.full((B, N), sign, dtype=np.float32)  # [B, N] float32 is accepted too
        obs_a, rew_a, term_a, trunc_a, _ = venv.step(big)
        obs_b, rew_b, term_b, trunc_b, _ = other.step(unit)
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(rew_a, rew_b)
        np.testing.assert_array_equal(term_a, term_b)
    venv.step([[[0.5]] * N] * B)  # nested lists work


def test_parallel_env_action_checks():
    env = tracking_v0.parallel_env(num_trackers=N)
    env.reset(seed=0)
    ok = {a: np.zeros(1, dtype=np.float32) for a in env.agents}
    with pytest.raises(ValueError, match=r"action of tracker_1 has shape \(2,\); expected \(1,\)"):
        env.step({**ok, "tracker_1": np.zeros(2)})
    with pytest.raises(ValueError, match=r"actions are missing for \['tracker_0'\]"):
        env.step({"tracker_1": np.zeros(1)})
    with pytest.raises(ValueError, match=r"actions are missing for \['tracker_0'\]"):
        env.step({**ok, "tracker_0": None})
    with pytest.raises(ValueError, match="action of tracker_0 contains NaN or inf"):
        env.step({**ok, "tracker_0": np.array([math.nan])})
    with pytest.raises(ValueError, match="action of tracker_1 contains NaN or inf"):
        env.step({**ok, "tracker_1": np.array([math.inf], dtype=np.float32)})
    with pytest.raises(ValueError, match=r"unknown or finished agents \['tracker_7'\]"):
        env.step({**ok, "tracker_7": np.zeros(1)})
    with pytest.raises(ValueError, match="the actions of tracker_0 have dtype complex128"):
        env.step({**ok, "tracker_0": np.array([0.5 + 1j])})
    with pytest.raises(ValueError, match="the actions of tracker_1 have dtype object"):
        env.step({**ok, "tracker_1": datetime.datetime(2026, 1, 1)})
    # After refused steps the episode is untouched: same as a fresh env.
    twin = tracking_v0.parallel_env(num_trackers=N)
    twin.reset(seed=0)
    for _ in range(20):
        a = env.step({"tracker_0": np.array([5.0]), "tracker_1": np.array([-9.0], dtype=np.float64)})[0]
        b = twin.step({"tracker_0": np.array([1.0], dtype=np.float32), "tracker_1": -1.0})[0]
        for agent in env.possible_agents:
            np.testing.assert_array_equal(a[agent], b[agent])


@pytest.mark.parametrize("seed", ["12", 1.5, -1, True, [0, 1], [0, 1, 2, 3], [0, -1, 2], [0, 1.0, 2], np.array([[0, 1, 2]])])
def test_vector_env_rejects_bad_seeds(venv, seed):
    with pytest.raises(ValueError, match=r"seed=.* is invalid; allowed: None, an integer >= 0 .*a sequence of 3"):
        venv.reset(seed=seed)


def test_vector_env_accepts_seed_forms(venv):
    obs, _ = venv.reset(seed=np.int64(4))
    for same in ([4, 5, 6], (4, 5, 6), np.arange(4, 7), [np.int32(4), 5, 6]):
        np.testing.assert_array_equal(venv.reset(seed=same)[0], obs)
    venv.reset(seed=[None, 5, None])


@pytest.mark.parametrize("seed", ["12", 1.5, -1, True, [0]])
def test_parallel_and_gym_envs_reject_bad_seeds(seed):
    from rostrack_mpe.gym_env import TrackingGymEnv

    for env in (tracking_v0.parallel_env(), TrackingGymEnv()):
        with pytest.raises(ValueError, match=r"seed=.* is invalid; allowed: None or an integer >= 0"):
            env.reset(seed=seed)


def test_set_state_checks_every_shape(venv):
    import copy

    good = venv.get_state()
    cases = [
        ("world", "tracker_pos", np.zeros((B + 1, N, 2)), r"state\['world'\]\['tracker_pos'\] has shape \(4, 2, 2\); expected shape \(3, 2, 2\)"),
        ("estimator", "sums", np.zeros((B, 2, 9)), r"state\['estimator'\]\['sums'\] has shape"),
        ("tape", "range_noise", None, r"state\['tape'\]\['range_noise'\] is missing"),
        (None, "depth_km_sq", np.zeros((B,)), r"state\['depth_km_sq'\] has shape \(3,\)"),
        (None, "obs", np.zeros((B, N, 3), dtype=np.float32), r"state\['obs'\] has shape"),
        (None, "rngs", good["rngs"][:2], r"state\['rngs'\] has 2 generators; expected one per env"),
        ("world", "bogus", np.zeros(B), r"state\['world'\] has unknown key\(s\) \['bogus'\]"),
    ]
    for group, key, value, message in cases:
        bad = copy.deepcopy(good)
        where = bad if group is None else bad[group]
        if value is None:
            del where[key]
        else:
            where[key] = value
        with pytest.raises(ValueError, match=message):
            venv.set_state(bad)
    np.testing.assert_array_equal(venv.get_state()["world"]["tracker_pos"], good["world"]["tracker_pos"])
    venv.set_state(good)


def _aec_cycle(env, actions):
    for agent, action in zip(env.possible_agents, actions):
        assert env.agent_selection == agent
        env.step(action)


def test_raw_aec_env_uses_the_parallel_checks():
    env = tracking_v0.raw_env(num_trackers=N)
    env.reset(seed=0)
    # parallel_to_aec collects actions; the check runs when the last agent acts.
    with pytest.raises(ValueError, match=r"shape \(2,\); expected \(1,\)"):
        _aec_cycle(env, [np.zeros(1), np.zeros(2)])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or inf"):
        _aec_cycle(env, [np.array([math.nan]), np.zeros(1)])


def test_wrapped_aec_env_checks_and_clips():
    """tracking_v0.env() checks like the parallel env, at the step of the agent that sent the action,
    and clips out-of-range actions silently (no PettingZoo ClipOutOfBoundsWrapper warning)."""
    env = tracking_v0.env(num_trackers=N)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action of tracker_0 contains NaN or inf"):
        env.step(np.array([math.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="action of tracker_0 contains NaN or inf"):
        env.step(math.inf)
    with pytest.raises(ValueError, match=r"action of tracker_0 has shape \(2,\); expected \(1,\)"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match="the actions of tracker_0 have dtype complex128"):
        env.step(np.array([0.5 + 1j]))
    # Out of range: clipped without a warning, identical to the bound; a Python float is accepted.
    env.reset(seed=0)
    twin = tracking_v0.env(num_trackers=N)
    twin.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(10):
            _aec_cycle(env, [np.array([5.0]), -3.0])
            _aec_cycle(twin, [np.array([1.0], dtype=np.float32), np.array([-1.0], dtype=np.float32)])
    for agent in env.possible_agents:
        np.testing.assert_array_equal(env.observe(agent), twin.observe(agent))


# --------------------------------------------------------------------------- reward sanity
LAMBDA = TrackingConfig().reward_lambda


def test_no_distance_reward_or_terminal_before_the_first_estimate():
    """Steps 1-2: fewer than 4 ranges, q_hat is the tracker itself (d_hat = 0 < d_min) yet no
    terminal fires and r_d = 0; the reward is r_e = lambda (0.5 - e) alone (e > e_th)."""
    venv = tracking_v0.vector_env(num_envs=200, autoreset=False)
    obs, info = venv.reset(seed=0)
    assert not info["has_estimate"].any()
    for step in (1, 2):
        obs, reward, terminated, truncated, info = venv.step(np.full((200, 1, 1), 0.8))
        assert not info["has_estimate"].any(), step
        assert not terminated.any() and not truncated.any()
        error_km = info["error_m"][:, 0] / 1000.0
        np.testing.assert_allclose(reward[:, 0], LAMBDA * (0.5 - error_km), rtol=0, atol=1e-6)
        parts = split_observation(obs, venv.config)
        assert not parts.has_estimate.any() and np.all(parts.to_estimate == 0.0)
    obs, reward, terminated, truncated, info = venv.step(np.full((200, 1, 1), 0.8))
    assert info["has_estimate"].all()  # the 4th range (step 3) gives the first estimate
    assert np.all(info["num_points"] == 4)


def _paper_reward(info, d_hat_km, cfg):
    error = info["error_m"][:, 0] / 1000.0
    r_e = np.where(error > cfg.error_threshold_m / 1000.0, cfg.reward_lambda * (0.5 - error), 1.0)
    r_d = np.where(d_hat_km > cfg.distance_threshold_km, cfg.reward_lambda * (0.5 - d_hat_km), 1.0)
    return r_e + r_d


def test_d_max_terminates_with_minus_100():
    """Circle for 8 steps (an estimate), then fly straight away from q_hat: the step on which
    d_hat first exceeds 1.5 km terminates, and its reward is r_e + r_d - 100."""
    num_envs = 20
    venv = tracking_v0.vector_env(num_envs=num_envs, autoreset=False)
    cfg = venv.config
    obs, _ = venv.reset(seed=7)
    ended = np.zeros(num_envs, dtype=bool)
    for step in range(1, 120):
        parts = split_observation(obs, cfg)
        away = np.arctan2(-parts.to_estimate[..., 0, 1], -parts.to_estimate[..., 0, 0])
        turn = np.remainder(away - parts.heading + math.pi, 2 * math.pi) - math.pi
        actions = np.clip(turn / cfg.max_yaw_step_rad, -1, 1) if step > 8 else np.ones((num_envs, 1))
        obs, reward, terminated, truncated, info = venv.step(actions[..., None])
        est, p = venv.world.estimator.position[:, 0], venv.world.state.tracker_pos[:, 0]
        d_hat = np.linalg.norm(p - est, axis=1)
        live = ~ended
        far = d_hat > cfg.max_distance_km
        np.testing.assert_array_equal(terminated[live, 0], far[live])
        hit = live & far
        expected = _paper_reward(info, d_hat, cfg) - 100.0
        np.testing.assert_allclose(reward[hit, 0], expected[hit], rtol=0, atol=1e-4)
        assert np.all(reward[hit, 0] < -99.0)
        ended |= terminated[:, 0]
        if ended.all():
            break
    assert ended.all()
    assert not truncated.any()


def test_truncation_at_max_cycles():
    venv = tracking_v0.vector_env(num_envs=10, max_cycles=25, autoreset=False)
    venv.reset(seed=1)
    for step in range(1, 26):
        obs, reward, terminated, truncated, info = venv.step(np.full((10, 1, 1), 0.9))  # a 110 m circle
        assert not terminated.any()
        assert truncated.all() == (step == 25) and truncated.any() == (step == 25)
    env = tracking_v0.parallel_env(max_cycles=25)
    env.reset(seed=1)
    for step in range(1, 26):
        _, _, terms, truncs, _ = env.step({"tracker_0": np.array([0.9])})
    assert truncs == {"tracker_0": True} and terms == {"tracker_0": False}
    assert env.agents == []
