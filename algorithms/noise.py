"""Exploration noise for the deterministic policies (DDPG, TD3), one independent draw per env row and tracker.

The action taken is ``clip(mu(o) + scale * noise, -1, 1)`` where ``scale`` starts at 0.5 and decays
by 0.9999 per episode (paper Table I; ``algorithms.schedules.ExponentialDecay``). The public code
draws one Ornstein-Uhlenbeck value per tracker and broadcasts it to all 8 parallel envs; here every
row of ``[num_envs, num_trackers, action_dim]`` has its own process, reset when its episode ends.
"""

from __future__ import annotations

import numpy as np


class GaussianNoise:
    """White noise N(0, 1) per element (TD3's exploration, Fujimoto et al. 2018)."""

    def __init__(self, shape: tuple[int, ...], seed: int | np.random.SeedSequence = 0):
        self.shape = shape
        self.rng = np.random.Generator(np.random.PCG64(seed))

    def __call__(self) -> np.ndarray:
        return self.rng.standard_normal(self.shape, dtype=np.float32)

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Nothing to forget: white noise has no state."""

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


class OrnsteinUhlenbeckNoise:
    """x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1), per element (DDPG, Lillicrap et al. 2016).

    Defaults theta = 0.15, sigma = 0.2 are Lillicrap et al.'s; the public code uses sigma = 0.02
    (stationary SD 0.038, so with scale 0.5 an effective SD of 0.019).
    """

    def __init__(
        self,
        shape: tuple[int, ...],
        seed: int | np.random.SeedSequence = 0,
        theta: float = 0.15,
        sigma: float = 0.2,
        mu: float = 0.0,
        dt: float = 1.0,
    ):
        self.shape = shape
        self.theta, self.sigma, self.mu, self.dt = theta, sigma, mu, dt
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.state = np.full(shape, mu, np.float32)

    def __call__(self) -> np.ndarray:
        drift = self.theta * (self.mu - self.state) * self.dt
        diffusion = self.sigma * np.sqrt(self.dt) * self.rng.standard_normal(self.shape, dtype=np.float32)
        self.state += drift + diffusion
        return self.state.copy()

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Restart the process at mu, for all rows or for the env rows given (boolean mask or indices)."""
        if rows is None:
            self.state[...] = self.mu
        else:
            self.state[rows] = self.mu

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "state": self.state.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.state[...] = state["state"]


def make_noise(kind: str, shape: tuple[int, ...], seed, theta: float = 0.15, sigma: float = 0.2):
    """``kind`` is ``"gaussian"`` or ``"ou"``."""
    if kind == "gaussian":
        return GaussianNoise(shape, seed)
    if kind == "ou":
        return OrnsteinUhlenbeckNoise(shape, seed, theta=theta, sigma=sigma)
    raise ValueError(f"unknown noise type {kind!r}; allowed: 'gaussian', 'ou'")
