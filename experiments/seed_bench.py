"""``rostrack bench seeds``: the wall time of S seeds trained as one ensemble against one seed alone.

Both are timed in this process, in turns, on the same config and the same number of episodes per
seed (so the same update schedule; the table shows the gradient steps per seed):
first seed 0 alone (``learner.learn``), then seeds 0..S-1 as an ``algorithms.seeds.SeedEnsemble``.
No logs or checkpoints are written; the env kernels are compiled before either is timed. The issue's goal: S = 8 in at most 2.5x the one seed's time.
"""

from __future__ import annotations

import time
from typing import Any

from experiments.config import RunConfig


def run(cfg: RunConfig, num_seeds: int, episodes: int, repeats: int = 2) -> tuple[str, dict[str, Any]]:
    """The markdown table and its numbers for ``num_seeds`` seeds of ``cfg``, ``episodes`` each;
    the two are timed in turns, ``repeats`` times each, and the fastest of each counts (robust to
    other load on the machine)."""
    from algorithms.seeds import SeedEnsemble, retain_freed_memory

    from experiments import learners

    for name, value, low in (("num_seeds", num_seeds, 2), ("episodes", episodes, 1), ("repeats", repeats, 1)):
        if value < low:
            raise ValueError(f"{name}={value!r} is invalid; allowed: an integer >= {low}")

    def learner(seed: int):
        return learners.build_learner(cfg.replace_sections(algo={"seed": seed}))

    def timed(members: list) -> float:
        start = time.perf_counter()
        if len(members) == 1:
            members[0].learn(episodes)
        else:
            failed = [f"seed {i}: {exc}" for i, exc in enumerate(SeedEnsemble(members).learn(episodes)) if exc is not None]
            if failed:
                raise RuntimeError(f"bench seeds: {'; '.join(failed)}")
        return time.perf_counter() - start

    retain_freed_memory()  # as the ensemble does, so both runs allocate alike
    warmup = learner(0)
    warmup.learn(warmup.config.num_envs)  # compiles the env's kernels, untimed
    one, many = [], []
    for _ in range(repeats):
        alone = [learner(0)]
        one.append(timed(alone))
        members = [learner(seed) for seed in range(num_seeds)]
        many.append(timed(members))
    one_s, many_s = min(one), min(many)
    steps = [m.num_gradient_steps for m in members]
    numbers = {
        "config": cfg.source, "episodes": episodes, "seeds": num_seeds, "one_seed_s": one, "ensemble_s": many,
        "ratio": many_s / one_s, "gradient_steps_one": alone[0].num_gradient_steps, "gradient_steps_per_seed": steps,
    }  # fmt: skip
    runs = lambda times: ", ".join(f"{t:.1f}" for t in times)
    table = "\n".join([
        "| run | wall time (s), fastest | every run (s) | gradient steps per seed | ratio to one seed |",
        "|---|---:|---|---:|---:|",
        f"| seed 0 alone | {one_s:.1f} | {runs(one)} | {alone[0].num_gradient_steps} | 1.00 |",
        f"| seeds 0-{num_seeds - 1}, one ensemble | {many_s:.1f} | {runs(many)} | {min(steps)}-{max(steps)} | {many_s / one_s:.2f} |",
    ])  # fmt: skip
    return table, numbers
