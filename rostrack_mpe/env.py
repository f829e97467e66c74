"""The PettingZoo face of the tracking world: a ``ParallelEnv`` over a batch of one.

All physics, observation and reward come from ``TrackingVectorEnv`` with ``num_envs=1`` and
auto-reset off; this class only converts between PettingZoo's per-agent dicts and the batch
arrays, and renders. ``np_random`` is the single row's generator, so every random draw of an
episode (initial state, range noise, dropouts, target motion) comes from it.

The AEC faces (``tracking_v0.raw_env`` and ``tracking_v0.env``) are ``TrackingRawAECEnv`` (PettingZoo's
``parallel_to_aec`` over this env) and ``TrackingAECEnv`` (that, under PettingZoo's
``OrderEnforcingWrapper``). Every face treats actions alike: out-of-range values are clipped by the
physics without a word, and NaN, inf, a wrong shape or something that is not a real number is the
same one-line ``ValueError`` (``check_agent_action``), raised by the AEC faces at the step of the
agent that sent it.

Pickling (and ``copy.deepcopy``) rebuilds every face from its constructor's arguments, as mpe2 does
through ``gymnasium.utils.EzPickle``: pygame objects are never pickled (the renderer is rebuilt
lazily), the episode in progress is not copied (reset the copy), and the copy of an env that was
never seeded draws fresh entropy, so ``supersuit.concat_vec_envs_v1``'s copies play different
episodes. An env that was seeded (``reset(seed=...)`` or an assigned ``np_random``) passes its
current generator to the copy, whose next ``reset()`` then draws what the original's next
``reset()`` would.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from rostrack_mpe.config import RENDER_MODES, TrackingConfig
from rostrack_mpe.vector import (
    TrackingVectorEnv,
    action_space,
    check_seed,
    observation_space,
    real_array,
    resolve_config,
)


def check_agent_action(agent: str, action: Any) -> np.ndarray:
    """``agent``'s action as float64 [1], or the one-line ``ValueError`` every face raises.

    Refused: None for a live agent, anything that is not a real number (complex, strings, objects),
    a size other than 1, NaN and inf. Accepted: any real number or size-1 array of one, of any
    real dtype (a Python float too); values outside [-1, 1] are clipped by the physics, silently.
    """
    if action is None:
        raise ValueError(f"actions are missing for {[agent]}; expected one Box(-1, 1, (1,)) action per agent")
    value = real_array(action, f"the actions of {agent}")
    if value.size != 1:
        raise ValueError(f"action of {agent} has shape {value.shape}; expected (1,)")
    if not np.isfinite(value).all():
        # The words of TrackingVectorEnv.validate_actions, which the parallel face raises.
        raise ValueError(f"action of {agent} contains NaN or inf; allowed: a finite number (clipped to [-1, 1])")
    return value.reshape(1)


class _PicklesAsArguments:
    """Pickles (and deep-copies) as ``(config, render_mode)``, rebuilt by the constructor, plus the
    generator of a seeded env (see the module docstring). ``_tracking_env()`` is the
    ``TrackingParallelEnv`` that owns ``np_random``."""

    def _tracking_env(self) -> TrackingParallelEnv:
        return self.unwrapped

    def __getstate__(self) -> dict[str, Any]:
        inner = self._tracking_env()
        seeded = inner._generator_chosen
        return {
            "config": inner.config,
            "render_mode": inner.render_mode,
            "np_random": copy.deepcopy(inner.np_random) if seeded else None,  # a clone, even for copy.copy
            "np_random_seed": inner.np_random_seed if seeded else None,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        fresh = type(self)(state["config"], render_mode=state["render_mode"])
        self.__dict__.update(fresh.__dict__)
        if state["np_random"] is not None:
            inner = self._tracking_env()
            inner.np_random = state["np_random"]
            inner.np_random_seed = state["np_random_seed"]


class TrackingParallelEnv(_PicklesAsArguments, ParallelEnv):
    """N trackers localising M seabed targets from ranges; PettingZoo parallel API.

    Spaces: each agent has its own action and observation space objects (seeding one agent's
    space leaves the others' alone); the observation and state bounds are finite where the world
    bounds an entry and infinite where nothing does (the offset to the target estimate, a
    filter's velocity, Gaussian-noise ranges): ``rostrack_mpe.vector.observation_bounds``.
    """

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
        self._observation_spaces = {a: observation_space(self.config) for a in self.possible_agents}
        self._action_spaces = {a: action_space() for a in self.possible_agents}
        self.state_space = self._batch.state_space
        self._renderer = None
        self._np_random, self.np_random_seed = seeding.np_random(None)
        self._generator_chosen = False  # seeded or assigned by the caller (then a pickle keeps it)

    @property
    def np_random(self) -> np.random.Generator:
        """The generator every random draw of an episode comes from (used from the next ``reset()``)."""
        return self._np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self._np_random = value
        self._generator_chosen = True

    def _tracking_env(self) -> TrackingParallelEnv:
        return self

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
        # NaN and inf: validate_actions names the first bad agent, as check_agent_action words it.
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


class TrackingRawAECEnv(_PicklesAsArguments, parallel_to_aec_wrapper):
    """The AEC face: PettingZoo's ``parallel_to_aec`` over ``TrackingParallelEnv``, checking each
    action when its agent steps (``check_agent_action``) rather than when the last agent does."""

    def __init__(self, config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
        super().__init__(TrackingParallelEnv(config, render_mode=render_mode, **overrides))
        self.config = self.env.config

    def step(self, action: Any) -> None:
        agent = getattr(self, "agent_selection", None)
        if agent is not None and not (self.terminations[agent] or self.truncations[agent]):
            action = check_agent_action(agent, action)
        super().step(action)


class TrackingAECEnv(_PicklesAsArguments, OrderEnforcingWrapper):
    """``tracking_v0.env()``: ``TrackingRawAECEnv`` under PettingZoo's ``OrderEnforcingWrapper``.

    It replaces PettingZoo's ``ClipOutOfBoundsWrapper``, which logged a warning line for every
    out-of-range action (the physics clips them anyway), let inf through, and answered NaN with an
    ``AssertionError`` and a Python float with an ``AttributeError``: here every face behaves alike.
    """

    def __init__(self, config: TrackingConfig | None = None, render_mode: str | None = None, **overrides: Any):
        super().__init__(TrackingRawAECEnv(config, render_mode=render_mode, **overrides))
