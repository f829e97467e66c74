"""Version 0 of the range-only tracking environment (MPE2-style versioned module).

    from rostrack_mpe import tracking_v0
    env = tracking_v0.parallel_env(num_trackers=1, num_targets=1)   # PettingZoo ParallelEnv
    aec = tracking_v0.env()                                         # AEC, clip + order wrappers
    venv = tracking_v0.vector_env(num_envs=4096)                     # batched, auto-reset

Every keyword is a ``TrackingConfig`` field (or pass ``config=TrackingConfig(...)``).
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.env import TrackingParallelEnv
from rostrack_mpe.vector import TrackingVectorEnv

VERSION = 0


def parallel_env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any) -> TrackingParallelEnv:
    """The native PettingZoo ``ParallelEnv``."""
    return TrackingParallelEnv(config, render_mode=render_mode, **overrides)


def raw_env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
    """The AEC face, converted from the parallel env with ``parallel_to_aec``."""
    return parallel_to_aec(parallel_env(config, render_mode=render_mode, **overrides))


def env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
    """The AEC face with PettingZoo's usual wrappers: actions clipped to the Box, call order enforced."""
    aec = raw_env(config, render_mode=render_mode, **overrides)
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)


def vector_env(num_envs: int, config: TrackingConfig | None = None, **overrides: Any) -> TrackingVectorEnv:
    """B envs stepped in one call, with per-env auto-reset (for training)."""
    return TrackingVectorEnv(num_envs, config, **overrides)
