"""The one validated configuration shared by every face of the tracking world.

Units follow the paper (section V-A): inside the world 1 unit = 1 km and one step = ``dt_s``
seconds (30 s). Fields a person types in metres or metres per second carry the unit in their name
(``depth_m``, ``speed_mps``); they are converted to km once, in the properties at the bottom.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from dataclasses import dataclass
from typing import Any

from rostrack_mpe.estimators import ESTIMATORS

TARGET_MOTIONS = ("static", "constant_velocity", "random_heading", "levy")
RANGE_NOISE_MODELS = ("gaussian", "uniform")
REWARD_FORMS = ("paper", "reference", "log_error")
OBSERVATION_LAYOUTS = ("paper", "reference")
RENDER_MODES = ("human", "rgb_array")  # of the PettingZoo and Gymnasium faces (rendering.py)

# Target motion presets modelled on the public peer's difficulty levels: speed U(low, high) x the
# vehicle's speed, drawn per target and episode, and a new heading every U(first, last) steps
# (core.py turns onto it over TURN_STEPS steps).
TARGET_PRESETS: dict[str, tuple[float, float, int, int]] = {
    "easy": (0.10, 0.35, 50, 200),
    "medium": (0.20, 0.50, 35, 100),
    "hard": (0.50, 0.70, 10, 50),
    "expert": (0.83, 0.86, 5, 15),
}

# Upper bounds of the open-ended settings: generous for any marine vehicle or survey, small enough
# that no accepted config overflows the float32 observations (positions, rewards) to inf.
MAX_SPEED_MPS = 100.0
MAX_STEP_S = 3600.0
MAX_DISTANCE_KM = 1000.0
MAX_ERROR_M = 1e6
MAX_REWARD_WEIGHT = 1000.0

# Default white acceleration of the filters (EKF, PF), m/s^2: a static target needs almost none
# (the EKF's steady state on the paper's task is 0.31 m at 1e-6 and 0.49 m at 1e-5: `rostrack
# bench tracking --presets static --estimators ekf --set env.filter_accel_std_mps2=1e-5`); for
# moving targets 1e-4 m/s^2 was the best of 1e-5..3e-4 for the EKF on the easy and medium presets
# (300 episodes each, the same command).
FILTER_ACCEL_STATIC_MPS2 = 1e-6
FILTER_ACCEL_MOVING_MPS2 = 1e-4

# Error thresholds e_th of the paper's reward tests (section V-B), in metres.
REWARD_PRESETS: dict[str, dict[str, Any]] = {
    "test1": {"error_threshold_m": 0.0},
    "test2a": {"error_threshold_m": 1.0},
    "test2b": {"error_threshold_m": 0.3},
}


@dataclass(frozen=True)
class TrackingConfig:
    """Every setting of the range-only tracking world; frozen and validated on construction."""

    # --- population
    num_trackers: int = 1
    num_targets: int = 1
    max_cycles: int = 200  # episode length in steps (paper section V-A)

    # --- tracker kinematics (paper eq. 2)
    dt_s: float = 30.0  # time between range measurements (section V-A)
    speed_mps: float = 1.0  # constant surface speed (section V-A)
    max_yaw_step_rad: float = 0.3  # |dpsi| per step for |a| = 1 (public code, section 1.4)
    # Actions are clipped to [-1, 1] before the turn. False applies any finite action, as the public
    # env does (section 1.4): only for flying the public code's unclipped circle_path faithfully
    # (ReferenceOrbit, whose evaluation sets it); the action space stays [-1, 1].
    clip_actions: bool = True
    yaw_noise_std_rad: float = 0.0  # actuation noise w in dpsi = u + w (eq. 2); 0 as in the public code
    max_current_mps: float = 0.0  # ocean current: per-episode speed U(0, max), uniform direction

    # --- targets
    depth_m: float = 15.0  # known target depth (section V-C uses 15 m and 200 m)
    max_depth_m: float | None = None  # if set, each target's depth is U(depth_m, max_depth_m) per episode
    target_motion: str = "static"  # the paper's targets are static (section III-B)
    max_target_speed_mps: float = 0.0  # speed for moving targets: U(0, max) per episode
    # A TARGET_PRESETS name: manoeuvring targets at a preset speed range and turn rate (then
    # target_motion stays "static" and max_target_speed_mps 0; the preset sets both).
    target_preset: str | None = None
    init_min_distance_km: float = 0.04  # initial target distance from tracker 0 (public code: 40 m..1 km)
    init_max_distance_km: float = 1.0
    init_area_km: float = 1.0  # trackers start uniform in [-init_area_km, init_area_km]^2

    # --- range measurement (section III-D)
    range_noise: str = "gaussian"  # paper: Gaussian; public code: uniform
    range_noise_m: float = 1.0  # sigma (gaussian) or half-width (uniform), metres
    range_bias: float = 0.01  # systematic +1% on the slant range (sound speed, section V-A)
    max_range_km: float | None = None  # planar ranges beyond this are missing
    range_dropout: float = 0.0  # probability that a range is missing

    # --- estimator (section III-E)
    ls_window: int | None = 30  # last W valid ranges of a target; None = all ranges of the episode
    ls_min_isotropy: float = 1e-9  # below this 4*det/trace^2 of the observer spread, geometry is degenerate
    # Which estimator (rostrack_mpe.estimators.ESTIMATORS): "ls" is the paper's; "ekf" and "pf"
    # are nearly-constant-velocity tracking filters for moving targets.
    estimator: str = "ls"
    # White-acceleration std of the filters' motion model; None: FILTER_ACCEL_STATIC_MPS2 for a
    # static target, FILTER_ACCEL_MOVING_MPS2 otherwise (measured, docs/performance.md).
    filter_accel_std_mps2: float | None = None
    filter_speed_std_mps: float = 0.5  # prior std of each velocity component at initialisation
    filter_range_std_m: float | None = None  # range std the filters assume; None: from range_noise(_m)
    pf_particles: int = 2000  # particles per (env, target)
    pf_resample_threshold: float = 0.5  # resample when the effective sample size < this x particles

    # --- observation (section III-F)
    observation_layout: str = "paper"

    # --- reward (eqs. 6-8)
    reward_form: str = "paper"
    reward_lambda: float = 0.01  # lambda (section V-A)
    distance_threshold_km: float = 0.3  # d_th (section V-A)
    error_threshold_m: float = 0.3  # e_th; Test 2b by default (section V-B)
    max_distance_km: float = 1.5  # d_max: beyond it -100 and the episode terminates
    min_distance_km: float = 0.02  # d_min: closer than this -1 and the episode terminates
    tracker_collision_km: float = 0.08  # two trackers closer than this: -10, terminate (public code)
    # Whether eq. 8's terminal tests (far, near, collision) end the episode. False: their penalty is
    # paid on every step a test holds and the episode runs to max_cycles, so training sees the late
    # steps that a policy which often trips a test would otherwise never reach (docs/performance.md).
    terminal_ends_episode: bool = True
    # reward_form="log_error": r = mean over targets of log(d_max / clip(e, floor, d_max)), plus
    # eq. 8's terminal penalties; errors below the floor earn nothing more, and no step's reward is
    # negative (so ending the episode early never pays)
    reward_error_floor_m: float = 0.1
    # Potential-based shaping (Ng et al. 1999) with potential -error_shaping * sum_j log(e_j):
    # adds error_shaping * (log e_t - shaping_gamma * log e_{t+1}) per step, which leaves the optimal
    # policy of the reward above unchanged but credits every reduction of the error at once.
    # 0 gives the paper's reward exactly.
    error_shaping: float = 0.0
    shaping_gamma: float = 0.99  # should equal the learner's discount
    shaping_error_floor_m: float = 0.1  # errors below this count as this in the log

    # --- rendering
    render_size_px: int = 512

    def __post_init__(self) -> None:
        _check_int(self, "num_trackers", 1, 64)
        _check_int(self, "num_targets", 1, 64)
        _check_int(self, "max_cycles", 1, 10_000_000)
        _check_float(self, "dt_s", 0.0, MAX_STEP_S, low_open=True)
        _check_float(self, "speed_mps", 0.0, MAX_SPEED_MPS, low_open=True)
        _check_float(self, "max_yaw_step_rad", 0.0, math.pi, low_open=True)
        _check_bool(self, "clip_actions")
        _check_bool(self, "terminal_ends_episode")
        _check_float(self, "yaw_noise_std_rad", 0.0, math.pi)
        _check_float(self, "max_current_mps", 0.0, MAX_SPEED_MPS)
        _check_float(self, "depth_m", 0.0, 11_000.0)
        if self.max_depth_m is not None:
            _check_float(self, "max_depth_m", 0.0, 11_000.0)
            _check_order(self, "depth_m", "max_depth_m")
        _check_choice(self, "target_motion", TARGET_MOTIONS)
        _check_float(self, "max_target_speed_mps", 0.0, MAX_SPEED_MPS)
        if self.target_preset is not None:
            _check_choice(self, "target_preset", tuple(TARGET_PRESETS))
            if self.target_motion != "static" or self.max_target_speed_mps != 0.0:
                _fail(
                    "target_preset", self.target_preset,
                    "None when target_motion or max_target_speed_mps is set (a preset sets both)",
                )  # fmt: skip
        _check_float(self, "init_min_distance_km", 0.0, MAX_DISTANCE_KM)
        _check_float(self, "init_max_distance_km", 0.0, MAX_DISTANCE_KM)
        _check_order(self, "init_min_distance_km", "init_max_distance_km")
        _check_float(self, "init_area_km", 0.0, MAX_DISTANCE_KM)
        _check_choice(self, "range_noise", RANGE_NOISE_MODELS)
        _check_float(self, "range_noise_m", 0.0, MAX_ERROR_M)
        _check_float(self, "range_bias", -0.5, 0.5)
        if self.max_range_km is not None:
            _check_float(self, "max_range_km", 0.0, MAX_DISTANCE_KM, low_open=True)
        _check_float(self, "range_dropout", 0.0, 1.0, high_open=True)
        if self.ls_window is not None:
            _check_int(self, "ls_window", 4, 1_000_000)
        _check_float(self, "ls_min_isotropy", 0.0, 1.0)
        _check_choice(self, "estimator", tuple(ESTIMATORS))
        if self.filter_accel_std_mps2 is not None:
            _check_float(self, "filter_accel_std_mps2", 0.0, 10.0)
        _check_float(self, "filter_speed_std_mps", 0.0, 100.0, low_open=True)
        if self.filter_range_std_m is not None:
            _check_float(self, "filter_range_std_m", 0.0, 10_000.0, low_open=True)
        _check_int(self, "pf_particles", 16, 1_000_000)
        _check_float(self, "pf_resample_threshold", 0.0, 1.0)
        _check_choice(self, "observation_layout", OBSERVATION_LAYOUTS)
        _check_choice(self, "reward_form", REWARD_FORMS)
        _check_float(self, "reward_lambda", 0.0, MAX_REWARD_WEIGHT)
        _check_float(self, "distance_threshold_km", 0.0, MAX_DISTANCE_KM)
        _check_float(self, "error_threshold_m", 0.0, MAX_ERROR_M)
        _check_float(self, "max_distance_km", 0.0, MAX_DISTANCE_KM, low_open=True)
        _check_float(self, "min_distance_km", 0.0, MAX_DISTANCE_KM)
        _check_order(self, "min_distance_km", "max_distance_km")
        _check_float(self, "tracker_collision_km", 0.0, MAX_DISTANCE_KM)
        _check_float(self, "error_shaping", 0.0, MAX_REWARD_WEIGHT)
        _check_float(self, "shaping_gamma", 0.0, 1.0)
        _check_float(self, "shaping_error_floor_m", 0.0, MAX_ERROR_M, low_open=True)
        _check_float(self, "reward_error_floor_m", 0.0, MAX_ERROR_M, low_open=True)
        _check_int(self, "render_size_px", 64, 4096)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TrackingConfig:
        """The config of one of the paper's reward tests ("test1", "test2a", "test2b")."""
        if name not in REWARD_PRESETS:
            raise ValueError(f"unknown preset {name!r}; allowed: {', '.join(REWARD_PRESETS)}")
        return cls(**{**REWARD_PRESETS[name], **overrides})

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrackingConfig:
        """Build from a mapping, rejecting keys that are not fields (a typo is an error)."""
        _check_known(values)
        return cls(**values)

    def replace(self, **changes: Any) -> TrackingConfig:
        """A validated copy with ``changes``; an unknown field is an error, as in ``from_dict``."""
        _check_known(changes)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    # --- derived quantities in world units (km, steps)
    @property
    def step_length_km(self) -> float:
        """Distance the tracker covers in one step: v * dt (30 m by default)."""
        return self.speed_mps * self.dt_s / 1000.0

    @property
    def min_turning_radius_km(self) -> float:
        """Radius of the polygon flown at full yaw rate: chord / (2 sin(dpsi / 2)) (about 100 m)."""
        return self.step_length_km / (2.0 * math.sin(self.max_yaw_step_rad / 2.0))

    @functools.cached_property
    def estimator_has_velocity(self) -> bool:
        """Whether the estimator models target velocity (then the observation carries it).

        Cached (like ``obs_dim``): the env step and every policy call read it, and the registry
        lookup imports the estimator's module."""
        from rostrack_mpe.estimators import estimator_class

        return estimator_class(self.estimator).has_velocity

    @property
    def filter_accel_mps2(self) -> float:
        """The filters' white-acceleration std: ``filter_accel_std_mps2`` or the default for the motion."""
        if self.filter_accel_std_mps2 is not None:
            return self.filter_accel_std_mps2
        static = self.target_preset is None and (self.target_motion == "static" or self.max_target_speed_mps == 0.0)
        return FILTER_ACCEL_STATIC_MPS2 if static else FILTER_ACCEL_MOVING_MPS2

    @property
    def filter_range_std_km(self) -> float:
        """Range std the filters assume: ``filter_range_std_m``, else the noise model's std."""
        if self.filter_range_std_m is not None:
            return self.filter_range_std_m / 1000.0
        std = self.range_noise_m if self.range_noise == "gaussian" else self.range_noise_m / math.sqrt(3.0)
        return max(std, 1e-3) / 1000.0  # noiseless ranges: a 1 mm std keeps the likelihoods finite

    @property
    def target_speed_range_mps(self) -> tuple[float, float]:
        """Target speeds are U(low, high) m/s per target and episode."""
        if self.target_preset is None:
            return 0.0, self.max_target_speed_mps
        low, high, _, _ = TARGET_PRESETS[self.target_preset]
        return low * self.speed_mps, high * self.speed_mps

    @functools.cached_property
    def obs_dim(self) -> int:
        n, m = self.num_trackers, self.num_targets
        dim = 4 + 2 * m + 2 * (n - 1) + m
        if self.observation_layout == "reference":
            dim += m + 2
        if self.estimator_has_velocity:
            dim += 3 * m  # estimated velocity (m/s) and spread (km) per target (_kernels.observe)
        return dim


def _check_known(values: dict[str, Any]) -> None:
    known = {f.name for f in dataclasses.fields(TrackingConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown TrackingConfig field(s) {unknown}; allowed: {sorted(known)}")


def _fail(name: str, value: Any, allowed: str) -> None:
    raise ValueError(f"TrackingConfig.{name}={value!r} is invalid; allowed: {allowed}")


def _check_int(cfg: TrackingConfig, name: str, low: int, high: int) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        _fail(name, value, f"an integer in [{low}, {high}]")
    object.__setattr__(cfg, name, int(value))  # numpy integers become plain ints


def _check_bool(cfg: TrackingConfig, name: str) -> None:
    value = getattr(cfg, name)
    if not isinstance(value, bool):
        _fail(name, value, "True or False")


def _check_float(
    cfg: TrackingConfig,
    name: str,
    low: float,
    high: float,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """A finite real number in the interval (inf is never a valid setting)."""
    value = getattr(cfg, name)
    if high == math.inf:
        interval = f"a finite number in {'(' if low_open else '['}{low}, inf)"
    else:
        interval = f"a number in {'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        _fail(name, value, interval)
    try:
        finite = math.isfinite(value)  # an int beyond float range raises OverflowError here
    except OverflowError:
        finite = False
    if not finite:
        _fail(name, value, interval)
    if value < low or value > high or (low_open and value == low) or (high_open and value == high):
        _fail(name, value, interval)
    object.__setattr__(cfg, name, float(value))  # numpy floats become plain floats


def _check_order(cfg: TrackingConfig, low_name: str, high_name: str) -> None:
    """``low_name`` <= ``high_name``; the message names both, since either may be the one given."""
    low, high = getattr(cfg, low_name), getattr(cfg, high_name)
    if low > high:
        raise ValueError(
            f"TrackingConfig.{low_name}={low!r} is above {high_name}={high!r}; allowed: {low_name} <= {high_name}"
        )


def _check_choice(cfg: TrackingConfig, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        _fail(name, value, ", ".join(repr(c) for c in choices))
