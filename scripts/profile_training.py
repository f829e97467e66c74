"""Where a training run spends its wall time: env step, acting, replay sampling, gradient update,
logging, the rest. Runs a run config for a few hundred episodes under cProfile and groups the
cumulative time of the functions that own each part.

    python scripts/profile_training.py --config fast --episodes 300
    python scripts/profile_training.py --config paper --episodes 2400
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from experiments.config import load_config
from experiments.training import build_learner

# (file suffix, function name) of the call that owns each part. Sampling happens inside `train`,
# so the gradient-update row is `train` minus `sample`; the other rows do not overlap.
PARTS = {
    "env step (vector env, incl. auto-reset)": ("rostrack_mpe/vector.py", "step"),
    "acting (policy or random actions)": ("algorithms/base.py", "_act"),
    "replay: store transitions": ("algorithms/buffer.py", "add"),
    "replay: sample batches": ("algorithms/buffer.py", "sample"),
    "gradient updates (incl. target updates)": ("algorithms/base.py", "train"),
    "episode statistics and logging": ("algorithms/logger.py", "step"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="fast")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args()
    cfg = load_config(args.config, overrides=args.set)
    learner = build_learner(cfg)
    learner.learn(min(args.episodes // 4, 64))  # warm up: numba compilation, first updates
    start_episodes = learner.num_episodes
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    learner.learn(start_episodes + args.episodes)
    profile.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profile).stats
    print(f"config {args.config}: {learner.num_episodes - start_episodes} episodes in {wall:.1f} s (under cProfile)\n")
    print("| part | seconds | share |\n|---|---:|---:|")
    def cumulative(suffix: str, name: str) -> float:
        return sum(v[3] for (file, _, func), v in stats.items() if file.endswith(suffix) and func == name)

    accounted = 0.0
    sampling = cumulative(*PARTS["replay: sample batches"])
    for label, (suffix, name) in PARTS.items():
        seconds = cumulative(suffix, name)
        if name == "train":
            seconds -= sampling
            label = "gradient updates (incl. target updates, excl. sampling)"
        accounted += seconds
        print(f"| {label} | {seconds:.1f} | {100 * seconds / wall:.0f}% |")
    print(f"| the rest (loop bookkeeping, checkpoints) | {wall - accounted:.1f} | {100 * (wall - accounted) / wall:.0f}% |")


if __name__ == "__main__":
    main()
