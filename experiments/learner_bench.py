"""Benchmark the learners: gradient updates per second against Stable-Baselines3, and whole-loop SPS.

    python -m experiments.learner_bench                      # the table in docs/performance.md
    python -m experiments.learner_bench --threads 2 --batches 256

1. Updates/s: DDPG, TD3, SAC(c), SAC(a) (ours) and SB3's SAC (automatic entropy) and TD3 with the
   paper's [64, 32] networks for actor and critics, on the same observation/action sizes and batch
   sizes, from a replay buffer of random transitions. The learners are timed in turns, ``--repeats``
   times each, and the median rate is reported (robust to other load on the machine). TD3 counts
   gradient steps (the actor trains every 2nd), as SB3 does.
2. Whole loop: env steps per second of ``learn()`` with the paper's loop (8 envs, 20 updates every
   30 episodes, batch 32), in the random-action phase and in the policy phase, next to the env alone.

Stable-Baselines3 is an optional benchmark dependency (``pip install -e ".[bench]"``); without it the
SB3 rows are skipped.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch

from algorithms import DDPG, SAC, TD3, DDPGConfig, EnvSpec, SACConfig, TD3Config

BUFFER_ROWS = 20_000


def _fill(buffer, obs_dim: int, action_dim: int, rows: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(rows, obs_dim)).astype(np.float32)
    buffer.add(
        obs,
        rng.uniform(-1, 1, (rows, action_dim)).astype(np.float32),
        rng.normal(size=rows).astype(np.float32),
        obs + 0.01,
        rng.random(rows) < 0.01,
        rng.random(rows) < 0.005,
    )


def ours(cls, config_factory, obs_dim: int, action_dim: int, batch: int):
    """A ``train(n)`` closure for one of our learners."""
    config = config_factory(buffer_size=BUFFER_ROWS, batch_size=batch, torch_threads=None)
    learner = cls(config, spec=EnvSpec(obs_dim, action_dim, 1))
    _fill(learner.replay_buffer, obs_dim, action_dim, BUFFER_ROWS)

    def train(steps: int) -> None:
        learner.train(steps, batch)

    return train


def sb3(name: str, obs_dim: int, action_dim: int, batch: int):
    """A ``train(n)`` closure for SB3's SAC or TD3 with the same network sizes."""
    import gymnasium as gym
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3.common.logger import configure

    class Spaces(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)

    cls = {"sac": SB3SAC, "td3": SB3TD3}[name]
    model = cls(
        "MlpPolicy", Spaces(), policy_kwargs={"net_arch": [64, 32]}, batch_size=batch, buffer_size=BUFFER_ROWS,
        learning_starts=0, learning_rate=1e-3, gamma=0.99, tau=0.01, device="cpu", verbose=0,
    )
    model.set_logger(configure(None, []))  # train() records its losses there
    rng = np.random.default_rng(0)
    buf = model.replay_buffer
    buf.observations[:] = rng.normal(size=buf.observations.shape)
    buf.next_observations[:] = buf.observations + 0.01
    buf.actions[:] = rng.uniform(-1, 1, buf.actions.shape)
    buf.rewards[:] = rng.normal(size=buf.rewards.shape)
    buf.dones[:] = rng.random(buf.dones.shape) < 0.01
    buf.full = True

    def train(steps: int) -> None:
        model.train(gradient_steps=steps, batch_size=batch)

    return train


def bench_updates(args) -> list[dict]:
    learners = {
        "DDPG (ours)": lambda b: ours(DDPG, DDPGConfig, args.obs_dim, 1, b),
        "TD3 (ours)": lambda b: ours(TD3, TD3Config, args.obs_dim, 1, b),
        "SAC(c) (ours)": lambda b: ours(SAC, SACConfig.paper_constant, args.obs_dim, 1, b),
        "SAC(a) (ours)": lambda b: ours(SAC, SACConfig.paper_auto, args.obs_dim, 1, b),
    }
    if not args.skip_sb3:
        try:
            import stable_baselines3  # noqa: F401

            learners["SAC (SB3, auto alpha)"] = lambda b: sb3("sac", args.obs_dim, 1, b)
            learners["TD3 (SB3)"] = lambda b: sb3("td3", args.obs_dim, 1, b)
        except ImportError:
            print("stable-baselines3 not installed: SB3 rows skipped", file=sys.stderr)
    results = []
    for batch in args.batches:
        steps = max(20, int(args.seconds_per_run * 2000 * 32 / (32 + batch)))
        built = {name: make(batch) for name, make in learners.items()}
        wall: dict[str, list[float]] = {name: [] for name in built}
        cpu: dict[str, list[float]] = {name: [] for name in built}
        for train in built.values():
            train(20)  # warm-up
        for _ in range(args.repeats):
            for name, train in built.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                train(steps)
                wall[name].append(steps / (time.perf_counter() - start))
                cpu[name].append(steps / (time.process_time() - start_cpu))
        for name in built:
            row = {"learner": name, "batch": batch, "updates_per_s": statistics.median(wall[name]),
                   "updates_per_cpu_s": statistics.median(cpu[name])}
            results.append(row)
            print(f"batch {batch:5d}  {name:24s} {row['updates_per_s']:8.0f} updates/s  "
                  f"{row['updates_per_cpu_s']:8.0f} per CPU-second", file=sys.stderr)
    return results


def _env_factory(args):
    if args.env == "tracking":
        from rostrack_mpe import tracking_v0

        return lambda: tracking_v0.vector_env(num_envs=8)
    from algorithms import GymVectorEnv

    return lambda: GymVectorEnv(args.env, 8)


def bench_loop(args) -> list[dict]:
    make_env = _env_factory(args)
    env = make_env()
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps = 20_000
    shape = (env.num_envs, env.num_agents, env.single_action_space.shape[0])
    start = time.perf_counter()
    for _ in range(steps // env.num_envs):
        env.step(rng.uniform(-1, 1, shape).astype(np.float32))
    results = [{"loop": "env alone, random actions", "sps": steps / (time.perf_counter() - start)}]
    for name, cls, factory in (("DDPG", DDPG, DDPGConfig), ("TD3", TD3, TD3Config), ("SAC(a)", SAC, SACConfig.paper_auto)):
        for phase, random_episodes in (("random-action phase", 10**9), ("policy phase", 0)):
            config = factory(random_episodes=random_episodes, log_every_episodes=10**9, torch_threads=None)
            learner = cls(config, make_env())
            learner.learn(64)  # warm-up: fills a batch, first updates
            start, env_steps, updates = time.perf_counter(), learner.num_env_steps, learner.num_gradient_steps
            episodes = learner.num_episodes
            learner.learn(64 + args.loop_episodes)
            elapsed = time.perf_counter() - start
            results.append({
                "loop": f"{name} learn(), {phase}",
                "sps": (learner.num_env_steps - env_steps) / elapsed,
                "updates": learner.num_gradient_steps - updates,
                "episode_length": (learner.num_env_steps - env_steps) / (learner.num_episodes - episodes),
            })
            print(f"{results[-1]['loop']:40s} {results[-1]['sps']:9.0f} env steps/s", file=sys.stderr)
    return results


def _int_in(low: int, high: int | None = None):
    """An argparse type: an integer in [low, high] (no upper bound if None)."""
    allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is invalid; allowed: {allowed}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{value} is invalid; allowed: {allowed}")
        return value

    return parse


def _positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is invalid; allowed: a finite number > 0")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=_int_in(1, BUFFER_ROWS), nargs="+", default=[32, 256, 2048])
    parser.add_argument("--threads", type=_int_in(1), default=1, help="torch.set_num_threads for all learners")
    parser.add_argument("--repeats", type=_int_in(1), default=5)
    parser.add_argument("--seconds-per-run", type=_positive_float, default=0.5, help="rough length of one timed run")
    parser.add_argument("--obs-dim", type=_int_in(1), default=7, help="7: the paper's observation for 1 tracker, 1 target")
    parser.add_argument("--skip-sb3", action="store_true")
    parser.add_argument("--skip-loop", action="store_true")
    parser.add_argument("--env", default="tracking", help="'tracking' or a Gymnasium id for the whole-loop run")
    parser.add_argument("--loop-episodes", type=_int_in(1), default=2400)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    load_before = os.getloadavg()
    updates = bench_updates(args)
    loop = [] if args.skip_loop else bench_loop(args)
    print(f"\nMachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch thread(s); load average before/after {load_before[0]:.2f}/{os.getloadavg()[0]:.2f}")
    print(f"Command: python {' '.join(sys.argv)}\n")
    names = list(dict.fromkeys(r["learner"] for r in updates))
    cell = {(r["learner"], r["batch"]): r for r in updates}
    print("Gradient updates per second, wall clock (per CPU-second in brackets):\n")
    print("| learner | " + " | ".join(f"batch {b}" for b in args.batches) + " |")
    print("|---|" + "---:|" * len(args.batches))
    for name in names:
        cells = [f"{cell[name, b]['updates_per_s']:.0f} ({cell[name, b]['updates_per_cpu_s']:.0f})" for b in args.batches]
        print(f"| {name} | " + " | ".join(cells) + " |")
    sb3_name = "SAC (SB3, auto alpha)"
    if sb3_name in names:
        for label in ("SAC(a) (ours)", "SAC(c) (ours)"):
            ratios = []
            for b in args.batches:
                ours_row, theirs = cell[label, b], cell[sb3_name, b]
                ratios.append(f"{ours_row['updates_per_s'] / theirs['updates_per_s']:.2f}x "
                              f"({ours_row['updates_per_cpu_s'] / theirs['updates_per_cpu_s']:.2f}x)")
            print(f"| {label} / SB3 SAC | " + " | ".join(ratios) + " |")
    if loop:
        print(f"\nWhole loop on {args.env} (8 envs, 20 updates every 30 episodes, batch 32), {args.loop_episodes} episodes:\n")
        print("| loop | env steps/s | gradient steps | mean episode length |")
        print("|---|---:|---:|---:|")
        for r in loop:
            length = f"{r['episode_length']:.0f}" if "episode_length" in r else ""
            print(f"| {r['loop']} | {r['sps']:.0f} | {r.get('updates', '')} | {length} |")


if __name__ == "__main__":
    main()
