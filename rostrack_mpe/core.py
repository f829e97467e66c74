"""The physics of the tracking world, written once over a batch axis.

``WorldState`` holds every array with a leading batch axis B (``[B, N, ...]`` for trackers,
``[B, M, ...]`` for targets). ``TrackingWorld`` advances all B envs in one call: tracker kinematics
(paper eq. 2), target motion, range measurement (section III-D) and the estimator update (the
paper's LS, section III-E, or a tracking filter: ``rostrack_mpe.estimators``).
What the agents see and are rewarded for lives in ``scenario.py``; the PettingZoo and vector faces
are thin wrappers over one ``TrackingWorld``.

Randomness: each env row owns one ``numpy.random.Generator`` (the PettingZoo env's ``np_random``
for a batch of one). At reset a row draws its initial state and a block of per-step noise (the
``NoiseTape``) from its generator, and refills the block every ``NoiseTape.block`` steps, so the
step itself is pure array arithmetic and a row's trajectory depends only on its own seed, never on
B or on the other rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from rostrack_mpe.config import TARGET_PRESETS, TrackingConfig
from rostrack_mpe import _kernels
from rostrack_mpe.estimators import Estimator, estimator_class

_MOTION_CODES = {
    "static": _kernels.MOTION_STATIC,
    "constant_velocity": _kernels.MOTION_CONSTANT_VELOCITY,
    "random_heading": _kernels.MOTION_RANDOM_HEADING,
    "levy": _kernels.MOTION_LEVY,
}
# A target preset's heading change is a constant-rate turn spread over this many steps (2 minutes):
# a 90-degree turn at 0.5 m/s is then an acceleration of about 6.5 mm/s^2, a vessel-like manoeuvre
# rather than an instantaneous jump that no motion model could follow.
TURN_STEPS = 4
OTHER_TRACKER_MIN_DISTANCE_KM = 0.3
LEVY_BETA = 1.9  # Levy exponent of the public code's Mantegna walk (reference section 1.6)
LEVY_MAX_STEP = 5.0  # clip of the Mantegna step, in units of the target's speed times dt


@dataclass
class WorldState:
    """All dynamic state of B envs, in km, rad and steps."""

    tracker_pos: np.ndarray  # [B, N, 2]
    heading: np.ndarray  # [B, N]
    current: np.ndarray  # [B, 2] ocean-current drift per step
    target_pos: np.ndarray  # [B, M, 2]
    target_step: np.ndarray  # [B, M, 2] constant-velocity displacement per step
    target_speed: np.ndarray  # [B, M] displacement length per step for the random walks and presets
    target_heading: np.ndarray  # [B, M] course of a preset's manoeuvring target, rad
    target_turn_rate: np.ndarray  # [B, M] rad per step while a preset's target turns
    target_turn_left: np.ndarray  # [B, M] steps of the current turn still to fly
    target_countdown: np.ndarray  # [B, M] steps until a preset's target picks a new heading
    depth_km: np.ndarray  # [B, M]
    in_range_origin: np.ndarray  # [B, N, 2] last position within max range (reference layout)
    ranges: np.ndarray  # [B, N, M] planar ranges of the last measurement, _kernels.MISSING_RANGE if none
    step_count: np.ndarray  # [B] steps since reset
    shaping_potential: np.ndarray  # [B] potential of the reward shaping (scenario.py), 0 if unused

    @classmethod
    def zeros(cls, num_envs: int, num_trackers: int, num_targets: int) -> WorldState:
        b, n, m = num_envs, num_trackers, num_targets
        return cls(
            tracker_pos=np.zeros((b, n, 2)),
            heading=np.zeros((b, n)),
            current=np.zeros((b, 2)),
            target_pos=np.zeros((b, m, 2)),
            target_step=np.zeros((b, m, 2)),
            target_speed=np.zeros((b, m)),
            target_heading=np.zeros((b, m)),
            target_turn_rate=np.zeros((b, m)),
            target_turn_left=np.zeros((b, m), dtype=np.int64),
            target_countdown=np.zeros((b, m), dtype=np.int64),
            depth_km=np.zeros((b, m)),
            in_range_origin=np.zeros((b, n, 2)),
            ranges=np.zeros((b, n, m)),
            step_count=np.zeros(b, dtype=np.int64),
            shaping_potential=np.zeros(b),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class NoiseTape:
    """Per-row blocks of pre-drawn noise, so a step draws nothing from a generator.

    Streams the config does not use have a zero-length last axis and are never drawn.
    """

    block_limit = 256

    def __init__(self, config: TrackingConfig, num_envs: int):
        self.config = config
        self.block = min(config.max_cycles + 1, self.block_limit)
        b, k, n, m = num_envs, self.block, config.num_trackers, config.num_targets
        walks = config.target_motion in ("random_heading", "levy") or config.target_preset is not None
        self.range_noise = np.zeros((b, k, n, m))
        self.dropout = np.zeros((b, k, n, m if config.range_dropout > 0 else 0))
        self.yaw = np.zeros((b, k, n if config.yaw_noise_std_rad > 0 else 0))
        self.target_heading = np.zeros((b, k, m if walks else 0))
        self.levy_step = np.zeros((b, k, m if config.target_motion == "levy" else 0))
        self.turn_interval = np.zeros((b, k, m if config.target_preset is not None else 0))

    def fill(self, rows: np.ndarray, rngs: list[np.random.Generator]) -> None:
        """Draw the next block for each row in ``rows`` from that row's own generator."""
        gaussian = self.config.range_noise == "gaussian"
        for row in rows:  # each row's block is contiguous: the generators fill it in place
            rng = rngs[row]
            if gaussian:
                rng.standard_normal(out=self.range_noise[row])
            else:
                self.range_noise[row] = rng.uniform(-1.0, 1.0, self.range_noise.shape[1:])
            if self.dropout.size:
                rng.random(out=self.dropout[row])
            if self.yaw.size:
                rng.standard_normal(out=self.yaw[row])
            if self.target_heading.size:
                self.target_heading[row] = rng.uniform(0.0, 2.0 * math.pi, self.target_heading.shape[1:])
            if self.levy_step.size:
                self.levy_step[row] = _mantegna_steps(rng, self.levy_step.shape[1:])
            if self.turn_interval.size:
                rng.random(out=self.turn_interval[row])


def _mantegna_steps(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """|step| of a symmetric Levy-stable walk by Mantegna's algorithm, clipped (reference 1.6)."""
    beta = LEVY_BETA
    sigma_u = (
        math.gamma(1 + beta)
        * math.sin(math.pi * beta / 2)
        / (math.gamma((1 + beta) / 2) * beta * 2 ** ((beta - 1) / 2))
    ) ** (1 / beta)
    u = rng.normal(0.0, sigma_u, shape)
    v = rng.standard_normal(shape)
    return np.minimum(np.abs(u) / np.abs(v) ** (1 / beta), LEVY_MAX_STEP)


class TrackingWorld:
    """B tracking envs advanced together: kinematics, target motion, ranges, the estimator."""

    def __init__(self, config: TrackingConfig, num_envs: int):
        self.config = config
        self.num_envs = num_envs
        self.state = WorldState.zeros(num_envs, config.num_trackers, config.num_targets)
        self.tape = NoiseTape(config, num_envs)
        self.estimator: Estimator = estimator_class(config.estimator)(config, num_envs)
        self._depth_km_sq = np.zeros((num_envs, config.num_targets))
        self.all_rows = np.arange(num_envs)
        self._motion = _kernels.MOTION_PRESET if config.target_preset else _MOTION_CODES[config.target_motion]
        preset = TARGET_PRESETS.get(config.target_preset or "", (0.0, 0.0, 0, 0))
        self._turn_interval = np.array(preset[2:], dtype=np.int64)  # [first, last] steps between turns
        # A reset's uniforms per row, in this order: tracker positions (2N), headings (N), target
        # distances, bearings and depths (M each), current speed and direction (1 each), target
        # headings and speeds (M each), and with a preset the first turn (M).
        n, m = config.num_trackers, config.num_targets
        sizes = (2 * n, n, m, m, m, 1, 1, m, m, m if config.target_preset is not None else 0)
        bounds = np.cumsum((0,) + sizes)
        self._draw_count = int(bounds[-1])
        self._draw_starts = bounds[:-1].astype(np.int64)  # where each quantity starts in a row of draws
        # One generator per env row; the faces own and (re)seed them.
        self.rngs: list[np.random.Generator] = [np.random.default_rng(row) for row in range(num_envs)]

    # --- reset
    def reset_rows(self, rows: np.ndarray) -> None:
        """Draw a new episode for the envs in ``rows`` and take the first range (step 0)."""
        rngs = self.rngs
        cfg = self.config
        preset = cfg.target_preset is not None
        draws = np.empty((len(rows), self._draw_count))
        for i, row in enumerate(rows):
            rngs[row].random(out=draws[i])
        self.tape.fill(rows, rngs)
        # Paper setup (public code reset_world): tracker 0 uniform in the area, each target
        # 40 m..1 km from it at a uniform bearing. Trackers 1..N-1 start around target 0 at
        # OTHER_TRACKER_MIN_DISTANCE_KM..1 km, on bearings spread evenly from tracker 0's (adjacent
        # ones at least 0.5/N turn apart), so every tracker starts within init_max_distance_km of
        # target 0. Two of them can start as close as 2 * 0.3 km * sin(pi / 2N): more than the
        # default collision radius (80 m) only for N <= 11; nothing else keeps trackers apart.
        # Depths are uniform in [depth_m, max_depth_m], the current's speed in [0, max_current_mps]
        # at a uniform direction, target headings uniform, and target speeds uniform in the
        # preset's range (else in [0, max_target_speed_mps]).
        s = self.state
        max_depth = cfg.depth_m if cfg.max_depth_m is None else cfg.max_depth_m
        low_mps, high_mps = cfg.target_speed_range_mps if preset else (0.0, 0.0)
        _kernels.start_episodes(
            rows, draws, self._draw_starts, cfg.init_area_km, cfg.init_min_distance_km, OTHER_TRACKER_MIN_DISTANCE_KM,
            cfg.init_max_distance_km, cfg.depth_m, max_depth - cfg.depth_m, cfg.max_current_mps * cfg.dt_s / 1000.0,
            low_mps, high_mps - low_mps, cfg.dt_s, cfg.max_target_speed_mps * cfg.dt_s / 1000.0,
            cfg.target_motion == "constant_velocity", preset, self._turn_interval[0],
            self._turn_interval[1] - self._turn_interval[0] + 1, s.tracker_pos, s.heading, s.target_pos, s.depth_km,
            self._depth_km_sq, s.current, s.target_speed, s.target_step, s.target_heading, s.target_turn_rate,
            s.target_turn_left, s.target_countdown, s.in_range_origin, s.step_count,
        )  # fmt: skip
        self.estimator.reset_rows(rows, s.tracker_pos[rows, 0, :], [rngs[row] for row in rows])
        self._measure(rows, np.zeros(len(rows), dtype=np.int64))

    # --- step
    def step(self, actions: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Advance all envs (or the envs in ``rows``, ascending) one step; ``actions`` [B, N] finite
        (clipped to [-1, 1] in the kernel unless ``config.clip_actions`` is False; the rows not
        stepped ignore theirs)."""
        cfg, s, tape = self.config, self.state, self.tape
        sel = slice(None) if rows is None else rows  # a slice indexes without a copy
        rows = self.all_rows if rows is None else rows
        s.step_count[sel] += 1
        slots = s.step_count % tape.block
        row_slots = slots[sel]
        refill = rows[row_slots == 0]
        if refill.size:
            tape.fill(refill, self.rngs)
        _kernels.advance(
            rows, actions, slots, s.heading, s.tracker_pos, s.current, cfg.max_yaw_step_rad, cfg.clip_actions, cfg.yaw_noise_std_rad,
            tape.yaw, cfg.step_length_km, self._motion, s.target_pos, s.target_step, s.target_speed,
            tape.target_heading, tape.levy_step, s.target_heading, s.target_turn_rate, s.target_turn_left,
            s.target_countdown, tape.turn_interval, self._turn_interval[0], self._turn_interval[1], TURN_STEPS,
        )  # fmt: skip
        self._measure(rows, row_slots)

    def _measure(self, rows: np.ndarray, slots: np.ndarray) -> None:
        """Ranges from every tracker to every target, then the estimator's update, for ``rows``
        (``slots[i]``: row ``rows[i]``'s slot in the noise tape)."""
        cfg, s, tape = self.config, self.state, self.tape
        _kernels.measure(
            rows, slots, s.tracker_pos, s.target_pos, self._depth_km_sq, cfg.range_bias,
            cfg.range_noise_m / 1000.0, tape.range_noise, cfg.max_range_km or 0.0, cfg.range_dropout,
            tape.dropout, s.ranges,
        )  # fmt: skip
        self.estimator.update(rows, s.tracker_pos, s.ranges)
