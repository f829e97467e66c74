"""The batched face of the tracking world: B envs, arrays in, arrays out, one call steps all B.

``TrackingVectorEnv`` owns one ``TrackingWorld`` and one ``TrackingScenario``; the PettingZoo
``TrackingParallelEnv`` is this same class with ``num_envs=1`` and auto-reset off, so the physics
exists once. With auto-reset on (the default, for training) an env that terminates or truncates is
reset inside ``step``: the returned observation is the first of its new episode, and
``infos["final_observation"]`` and the other info arrays describe the step that ended it.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.core import TrackingWorld
from rostrack_mpe.scenario import TrackingScenario


def action_space() -> spaces.Box:
    """Yaw command a in [-1, 1]; dpsi = max_yaw_step_rad * a (paper eq. 2)."""
    return spaces.Box(-1.0, 1.0, (1,), np.float32)


def observation_space(config: TrackingConfig) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, (config.obs_dim,), np.float32)


def state_space(config: TrackingConfig) -> spaces.Box:
    """The centralised state: the N observations concatenated (as MPE's ``state()``)."""
    return spaces.Box(-np.inf, np.inf, (config.num_trackers * config.obs_dim,), np.float32)


class TrackingVectorEnv:
    """B independent tracking envs stepped together, with per-env auto-reset."""

    metadata = {"name": "rostrack_tracking_vector_v0"}

    def __init__(
        self, num_envs: int, config: TrackingConfig | None = None, autoreset: bool = True, **overrides: Any
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid; allowed: an integer >= 1")
        config = config or TrackingConfig()
        self.config = config.replace(**overrides) if overrides else config
        self.num_envs = num_envs
        self.num_agents = self.config.num_trackers
        self.autoreset = autoreset
        self.world = TrackingWorld(self.config, num_envs)
        self.scenario = TrackingScenario(self.config)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space()
        self.state_space = state_space(self.config)
        self._action_shape = (num_envs, self.num_agents, 1)
        self._all_rows = np.arange(num_envs)
        self._seeded = False
        self._obs: np.ndarray | None = None

    # --- episodes
    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every env; an int seed gives row i the seed ``seed + i``, a list one seed per row."""
        if seed is not None or not self._seeded:
            self.seed(seed)
        self.world.reset_rows(self._all_rows)
        self.scenario.reset_rows(self.world, self._all_rows)
        self._obs = self.scenario.observe(self.world)
        return self._obs, self.scenario.info(self.world, self.scenario.estimate_error_km(self.world))

    def seed(self, seed: int | Sequence[int] | None) -> None:
        """Give each row a fresh generator (``gymnasium.utils.seeding.np_random``)."""
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed has {len(seeds)} entries; allowed: one per env ({self.num_envs})")
        self.use_generators([seeding.np_random(s)[0] for s in seeds])

    def use_generators(self, rngs: list[np.random.Generator]) -> None:
        """Draw row i's randomness from ``rngs[i]`` from now on (the PettingZoo face's np_random)."""
        if len(rngs) != self.num_envs:
            raise ValueError(f"got {len(rngs)} generators; allowed: one per env ({self.num_envs})")
        self.world.rngs = list(rngs)
        self._seeded = True

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all B envs with ``actions`` [B, N, 1] (or [B, N]) in [-1, 1].

        Returns obs [B, N, obs_dim], rewards [B, N] float32, terminated and truncated [B, N], infos.
        """
        obs, reward, terminated, truncated, infos = self.step_envs(self.validate_actions(actions))
        n = self.num_agents
        rewards = np.repeat(reward[:, None], n, axis=1)
        return obs, rewards, np.repeat(terminated[:, None], n, axis=1), np.repeat(truncated[:, None], n, axis=1), infos

    def step_envs(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """``step`` with per-env (not per-tracker) reward [B] float32, terminated [B] and truncated [B].

        ``actions`` are validated [B, N] (see ``validate_actions``); the faces call this.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        world = self.world
        world.step(actions)
        obs = self.scenario.observe(world)
        error = self.scenario.estimate_error_km(world)
        reward, terminated = self.scenario.reward(world, error)
        truncated = (world.state.step_count >= self.config.max_cycles) & ~terminated
        infos = self.scenario.info(world, error)
        infos["final_observation"] = obs
        done = terminated | truncated
        if self.autoreset and done.any():
            ended = np.flatnonzero(done)
            world.reset_rows(ended)
            self.scenario.reset_rows(world, ended)
            obs = self.scenario.observe(world, ended, obs.copy())
        self._obs = obs
        return obs, reward.astype(np.float32), terminated, truncated, infos

    def validate_actions(self, actions: Any) -> np.ndarray:
        """Check shape and finiteness; returns float64 [B, N] (clipped to [-1, 1] when applied)."""
        array = np.asarray(actions, dtype=np.float64)
        if array.shape == self._action_shape:
            array = array[..., 0]
        elif array.shape != self._action_shape[:2]:
            raise ValueError(
                f"actions have shape {array.shape}; expected {self._action_shape} (envs, trackers, 1)"
            )
        if not np.isfinite(array).all():
            raise ValueError("actions contain NaN or inf; allowed: finite numbers (clipped to [-1, 1])")
        return array

    def state(self) -> np.ndarray:
        """Centralised state per env: [B, N * obs_dim]."""
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        return self._obs.reshape(self.num_envs, -1)

    # --- checkpointing: the whole simulation state, generators included
    def get_state(self) -> dict[str, Any]:
        world = self.world
        est = world.estimator
        return {
            "world": {k: v.copy() for k, v in world.state.arrays().items()},
            "depth_km_sq": world._depth_km_sq.copy(),
            "tape": {k: v.copy() for k, v in vars(world.tape).items() if isinstance(v, np.ndarray)},
            "estimator": {k: v.copy() for k, v in vars(est).items() if isinstance(v, np.ndarray) and not k.startswith("_")},
            "rngs": [rng.bit_generator.state for rng in world.rngs],
            "obs": None if self._obs is None else self._obs.copy(),
            "seeded": self._seeded,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        world = self.world
        for key, value in state["world"].items():
            getattr(world.state, key)[...] = value
        world._depth_km_sq[...] = state["depth_km_sq"]
        for key, value in state["tape"].items():
            getattr(world.tape, key)[...] = value
        for key, value in state["estimator"].items():
            getattr(world.estimator, key)[...] = value
        rngs = []
        for saved in state["rngs"]:
            rng = np.random.Generator(getattr(np.random, saved["bit_generator"])())
            rng.bit_generator.state = saved
            rngs.append(rng)
        world.rngs = rngs
        self._obs = None if state["obs"] is None else state["obs"].copy()
        self._seeded = state["seeded"]

    def close(self) -> None:
        """Nothing to release; present for the Gymnasium/SB3 vector-env contract."""
