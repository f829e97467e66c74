"""Throughput tables: the environment (``rostrack bench``) and, if present, the learners.

Environment: PettingZoo ``parallel_env`` steps per second (one env, dict actions, reset when an
episode ends) and the vector env's env-steps per second (``B`` envs stepped per call, so one call
counts ``B`` env-steps) for B in {1, 64, 1024, 4096}, with 1 tracker / 1 target and 3 / 3, with
auto-reset on and off. Actions are uniform random in [-1, 1], drawn before the timed loop. Each
cell is warmed up (numba compilation, first resets) and then timed for at least ``min_time_s``.

Learners: gradient updates per second of ours (and SB3's, with the ``bench`` extra) from
``experiments.learner_bench``.
"""

from __future__ import annotations

import multiprocessing
import os
import platform
import queue
import time
from typing import Any, Callable, Sequence

import numpy as np

BATCH_SIZES = (1, 64, 1024, 4096)
POPULATIONS = ((1, 1), (3, 3))


def _timed(step_once, min_time_s: float, min_iters: int = 3) -> tuple[int, float]:
    iters = 0
    start = time.perf_counter()
    while True:
        step_once()
        iters += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_time_s and iters >= min_iters:
            return iters, elapsed


def parallel_env_rate(min_time_s: float = 1.0, num_trackers: int = 1, num_targets: int = 1) -> float:
    from rostrack_mpe import tracking_v0

    env = tracking_v0.parallel_env(num_trackers=num_trackers, num_targets=num_targets)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(4096, num_trackers, 1)).astype(np.float32)
    counter = [0]

    def once() -> None:
        if not env.agents:
            env.reset()
        a = acts[counter[0] % len(acts)]
        env.step({agent: a[i] for i, agent in enumerate(env.agents)})
        counter[0] += 1

    for _ in range(300):
        once()
    iters, elapsed = _timed(once, min_time_s)
    env.close()
    return iters / elapsed


def mpe2_simple_spread_rate(min_time_s: float = 1.0) -> float | None:
    """MPE2's ``simple_spread_v3`` parallel env (3 agents, continuous actions), measured in the same
    run as a reference point; None when mpe2 (the ``bench`` extra) is not installed."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        return None
    env = simple_spread_v3.parallel_env(continuous_actions=True)
    env.reset(seed=0)
    actions = {agent: env.action_space(agent).sample() for agent in env.possible_agents}

    def once() -> None:
        if not env.agents:
            env.reset()
        env.step({agent: actions[agent] for agent in env.agents})

    for _ in range(100):
        once()
    iters, elapsed = _timed(once, min_time_s)
    env.close()
    return iters / elapsed


def vector_env_rate(num_envs: int, num_trackers: int, num_targets: int, autoreset: bool, min_time_s: float = 1.0) -> float:
    from rostrack_mpe import TrackingConfig

    return config_rate(TrackingConfig(num_trackers=num_trackers, num_targets=num_targets), num_envs, autoreset, min_time_s)


def run_at_barrier(target: Callable[..., None], args: Sequence[tuple], what: str) -> list[Any]:
    """One spawned process per entry of ``args``, each running ``target(*entry, barrier, results)``:
    it sets up, waits at ``barrier`` (so all start timing together) and puts one outcome on
    ``results``. Returns the outcomes in arrival order; a process that dies before it reports stops
    them all with a RuntimeError naming ``what``."""
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(len(args)), ctx.Queue()
    procs = [ctx.Process(target=target, args=(*entry, barrier, results)) for entry in args]
    for proc in procs:
        proc.start()
    outcomes: list[Any] = []
    while len(outcomes) < len(procs):
        try:
            outcomes.append(results.get(timeout=1.0))
        except queue.Empty:
            dead = [proc.exitcode for proc in procs if proc.exitcode not in (None, 0)]
            if dead:  # died before it could report (killed, or an error outside the target's try)
                for proc in procs:
                    proc.kill()
                raise RuntimeError(f"{what}: a worker process exited with code {dead[0]}") from None
    for proc in procs:
        proc.join()
    return outcomes


def config_rate(config: Any, num_envs: int, autoreset: bool = True, min_time_s: float = 1.0) -> float:
    """Env-steps/s of ``vector_env(num_envs, config)`` on fixed random actions, after a warm-up."""
    from rostrack_mpe import tracking_v0

    venv = tracking_v0.vector_env(num_envs=num_envs, config=config, autoreset=autoreset)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, size=(8, num_envs, config.num_trackers, 1)).astype(np.float32)
    counter = [0]

    def once() -> None:
        venv.step(acts[counter[0] % 8])
        counter[0] += 1

    for _ in range(5 if num_envs >= 1024 else 50):
        once()
    iters, elapsed = _timed(once, min_time_s)
    return num_envs * iters / elapsed


def env_table(min_time_s: float = 1.0, batch_sizes: Sequence[int] = BATCH_SIZES, populations=POPULATIONS) -> tuple[str, list[dict[str, Any]]]:
    rows: list[dict[str, Any]] = []
    rate = parallel_env_rate(min_time_s)
    rows.append({"face": "parallel_env", "N/M": "1/1", "B": 1, "autoreset": "on done", "env_steps_per_s": rate})
    reference = mpe2_simple_spread_rate(min_time_s)
    if reference is not None:
        rows.append({"face": "MPE2 simple_spread_v3 (reference)", "N/M": "3 agents", "B": 1, "autoreset": "on done", "env_steps_per_s": reference})
    for n, m in populations:
        for b in batch_sizes:
            for auto in (True, False):
                r = vector_env_rate(b, n, m, auto, min_time_s)
                rows.append({"face": "vector_env", "N/M": f"{n}/{m}", "B": b, "autoreset": "on" if auto else "off", "env_steps_per_s": r})
    lines = [
        "| face | trackers/targets | B | auto-reset | env-steps/s |",
        "|---|---|---:|---|---:|",
    ]
    for row in rows:
        lines.append(f"| {row['face']} | {row['N/M']} | {row['B']} | {row['autoreset']} | {row['env_steps_per_s']:,.0f} |")
    if reference is None:
        lines += ["", "(MPE2 simple_spread_v3 reference row skipped: mpe2 is not installed; `pip install -e \".[bench]\"`)"]
    return "\n".join(lines) + "\n", rows


def learner_table(quick: bool = False) -> tuple[str, Any]:
    """The learners' update-throughput table (``experiments.learner_bench.bench_updates``)."""
    import argparse

    import torch

    from experiments import learner_bench

    batches = [32] if quick else [32, 256, 2048]
    args = argparse.Namespace(
        batches=batches, threads=1, repeats=1 if quick else 5, seconds_per_run=0.05 if quick else 0.5,
        obs_dim=7, skip_sb3=quick, skip_loop=True, env="tracking", loop_episodes=2400,
    )
    torch.set_num_threads(1)
    rows = learner_bench.bench_updates(args)
    names = list(dict.fromkeys(r["learner"] for r in rows))
    cell = {(r["learner"], r["batch"]): r for r in rows}
    lines = [
        f"Gradient updates per second, 1 torch thread (full table: `python -m experiments.learner_bench`"
        f"{', here --quick' if quick else ''}):",
        "",
        "| learner | " + " | ".join(f"batch {b}" for b in batches) + " |",
        "|---|" + "---:|" * len(batches),
    ]
    for name in names:
        lines.append(f"| {name} | " + " | ".join(f"{cell[name, b]['updates_per_s']:,.0f}" for b in batches) + " |")
    return "\n".join(lines) + "\n", rows


def machine_line() -> str:
    try:
        import numba

        numba_v = numba.__version__
    except ImportError:
        numba_v = "absent"
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"numpy {np.__version__}, numba {numba_v}"
    )


def run_bench(quick: bool = False, learners: bool = True) -> str:
    min_time = 0.05 if quick else 1.0
    sizes = (1, 64) if quick else BATCH_SIZES
    text = ["## Environment throughput", "", f"Machine: {machine_line()}. Command: `rostrack bench{' --quick' if quick else ''}`.", ""]
    table, _ = env_table(min_time, sizes)
    text.append(table)
    if learners:
        text += ["## Learner throughput", "", learner_table(quick)[0]]
    return "\n".join(text)
