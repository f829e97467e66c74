"""Batched least-squares range-only target estimator (paper section III-E).

Each range z_i measured from observer (x_i, y_i) gives one row of the unconstrained LS

    [2 x_i, 2 y_i, -1] . [qx, qy, |q|^2] = x_i^2 + y_i^2 - z_i^2.

Eliminating the free third parameter (Frisch-Waugh) leaves the 2x2 system
``2 Cov(p) q = Cov(p, b)`` with b_i = x_i^2 + y_i^2 - z_i^2, whose covariances come from nine
running sums per (env, target). A sliding window adds the new row and subtracts the one that
leaves, so one update costs O(1) whatever the window length; once per lap of the window the sums
are rebuilt from the stored rows, so rounding cannot drift. Coordinates are stored relative to a
per-episode origin, which keeps the sums well conditioned (the LS solution is translation
equivariant, so the answer is unchanged).

Degenerate geometry never yields NaN, inf or an 80 km estimate: when the observers are nearly
collinear (isotropy ``4 det Cov / trace Cov^2`` below ``min_isotropy``) or the solution lies
implausibly far from the newest observer (beyond twice its range plus 100 m), the previous
estimate is kept and ``degenerate`` is raised.

``BatchedLeastSquares`` is the arithmetic state (also used by the EKF for its first fix);
``LeastSquaresEstimator`` is the world's ``Estimator`` over it (``TrackingConfig.estimator="ls"``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rostrack_mpe.estimators.base import Estimator, public_arrays

MIN_POINTS = 4  # the estimator needs at least 4 ranges (section III-E; public code `numpoints > 3`)
PLAUSIBLE_RANGE_FACTOR = 2.0
PLAUSIBLE_MARGIN_KM = 0.1

# Running-sum slots of the normal equations (the module docstring explains the algebra).
_N, _X, _Y, _XX, _XY, _YY, _B, _XB, _YB = range(9)


class BatchedLeastSquares:
    """Sliding-window LS over the last ``window`` valid ranges of each (env, target)."""

    def __init__(self, num_envs: int, num_targets: int, window: int | None, min_isotropy: float):
        self.window = window
        self.min_isotropy = min_isotropy
        shape = (num_envs, num_targets)
        self.sums = np.zeros(shape + (9,))
        self.origin = np.zeros(shape + (2,))
        self.total_points = np.zeros(shape, dtype=np.int64)
        self.last_observer = np.zeros(shape + (2,))
        self.last_range = np.zeros(shape)
        self.estimate = np.zeros(shape + (2,))
        self.has_estimate = np.zeros(shape, dtype=bool)
        self.degenerate = np.zeros(shape, dtype=bool)
        # Stored rows (x, y, z) relative to the origin: a ring of `window` per (env, target).
        self.stored_rows = np.zeros(shape + (window or 0, 3))
        self._envs = np.arange(num_envs)

    @property
    def kernel_window(self) -> int:
        """The window as the kernels take it: 0 keeps every point."""
        return self.window or 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The live state arrays (for get_state/set_state)."""
        return public_arrays(self)

    def num_points(self, sel=slice(None)) -> np.ndarray:
        """Points currently in the LS window, per (env, target) (a new array)."""
        total = self.total_points[sel]
        return total.copy() if self.window is None else np.minimum(total, self.window)

    def reset_rows(self, rows: np.ndarray, origin: np.ndarray) -> None:
        """Forget everything for the envs in ``rows``; ``origin`` is [len(rows), 2] km."""
        ls_reset(
            np.asarray(rows, dtype=np.int64), np.asarray(origin, dtype=np.float64), self.sums, self.origin,
            self.total_points, self.has_estimate, self.degenerate, self.estimate,
        )  # fmt: skip

    def add(self, sel, observer: np.ndarray, ranges: np.ndarray, valid: np.ndarray) -> None:
        """Add one range per (env, target) of the envs ``sel`` (a slice or index array).

        ``observer`` is [R, 2] km (one observer for all targets), ``ranges`` and ``valid`` [R, M];
        invalid entries add nothing.
        """
        ls_add_rows(
            self._envs[sel], np.asarray(observer, dtype=np.float64), np.asarray(ranges, dtype=np.float64),
            np.asarray(valid, dtype=bool), self.sums, self.origin, self.stored_rows, self.total_points,
            self.last_observer, self.last_range, self.kernel_window,
        )  # fmt: skip

    def solve(self, sel, fallback: np.ndarray) -> None:
        """Update the estimates of envs ``sel``; ``fallback`` [R, 2] is used before any estimate."""
        ls_solve_rows(
            self._envs[sel], np.asarray(fallback, dtype=np.float64), self.sums, self.origin,
            self.total_points, self.last_observer, self.last_range, self.kernel_window, self.estimate,
            self.has_estimate, self.degenerate, self.min_isotropy, MIN_POINTS, PLAUSIBLE_RANGE_FACTOR,
            PLAUSIBLE_MARGIN_KM,
        )  # fmt: skip

    def update(self, rows: np.ndarray, observers: np.ndarray, ranges: np.ndarray) -> None:
        """Add every valid range of ``rows`` (observers [B, N, 2], ranges [B, N, M]) and solve;
        tracker 0's position is the fallback before the first estimate."""
        ls_update(
            rows, observers, ranges, self.sums, self.origin, self.stored_rows, self.total_points,
            self.last_observer, self.last_range, self.kernel_window, self.estimate, self.has_estimate,
            self.degenerate, self.min_isotropy, MIN_POINTS, PLAUSIBLE_RANGE_FACTOR, PLAUSIBLE_MARGIN_KM,
        )  # fmt: skip

    def covariance(self, range_std_km: float) -> np.ndarray:
        """First-order covariance of the LS solution [B, M, 2, 2] km^2 (a new array).

        With b_i = x_i^2 + y_i^2 - z_i^2 perturbed by -2 z_i eps_i, the solution of
        2 Cov(p) q = Cov(p, b) moves by sigma^2 mean(z^2) / n * Cov(p)^-1. Zero before an estimate.
        """
        s = self.sums
        n = np.maximum(s[..., _N], 1.0)
        mx, my = s[..., _X] / n, s[..., _Y] / n
        cxx = s[..., _XX] / n - mx * mx
        cxy = s[..., _XY] / n - mx * my
        cyy = s[..., _YY] / n - my * my
        det = cxx * cyy - cxy * cxy
        mean_z2 = np.maximum((s[..., _XX] + s[..., _YY] - s[..., _B]) / n, 0.0)
        scale = np.where(self.has_estimate & (det > 0.0), range_std_km**2 * mean_z2 / n / np.where(det > 0.0, det, 1.0), 0.0)
        cov = np.empty(s.shape[:-1] + (2, 2))
        cov[..., 0, 0] = scale * cyy
        cov[..., 1, 1] = scale * cxx
        cov[..., 0, 1] = cov[..., 1, 0] = -scale * cxy
        return cov


class LeastSquaresEstimator(Estimator):
    """The paper's estimator as the world's ``Estimator``: the LS over the last ``ls_window`` ranges
    of all trackers (a static target: no velocity)."""

    name = "ls"

    def __init__(self, config, num_envs: int):
        super().__init__(config, num_envs)
        self.ls = BatchedLeastSquares(num_envs, config.num_targets, config.ls_window, config.ls_min_isotropy)
        # The interface's arrays are the LS's own, so nothing is copied per step.
        self.position, self.has_estimate, self.degenerate = self.ls.estimate, self.ls.has_estimate, self.ls.degenerate

    def reset_rows(self, rows, origin, rngs) -> None:
        self.ls.reset_rows(rows, origin)

    def update(self, rows, observers, ranges) -> None:
        self.ls.update(rows, observers, ranges)

    def covariance(self) -> np.ndarray:
        return self.ls.covariance(self.config.range_noise_m / 1000.0)

    def num_points(self) -> np.ndarray:
        return self.ls.num_points()

    def state_arrays(self) -> dict[str, np.ndarray]:
        return self.ls.arrays()


# --------------------------------------------------------------------------- kernels
@njit(cache=True)
def ls_reset(rows, origin, sums, ls_origin, total_points, has_estimate, degenerate, estimate):
    """Forget rows ``rows`` (one call instead of a numpy assignment per array: a reset of one row
    is otherwise most of its cost); every target's origin and estimate at ``origin[i]``."""
    for i in range(rows.shape[0]):
        b = rows[i]
        for m in range(sums.shape[1]):
            sums[b, m] = 0.0
            total_points[b, m] = 0
            has_estimate[b, m] = degenerate[b, m] = False
            for k in range(2):
                ls_origin[b, m, k] = estimate[b, m, k] = origin[i, k]


@njit(cache=True)
def ls_update(
    rows, observers, ranges, sums, origin, stored, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Every valid range of the given rows (tracker by tracker), then one solve per target."""
    num_trackers, num_targets = ranges.shape[1], ranges.shape[2]
    for i in range(rows.shape[0]):
        b = rows[i]
        for n in range(num_trackers):
            for m in range(num_targets):
                z = ranges[b, n, m]
                if z >= 0.0:
                    # Every tracker's range feeds the target's one estimator (cooperative LS).
                    _ls_add(b, m, observers[b, n, 0], observers[b, n, 1], z, sums, origin, stored,
                            total_points, last_observer, last_range, window)  # fmt: skip
        for m in range(num_targets):
            _ls_solve(
                b, m, observers[b, 0, 0], observers[b, 0, 1], sums, origin, total_points, last_observer,
                last_range, window, estimate, has_estimate, degenerate, min_isotropy, min_points,
                plausible_factor, plausible_margin,
            )  # fmt: skip


@njit(cache=True)
def _row_terms_into(s, sign, x, y, z):
    b = x * x + y * y - z * z
    s[_N] += sign
    s[_X] += sign * x
    s[_Y] += sign * y
    s[_XX] += sign * x * x
    s[_XY] += sign * x * y
    s[_YY] += sign * y * y
    s[_B] += sign * b
    s[_XB] += sign * x * b
    s[_YB] += sign * y * b


@njit(cache=True)
def _ls_add(b, m, ox, oy, z, sums, origin, stored, total_points, last_observer, last_range, window):
    """Add one range to the running sums; slide the window; rebuild the sums once per lap."""
    x = ox - origin[b, m, 0]
    y = oy - origin[b, m, 1]
    s = sums[b, m]
    _row_terms_into(s, 1.0, x, y, z)
    total = total_points[b, m]
    if window > 0:
        slot = total % window
        if total >= window:
            _row_terms_into(s, -1.0, stored[b, m, slot, 0], stored[b, m, slot, 1], stored[b, m, slot, 2])
        stored[b, m, slot, 0] = x
        stored[b, m, slot, 1] = y
        stored[b, m, slot, 2] = z
    total += 1
    total_points[b, m] = total
    last_observer[b, m, 0] = ox
    last_observer[b, m, 1] = oy
    last_range[b, m] = z
    if window > 0 and total % window == 0:
        # A full lap of the ring: recompute the sums exactly so add/subtract rounding cannot drift.
        for j in range(9):
            s[j] = 0.0
        for w in range(window):
            _row_terms_into(s, 1.0, stored[b, m, w, 0], stored[b, m, w, 1], stored[b, m, w, 2])


@njit(cache=True)
def _ls_solve(
    b, m, fallback_x, fallback_y, sums, origin, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Solve 2 Cov(p) q = Cov(p, b); keep the previous estimate when the geometry is degenerate."""
    total = total_points[b, m]
    points = total if window <= 0 else min(total, window)
    good = False
    if points >= min_points:
        s = sums[b, m]
        n = s[_N]
        mx, my, mb = s[_X] / n, s[_Y] / n, s[_B] / n
        cxx = s[_XX] / n - mx * mx
        cxy = s[_XY] / n - mx * my
        cyy = s[_YY] / n - my * my
        cxb = s[_XB] / n - mx * mb
        cyb = s[_YB] / n - my * mb
        det = cxx * cyy - cxy * cxy
        trace = cxx + cyy
        # 4 det / trace^2 is 1 for observers spread evenly in all directions, 0 for collinear ones.
        if trace > 0.0 and det > 0.0 and 4.0 * det / (trace * trace) >= min_isotropy:
            qx = 0.5 * (cyy * cxb - cxy * cyb) / det + origin[b, m, 0]
            qy = 0.5 * (cxx * cyb - cxy * cxb) / det + origin[b, m, 1]
            dx = qx - last_observer[b, m, 0]
            dy = qy - last_observer[b, m, 1]
            # The target lies at range z from the newest observer: a solution far beyond is wrong.
            if math.sqrt(dx * dx + dy * dy) <= plausible_factor * last_range[b, m] + plausible_margin:
                estimate[b, m, 0] = qx
                estimate[b, m, 1] = qy
                has_estimate[b, m] = True
                good = True
        degenerate[b, m] = not good
    else:
        degenerate[b, m] = False
    if not good and not has_estimate[b, m]:
        # Before the first estimate, q_hat is the tracker's own position (section III-E).
        estimate[b, m, 0] = fallback_x
        estimate[b, m, 1] = fallback_y


@njit(cache=True)
def ls_add_rows(
    rows, observer, ranges, valid, sums, origin, stored, total_points, last_observer, last_range, window,
):  # fmt: skip
    """Add one range per (row, target) where ``valid``; ``observer`` [R, 2], ``ranges`` [R, M]."""
    for i in range(rows.shape[0]):
        for m in range(ranges.shape[1]):
            if valid[i, m]:
                _ls_add(rows[i], m, observer[i, 0], observer[i, 1], ranges[i, m], sums, origin, stored,
                        total_points, last_observer, last_range, window)  # fmt: skip


@njit(cache=True)
def ls_solve_rows(
    rows, fallback, sums, origin, total_points, last_observer, last_range, window,
    estimate, has_estimate, degenerate, min_isotropy, min_points, plausible_factor, plausible_margin,
):  # fmt: skip
    """Solve every target of the given rows; ``fallback`` [R, 2] is used before any estimate."""
    for i in range(rows.shape[0]):
        for m in range(sums.shape[1]):
            _ls_solve(rows[i], m, fallback[i, 0], fallback[i, 1], sums, origin, total_points, last_observer,
                      last_range, window, estimate, has_estimate, degenerate, min_isotropy, min_points,
                      plausible_factor, plausible_margin)  # fmt: skip
