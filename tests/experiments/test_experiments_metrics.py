"""IQM, probability of improvement and the stratified bootstrap against hand-computed values."""

import numpy as np
import pytest
from scipy import stats

from experiments import metrics


def test_iqm_hand_computed():
    # 8 values: trim 2 from each end, mean of 3, 4, 5, 6.
    assert metrics.iqm(np.arange(1, 9)) == pytest.approx(4.5)
    # 4 values: trim 1 each end -> mean(2, 3); an outlier does not move it.
    assert metrics.iqm([1.0, 2.0, 3.0, 1000.0]) == pytest.approx(2.5)
    # axis: per column
    x = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    np.testing.assert_allclose(metrics.iqm(x, axis=0), [2.5, 25.0])
    # a score matrix is trimmed flattened (rliable's aggregate_iqm): 8 values 1..4, 10..40
    assert metrics.iqm(x) == pytest.approx(np.mean([3.0, 4.0, 10.0, 20.0]))


def test_per_step_stats():
    errors = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [100.0, 8.0]])
    st = metrics.per_step_stats(errors)
    np.testing.assert_allclose(st["iqm"], [4.0, 5.0])
    np.testing.assert_allclose(st["sd"], errors.std(axis=0, ddof=1))
    np.testing.assert_allclose(st["median"], [4.0, 5.0])


def test_window_is_one_based_inclusive():
    errors = np.arange(10)[None, :] * np.ones((3, 1))
    np.testing.assert_array_equal(metrics.window(errors, 3, 5)[0], [2, 3, 4])
    with pytest.raises(ValueError):
        metrics.window(errors, 0, 5)
    with pytest.raises(ValueError):
        metrics.window(errors, 5, 11)


def test_probability_of_improvement_hand_computed():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([2.0, 3.0, 4.0])
    # pairs with a_i < b_j: (1,2) (1,3) (1,4) (2,3) (2,4) (3,4) = 6; ties (2,2) (3,3) count 1/2 -> 7/9
    assert metrics.probability_of_improvement(a, b) == pytest.approx(7 / 9)
    assert metrics.probability_of_improvement(b, a) == pytest.approx(2 / 9)
    assert metrics.probability_of_improvement(a, a) == pytest.approx(0.5)


def test_probability_of_improvement_averages_tasks():
    a = np.array([[1.0, 5.0], [2.0, 6.0]])
    b = np.array([[3.0, 0.0], [4.0, 1.0]])
    # task 0: a always lower (1); task 1: a never lower (0) -> 0.5
    assert metrics.probability_of_improvement(a, b) == pytest.approx(0.5)
    np.testing.assert_allclose(metrics.poi_matrix(a, b), [1.0, 0.0])


def test_probability_of_improvement_matches_mann_whitney():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 5, size=(40, 6)).astype(float)  # many ties
    b = rng.integers(1, 6, size=(30, 6)).astype(float)
    expected = np.mean([stats.mannwhitneyu(b[:, t], a[:, t]).statistic / (40 * 30) for t in range(6)])
    assert metrics.probability_of_improvement(a, b) == pytest.approx(expected)


def test_bootstrap_intervals():
    rng = np.random.default_rng(0)
    a = rng.gamma(2.0, size=(50, 10))
    b = a * 1.3 + 0.1
    poi = metrics.poi_ci(a, b, reps=500, seed=1)
    assert poi.low <= poi.value <= poi.high
    assert poi.value == pytest.approx(metrics.probability_of_improvement(a, b))
    rel = metrics.relative_change_ci(a, b, reps=500, seed=1)
    assert rel.value == pytest.approx(metrics.iqm(a) / metrics.iqm(b) - 1)
    assert rel.low <= rel.value <= rel.high < 0
    ci = metrics.iqm_ci(a, reps=500, seed=1)
    assert ci.low <= ci.value <= ci.high
    assert metrics.iqm_ci(a, reps=500, seed=1) == ci  # seeded: reproducible
    # constant data: the interval collapses
    flat = np.full((20, 5), 2.0)
    c = metrics.iqm_ci(flat, reps=100)
    assert c.low == c.value == c.high == 2.0
    # the vectorised PoI bootstrap agrees with the generic one (independent resampling)
    generic = metrics.stratified_bootstrap(metrics._poi_batched, [a, b], reps=2000, seed=5, paired=False)
    fast = metrics.poi_ci(a, b, reps=2000, seed=5)
    assert abs(generic.low - fast.low) < 0.03 and abs(generic.high - fast.high) < 0.03


def test_against_rliable():
    rliable_metrics = pytest.importorskip("rliable.metrics")
    from rliable import library as rly

    rng = np.random.default_rng(7)
    a = rng.gamma(2.0, size=(30, 8))
    b = rng.gamma(2.3, size=(30, 8))
    assert metrics.iqm(a) == pytest.approx(rliable_metrics.aggregate_iqm(a))
    # rliable's PoI is higher-is-better P(X > Y): ours on errors is its value on negated scores.
    assert metrics.probability_of_improvement(a, b) == pytest.approx(rliable_metrics.probability_of_improvement(-a, -b))
    point, interval = rly.get_interval_estimates({"a": a}, lambda x: np.array([rliable_metrics.aggregate_iqm(x)]), reps=500)
    ours = metrics.iqm_ci(a, reps=500, seed=0)
    assert ours.value == pytest.approx(point["a"][0])
    assert abs(ours.low - interval["a"][0, 0]) < 0.1 * ours.value
    assert abs(ours.high - interval["a"][1, 0]) < 0.1 * ours.value
    pairs = {"a,b": (-a[:, :2], -b[:, :2])}  # two tasks: rliable's PoI bootstrap is a Python loop (~40 ms a replicate here)
    p_point, p_interval = rly.get_interval_estimates(pairs, rliable_metrics.probability_of_improvement, reps=300)
    poi = metrics.poi_ci(a[:, :2], b[:, :2], reps=300, seed=0)
    assert poi.value == pytest.approx(float(np.ravel(p_point["a,b"])[0]))
    assert abs(poi.low - float(np.ravel(p_interval["a,b"][0])[0])) < 0.05
    assert abs(poi.high - float(np.ravel(p_interval["a,b"][1])[0])) < 0.05


def test_trimmed_mean_of_resample_counts_is_trim_mean_of_the_resample():
    """The counts form of the comparison bootstrap (``_changes_ci``) gives exactly trim_mean of the
    resampled values, per step and pooled, ties included."""
    rng = np.random.default_rng(2)
    a = np.round(rng.gamma(2.0, size=(37, 5)), 1)  # rounded: many ties
    counts = metrics._resample_counts(np.random.default_rng(1), 37, 5, 3)  # [tasks, reps, runs]
    order = np.argsort(a, axis=0).T
    per_step = metrics._trimmed_mean_of_counts(np.take_along_axis(a.T, order, 1), np.take_along_axis(counts, order[:, None, :], 2))
    flat_order = np.argsort(a.T.ravel())
    pooled = metrics._trimmed_mean_of_counts(a.T.ravel()[flat_order], counts.transpose(1, 0, 2).reshape(3, -1)[:, flat_order])
    for r in range(3):
        resample = [np.repeat(a[:, t], counts[t, r].astype(int)) for t in range(5)]
        for t in range(5):
            assert per_step[t, r] == pytest.approx(stats.trim_mean(resample[t], 0.25), rel=1e-6)
        assert pooled[r] == pytest.approx(stats.trim_mean(np.concatenate(resample), 0.25), rel=1e-6)


def test_comparison_under_five_metrics():
    rng = np.random.default_rng(4)
    b = rng.gamma(2.0, size=(60, 12))
    a = 0.8 * b * rng.uniform(0.9, 1.1, size=b.shape)
    values = metrics.comparison_values(a, b)
    assert list(values) == list(metrics.COMPARISON_METRICS)
    assert values["pooled IQM"] == pytest.approx(metrics.iqm(a) / metrics.iqm(b) - 1)
    assert values["mean of per-step IQMs"] == pytest.approx(metrics.iqm(a, axis=0).mean() / metrics.iqm(b, axis=0).mean() - 1)
    assert values["PoI per step"] == pytest.approx(metrics.probability_of_improvement(a, b))
    rmse_a, rmse_b = np.sqrt((a**2).mean(axis=1)), np.sqrt((b**2).mean(axis=1))
    assert values["PoI per episode"] == pytest.approx(metrics.probability_of_improvement(rmse_a, rmse_b))
    assert values["PoI paired"] == pytest.approx(np.mean(rmse_a < rmse_b))
    intervals = metrics.comparison_intervals(a, b, reps=400, seed=3)
    for name, interval in intervals.items():
        assert interval.value == pytest.approx(values[name]) and interval.low <= interval.value <= interval.high
    # the counts bootstrap of the changes has the distribution of the generic paired one
    generic = metrics.stratified_bootstraps(metrics._changes_batched, [a, b], reps=2000, seed=5)
    fast = metrics._changes_ci(a, b, 2000, 0.95, 5)
    for g, f in zip(generic, fast):
        assert abs(g.low - f.low) < 0.01 and abs(g.high - f.high) < 0.01
    assert metrics.direction_verdict(values) == "lower under every metric"
    assert metrics.direction_verdict({**values, "PoI per step": 0.4}) == "depends on the metric"
