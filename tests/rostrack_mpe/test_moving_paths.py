"""Paths for moving targets and several trackers (rostrack_mpe.policies): the velocity slots of the
observation, ``LeadPath`` and ``AssignmentPath``."""

from __future__ import annotations

import importlib.util
import math
from types import SimpleNamespace

import numpy as np
import pytest

from rostrack_mpe import tracking_v0
from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.policies import AssignmentPath, LeadPath, PredefinedPath, split_observation

HAS_EKF = importlib.util.find_spec("rostrack_mpe.estimators.ekf") is not None
needs_ekf = pytest.mark.skipif(not HAS_EKF, reason="rostrack_mpe/estimators/ekf.py (estimator 'ekf') does not exist yet")


def run(policy_cls, num_envs, steps, seed=0, policy_kwargs=None, **config):
    """Drive a vector env without auto-reset; per step: tracker and target positions, estimates."""
    venv = tracking_v0.vector_env(num_envs=num_envs, autoreset=False, **config)
    policy = policy_cls(venv.config, **(policy_kwargs or {}))
    obs, _ = venv.reset(seed=seed)
    policy.reset()
    log = {"tracker": [], "target": [], "estimate": [], "terminated": [], "error_m": []}
    for _ in range(steps):
        obs, _, terminated, _, info = venv.step(policy(obs))
        log["tracker"].append(venv.world.state.tracker_pos.copy())
        log["target"].append(info["target"].copy())
        log["estimate"].append(info["estimate"].copy())
        log["terminated"].append(terminated[:, 0])
        log["error_m"].append(info["error_m"].mean(axis=1))
    return policy, {k: np.array(v) for k, v in log.items()}


def paper_obs(trackers, headings, targets, known=None):
    """Paper-layout observations [B, N, obs_dim] (LS, no velocity slots) of given positions (km)."""
    trackers, targets = np.asarray(trackers, float), np.asarray(targets, float)
    b, n, m = trackers.shape[0], trackers.shape[1], targets.shape[1]
    known = np.ones((b, m), bool) if known is None else np.asarray(known)
    cfg = TrackingConfig(num_trackers=n, num_targets=m)
    obs = np.zeros((b, n, cfg.obs_dim))
    for i in range(n):
        obs[:, i, 0:2] = trackers[:, i]
        obs[:, i, 2:4] = np.stack((np.cos(headings[:, i]), np.sin(headings[:, i])), -1)
        obs[:, i, 4 : 4 + 2 * m] = np.where(known[:, :, None], trackers[:, i, None] - targets, 0.0).reshape(b, 2 * m)
        others = np.delete(trackers, i, axis=1) - trackers[:, i, None]
        obs[:, i, 4 + 2 * m : 4 + 2 * m + 2 * (n - 1)] = others.reshape(b, -1)
        obs[:, i, 4 + 2 * m + 2 * (n - 1) :] = np.linalg.norm(trackers[:, i, None] - targets, axis=-1)
    return cfg, obs


# --------------------------------------------------------------------------- observation
@pytest.mark.parametrize("layout", ["paper", "reference"])
def test_split_observation_reads_the_velocity_slots(layout):
    n, m = 2, 3
    base = 4 + 2 * m + 2 * (n - 1) + m + (m + 2 if layout == "reference" else 0)
    cfg = SimpleNamespace(
        num_trackers=n, num_targets=m, observation_layout=layout, estimator_has_velocity=True, obs_dim=base + 3 * m
    )
    obs = np.arange(5 * n * cfg.obs_dim, dtype=float).reshape(5, n, cfg.obs_dim)
    parts = split_observation(obs, cfg)
    tail = obs[..., base:].reshape(5, n, m, 3)
    np.testing.assert_array_equal(parts.velocity_mps, tail[..., :2])
    np.testing.assert_array_equal(parts.spread_km, tail[..., 2])
    np.testing.assert_array_equal(parts.ranges, obs[..., 4 + 2 * m + 2 * (n - 1) : 4 + 2 * m + 2 * (n - 1) + m])
    if layout == "reference":
        np.testing.assert_array_equal(parts.origin, obs[..., base - 2 : base])

    plain = SimpleNamespace(**{**vars(cfg), "estimator_has_velocity": False, "obs_dim": base})
    parts = split_observation(obs[..., :base], plain)
    assert parts.spread_km is None
    assert parts.velocity_mps.shape == (5, n, m, 2) and not parts.velocity_mps.any()


@needs_ekf
def test_split_observation_matches_the_filter():
    venv = tracking_v0.vector_env(num_envs=8, autoreset=False, estimator="ekf", target_preset="medium", num_targets=2)
    cfg = venv.config
    obs, _ = venv.reset(seed=3)
    policy = LeadPath(cfg)
    for _ in range(20):
        obs, *_ = venv.step(policy(obs))
    parts = split_observation(obs, cfg)
    est = venv.world.estimator
    known = est.has_estimate[:, None, :, None]
    np.testing.assert_allclose(parts.velocity_mps, np.where(known, est.velocity[:, None] * 1000.0 / cfg.dt_s, 0.0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(parts.spread_km, np.where(known[..., 0], est.spread_km()[:, None], 0.0), rtol=1e-5, atol=1e-7)


# --------------------------------------------------------------------------- lead path
def test_lead_path_without_velocity_is_the_predefined_path():
    venv = tracking_v0.vector_env(num_envs=20, autoreset=False, target_preset="medium")
    lead, predefined = LeadPath(venv.config), PredefinedPath(venv.config)
    obs, _ = venv.reset(seed=1)
    for _ in range(60):
        action = predefined(obs)
        np.testing.assert_array_equal(lead(obs), action)
        obs, *_ = venv.step(action)


@needs_ekf
def test_lead_path_circles_a_static_target_like_the_predefined_path():
    policy, log = run(LeadPath, 50, 200, estimator="ekf")
    radius_m = 1000.0 * PredefinedPath(policy.config).radius_km
    d_hat = 1000.0 * np.linalg.norm(log["tracker"][-50:, :, 0] - log["estimate"][-50:, :, 0], axis=-1)
    assert abs(np.median(d_hat) - radius_m) < 5.0, np.median(d_hat)
    assert np.mean(np.abs(d_hat.mean(axis=0) - radius_m) < 10.0) >= 0.95
    assert np.median(log["error_m"][-1]) < 1.0


@needs_ekf
def test_lead_path_follows_a_manoeuvring_target():
    _, log = run(LeadPath, 100, 200, estimator="ekf", target_preset="medium")
    distance_m = 1000.0 * np.linalg.norm(log["tracker"][100:, :, 0] - log["target"][100:, :, 0], axis=-1).mean(axis=0)
    share = float(np.mean(distance_m < 300.0))
    print(f"lead path, medium targets: {share:.2f} of the episodes within 300 m on average over steps 100-200")
    assert share >= 0.75


@needs_ekf
def test_lead_path_compensates_the_target_motion():
    """On the circle, the target moving east at half the vehicle's speed: the tracker flies the
    heading whose ground velocity minus the target's is tangent to the circle (north, bent inward
    by the feed-forward half turn), not the tangent itself."""
    cfg = TrackingConfig(estimator="ekf")
    policy = LeadPath(cfg)
    radius, step = policy.radius_km, cfg.step_length_km
    drift = 0.5 * step  # the target's displacement per step, east

    def relative_step(course):  # |step g(psi) - drift| when step g(psi) - drift points along course
        return math.sqrt(step**2 - (drift * math.sin(course)) ** 2) - drift * math.cos(course)

    course = 0.5 * math.pi + math.asin(relative_step(0.5 * math.pi) / (2.0 * radius))  # half turn inward
    ground = math.atan2(relative_step(course) * math.sin(course), drift + relative_step(course) * math.cos(course))
    obs = np.zeros((1, 1, cfg.obs_dim))
    obs[0, 0, 0:2] = (radius, 0.0)  # east of the estimate at the origin, on the circle
    obs[0, 0, 2:4] = (math.cos(ground), math.sin(ground))  # already on the compensating heading
    obs[0, 0, 4:6] = (radius, 0.0)  # p - q_hat
    obs[0, 0, cfg.obs_dim - 3 : cfg.obs_dim - 1] = (0.5 * cfg.speed_mps, 0.0)  # target velocity, m/s
    action = float(policy(obs)[0, 0, 0])
    assert abs(action) < 1e-6, action  # it holds that heading
    assert math.degrees(ground) < 70.0  # about 25 degrees right of the tangent
    uncompensated = float(PredefinedPath(cfg)(obs)[0, 0, 0])
    assert uncompensated > 0.9  # the predefined path turns back left toward the tangent


# --------------------------------------------------------------------------- assignment
def test_assignment_is_a_permutation_and_stays():
    rng = np.random.default_rng(0)
    targets = rng.uniform(-1, 1, (20, 3, 2))
    perm = np.array([rng.permutation(3) for _ in range(20)])
    trackers = np.take_along_axis(targets, perm[..., None], axis=1) + rng.normal(0, 0.03, (20, 3, 2))
    cfg, obs = paper_obs(trackers, rng.uniform(-3, 3, (20, 3)), targets)
    policy = AssignmentPath(cfg)
    policy(obs)
    np.testing.assert_array_equal(policy.assignment, perm)
    for _ in range(5):
        policy(obs)
        np.testing.assert_array_equal(policy.assignment, perm)


def test_assignment_on_the_world_covers_every_target_without_collisions():
    policy, log = run(AssignmentPath, 40, 200, num_trackers=3, num_targets=3, target_preset="medium")
    assert all(sorted(row) == [0, 1, 2] for row in policy.assignment)
    gaps = np.linalg.norm(log["tracker"][:, :, :, None] - log["tracker"][:, :, None], axis=-1)
    gaps[:, :, [0, 1, 2], [0, 1, 2]] = np.inf
    assert gaps.min() >= policy.config.tracker_collision_km


def along_x(*xs, targets=(0.0, 1.0), batch=1):
    """Observations of trackers at (x, 0) and targets at (t, 0), km, repeated ``batch`` times."""
    trackers = np.array([[[x, 0.0] for x in xs]] * batch)
    return paper_obs(trackers, np.zeros((batch, len(xs))), np.array([[[t, 0.0] for t in targets]] * batch))


def test_assignment_hysteresis():
    cfg, obs = along_x(0.1, 0.9)
    policy = AssignmentPath(cfg)
    policy(obs)
    np.testing.assert_array_equal(policy.assignment, [[0, 1]])
    policy(along_x(0.8, 0.2)[1])  # keeping costs 1.6 km, the swap 0.4 km: switch
    np.testing.assert_array_equal(policy.assignment, [[1, 0]])
    near = along_x(0.45, 0.55)[1]  # keeping costs 1.1 km, the swap 0.9 km: saves 18 % (> 100 m)
    policy(near)
    np.testing.assert_array_equal(policy.assignment, [[1, 0]])
    looser = AssignmentPath(cfg, hysteresis_fraction=0.1)
    looser(along_x(0.8, 0.2)[1])
    looser(near)
    np.testing.assert_array_equal(looser.assignment, [[0, 1]])

    close = (0.0, 0.2)  # keeping costs 0.24 km, the swap 0.16 km: saves 33 % (< 100 m)
    for hysteresis_km, kept in ((0.1, True), (0.05, False)):
        policy = AssignmentPath(cfg, hysteresis_km=hysteresis_km)
        policy(along_x(0.05, 0.15, targets=close)[1])
        policy(along_x(0.12, 0.08, targets=close)[1])
        np.testing.assert_array_equal(policy.assignment, [[0, 1]] if kept else [[1, 0]])


def test_assignment_shares_targets_round_robin_on_rings():
    targets = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    trackers = np.array([[[0.2, 0.0], [0.3, 0.0], [0.4, 0.0]]])  # all nearest to target 0
    cfg, obs = paper_obs(trackers, np.zeros((1, 3)), targets)
    policy = AssignmentPath(cfg)
    policy(obs)
    assert sorted(policy.assignment[0]) in ([0, 0, 1], [0, 1, 1])
    assert np.bincount(policy.assignment[0], minlength=2).min() >= 1
    # Two trackers on one target: concentric circles ring_spacing_km apart, no collision.
    policy, log = run(AssignmentPath, 20, 200, num_trackers=2, num_targets=1)
    d_hat = np.linalg.norm(log["tracker"][-40:] - log["estimate"][-40:, :, :1], axis=-1).mean(axis=0)
    radius = PredefinedPath(policy.config).radius_km
    np.testing.assert_allclose(d_hat, np.broadcast_to([radius, radius + policy.ring_spacing_km], d_hat.shape), atol=0.01)
    assert not log["terminated"].any()


def test_assignment_with_fewer_trackers_takes_the_nearest_targets():
    targets = np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]])
    cfg, obs = paper_obs(np.array([[[0.1, 0.9]]]), np.zeros((1, 1)), targets)
    policy = AssignmentPath(cfg)
    policy(obs)
    np.testing.assert_array_equal(policy.assignment, [[2]])
    # A target without an estimate comes after every estimated one, however near it is.
    _, obs = paper_obs(np.array([[[0.1, 0.9]]]), np.zeros((1, 1)), targets, known=[[True, True, False]])
    policy(obs)
    np.testing.assert_array_equal(policy.assignment, [[0]])


def test_assignment_reset_mask():
    cfg, first = along_x(0.1, 0.9, batch=2)
    swapped, near = along_x(0.8, 0.2, batch=2)[1], along_x(0.45, 0.55, batch=2)[1]
    policy = AssignmentPath(cfg)
    for obs in (first, swapped, near):
        policy(obs)
    np.testing.assert_array_equal(policy.assignment, [[1, 0], [1, 0]])  # kept by the hysteresis
    policy.reset(np.array([True, False]))
    policy(near)  # env 0 starts afresh: the optimal assignment
    np.testing.assert_array_equal(policy.assignment, [[0, 1], [1, 0]])
    policy.reset(np.array([[False, False], [False, True]]))  # a [B, N] mask restarts the whole env
    policy(near)
    np.testing.assert_array_equal(policy.assignment, [[0, 1], [0, 1]])
    policy.reset(np.ones(5, bool))  # another batch size: the next call starts afresh
    assert policy.assignment.shape == (0, 2)
    with pytest.raises(ValueError, match="reset mask"):
        policy.reset(np.ones((2, 3), bool))


# --------------------------------------------------------------------------- arguments and names
@pytest.mark.parametrize(
    "make, name",
    [
        (lambda c: LeadPath(c, spread_gain=-1.0), "spread_gain"),
        (lambda c: LeadPath(c, max_lead_s=float("nan")), "max_lead_s"),
        (lambda c: LeadPath(c, max_lead_s="10"), "max_lead_s"),
        (lambda c: LeadPath(c, radius_km=0.0), "radius_km"),
        (lambda c: AssignmentPath(c, circle="square"), "circle"),
        (lambda c: AssignmentPath(c, hysteresis_fraction=1.0), "hysteresis_fraction"),
        (lambda c: AssignmentPath(c, hysteresis_km=-0.1), "hysteresis_km"),
        (lambda c: AssignmentPath(c, hysteresis_km=None), "hysteresis_km"),
        (lambda c: AssignmentPath(c, ring_spacing_km=math.inf), "ring_spacing_km"),
        (lambda c: AssignmentPath(c, safety_km=True), "safety_km"),
        (lambda c: AssignmentPath(c, clearance_km=-0.02), "clearance_km"),
    ],
)
def test_bad_arguments_name_the_argument(make, name):
    with pytest.raises(ValueError) as excinfo:
        make(TrackingConfig(num_trackers=2, num_targets=2))
    message = str(excinfo.value)
    assert message.startswith(f"{name}=") and "\n" not in message, message


def test_baseline_names_resolve():
    from experiments.config import BASELINES
    from experiments.policies import resolve_policy

    cfg = TrackingConfig(num_trackers=2, num_targets=2)
    for name, cls in (("lead", LeadPath), ("assignment", AssignmentPath)):
        assert name in BASELINES
        policy = resolve_policy(name).make(cfg)
        assert isinstance(policy, cls) and policy.name == name
