"""Vector envs with the array interface the learners train on, besides ``rostrack_mpe``'s.

The interface (that of ``rostrack_mpe.tracking_v0.vector_env``): ``num_envs`` B, ``num_agents`` N,
``single_observation_space`` Box (obs_dim,) float32, ``single_action_space`` Box(-1, 1, (act_dim,)),
``reset(seed) -> obs [B, N, obs_dim], infos`` (row i seeded ``seed + i``), ``step(actions [B, N,
act_dim]) -> obs, rewards [B, N], terminated [B, N], truncated [B, N], infos`` with same-step
auto-reset: rows that ended return the first observation of their next episode and
``infos["final_observation"]`` holds their last one. ``infos["error_m"]`` ([B, M], optional) is a
per-step estimate error for the logs. Envs that also offer ``get_state()`` / ``set_state()`` are
checkpointed mid-episode (see ``algorithms.state``). ``EnvSpec.from_env`` checks an env against
this interface and gives the sizes a learner's networks are built for.

``GymVectorEnv`` puts any continuous-action Gymnasium task behind this interface (N = 1), and
``TargetMatchVectorEnv`` is a tiny task with a known optimal policy, for smoke and learning tests.
``make_vector_env(env_id, num_envs, **env_kwargs)`` builds any of them, and ``rostrack_mpe``'s, from
the plain values a checkpoint records (``tracking_env_kwargs`` writes them for a tracking env).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from algorithms.validation import check_float, check_int

VECTOR_ENV_ATTRIBUTES = ("num_envs", "num_agents", "single_observation_space", "single_action_space", "reset", "step")


@dataclass(frozen=True)
class EnvSpec:
    """The sizes a learner's networks are built for."""

    obs_dim: int
    action_dim: int
    num_agents: int

    @classmethod
    def from_env(cls, env) -> EnvSpec:
        missing = [name for name in VECTOR_ENV_ATTRIBUTES if not hasattr(env, name)]
        if missing:
            raise ValueError(
                f"env {type(env).__name__} lacks {', '.join(missing)}: the learners need the vector env interface "
                "of algorithms.envs (for a Gymnasium task, wrap it in algorithms.envs.GymVectorEnv)"
            )
        obs_space, act_space = env.single_observation_space, env.single_action_space
        if len(obs_space.shape) != 1 or len(act_space.shape) != 1:
            raise ValueError(
                f"need flat Box spaces per tracker; got observation {obs_space.shape}, action {act_space.shape}"
            )
        if not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
            raise ValueError(
                f"the learners act in [-1, 1]; this env's action space is {act_space} "
                "(wrap it in algorithms.envs.GymVectorEnv, which rescales)"
            )
        return cls(int(obs_space.shape[0]), int(act_space.shape[0]), int(env.num_agents))


class GymVectorEnv:
    """B copies of a Gymnasium env (``gymnasium.vector.SyncVectorEnv``, same-step auto-reset) as one
    tracker each. Actions in [-1, 1] are rescaled affinely to the env's Box bounds. No
    ``get_state``: checkpoints of runs on it are sync points (``algorithms.state``)."""

    def __init__(self, env_id: str, num_envs: int = 8, **make_kwargs: Any):
        self.envs = gym.vector.SyncVectorEnv(
            [lambda: gym.make(env_id, **make_kwargs) for _ in range(num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        )
        obs_space, act_space = self.envs.single_observation_space, self.envs.single_action_space
        if not isinstance(act_space, spaces.Box) or not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"{env_id} needs flat Box observations and Box actions; got {obs_space}, {act_space}")
        if not (np.isfinite(act_space.low).all() and np.isfinite(act_space.high).all()):
            raise ValueError(
                f"{env_id} has action bounds low={act_space.low}, high={act_space.high}; allowed: finite bounds "
                "(the learners' actions in [-1, 1] are rescaled to them)"
            )
        self.num_envs = num_envs
        self.num_agents = 1
        self.single_observation_space = spaces.Box(-np.inf, np.inf, obs_space.shape, np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, act_space.shape, np.float32)
        self._low = act_space.low.astype(np.float64)
        self._half_range = (act_space.high.astype(np.float64) - self._low) / 2.0

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, _ = self.envs.reset(seed=seed, options=options)
        return obs.astype(np.float32)[:, None], {}

    def step(self, actions: np.ndarray):
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, -1), -1.0, 1.0)
        obs, rewards, terminated, truncated, infos = self.envs.step(self._low + (a + 1.0) * self._half_range)
        obs = obs.astype(np.float32)
        final = obs.copy()
        if "_final_obs" in infos:
            for i in np.flatnonzero(infos["_final_obs"]):
                final[i] = infos["final_obs"][i]
        out_infos = {"final_observation": final[:, None]}
        return obs[:, None], rewards.astype(np.float32)[:, None], terminated[:, None], truncated[:, None], out_infos

    def close(self) -> None:
        self.envs.close()


class TargetMatchVectorEnv:
    """Each tracker sees a target value c ~ U(-1, 1) (and the episode's progress t / L) and should act
    a = gain * c. Reward, shared by the N trackers: mean_i 1 - (a_i - gain c_i)^2, so the optimum is
    1 per step. Every step draws new targets; episodes are truncated after ``episode_length`` steps
    and terminate early when some tracker misses by more than ``terminate_miss`` (possible only for
    near-opposite actions, so random play meets terminations and a trained policy does not).
    ``infos["error_m"]`` is each tracker's miss |a_i - gain c_i| (M = N).

    It has ``get_state`` / ``set_state`` (one generator per row, as ``rostrack_mpe``).
    """

    def __init__(
        self,
        num_envs: int = 8,
        num_agents: int = 1,
        episode_length: int = 5,
        gain: float = 0.8,
        terminate_miss: float = 1.5,
    ):
        self.num_envs, self.num_agents = num_envs, num_agents
        self.episode_length, self.gain, self.terminate_miss = episode_length, gain, terminate_miss
        check_int(self, "num_envs", 1)
        check_int(self, "num_agents", 1)
        check_int(self, "episode_length", 1)
        check_float(self, "gain", -1.0, 1.0)  # |gain| <= 1: the optimal action gain * c lies in [-1, 1]
        check_float(self, "terminate_miss", 0.0, math.inf, low_open=True)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.rngs = [np.random.default_rng(i) for i in range(num_envs)]
        self.targets = np.zeros((num_envs, num_agents), np.float64)
        self.t = np.zeros(num_envs, np.int64)

    def _draw(self, rows) -> None:
        for i in rows:
            self.targets[i] = self.rngs[i].uniform(-1.0, 1.0, self.num_agents)

    def _obs(self) -> np.ndarray:
        progress = np.broadcast_to((self.t / self.episode_length)[:, None], self.targets.shape)
        return np.stack([self.targets, progress], axis=-1).astype(np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self.rngs = [np.random.default_rng(seed + i) for i in range(self.num_envs)]
        self.t[:] = 0
        self._draw(range(self.num_envs))
        return self._obs(), {}

    def step(self, actions: np.ndarray):
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs, self.num_agents), -1.0, 1.0)
        miss = np.abs(a - self.gain * self.targets)
        reward = (1.0 - miss**2).mean(axis=1)
        self.t += 1
        terminated = (miss > self.terminate_miss).any(axis=1)
        truncated = (self.t >= self.episode_length) & ~terminated
        self._draw(range(self.num_envs))
        final = self._obs()
        done = terminated | truncated
        obs = final
        if done.any():
            self.t[done] = 0
            self._draw(np.flatnonzero(done))
            obs = self._obs()
        n = self.num_agents
        infos = {"final_observation": final, "error_m": miss}
        rewards = np.repeat(reward.astype(np.float32)[:, None], n, axis=1)
        return obs, rewards, np.repeat(terminated[:, None], n, axis=1), np.repeat(truncated[:, None], n, axis=1), infos

    def get_state(self) -> dict:
        return {"rngs": [r.bit_generator.state for r in self.rngs], "targets": self.targets.copy(), "t": self.t.copy()}

    def set_state(self, state: dict) -> None:
        rngs = []
        for saved in state["rngs"]:
            rng = np.random.default_rng()
            rng.bit_generator.state = saved
            rngs.append(rng)
        self.rngs = rngs
        self.targets[:] = state["targets"]
        self.t[:] = state["t"]

    def close(self) -> None:
        """Nothing to release."""


def make_vector_env(env_id: str, num_envs: int, **kwargs: Any):
    """``"tracking"``: ``rostrack_mpe.tracking_v0.vector_env`` (kwargs: ``TrackingConfig`` fields, and
    ``residual_base`` / ``residual_scale`` for residual actions: then it is wrapped in
    ``rostrack_mpe.residual.ResidualVectorEnv``); ``"target-match"``: ``TargetMatchVectorEnv``;
    anything else: a Gymnasium id for ``GymVectorEnv``."""
    if env_id == "tracking":
        from rostrack_mpe import tracking_v0
        from rostrack_mpe.residual import ResidualVectorEnv

        config, base, scale = _tracking_parts(kwargs)
        env = tracking_v0.vector_env(num_envs=num_envs, config=config)
        return env if base is None else ResidualVectorEnv(env, base, scale)
    if env_id == "target-match":
        return TargetMatchVectorEnv(num_envs, **kwargs)
    return GymVectorEnv(env_id, num_envs, **kwargs)


def tracking_env_kwargs(config: Any, residual_base: str | None = None, residual_scale: float = 1.0) -> dict[str, Any]:
    """``env_kwargs`` with which ``make_vector_env("tracking", ...)`` rebuilds exactly the env of
    ``config`` (a ``TrackingConfig``): every field as a plain value, plus ``residual_base`` and
    ``residual_scale`` when the actions are residuals (``residual_base`` "" or None: they are not)."""
    kwargs = config.to_dict()
    if residual_base:
        kwargs.update(residual_base=residual_base, residual_scale=float(residual_scale))
    return kwargs


def residual_composer(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    """For a residual tracking env: its ``rostrack_mpe.residual.ResidualComposer`` (``f(obs, output)
    -> action``, the action that env steps with for a learner's output: the base path plus the
    scaled correction); else None."""
    if env_id != "tracking" or env_kwargs.get("residual_base") is None:
        return None
    from rostrack_mpe.residual import ResidualComposer

    config, base_name, scale = _tracking_parts(env_kwargs)
    return ResidualComposer(base_name, config, scale)


def env_differences(saved: tuple[str, dict[str, Any]], current: tuple[str, dict[str, Any]]) -> list[str]:
    """``"field (saved -> current)"`` for every setting in which two envs, each ``(env_id,
    env_kwargs)``, differ. Tracking envs are compared field by field with defaults filled in, so
    a ``TrackingConfig`` field added since a checkpoint was written counts at its default."""
    if saved[0] != current[0]:
        return [f"env_id ({saved[0]!r} -> {current[0]!r})"]
    a, b = (_canonical(env_id, kwargs) for env_id, kwargs in (saved, current))
    return [f"{key} ({a.get(key)!r} -> {b.get(key)!r})" for key in {**a, **b} if a.get(key) != b.get(key)]


def _canonical(env_id: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    if env_id != "tracking":
        return dict(kwargs)
    config, base, scale = _tracking_parts(kwargs)
    return {**config.to_dict(), "residual_base": base, "residual_scale": scale}


def _tracking_parts(kwargs: dict[str, Any]) -> tuple[Any, str | None, float]:
    """Tracking ``env_kwargs`` -> (``TrackingConfig``, residual base or None, residual scale)."""
    from rostrack_mpe.config import TrackingConfig

    fields = dict(kwargs)
    base, scale = fields.pop("residual_base", None), fields.pop("residual_scale", None)
    if base is None and scale is not None:
        raise ValueError(f"residual_scale={scale!r} needs residual_base; allowed: residual_base (a base path) with it, or neither")
    return TrackingConfig.from_dict(fields), base, 1.0 if scale is None else scale
