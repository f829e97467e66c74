"""Batched least-squares range-only target estimator (paper section III-E).

Each range z_i measured from observer (x_i, y_i) gives one row of the unconstrained LS

    [2 x_i, 2 y_i, -1] . [qx, qy, |q|^2] = x_i^2 + y_i^2 - z_i^2.

Eliminating the free third parameter (Frisch-Waugh) leaves the 2x2 system
``2 Cov(p) q = Cov(p, b)`` with b_i = x_i^2 + y_i^2 - z_i^2, whose covariances are built from nine
running sums per (env, target). A sliding window adds the new row and subtracts the one that
leaves, so one update costs O(1) whatever the window length; every ``window`` insertions the sums
are rebuilt from the stored rows so rounding cannot drift. Coordinates are stored relative to a
per-episode origin, which keeps the sums well conditioned (the LS solution is translation
equivariant, so the answer is unchanged).

Degenerate geometry (collinear observers, too few points, or a solution implausibly far from the
newest observer) never yields NaN, inf or an 80 km estimate: the previous estimate is kept and
the ``degenerate`` flag is raised.
"""

from __future__ import annotations

import numpy as np

MIN_POINTS = 4  # the estimator needs at least 4 ranges (section III-E; public code `numpoints > 3`)
# An estimate farther from the newest observer than 2 * range + 100 m cannot be right: the target
# lies at distance z from that observer.
_PLAUSIBLE_RANGE_FACTOR = 2.0
_PLAUSIBLE_MARGIN_KM = 0.1

# Indices into the running sums.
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
        # Stored rows (x, y, z) relative to the origin, a ring of `window` per (env, target).
        self.rows = np.zeros(shape + (window if window is not None else 0, 3))
        self._envs = np.arange(num_envs)
        self._env_index = self._envs[:, None]
        self._target_index = np.arange(num_targets)[None, :]

    def num_points(self, sel=slice(None)) -> np.ndarray:
        """Points currently in the LS window, per (env, target)."""
        total = self.total_points[sel]
        return total if self.window is None else np.minimum(total, self.window)

    def reset_rows(self, rows: np.ndarray, origin: np.ndarray) -> None:
        """Forget everything for the envs in ``rows``; ``origin`` is [len(rows), 2] km."""
        self.sums[rows] = 0.0
        self.origin[rows] = origin[:, None, :]
        self.total_points[rows] = 0
        self.has_estimate[rows] = False
        self.degenerate[rows] = False
        self.estimate[rows] = origin[:, None, :]

    def add(self, sel, observer: np.ndarray, ranges: np.ndarray, valid: np.ndarray) -> None:
        """Add one range per (env, target) of the envs ``sel`` (a slice or index array).

        ``observer`` is [R, 2] (one observer for all targets) in km, ``ranges`` and ``valid``
        are [R, M]; invalid entries add nothing.
        """
        rel = observer[:, None, :] - self.origin[sel]
        new = _row_terms(rel[..., 0], rel[..., 1], ranges)
        sums = self.sums[sel] + new * valid[..., None]
        total = self.total_points[sel]
        if self.window is not None:
            slot = total % self.window
            env = self._env_index[sel]
            old = self.rows[env, self._target_index, slot]
            leaving = valid & (total >= self.window)
            if leaving.any():
                sums -= _row_terms(old[..., 0], old[..., 1], old[..., 2]) * leaving[..., None]
            stacked = np.stack((rel[..., 0], rel[..., 1], ranges), axis=-1)
            self.rows[env, self._target_index, slot] = np.where(valid[..., None], stacked, old)
        total = total + valid
        self.total_points[sel] = total
        self.sums[sel] = sums
        self.last_observer[sel] = np.where(valid[..., None], observer[:, None, :], self.last_observer[sel])
        self.last_range[sel] = np.where(valid, ranges, self.last_range[sel])
        if self.window is not None:
            refresh = valid & (total % self.window == 0)
            if refresh.any():
                self._rebuild_sums(self._envs[sel][refresh.any(axis=1)])

    def _rebuild_sums(self, envs: np.ndarray) -> None:
        """Recompute the running sums of these envs from their stored rows (no drift)."""
        full = self.total_points[envs] >= self.window  # [K, M]
        stored = self.rows[envs]  # [K, M, W, 3]
        rebuilt = _row_terms(stored[..., 0], stored[..., 1], stored[..., 2]).sum(axis=2)
        self.sums[envs] = np.where(full[..., None], rebuilt, self.sums[envs])

    def solve(self, sel, fallback: np.ndarray) -> None:
        """Update the estimates of envs ``sel``; ``fallback`` [R, 2] is used before any estimate."""
        s = self.sums[sel]
        n = np.maximum(s[..., _N], 1.0)
        mx, my, mb = s[..., _X] / n, s[..., _Y] / n, s[..., _B] / n
        cxx = s[..., _XX] / n - mx * mx
        cxy = s[..., _XY] / n - mx * my
        cyy = s[..., _YY] / n - my * my
        cxb = s[..., _XB] / n - mx * mb
        cyb = s[..., _YB] / n - my * mb
        det = cxx * cyy - cxy * cxy
        trace = cxx + cyy
        enough = self.num_points(sel) >= MIN_POINTS
        # Singular geometry makes inf/NaN here; the comparisons below are False for them.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            isotropy = 4.0 * det / (trace * trace)
            qx = 0.5 * (cyy * cxb - cxy * cyb) / det
            qy = 0.5 * (cxx * cyb - cxy * cxb) / det
            solution = np.stack((qx, qy), axis=-1) + self.origin[sel]
            distance = np.linalg.norm(solution - self.last_observer[sel], axis=-1)
            limit = _PLAUSIBLE_RANGE_FACTOR * self.last_range[sel] + _PLAUSIBLE_MARGIN_KM
            plausible = distance <= limit
        good = enough & (isotropy >= self.min_isotropy) & plausible
        has_estimate = self.has_estimate[sel] | good
        keep_previous = np.where(has_estimate[..., None], self.estimate[sel], fallback[:, None, :])
        self.estimate[sel] = np.where(good[..., None], solution, keep_previous)
        self.has_estimate[sel] = has_estimate
        self.degenerate[sel] = enough & ~good


def _row_terms(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The nine running-sum terms of LS rows (x, y, z): [1, x, y, xx, xy, yy, b, xb, yb]."""
    b = x * x + y * y - z * z
    return np.stack((np.ones_like(x), x, y, x * x, x * y, y * y, b, x * b, y * b), axis=-1)
