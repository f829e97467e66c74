"""What the trackers observe and are rewarded for (paper sections III-F and III-G), over a batch.

The scenario reads a ``TrackingWorld`` and never changes its physics. Shapes: B envs, N trackers,
M targets. Rewards are shared: every tracker of an env receives the same value.
"""

from __future__ import annotations

import numpy as np

from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.core import TrackingWorld

# Constants of the public code's reward (reference section 1.11), used by reward_form="reference".
REFERENCE_ERROR_OFFSET_KM = 0.004
REFERENCE_DISTANCE_OFFSET_KM = 0.7
REFERENCE_OUT_OF_RANGE_PENALTY = 0.1
FAR_PENALTY = 100.0  # r_terminal for d_hat > d_max (eq. 8)
NEAR_PENALTY = 1.0  # r_terminal for d_hat < d_min (eq. 8)
TRACKER_COLLISION_PENALTY = 10.0  # two trackers closer than tracker_collision_km (public code)


class TrackingScenario:
    """Observation, reward, termination and info of the range-only tracking task."""

    def __init__(self, config: TrackingConfig):
        self.config = config
        n = config.num_trackers
        # For tracker i, the indices of the other trackers in order (p_k - p_i for k != i).
        self._others = np.array([[k for k in range(n) if k != i] for i in range(n)], dtype=np.int64)
        self._pairs = np.triu_indices(n, k=1)

    # --- observation (section III-F)
    def observe(self, world: TrackingWorld) -> np.ndarray:
        """Per-tracker observations, float32 [B, N, obs_dim]."""
        cfg, s, est = self.config, world.state, world.estimator
        p = s.tracker_pos
        b, n = p.shape[:2]
        heading = np.stack((np.cos(s.heading), np.sin(s.heading)), axis=-1)
        # p - q_hat per target; zero while a target has no estimate (q_hat is the tracker itself).
        to_estimate = p[:, :, None, :] - est.estimate[:, None, :, :]
        to_estimate *= est.has_estimate[:, None, :, None]
        if n > 1:
            others = p[:, self._others, :] - p[:, :, None, :]
            others = others.reshape(b, n, -1)
        else:
            others = np.zeros((b, n, 0))
        if cfg.observation_layout == "paper":
            # o = [p, v, p - q_hat_j, p_k - p, z_j]; v in m/s.
            parts = (p, cfg.speed_mps * heading, to_estimate.reshape(b, n, -1), others, s.ranges)
        else:
            # The public code's later layout: [v (km/s), p, q_hat - p, p_k - p, z, depth, origin].
            depth = np.broadcast_to(s.depth_km[:, None, :], s.ranges.shape)
            parts = (
                cfg.speed_mps / 1000.0 * heading,
                p,
                -to_estimate.reshape(b, n, -1),
                others,
                s.ranges,
                depth,
                s.in_range_origin,
            )
        return np.concatenate(parts, axis=-1).astype(np.float32)

    # --- reward and termination (eqs. 6-8)
    def reward(self, world: TrackingWorld) -> tuple[np.ndarray, np.ndarray]:
        """Shared reward [B] and termination flags [B] of the step just taken."""
        if self.config.reward_form == "paper":
            return self._paper_reward(world)
        return self._reference_reward(world)

    def estimate_error_km(self, world: TrackingWorld) -> np.ndarray:
        """||q_hat - q|| per target [B, M]; before an estimate, q_hat is tracker 0's position."""
        est = world.estimator.estimate
        delta = est - world.state.target_pos
        return np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)

    def _paper_reward(self, world: TrackingWorld) -> tuple[np.ndarray, np.ndarray]:
        cfg, s, est = self.config, world.state, world.estimator
        lam = cfg.reward_lambda
        error = self.estimate_error_km(world)
        r_e = np.where(error > cfg.error_threshold_m / 1000.0, lam * (0.5 - error), 1.0)
        d_hat = _distance(s.tracker_pos[:, :, None, :], est.estimate[:, None, :, :])  # [B, N, M]
        known = est.has_estimate  # d_hat is undefined until the first estimate
        nearest_tracker = d_hat.min(axis=1)  # [B, M]
        r_d = np.where(
            known, np.where(nearest_tracker > cfg.distance_threshold_km, lam * (0.5 - nearest_tracker), 1.0), 0.0
        )
        to_nearest_target = np.where(known[:, None, :], d_hat, np.inf).min(axis=2)  # [B, N]
        far = (np.isfinite(to_nearest_target) & (to_nearest_target > cfg.max_distance_km)).any(axis=1)
        near = (to_nearest_target < cfg.min_distance_km).any(axis=1)
        collided = self._tracker_collisions(world)
        reward = (r_e + r_d).sum(axis=1) - FAR_PENALTY * far - NEAR_PENALTY * near
        reward -= TRACKER_COLLISION_PENALTY * collided
        return reward, far | near | collided

    def _reference_reward(self, world: TrackingWorld) -> tuple[np.ndarray, np.ndarray]:
        """The public code's reward (reference section 1.11): true distances, summed over trackers."""
        cfg, s = self.config, world.state
        lam, n = cfg.reward_lambda, cfg.num_trackers
        error = self.estimate_error_km(world)
        r_e = np.where(error < cfg.error_threshold_m / 1000.0, 1.0, lam * (REFERENCE_ERROR_OFFSET_KM - error))
        d_true = _distance(s.tracker_pos[:, :, None, :], s.target_pos[:, None, :, :])  # [B, N, M]
        nearest_tracker = d_true.min(axis=1)
        r_d = np.where(
            nearest_tracker < cfg.distance_threshold_km, 1.0, lam * (REFERENCE_DISTANCE_OFFSET_KM - nearest_tracker)
        )
        # Every tracker's reward holds the per-target terms; the shared reward sums the trackers.
        reward = n * (r_e + r_d).sum(axis=1)
        d = d_true.min(axis=2)  # [B, N] each tracker to its nearest true target
        if cfg.max_range_km is None:
            lost = d > cfg.max_distance_km
            out_of_range = np.zeros_like(lost)
        else:
            beyond = d > cfg.max_range_km
            wandered = _distance(s.tracker_pos, s.in_range_origin) > 2.0 * cfg.max_range_km
            lost = beyond & wandered
            out_of_range = beyond & ~wandered
            s.in_range_origin[:] = np.where(beyond[..., None], s.in_range_origin, s.tracker_pos)
        near = d < cfg.min_distance_km
        collided = self._tracker_collisions(world)
        reward = reward - FAR_PENALTY * lost.sum(axis=1) - REFERENCE_OUT_OF_RANGE_PENALTY * out_of_range.sum(axis=1)
        reward = reward - NEAR_PENALTY * near.sum(axis=1) - TRACKER_COLLISION_PENALTY * collided
        return reward, lost.any(axis=1) | near.any(axis=1) | collided

    def _tracker_collisions(self, world: TrackingWorld) -> np.ndarray:
        if self.config.num_trackers < 2:
            return np.zeros(world.num_envs, dtype=bool)
        p = world.state.tracker_pos
        i, k = self._pairs
        return (_distance(p[:, i, :], p[:, k, :]) < self.config.tracker_collision_km).any(axis=1)

    # --- info (what evaluation reads; the policy sees only the observation)
    def info(self, world: TrackingWorld) -> dict[str, np.ndarray]:
        """Per-env arrays: estimates, true targets, errors (m), LS points, flags, ranges."""
        est = world.estimator
        return {
            "estimate": est.estimate.copy(),  # [B, M, 2] km
            "target": world.state.target_pos.copy(),  # [B, M, 2] km
            "error_m": 1000.0 * self.estimate_error_km(world),  # [B, M]
            "num_points": est.num_points().copy(),  # [B, M]
            "has_estimate": est.has_estimate.copy(),  # [B, M]
            "degenerate": est.degenerate.copy(),  # [B, M]
            "range_km": world.state.ranges.copy(),  # [B, N, M], -1 where missing
        }


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    delta = a - b
    return np.sqrt(delta[..., 0] ** 2 + delta[..., 1] ** 2)
