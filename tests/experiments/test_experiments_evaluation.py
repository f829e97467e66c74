"""The evaluation protocol: paired episodes, shapes, terminations, summaries, the loop-radius study."""

import numpy as np
import pytest

from experiments import evaluation, metrics
from experiments.evaluation import evaluate_policy, summarize
from experiments.policies import baseline, resolve_policy
from rostrack_mpe import TrackingConfig

CFG = TrackingConfig.preset("test2b")


class Constant:
    def __init__(self, value):
        self.value, self.name = value, f"const{value}"

    def __call__(self, obs):
        return np.full(obs.shape[:2] + (1,), self.value)


def test_paired_initial_states_and_shapes():
    results = [
        evaluate_policy(baseline(name, CFG), CFG, episodes=12, steps=30, seed=5, name=name)
        for name in ("predefined", "reference-orbit", "straight")
    ] + [evaluate_policy(Constant(0.7), CFG, episodes=12, steps=30, seed=5)]
    for res in results:
        assert res.errors.shape == (12, 30) and np.isfinite(res.errors).all()
        assert res.initial_errors.shape == (12,)
    # identical initial states: the step-0 error (tracker-target distance) is the same for all
    for res in results[1:]:
        np.testing.assert_array_equal(res.initial_errors, results[0].initial_errors)
    # different policies do differ later
    assert not np.allclose(results[0].errors[:, -1], results[2].errors[:, -1])
    # the first two steps show the tracker-target distance (no estimate yet): hundreds of metres
    assert np.median(results[0].errors[:, 0]) > 50


def test_batch_size_does_not_change_results():
    a = evaluate_policy(baseline("predefined", CFG), CFG, episodes=10, steps=40, seed=3, batch_size=10)
    b = evaluate_policy(baseline("predefined", CFG), CFG, episodes=10, steps=40, seed=3, batch_size=3)
    np.testing.assert_array_equal(a.errors, b.errors)
    np.testing.assert_array_equal(a.first_termination, b.first_termination)


def test_other_seed_other_states():
    a = evaluate_policy(baseline("predefined", CFG), CFG, episodes=5, steps=5, seed=0)
    b = evaluate_policy(baseline("predefined", CFG), CFG, episodes=5, steps=5, seed=100)
    assert not np.allclose(a.initial_errors, b.initial_errors)


def test_terminations_are_counted_but_episodes_run_on():
    # turning hard in place from the start never terminates; flying straight away from a target
    # (d_max = 1.5 km) may; in every case all steps are recorded.
    res = evaluate_policy(Constant(0.0), CFG, episodes=20, steps=120, seed=11)
    assert res.errors.shape == (20, 120)
    assert ((res.first_termination > 0) == res.terminated).all()
    assert (res.first_termination <= 120).all()


def test_recorded_trajectories():
    res = evaluate_policy(baseline("predefined", CFG), CFG, episodes=4, steps=50, seed=0, record=2)
    tr = res.trajectories
    assert tr["tracker"].shape == (2, 51, 1, 2) and tr["estimate"].shape == (2, 51, 1, 2)
    # step length 30 m
    step = np.linalg.norm(np.diff(tr["tracker"][:, :, 0], axis=1), axis=-1)
    np.testing.assert_allclose(step, 0.03, rtol=1e-6)
    err = np.linalg.norm(tr["estimate"][:, 1:, 0] - tr["target"][:, 1:, 0], axis=-1) * 1000
    np.testing.assert_allclose(err, res.errors[:2], rtol=1e-9, atol=1e-9)
    orbit = evaluation.orbit_stats(tr, 26, 50)
    assert 50 < orbit["radius_m"] < 200


def test_a_policy_that_asks_for_unclipped_actions_is_flown_unclipped():
    """``clip_actions = False`` on the policy (the faithful reference-orbit) sets the env's flag:
    the heading then changes by 0.3 x 1.5 = 0.45 rad per step instead of the clipped 0.3."""
    unclipped = Constant(1.5)
    unclipped.clip_actions = False
    turns = {}
    for policy in (Constant(1.5), unclipped):
        res = evaluate_policy(policy, CFG, episodes=2, steps=6, seed=0, record=True)
        legs = np.diff(res.trajectories["tracker"][:, :, 0], axis=1)
        turns[policy is unclipped] = np.diff(np.unwrap(np.arctan2(legs[..., 1], legs[..., 0]), axis=1), axis=1)
    np.testing.assert_allclose(turns[False], 0.3, atol=1e-9)
    np.testing.assert_allclose(turns[True], 0.45, atol=1e-9)
    assert CFG.clip_actions is True  # the caller's config is left as it was


def test_summary_windows_and_reference():
    results = [evaluate_policy(baseline(n, CFG), CFG, episodes=16, steps=200, seed=1, name=n) for n in ("predefined", "reference-orbit")]
    s = summarize(results, reference="predefined", reps=200)
    assert list(s["windows"]) == ["steps 1-75", "steps 3-75", "steps 126-200"]
    ro = s["policies"]["reference-orbit"]["windows"]["steps 3-75"]
    w_ro = metrics.window(results[1].errors, 3, 75)
    w_pp = metrics.window(results[0].errors, 3, 75)
    assert ro["iqm_m"]["value"] == pytest.approx(metrics.iqm(w_ro))
    assert ro["relative_change"]["value"] == pytest.approx(metrics.iqm(w_ro) / metrics.iqm(w_pp) - 1)
    assert ro["probability_of_improvement"]["value"] == pytest.approx(metrics.probability_of_improvement(w_ro, w_pp))
    assert "relative_change" not in s["policies"]["predefined"]["windows"]["steps 3-75"]
    returns = s["policies"]["reference-orbit"]["return_vs_reference"]
    assert returns["value"] == pytest.approx(np.mean(results[1].returns - results[0].returns))
    assert returns["low"] < returns["value"] < returns["high"]
    assert "return_vs_reference" not in s["policies"]["predefined"]
    from experiments.reporting import summary_tables

    assert f"{returns['value']:+.1f} [{returns['low']:+.1f}, {returns['high']:+.1f}]" in summary_tables(s)
    with pytest.raises(ValueError, match="not paired"):
        summarize([results[0], evaluate_policy(baseline("straight", CFG), CFG, episodes=16, steps=200, seed=2)])


def test_short_evaluation_windows():
    assert evaluation.window_steps(200) == evaluation.WINDOWS
    assert evaluation.window_steps(30) == {"steps 1-30": (1, 30), "steps 3-30": (3, 30)}
    assert evaluation.window_steps(100) == {"steps 1-75": (1, 75), "steps 3-75": (3, 75), "steps 26-100": (26, 100)}


def test_resolve_policy_errors():
    from experiments.errors import UserError

    with pytest.raises(UserError, match="policy 'nope' not found; allowed: a baseline"):
        resolve_policy("nope")
    assert resolve_policy("predefined").kind == "baseline"


def test_loop_radius_study_tiny():
    from experiments.studies import loop_radius_study

    study = loop_radius_study(radii_m=(150.0, 800.0), windows=(30, 300), episodes=4, steps=400, measure_steps=50, reps=50)
    assert study.iqm_m.shape == (2, 2) and np.isfinite(study.iqm_m).all()
    # with 30 points an 800 m loop only covers an arc: far worse than 150 m (paper Fig. 5)
    assert study.iqm_m[0, 1] > 2 * study.iqm_m[0, 0]
    # with 300 points the large loop is fine
    assert study.iqm_m[1, 1] < study.iqm_m[0, 1]


def test_collisions_and_lost_targets_are_counted_per_episode(tmp_path):
    from experiments.evaluation import _collided, evaluate_policy, save_result, summarize
    from rostrack_mpe import TrackingConfig

    pos = np.array([[[0.0, 0.0], [0.05, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]])
    assert _collided(pos, 0.08).tolist() == [True, False]
    # trackers start within 2 km of each other, so with a 5 km collision radius every step counts
    config = TrackingConfig(num_trackers=2, num_targets=2, tracker_collision_km=5.0)
    straight = evaluate_policy(lambda obs: np.zeros(obs.shape[:2] + (1,)), config, episodes=4, steps=5, name="straight")
    assert straight.collisions.tolist() == [5, 5, 5, 5]
    apart = evaluate_policy(lambda obs: np.zeros(obs.shape[:2] + (1,)), config.replace(tracker_collision_km=0.001), episodes=4, steps=5)
    assert apart.collisions.tolist() == [0, 0, 0, 0]
    summary = summarize([straight], reference=None, reps=50)
    entry = summary["policies"]["straight"]
    assert entry["collision_episodes"] == 4
    assert entry["lost_target_fraction"] == float(np.mean(straight.final_target_errors > 50.0))
    saved = np.load(save_result(straight, tmp_path)["episodes"])
    assert saved["collisions"].tolist() == [5, 5, 5, 5] and saved["final_target_errors"].shape == (4, 2)


class RandomTurns:
    name = "random-turns"

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs):
        return self.rng.uniform(-1.0, 1.0, obs.shape[:2] + (1,))


def test_termination_causes_are_the_terminal_tests_at_the_first_termination():
    """Recomputed from the recorded trajectories: at each episode's first termination, some tracker's
    nearest estimate beyond d_max (far) or within d_min (near), or two trackers within the collision
    radius; no cause for an episode that never terminated."""
    cfg = TrackingConfig(num_trackers=2, num_targets=2, estimator="ekf", target_preset="medium")
    res = evaluate_policy(RandomTurns(0), cfg, episodes=24, steps=80, record=True)
    assert res.terminated.any() and not res.terminated.all()
    traj = res.trajectories
    for e in range(res.episodes):
        t = res.first_termination[e]
        if t == 0:
            assert not res.termination_causes[e].any()
            continue
        trackers, estimates, known = traj["tracker"][e, t], traj["estimate"][e, t], traj["has_estimate"][e, t]
        gaps = np.linalg.norm(trackers[:, None] - estimates[None, known], axis=-1)
        nearest = gaps.min(axis=1) if known.any() else np.full(2, np.nan)
        collided = np.linalg.norm(trackers[0] - trackers[1]) < cfg.tracker_collision_km
        expected = [(nearest > cfg.max_distance_km).any(), (nearest < cfg.min_distance_km).any(), collided]
        assert res.termination_causes[e].tolist() == expected
    counts = res.termination_counts()
    assert list(counts) == ["far", "near", "collision"] and sum(counts.values()) >= res.terminated.sum()


def test_no_termination_causes_under_the_reference_reward():
    res = evaluate_policy(RandomTurns(1), TrackingConfig(reward_form="reference"), episodes=4, steps=20)
    assert res.termination_causes is None and res.termination_counts() is None


def test_terminations_are_counted_for_a_config_that_trains_through_them():
    """terminal_ends_episode only changes training: the same episodes evaluate identically."""
    cfg = TrackingConfig(num_trackers=2, estimator="ekf", target_preset="medium")
    ends = evaluate_policy(RandomTurns(2), cfg, episodes=12, steps=60)
    through = evaluate_policy(RandomTurns(2), cfg.replace(terminal_ends_episode=False), episodes=12, steps=60)
    assert ends.terminated.any()
    np.testing.assert_array_equal(through.terminated, ends.terminated)
    np.testing.assert_array_equal(through.termination_causes, ends.termination_causes)
    np.testing.assert_array_equal(through.errors, ends.errors)
