"""Extended Kalman filter for a moving target from ranges (``TrackingConfig.estimator="ekf"``).

Model, per (env, target), in world units (km, steps):

- state ``s = [x, y, vx, vy, beta]``: position, velocity and the range scale error ``beta``.
  Position and velocity are nearly constant velocity: ``s' = F s + G w`` with
  ``F = [[I, I], [0, I]]`` and a white acceleration ``w ~ N(0, a^2 I)`` per step, ``G = [I/2, I]``
  (the discrete white-noise-acceleration model, Bar-Shalom et al. 2001, section 6.3.2), where
  ``a = filter_accel_mps2 * dt^2 / 1000`` km per step^2 (``TrackingConfig.filter_accel_mps2``); ``beta`` is constant (prior std
  ``SCALE_PRIOR_STD``). The scale is in the state because the world's ranges carry a systematic
  +1% sound-speed error (paper section V-A): 1.1 m on a 110 m circle, which a filter that trusts
  1 m ranges would otherwise absorb into a wandering position;
- measurement: the planar range ``z = (1 + beta) |p - o| + v`` from an observer ``o``,
  ``v ~ N(0, r^2)`` with ``r = filter_range_std_km``, linearised at the prediction. (The world
  scales the slant range; for the planar range the scale is the same to first order in
  depth^2 / range^2.)

Every tracker's range of the target is applied in one step as sequential scalar updates (the
exact fused update for independent range noises), in Joseph form so P stays symmetric positive
semi-definite. The filter starts from the first LS fix (a short LS over the last ``INIT_WINDOW``
ranges, the paper's estimator, run alongside) with zero velocity and the covariance
``diag(INIT_POSITION_STD_KM^2, ., filter_speed_std^2, ., SCALE_PRIOR_STD^2)``. An update whose normalised innovation
exceeds ``GATE_SIGMAS`` is skipped (``degenerate`` for that step); after ``MAX_GATED_STEPS`` steps
in a row whose every range was gated, the filter has lost the target and restarts from the current
LS fix (restarting beat widening the covariance of the lost track on the medium preset: 20% of
tracks lost against 68%, 200 episodes circling the true target). Before the first fix ``position`` is tracker 0's position, as for the LS.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rostrack_mpe.estimators.base import Estimator
from rostrack_mpe.estimators.ls import BatchedLeastSquares

INIT_WINDOW = 10  # ranges of the LS that gives the first fix and a restart: 5 minutes
INIT_POSITION_STD_KM = 0.05  # std of the first fix; a 4-range LS fix is typically 5-50 m off
SCALE_PRIOR_STD = 0.02  # prior std of the range scale error beta (the world's is +0.01)
STATE_SIZE = 5
# Manoeuvres: the normalised innovation squared (NIS, 1 on average while the model fits) is
# smoothed over steps; above NIS_THRESHOLD the white acceleration of the next prediction is scaled
# by sqrt(NIS / NIS_THRESHOLD), up to MAX_ACCEL_BOOST, so the filter widens while a target turns
# and keeps the modelled noise (a consistent filter) on straight legs.
NIS_SMOOTHING = 0.7  # weight of the previous smoothed NIS
NIS_THRESHOLD = 3.0  # a smoothed NIS of 1 fluctuates by about 0.6 at this smoothing
MAX_ACCEL_BOOST = 30.0
GATE_SIGMAS = 5.0  # innovations beyond this many predicted stds are outliers
MAX_GATED_STEPS = 3  # this many steps with every range gated: the track is lost; restart


class ExtendedKalmanFilter(Estimator):
    """Nearly-constant-velocity EKF per (env, target), fusing every tracker's range each step."""

    name = "ekf"
    has_velocity = True

    def __init__(self, config, num_envs: int):
        super().__init__(config, num_envs)
        shape = (num_envs, config.num_targets)
        window = INIT_WINDOW if config.ls_window is None else min(config.ls_window, INIT_WINDOW)
        self.fix = BatchedLeastSquares(num_envs, config.num_targets, window, config.ls_min_isotropy)
        self.mean = np.zeros(shape + (STATE_SIZE,))
        self.cov = np.zeros(shape + (STATE_SIZE, STATE_SIZE))
        self.active = np.zeros(shape, dtype=bool)
        self.gated_steps = np.zeros(shape, dtype=np.int64)
        self.nis = np.ones(shape)  # smoothed normalised innovation squared
        self.ranges_used = np.zeros(shape, dtype=np.int64)
        self._accel = config.filter_accel_mps2 * config.dt_s**2 / 1000.0
        self._speed_std = config.filter_speed_std_mps * config.dt_s / 1000.0

    def reset_rows(self, rows, origin, rngs) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        self.fix.reset_rows(rows, origin)
        ekf_reset(
            rows, np.asarray(origin, dtype=np.float64), self.active, self.gated_steps, self.nis, self.ranges_used,
            self.mean, self.cov, self.position, self.velocity, self.has_estimate, self.degenerate,
        )  # fmt: skip

    def update(self, rows, observers, ranges) -> None:
        self.fix.update(rows, observers, ranges)
        ekf_update(
            rows, observers, ranges, self.fix.estimate, self.fix.has_estimate, self.mean, self.cov, self.active,
            self.gated_steps, self.nis, self.ranges_used, self.position, self.velocity, self.has_estimate, self.degenerate,
            self._accel, self.config.filter_range_std_km**2, INIT_POSITION_STD_KM**2, self._speed_std**2,
            SCALE_PRIOR_STD**2, GATE_SIGMAS**2, MAX_GATED_STEPS, NIS_SMOOTHING, NIS_THRESHOLD,
            MAX_ACCEL_BOOST,
        )  # fmt: skip

    def covariance(self) -> np.ndarray:
        return self.cov[..., :2, :2].copy()

    def num_points(self) -> np.ndarray:
        return self.ranges_used.copy()

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {
            **{f"fix_{k}": v for k, v in self.fix.arrays().items()},
            **super().state_arrays(),
        }


# --------------------------------------------------------------------------- kernels
@njit(cache=True)
def ekf_reset(rows, origin, active, gated_steps, nis, ranges_used, mean, cov, position, velocity, has_estimate, degenerate):
    """Forget rows ``rows``: no filter, the estimate at ``origin[i]`` (in one call: a reset of one
    row is otherwise mostly numpy's per-assignment overhead)."""
    for i in range(rows.shape[0]):
        b = rows[i]
        for m in range(active.shape[1]):
            active[b, m] = has_estimate[b, m] = degenerate[b, m] = False
            gated_steps[b, m] = ranges_used[b, m] = 0
            nis[b, m] = 1.0
            mean[b, m] = 0.0
            cov[b, m] = 0.0
            for k in range(2):
                position[b, m, k] = origin[i, k]
                velocity[b, m, k] = 0.0


@njit(cache=True)
def _start(mean, cov, b, m, x, y, pos_var, vel_var, scale_var):
    """Mean at (x, y) with zero velocity and scale error, and a diagonal covariance."""
    size = mean.shape[2]
    for i in range(size):
        mean[b, m, i] = 0.0
        for j in range(size):
            cov[b, m, i, j] = 0.0
    mean[b, m, 0] = x
    mean[b, m, 1] = y
    cov[b, m, 0, 0] = pos_var
    cov[b, m, 1, 1] = pos_var
    cov[b, m, 2, 2] = vel_var
    cov[b, m, 3, 3] = vel_var
    cov[b, m, 4, 4] = scale_var


@njit(cache=True)
def _predict(mean, cov, b, m, accel):
    """s' = F s, P' = F P F^T + a^2 G G^T (one step, per axis [pos, vel]; beta is constant)."""
    s = mean[b, m]
    s[0] += s[2]
    s[1] += s[3]
    p = cov[b, m]
    size = s.shape[0]
    # F P F^T with F = [[I, I, 0], [0, I, 0], [0, 0, 1]]: rows then columns 0/1 gain rows/columns 2/3.
    for j in range(size):
        p[0, j] += p[2, j]
        p[1, j] += p[3, j]
    for i in range(size):
        p[i, 0] += p[i, 2]
        p[i, 1] += p[i, 3]
    q = accel * accel
    for axis in range(2):
        p[axis, axis] += 0.25 * q
        p[axis, axis + 2] += 0.5 * q
        p[axis + 2, axis] += 0.5 * q
        p[axis + 2, axis + 2] += q


@njit(cache=True)
def _range_update(mean, cov, b, m, ox, oy, z, r_var, gate_sq):
    """Scalar EKF update with the planar range z from (ox, oy); returns the NIS of the range
    (negative if the geometry is singular). The update is skipped if the NIS exceeds ``gate_sq``."""
    s = mean[b, m]
    p = cov[b, m]
    size = s.shape[0]
    dx = s[0] - ox
    dy = s[1] - oy
    distance = math.sqrt(dx * dx + dy * dy)
    if distance < 1e-9:
        return -1.0
    scale = 1.0 + s[4]
    hx = scale * dx / distance  # H = [d h / d x, d h / d y, 0, 0, d h / d beta]
    hy = scale * dy / distance
    ph = np.empty(size)  # P H^T
    for i in range(size):
        ph[i] = p[i, 0] * hx + p[i, 1] * hy + p[i, 4] * distance
    innovation_var = hx * ph[0] + hy * ph[1] + distance * ph[4] + r_var
    innovation = z - scale * distance
    nis = innovation * innovation / innovation_var
    if nis > gate_sq:
        return nis
    gain = ph / innovation_var
    for i in range(size):
        s[i] += gain[i] * innovation
    # Joseph form P = (I - K H) P (I - K H)^T + K r K^T, with H P = ph^T.
    for i in range(size):
        for j in range(size):
            p[i, j] = p[i, j] - gain[i] * ph[j] - ph[i] * gain[j] + gain[i] * gain[j] * innovation_var
    return nis


@njit(cache=True)
def ekf_update(
    rows, observers, ranges, fix_estimate, fix_has_estimate, mean, cov, active, gated_steps, smoothed_nis,
    ranges_used, position, velocity, has_estimate, degenerate, accel, r_var, init_pos_var, init_vel_var,
    init_scale_var, gate_sq, max_gated, nis_smoothing, nis_threshold, max_boost,
):  # fmt: skip
    """Predict and update every target of the given rows; start or restart from the LS fix."""
    num_trackers, num_targets = ranges.shape[1], ranges.shape[2]
    for i in range(rows.shape[0]):
        b = rows[i]
        for m in range(num_targets):
            lost = False
            if active[b, m]:
                boost = min(math.sqrt(max(smoothed_nis[b, m] / nis_threshold, 1.0)), max_boost)
                _predict(mean, cov, b, m, accel * boost)
                measured = 0
                used = 0
                nis_sum = 0.0
                for n in range(num_trackers):
                    z = ranges[b, n, m]
                    if z >= 0.0:
                        nis = _range_update(mean, cov, b, m, observers[b, n, 0], observers[b, n, 1], z, r_var, gate_sq)
                        if nis >= 0.0:
                            measured += 1
                            nis_sum += min(nis, max_boost * max_boost)
                            if nis <= gate_sq:
                                used += 1
                if measured > 0:
                    smoothed_nis[b, m] = nis_smoothing * smoothed_nis[b, m] + (1.0 - nis_smoothing) * nis_sum / measured
                ranges_used[b, m] += used
                degenerate[b, m] = used < measured
                if measured > 0 and used == 0:
                    gated_steps[b, m] += 1
                elif used > 0:
                    gated_steps[b, m] = 0
                lost = gated_steps[b, m] >= max_gated
            if (not active[b, m] or lost) and fix_has_estimate[b, m]:
                _start(mean, cov, b, m, fix_estimate[b, m, 0], fix_estimate[b, m, 1], init_pos_var, init_vel_var,
                       init_scale_var)  # fmt: skip
                active[b, m] = True
                gated_steps[b, m] = 0
                smoothed_nis[b, m] = 1.0
                has_estimate[b, m] = True
            if active[b, m]:
                position[b, m, 0] = mean[b, m, 0]
                position[b, m, 1] = mean[b, m, 1]
                velocity[b, m, 0] = mean[b, m, 2]
                velocity[b, m, 1] = mean[b, m, 3]
            else:
                # Before the first fix: the LS fallback, tracker 0's position (paper section III-E).
                position[b, m, 0] = fix_estimate[b, m, 0]
                position[b, m, 1] = fix_estimate[b, m, 1]
