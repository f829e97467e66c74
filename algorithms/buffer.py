"""Uniform experience replay in preallocated numpy arrays.

One float32 table allocated once at full capacity (paper Table I: 500,000 transitions), one row
per transition; each field (``obs``, ``actions``, ...) is a numpy view of its columns. ``add``
writes a block of rows at the ring position, wrapping around; ``sample`` draws row indices from the
buffer's own ``numpy.random.Generator`` (with replacement, as SB3 and CleanRL do; the public code
samples without replacement within a batch) and gathers the batch with a single fancy index of the
table, whose fields are again views.

``terminated`` and ``truncated`` are stored apart: a termination ends the return (no bootstrap), a
time-limit truncation does not (the target bootstraps from ``next_obs``), see ``td_target`` in
``algorithms.updates``. The public code stores neither for time limits, so it bootstraps there too.

What one row holds depends on the multi-tracker layout (``algorithms.multiagent``): one tracker's
transition under parameter sharing, or the joint transition of all trackers for a centralised critic.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class ReplayBatch(NamedTuple):
    """A sampled batch; flags are float32 0/1 so they enter the TD target arithmetic directly."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


class ReplayBuffer:
    """A ring of ``capacity`` transitions ``(obs, action, reward, next_obs, terminated, truncated)``.

    Field shapes per row: ``obs_shape``, ``action_shape``, ``reward_shape`` (rewards and both flags).
    """

    FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        reward_shape: tuple[int, ...] = (),
        seed: int | np.random.SeedSequence = 0,
    ):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        shapes = (obs_shape, action_shape, reward_shape, obs_shape, reward_shape, reward_shape)
        self._columns: list[tuple[int, int, tuple[int, ...]]] = []
        start = 0
        for shape in shapes:
            width = int(np.prod(shape, dtype=np.int64))
            self._columns.append((start, start + width, tuple(shape)))
            start += width
        self.table = np.zeros((capacity, start), np.float32)
        for name, view in zip(self.FIELDS, self.views(self.table)):
            setattr(self, name, view)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """Append ``n`` rows (leading axis of every argument); the oldest rows are overwritten when full."""
        n = len(obs)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} rows to a buffer of capacity {self.capacity}")
        values = (obs, actions, rewards, next_obs, terminated, truncated)
        end = self.pos + n
        if end <= self.capacity:
            for name, value in zip(self.FIELDS, values):
                getattr(self, name)[self.pos : end] = value
        else:
            first = self.capacity - self.pos
            for name, value in zip(self.FIELDS, values):
                field = getattr(self, name)
                field[self.pos :] = value[:first]
                field[: n - first] = value[first:]
        self.pos = end % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int) -> ReplayBatch:
        """``batch_size`` rows drawn uniformly (with replacement) from the filled part."""
        return ReplayBatch(*self.views(self.sample_rows(batch_size)))

    def sample_rows(self, batch_size: int) -> np.ndarray:
        """As ``sample``, but the rows of the table themselves ``[batch_size, columns]`` (a copy)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.table[self.rng.integers(0, self.size, batch_size)]

    def views(self, table):
        """The fields of ``table`` (rows of this buffer's layout, numpy or torch) as views, in
        ``FIELDS`` order: ``obs`` and ``actions`` are the first columns, side by side."""
        return [table[:, a:b].reshape(len(table), *shape) for a, b, shape in self._columns]

    def state_dict(self) -> dict:
        """Filled rows (in storage order), ring position and generator state."""
        return {
            "capacity": self.capacity,
            "pos": self.pos,
            "size": self.size,
            "rng": self.rng.bit_generator.state,
            "table": self.table[: self.size].copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"buffer capacity {self.capacity} does not match the saved {state['capacity']}")
        if state["table"].shape[1] != self.table.shape[1]:
            raise ValueError(f"saved rows have {state['table'].shape[1]} columns, this buffer {self.table.shape[1]}")
        self.pos, self.size = int(state["pos"]), int(state["size"])
        self.table[: self.size] = state["table"]
        self.rng.bit_generator.state = state["rng"]
