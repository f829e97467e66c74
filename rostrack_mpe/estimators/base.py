"""The interface every target estimator of the world implements.

An estimator keeps, per (env, target), a belief about the target built from the planar ranges the
trackers measure. The world calls it twice per episode row: ``reset_rows`` when an episode starts
(before the first range) and ``update`` after every measurement (step 0 at reset, then every
step), with the ranges of *all* trackers to every target at once, so a filter fuses the team's
ranges of one target in one update. Everything else reads its arrays:

- ``position`` [B, M, 2] km: the estimate (tracker 0's position until ``has_estimate``, so the
  error before the first estimate is the distance to the target, as in the paper, section III-E);
- ``velocity`` [B, M, 2] km per step: the estimated target velocity (zeros for a static model;
  ``has_velocity`` says whether the model has one);
- ``has_estimate`` [B, M] bool, ``degenerate`` [B, M] bool (this step's update could not be used:
  collinear LS geometry, a gated EKF innovation, collapsed particle weights);
- ``covariance()`` [B, M, 2, 2] km^2: the position uncertainty, for the renderer and observation
  (``display_samples`` optionally gives points to draw, e.g. particles);
- ``num_points()`` [B, M]: ranges the estimate currently rests on;
- ``state_arrays()``: the live arrays that define the estimator, which the vector env's
  ``get_state``/``set_state`` copy, so kill-and-resume is bit-identical.

Randomness: an estimator that needs it (the particle filter) keeps its own generator state in its
arrays and seeds it at ``reset_rows`` from the row's generator; a deterministic estimator draws
nothing, so it leaves every other random stream of the world unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

if TYPE_CHECKING:
    from rostrack_mpe.config import TrackingConfig


def public_arrays(obj: object) -> dict[str, np.ndarray]:
    """The numpy arrays among ``obj``'s attributes whose names do not start with an underscore."""
    return {k: v for k, v in vars(obj).items() if isinstance(v, np.ndarray) and not k.startswith("_")}


class Estimator:
    """Batched per-(env, target) estimator; see the module docstring for the contract."""

    name: ClassVar[str]
    has_velocity: ClassVar[bool] = False

    def __init__(self, config: TrackingConfig, num_envs: int):
        self.config = config
        self.num_envs = num_envs
        shape = (num_envs, config.num_targets)
        self.position = np.zeros(shape + (2,))
        self.velocity = np.zeros(shape + (2,))
        self.has_estimate = np.zeros(shape, dtype=bool)
        self.degenerate = np.zeros(shape, dtype=bool)

    def reset_rows(self, rows: np.ndarray, origin: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Forget the envs in ``rows``; ``origin`` [len(rows), 2] km is tracker 0's start."""
        raise NotImplementedError

    def update(self, rows: np.ndarray, observers: np.ndarray, ranges: np.ndarray) -> None:
        """One measurement of the envs ``rows``: ``observers`` [B, N, 2] km, ``ranges`` [B, N, M] km.

        A range below 0 (``_kernels.MISSING_RANGE``) was not measured: that is the validity mask.
        Filters predict one step before the update, except at the first measurement of an episode.
        """
        raise NotImplementedError

    def covariance(self) -> np.ndarray:
        """Position covariance [B, M, 2, 2] km^2 (a new array)."""
        raise NotImplementedError

    def num_points(self) -> np.ndarray:
        """Ranges the current estimate rests on, per (env, target) (a new array)."""
        raise NotImplementedError

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The live arrays that define this estimator (copied by ``get_state``, written by ``set_state``)."""
        return public_arrays(self)

    def display_samples(self, row: int, count: int) -> np.ndarray | None:
        """Up to ``count`` points per target [M, K, 2] km that picture the belief of env ``row``
        (a particle filter's particles), or None (the renderer then draws the covariance only)."""
        return None

    def spread_km(self) -> np.ndarray:
        """sqrt(trace of the position covariance) [B, M] km: one number for 'how unsure'."""
        cov = self.covariance()
        return np.sqrt(np.maximum(cov[..., 0, 0] + cov[..., 1, 1], 0.0))
