"""A single-tracker Gymnasium face of the tracking world, for single-agent libraries (SB3 & co).

    import gymnasium, rostrack_mpe
    env = gymnasium.make("rostrack/Tracking-v0", depth_m=15.0)

It wraps the PettingZoo ``TrackingParallelEnv`` (itself a batch of one), so the physics is the
same object as everywhere else; it only unwraps the one tracker's dicts. ``np_random`` is the
wrapped env's generator, the one every random draw of the episode comes from.

Episode length: the env truncates itself after ``max_cycles`` steps, and ``spec.max_episode_steps``
of an env from ``gymnasium.make`` is that ``max_cycles`` (the one passed to ``make``, or the
config's), so ``gymnasium.wrappers.TimeAwareObservation`` and friends read the true length. The
registry entry keeps ``max_episode_steps=None`` on purpose: a number there makes ``gymnasium.make``
add a ``TimeLimit`` of that fixed length, a second truncation that disagrees with the env's own as
soon as ``max_cycles`` is overridden (``max_cycles=300`` would be cut at 200). Pass ``max_cycles``
to ``make``, not ``max_episode_steps`` (which adds a ``TimeLimit`` of its own). Re-making from a
made env's spec (``gymnasium.make(env.spec)``) adds a ``TimeLimit`` of exactly ``max_cycles``,
which ends each episode at the step the env itself truncates.

Pickling and ``copy.deepcopy`` rebuild the env from its arguments (see ``rostrack_mpe.env``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np
from gymnasium.envs.registration import EnvSpec

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.env import TrackingParallelEnv, _PicklesAsArguments


class TrackingGymEnv(_PicklesAsArguments, gymnasium.Env):
    """One tracker, M targets; observation, action, reward and info of ``tracker_0``.

    The spaces are ``tracker_0``'s of the PettingZoo face (bounds: ``rostrack_mpe.vector.observation_bounds``).
    """

    metadata = TrackingParallelEnv.metadata
    _spec: EnvSpec | None = None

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

    @property
    def spec(self) -> EnvSpec | None:
        """What ``gymnasium.make`` recorded, with ``max_episode_steps`` = this env's ``max_cycles``."""
        return self._spec

    @spec.setter
    def spec(self, value: EnvSpec | None) -> None:
        if value is not None and value.max_episode_steps != self.config.max_cycles:
            value = dataclasses.replace(value, max_episode_steps=self.config.max_cycles)
        self._spec = value

    # --- pickling: the arguments, a seeded generator, and the spec gymnasium.make gave
    def _tracking_env(self) -> TrackingParallelEnv:
        return self._env

    def __getstate__(self) -> dict[str, Any]:
        return {**super().__getstate__(), "spec": self._spec}

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self.spec = state["spec"]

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
