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
    mats = [_as_matrix(m) for m in matrices]
    tasks = mats[0].shape[1]
    if any(m.shape[1] != tasks for m in mats):
        raise ValueError("all score matrices need the same number of tasks")
    if paired and len({m.shape[0] for m in mats}) > 1:
        raise ValueError("a paired bootstrap needs the same number of runs in every matrix")
    point = float(np.asarray(statistic(*[m[None] for m in mats]))[0])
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
    low, high = np.percentile(replicates, [100 * alpha, 100 * (1 - alpha)])
    return Interval(point, float(low), float(high), confidence)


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
    correlated. Computed from per-task pairwise comparison matrices and multinomial resample
    counts, so a replicate costs one small matrix product per task.
    """
    a, b = _as_matrix(errors_a), _as_matrix(errors_b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b need the same tasks: {a.shape[1]} vs {b.shape[1]}")
    if paired and a.shape[0] != b.shape[0]:
        raise ValueError("a paired bootstrap needs the same number of runs in a and b")
    n_a, n_b, tasks = a.shape[0], b.shape[0], a.shape[1]
    at, bt = a.T[:, :, None], b.T[:, None, :]  # [tasks, n_a, 1], [tasks, 1, n_b]
    compare64 = (at < bt) + 0.5 * (at == bt)  # [tasks, n_a, n_b]
    point = float(compare64.mean(axis=(1, 2)).mean())
    compare = compare64.astype(np.float32)  # exact: entries are 0, 1/2, 1
    rng = np.random.default_rng(seed)
    chunk = max(1, min(reps, 4_000_000 // max(tasks * (n_a + n_b), 1)))
    values = []
    done = 0
    while done < reps:
        r = min(chunk, reps - done)
        counts_a = _resample_counts(rng, n_a, tasks, r)
        counts_b = counts_a if paired else _resample_counts(rng, n_b, tasks, r)
        weighted = np.matmul(counts_a, compare)  # [tasks, r, n_b]
        per_task = (weighted * counts_b).sum(axis=-1) / (n_a * n_b)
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
