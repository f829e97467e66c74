"""What the trackers observe and are rewarded for (paper sections III-F and III-G), over a batch.

The scenario reads a ``TrackingWorld`` and never changes its physics (the reference reward's
last-in-range position is the one piece of scenario state it updates). Shapes: B envs,
N trackers, M targets. Rewards are shared: every tracker of an env receives the same value.
The loops themselves are in ``_kernels.py``.
"""

from __future__ import annotations

import numpy as np

from rostrack_mpe import _kernels
from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.core import TrackingWorld

# Constants of the public code's reward (reference section 1.11), used by reward_form="reference".
REFERENCE_ERROR_OFFSET_KM = 0.004
REFERENCE_DISTANCE_OFFSET_KM = 0.7
REFERENCE_OUT_OF_RANGE_PENALTY = 0.1
FAR_PENALTY = 100.0  # r_terminal for d_hat > d_max (eq. 8)
NEAR_PENALTY = 1.0  # r_terminal for d_hat < d_min (eq. 8)
TRACKER_COLLISION_PENALTY = 10.0  # two trackers closer than tracker_collision_km (public code)
# The terminal tests of eq. 8 (and the public code's collision test), in the columns of terminal_tests.
TERMINAL_TESTS = ("far", "near", "collision")


class TrackingScenario:
    """Observation, reward, termination and info of the range-only tracking task."""

    def __init__(self, config: TrackingConfig):
        self.config = config
        self._no_spread = np.zeros((0, 0))

    def observe(self, world: TrackingWorld, rows: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """Per-tracker observations, float32 [B, N, obs_dim] (layouts in ``_kernels.observe``).

        With ``rows`` and ``out``, only those envs' rows of ``out`` are rewritten (after a reset).
        """
        cfg, s, est = self.config, world.state, world.estimator
        if out is None:
            out = np.empty((world.num_envs, cfg.num_trackers, cfg.obs_dim), dtype=np.float32)
        with_velocity = est.has_velocity
        spread = est.spread_km() if with_velocity else self._no_spread
        _kernels.observe(
            world.all_rows if rows is None else rows, cfg.observation_layout == "reference", s.tracker_pos,
            s.heading, cfg.speed_mps, est.position, est.has_estimate, s.ranges, s.depth_km, s.in_range_origin,
            with_velocity, est.velocity, 1000.0 / cfg.dt_s, spread, out,
        )  # fmt: skip
        return out

    def estimate_error_km(self, world: TrackingWorld, rows: np.ndarray | None = None) -> np.ndarray:
        """||q_hat - q|| per target [B, M] (or [len(rows), M] of ``rows``); before an estimate, q_hat
        is tracker 0's position."""
        estimate, target = world.estimator.position, world.state.target_pos
        if rows is not None:
            estimate, target = estimate[rows], target[rows]
        error = np.empty(estimate.shape[:2])
        _kernels.estimate_errors(estimate, target, error)
        return error

    def reset_rows(self, world: TrackingWorld, rows: np.ndarray) -> None:
        """Start the scenario's own per-env state (the shaping potential) for new episodes."""
        if self.config.error_shaping > 0.0:
            world.state.shaping_potential[rows] = self._potential(self.estimate_error_km(world, rows))

    def _potential(self, error_km: np.ndarray) -> np.ndarray:
        floor = self.config.shaping_error_floor_m / 1000.0
        return -self.config.error_shaping * np.log(np.maximum(error_km, floor) / floor).sum(axis=-1)

    def reward(self, world: TrackingWorld, error: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Shared reward [B] and termination flags [B] of the step just taken: the paper's (eqs. 6-8),
        the public code's, or ``log_error`` (the log of d_max over the tracking error, with eq. 8's terminal tests).
        With ``terminal_ends_episode`` off, the terminal penalties are paid but no episode terminates.

        ``error`` is ``estimate_error_km(world)`` of this step. With ``rows``, only those envs
        stepped: the others get reward 0 and no termination, and keep their shaping potential.
        """
        cfg, s, est = self.config, world.state, world.estimator
        reward = np.zeros(world.num_envs)
        terminated = np.zeros(world.num_envs, dtype=bool)
        stepped = world.all_rows if rows is None else rows
        sel = slice(None) if rows is None else rows  # a slice indexes without a copy
        if cfg.reward_form == "paper":
            _kernels.paper_reward(
                stepped, s.tracker_pos, est.position, est.has_estimate, error, cfg.reward_lambda,
                cfg.distance_threshold_km, cfg.error_threshold_m / 1000.0, cfg.max_distance_km,
                cfg.min_distance_km, cfg.tracker_collision_km, FAR_PENALTY, NEAR_PENALTY,
                TRACKER_COLLISION_PENALTY, reward, terminated,
            )  # fmt: skip
        elif cfg.reward_form == "log_error":
            _kernels.log_error_reward(
                stepped, s.tracker_pos, est.position, est.has_estimate, error, cfg.reward_error_floor_m / 1000.0,
                cfg.max_distance_km, cfg.min_distance_km, cfg.tracker_collision_km, FAR_PENALTY,
                NEAR_PENALTY, TRACKER_COLLISION_PENALTY, reward, terminated,
            )  # fmt: skip
        else:
            _kernels.reference_reward(
                stepped, s.tracker_pos, s.target_pos, s.in_range_origin, error, cfg.reward_lambda,
                cfg.distance_threshold_km, cfg.error_threshold_m / 1000.0, REFERENCE_ERROR_OFFSET_KM,
                REFERENCE_DISTANCE_OFFSET_KM, cfg.max_range_km or 0.0, cfg.max_distance_km,
                cfg.min_distance_km, cfg.tracker_collision_km, FAR_PENALTY, REFERENCE_OUT_OF_RANGE_PENALTY,
                NEAR_PENALTY, TRACKER_COLLISION_PENALTY, reward, terminated,
            )  # fmt: skip
        if not cfg.terminal_ends_episode:
            terminated[:] = False  # the penalties stay in the reward
        if cfg.error_shaping > 0.0:
            # F = gamma * Phi(s') - Phi(s), with Phi = 0 at a terminal state.
            potential = np.where(terminated[sel], 0.0, self._potential(error[sel]))
            reward[sel] += cfg.shaping_gamma * potential - s.shaping_potential[sel]
            s.shaping_potential[sel] = potential
        return reward, terminated

    def terminal_tests(self, world: TrackingWorld) -> np.ndarray | None:
        """Which of eq. 8's terminal tests hold now, per env [B, 3] bool, columns ``TERMINAL_TESTS``
        (what ends an episode under the ``paper`` and ``log_error`` rewards); None under the
        ``reference`` reward, whose tests are the public code's (true distances, a two-stage range rule)."""
        if self.config.reward_form == "reference":
            return None
        cfg, est = self.config, world.estimator
        out = np.empty((world.num_envs, len(TERMINAL_TESTS)), dtype=bool)
        _kernels.terminal_tests(
            world.state.tracker_pos, est.position, est.has_estimate, cfg.max_distance_km, cfg.min_distance_km,
            cfg.tracker_collision_km, out,
        )  # fmt: skip
        return out

    def info(self, world: TrackingWorld, error: np.ndarray) -> dict[str, np.ndarray]:
        """Per-env arrays that evaluation reads (the policy sees only the observation)."""
        est = world.estimator
        return {
            "estimate": est.position.copy(),  # [B, M, 2] km
            "velocity": est.velocity.copy(),  # [B, M, 2] km per step (zeros for the LS)
            "target": world.state.target_pos.copy(),  # [B, M, 2] km
            "error_m": 1000.0 * error,  # [B, M]
            "num_points": est.num_points(),  # [B, M]
            "has_estimate": est.has_estimate.copy(),  # [B, M]
            "degenerate": est.degenerate.copy(),  # [B, M]
            "range_km": world.state.ranges.copy(),  # [B, N, M], -1 where missing
        }
