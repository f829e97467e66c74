"""The baseline paths (rostrack_mpe.policies) on both faces of the tracking world.

Measured with seed 0 over 100 episodes of 200 steps (window 30, Gaussian 1 m noise, +1 % bias),
autoreset off (an episode that terminates keeps stepping, so step 200 is always read):
PredefinedPath at 15 m depth (R = 110 m): 100/100 under 1 m at step 200, median 0.28 m, 1 episode
terminated by d_min; at 200 m depth (R = 283 m): 83/100 under 1 m, median 0.60 m, 1 terminated by
d_min, none by d_max. ReferenceOrbit (the public code's 110 m heuristic, unclipped as there): 100/100,
median 0.29 m at 15 m, but 46 of the episodes pass within d_min = 20 m of the estimate on the way in
(terminated, -1). Its clipped version (rostrack's earlier one): 100/100, median 0.31 m at 15 m;
85/100, median 0.64 m at 200 m; 50 (52) episodes terminated; slower to converge than the
predefined path (median 1.7 m at step 50 against 0.43 m).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rostrack_mpe import tracking_v0
from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.policies import (
    PredefinedPath,
    ReferenceOrbit,
    StraightRun,
    split_observation,
)

EPISODES = 100
STEPS = 200
FAR_REWARD = -50.0  # a step whose shared reward is below this carried the -100 d_max penalty


# The largest |action| of the unclipped ReferenceOrbit: its orbit law at theta = pi (110 m circle).
UNCLIPPED_MAX = 0.4 * (math.pi + 0.7) - (1.0 - 64.181 * 110.0**-0.872)


def action_bound(policy) -> float:
    return 1.0 if policy.clip_actions else UNCLIPPED_MAX + 1e-6


def run_batch(policy_cls, num_envs=EPISODES, steps=STEPS, seed=0, policy_kwargs=None, **config):
    """Run ``steps`` steps without auto-reset; collect per-step arrays. A policy that asks for
    unclipped actions (``clip_actions`` False) gets an env that does not clip them."""
    policy = policy_cls(TrackingConfig(**config), **(policy_kwargs or {}))
    venv = tracking_v0.vector_env(num_envs=num_envs, autoreset=False, clip_actions=policy.clip_actions, **config)
    obs, info = venv.reset(seed=seed)
    policy.reset()
    log = {"error_m": [], "reward": [], "terminated": [], "truncated": [], "degenerate": [], "has_estimate": [],
           "d_hat": [], "obs_finite": [], "tracker_to_target": []}  # fmt: skip
    for _ in range(steps):
        actions = policy(obs)
        assert actions.shape == (num_envs, venv.config.num_trackers, 1)
        assert actions.dtype == np.float32
        assert np.all(np.abs(actions) <= action_bound(policy))
        obs, reward, terminated, truncated, info = venv.step(actions)
        state, est = venv.world.state, venv.world.estimator
        log["error_m"].append(info["error_m"])
        log["reward"].append(reward[:, 0])
        log["terminated"].append(terminated[:, 0])
        log["truncated"].append(truncated[:, 0])
        log["degenerate"].append(info["degenerate"])
        log["has_estimate"].append(info["has_estimate"])
        log["d_hat"].append(np.linalg.norm(state.tracker_pos[:, :, None, :] - est.position[:, None, :, :], axis=-1))
        log["obs_finite"].append(np.isfinite(obs).all(axis=(1, 2)))
        log["tracker_to_target"].append(np.linalg.norm(state.tracker_pos[:, 0, :] - state.target_pos[:, 0, :], axis=-1))
    return policy, {k: np.array(v) for k, v in log.items()}


def far_terminations(log):
    return log["terminated"] & (log["reward"] < FAR_REWARD)


# --------------------------------------------------------------------------- localisation
def test_predefined_path_localises_15m_target_under_1m():
    policy, log = run_batch(PredefinedPath, depth_m=15.0)
    assert policy.radius_km == pytest.approx(1.1 * TrackingConfig().min_turning_radius_km)
    final = log["error_m"][-1, :, 0]
    fraction = float(np.mean(final < 1.0))
    median = float(np.median(final))
    print(f"predefined path 15 m: {fraction:.2f} under 1 m at step {STEPS}, median {median:.3f} m")
    assert fraction >= 0.95
    assert median < 0.5
    assert not far_terminations(log).any()
    # The controller flies the circle it aims for: at the end, |p - q_hat| stays within 2 m of R.
    d_hat = log["d_hat"][-50:, :, 0, 0] * 1000.0
    assert np.all(np.abs(d_hat - 1000.0 * policy.radius_km) < 2.0)


def test_predefined_path_at_200m_depth():
    policy, log = run_batch(PredefinedPath, depth_m=200.0)
    assert policy.radius_km == pytest.approx(math.sqrt(2.0) * 0.2)  # 283 m
    final = log["error_m"][-1, :, 0]
    terminated = log["terminated"].any(axis=0)
    fraction, median = float(np.mean(final < 1.0)), float(np.median(final))
    print(f"predefined path 200 m: {fraction:.2f} under 1 m, median {median:.3f} m, {terminated.sum()} terminated")
    # Seen: 83/100 under 1 m, median 0.60 m, 1 episode ends (d_min: a poor early estimate
    # lands next to the tracker), none from d_max.
    assert terminated.sum() <= 5
    assert not far_terminations(log).any()
    assert median < 1.0
    assert fraction >= 0.7
    d_hat = log["d_hat"][-50:, :, 0, 0] * 1000.0
    assert np.all(np.abs(d_hat - 1000.0 * policy.radius_km) < 3.0)


@pytest.mark.parametrize("policy_cls", [PredefinedPath, ReferenceOrbit])
def test_orbits_stay_within_d_max(policy_cls):
    _, log = run_batch(policy_cls)
    assert not far_terminations(log).any()
    assert log["d_hat"].max() < TrackingConfig().max_distance_km
    assert log["obs_finite"].all()


def test_reference_orbit_localises_and_compares():
    _, log = run_batch(ReferenceOrbit)
    final = log["error_m"][-1, :, 0]
    terminated = log["terminated"].any(axis=0)
    print(f"reference orbit: {np.mean(final < 1.0):.2f} under 1 m, median {np.median(final):.3f} m, "
          f"{terminated.sum()} terminated (d_min)")  # fmt: skip
    # It localises as well in the steady state, but its approach crosses the estimate: many
    # episodes end by d_min (-1), none by d_max.
    assert np.mean(final < 1.0) >= 0.9
    assert np.all(log["reward"][log["terminated"]] > FAR_REWARD)


def test_straight_run_is_degenerate_but_finite():
    _, log = run_batch(StraightRun)
    error = log["error_m"][:, :, 0]
    assert np.isfinite(error).all() and log["obs_finite"].all()
    # From the 4th point on the LS sees collinear observers only: flagged, never solved.
    assert log["degenerate"][2:].all()
    assert not log["has_estimate"].any()
    # No LS blow-up (the public code reached 3.6-86 km): q_hat stays the tracker's own position
    # (the no-estimate convention), so the error is exactly the tracker-target distance. That
    # distance itself grows to ~6-7 km over 200 steps of 30 m; the estimate never exceeds it.
    np.testing.assert_allclose(error, 1000.0 * log["tracker_to_target"], rtol=1e-9)
    assert np.all(error[:100] < 5000.0)
    # Never terminated: without an estimate d_hat is undefined, so d_max never fires.
    assert not log["terminated"].any()


# --------------------------------------------------------------------------- PettingZoo face
@pytest.mark.parametrize("policy_cls", [PredefinedPath, ReferenceOrbit, StraightRun])
def test_act_dict_runs_a_full_parallel_episode(policy_cls):
    policy = policy_cls(TrackingConfig())
    env = tracking_v0.parallel_env(clip_actions=policy.clip_actions)
    observations, _ = env.reset(seed=3)
    policy.reset()
    steps = 0
    while env.agents:
        actions = policy.act_dict(observations)
        assert set(actions) == set(env.agents)
        for action in actions.values():
            assert action.shape == (1,) and action.dtype == np.float32
            # in the action space, except the unclipped turns of the public code's controller
            assert env.action_space("tracker_0").contains(action) or (not policy.clip_actions and abs(action[0]) <= action_bound(policy))
        observations, rewards, terminations, truncations, infos = env.step(actions)
        steps += 1
    assert steps == env.config.max_cycles or any(terminations.values())


@pytest.mark.parametrize("policy_cls", [PredefinedPath, ReferenceOrbit, StraightRun])
def test_batch_and_one_env_paths_agree(policy_cls):
    """The same seed gives the same episode on both faces; the two call paths act the same."""
    seed = 11
    env = tracking_v0.parallel_env()
    venv = tracking_v0.vector_env(num_envs=1, autoreset=False)
    one, batch = policy_cls(env.config), policy_cls(venv.config)
    observations, _ = env.reset(seed=seed)
    obs, _ = venv.reset(seed=seed)
    one.reset()
    batch.reset()
    for _ in range(60):
        if not env.agents:
            break
        np.testing.assert_array_equal(observations["tracker_0"], obs[0, 0])
        a_dict = one.act_dict(observations)
        a_batch = batch(obs)
        np.testing.assert_array_equal(a_dict["tracker_0"], a_batch[0, 0])
        observations, *_ = env.step(a_dict)
        obs, *_ = venv.step(a_batch)


def test_one_observation_repeated_in_a_batch_gives_one_action():
    venv = tracking_v0.vector_env(num_envs=8, autoreset=False)
    policy = PredefinedPath(venv.config)
    obs, _ = venv.reset(seed=5)
    for _ in range(40):
        obs, *_ = venv.step(policy(obs))
    for row in range(8):
        tiled = np.repeat(obs[row : row + 1], 5, axis=0)
        actions = policy(tiled)
        assert np.all(actions == actions[0])
        assert actions[0, 0, 0] == policy(obs)[row, 0, 0]


def test_act_dict_rejects_missing_agents():
    env = tracking_v0.parallel_env(num_trackers=2)
    policy = PredefinedPath(env.config)
    observations, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="tracker_1"):
        policy.act_dict({"tracker_0": observations["tracker_0"]})
    with pytest.raises(ValueError, match="expected"):
        policy(np.zeros((4, 2, 3), dtype=np.float32))


# --------------------------------------------------------------------------- layouts and N x M
LAYOUT_CONFIGS = {
    "reference_layout": {"observation_layout": "reference"},
    "reference_all": {"observation_layout": "reference", "reward_form": "reference", "max_range_km": 0.9,
                      "range_dropout": 0.1, "max_depth_m": 300.0},  # fmt: skip
    "3x2_paper": {"num_trackers": 3, "num_targets": 2},
    "3x2_reference": {"num_trackers": 3, "num_targets": 2, "observation_layout": "reference"},
}


@pytest.mark.parametrize("name", LAYOUT_CONFIGS)
@pytest.mark.parametrize("policy_cls", [PredefinedPath, ReferenceOrbit, StraightRun])
def test_policies_on_other_layouts_and_sizes(name, policy_cls):
    venv = tracking_v0.vector_env(num_envs=16, **LAYOUT_CONFIGS[name])  # auto-reset on
    n = venv.config.num_trackers
    policy = policy_cls(venv.config)
    obs, _ = venv.reset(seed=2)
    policy.reset()
    for _ in range(250):
        actions = policy(obs)
        assert actions.shape == (16, n, 1) and actions.dtype == np.float32
        assert np.isfinite(actions).all() and np.all(np.abs(actions) <= action_bound(policy))
        obs, _, terminated, truncated, _ = venv.step(actions)
        policy.reset(terminated[:, 0] | truncated[:, 0])
    env = tracking_v0.parallel_env(**LAYOUT_CONFIGS[name])
    observations, _ = env.reset(seed=2)
    policy.reset()
    while env.agents:
        actions = policy.act_dict(observations)
        assert set(actions) == set(env.possible_agents)
        observations, *_ = env.step(actions)


def test_reference_layout_circles_the_observed_depth():
    """In the reference layout the depth is in the observation: R follows each episode's depth."""
    _, log = run_batch(PredefinedPath, num_envs=20, observation_layout="reference", depth_m=200.0)
    d_hat = log["d_hat"][-30:, :, 0, 0]
    np.testing.assert_allclose(d_hat, math.sqrt(2.0) * 0.2, atol=0.003)


def test_predefined_path_follows_the_nearest_estimated_target():
    cfg = TrackingConfig(num_targets=2)
    policy = PredefinedPath(cfg, pre_estimate_action=0.25)
    obs = np.zeros((3, 1, cfg.obs_dim), dtype=np.float32)
    obs[:, 0, 2] = 1.0  # v = (1, 0) m/s: heading east
    # Row 0: no estimate at all -> the pre-estimate turn.
    # Row 1: target 0 far ahead, target 1 not estimated -> head for target 0.
    obs[1, 0, 4:6] = (-1.0, 0.0)  # p - q_hat_0: q_hat_0 1 km east
    # Row 2: target 0 1 km north, target 1 just 0.3 km south -> follow target 1, turn right.
    obs[2, 0, 4:6] = (0.0, -1.0)
    obs[2, 0, 6:8] = (0.0, 0.3)
    actions = policy(obs)[:, 0, 0]
    assert actions[0] == pytest.approx(0.25)
    assert abs(actions[1]) < 0.3  # 1 km out the vector field aims 4 degrees off the centre
    assert actions[2] == pytest.approx(-1.0)
    fixed = PredefinedPath(cfg, target=0)
    assert fixed(obs)[2, 0, 0] == pytest.approx(1.0)


# --------------------------------------------------------------------------- controller details
def test_predefined_radius_rules():
    cfg = TrackingConfig()
    assert PredefinedPath(cfg, depth_m=15.0).radius_km == pytest.approx(1.1 * cfg.min_turning_radius_km)
    assert PredefinedPath(cfg, depth_m=300.0).radius_km == pytest.approx(math.sqrt(2.0) * 0.3)
    assert PredefinedPath(cfg.replace(depth_m=20.0, max_depth_m=250.0)).radius_km == pytest.approx(math.sqrt(2.0) * 0.25)
    assert PredefinedPath(cfg, radius_km=0.5).radius_km == 0.5
    for bad in ({"depth_m": -1.0}, {"radius_km": 0.0}, {"pre_estimate_action": 2.0}, {"target": 1}, {"lookahead_km": math.nan}):
        with pytest.raises(ValueError):
            PredefinedPath(cfg, **bad)


def test_predefined_path_is_not_bang_bang():
    venv = tracking_v0.vector_env(num_envs=10, autoreset=False)
    policy = PredefinedPath(venv.config)
    obs, _ = venv.reset(seed=0)
    actions = []
    for _ in range(200):
        a = policy(obs)
        actions.append(a[:, 0, 0])
        obs, *_ = venv.step(a)
    steady = np.array(actions[150:])
    # On the 110 m circle the command settles near the steady turn 2 asin(L / 2R) / 0.3 = 0.91.
    expected = 2.0 * math.asin(venv.config.step_length_km / (2.0 * policy.radius_km)) / venv.config.max_yaw_step_rad
    assert np.all(np.abs(np.abs(steady) - expected) < 0.05)


def test_reference_orbit_formula_and_state():
    cfg = TrackingConfig(observation_layout="reference")
    policy = ReferenceOrbit(cfg)
    assert policy.alpha_r == pytest.approx(64.181 * 110.0 ** -0.872)
    assert policy.alpha_r == pytest.approx(1.065, abs=1e-3)

    def obs_with(heading, rel):
        o = np.zeros((1, 1, cfg.obs_dim), dtype=np.float32)
        o[0, 0, 0:2] = 0.001 * np.cos(heading), 0.001 * np.sin(heading)
        o[0, 0, 4:6] = rel  # q_hat - p
        o[0, 0, 7] = 0.015
        return o

    far_left = obs_with(0.0, (0.0, 0.5))  # estimate 500 m to the left (north), heading east
    near_ahead = obs_with(0.0, (0.06, 0.04))  # 72 m away, 34 degrees to the left
    policy.reset()
    assert policy(far_left)[0, 0, 0] == -1.0  # k = 1
    assert policy(far_left)[0, 0, 0] == 1.0  # k = 2, approach: beta - psi = pi/2 -> +1, direction +1
    assert policy(near_ahead)[0, 0, 0] == 0.0  # k = 3 still approach: within pi/4 -> 0
    assert policy.direction[0, 0] == 1.0
    theta = math.atan2(np.float32(0.04), np.float32(0.06))
    expected = 0.4 * (theta + 0.7) * 1.0 - (1.0 - policy.alpha_r)
    assert policy(near_ahead)[0, 0, 0] == pytest.approx(expected, abs=1e-6)  # k = 4: orbit
    # The orbit law exceeds 1 when the estimate is behind: not clipped, as in the public code.
    behind = obs_with(0.0, (-0.05, 0.001))
    theta = math.acos(np.float32(-0.05) / math.hypot(np.float32(-0.05), np.float32(0.001)))
    unclipped = 0.4 * (theta + 0.7) * 1.0 - (1.0 - policy.alpha_r)
    assert unclipped > 1.5 and policy(behind)[0, 0, 0] == pytest.approx(unclipped, abs=1e-6)
    # No estimate (slot exactly zero): -1, turning so the LS gets non-collinear points.
    assert policy(obs_with(0.0, (0.0, 0.0)))[0, 0, 0] == -1.0
    # reset(mask) restarts only the masked rows.
    batch = np.concatenate([near_ahead, near_ahead])
    policy.reset()
    for _ in range(5):
        policy(batch)
    policy.reset(np.array([True, False]))
    assert policy.step_count.tolist() == [[0], [5]]
    assert policy.direction[0, 0] == -1.0
    assert policy(batch)[0, 0, 0] == -1.0  # row 0 is on its first call again


def test_reference_orbit_before_the_first_estimate_and_its_clipped_version():
    """Calls 2-3 have no estimate (slot zero): the public code's bang-bang branch steers toward
    beta = atan2(0, 0) = 0, i.e. heading 0; the clipped version turns -1 instead. Heading south
    (3 pi / 2): psi - beta > pi, so +1 and direction +1; heading north: -1; 0.5 rad: within pi/4, 0."""
    cfg = TrackingConfig()

    def no_estimate(heading):
        o = np.zeros((1, 1, cfg.obs_dim), dtype=np.float32)
        o[0, 0, 0:2] = 0.1, 0.2  # position
        o[0, 0, 2:4] = math.cos(heading), math.sin(heading)  # velocity (paper layout, m/s)
        return o

    for heading, turn, direction in ((1.5 * math.pi, 1.0, 1.0), (0.5 * math.pi, -1.0, -1.0), (0.5, 0.0, -1.0)):
        faithful, clipped = ReferenceOrbit(cfg), ReferenceOrbit(cfg, clipped=True)
        for policy in (faithful, clipped):
            policy.reset()
            assert policy(no_estimate(heading))[0, 0, 0] == -1.0  # k = 1: -1 in both
        assert faithful(no_estimate(heading))[0, 0, 0] == turn  # k = 2
        assert faithful.direction[0, 0] == direction
        assert clipped(no_estimate(heading))[0, 0, 0] == -1.0
    # the clipped version also clips the orbit law; its flag keeps the env's clipping
    assert faithful.clip_actions is False and clipped.clip_actions is True
    with pytest.raises(ValueError, match=r"clipped=1 is invalid; allowed: True or False"):
        ReferenceOrbit(cfg, clipped=1)


def test_an_env_with_clip_actions_off_applies_the_unclipped_turn():
    """The public env turns by 0.3 a for any a (reference section 1.4); ours clips unless told."""
    headings = {}
    for clip in (True, False):
        venv = tracking_v0.vector_env(num_envs=2, autoreset=False, clip_actions=clip)
        venv.reset(seed=0)
        before = venv.world.state.heading.copy()
        venv.step(np.array([[[1.5]], [[-0.5]]]))
        headings[clip] = np.remainder(venv.world.state.heading - before + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(headings[True][:, 0], [0.3, -0.15])
    np.testing.assert_allclose(headings[False][:, 0], [0.45, -0.15])


def test_reference_orbit_reset_with_autoreset():
    venv = tracking_v0.vector_env(num_envs=32, max_cycles=40)
    policy = ReferenceOrbit(venv.config)
    obs, _ = venv.reset(seed=4)
    policy.reset()
    for _ in range(130):
        obs, _, terminated, truncated, _ = venv.step(policy(obs))
        done = terminated[:, 0] | truncated[:, 0]
        policy.reset(done)
        assert np.all(policy.step_count[done] == 0)
        assert np.all(policy.step_count[~done] == venv.world.state.step_count[~done, None])


def test_reference_orbit_reset_with_a_batch_of_another_size_starts_fresh():
    # evaluate_policy's last, smaller batch: reset(np.ones(b)) while the state is sized for the first.
    cfg = TrackingConfig()
    policy = ReferenceOrbit(cfg)
    first = tracking_v0.vector_env(num_envs=8, config=cfg, autoreset=False)
    obs, _ = first.reset(seed=0)
    policy.reset(np.ones(8, dtype=bool))
    for _ in range(5):
        obs, *_ = first.step(policy(obs))
    second = tracking_v0.vector_env(num_envs=3, config=cfg, autoreset=False)
    obs, _ = second.reset(seed=0)
    policy.reset(np.ones(3, dtype=bool))
    assert policy.step_count.shape == (0, 1)
    fresh = ReferenceOrbit(cfg)
    np.testing.assert_array_equal(policy(obs), fresh(obs))
    assert policy.step_count.tolist() == [[1]] * 3
    with pytest.raises(ValueError, match=r"reset mask has shape \(3, 2\); expected \(B,\) or \(B, 1\)"):
        policy.reset(np.ones((3, 2), dtype=bool))


def test_split_observation_matches_the_world():
    for layout in ("paper", "reference"):
        venv = tracking_v0.vector_env(num_envs=4, autoreset=False, num_trackers=2, num_targets=3,
                                      observation_layout=layout, max_depth_m=100.0)  # fmt: skip
        obs, _ = venv.reset(seed=1)
        for _ in range(6):
            obs, *_ = venv.step(np.full((4, 2, 1), 0.7))
        parts = split_observation(obs, venv.config)
        state, est = venv.world.state, venv.world.estimator
        np.testing.assert_allclose(parts.position, state.tracker_pos, atol=1e-6)
        np.testing.assert_allclose(np.cos(parts.heading), np.cos(state.heading), atol=1e-6)
        np.testing.assert_allclose(np.sin(parts.heading), np.sin(state.heading), atol=1e-6)
        expected = (est.position[:, None, :, :] - state.tracker_pos[:, :, None, :]) * est.has_estimate[:, None, :, None]
        np.testing.assert_allclose(parts.to_estimate, expected, atol=1e-6)
        assert np.array_equal(parts.has_estimate, np.broadcast_to(est.has_estimate[:, None, :], (4, 2, 3)))
        np.testing.assert_allclose(parts.others[:, 0, 0], state.tracker_pos[:, 1] - state.tracker_pos[:, 0], atol=1e-6)
        np.testing.assert_allclose(parts.ranges, state.ranges, atol=1e-6)
        if layout == "reference":
            np.testing.assert_allclose(parts.depth_km, np.broadcast_to(state.depth_km[:, None, :], (4, 2, 3)), atol=1e-7)
            assert parts.origin.shape == (4, 2, 2)
        else:
            assert parts.depth_km is None and parts.origin is None
