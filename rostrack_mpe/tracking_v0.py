"""Version 0 of the range-only tracking environment (MPE2-style versioned module).

    from rostrack_mpe import tracking_v0
    env = tracking_v0.parallel_env(num_trackers=1, num_targets=1)   # PettingZoo ParallelEnv
    aec = tracking_v0.env()                                         # AEC, action checks + call order
    venv = tracking_v0.vector_env(num_envs=4096)                     # batched, auto-reset

Every keyword is a ``TrackingConfig`` field (or pass ``config=TrackingConfig(...)``). Every face
clips out-of-range actions silently and refuses NaN, inf and non-numbers with one ``ValueError``;
pickling or deep-copying a face rebuilds it from its arguments (``rostrack_mpe.env``).
"""

from __future__ import annotations

from typing import Any

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.env import TrackingAECEnv, TrackingParallelEnv, TrackingRawAECEnv
from rostrack_mpe.vector import TrackingVectorEnv

VERSION = 0


def parallel_env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any) -> TrackingParallelEnv:
    """The native PettingZoo ``ParallelEnv``."""
    return TrackingParallelEnv(config, render_mode=render_mode, **overrides)


def raw_env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any) -> TrackingRawAECEnv:
    """The AEC face, converted from the parallel env with ``parallel_to_aec``; each action is
    checked when its agent steps."""
    return TrackingRawAECEnv(config, render_mode=render_mode, **overrides)


def env(config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any) -> TrackingAECEnv:
    """The AEC face under PettingZoo's ``OrderEnforcingWrapper`` (call order enforced).

    Actions behave as on every other face: out-of-range values are clipped by the physics without
    a log line (this replaces PettingZoo's ``ClipOutOfBoundsWrapper``, which warned on every
    step), NaN, inf and non-numbers are a ``ValueError``, a Python float is accepted."""
    return TrackingAECEnv(config, render_mode=render_mode, **overrides)


def vector_env(num_envs: int, config: TrackingConfig | None = None, **overrides: Any) -> TrackingVectorEnv:
    """B envs stepped in one call, with per-env auto-reset (for training)."""
    return TrackingVectorEnv(num_envs, config, **overrides)
