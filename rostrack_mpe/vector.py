"""The batched face of the tracking world: B envs, arrays in, arrays out, one call steps all B.

``TrackingVectorEnv`` owns one ``TrackingWorld`` and one ``TrackingScenario``; the PettingZoo
``TrackingParallelEnv`` is this same class with ``num_envs=1`` and auto-reset off, so the physics
exists once. With auto-reset on (the default, for training) an env that terminates or truncates is
reset inside ``step``: the returned observation is the first of its new episode, and
``infos["final_observation"]`` and the other info arrays describe the step that ended it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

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


def resolve_config(config: TrackingConfig | None, overrides: dict[str, Any]) -> TrackingConfig:
    """``config`` (default ``TrackingConfig()``) with the keyword ``overrides`` applied."""
    if config is None:
        config = TrackingConfig()
    elif not isinstance(config, TrackingConfig):
        raise ValueError(
            f"config={type(config).__name__} is invalid; allowed: None or a TrackingConfig "
            "(TrackingConfig.from_dict builds one from a dict)"
        )
    return config.replace(**overrides) if overrides else config


def _is_seed(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= 0


def check_seed(seed: Any) -> int | None:
    """``seed`` as a plain int, or None; a ValueError unless it is None or an integer >= 0."""
    if seed is None:
        return None
    if not _is_seed(seed):
        raise ValueError(f"seed={seed!r} is invalid; allowed: None or an integer >= 0")
    return int(seed)



def real_array(values: Any, what: str) -> np.ndarray:
    """``values`` as float64, or a ValueError naming ``what`` when they are not real numbers
    (complex, datetime, strings, None and other objects are refused, not coerced)."""
    raw = np.asarray(values)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{what} have dtype {raw.dtype} ({type(values).__name__}); allowed: real numbers in [-1, 1]")
    return raw.astype(np.float64, copy=False)

class TrackingVectorEnv:
    """B independent tracking envs stepped together, with per-env auto-reset."""

    metadata = {"name": "rostrack_tracking_vector_v0"}

    def __init__(
        self, num_envs: int, config: TrackingConfig | None = None, autoreset: bool = True, **overrides: Any
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid; allowed: an integer >= 1")
        self.config = resolve_config(config, overrides)
        self.num_envs = num_envs
        self.num_agents = self.config.num_trackers
        self.autoreset = autoreset
        self.world = TrackingWorld(self.config, num_envs)
        self.scenario = TrackingScenario(self.config)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space()
        self.state_space = state_space(self.config)
        self._action_shape = (num_envs, self.num_agents, 1)
        self._seeded = False
        self._obs: np.ndarray | None = None

    # --- episodes
    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every env; an int seed gives row i the seed ``seed + i``, a list one seed per row."""
        if seed is not None or not self._seeded:
            self.seed(seed)
        self.world.reset_rows(self.world.all_rows)
        self.scenario.reset_rows(self.world, self.world.all_rows)
        self._obs = self.scenario.observe(self.world)
        return self._obs, self.scenario.info(self.world, self.scenario.estimate_error_km(self.world))

    def seed(self, seed: int | Sequence[int] | None) -> None:
        """Give each row a fresh generator (``gymnasium.utils.seeding.np_random``)."""
        b = self.num_envs
        if seed is None or _is_seed(seed):
            seeds = [None if seed is None else int(seed) + i for i in range(b)]
        else:
            entries = seed.tolist() if isinstance(seed, np.ndarray) else seed
            if (
                isinstance(entries, (str, bytes))
                or not isinstance(entries, Sequence)
                or len(entries) != b
                or not all(s is None or _is_seed(s) for s in entries)
            ):
                raise ValueError(
                    f"seed={seed!r} is invalid; allowed: None, an integer >= 0 (row i gets seed + i), "
                    f"or a sequence of {b} of those (one per env)"
                )
            seeds = [None if s is None else int(s) for s in entries]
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

    def validate_actions(self, actions: Any, agent_names: Sequence[str] | None = None) -> np.ndarray:
        """Check shape and finiteness; returns float64 [B, N] (clipped to [-1, 1] when applied).

        The error for a NaN or inf names the first bad (env, tracker), or the tracker's name from
        ``agent_names`` (the PettingZoo face's agents).
        """
        array = real_array(actions, "actions")
        if array.shape == self._action_shape:
            array = array[..., 0]
        elif array.shape != self._action_shape[:2]:
            raise ValueError(
                f"actions have shape {array.shape}; expected {self._action_shape} (envs, trackers, 1)"
            )
        finite = np.isfinite(array)
        if not finite.all():
            env, tracker = (int(i) for i in np.argwhere(~finite)[0])
            if agent_names is not None:
                raise ValueError(f"action of {agent_names[tracker]} contains NaN or inf; allowed: a finite number (clipped to [-1, 1])")
            raise ValueError(
                f"actions contain NaN or inf (first at env {env}, tracker {tracker}); allowed: finite numbers (clipped to [-1, 1])"
            )
        return array

    def state(self) -> np.ndarray:
        """Centralised state per env: [B, N * obs_dim]."""
        if self._obs is None:
            raise RuntimeError("call reset() before state()")
        return self._obs.reshape(self.num_envs, -1)

    # --- checkpointing: the whole simulation state, generators included
    def _state_arrays(self) -> dict[str, dict[str, np.ndarray]]:
        """The live arrays that ``get_state`` copies, by group."""
        world = self.world
        return {
            "world": world.state.arrays(),
            "tape": {k: v for k, v in vars(world.tape).items() if isinstance(v, np.ndarray)},
            "estimator": world.estimator.state_arrays(),
        }

    def get_state(self) -> dict[str, Any]:
        world = self.world
        return {
            **{group: {k: v.copy() for k, v in arrays.items()} for group, arrays in self._state_arrays().items()},
            "depth_km_sq": world._depth_km_sq.copy(),
            "rngs": [rng.bit_generator.state for rng in world.rngs],
            "obs": None if self._obs is None else self._obs.copy(),
            "seeded": self._seeded,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a ``get_state()`` of an env with the same config and ``num_envs`` (shapes checked first)."""
        world = self.world
        groups = self._state_arrays()
        sizes = f"(num_envs={self.num_envs}, N={self.num_agents}, M={self.config.num_targets})"
        checks = [(f"state[{g!r}][{k!r}]", state[g].get(k), v.shape) for g, arrays in groups.items() for k, v in arrays.items()]
        checks.append(("state['depth_km_sq']", state["depth_km_sq"], world._depth_km_sq.shape))
        if state["obs"] is not None:
            checks.append(("state['obs']", state["obs"], (self.num_envs, self.num_agents, self.config.obs_dim)))
        for name, value, shape in checks:
            if value is None or np.shape(value) != shape:
                got = "is missing" if value is None else f"has shape {np.shape(value)}"
                raise ValueError(f"{name} {got}; expected shape {shape} {sizes}")
        for group, arrays in groups.items():
            unknown = sorted(set(state[group]) - set(arrays))
            if unknown:
                raise ValueError(f"state[{group!r}] has unknown key(s) {unknown}; allowed: {sorted(arrays)}")
        if len(state["rngs"]) != self.num_envs:
            raise ValueError(f"state['rngs'] has {len(state['rngs'])} generators; expected one per env {sizes}")
        for group, arrays in groups.items():
            for key, live in arrays.items():
                live[...] = state[group][key]
        world._depth_km_sq[...] = state["depth_km_sq"]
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
