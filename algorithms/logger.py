"""Training statistics: episode windows, TensorBoard scalars, a JSONL copy and a progress bar.

Every logged row goes to TensorBoard (``torch.utils.tensorboard.SummaryWriter``, x axis = finished
env-episodes, as the paper's figures count them) and, identically, as one JSON object per line to
``<log_dir>/metrics.jsonl``. A row is written each time the count of finished episodes passes a
multiple of ``log_every_episodes`` (none when ``learn()`` returns, which writes only a checkpoint).
The scalar names are fixed:

==================================  =====================================================================
name                                meaning
==================================  =====================================================================
``rollout/episode_reward_mean``     mean return (sum of rewards; shared reward, so any tracker's) of the
                                    last ``reward_window`` finished episodes (paper: 100,000)
``rollout/episode_reward_std``      SD of the same returns
``rollout/episode_length_mean``     mean length in steps of the same episodes
``rollout/estimate_error_m_mean``   mean over the last ``error_window`` episodes (paper: 10,000) of the
                                    episode's target estimate error in metres: ``infos["error_m"]``
                                    averaged over targets and over the episode's last
                                    ``error_tail_steps`` steps (public code: 100); only with envs that
                                    report ``error_m``
``rollout/estimate_error_m_std``    SD of the same per-episode errors
``rollout/exploration_noise``       current noise scale (DDPG, TD3)
``train/critic_loss``               mean over the gradient steps since the previous row of the critic
                                    loss: MSE to the TD target, summed over twin heads and trackers
``train/actor_loss``                mean actor loss over the actor updates since the previous row
``train/alpha``                     entropy coefficient (SAC; mean over trackers' alphas)
``train/alpha_loss``                mean temperature loss since the previous row (SAC(a))
``train/batch_size``                batch size now (the schedule's value)
``train/gradient_steps``            gradient steps so far
``time/episodes``                   finished env-episodes so far
``time/env_steps``                  env steps so far (one per env row per vector step)
``time/sps``                        env steps per second since the previous row, whole loop
                                    (acting, env, replay, updates, logging)
``time/gradient_steps_per_s``       gradient steps per second since the previous row, whole loop
``time/elapsed_s``                  wall seconds spent in ``learn`` so far, over all sessions of the run
                                    (a seed ensemble's members: the ensemble's; the x of curves against
                                    wall time)
==================================  =====================================================================
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

SCALARS = (
    "rollout/episode_reward_mean",
    "rollout/episode_reward_std",
    "rollout/episode_length_mean",
    "rollout/estimate_error_m_mean",
    "rollout/estimate_error_m_std",
    "rollout/exploration_noise",
    "train/critic_loss",
    "train/actor_loss",
    "train/alpha",
    "train/alpha_loss",
    "train/batch_size",
    "train/gradient_steps",
    "time/episodes",
    "time/env_steps",
    "time/sps",
    "time/gradient_steps_per_s",
    "time/elapsed_s",
)


class RollingWindow:
    """The last ``capacity`` values of a stream, for mean and SD."""

    def __init__(self, capacity: int):
        self.values = np.zeros(capacity, np.float64)
        self.count = 0
        self.pos = 0

    def extend(self, values: np.ndarray) -> None:
        for value in values:
            self.values[self.pos] = value
            self.pos = (self.pos + 1) % len(self.values)
        self.count = min(self.count + len(values), len(self.values))

    def __len__(self) -> int:
        return self.count

    def mean(self) -> float:
        return float(self.values[: self.count].mean()) if self.count else float("nan")

    def std(self) -> float:
        return float(self.values[: self.count].std()) if self.count else float("nan")

    def state_dict(self) -> dict:
        return {"values": self.values[: self.count].copy(), "pos": self.pos, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.count, self.pos = int(state["count"]), int(state["pos"])
        self.values[: self.count] = state["values"]


class EpisodeStats:
    """Per-row accumulators of the running episodes and windows over the finished ones."""

    def __init__(self, num_envs: int, reward_window: int, error_window: int, error_tail_steps: int):
        self.returns = np.zeros(num_envs, np.float64)
        self.lengths = np.zeros(num_envs, np.int64)
        self.error_tail = np.zeros((num_envs, error_tail_steps), np.float64)
        self.reward_window = RollingWindow(reward_window)
        self.length_window = RollingWindow(reward_window)
        self.error_window = RollingWindow(error_window)
        self._rows = np.arange(num_envs)

    def reset_rows(self) -> None:
        """Forget the running episodes (all env rows were reset)."""
        self.returns[:] = 0.0
        self.lengths[:] = 0

    def step(self, rewards: np.ndarray, done: np.ndarray, error_m: np.ndarray | None) -> int:
        """Account one vector step: ``rewards [B, N]``, ``done [B]``, ``error_m [B, M]`` or None.
        Returns the number of episodes that finished in this step. (Sums over trackers and targets
        per step, divided once per episode: ``np.mean`` costs more than the rest of this method.)"""
        np.add(self.returns, np.add.reduce(rewards, axis=1), out=self.returns)
        tail = self.error_tail.shape[1]
        if error_m is not None:
            self.error_tail[self._rows, self.lengths % tail] = np.add.reduce(error_m, axis=1)
        self.lengths += 1
        if not done.any():
            return 0
        rows = np.flatnonzero(done)
        self.reward_window.extend(self.returns[rows] / rewards.shape[1])
        self.length_window.extend(self.lengths[rows])
        if error_m is not None:
            for row in rows:
                self.error_window.extend([self.error_tail[row, : min(self.lengths[row], tail)].mean() / error_m.shape[1]])
        self.returns[rows] = 0.0
        self.lengths[rows] = 0
        return len(rows)

    def scalars(self) -> dict[str, float]:
        out = {
            "rollout/episode_reward_mean": self.reward_window.mean(),
            "rollout/episode_reward_std": self.reward_window.std(),
            "rollout/episode_length_mean": self.length_window.mean(),
        }
        if len(self.error_window):
            out["rollout/estimate_error_m_mean"] = self.error_window.mean()
            out["rollout/estimate_error_m_std"] = self.error_window.std()
        return out

    def state_dict(self) -> dict:
        return {
            "returns": self.returns.copy(),
            "lengths": self.lengths.copy(),
            "error_tail": self.error_tail.copy(),
            "reward_window": self.reward_window.state_dict(),
            "length_window": self.length_window.state_dict(),
            "error_window": self.error_window.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.returns[:] = state["returns"]
        self.lengths[:] = state["lengths"]
        self.error_tail[:] = state["error_tail"]
        self.reward_window.load_state_dict(state["reward_window"])
        self.length_window.load_state_dict(state["length_window"])
        self.error_window.load_state_dict(state["error_window"])


class Progress:
    """What a person watching ``learn`` sees: a tqdm bar on a terminal, otherwise (a log file, CI,
    nohup) one line every ``interval_s`` seconds on ``stream`` (default stderr). With ``budget_s``
    both count wall seconds of training against that budget (where the run will stop), else
    finished episodes against ``total_episodes``.
    """

    def __init__(
        self, total_episodes: int, budget_s: float | None = None, interval_s: float = 10.0, stream: Any = None,
        bar: bool | None = None,
    ):  # fmt: skip
        import sys

        self.total_episodes, self.budget_s, self.interval_s = total_episodes, budget_s, interval_s
        self.stream = sys.stderr if stream is None else stream
        self.use_bar = bool(getattr(self.stream, "isatty", lambda: False)()) if bar is None else bar
        self.bar = None
        self.scalars: dict[str, float] = {}
        self._next_line = 0.0

    def start(self, episodes: int, elapsed_s: float) -> None:
        if self.use_bar:
            from tqdm.auto import tqdm

            if self.budget_s is None:
                self.bar = tqdm(total=self.total_episodes, initial=min(episodes, self.total_episodes), unit="ep", dynamic_ncols=True, file=self.stream)
            else:
                budget = round(self.budget_s, 1)
                self.bar = tqdm(total=budget, initial=min(round(elapsed_s, 1), budget), unit="s", dynamic_ncols=True, file=self.stream,
                                bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s of budget [{elapsed}<{remaining}{postfix}]")  # fmt: skip
        self._next_line = time.perf_counter() + self.interval_s

    def update(self, finished: int, episodes: int, elapsed_s: float) -> None:
        """Called after every env step; ``finished`` episodes ended in it."""
        if self.bar is not None:
            if self.budget_s is None:
                if finished:
                    self.bar.update(finished)
            elif time.perf_counter() >= self._next_line - self.interval_s + 0.5:
                self.bar.update(min(round(elapsed_s, 1), self.bar.total) - self.bar.n)
                self._next_line = time.perf_counter() + self.interval_s - 0.5
        elif time.perf_counter() >= self._next_line:
            self._next_line = time.perf_counter() + self.interval_s
            print(self.line(episodes, elapsed_s), file=self.stream, flush=True)

    def line(self, episodes: int, elapsed_s: float) -> str:
        """One progress record: episodes, elapsed (of the budget), the last logged scalars."""
        of = f" of {_clock(self.budget_s)} budget" if self.budget_s is not None else f", {episodes / self.total_episodes:.1%} of {self.total_episodes:,} episodes"
        parts = [f"progress: {episodes:,} episodes, {_clock(elapsed_s)} elapsed{of}"]
        for key, label in (("rollout/episode_reward_mean", "reward"), ("rollout/estimate_error_m_mean", "error"), ("time/sps", "env-steps/s")):
            if key in self.scalars and np.isfinite(self.scalars[key]):
                parts.append(f"{label} {self.scalars[key]:.4g}" + (" m" if label == "error" else ""))
        return ", ".join(parts)

    def log(self, scalars: dict[str, float]) -> None:
        self.scalars = dict(scalars)
        if self.bar is not None:
            postfix = {"reward": f"{scalars.get('rollout/episode_reward_mean', float('nan')):.3g}"}
            if "rollout/estimate_error_m_mean" in scalars:
                postfix["err_m"] = f"{scalars['rollout/estimate_error_m_mean']:.3g}"
            postfix["sps"] = f"{scalars.get('time/sps', float('nan')):.0f}"
            self.bar.set_postfix(postfix, refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}" if seconds >= 3600 else f"{seconds // 60}:{seconds % 60:02d}"


class TrainLogger:
    """Writes rows to TensorBoard and ``metrics.jsonl`` under ``log_dir`` (nothing if None) and
    drives ``progress`` (a ``Progress``: bar or periodic lines) when given.

    ``resume_episodes``: the run resumes from a checkpoint taken after that many episodes (0: a
    resume that found no checkpoint and starts afresh). Rows of ``metrics.jsonl`` logged later by
    the interrupted session are dropped, so the file equals an uninterrupted run's row for row
    (``truncate_jsonl``; a line that is not a row, such as the torn last line of a killed process,
    is dropped and reported to ``on_message``, default ``warnings.warn``). TensorBoard event files
    are not rewritten: the new session's file starts with a purge marker at ``resume_episodes + 1``,
    which TensorBoard honours when it shows the curves; a raw reader of the event files still sees
    the dropped rows.
    """

    def __init__(
        self,
        log_dir: str | os.PathLike | None,
        total_episodes: int,
        episodes: int,
        progress: Progress | None = None,
        resume_episodes: int | None = None,
        on_message: Callable[[str], Any] | None = None,
        elapsed_s: float = 0.0,
    ):
        self.writer = None
        self.jsonl = None
        if log_dir is not None:
            log_dir = Path(log_dir)
            log_dir.mkdir(parents=True, exist_ok=True)
            path = log_dir / "metrics.jsonl"
            if resume_episodes is not None and path.exists():
                truncate_jsonl(path, resume_episodes, on_message)
            self.jsonl = open(path, "a", encoding="utf-8")
            from torch.utils.tensorboard import SummaryWriter

            purge = None if resume_episodes is None else resume_episodes + 1
            self.writer = SummaryWriter(str(log_dir), purge_step=purge)
        self.progress_display = progress
        if progress is not None:
            progress.start(episodes, elapsed_s)

    def log(self, episodes: int, scalars: dict[str, float]) -> None:
        if self.writer is not None:
            for name, value in scalars.items():
                self.writer.add_scalar(name, value, episodes)
        if self.jsonl is not None:
            row = {"episodes": episodes, **{k: (None if np.isnan(v) else v) for k, v in scalars.items()}}
            self.jsonl.write(json.dumps(row) + "\n")
            self.jsonl.flush()
        if self.progress_display is not None:
            self.progress_display.log(scalars)

    def progress(self, finished: int, episodes: int, elapsed_s: float) -> None:
        if self.progress_display is not None:
            self.progress_display.update(finished, episodes, elapsed_s)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.flush()
            self.writer.close()
        if self.jsonl is not None:
            self.jsonl.close()
        if self.progress_display is not None:
            self.progress_display.close()


def truncate_jsonl(path: Path, max_episodes: int, on_message: Callable[[str], Any] | None = None) -> None:
    """Keep only the rows of JSONL log ``path`` logged at or before ``max_episodes`` (atomic
    rewrite). A line that is not a JSON object with a numeric ``"episodes"`` (a torn last line,
    damage, invalid UTF-8) is dropped and named in one message to ``on_message`` (default
    ``warnings.warn``) rather than stopping the resume."""
    kept, bad = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, 1):
            episodes = _row_episodes(line)
            if episodes is None:
                bad.append(number)
            elif episodes <= max_episodes:
                kept.append(line if line.endswith("\n") else line + "\n")
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.writelines(kept)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    if bad:
        lines = ", ".join(map(str, bad[:5])) + (" ..." if len(bad) > 5 else "")
        message = f"{path}: dropped {len(bad)} line(s) that are not log rows (line {lines}) while rolling back to episode {max_episodes}"
        if on_message is None:
            warnings.warn(message, stacklevel=2)
        else:
            on_message(message)


def _row_episodes(line: str) -> float | None:
    """The ``"episodes"`` of one JSONL row, or None if the line is not a row."""
    try:
        row = json.loads(line)
    except ValueError:
        return None
    episodes = row.get("episodes") if isinstance(row, dict) else None
    if isinstance(episodes, bool) or not isinstance(episodes, (int, float)) or episodes != episodes:
        return None
    return episodes
