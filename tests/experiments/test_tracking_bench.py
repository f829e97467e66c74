"""The verdicts of `rostrack bench tracking`'s comparisons (experiments.tracking_bench.comparison_line)."""

import numpy as np

from experiments.tracking_bench import comparison_line


def _row(errors: np.ndarray) -> dict:
    return {"preset": "medium", "population": "1 x 1", "estimator": "pf", "path": "lead", "errors": errors}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip("|").split("|")]


def test_a_uniformly_lower_error_is_lower_under_every_metric():
    rng = np.random.default_rng(0)
    base = rng.uniform(1.0, 2.0, (200, 200))
    cells = _cells(comparison_line(_row(0.5 * base), _row(base)))
    assert cells[4] == "-50.0%" and cells[5] == "-50.0%"
    assert float(cells[6]) > 0.9 and cells[8] == "1.00"
    assert cells[9] == "lower under every metric"


def test_metrics_that_disagree_give_no_verdict():
    """A little worse than the base on two steps in three, much better on the third: the IQMs and
    the per-episode RMSE say lower, the per-step probability of improvement about one third."""
    base = np.ones((400, 200))
    row = np.full((400, 200), 1.05)
    row[:, ::3] = 0.7
    cells = _cells(comparison_line(_row(row), _row(base)))
    assert float(cells[4].rstrip("%")) < 0 and cells[8] == "1.00" and abs(float(cells[6]) - 1 / 3) < 0.05
    assert cells[9] == "depends on the metric"


def test_the_same_errors_are_no_difference():
    base = np.random.default_rng(1).uniform(0.0, 1.0, (100, 200))
    assert _cells(comparison_line(_row(base.copy()), _row(base)))[9] == "no difference"


def test_shared_cores_table_times_each_process_count_with_the_default_and_the_share():
    import numba

    from experiments import tracking_bench
    from experiments.sweep import threads_per_worker

    table = tracking_bench.shared_cores_table((1, 2), num_envs=2, min_time_s=0.05)
    rows = [line.split("|")[1:-1] for line in table.splitlines() if line.startswith("| ") and line[2].isdigit()]
    two_rows = threads_per_worker(2) < numba.config.NUMBA_NUM_THREADS
    assert [int(row[0]) for row in rows] == ([1, 2, 2] if two_rows else [1, 2])
    assert all(float(row[2].replace(",", "")) > 0 for row in rows)
    if two_rows:
        assert "default" in rows[1][1] and f"{threads_per_worker(2)} (the sweep's share)" in rows[2][1]


def test_the_window_picks_the_steps_compared():
    """Lower on steps 3-75 only: lower there, no difference over steps 126-200."""
    base = np.random.default_rng(2).uniform(1.0, 2.0, (200, 200))
    row = base.copy()
    row[:, :75] *= 0.5
    assert _cells(comparison_line(_row(row), _row(base), (3, 75)))[9] == "lower under every metric"
    assert _cells(comparison_line(_row(row), _row(base)))[9] == "no difference"
