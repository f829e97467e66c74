"""Robust aggregate metrics after Agarwal et al. (2021), written with numpy/scipy only.

Conventions (the paper's errors are lower-is-better):

- A *score matrix* is ``[runs, tasks]``: runs are evaluation episodes, tasks are the steps of a
  window (as the paper's comparison does, every step is one "task" of rliable).
- ``iqm`` is the 25%-trimmed mean (``scipy.stats.trim_mean(x, 0.25)``, as rliable's
  ``aggregate_iqm``); over a score matrix it trims the flattened runs x tasks values.
- ``probability_of_improvement(a, b)`` is P(a < b): for each task the Mann-Whitney U statistic
  over all (run of a, run of b) pairs divided by ``n_a * n_b`` (ties count 1/2), then averaged
  over tasks. It equals ``rliable.metrics.probability_of_improvement(-a, -b)``.
- Stratified bootstrap: each replicate resamples the runs with replacement independently within
  each task (the strata), as rliable's ``StratifiedBootstrap``. ``paired=True`` draws the same
  run indices for every score matrix (our comparisons share initial states, so episode i of a
  and of b belong together); ``paired=False`` resamples each matrix independently, as rliable's
  ``StratifiedIndependentBootstrap``. The interval is the percentile interval.
- Defaults: the IQM ratio (relative change) uses the paired bootstrap; the probability of
  improvement uses the independent one, as rliable (see ``poi_ci``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import stats

TRIM = 0.25


# --------------------------------------------------------------------------- point statistics
def iqm(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean of the middle 50% (``trim_mean(x, 0.25)``); axis=None flattens."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        raise ValueError("iqm of an empty array")
    result = stats.trim_mean(x, TRIM, axis=axis)
    return float(result) if np.ndim(result) == 0 else result


def _iqm_last2(x: np.ndarray) -> np.ndarray:
    """IQM over the last two axes (runs x tasks) of ``[..., runs, tasks]``, vectorised over the rest."""
    flat = x.reshape(x.shape[:-2] + (-1,))
    return stats.trim_mean(flat, TRIM, axis=-1)


def per_step_stats(errors: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step statistics over episodes of ``errors [episodes, steps]``.

    Returns ``iqm``, ``sd`` (sample SD, ddof=1, over all episodes), ``mean``, ``median``,
    ``q25`` and ``q75``, each ``[steps]``.
    """
    errors = np.asarray(errors, dtype=np.float64)
    if errors.ndim != 2:
        raise ValueError(f"errors must be [episodes, steps], got shape {errors.shape}")
    ddof = 1 if errors.shape[0] > 1 else 0
    q25, median, q75 = np.percentile(errors, [25, 50, 75], axis=0)
    return {
        "iqm": stats.trim_mean(errors, TRIM, axis=0),
        "sd": errors.std(axis=0, ddof=ddof),
        "mean": errors.mean(axis=0),
        "median": median,
        "q25": q25,
        "q75": q75,
    }


def window(errors: np.ndarray, first: int, last: int) -> np.ndarray:
    """Steps ``first..last`` (numbered from 1, inclusive) of ``errors [episodes, steps]``."""
    steps = errors.shape[-1]
    if not 1 <= first <= last <= steps:
        raise ValueError(f"window {first}-{last} is outside steps 1-{steps}")
    return errors[..., first - 1 : last]


def poi_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """P(a < b) per task for score matrices ``a [..., n_a, tasks]`` and ``b [..., n_b, tasks]``.

    Vectorised over leading axes. Uses ranks of the pooled sample (ties get average ranks):
    U_b = R_b - n_b (n_b + 1) / 2 counts the pairs with a_i < b_j, plus 1/2 per tie.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n_a, n_b = a.shape[-2], b.shape[-2]
    pooled = np.concatenate((a, b), axis=-2)
    ranks = stats.rankdata(pooled, axis=-2)
    rank_sum_b = ranks[..., n_a:, :].sum(axis=-2)
    u_b = rank_sum_b - n_b * (n_b + 1) / 2.0
    return u_b / (n_a * n_b)


def probability_of_improvement(errors_a: np.ndarray, errors_b: np.ndarray) -> float:
    """P(a < b) for lower-is-better scores, averaged over tasks; 1-D inputs are one task."""
    a, b = _as_matrix(errors_a), _as_matrix(errors_b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b need the same tasks: {a.shape[1]} vs {b.shape[1]}")
    return float(poi_matrix(a, b).mean())


def _poi_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return poi_matrix(a, b).mean(axis=-1)


def relative_change(errors_a: np.ndarray, errors_b: np.ndarray) -> float:
    """IQM(a) / IQM(b) - 1 (negative: a has lower error than b)."""
    return float(iqm(errors_a) / iqm(errors_b) - 1.0)


def _relative_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _iqm_last2(a) / _iqm_last2(b) - 1.0


def _as_matrix(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        return x[:, None]
    if x.ndim != 2:
        raise ValueError(f"scores must be [runs] or [runs, tasks], got shape {x.shape}")
    return x


# --------------------------------------------------------------------------- bootstrap
@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap percentile interval."""

    value: float
    low: float
    high: float
    confidence: float = 0.95

    def as_dict(self) -> dict[str, float]:
        return {"value": self.value, "low": self.low, "high": self.high, "confidence": self.confidence}

    def format(self, fmt: str = "{:.3f}") -> str:
        return f"{fmt.format(self.value)} [{fmt.format(self.low)}, {fmt.format(self.high)}]"


def stratified_bootstrap(
    statistic: Callable[..., np.ndarray],
    matrices: Sequence[np.ndarray],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
    paired: bool = True,
    chunk: int | None = None,
) -> Interval:
    """Percentile CI of ``statistic`` under a stratified (per-task) bootstrap over runs.

    ``statistic(*mats)`` takes score matrices with a leading replicate axis ``[R, runs, tasks]``
    and returns ``[R]``. With ``paired`` every matrix uses the same run indices (needs equal run
    counts); without, each matrix is resampled independently.
    """
    return stratified_bootstraps(
        lambda *mats: np.asarray(statistic(*mats))[:, None], matrices, reps, confidence, seed, paired, chunk
    )[0]


def stratified_bootstraps(
    statistic: Callable[..., np.ndarray],
    matrices: Sequence[np.ndarray],
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
    paired: bool = True,
    chunk: int | None = None,
) -> list[Interval]:
    """``stratified_bootstrap`` for a statistic returning ``[R, K]``: K intervals from the same
    resamples (one resampling pass for several statistics of the same matrices)."""
    mats = [_as_matrix(m) for m in matrices]
    tasks = mats[0].shape[1]
    if any(m.shape[1] != tasks for m in mats):
        raise ValueError("all score matrices need the same number of tasks")
    if paired and len({m.shape[0] for m in mats}) > 1:
        raise ValueError("a paired bootstrap needs the same number of runs in every matrix")
    point = np.asarray(statistic(*[m[None] for m in mats]), dtype=np.float64)[0]
    rng = np.random.default_rng(seed)
    cells = sum(m.shape[0] for m in mats) * tasks
    chunk = chunk or max(1, min(reps, 2_000_000 // max(cells, 1)))
    task_index = np.arange(tasks)
    values = []
    done = 0
    while done < reps:
        r = min(chunk, reps - done)
        if paired:
            idx = rng.integers(0, mats[0].shape[0], size=(r, mats[0].shape[0], tasks))
            samples = [m[idx, task_index] for m in mats]
        else:
            samples = [m[rng.integers(0, m.shape[0], size=(r, m.shape[0], tasks)), task_index] for m in mats]
        values.append(np.asarray(statistic(*samples), dtype=np.float64))
        done += r
    replicates = np.concatenate(values)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [100 * alpha, 100 * (1 - alpha)], axis=0)
    return [Interval(float(v), float(lo), float(hi), confidence) for v, lo, hi in zip(point, low, high)]


def iqm_ci(errors: np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int | None = 0) -> Interval:
    """IQM of a score matrix with its stratified bootstrap CI."""
    return stratified_bootstrap(_iqm_last2, [errors], reps=reps, confidence=confidence, seed=seed)


def poi_ci(
    errors_a: np.ndarray,
    errors_b: np.ndarray,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
    paired: bool = False,
) -> Interval:
    """P(a < b) (lower-is-better) with its stratified bootstrap CI.

    Independent by default (as rliable): a paired resample gives the same-episode pairs (i, i)
    twice the weight of the others, which shifts the Mann-Whitney statistic when a_i and b_i are
    correlated. A replicate reweights the runs by their resample counts: per task, with a's
    values sorted, each b_j is preceded by the summed counts of the a below it (and half those
    equal to it), so a replicate costs O(runs) per task, not O(n_a n_b).
    """
    a, b = _as_matrix(errors_a), _as_matrix(errors_b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b need the same tasks: {a.shape[1]} vs {b.shape[1]}")
    if paired and a.shape[0] != b.shape[0]:
        raise ValueError("a paired bootstrap needs the same number of runs in a and b")
    n_a, n_b, tasks = a.shape[0], b.shape[0], a.shape[1]
    point = float(poi_matrix(a, b).mean())
    order = np.argsort(a, axis=0, kind="stable").T  # [tasks, n_a]: a's runs in increasing order per task
    sorted_a = np.take_along_axis(a, order.T, axis=0).T  # [tasks, n_a]
    below = np.stack([np.searchsorted(sorted_a[t], b[:, t], side="left") for t in range(tasks)])  # [tasks, n_b]
    upto = np.stack([np.searchsorted(sorted_a[t], b[:, t], side="right") for t in range(tasks)])
    rng = np.random.default_rng(seed)
    chunk = max(1, min(reps, 4_000_000 // max(tasks * (n_a + n_b), 1)))
    values = []
    done = 0
    while done < reps:
        r = min(chunk, reps - done)
        counts_a = _resample_counts(rng, n_a, tasks, r)
        counts_b = counts_a if paired else _resample_counts(rng, n_b, tasks, r)
        in_order = np.take_along_axis(counts_a, order[:, None, :], axis=2).astype(np.float64)
        cumulative = np.concatenate((np.zeros((tasks, r, 1)), np.cumsum(in_order, axis=2)), axis=2)  # [tasks, r, n_a + 1]
        less = np.take_along_axis(cumulative, np.broadcast_to(below[:, None, :], (tasks, r, n_b)), axis=2)
        equal = np.take_along_axis(cumulative, np.broadcast_to(upto[:, None, :], (tasks, r, n_b)), axis=2) - less
        per_task = ((less + 0.5 * equal) * counts_b).sum(axis=-1) / (n_a * n_b)
        values.append(per_task.mean(axis=0))
        done += r
    replicates = np.concatenate(values)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [100 * alpha, 100 * (1 - alpha)])
    return Interval(point, float(low), float(high), confidence)


def _resample_counts(rng: np.random.Generator, n: int, tasks: int, reps: int) -> np.ndarray:
    """How often each run is drawn in n draws with replacement: float32 [tasks, reps, n]."""
    draws = rng.integers(0, n, size=(tasks * reps, n))
    flat = (np.arange(tasks * reps)[:, None] * n + draws).ravel()
    return np.bincount(flat, minlength=tasks * reps * n).astype(np.float32).reshape(tasks, reps, n)


def relative_change_ci(
    errors_a: np.ndarray,
    errors_b: np.ndarray,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int | None = 0,
    paired: bool = True,
) -> Interval:
    """IQM(a) / IQM(b) - 1 with its stratified bootstrap CI."""
    return stratified_bootstrap(
        _relative_batched, [errors_a, errors_b], reps=reps, confidence=confidence, seed=seed, paired=paired
    )


# --------------------------------------------------------------------------- one comparison, five metrics
# The two IQM definitions (as changes a / b - 1) and the three probabilities of improvement under
# which a comparison of two policies is judged; a verdict holds only where all of them agree.
CHANGE_METRICS = ("pooled IQM", "mean of per-step IQMs")
POI_METRICS = ("PoI per step", "PoI per episode", "PoI paired")
COMPARISON_METRICS = CHANGE_METRICS + POI_METRICS


def episode_rmse(errors: np.ndarray) -> np.ndarray:
    """Per-episode RMSE ``[episodes]`` of ``errors [episodes, steps]`` (one window)."""
    errors = np.asarray(errors, dtype=np.float64)
    return np.sqrt(np.mean(errors**2, axis=-1))


def _changes_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[R, 2]``: a / b - 1 of the pooled IQM and of the mean of the per-step IQMs."""
    pooled = _iqm_last2(a) / _iqm_last2(b) - 1.0
    per_step = stats.trim_mean(a, TRIM, axis=-2).mean(axis=-1) / stats.trim_mean(b, TRIM, axis=-2).mean(axis=-1) - 1.0
    return np.stack((pooled, per_step), axis=-1)


def _trimmed_mean_of_counts(sorted_values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``trim_mean(., 0.25)`` of the multisets holding ``sorted_values [..., K]`` (increasing) with
    multiplicities ``counts [..., R, K]`` (each summing to the multiset's size): ``[..., R]``. The
    mean of the sorted multiset's positions ``[g, size - g)``, g = int(0.25 size), as ``trim_mean``
    takes them; ties are equal values, so their order does not matter."""
    size = int(round(float(counts[..., 0, :].sum(axis=-1).ravel()[0])))
    cut = int(TRIM * size)
    upper = np.cumsum(counts, axis=-1)
    weight = np.minimum(upper, size - cut)
    weight -= np.maximum(upper - counts, cut)
    np.maximum(weight, 0.0, out=weight)
    return np.einsum("...rk,...k->...r", weight, sorted_values) / (size - 2 * cut)


def _changes_ci(a: np.ndarray, b: np.ndarray, reps: int, confidence: float, seed: int | None) -> list[Interval]:
    """CIs of ``_changes_batched(a, b)`` under the paired stratified bootstrap (the same run
    counts per step for a and b), computed from resample counts over the sorted values: a
    replicate costs O(runs x steps), not a partition of its resampled matrices. The replicates
    have the distribution of ``stratified_bootstraps(_changes_batched, [a, b])``'s, not its draws."""
    runs, tasks = a.shape
    point = _changes_batched(a[None], b[None])[0]
    per_task = [np.argsort(m, axis=0, kind="stable").T for m in (a, b)]  # [tasks, runs] each
    # float32 in the replicates: counts and their cumulative sums are exact integers below 2^24,
    # and a replicate's IQM is good to about 1e-6 relative, far inside any interval
    per_task_values = [np.take_along_axis(m.T, order, axis=1).astype(np.float32) for m, order in zip((a, b), per_task)]
    pooled = [np.argsort(m.T.ravel(), kind="stable") for m in (a, b)]  # task-major flat index t * runs + i
    pooled_values = [m.T.ravel()[order].astype(np.float32) for m, order in zip((a, b), pooled)]
    rng = np.random.default_rng(seed)
    chunk = max(1, min(reps, 4_000_000 // max(tasks * runs, 1)))
    values = []
    done = 0
    while done < reps:
        r = min(chunk, reps - done)
        counts = _resample_counts(rng, runs, tasks, r)  # float32 [tasks, r, runs]
        flat = counts.transpose(1, 0, 2).reshape(r, tasks * runs)
        iqm_pooled, iqm_steps = [], []
        for i in range(2):
            iqm_pooled.append(_trimmed_mean_of_counts(pooled_values[i], flat[:, pooled[i]]))
            in_order = np.take_along_axis(counts, per_task[i][:, None, :], axis=2)
            iqm_steps.append(_trimmed_mean_of_counts(per_task_values[i], in_order).mean(axis=0))
        values.append(np.stack((iqm_pooled[0] / iqm_pooled[1] - 1.0, iqm_steps[0] / iqm_steps[1] - 1.0), axis=-1))
        done += r
    replicates = np.concatenate(values)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(replicates, [100 * alpha, 100 * (1 - alpha)], axis=0)
    return [Interval(float(v), float(lo), float(hi), confidence) for v, lo, hi in zip(point, low, high)]


def _paired_poi_batched(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[R]``: share of runs where a < b (ties 1/2), for paired runs ``[R, runs, 1]``."""
    return np.mean(a < b, axis=(-2, -1)) + 0.5 * np.mean(a == b, axis=(-2, -1))


def comparison_values(errors_a: np.ndarray, errors_b: np.ndarray) -> dict[str, float]:
    """a against b (lower is better), ``[episodes, steps]`` of one window, paired by episode:
    ``COMPARISON_METRICS`` to their values. The changes IQM(a) / IQM(b) - 1 pooled over episodes x
    steps and of the mean of per-step IQMs; P(a < b) per step unpaired (rliable's, averaged over
    the steps), of the per-episode RMSE over the window unpaired, and per episode paired (the share
    of episodes where a's RMSE is lower, ties 1/2)."""
    a, b = _as_matrix(errors_a), _as_matrix(errors_b)
    if a.shape != b.shape:
        raise ValueError(f"a and b must be paired [episodes, steps] of one window; got {a.shape} and {b.shape}")
    pooled, per_step = _changes_batched(a[None], b[None])[0]
    rmse_a, rmse_b = episode_rmse(a)[:, None], episode_rmse(b)[:, None]
    values = (
        pooled, per_step, probability_of_improvement(a, b), probability_of_improvement(rmse_a, rmse_b),
        _paired_poi_batched(rmse_a[None], rmse_b[None])[0],
    )  # fmt: skip
    return dict(zip(COMPARISON_METRICS, (float(v) for v in values)))


def comparison_intervals(
    errors_a: np.ndarray, errors_b: np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int | None = 0
) -> dict[str, Interval]:
    """``comparison_values`` (the same statistics) with 95% (``confidence``) percentile CIs: the changes and the paired
    PoI by the paired bootstrap (stratified per step for the changes, over episodes for the
    paired PoI), the unpaired PoIs by the independent one (``poi_ci``, as rliable)."""
    a, b = _as_matrix(errors_a), _as_matrix(errors_b)
    if a.shape != b.shape:
        raise ValueError(f"a and b must be paired [episodes, steps] of one window; got {a.shape} and {b.shape}")
    rmse_a, rmse_b = episode_rmse(a)[:, None], episode_rmse(b)[:, None]
    intervals = _changes_ci(a, b, reps, confidence, seed)
    intervals += [
        poi_ci(a, b, reps=reps, confidence=confidence, seed=seed),
        poi_ci(rmse_a, rmse_b, reps=reps, confidence=confidence, seed=seed),
        stratified_bootstrap(_paired_poi_batched, [rmse_a, rmse_b], reps=reps, confidence=confidence, seed=seed),
    ]
    return dict(zip(COMPARISON_METRICS, intervals))


def direction_verdict(values: dict[str, float]) -> str:
    """"lower under every metric", "higher under every metric" or "no difference" when all of
    ``COMPARISON_METRICS`` agree (changes below / above 0, PoIs above / below 1/2, or all exactly
    neutral), else "depends on the metric"."""
    changes = [values[m] for m in CHANGE_METRICS]
    pois = [values[m] for m in POI_METRICS]
    if all(c == 0 for c in changes) and all(p == 0.5 for p in pois):
        return "no difference"
    if all(c < 0 for c in changes) and all(p > 0.5 for p in pois):
        return "lower under every metric"
    if all(c > 0 for c in changes) and all(p < 0.5 for p in pois):
        return "higher under every metric"
    return "depends on the metric"
