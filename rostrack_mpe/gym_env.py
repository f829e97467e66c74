"""A single-tracker Gymnasium face of the tracking world, for single-agent libraries (SB3 & co).

    import gymnasium, rostrack_mpe
    env = gymnasium.make("rostrack/Tracking-v0", depth_m=15.0)

It wraps the PettingZoo ``TrackingParallelEnv`` (itself a batch of one), so the physics is the
same object as everywhere else; it only unwraps the one tracker's dicts. ``np_random`` is the
wrapped env's generator, the one every random draw of the episode comes from.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.env import TrackingParallelEnv


class TrackingGymEnv(gymnasium.Env):
    """One tracker, M targets; observation, action, reward and info of ``tracker_0``."""

    metadata = TrackingParallelEnv.metadata

    def __init__(self, config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
        self._env = TrackingParallelEnv(config, render_mode=render_mode, **overrides)
        if self._env.config.num_trackers != 1:
            raise ValueError(
                f"num_trackers={self._env.config.num_trackers} is invalid for the Gymnasium face; "
                "allowed: 1 (use tracking_v0.parallel_env for several trackers)"
            )
        self.config = self._env.config
        self.render_mode = render_mode
        self._agent = self._env.possible_agents[0]
        self.observation_space = self._env.observation_space(self._agent)
        self.action_space = self._env.action_space(self._agent)

    @property
    def np_random(self) -> np.random.Generator:
        """The generator that drives the episode (the PettingZoo env's); one set here is used from
        the next ``reset()``."""
        return self._env.np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._env.np_random, self._env.np_random_seed = value, -1  # -1: seed unknown (as Gymnasium)

    _np_random = np_random  # the attribute Gymnasium's env checker reads

    @property
    def np_random_seed(self) -> int:
        return self._env.np_random_seed

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, infos = self._env.reset(seed=seed, options=options)
        return obs[self._agent], infos[self._agent]

    def step(self, action):
        obs, rewards, terms, truncs, infos = self._env.step({self._agent: action})
        a = self._agent
        return obs[a], rewards[a], terms[a], truncs[a], infos[a]

    def render(self):
        return self._env.render()

    def close(self) -> None:
        self._env.close()
