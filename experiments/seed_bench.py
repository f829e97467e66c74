"""``rostrack bench seeds``: the wall time of S seeds trained as seed ensembles against one seed alone.

All are timed on the same config and the same number of episodes per seed (so the same update
schedule; the table shows the gradient steps per seed), in turns, ``repeats`` times each:

1. seed 0 alone (``learner.learn``), in this process;
2. seeds 0..S-1 as one ``algorithms.seeds.SeedEnsemble``, in this process;
3. with ``workers`` W > 1, seeds 0..S-1 as ``rostrack sweep CONFIG --seeds ... --workers W`` trains
   them: dealt out to W ensembles (``experiments.sweep.ensembles``), each in its own spawned
   process. Each worker builds its learners and compiles the env's kernels, waits at a barrier,
   then trains; the row's time is the slowest worker's, from the barrier (process start-up is
   left out, as the kernels' compilation is for the rows above);
4. with ``process_backend`` too, the same W processes train their seeds one after another, each
   alone: ``rostrack sweep --backend process`` (one seed per process, W at a time), the way
   before seed ensembles.

No logs or checkpoints are written. The issue's goal: S = 8 in at most 2.5x the one seed's time.
"""

from __future__ import annotations

import time
from typing import Any

from experiments.bench import run_at_barrier
from experiments.config import RunConfig


def _learner(cfg: RunConfig, seed: int):
    from experiments import learners

    return learners.build_learner(cfg.replace_sections(algo={"seed": seed}))


def _compile_kernels(cfg: RunConfig) -> None:
    warmup = _learner(cfg, 0)
    warmup.learn(warmup.config.num_envs)


def _timed(members: list, episodes: int) -> float:
    """Train ``members`` (one learner alone, or a seed ensemble) ``episodes`` each; the wall seconds."""
    from algorithms.seeds import SeedEnsemble

    start = time.perf_counter()
    if len(members) == 1:
        members[0].learn(episodes)
    else:
        failed = [f"seed {i}: {exc}" for i, exc in enumerate(SeedEnsemble(members).learn(episodes)) if exc is not None]
        if failed:
            raise RuntimeError(f"bench seeds: {'; '.join(failed)}")
    return time.perf_counter() - start


def _worker(cfg: RunConfig, seeds: list[int], episodes: int, ensemble: bool, threads: int, barrier, results) -> None:
    """One sweep worker on ``threads`` kernel threads, as the sweep's: its seeds as one ensemble
    (else one after another), timed from the barrier; puts (seconds, gradient steps per seed, error)."""
    from algorithms.seeds import retain_freed_memory
    from experiments.sweep import limit_kernel_threads

    try:
        limit_kernel_threads(threads)
        retain_freed_memory()
        _compile_kernels(cfg)
        members = [_learner(cfg, seed) for seed in seeds]
        barrier.wait()
        seconds = _timed(members, episodes) if ensemble else sum(_timed([member], episodes) for member in members)
        results.put((seconds, [m.num_gradient_steps for m in members], None))
    except Exception as exc:
        barrier.abort()
        results.put((0.0, [], f"{type(exc).__name__}: {exc}"))


def _timed_workers(cfg: RunConfig, num_seeds: int, episodes: int, workers: int, ensemble: bool = True) -> tuple[float, list[int]]:
    """The seeds dealt out to ``workers`` spawned processes as the sweep deals them, as ensembles
    (else each seed alone, in turn); the slowest worker's seconds and every seed's gradient steps."""
    from experiments.sweep import ensembles, threads_per_worker

    groups = ensembles([{"grid": {}} for _ in range(num_seeds)], workers)
    threads = threads_per_worker(len(groups))
    outcomes = run_at_barrier(_worker, [(cfg, group, episodes, ensemble, threads) for group in groups], "bench seeds")
    errors = [error for _, _, error in outcomes if error is not None]
    if errors:
        raise RuntimeError(f"bench seeds: a worker failed: {errors[0]}")
    return max(seconds for seconds, _, _ in outcomes), [steps for _, group_steps, _ in outcomes for steps in group_steps]


def run(
    cfg: RunConfig, num_seeds: int, episodes: int, repeats: int = 2, workers: int = 1, process_backend: bool = False,
) -> tuple[str, dict[str, Any]]:
    """The markdown table and its numbers for ``num_seeds`` seeds of ``cfg``, ``episodes`` each;
    the runs are timed in turns, ``repeats`` times each, and the fastest of each counts (robust to
    other load on the machine). ``workers`` > 1 adds the sweep's way on that many processes, and
    ``process_backend`` the one-seed-per-process way on as many."""
    from algorithms.seeds import retain_freed_memory

    for name, value, low in (("num_seeds", num_seeds, 2), ("episodes", episodes, 1), ("repeats", repeats, 1), ("workers", workers, 1)):
        if value < low:
            raise ValueError(f"{name}={value!r} is invalid; allowed: an integer >= {low}")
    if process_backend and workers < 2:
        raise ValueError(f"process_backend=True needs workers >= 2; got workers={workers}")
    retain_freed_memory()  # as the ensemble does, so all runs allocate alike
    _compile_kernels(cfg)
    one, many, spread, apart = [], [], [], []
    spread_steps: list[int] = []
    apart_steps: list[int] = []
    for _ in range(repeats):
        alone = [_learner(cfg, 0)]
        one.append(_timed(alone, episodes))
        members = [_learner(cfg, seed) for seed in range(num_seeds)]
        many.append(_timed(members, episodes))
        if workers > 1:
            seconds, spread_steps = _timed_workers(cfg, num_seeds, episodes, workers)
            spread.append(seconds)
        if process_backend:
            seconds, apart_steps = _timed_workers(cfg, num_seeds, episodes, workers, ensemble=False)
            apart.append(seconds)
    one_s, many_s = min(one), min(many)
    steps = [m.num_gradient_steps for m in members]
    numbers = {
        "config": cfg.source, "episodes": episodes, "seeds": num_seeds, "workers": workers, "one_seed_s": one,
        "ensemble_s": many, "ratio": many_s / one_s, "gradient_steps_one": alone[0].num_gradient_steps,
        "gradient_steps_per_seed": steps,
    }  # fmt: skip
    runs = lambda times: ", ".join(f"{t:.1f}" for t in times)
    rows = [
        "| run | wall time (s), fastest | every run (s) | gradient steps per seed | ratio to one seed |",
        "|---|---:|---|---:|---:|",
        f"| seed 0 alone | {one_s:.1f} | {runs(one)} | {alone[0].num_gradient_steps} | 1.00 |",
        f"| seeds 0-{num_seeds - 1}, one ensemble | {many_s:.1f} | {runs(many)} | {min(steps)}-{max(steps)} | {many_s / one_s:.2f} |",
    ]  # fmt: skip
    if workers > 1:
        spread_s = min(spread)
        numbers.update(workers_s=spread, workers_ratio=spread_s / one_s, gradient_steps_workers=sorted(spread_steps))
        rows.append(
            f"| seeds 0-{num_seeds - 1}, {min(workers, num_seeds)} ensembles in {min(workers, num_seeds)} processes (the sweep's way) "
            f"| {spread_s:.1f} | {runs(spread)} | {min(spread_steps)}-{max(spread_steps)} | {spread_s / one_s:.2f} |"
        )
    if process_backend:
        apart_s = min(apart)
        numbers.update(process_backend_s=apart, process_backend_ratio=apart_s / one_s, gradient_steps_process_backend=sorted(apart_steps))
        rows.append(
            f"| seeds 0-{num_seeds - 1}, one at a time in {min(workers, num_seeds)} processes (`--backend process`) "
            f"| {apart_s:.1f} | {runs(apart)} | {min(apart_steps)}-{max(apart_steps)} | {apart_s / one_s:.2f} |"
        )
    return "\n".join(rows), numbers
