"""Where a training run spends its wall time: env step, acting, replay sampling, gradient update,
logging, the rest. Runs a run config for a few hundred episodes under cProfile and sums, per part,
the cumulative time of the functions that own it.

    python scripts/profile_training.py --config fast --episodes 300
    python scripts/profile_training.py --config paper --episodes 2400
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from experiments.config import load_config
from experiments.learners import build_learner

# (file suffix, function name) of the calls that own each part. Sampling happens inside `train`,
# so the gradient-update row is `train` minus the sampling row; the other rows do not overlap.
# Acting is `_training_actions`: the random-phase draw, or the policy with exploration noise.
SAMPLING = "replay: sample batches (incl. transfer to the device)"
UPDATES = "gradient updates (incl. target updates, excl. sampling)"
PARTS = {
    "env step (vector env, incl. auto-reset)": [("rostrack_mpe/vector.py", "step")],
    "acting (random actions, or policy and exploration noise)": [("algorithms/base.py", "_training_actions")],
    "replay: store transitions": [("algorithms/buffer.py", "add")],
    SAMPLING: [("algorithms/multiagent.py", "sample")],
    UPDATES: [("algorithms/base.py", "train")],
    "episode statistics, logging and progress bar": [
        ("algorithms/logger.py", "step"),
        ("algorithms/base.py", "_log_row"),
        ("algorithms/logger.py", "log"),
        ("algorithms/logger.py", "progress"),
    ],
}


def _episodes(text: str) -> int:
    """An argparse type: an integer >= 4 (the warm-up runs a quarter of it, at most 64, episodes)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 4:
        raise argparse.ArgumentTypeError(f"{text!r} is invalid; allowed: an integer >= 4")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="fast")
    parser.add_argument("--episodes", type=_episodes, default=300)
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
    def cumulative(owners: list[tuple[str, str]]) -> float:
        return sum(v[3] for (file, _, func), v in stats.items() if any(func == n and file.endswith(s) for s, n in owners))

    accounted = 0.0
    sampling = cumulative(PARTS[SAMPLING])
    for label, owners in PARTS.items():
        seconds = cumulative(owners)
        if label == UPDATES:
            seconds -= sampling
        accounted += seconds
        print(f"| {label} | {seconds:.1f} | {100 * seconds / wall:.0f}% |")
    print(f"| the rest (loop bookkeeping, checkpoints) | {wall - accounted:.1f} | {100 * (wall - accounted) / wall:.0f}% |")


if __name__ == "__main__":
    main()
