"""rostrack_mpe: the range-only underwater target tracking world (MPE2-style, batched).

Importing the package registers ``rostrack/tracking-v0`` with PettingZoo, so
``pettingzoo.make("parallel", "rostrack/tracking-v0")`` and ``make("aec", ...)`` work, and the
single-tracker Gymnasium face as ``gymnasium.make("rostrack/Tracking-v0")``.
"""

import gymnasium
from pettingzoo import aec_registry, parallel_registry, register

from rostrack_mpe.config import TrackingConfig

ENV_ID = "rostrack/tracking-v0"
GYM_ENV_ID = "rostrack/Tracking-v0"  # the single-tracker Gymnasium face

if ENV_ID not in parallel_registry:
    register("parallel", ENV_ID, entry_point="rostrack_mpe.tracking_v0:parallel_env", max_cycles=200)
if ENV_ID not in aec_registry:
    register("aec", ENV_ID, entry_point="rostrack_mpe.tracking_v0:env", max_cycles=200)

if GYM_ENV_ID not in gymnasium.registry:
    # No max_episode_steps here, on purpose: gymnasium.make would add a TimeLimit of that fixed
    # length, a second truncation that disagrees with the env's own once max_cycles is overridden.
    # The made env's spec.max_episode_steps is its max_cycles instead (TrackingGymEnv.spec).
    gymnasium.register(GYM_ENV_ID, entry_point="rostrack_mpe.gym_env:TrackingGymEnv", max_episode_steps=None)

__all__ = ["ENV_ID", "GYM_ENV_ID", "TrackingConfig"]
