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
estimate is kept and ``degenerate`` is raised. The arithmetic itself is in ``_kernels.py``, shared
with the world's measurement step.
"""

from __future__ import annotations

import numpy as np

from rostrack_mpe import _kernels

MIN_POINTS = 4  # the estimator needs at least 4 ranges (section III-E; public code `numpoints > 3`)
PLAUSIBLE_RANGE_FACTOR = 2.0
PLAUSIBLE_MARGIN_KM = 0.1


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

    def num_points(self, sel=slice(None)) -> np.ndarray:
        """Points currently in the LS window, per (env, target) (a new array)."""
        total = self.total_points[sel]
        return total.copy() if self.window is None else np.minimum(total, self.window)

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

        ``observer`` is [R, 2] km (one observer for all targets), ``ranges`` and ``valid`` [R, M];
        invalid entries add nothing.
        """
        _kernels.ls_add_rows(
            self._envs[sel], np.asarray(observer, dtype=np.float64), np.asarray(ranges, dtype=np.float64),
            np.asarray(valid, dtype=bool), self.sums, self.origin, self.stored_rows, self.total_points,
            self.last_observer, self.last_range, self.kernel_window,
        )  # fmt: skip

    def solve(self, sel, fallback: np.ndarray) -> None:
        """Update the estimates of envs ``sel``; ``fallback`` [R, 2] is used before any estimate."""
        _kernels.ls_solve_rows(
            self._envs[sel], np.asarray(fallback, dtype=np.float64), self.sums, self.origin,
            self.total_points, self.last_observer, self.last_range, self.kernel_window, self.estimate,
            self.has_estimate, self.degenerate, self.min_isotropy, MIN_POINTS, PLAUSIBLE_RANGE_FACTOR,
            PLAUSIBLE_MARGIN_KM,
        )  # fmt: skip
