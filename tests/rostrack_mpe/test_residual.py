"""Residual actions (rostrack_mpe.residual): training and evaluation see the same composed action."""

from __future__ import annotations

import numpy as np
import pytest

import experiments.config as cfgmod
from experiments.config import load_config
from experiments.errors import ConfigError
from experiments.policies import LearnedPolicy
from experiments.learners import make_env
from rostrack_mpe import residual, tracking_v0
from rostrack_mpe.policies import PredefinedPath

SEED = 7


class ConstantLearner:
    """A stand-in learner whose deterministic action is one constant."""

    def __init__(self, value: float):
        self.value = value

    def predict(self, obs, deterministic=True):
        return np.full(np.shape(obs)[:-1] + (1,), self.value, dtype=np.float32)


def _roll(env, act, steps=60):
    """Observations, rewards and errors of ``steps`` steps with ``act(obs)``."""
    obs, _ = env.reset(seed=SEED)
    trace = []
    for _ in range(steps):
        obs, rewards, terminated, truncated, infos = env.step(act(obs))
        trace.append((obs.copy(), rewards.copy(), infos["error_m"].copy()))
    return trace


def _assert_same(a, b):
    assert len(a) == len(b)
    for left, right in zip(a, b):
        for x, y in zip(left, right):
            np.testing.assert_array_equal(x, y)


def test_compose_adds_and_clips():
    base = np.array([[[0.5]], [[-0.9]], [[1.0]]])
    out = residual.compose(base, np.array([0.25, -0.5, 0.5]))
    assert out.dtype == np.float32 and out.shape == (3, 1, 1)
    np.testing.assert_allclose(out.ravel(), [0.75, -1.0, 1.0])


def test_zero_residual_flies_the_predefined_path():
    plain = tracking_v0.vector_env(num_envs=4, max_cycles=40)
    predefined = PredefinedPath(plain.config)
    reference = _roll(plain, predefined)
    wrapped = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=4, max_cycles=40))
    _assert_same(_roll(wrapped, lambda obs: np.zeros(obs.shape[:2] + (1,), np.float32)), reference)


def test_a_residual_changes_the_path_by_itself_added_to_the_base():
    plain = tracking_v0.vector_env(num_envs=4, max_cycles=40)
    predefined = PredefinedPath(plain.config)
    reference = _roll(plain, lambda obs: np.clip(predefined(obs) - 0.3, -1.0, 1.0))
    wrapped = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=4, max_cycles=40))
    trace = _roll(wrapped, lambda obs: np.full(obs.shape[:2] + (1,), -0.3, np.float32))
    for (obs, _, _), (ref_obs, _, _) in zip(trace, reference):
        np.testing.assert_allclose(obs, ref_obs, atol=1e-6)


def test_learned_policy_composes_like_the_training_env():
    """What a residual run trains on (the wrapper) is what LearnedPolicy evaluates (the plain env)."""
    cfg = load_config("fast_residual", ["algo.num_envs=4", "env.max_cycles=40", "run.residual_scale=0.5"])
    policy = LearnedPolicy.of_run(ConstantLearner(0.4), cfg)
    training_env = make_env(cfg)
    assert isinstance(training_env, residual.ResidualVectorEnv)
    trained = _roll(training_env, lambda obs: np.full(obs.shape[:2] + (1,), 0.4, np.float32))
    evaluated = _roll(tracking_v0.vector_env(num_envs=4, config=cfg.env), policy)
    _assert_same(trained, evaluated)
    obs = evaluated[5][0]
    expected = np.clip(PredefinedPath(cfg.env)(obs) + 0.5 * 0.4, -1.0, 1.0)
    np.testing.assert_allclose(policy(obs), expected, atol=1e-6)
    plain = LearnedPolicy.of_run(ConstantLearner(0.2), load_config("fast", ["algo.num_envs=4"]))
    assert plain.residual_base is None
    np.testing.assert_array_equal(plain(evaluated[0][0]), np.full((4, 1, 1), np.float32(0.2), dtype=np.float64))


def test_state_round_trip_continues_the_same_episodes():
    env = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=3, max_cycles=15))
    rng = np.random.default_rng(0)
    env.reset(seed=SEED)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, (3, 1, 1)))
    saved = env.get_state()
    actions = rng.uniform(-1, 1, (25, 3, 1, 1))
    first = [env.step(a)[0].copy() for a in actions]
    env.set_state(saved)
    second = [env.step(a)[0].copy() for a in actions]
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="keys 'env', 'obs'"):
        env.set_state(saved["env"])


def test_wrapper_needs_a_reset_and_a_known_base():
    env = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=2))
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros((2, 1, 1)))
    with pytest.raises(ValueError, match="allowed: predefined, lead, assignment"):
        residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=2), base="reference-orbit")
    assert env.num_envs == 2 and env.single_action_space.shape == (1,)


def test_config_key_is_checked_and_matches_the_env_layer():
    assert cfgmod.RESIDUAL_BASES == ("",) + residual.RESIDUAL_BASES
    with pytest.raises(ConfigError, match=r"\[run\] residual_base = 'orbit' is invalid; allowed: one of '', 'predefined', 'lead', 'assignment'"):
        load_config("fast", ["run.residual_base=orbit"])
    with pytest.raises(ConfigError, match=r"\[run\] residual_scale = 0.0 is invalid; allowed: a number in \(0, 1\]"):
        load_config("fast_residual", ["run.residual_scale=0"])
    with pytest.raises(ConfigError, match=r"residual_scale = 0.5 needs residual_base"):
        load_config("fast", ["run.residual_scale=0.5"])
    with pytest.raises(ValueError, match=r"residual scale=0 is invalid; allowed: a number in \(0, 1\]"):
        residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=2), scale=0)


def test_a_scaled_residual_is_scaled_before_the_clip():
    out = residual.compose(np.array([[[0.5]], [[0.9]]]), np.array([1.0, 1.0]), scale=0.25)
    np.testing.assert_allclose(out.ravel(), [0.75, 1.0])


@pytest.mark.parametrize(
    "residual, what",
    [
        (np.zeros(6), "shape"),  # flat [B * N]
        (np.zeros((2, 3, 1)), "shape"),  # [N, B, 1] for B = 3, N = 2
        (np.full((3, 2, 1), np.inf), "NaN or inf"),
        (np.full((3, 2, 1), 1j), "dtype complex"),
    ],
)
def test_residual_env_refuses_bad_residuals(residual, what):
    from rostrack_mpe import tracking_v0
    from rostrack_mpe.residual import ResidualVectorEnv

    env = ResidualVectorEnv(tracking_v0.vector_env(num_envs=3, num_trackers=2), "predefined", 0.5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=what):
        env.step(residual)


def _team_config(**overrides):
    from rostrack_mpe import TrackingConfig

    values = dict(num_trackers=3, num_targets=3, target_preset="medium", estimator="ekf", max_cycles=40)
    return TrackingConfig(**{**values, **overrides})


def test_zero_residual_flies_the_assignment_path_across_episodes():
    """The stateful base restarts where an episode ends (auto-reset), as a fresh AssignmentPath does."""
    from rostrack_mpe.policies import AssignmentPath

    config = _team_config()
    plain = tracking_v0.vector_env(num_envs=4, config=config)
    assignment = AssignmentPath(config)
    obs, _ = plain.reset(seed=SEED)
    reference = []
    for _ in range(100):  # episodes end by truncation at 40 steps, or earlier by a terminal test
        obs, rewards, terminated, truncated, infos = plain.step(assignment(obs))
        assignment.reset(np.logical_or(terminated, truncated))
        reference.append((obs.copy(), rewards.copy(), infos["error_m"].copy()))
    wrapped = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=4, config=config), "assignment", 0.5)
    _assert_same(_roll(wrapped, lambda o: np.zeros(o.shape[:2] + (1,), np.float32), steps=100), reference)


def test_assignment_base_state_is_saved_with_the_env():
    config = _team_config()
    env = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=3, config=config), "assignment", 0.5)
    rng = np.random.default_rng(1)
    env.reset(seed=SEED)
    for _ in range(12):
        env.step(rng.uniform(-1, 1, (3, 3, 1)))
    saved = env.get_state()
    assert set(saved) == {"env", "obs", "base"} and saved["base"]["assignment"].shape == (3, 3)
    actions = rng.uniform(-1, 1, (50, 3, 3, 1))
    first = [env.step(a)[0].copy() for a in actions]
    resumed = residual.ResidualVectorEnv(tracking_v0.vector_env(num_envs=3, config=config), "assignment", 0.5)
    resumed.set_state(saved)
    np.testing.assert_array_equal(resumed.base.assignment, saved["base"]["assignment"])
    second = [resumed.step(a)[0].copy() for a in actions]
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="keys 'base', 'env', 'obs'"):
        resumed.set_state({"env": saved["env"], "obs": saved["obs"]})
    bad = {**saved["base"], "assignment": np.full((3, 3), 7)}
    with pytest.raises(ValueError, match="targets outside 0..2"):
        resumed.base.set_state(bad)
    with pytest.raises(ValueError, match=r"'fresh' has shape \(2,\); expected \(3,\)"):
        resumed.base.set_state({**saved["base"], "fresh": np.ones(2, dtype=bool)})


def test_learned_policy_resets_the_assignment_base_like_evaluation_does():
    """Evaluation resets a policy at each batch; a residual policy's assignment starts afresh then."""
    from experiments.evaluation import evaluate_policy
    from rostrack_mpe.policies import AssignmentPath

    cfg = load_config("team3x3", ["env.estimator=ekf", "run.residual_base=assignment", "run.residual_scale=0.5"])
    policy = LearnedPolicy.of_run(ConstantLearner(0.0), cfg)
    assert isinstance(policy.residual_base, AssignmentPath)
    a = evaluate_policy(policy, cfg.env, episodes=6, steps=30, batch_size=3)
    b = evaluate_policy(AssignmentPath(cfg.env), cfg.env, episodes=6, steps=30, batch_size=3)
    np.testing.assert_array_equal(a.errors, b.errors)


def test_deepsets_residual_learner_rebuilds_its_base_for_other_team_sizes():
    from algorithms import SAC, SACConfig
    from algorithms.entities import EntityLayout
    from algorithms.envs import tracking_env_kwargs
    from rostrack_mpe.policies import AssignmentPath

    config = _team_config(max_cycles=20)
    kwargs = tracking_env_kwargs(config, "assignment", 0.5)
    learner = SAC(SACConfig(network="deepsets", env_id="tracking", env_kwargs=kwargs, num_envs=2, seed=0))
    for n, m in ((3, 3), (2, 2), (5, 5)):
        other = _team_config(num_trackers=n, num_targets=m)
        env = tracking_v0.vector_env(num_envs=2, config=other)
        obs, _ = env.reset(seed=SEED)
        for _ in range(4):
            obs, *_ = env.step(np.zeros((2, n, 1), np.float32))
        if (n, m) != (3, 3):
            learner.set_entity_layout(other)
        output = learner._act(np.ascontiguousarray(obs), "deterministic")
        expected = residual.compose(AssignmentPath(other)(obs), output, 0.5)
        np.testing.assert_array_equal(learner.predict(obs), expected)
    learner.set_entity_layout(learner.train_entity_layout)  # back to the training env's base
    assert learner.to_env_action.config.num_trackers == 3
    with pytest.raises(ValueError, match="pass the TrackingConfig"):
        learner.set_entity_layout(EntityLayout(2, 2, True))
