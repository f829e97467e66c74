"""DeepSets networks over per-entity features (algorithms.entities, algorithms.networks): invariance
to entity order, translation and rotation; any N x M with the same weights; learners with
network="deepsets" (learn, save/load, zero-shot predict)."""

import math

import numpy as np
import pytest
import torch

from algorithms import DDPG, SAC, DDPGConfig, SACConfig, TD3, TD3Config
from algorithms.entities import EntityLayout, entity_features, target_feature_dim
from algorithms.envs import TargetMatchVectorEnv
from algorithms.networks import DeepSetsDeterministicActor, DeepSetsGaussianActor, DeepSetsQEnsemble
from rostrack_mpe import tracking_v0
from rostrack_mpe.config import TrackingConfig


def tracking_config(n, m, estimator="ekf", **overrides):
    return TrackingConfig(num_trackers=n, num_targets=m, target_preset="medium", estimator=estimator, **overrides)


def env_obs(n, m, estimator="ekf", steps=6, num_envs=4, seed=0):
    """Observations [num_envs, n, obs_dim] of a few random steps (so the estimates exist)."""
    env = tracking_v0.vector_env(num_envs=num_envs, config=tracking_config(n, m, estimator))
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, *_ = env.step(rng.uniform(-1, 1, (num_envs, n, 1)).astype(np.float32))
    return obs


def blocks(layout):
    n, m = layout.num_trackers, layout.num_targets
    rel_t = 4
    rel_k = rel_t + 2 * m
    z = rel_k + 2 * (n - 1)
    vel = z + m
    return rel_t, rel_k, z, vel


def permute(obs, layout, target_order, tracker_order):
    """The same scene with the targets and the other trackers listed in another order."""
    n, m = layout.num_trackers, layout.num_targets
    rel_t, rel_k, z, vel = blocks(layout)
    out = obs.copy()
    t = np.asarray(target_order)
    out[..., rel_t:rel_k] = obs[..., rel_t:rel_k].reshape(obs.shape[:-1] + (m, 2))[..., t, :].reshape(obs.shape[:-1] + (2 * m,))
    k = np.asarray(tracker_order)
    out[..., rel_k:z] = obs[..., rel_k:z].reshape(obs.shape[:-1] + (n - 1, 2))[..., k, :].reshape(obs.shape[:-1] + (2 * (n - 1),))
    out[..., z:vel] = obs[..., z:vel][..., t]
    if layout.velocity:
        block = obs[..., vel : vel + 3 * m].reshape(obs.shape[:-1] + (m, 3))
        out[..., vel : vel + 3 * m] = block[..., t, :].reshape(obs.shape[:-1] + (3 * m,))
    return out


def rotate(obs, layout, angle):
    """The whole scene rotated by ``angle`` about the origin: every position and velocity."""
    n, m = layout.num_trackers, layout.num_targets
    rel_t, rel_k, z, vel = blocks(layout)
    c, s = math.cos(angle), math.sin(angle)
    x_columns = [0, 2] + [rel_t + 2 * j for j in range(m)] + [rel_k + 2 * k for k in range(n - 1)]
    if layout.velocity:
        x_columns += [vel + 3 * j for j in range(m)]
    out = obs.astype(np.float64)
    for col in x_columns:
        x, y = out[..., col].copy(), out[..., col + 1].copy()
        out[..., col], out[..., col + 1] = c * x - s * y, s * x + c * y
    return out.astype(np.float32)


def networks(layout, seed=0):
    g = torch.Generator().manual_seed(seed)
    actor = DeepSetsGaussianActor(1, layout, 1, (64, 32), (64, 64), generator=g)
    critic = DeepSetsQEnsemble(2, 1, layout, 1, (64, 32), (64, 64), generator=g)
    return actor, critic


def outputs(actor, critic, obs, actions):
    """Deterministic action (numpy), mean and log-std (torch), twin Q values for obs [B, N, D]."""
    flat = obs.reshape(1, -1, obs.shape[-1])
    act = actor.act(flat)
    with torch.no_grad():
        mean, log_std = actor(torch.from_numpy(flat))
        x = torch.cat((torch.from_numpy(flat), torch.from_numpy(actions.reshape(1, -1, 1))), -1)
        q = critic(x)
    return act, mean.numpy(), log_std.numpy(), q.numpy()


@pytest.fixture(scope="module")
def scene():
    layout = EntityLayout(3, 4, True)
    obs = env_obs(3, 4)
    actions = np.random.default_rng(1).uniform(-1, 1, obs.shape[:2] + (1,)).astype(np.float32)
    return layout, obs, actions


def assert_same(a, b, atol=1e-5):
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, atol=atol, rtol=0)


def test_layout_matches_tracking_config_and_validates():
    for n, m, est in ((1, 1, "ls"), (3, 3, "ekf"), (5, 2, "pf"), (2, 4, "ls")):
        cfg = tracking_config(n, m, est)
        layout = EntityLayout.from_tracking_config(cfg)
        assert layout == EntityLayout(n, m, est != "ls")
        assert layout.obs_dim == cfg.obs_dim
    with pytest.raises(ValueError, match="observation_layout"):
        EntityLayout.from_tracking_config(tracking_config(2, 2, observation_layout="reference"))
    with pytest.raises(ValueError, match="num_targets"):
        EntityLayout(2, 0, True)
    with pytest.raises(ValueError, match="velocity"):
        EntityLayout(2, 2, 1)
    with pytest.raises(ValueError, match="expects 26"):
        entity_features(np.zeros((2, 25), np.float32), EntityLayout(3, 3, True))


def reference_features(obs, layout):
    """entity_features written out per entity, from the module docstring."""
    n, m = layout.num_trackers, layout.num_targets
    rel_t, rel_k, z0, vel = blocks(layout)
    targets, trackers = [], []
    for row in obs.reshape(-1, obs.shape[-1]).astype(np.float64):
        heading = math.atan2(row[3], row[2])
        c, s = math.cos(heading), math.sin(heading)

        def rot(x, y):
            return c * x + s * y, -s * x + c * y

        tokens = []
        for j in range(m):
            dx, dy = -row[rel_t + 2 * j] / 0.5, -row[rel_t + 2 * j + 1] / 0.5
            z = row[z0 + j]
            has_z = float(z >= 0)
            if layout.velocity:
                vx, vy, spread = row[vel + 3 * j : vel + 3 * j + 3]
                known = float(dx != 0 or dy != 0 or spread > 0)
                tokens.append([*rot(dx, dy), *rot(vx, vy), math.hypot(dx, dy), math.hypot(vx, vy),
                               z * has_z / 0.5, has_z, known, math.log1p(spread * 1000) / 4])  # fmt: skip
            else:
                tokens.append([*rot(dx, dy), math.hypot(dx, dy), z * has_z / 0.5, has_z, float(dx != 0 or dy != 0)])
        targets.append(tokens)
        others = []
        for k in range(n - 1):
            kx, ky = row[rel_k + 2 * k] / 0.5, row[rel_k + 2 * k + 1] / 0.5
            others.append([*rot(kx, ky), math.hypot(kx, ky)])
        trackers.append(others)
    lead = obs.shape[:-1]
    return np.array(targets).reshape(lead + (m, -1)), np.array(trackers).reshape(lead + (n - 1, 3))


@pytest.mark.parametrize("n,m,estimator", [(3, 3, "ekf"), (1, 2, "pf"), (2, 3, "ls"), (1, 1, "ls")])
def test_features_match_the_definition_in_numpy_and_torch(n, m, estimator):
    layout = EntityLayout(n, m, estimator != "ls")
    obs = env_obs(n, m, estimator, steps=4)
    obs[0, 0, blocks(layout)[2]] = -1.0  # one missing range
    expected_t, expected_k = reference_features(obs, layout)
    t_torch, k_torch = entity_features(torch.from_numpy(obs), layout)
    results = [entity_features(obs, layout), entity_features(obs, layout, vectorized=True), (t_torch.numpy(), k_torch.numpy())]
    for targets, trackers in results:  # numba loop, vectorized numpy, torch
        assert targets.shape == (4, n, m, target_feature_dim(layout.velocity)) and trackers.shape == (4, n, n - 1, 3)
        assert targets.dtype == np.float32 and trackers.dtype == np.float32
        np.testing.assert_allclose(targets, expected_t, atol=2e-6, rtol=1e-5)
        np.testing.assert_allclose(trackers, expected_k, atol=2e-6, rtol=1e-5)


def test_features_flag_missing_estimates_and_ranges():
    layout = EntityLayout(3, 3, True)
    obs = env_obs(3, 3)
    rel_t, _, z, vel = blocks(layout)
    edited = obs.copy()
    edited[..., rel_t : rel_t + 2] = 0.0  # target 0: no estimate (p - q_hat = 0, spread 0) ...
    edited[..., vel : vel + 3] = 0.0
    edited[..., z] = -1.0  # ... and no range
    t, _ = entity_features(edited, layout)
    np.testing.assert_allclose(entity_features(torch.from_numpy(edited), layout)[0].numpy(), t, atol=1e-6)
    z_col, has_range, has_estimate = 6, 7, 8
    assert (t[..., 0, has_estimate] == 0).all() and (t[..., 1:, has_estimate] == 1).all()
    assert (t[..., 0, has_range] == 0).all() and (t[..., 0, z_col] == 0).all() and (t[..., 1:, has_range] == 1).all()


def test_permutation_invariance(scene):
    layout, obs, actions = scene
    actor, critic = networks(layout)
    reference = outputs(actor, critic, obs, actions)
    shuffled = permute(obs, layout, [2, 0, 3, 1], [1, 0])
    assert not np.allclose(shuffled, obs)
    assert_same(outputs(actor, critic, shuffled, actions), reference)


def test_translation_invariance(scene):
    layout, obs, actions = scene
    actor, critic = networks(layout)
    shifted = obs.copy()
    shifted[..., 0:2] += np.float32([3.7, -12.25])
    assert_same(outputs(actor, critic, shifted, actions), outputs(actor, critic, obs, actions))


def test_rotation_invariance(scene):
    layout, obs, actions = scene
    actor, critic = networks(layout)
    reference = outputs(actor, critic, obs, actions)
    for angle in (0.3, 2.0, -2.9):
        assert_same(outputs(actor, critic, rotate(obs, layout, angle), actions), reference, atol=2e-5)


def test_outputs_depend_on_the_scene(scene):
    """The invariance tests are not passed by a constant network."""
    layout, obs, actions = scene
    actor, critic = networks(layout)
    act, _, _, q = outputs(actor, critic, obs, actions)
    assert act.std() > 1e-3 and q.std() > 1e-3
    moved = obs.copy()
    rel_t = blocks(layout)[0]
    moved[..., rel_t] += 0.2  # one target estimate moves relative to the tracker
    assert np.abs(outputs(actor, critic, moved, actions)[0] - act).max() > 1e-4


@pytest.mark.parametrize("velocity", [True, False])
def test_same_weights_run_on_any_team_size(velocity):
    estimator = "ekf" if velocity else "ls"
    actor, critic = networks(EntityLayout(3, 3, velocity))
    det = DeepSetsDeterministicActor(1, EntityLayout(3, 3, velocity), 1, (64, 32), (64, 64), torch.Generator().manual_seed(3))
    weights = actor.flat.data.clone()
    for n, m in ((1, 1), (2, 2), (3, 3), (5, 5), (2, 4)):
        layout = EntityLayout(n, m, velocity)
        obs = env_obs(n, m, estimator, steps=3)
        for net in (actor, critic, det):
            net.layout = layout
        act, mean, _, q = outputs(actor, critic, obs, np.zeros(obs.shape[:2] + (1,), np.float32))
        assert act.shape == (1, 4 * n, 1) and q.shape == (2, 1, 4 * n)
        assert np.isfinite(act).all() and np.isfinite(q).all() and (np.abs(act) <= 1).all()
        np.testing.assert_allclose(act, np.tanh(mean), atol=1e-5)
        assert det.act(obs.reshape(1, -1, obs.shape[-1])).shape == (1, 4 * n, 1)
    assert torch.equal(actor.flat.data, weights)
    with pytest.raises(ValueError, match="features per target"):
        actor.layout = EntityLayout(2, 2, not velocity)


def test_torch_and_numpy_acting_agree_and_sampling_is_seeded(scene):
    layout, obs, _ = scene
    actor, _ = networks(layout)
    flat = obs.reshape(1, -1, obs.shape[-1])
    with torch.no_grad():
        mean, log_std = actor(torch.from_numpy(flat))
        sample, log_prob = actor.sample(torch.from_numpy(flat), torch.Generator().manual_seed(5))
    np.testing.assert_allclose(actor.act(flat), torch.tanh(mean).numpy(), atol=1e-6)
    noise = torch.randn(mean.shape, generator=torch.Generator().manual_seed(5))
    np.testing.assert_allclose(sample.numpy(), torch.tanh(mean + log_std.exp() * noise).numpy(), atol=1e-6)
    assert log_prob.shape == (1, flat.shape[1]) and torch.isfinite(log_prob).all()
    drawn = actor.act(flat, np.random.default_rng(0))
    assert drawn.shape == (1, flat.shape[1], 1) and not np.allclose(drawn, actor.act(flat))
    np.testing.assert_array_equal(drawn, actor.act(flat, np.random.default_rng(0)))


def test_initialisation_is_seeded_and_frozen_copy_equals(scene):
    layout, obs, actions = scene
    actor, critic = networks(layout, seed=7)
    again, _ = networks(layout, seed=7)
    other, _ = networks(layout, seed=8)
    assert torch.equal(actor.flat.data, again.flat.data) and not torch.equal(actor.flat.data, other.flat.data)
    for net in (actor, critic):
        net.layout = EntityLayout(3, 4, True)
        twin = net.frozen_copy()
        assert type(twin) is type(net) and twin.layout == net.layout
        assert torch.equal(twin.flat.data, net.flat.data) and twin.flat.grad is None
    assert_same(outputs(actor.frozen_copy(), critic.frozen_copy(), obs, actions), outputs(actor, critic, obs, actions), atol=0)
    # every parameter is a view of .flat: a change there changes the output
    critic_twin = critic.frozen_copy()
    critic_twin.flat.data.add_(0.01)
    assert np.abs(outputs(actor, critic_twin, obs, actions)[3] - outputs(actor, critic, obs, actions)[3]).max() > 1e-4


def test_gradients_reach_every_parameter_and_not_the_observation(scene):
    layout, obs, actions = scene
    actor, critic = networks(layout)
    x = torch.cat((torch.from_numpy(obs.reshape(1, -1, obs.shape[-1])), torch.from_numpy(actions.reshape(1, -1, 1))), -1)
    critic(x).square().mean().backward()
    assert (critic.flat.grad != 0).float().mean() > 0.5
    # the actor loss path: gradient to the action only, the critic's buffer untouched
    critic.flat.grad.zero_()
    mean, _ = actor(x[..., :-1])
    q = critic(torch.cat((x[..., :-1], torch.tanh(mean)), -1), detach_params=True)
    q.mean().backward()
    assert torch.count_nonzero(critic.flat.grad) == 0
    assert torch.count_nonzero(actor.flat.grad) > 0


def small_config(cls, **overrides):
    values = dict(
        network="deepsets", num_envs=4, seed=3, random_episodes=4, batch_size=32, update_every_episodes=2,
        updates_per_round=4, log_every_episodes=4, buffer_size=10_000,
    )  # fmt: skip
    return cls(**{**values, **overrides})


def team_env(n=3, m=3, num_envs=4):
    return tracking_v0.vector_env(num_envs=num_envs, config=tracking_config(n, m, max_cycles=20))


@pytest.mark.parametrize("cls,config_cls", [(SAC, SACConfig), (TD3, TD3Config), (DDPG, DDPGConfig)])
def test_learner_with_deepsets_learns_saves_loads_and_predicts_zero_shot(tmp_path, cls, config_cls):
    rows = []
    learner = cls(small_config(config_cls), team_env())
    assert learner.entity_layout == EntityLayout(3, 3, True)
    learner.learn(16, callback=lambda _, row: rows.append(row))
    assert learner.num_gradient_steps > 0
    losses = [row[key] for row in rows for key in ("train/critic_loss", "train/actor_loss") if key in row]
    assert losses and np.isfinite(losses).all()

    obs = env_obs(3, 3, steps=4, num_envs=2, seed=11)
    expected = learner.predict(obs)
    path = learner.save(tmp_path / "team.pt")
    loaded = cls.load(path, env=team_env())
    np.testing.assert_array_equal(loaded.predict(obs), expected)

    # zero-shot on other team sizes, with the same weights
    for n, m in ((2, 2), (4, 4), (5, 5)):
        other = env_obs(n, m, steps=3, num_envs=2, seed=n)
        with pytest.raises(ValueError, match="obs_dim"):
            loaded.predict(other)
        with loaded.using_entity_layout(tracking_config(n, m)):
            actions = loaded.predict(other)
            assert actions.shape == (2, n, 1) and np.isfinite(actions).all()
            with pytest.raises(ValueError, match="set_entity_layout"):
                loaded.learn(32)
        assert loaded.entity_layout == EntityLayout(3, 3, True)
    np.testing.assert_array_equal(loaded.predict(obs), expected)
    loaded.set_entity_layout(EntityLayout(5, 5, True))
    assert loaded.predict(env_obs(5, 5, steps=2, num_envs=1)).shape == (1, 5, 1)
    with pytest.raises(ValueError, match="velocity"):
        loaded.set_entity_layout(tracking_config(2, 2, "ls"))


def test_learner_without_env_takes_the_layout_from_env_kwargs(tmp_path):
    cfg = tracking_config(2, 3, max_cycles=20)
    learner = SAC(small_config(SACConfig, env_id="tracking", env_kwargs=cfg.to_dict()))
    assert learner.entity_layout == EntityLayout(2, 3, True)
    learner.learn(8)
    obs = env_obs(2, 3, steps=3, num_envs=2)
    path = learner.save(tmp_path / "k.pt")
    loaded = SAC.load(path)  # no env: the layout comes from the recorded env_kwargs
    assert loaded.env is None and loaded.entity_layout == EntityLayout(2, 3, True)
    np.testing.assert_array_equal(loaded.predict(obs), learner.predict(obs))


def test_deepsets_refuses_what_it_cannot_read():
    with pytest.raises(ValueError, match="multi_agent='shared'"):
        SACConfig(network="deepsets", multi_agent="centralised")
    with pytest.raises(ValueError, match="network="):
        SACConfig(network="transformer")
    with pytest.raises(ValueError, match="rostrack tracking env"):
        SAC(small_config(SACConfig), TargetMatchVectorEnv(num_envs=4))
    with pytest.raises(ValueError, match="observation_layout"):
        SAC(small_config(SACConfig), tracking_v0.vector_env(num_envs=4, config=tracking_config(2, 2, observation_layout="reference")))
    mlp = SAC(small_config(SACConfig, network="mlp"), team_env())
    assert mlp.entity_layout is None
    with pytest.raises(ValueError, match="network='deepsets'"):
        mlp.set_entity_layout(EntityLayout(2, 2, True))


def test_a_trained_team_policy_flies_other_team_sizes_through_the_cli_policy_path(tmp_path):
    """The path `rostrack evaluate` and `bench tracking` use: resolve a run folder, make the
    policy for each env it is evaluated on (2 x 2 and 4 x 4 after training on 3 x 3)."""
    from experiments import training
    from experiments.config import load_config
    from experiments.evaluation import evaluate_policy
    from experiments.policies import resolve_policy
    from rostrack_mpe import TrackingConfig

    sets = [
        f"run.out_dir={str(tmp_path)!r}", "run.name='tiny_team'", "run.episodes=24", "run.max_minutes=0",
        "algo.log_every_episodes=8", "algo.checkpoint_every_episodes=24", "env.max_cycles=10", "env.pf_particles=64",
        "algo.random_episodes=8", "algo.batch_size=32", "algo.updates_per_round=2",
    ]
    run_dir = training.train_run(load_config("team3x3", sets), progress=None, final_eval=False)["run_dir"]
    spec = resolve_policy(run_dir)
    for n, m in ((2, 2), (4, 4)):
        config = TrackingConfig(num_trackers=n, num_targets=m, target_preset="medium", estimator="pf", pf_particles=64)
        result = evaluate_policy(spec.make(config), config, episodes=3, steps=5)
        assert result.errors.shape == (3, 5) and np.isfinite(result.errors).all()
    from experiments.errors import UserError

    with pytest.raises(UserError, match="cannot fly this env"):
        spec.make(TrackingConfig(num_trackers=2, num_targets=2))  # the LS has no velocity slots
