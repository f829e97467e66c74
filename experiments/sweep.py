"""``rostrack sweep``: one training run per (seed, grid point), in parallel.

Each run is exactly ``rostrack train CONFIG --set ... --set algo.seed=S --set run.name=NAME``; the
runs go to ``<out_dir>/<name>-<grid>-s<seed>/`` and the sweep's table to
``<out_dir>/<name>-sweep/sweep.md`` (and ``sweep.json``). Every config is validated before anything
starts. Backends:

- ``ensemble`` (default): the seeds of one grid point train in one process as one seed ensemble
  (``algorithms.seeds``: each seed its own learner, env batch, replay buffer, logs and checkpoints,
  one batched update per round; ``training.train_seed_ensemble``), the grid points in a pool of
  spawned processes (with fewer grid points than workers, a point's seeds split over several
  ensembles: ``--seeds 1..8 --workers 2`` trains seeds 1, 3, 5, 7 and 2, 4, 6, 8). Each run folder is the one ``rostrack train`` writes, so ``evaluate``,
  ``ship`` and ``train --resume`` take it; ``sweep --resume`` resumes every run of the sweep.
  A config with ``multi_agent = "centralised"`` cannot be stacked and runs as ``process``.
- ``process``: one run per process, a ``concurrent.futures.ProcessPoolExecutor`` with the spawn
  start method (torch and fork do not mix);
- ``ray`` (``pip install 'rostrack[ray]'``), one task per run, for when one machine is not enough
  (``ray.init(address="auto")`` joins a running cluster if ``RAY_ADDRESS`` is set, else starts a
  local one).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from experiments.config import ConfigError, load_config, parse_override, train_command
from experiments.errors import UserError

BACKENDS = ("ensemble", "process", "ray")


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``["algo.lr_actor=1e-3,3e-4"]`` -> [("algo.lr_actor", ["1e-3", "3e-4"])] (values kept as TOML text)."""
    axes = []
    for item in items:
        if "=" not in item:
            raise UserError(f"--grid {item!r}: expected section.key=v1,v2 (e.g. algo.lr_actor=1e-3,3e-4)")
        key, values = item.split("=", 1)
        parse_override(f"{key}=0", source="--grid")  # checks the key's form and section
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not vals:
            raise UserError(f"--grid {item!r}: no values")
        axes.append((key.strip(), vals))
    return axes


def _slug(text: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_." else "_" for c in text)
    return keep.strip("._") or "x"


def _point_label(key: str, value: str) -> str:
    """A grid value's part of a run name: ``lr_actor0.001``; a preset by its name alone (``saca``)."""
    return _slug(value) if key.split(".")[-1] == "preset" else f"{key.split('.')[-1]}{_slug(value)}"


def plan(config: str, seeds: Sequence[int], grid: Sequence[str], overrides: Sequence[str]) -> list[dict[str, Any]]:
    """The runs of a sweep: name, seed, grid point and the full override list; all validated."""
    base = load_config(config, overrides)
    axes = parse_grid(grid)
    points = list(itertools.product(*[[(k, v) for v in vals] for k, vals in axes])) if axes else [()]
    runs = []
    for point in points:
        suffix = "-".join(_point_label(k, v) for k, v in point)
        for seed in seeds:
            name = f"{base.run.name}{'-' + suffix if suffix else ''}-s{seed}"
            sets = list(overrides) + [f"{k}={v}" for k, v in point] + [f"algo.seed={seed}", f"run.name={name}"]
            try:
                load_config(config, sets)
            except ConfigError as exc:
                raise UserError(f"sweep run {name}: {exc}") from None
            runs.append({"name": name, "seed": seed, "grid": dict(point), "sets": sets})
    names = [r["name"] for r in runs]
    if len(set(names)) != len(names):
        raise UserError("sweep runs would share a folder name; make --seeds unique")
    return runs


def train_job(config: str, sets: Sequence[str], out_dir: str | None, overwrite: bool, resume: bool = False) -> dict[str, Any]:
    """One run in a worker process; returns the final evaluation summary (no exceptions escape)."""
    start = time.perf_counter()
    try:
        from experiments import training

        cfg = load_config(config, sets)
        if out_dir:
            cfg = cfg.replace_sections(run={"out_dir": out_dir})
        result = training.train_run(cfg, resume=resume, overwrite=overwrite, progress=None, command=train_command(config, sets))
        return {
            "ok": True, "run_dir": result["run_dir"], "final": result.get("final_eval"), "wall_s": time.perf_counter() - start,
            "kernel_threads": _kernel_threads(),
        }  # fmt: skip
    except UserError as exc:
        return {"ok": False, "error": str(exc), "wall_s": time.perf_counter() - start}
    except Exception as exc:  # report a crashed run in the table instead of losing the others
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "wall_s": time.perf_counter() - start}


def ensemble_job(config: str, sets_per_seed: Sequence[Sequence[str]], out_dir: str | None, overwrite: bool, resume: bool = False) -> list[dict[str, Any]]:
    """The runs of one grid point (they differ in seed and name only) as one seed ensemble in a
    worker process; one result per run, as ``train_job`` returns it (no exceptions escape)."""
    start = time.perf_counter()
    try:
        from experiments import training

        cfgs = [load_config(config, sets) for sets in sets_per_seed]
        if out_dir:
            cfgs = [cfg.replace_sections(run={"out_dir": out_dir}) for cfg in cfgs]
        commands = [train_command(config, sets) for sets in sets_per_seed]
        results = training.train_seed_ensemble(cfgs, resume=resume, overwrite=overwrite, commands=commands)
    except UserError as exc:
        results = [{"ok": False, "error": str(exc)}] * len(sets_per_seed)
    except Exception as exc:  # report the crashed runs in the table instead of losing the other grid points
        results = [{"ok": False, "error": f"{type(exc).__name__}: {exc}"}] * len(sets_per_seed)
    wall_s = time.perf_counter() - start
    return [{**result, "wall_s": wall_s, "kernel_threads": _kernel_threads()} for result in results]


def threads_per_worker(workers: int) -> int:
    """The kernels' threads for each of ``workers`` processes that share this machine: its cores
    divided among them, at least one. Left at numba's default (every core), each process's OpenMP
    threads spin between parallel regions and starve the others: three processes stepping a 3 x 3
    particle-filter env ran 2.9x faster in total at one thread each than at two
    (docs/performance.md, "Processes that share the cores")."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, cores // workers)


def limit_kernel_threads(threads: int) -> None:
    """Run this process's parallel kernels on at most ``threads`` threads (a worker's initializer)."""
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _kernel_threads() -> int:
    import numba

    return numba.get_num_threads()


def run_in_processes(
    jobs: Sequence[tuple[str, str, Sequence[str]]], out_dir: str | None, overwrite: bool, workers: int,
    progress: Callable[[str], None] | None, resume: bool = False,
) -> list[dict[str, Any]]:
    """``train_job`` for each ``(name, config, sets)`` in a pool of spawned processes; the results
    in job order (used by ``sweep`` and by ``rostrack reproduce --retrain``)."""
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    ctx = multiprocessing.get_context("spawn")
    share = (threads_per_worker(workers),)
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=limit_kernel_threads, initargs=share) as pool:
        futures = {pool.submit(train_job, config, sets, out_dir, overwrite, resume): i for i, (_, config, sets) in enumerate(jobs)}
        for future in as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            if progress:
                status = "done" if results[i]["ok"] else "FAILED: " + results[i]["error"]
                progress(f"[{sum(r is not None for r in results)}/{len(jobs)}] {jobs[i][0]}: {status} ({results[i]['wall_s']:.0f} s)")
    return results  # type: ignore[return-value]


def ensembles(runs: Sequence[dict[str, Any]], workers: int) -> list[list[int]]:
    """The indices into ``runs`` that train together: one ensemble per grid point, or with fewer
    grid points than ``workers`` each point's seeds dealt out to ``workers // points`` ensembles,
    so that every worker trains."""
    points: dict[str, list[int]] = {}
    for i, run in enumerate(runs):
        points.setdefault(repr(sorted(run["grid"].items())), []).append(i)
    share = max(1, workers // len(points))
    return [members[j :: min(share, len(members))] for members in points.values() for j in range(min(share, len(members)))]


def run_ensembles(
    runs: Sequence[dict[str, Any]], config: str, out_dir: str | None, overwrite: bool, workers: int,
    progress: Callable[[str], None] | None, resume: bool = False,
) -> list[dict[str, Any]]:
    """``ensemble_job`` per ensemble of ``ensembles(runs, workers)`` in a pool of spawned
    processes; one result per run, in the order of ``runs``."""
    jobs = ensembles(runs, workers)
    results: list[dict[str, Any] | None] = [None] * len(runs)
    ctx = multiprocessing.get_context("spawn")
    processes = min(workers, len(jobs))
    share = (threads_per_worker(processes),)
    with ProcessPoolExecutor(max_workers=processes, mp_context=ctx, initializer=limit_kernel_threads, initargs=share) as pool:
        futures = {
            pool.submit(ensemble_job, config, [runs[i]["sets"] for i in members], out_dir, overwrite, resume): members
            for members in jobs
        }  # fmt: skip
        for future in as_completed(futures):
            members = futures[future]
            for i, result in zip(members, future.result()):
                results[i] = result
                if progress:
                    status = "done" if result["ok"] else "FAILED: " + result["error"]
                    progress(f"[{sum(r is not None for r in results)}/{len(runs)}] {runs[i]['name']}: {status} ({result['wall_s']:.0f} s, with its {len(members)} seeds)")
    return results  # type: ignore[return-value]


def _ray_train_job(*args) -> dict[str, Any]:
    """``train_job`` as a Ray task, on the one core the task asks for."""
    limit_kernel_threads(1)
    return train_job(*args)


def _run_ray(runs, config, out_dir, overwrite, progress, resume: bool = False) -> list[dict[str, Any]]:
    try:
        import ray
    except ImportError:
        raise UserError("--backend ray needs Ray: pip install 'rostrack[ray]' (or use the default --backend process)") from None
    if not ray.is_initialized():
        ray.init(address=os.environ.get("RAY_ADDRESS") or None, ignore_reinit_error=True)
    remote = ray.remote(num_cpus=1)(_ray_train_job)
    refs = [remote.remote(config, r["sets"], out_dir, overwrite, resume) for r in runs]
    results = ray.get(refs)
    if progress:
        for r, res in zip(runs, results):
            progress(f"{r['name']}: {'done' if res['ok'] else 'FAILED: ' + res['error']}")
    return results


def run_sweep(
    config: str,
    seeds: Sequence[int],
    grid: Sequence[str] = (),
    overrides: Sequence[str] = (),
    workers: int | None = None,
    backend: str = "ensemble",
    out_dir: str | None = None,
    overwrite: bool = False,
    dry_run: bool = False,
    progress: Callable[[str], None] | None = print,
    resume: bool = False,
) -> dict[str, Any]:
    """Plan, train and tabulate a sweep (see the module docstring for the backends); ``resume``
    continues every run from its newest checkpoint (the runs that finished are trained no further)."""
    if backend not in BACKENDS:
        raise UserError(f"--backend {backend!r} is unknown; allowed: {', '.join(BACKENDS)}")
    if resume and overwrite:
        raise UserError("--resume and --overwrite exclude each other; allowed: one of them")
    runs = plan(config, seeds, grid, overrides)
    base = load_config(config, overrides)
    if backend == "ensemble" and base.algo.get("multi_agent", "shared") != "shared":
        backend = "process"  # per-tracker actors cannot be stacked on the seed axis
        if progress:
            progress("multi_agent is not 'shared': training one run per process (--backend process)")
    root = Path(out_dir or base.run.out_dir)
    if dry_run:
        lines = [f"{len(runs)} runs:"] + [f"  {r['name']}: {train_command(config, r['sets'])}" for r in runs]
        return {"runs": runs, "report": "\n".join(lines)}
    if not overwrite and not resume:
        existing = [r["name"] for r in runs if (root / r["name"]).exists()]
        if existing:
            raise UserError(f"run folders already exist under {root}: {', '.join(existing[:5])}{' ...' if len(existing) > 5 else ''}; pass --overwrite")
    from experiments.paths import prepare_output_dir

    sweep_dir = prepare_output_dir(root / f"{base.run.name}-sweep", overwrite=True, what="sweep folder")
    workers = workers or max(1, min(len(runs), os.cpu_count() or 1))
    start = time.perf_counter()
    if backend == "ray":
        results = _run_ray(runs, config, out_dir, overwrite, progress, resume)
    elif backend == "ensemble":
        results = run_ensembles(runs, config, out_dir, overwrite, workers, progress, resume)
    else:
        results = run_in_processes([(r["name"], config, r["sets"]) for r in runs], out_dir, overwrite, workers, progress, resume)
    report = sweep_report(config, runs, results, time.perf_counter() - start, backend, workers)
    (sweep_dir / "sweep.md").write_text(report, encoding="utf-8")
    from experiments.reporting import write_json

    write_json(sweep_dir / "sweep.json", {"config": str(config), "runs": [{**r, **res} for r, res in zip(runs, results)]})
    failed = [r["name"] for r, res in zip(runs, results) if not res["ok"]]
    if failed:
        if progress:
            progress(report)
        raise UserError(f"{len(failed)} of {len(runs)} sweep runs failed: {', '.join(failed)} (see {sweep_dir / 'sweep.md'})")
    return {"runs": runs, "results": results, "report": report, "sweep_dir": str(sweep_dir)}


def _window_value(final: dict[str, Any] | None, window: str, key: str = "iqm_m") -> float:
    try:
        entry = final["windows"][window]
        value = entry[key]
        return float(value["value"] if isinstance(value, dict) else value)
    except (KeyError, TypeError):
        return float("nan")


def sweep_report(config, runs, results, wall_s, backend, workers) -> str:
    windows = None
    for res in results:
        if res.get("ok") and res.get("final"):
            windows = list(res["final"]["windows"])
            break
    windows = windows or []
    threads = sorted({res["kernel_threads"] for res in results if "kernel_threads" in res})
    per_worker = f" ({'/'.join(map(str, threads))} kernel threads each)" if threads else ""
    lines = [f"# Sweep of `{config}`", "", f"{len(runs)} runs, backend {backend}, {workers} workers{per_worker}, {wall_s:.0f} s wall.", ""]
    head = "| run | seed | grid | status | " + " | ".join(f"IQM {w} (m)" for w in windows) + " | train wall (s) |"
    lines += [head, "|---|---:|---|---|" + "---:|" * len(windows) + "---:|"]
    groups: dict[str, list[list[float]]] = {}
    for r, res in zip(runs, results):
        grid = ", ".join(f"{k}={v}" for k, v in r["grid"].items()) or "-"
        vals = [_window_value(res.get("final"), w) for w in windows]
        status = "ok" if res["ok"] else "failed: " + res["error"][:80]
        lines.append(f"| {r['name']} | {r['seed']} | {grid} | {status} | " + " | ".join(f"{v:.3f}" for v in vals) + f" | {res['wall_s']:.0f} |")
        if res["ok"]:
            groups.setdefault(grid, []).append(vals)
    if windows and groups:
        lines += ["", "Across seeds (mean +- SD of the per-run IQM):", "", "| grid | runs | " + " | ".join(windows) + " |", "|---|---:|" + "---:|" * len(windows)]
        for grid, vals in groups.items():
            arr = np.asarray(vals)
            cells = [f"{np.nanmean(arr[:, j]):.3f} +- {np.nanstd(arr[:, j]):.3f}" for j in range(len(windows))]
            lines.append(f"| {grid} | {len(vals)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
