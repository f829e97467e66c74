"""Residual actions: a learned correction added to a hand-written path's heading change.

Residual policy learning (Silver et al. 2018, "Residual Policy Learning"; Johannink et al. 2019,
"Residual Reinforcement Learning for Robot Control"): the learner's action ``r`` in [-1, 1] is
added to a base controller's action, ``a = clip(base(obs) + scale * r, -1, 1)``. ``scale`` in
(0, 1] bounds how far the learner may depart from the base (1: it can steer anywhere). A policy
that outputs ``r = 0`` flies the base path exactly, so training starts from the predefined circle
instead of from a random walk, and the learner only has to find where departing from it pays
(the approach, the first circle). The base reads the same observation the learner sees, so the residual problem
is an MDP over the same states.

Bases (``RESIDUAL_BASES``): ``predefined`` (the paper's circle round the nearest estimate),
``lead`` (the circle that leads a moving target; ``LeadPath``) and ``assignment`` (several trackers
and targets, each tracker circling its own target; ``AssignmentPath``). The assignment keeps state
per episode (which tracker follows which target), which the observation does not show, so the
wrapper restarts it where an episode ends and carries it in ``get_state``.

``compose`` is the one place the two actions are combined: ``ResidualVectorEnv`` uses it while
training and ``ResidualComposer`` (a learner's ``predict``) at evaluation, so what was trained is
what is evaluated.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rostrack_mpe.policies import AssignmentPath, LeadPath, PredefinedPath

__all__ = ["RESIDUAL_BASES", "check_scale", "compose", "residual_base", "ResidualComposer", "ResidualVectorEnv"]

_BASE_CLASSES = {"predefined": PredefinedPath, "lead": LeadPath, "assignment": AssignmentPath}
RESIDUAL_BASES = tuple(_BASE_CLASSES)


def residual_base(name: str, config: Any) -> Any:
    """The base controller ``name`` (one of ``RESIDUAL_BASES``) for an env with ``config``."""
    if name not in _BASE_CLASSES:
        raise ValueError(f"residual base {name!r} is not available; allowed: {', '.join(RESIDUAL_BASES)}")
    return _BASE_CLASSES[name](config)


def check_scale(scale: float) -> float:
    """``scale`` as a float, or a ValueError naming the allowed range (0, 1]."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0.0 < scale <= 1.0:
        raise ValueError(f"residual scale={scale!r} is invalid; allowed: a number in (0, 1]")
    return float(scale)


def compose(base_action: np.ndarray, residual: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """``clip(base + scale * residual, -1, 1)``, float32, shaped like ``base_action`` ([B, N, 1])."""
    correction = scale * np.asarray(residual, dtype=np.float64).reshape(np.shape(base_action))
    return np.clip(np.asarray(base_action, dtype=np.float64) + correction, -1.0, 1.0).astype(np.float32)


class ResidualComposer:
    """``composer(obs, output)``: the env action a residual env steps with for a learner's output,
    ``compose(base(obs), output, scale)``; what a residual learner's ``predict`` returns.

    ``reset(mask)`` restarts the base's state for the envs in ``mask`` (a stateful base such as
    ``assignment``; call it where episodes start, as ``experiments.evaluation`` does), and
    ``for_config(config)`` is the same composer for an env of another size (a DeepSets policy
    flying N x M it was not trained on: the base is rebuilt for that env).
    """

    def __init__(self, base: str, config: Any, scale: float = 1.0):
        self.base_name = base
        self.config = config
        self.base = residual_base(base, config)
        self.scale = check_scale(scale)

    def __call__(self, obs: np.ndarray, output: np.ndarray) -> np.ndarray:
        return compose(self.base(obs), output, self.scale)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.base.reset(mask)

    def for_config(self, config: Any) -> ResidualComposer:
        return ResidualComposer(self.base_name, config, self.scale)


class ResidualVectorEnv:
    """A ``TrackingVectorEnv`` whose actions are residuals on top of a base controller.

    ``step(r)`` steps the inner env with ``compose(base(obs), r)``, where ``obs`` is the observation
    this wrapper returned last (after auto-reset: the first observation of the new episode, which
    is what the learner acts on). Everything else (spaces, ``infos``, rewards) is the inner env's.
    Where an episode ends (auto-reset) the base's per-episode state restarts for that env.
    ``get_state`` / ``set_state`` carry that last observation and the base's state, so a resumed
    run acts on the same base actions as the uninterrupted one.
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
        self.base.reset()
        self._obs = obs
        return obs, infos

    def step(self, residual: np.ndarray):
        if self._obs is None:
            raise RuntimeError("ResidualVectorEnv.step called before reset()")
        # the inner env's checks (shape [B, N, 1] or [B, N], real, finite) before composing, so a
        # flat [B * N] or a transposed [N, B, 1] residual is refused instead of reshaped
        residual = self.env.validate_actions(residual)[..., None]
        obs, rewards, terminated, truncated, infos = self.env.step(compose(self.base(self._obs), residual, self.scale))
        if self.env.autoreset:
            ended = np.logical_or(terminated, truncated).any(axis=1)  # an env's trackers end together
            if ended.any():
                self.base.reset(ended)
        self._obs = obs
        return obs, rewards, terminated, truncated, infos

    def get_state(self) -> dict[str, Any]:
        if self._obs is None:
            raise RuntimeError("ResidualVectorEnv.get_state called before reset()")
        state = {"env": self.env.get_state(), "obs": self._obs.copy()}
        if hasattr(self.base, "get_state"):  # a stateful base (assignment)
            state["base"] = self.base.get_state()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        keys = {"env", "obs"} | ({"base"} if hasattr(self.base, "set_state") else set())
        if not isinstance(state, dict) or set(state) != keys:
            raise ValueError(
                f"ResidualVectorEnv.set_state needs the dict of its own get_state() (keys {', '.join(map(repr, sorted(keys)))})"
            )
        self.env.set_state(state["env"])
        if "base" in state:
            self.base.set_state(state["base"])
        self._obs = np.array(state["obs"], dtype=np.float32)

    def close(self) -> None:
        self.env.close()
