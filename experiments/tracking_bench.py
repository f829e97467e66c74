"""Moving-target benchmarks: estimator speed (``rostrack bench estimators``) and tracking accuracy
(``rostrack bench tracking``), the tables of docs/performance.md "Moving targets".

Speed: vector-env env-steps/s (1 tracker, 1 target, fixed random actions, auto-reset on) for each
estimator at several batch sizes, the particle filter at several particle counts, and each one's
ratio to the LS env at the same B, measured in the same run. The public peer's particle filter is
quoted beside them as a reference figure (not measured here; issue 10). Then 1-3 processes stepping
the ``team3x3`` env side by side, on numba's default threads and on the sweep's share of the cores.

Accuracy: the paper's protocol (``experiments.evaluation``, paired episodes from ``experiments.config.EVAL_SEED``)
for every (preset, population, estimator, path): the steady-state (steps 126-200) pooled IQM, the
mean of the per-step IQMs over the same window, steps 3-75, and the fraction of targets lost
(error above 50 m after the last step), with the termination rate and which of eq. 8's terminal
tests (far, near, tracker collision) ended the episodes; then
every row against a reference row under both IQMs and three probabilities of improvement, with a
verdict only where they all agree, over the steady state and again over steps 3-75.
"""

from __future__ import annotations

import functools
import time
from typing import Any, Callable, Sequence

import numpy as np

from experiments import metrics
from experiments.bench import config_rate, run_at_barrier
from experiments.config import EVAL_SEED, STEADY_STEPS, TRANSIENT_STEPS
from experiments.evaluation import LOST_THRESHOLD_M, evaluate_policy

# The public peer's 5000-particle filter (JAX, one vehicle-target pair) on this 2-core machine type,
# as issue 10 reports it: about 300 env-steps/s at B = 64, its LS about 650x faster.
PEER_PF_STEPS_PER_S_B64 = 300.0
SPEED_BATCHES = (64, 4096)
PARTICLE_COUNTS = (250, 500, 1000, 2000, 5000)


def speed_table(
    min_time_s: float = 1.0, batches: Sequence[int] = SPEED_BATCHES, particles: Sequence[int] = PARTICLE_COUNTS,
    preset: str = "medium",
) -> str:  # fmt: skip
    """Markdown table of env-steps/s per estimator (and particle count) and B, with the LS ratio."""
    from rostrack_mpe import TrackingConfig

    base = TrackingConfig(target_preset=preset)
    cases = [("ls", {}), ("ekf", {})] + [("pf", {"pf_particles": p}) for p in particles]
    lines = [
        f"Vector env, 1 tracker / 1 target, `target_preset={preset}`, auto-reset on "
        f"(command: `rostrack bench estimators`).",
        "",
        "| estimator | particles | B | env-steps/s | x LS env |",
        "|---|---:|---:|---:|---:|",
    ]
    for b in batches:
        ls_rate = None
        for name, extra in cases:
            rate = config_rate(base.replace(estimator=name, **extra), b, min_time_s=min_time_s)
            ls_rate = rate if name == "ls" else ls_rate
            p = extra.get("pf_particles", "")
            lines.append(f"| {name} | {p} | {b} | {rate:,.0f} | {rate / ls_rate:.3f} |")
    lines.append(
        f"| public peer PF (JAX; quoted, not measured here) | 5000 | 64 | ~{PEER_PF_STEPS_PER_S_B64:,.0f} | ~1/650 |"
    )
    return "\n".join(lines) + "\n"


def _shared_rate(config: Any, num_envs: int, threads: int | None, min_time_s: float, barrier, results) -> None:
    """One of several processes stepping the env at once: its env-steps/s, on ``threads`` kernel
    threads (None: numba's default, every core), timed from the barrier."""
    from experiments.sweep import limit_kernel_threads

    try:
        if threads is not None:
            limit_kernel_threads(threads)
        config_rate(config, num_envs, min_time_s=0.1)  # kernels compiled or loaded before the barrier
        barrier.wait()
        results.put(config_rate(config, num_envs, min_time_s=min_time_s))
    except Exception as exc:
        barrier.abort()
        results.put(f"{type(exc).__name__}: {exc}")


def shared_cores_table(processes: Sequence[int] = (1, 2, 3), min_time_s: float = 3.0, num_envs: int | None = None) -> str:
    """Markdown table: W processes stepping the ``team3x3`` profile's env (its ``[env]`` and
    ``num_envs``, or ``num_envs``) side by side, their total env-steps/s with numba's default
    threads and with the sweep's share of the cores (``experiments.sweep.threads_per_worker``)."""
    import numba

    from experiments.config import load_config
    from experiments.sweep import threads_per_worker

    profile = load_config("team3x3")
    config, num_envs = profile.env, num_envs or profile.algo["num_envs"]
    lines = [
        f"W processes side by side, each stepping the `team3x3` profile's vector env ({config.num_trackers} trackers x "
        f"{config.num_targets} targets, `target_preset={config.target_preset}`, estimator `{config.estimator}` with "
        f"{config.pf_particles} particles), B = {num_envs}, auto-reset on (command: `rostrack bench estimators`).",
        "",
        "| processes | kernel threads each | total env-steps/s | per process |",
        "|---:|---|---:|---:|",
    ]
    for workers in processes:
        share = threads_per_worker(workers)
        for threads in [None] if share >= numba.config.NUMBA_NUM_THREADS else [None, share]:
            rates = run_at_barrier(_shared_rate, [(config, num_envs, threads, min_time_s)] * workers, "bench estimators")
            failed = [r for r in rates if isinstance(r, str)]
            if failed:
                raise RuntimeError(f"bench estimators: a process failed: {failed[0]}")
            label = "numba's default (every core)" if threads is None else f"{threads} (the sweep's share)"
            line = f"| {workers} | {label} | {sum(rates):,.0f} | {', '.join(f'{r:,.0f}' for r in rates)} |"
            print(line, flush=True)
            lines.append(line)
    return "\n".join(lines) + "\n"


def evaluate_row(config: Any, path: str, episodes: int) -> dict[str, Any]:
    """One accuracy row: ``path`` (a baseline name) flown on ``config`` for ``episodes`` episodes."""
    from experiments.policies import resolve_policy

    policy = resolve_policy(path).make(config)
    start = time.perf_counter()
    result = evaluate_policy(policy, config, episodes=episodes, steps=200, batch_size=min(episodes, 1000), name=path)
    steady = metrics.window(result.errors, *STEADY_STEPS)
    return {
        "steady_iqm": metrics.iqm(steady),
        "steady_mean_step_iqm": float(np.mean(metrics.per_step_stats(steady)["iqm"])),
        "early_iqm": metrics.iqm(metrics.window(result.errors, *TRANSIENT_STEPS)),
        "lost": result.lost_fraction(LOST_THRESHOLD_M),
        "terminated": float(result.terminated.mean()),
        "terminated_by": {name: count / episodes for name, count in (result.termination_counts() or {}).items()},
        "wall_s": time.perf_counter() - start,
        "errors": result.errors,
    }


def accuracy_table(
    presets: Sequence[str | None], estimators: Sequence[str], paths: Sequence[str],
    populations: Sequence[tuple[int, int]] = ((1, 1),), episodes: int = 1000, range_noise_m: float = 1.0,
    overrides: dict[str, Any] | None = None, reference: tuple[str, str] | None = None,
    on_row: Callable[[str], Any] = functools.partial(print, flush=True),
) -> tuple[str, list[dict[str, Any]]]:  # fmt: skip
    """Markdown tables of tracking accuracy for every (preset, N x M, estimator, path), then every
    row against the ``reference`` (estimator, path) of its preset and population (default: the
    first estimator and path) under each metric (``comparison_line``), over steps 126-200 and
    over steps 3-75. Each accuracy row also goes
    to ``on_row`` as it is measured (default: printed)."""
    from rostrack_mpe import TrackingConfig

    reference = reference or (estimators[0], paths[0])
    cases = [
        (preset, n, m, estimator, TrackingConfig(
            target_preset=preset, num_trackers=n, num_targets=m, estimator=estimator,
            range_noise_m=range_noise_m, **(overrides or {}),
        ))  # fmt: skip
        for preset in presets for n, m in populations for estimator in estimators
    ]  # every config is validated before the first episode runs
    lines = [
        f"{episodes} paired episodes (seed {EVAL_SEED:,}), range noise sigma {range_noise_m:g} m; IQM errors in m; "
        f"lost: targets with error > {LOST_THRESHOLD_M:g} m after step 200.",
        "",
        "| preset | N x M | estimator | path | IQM 126-200 | mean of per-step IQMs 126-200 | IQM 3-75 | lost | terminated | "
        "terminated by far / near / collision |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    rows = []
    for preset, n, m, estimator, cfg in cases:
        for path in paths:
            row = {"preset": preset or "static", "population": f"{n} x {m}", "estimator": estimator, "path": path}
            row.update(evaluate_row(cfg, path, episodes))
            rows.append(row)
            line = (
                f"| {row['preset']} | {row['population']} | {estimator} | {path} | {row['steady_iqm']:.2f} | "
                f"{row['steady_mean_step_iqm']:.2f} | {row['early_iqm']:.2f} | {row['lost']:.1%} | {row['terminated']:.1%} | "
                f"{' / '.join(f'{v:.1%}' for v in row['terminated_by'].values()) or '-'} |"
            )
            on_row(line)
            lines.append(line)
    bases = {(r["preset"], r["population"]): r for r in rows if (r["estimator"], r["path"]) == tuple(reference)}
    for window in (STEADY_STEPS, TRANSIENT_STEPS):
        lines += [
            "",
            f"Steps {window[0]}-{window[1]} against `{reference[0]}` + `{reference[1]}` of the same preset and N x M: "
            "change of the pooled IQM and of the mean of per-step IQMs, probability that the row's error is lower "
            "per step (unpaired, as rliable), per episode (RMSE over the window, unpaired) and per episode paired.",
            "",
            "| preset | N x M | estimator | path | pooled IQM | mean step-IQM | PoI per step | PoI per episode | "
            "PoI paired | verdict |",
            "|---|---|---|---|---:|---:|---:|---:|---:|---|",
        ]
        for row in rows:
            base = bases.get((row["preset"], row["population"]))
            if base is not None and base is not row:
                lines.append(comparison_line(row, base, window))
    return "\n".join(lines) + "\n", rows


def comparison_line(row: dict[str, Any], base: dict[str, Any], window: tuple[int, int] = STEADY_STEPS) -> str:
    """One markdown row: ``row`` against ``base`` over the steps ``window`` (first, last; default
    126-200) under the five metrics of ``metrics.comparison_values``, and whether they all agree
    (``metrics.direction_verdict``: "lower" / "higher" / "no difference") or the verdict "depends on
    the metric"."""
    values = metrics.comparison_values(metrics.window(row["errors"], *window), metrics.window(base["errors"], *window))
    pooled, per_step, poi_step, poi_episode, poi_paired = (values[m] for m in metrics.COMPARISON_METRICS)
    return (
        f"| {row['preset']} | {row['population']} | {row['estimator']} | {row['path']} | {pooled:+.1%} | {per_step:+.1%} | "
        f"{poi_step:.2f} | {poi_episode:.2f} | {poi_paired:.2f} | {metrics.direction_verdict(values)} |"
    )


def particle_curve(
    particles: Sequence[int] = PARTICLE_COUNTS, preset: str = "medium", path: str = "predefined", episodes: int = 300,
    num_envs: int = 64, min_time_s: float = 1.0,
) -> str:  # fmt: skip
    """Markdown table: particles vs steady-state error vs env-steps/s of the particle filter."""
    from rostrack_mpe import TrackingConfig

    lines = [
        f"Particle filter, `target_preset={preset}`, path `{path}`, {episodes} paired episodes; speed at B = {num_envs} "
        "(command: `rostrack bench estimators`).",
        "",
        "| particles | IQM 126-200 (m) | lost | env-steps/s |",
        "|---:|---:|---:|---:|",
    ]
    for p in particles:
        cfg = TrackingConfig(target_preset=preset, estimator="pf", pf_particles=p)
        row = evaluate_row(cfg, path, episodes)
        rate = config_rate(cfg, num_envs, min_time_s=min_time_s)
        line = f"| {p} | {row['steady_iqm']:.2f} | {row['lost']:.1%} | {rate:,.0f} |"
        print(line, flush=True)
        lines.append(line)
    return "\n".join(lines) + "\n"
