"""The batched face of the tracking world: B envs, arrays in, arrays out, one call steps all B.

``TrackingVectorEnv`` owns one ``TrackingWorld`` and one ``TrackingScenario``; the PettingZoo
``TrackingParallelEnv`` is this same class with ``num_envs=1`` and auto-reset off, so the physics
exists once. With auto-reset on (the default, for training) an env that terminates or truncates is
reset inside ``step``: the returned observation is the first of its new episode, and
``infos["final_observation"]`` and the other info arrays describe the step that ended it.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.core import TrackingWorld
from rostrack_mpe.scenario import TrackingScenario


def action_space() -> spaces.Box:
    """Yaw command a in [-1, 1]; dpsi = max_yaw_step_rad * a (paper eq. 2). A new object per call:
    every agent gets its own, so seeding one agent's space leaves the others' alone."""
    return spaces.Box(-1.0, 1.0, (1,), np.float32)


# Relative slack on the computed bounds: positions are sums of up to max_cycles float64 steps, and
# a depth drawn from U(depth_m, max_depth_m) may round one ulp past either end.
_BOUND_SLACK = 1e-6


def observation_bounds(config: TrackingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry (low, high) of one tracker's observation, float32 [obs_dim] each (the layouts of
    ``_kernels.observe``); they hold at every step of an episode (``step_count <= max_cycles``).

    Finite where the world bounds the entry:

    - own position (and, in the reference layout, the last in-range position): a tracker starts
      within ``init_area_km + 2 init_max_distance_km`` of the origin per axis and moves at most
      ``v dt`` plus the current's drift per step, for at most ``max_cycles`` steps;
    - velocity: ``[-v, v]`` (m/s in the paper layout, km/s in the reference layout);
    - other trackers' relative positions: twice the position bound;
    - ranges: at least -1 (``MISSING_RANGE``); at most ``max_range_km`` when set, else, for
      uniform range noise, the largest slant range the geometry allows;
    - depths (reference layout): ``[depth_m, max_depth_m]`` in km;
    - a filter's spread: at least 0.

    Infinite where nothing bounds the entry: the offset to the target estimate (the LS fix of a
    near-degenerate geometry, or a filter's estimate, can lie anywhere), a filter's velocity
    estimate, and ranges under Gaussian noise without ``max_range_km`` (the noise has no bound).
    """
    cfg = config
    n, m = cfg.num_trackers, cfg.num_targets
    inf = np.inf
    steps = cfg.max_cycles
    current_km = cfg.max_current_mps * cfg.dt_s / 1000.0
    position = cfg.init_area_km + 2.0 * cfg.init_max_distance_km + steps * (cfg.step_length_km + current_km)
    position = position * (1.0 + _BOUND_SLACK) + _BOUND_SLACK
    low, high = [], []

    def add(count: int, lo: float, hi: float) -> None:
        low.extend([lo] * count)
        high.extend([hi] * count)

    reference = cfg.observation_layout == "reference"
    speed = cfg.speed_mps / 1000.0 if reference else cfg.speed_mps
    if reference:
        add(2, -speed, speed)
        add(2, -position, position)
    else:
        add(2, -position, position)
        add(2, -speed, speed)
    add(2 * m, -inf, inf)  # offset to the estimate
    add(2 * (n - 1), -2.0 * position, 2.0 * position)
    add(m, -1.0, _max_range_km(cfg, position))
    if reference:
        max_depth_m = cfg.depth_m if cfg.max_depth_m is None else cfg.max_depth_m
        add(m, cfg.depth_m / 1000.0 * (1.0 - _BOUND_SLACK), max_depth_m / 1000.0 * (1.0 + _BOUND_SLACK))
        add(2, -position, position)
    if cfg.estimator_has_velocity:
        for _ in range(m):
            add(2, -inf, inf)  # estimated target velocity
            add(1, 0.0, inf)  # spread sqrt(trace P)
    bounds = np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)
    assert bounds[0].shape == (cfg.obs_dim,), (bounds[0].shape, cfg.obs_dim)
    return bounds


def _max_range_km(cfg: TrackingConfig, tracker_bound_km: float) -> float:
    """The largest planar range ``_kernels.measure`` can report (inf under Gaussian noise)."""
    if cfg.max_range_km is not None:
        return cfg.max_range_km
    if cfg.range_noise != "uniform":
        return np.inf
    from rostrack_mpe.core import LEVY_MAX_STEP

    target_speed_mps = cfg.target_speed_range_mps[1]
    if cfg.target_preset is None and cfg.target_motion == "static":
        target_speed_mps = 0.0
    elif cfg.target_motion == "levy":
        target_speed_mps *= LEVY_MAX_STEP
    target_bound = cfg.init_area_km + cfg.init_max_distance_km + cfg.max_cycles * target_speed_mps * cfg.dt_s / 1000.0
    distance = np.sqrt(2.0) * (tracker_bound_km + target_bound)
    depth = (cfg.depth_m if cfg.max_depth_m is None else cfg.max_depth_m) / 1000.0
    slant = np.hypot(distance, depth) * (1.0 + abs(cfg.range_bias)) + cfg.range_noise_m / 1000.0
    return float(max(slant, depth) * (1.0 + _BOUND_SLACK) + _BOUND_SLACK)


def observation_space(config: TrackingConfig) -> spaces.Box:
    """One tracker's observation; bounds from ``observation_bounds`` (infinite where nothing
    bounds an entry: see there). A new object per call, one per agent."""
    low, high = observation_bounds(config)
    return spaces.Box(low, high, (config.obs_dim,), np.float32)


def state_space(config: TrackingConfig) -> spaces.Box:
    """The centralised state: the N observations concatenated (as MPE's ``state()``), with their bounds."""
    low, high = observation_bounds(config)
    n = config.num_trackers
    return spaces.Box(np.tile(low, n), np.tile(high, n), (n * config.obs_dim,), np.float32)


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
        self._chosen = [False] * num_envs  # per row: was its generator seeded or given by the caller?
        self._obs: np.ndarray | None = None

    # --- pickling: rebuilt from the constructor's arguments, as gymnasium.utils.EzPickle does
    def __getstate__(self) -> dict[str, Any]:
        """A pickle (or deep copy) holds the constructor's arguments, plus the current generator of
        each row that was seeded (``seed``/``reset`` with a seed, or ``use_generators``).

        The copy is a new env: it must be reset before stepping (the episode in progress is not
        copied; ``get_state``/``set_state`` copy a simulation). Rows that were never seeded draw
        fresh entropy in the copy, so copies of an unseeded env play different episodes; a seeded
        row's copy continues the original's stream (its next reset draws what the original's
        next reset would).
        """
        return {
            "num_envs": self.num_envs,
            "config": self.config,
            "autoreset": self.autoreset,
            # Clones of the seeded rows' generators (so a copy.copy does not share them either).
            "generators": [copy.deepcopy(rng) if chosen else None for rng, chosen in zip(self.world.rngs, self._chosen)],
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        fresh = TrackingVectorEnv(state["num_envs"], state["config"], autoreset=state["autoreset"])
        self.__dict__.update(fresh.__dict__)
        generators = state["generators"]
        if any(g is not None for g in generators):
            rngs = [seeding.np_random(None)[0] if g is None else g for g in generators]
            self._install_generators(rngs, [g is not None for g in generators])

    # --- episodes
    def reset(self, seed: int | Sequence[int] | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Reset every env; an int seed gives row i the seed ``seed + i``, a list one seed per row."""
        if seed is not None or not self._seeded:
            self.seed(seed)
        self._reset_rows(slice(None))
        return self._obs, self.scenario.info(self.world, self.scenario.estimate_error_km(self.world))

    def _reset_rows(self, rows: slice) -> None:
        """New episodes for the rows ``rows``; the other rows' observations stay as they are."""
        indices = self.world.all_rows[rows]
        self.world.reset_rows(indices)
        self.scenario.reset_rows(self.world, indices)
        self._obs = self.scenario.observe(self.world, indices, self._whole_obs().copy())  # a new array: learners may hold the old one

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
        self._install_generators([seeding.np_random(s)[0] for s in seeds], [s is not None for s in seeds])

    def use_generators(self, rngs: list[np.random.Generator]) -> None:
        """Draw row i's randomness from ``rngs[i]`` from now on (the PettingZoo face's np_random)."""
        if len(rngs) != self.num_envs:
            raise ValueError(f"got {len(rngs)} generators; allowed: one per env ({self.num_envs})")
        self._install_generators(rngs, [True] * self.num_envs)

    def _install_generators(self, rngs: list[np.random.Generator], chosen: list[bool], rows: slice = slice(None)) -> None:
        """The generators of the rows ``rows`` (all by default); ``chosen``: seeded or the caller's."""
        self.world.rngs[rows] = list(rngs)
        self._chosen[rows] = list(chosen)
        self._seeded = True

    def step(self, actions: np.ndarray, rows: Sequence[int] | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step all B envs with ``actions`` [B, N, 1] (or [B, N]) in [-1, 1].

        Returns obs [B, N, obs_dim], rewards [B, N] float32, terminated and truncated [B, N], infos.
        With ``rows`` (distinct env indices), only those envs step: the others keep their state
        and observation (their actions are ignored, their rewards are 0 and flags False), so
        several learners' envs can share one batch and step when each is ready (``rows``).
        """
        obs, reward, terminated, truncated, infos = self.step_envs(self.validate_actions(actions), self._check_rows(rows))
        n = self.num_agents
        rewards = np.repeat(reward[:, None], n, axis=1)
        return obs, rewards, np.repeat(terminated[:, None], n, axis=1), np.repeat(truncated[:, None], n, axis=1), infos

    def _check_rows(self, rows: Sequence[int] | np.ndarray | None) -> np.ndarray | None:
        """``rows`` as ascending distinct int64 indices, or None (all rows)."""
        if rows is None:
            return None
        array = np.asarray(rows)
        if (
            array.ndim != 1 or array.size == 0 or not np.issubdtype(array.dtype, np.integer)
            or array.min() < 0 or array.max() >= self.num_envs or np.unique(array).size != array.size
        ):  # fmt: skip
            raise ValueError(f"rows={rows!r} is invalid; allowed: None or distinct env indices in [0, {self.num_envs - 1}]")
        return np.sort(array).astype(np.int64)

    def step_envs(self, actions: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """``step`` with per-env (not per-tracker) reward [B] float32, terminated [B] and truncated [B].

        ``actions`` are validated [B, N] (see ``validate_actions``), ``rows`` None or ascending
        distinct indices; the faces call this.
        """
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        world = self.world
        world.step(actions, rows)
        if rows is None:
            obs = self.scenario.observe(world)
        else:
            obs = self.scenario.observe(world, rows, self._obs.copy())
        error = self.scenario.estimate_error_km(world)
        reward, terminated = self.scenario.reward(world, error, rows)
        truncated = (world.state.step_count >= self.config.max_cycles) & ~terminated
        if rows is not None:
            stepped = np.zeros(self.num_envs, dtype=bool)
            stepped[rows] = True
            truncated &= stepped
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
        return self._rows_state(slice(None))

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a ``get_state()`` of an env with the same config and ``num_envs`` (shapes checked first)."""
        self._set_rows_state(slice(None), self.num_envs, state)

    def _rows_state(self, rows: slice) -> dict[str, Any]:
        """``get_state`` of the rows ``rows`` alone: what an env of those rows would return."""
        world = self.world
        return {
            **{group: {k: v[rows].copy() for k, v in arrays.items()} for group, arrays in self._state_arrays().items()},
            "depth_km_sq": world._depth_km_sq[rows].copy(),
            "rngs": [rng.bit_generator.state for rng in world.rngs[rows]],
            "obs": None if self._obs is None else self._obs[rows].copy(),
            "seeded": self._seeded,
        }

    def _set_rows_state(self, rows: slice, count: int, state: dict[str, Any]) -> None:
        """``set_state`` of the ``count`` rows ``rows`` from a ``get_state()`` of an env of that many rows."""
        world = self.world
        groups = self._state_arrays()
        sizes = f"(num_envs={count}, N={self.num_agents}, M={self.config.num_targets})"
        checks = [(f"state[{g!r}][{k!r}]", state[g].get(k), (count, *v.shape[1:])) for g, arrays in groups.items() for k, v in arrays.items()]
        checks.append(("state['depth_km_sq']", state["depth_km_sq"], (count, *world._depth_km_sq.shape[1:])))
        if state["obs"] is not None:
            checks.append(("state['obs']", state["obs"], (count, self.num_agents, self.config.obs_dim)))
        for name, value, shape in checks:
            if value is None or np.shape(value) != shape:
                got = "is missing" if value is None else f"has shape {np.shape(value)}"
                raise ValueError(f"{name} {got}; expected shape {shape} {sizes}")
        for group, arrays in groups.items():
            unknown = sorted(set(state[group]) - set(arrays))
            if unknown:
                raise ValueError(f"state[{group!r}] has unknown key(s) {unknown}; allowed: {sorted(arrays)}")
        if len(state["rngs"]) != count:
            raise ValueError(f"state['rngs'] has {len(state['rngs'])} generators; expected one per env {sizes}")
        for group, arrays in groups.items():
            for key, live in arrays.items():
                live[rows] = state[group][key]
        world._depth_km_sq[rows] = state["depth_km_sq"]
        rngs = []
        for saved in state["rngs"]:
            rng = np.random.Generator(getattr(np.random, saved["bit_generator"])())
            rng.bit_generator.state = saved
            rngs.append(rng)
        self._install_generators(rngs, [True] * count, rows)  # restored generators are the caller's: a pickle keeps them
        if state["obs"] is not None:
            obs = self._whole_obs().copy()  # a new array: learners may hold the old one
            obs[rows] = state["obs"]
            self._obs = obs
        elif count == self.num_envs:
            self._obs = None
        self._seeded = state["seeded"]

    def _whole_obs(self) -> np.ndarray:
        """The observation array of all rows, made (zeros) if there is none yet."""
        if self._obs is None:
            self._obs = np.zeros((self.num_envs, self.num_agents, self.config.obs_dim), dtype=np.float32)
        return self._obs

    # --- row ranges: several learners' envs in one batch (algorithms.seeds)
    def rows(self, start: int, stop: int) -> TrackingVectorEnvRows:
        """Rows ``[start, stop)`` as an env of their own for everything but stepping; see
        ``TrackingVectorEnvRows``."""
        if not (isinstance(start, int) and isinstance(stop, int) and 0 <= start < stop <= self.num_envs):
            raise ValueError(f"rows({start!r}, {stop!r}) is invalid; allowed: integers 0 <= start < stop <= num_envs ({self.num_envs})")
        return TrackingVectorEnvRows(self, start, stop)

    def close(self) -> None:
        """Nothing to release; present for the Gymnasium/SB3 vector-env contract."""


class TrackingVectorEnvRows:
    """Rows ``[start, stop)`` of a ``TrackingVectorEnv``, seen as an env of ``stop - start`` rows:
    the sizes and spaces, ``reset`` (row i seeded ``seed + i``, the others untouched), and
    ``get_state``/``set_state`` in the format of an env of that many rows, so a checkpoint taken
    through it restores into a plain env and back. It does not step: the owner steps all its rows
    at once (``algorithms.seeds.SeedEnsemble`` trains several seeds on one env batch this way).
    A row evolves the same whatever rows are beside it, so a learner's numbers through it are
    those of the plain env."""

    def __init__(self, owner: TrackingVectorEnv, start: int, stop: int):
        self.owner = owner
        self.slice = slice(start, stop)
        self.num_envs = stop - start
        self.num_agents = owner.num_agents
        self.config = owner.config
        self.single_observation_space = owner.single_observation_space
        self.single_action_space = owner.single_action_space

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        seed, owner = check_seed(seed), self.owner
        if seed is not None:
            owner._install_generators([seeding.np_random(seed + i)[0] for i in range(self.num_envs)], [True] * self.num_envs, self.slice)
        owner._reset_rows(self.slice)
        infos = owner.scenario.info(owner.world, owner.scenario.estimate_error_km(owner.world))
        return owner._obs[self.slice], {key: value[self.slice] for key, value in infos.items()}

    def step(self, actions: np.ndarray):
        raise RuntimeError("rows of a TrackingVectorEnv do not step alone; step the owner (TrackingVectorEnv.step) with every row's actions")

    def get_state(self) -> dict[str, Any]:
        return self.owner._rows_state(self.slice)

    def set_state(self, state: dict[str, Any]) -> None:
        self.owner._set_rows_state(self.slice, self.num_envs, state)

    def close(self) -> None:
        """Nothing to release (the owner holds the arrays)."""
