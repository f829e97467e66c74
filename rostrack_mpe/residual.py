"""Residual actions: a learned correction added to a hand-written path's heading change.

Residual policy learning (Silver et al. 2018, "Residual Policy Learning"; Johannink et al. 2019,
"Residual Reinforcement Learning for Robot Control"): the learner's action ``r`` in [-1, 1] is
added to a base controller's action, ``a = clip(base(obs) + scale * r, -1, 1)``. ``scale`` in
(0, 1] bounds how far the learner may depart from the base (1: it can steer anywhere). A policy
that outputs ``r = 0`` flies the base path exactly, so training starts from the predefined circle
instead of from a random walk, and the learner only has to find where departing from it pays
(the approach, the first circle). The base reads the same observation the learner sees, so the residual problem
is an MDP over the same states.

``compose`` is the one place the two actions are combined: ``ResidualVectorEnv`` uses it while
training and ``experiments.policies.LearnedPolicy`` at evaluation, so what was trained is what is
evaluated.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rostrack_mpe.policies import PredefinedPath

__all__ = ["RESIDUAL_BASES", "check_scale", "compose", "residual_base", "ResidualVectorEnv"]

# Stateless bases only: a base with per-episode state (ReferenceOrbit's step counter) would need
# that state checkpointed with the env.
RESIDUAL_BASES = ("predefined",)


def residual_base(name: str, config: Any) -> PredefinedPath:
    """The base controller ``name`` (one of ``RESIDUAL_BASES``) for an env with ``config``."""
    if name not in RESIDUAL_BASES:
        raise ValueError(f"residual base {name!r} is not available; allowed: {', '.join(RESIDUAL_BASES)}")
    return PredefinedPath(config)


def check_scale(scale: float) -> float:
    """``scale`` as a float, or a ValueError naming the allowed range (0, 1]."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < scale <= 1.0:
        raise ValueError(f"residual scale={scale!r} is invalid; allowed: a number in (0, 1]")
    return float(scale)


def compose(base_action: np.ndarray, residual: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``clip(base + scale * residual, -1, 1)``, float32, shaped like ``base_action`` ([B, N, 1])."""
    correction = scale * np.asarray(residual, dtype=np.float64).reshape(np.shape(base_action))
    return np.clip(np.asarray(base_action, dtype=np.float64) + correction, -1.0, 1.0).astype(np.float32)


class ResidualVectorEnv:
    """A ``TrackingVectorEnv`` whose actions are residuals on top of a base controller.

    ``step(r)`` steps the inner env with ``compose(base(obs), r)``, where ``obs`` is the observation
    this wrapper returned last (after auto-reset: the first observation of the new episode, which
    is what the learner acts on). Everything else (spaces, ``infos``, rewards) is the inner env's.
    ``get_state`` / ``set_state`` carry that last observation, so a resumed run acts on the same
    base actions as the uninterrupted one.
    """

    def __init__(self, env: Any, base: str = "predefined", scale: float = 1.0):
        self.env = env
        self.base = residual_base(base, env.config)
        self.scale = check_scale(scale)
        self._obs: np.ndarray | None = None

    def __getattr__(self, name: str) -> Any:
        # Only reached for attributes this wrapper does not define: num_envs, spaces, config, ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, seed: Any = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        obs, infos = self.env.reset(seed=seed, options=options)
        self._obs = obs
        return obs, infos

    def step(self, residual: np.ndarray):
        if self._obs is None:
            raise RuntimeError("ResidualVectorEnv.step called before reset()")
        # the inner env's checks (shape [B, N, 1] or [B, N], real, finite) before composing, so a
        # flat [B * N] or a transposed [N, B, 1] residual is refused instead of reshaped
        residual = self.env.validate_actions(residual)[..., None]
        obs, rewards, terminated, truncated, infos = self.env.step(compose(self.base(self._obs), residual, self.scale))
        self._obs = obs
        return obs, rewards, terminated, truncated, infos

    def get_state(self) -> dict[str, Any]:
        if self._obs is None:
            raise RuntimeError("ResidualVectorEnv.get_state called before reset()")
        return {"env": self.env.get_state(), "obs": self._obs.copy()}

    def set_state(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or set(state) != {"env", "obs"}:
            raise ValueError("ResidualVectorEnv.set_state needs the dict of its own get_state() (keys 'env', 'obs')")
        self.env.set_state(state["env"])
        self._obs = np.array(state["obs"], dtype=np.float32)

    def close(self) -> None:
        self.env.close()
