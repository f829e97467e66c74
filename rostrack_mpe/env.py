"""The PettingZoo face of the tracking world: a ``ParallelEnv`` over a batch of one.

All physics, observation and reward come from ``TrackingVectorEnv`` with ``num_envs=1`` and
auto-reset off; this class only converts between PettingZoo's per-agent dicts and the batch
arrays, and renders. ``np_random`` is the single row's generator, so every random draw of an
episode (initial state, range noise, dropouts, target motion) comes from it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from rostrack_mpe.config import RENDER_MODES, TrackingConfig
from rostrack_mpe.vector import TrackingVectorEnv, check_seed, real_array, resolve_config


class TrackingParallelEnv(ParallelEnv):
    """N trackers localising M seabed targets from ranges; PettingZoo parallel API."""

    metadata = {
        "render_modes": list(RENDER_MODES),
        "name": "tracking_v0",
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(self, config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r} is invalid; allowed: None, {', '.join(RENDER_MODES)}")
        self.config = resolve_config(config, overrides)
        self.render_mode = render_mode
        self._batch = TrackingVectorEnv(1, self.config, autoreset=False)
        self.possible_agents = [f"tracker_{i}" for i in range(self.config.num_trackers)]
        self.agents: list[str] = []
        self._observation_spaces = {a: self._batch.single_observation_space for a in self.possible_agents}
        self._action_spaces = {a: self._batch.single_action_space for a in self.possible_agents}
        self.state_space = self._batch.state_space
        self._renderer = None
        self.np_random, self.np_random_seed = seeding.np_random(None)

    # --- spaces: the same object on every call
    def observation_space(self, agent: str):
        return self._observation_spaces[agent]

    def action_space(self, agent: str):
        return self._action_spaces[agent]

    @property
    def world(self):
        """The underlying one-env ``TrackingWorld`` (read-only use: rendering, baselines)."""
        return self._batch.world

    # --- episodes
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(check_seed(seed))
        self._batch.use_generators([self.np_random])
        obs, info = self._batch.reset()
        self.agents = list(self.possible_agents)
        if self._renderer is not None:
            self._renderer.reset()
        self._record_frame()
        if self.render_mode == "human":
            self.render()
        return self._per_agent_obs(obs), self._per_agent_info(info)

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called with no live agents; call reset() first")
        missing = [a for a in self.agents if a not in actions or actions[a] is None]
        if missing:
            raise ValueError(f"actions are missing for {missing}; expected one Box(-1, 1, (1,)) action per agent")
        unknown = sorted(set(actions) - set(self.agents), key=str)
        if unknown:
            raise ValueError(f"actions name unknown or finished agents {unknown}; allowed: {self.agents}")
        batch = np.empty((1, len(self.possible_agents)))
        for i, agent in enumerate(self.possible_agents):
            value = real_array(actions[agent], f"the actions of {agent}")
            if value.size != 1:
                raise ValueError(f"action of {agent} has shape {value.shape}; expected (1,)")
            batch[0, i] = value.reshape(())
        obs, reward, terminated, truncated, info = self._batch.step_envs(self._batch.validate_actions(batch, self.possible_agents))
        observations = self._per_agent_obs(obs)
        infos = self._per_agent_info(info)
        reward = float(reward[0])
        term, trunc = bool(terminated[0]), bool(truncated[0])
        agents = self.agents
        self.agents = [] if term or trunc else list(agents)
        self._record_frame()
        if self.render_mode == "human":
            self.render()
        return (
            observations,
            {a: reward for a in agents},
            {a: term for a in agents},
            {a: trunc for a in agents},
            infos,
        )

    def state(self) -> np.ndarray:
        return self._batch.state()[0]

    def _per_agent_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[0, i] for i, a in enumerate(self.possible_agents)}

    def _per_agent_info(self, info: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
        shared = {key: info[key][0] for key in ("estimate", "target", "error_m", "num_points", "has_estimate", "degenerate")}
        return {a: {**shared, "range_km": info["range_km"][0, i]} for i, a in enumerate(self.possible_agents)}

    # --- rendering
    def _record_frame(self) -> None:
        if self.render_mode is None:
            return
        if self._renderer is None:
            from rostrack_mpe.rendering import TrackingRenderer

            self._renderer = TrackingRenderer(self.config, self.render_mode)
        self._renderer.record(self.world)

    def render(self):
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._record_frame()
        return self._renderer.render(self.world)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
