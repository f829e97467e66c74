"""Hand-written baseline paths, as policies usable on both faces of the tracking world.

Every policy is built from the ``TrackingConfig`` of the env it drives and maps a batch of
observations ``obs [B, N, obs_dim]`` (what ``TrackingVectorEnv`` returns) to yaw commands
``[B, N, 1]`` float32 in [-1, 1] (the faithful ``ReferenceOrbit`` alone exceeds it; see there)::

    venv = tracking_v0.vector_env(num_envs=100, autoreset=False)
    policy = PredefinedPath(venv.config)
    obs, _ = venv.reset(seed=0)
    obs, rew, term, trunc, info = venv.step(policy(obs))

and, for the PettingZoo face, ``act_dict`` maps ``{agent: obs}`` to ``{agent: action (1,)}``::

    env = tracking_v0.parallel_env()
    observations, _ = env.reset(seed=0)
    policy.reset()
    while env.agents:
        observations, *_ = env.step(policy.act_dict(observations))

The policies see only the observation (never the true target). They read it through
``split_observation``, which knows both layouts (``config.observation_layout``).

* ``PredefinedPath``: the paper's yardstick (section V): go to the current LS estimate and circle
  it at radius ``R = max(sqrt(2) * depth, 1.1 * minimum turning radius)`` with a vector-field
  guidance law. Stateless.
* ``ReferenceOrbit``: the public code's approach-then-orbit heuristic ``utilities.circle_path``
  (docs/reference-code.md, section 5.5), radius 110 m, unclipped as the public code flies it
  (``clipped=True``: clipped to [-1, 1]). Stateful (step counter, turn direction).
* ``StraightRun``: constant zero yaw; the collinear geometry that the LS cannot solve. Stateless.
* ``LeadPath``: the predefined circle for moving targets (needs a velocity-carrying estimator,
  "ekf" or "pf"; otherwise it is ``PredefinedPath``): round where the target is going, flown
  relative to the moving target, wider while the estimate is unsure. Stateless.
* ``AssignmentPath``: several trackers and targets: one target per tracker by the Hungarian
  algorithm with hysteresis, concentric circles for trackers that share a target, and collision
  avoidance between trackers. Stateful (the assignment per env).

State and resets: a stateful policy keeps one state per (env, tracker), sized from the first batch
it sees (a batch of another size starts a fresh state). Call ``policy.reset()`` after
``env.reset()``, and with the vector env's auto-reset call ``policy.reset(terminated | truncated)``
(a [B] or [B, N] boolean mask) after every ``step``, before the next call, so the rows that began a
new episode restart their state. ``reset`` is a no-op for the stateless policies, so the same loop
drives them all.

Several trackers and targets: each tracker steers by its own observation. ``PredefinedPath`` and
``ReferenceOrbit`` follow the *nearest estimated* target (smallest ``|p - q_hat_j|`` among the
targets that already have an estimate; target 0 while none has). Pass ``target=j`` to follow one
fixed target instead. Nothing keeps their trackers apart: two trackers circling the same target may
come within ``tracker_collision_km`` of each other. ``AssignmentPath`` steers all trackers of an
env together (the batch call sees them all), so it can share the targets out and keep trackers apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from rostrack_mpe.config import TrackingConfig

__all__ = [
    "ObservationParts",
    "split_observation",
    "PredefinedPath",
    "ReferenceOrbit",
    "StraightRun",
    "LeadPath",
    "AssignmentPath",
    "REFERENCE_ORBIT_RADIUS_M",
]

REFERENCE_ORBIT_RADIUS_M = 110.0  # CIRCLE_RADI of the public evaluation script (section 5.5)
# The predefined circle is at least this multiple of the minimum turning radius, so the guidance
# law keeps yaw authority to correct an outward radial error (at exactly the minimum radius the
# steady orbit already needs |a| = 1). 1.1 * 100.3 m = 110 m, the public code's circle radius.
MIN_RADIUS_FACTOR = 1.1
# LeadPath follows an estimated target velocity up to this fraction of the vehicle's speed.
MAX_DRIFT_FRACTION = 0.95
# AssignmentPath's collision avoidance: the look-ahead and the actions it chooses from.
AVOID_HORIZON_STEPS = 4
AVOID_ACTIONS = np.linspace(-1.0, 1.0, 21)
_UNKNOWN_COST = 100.0  # km, the assignment cost of a target without an estimate: after every known one
_SEAT_COST = 1e4  # km, the extra cost of a target's k-th tracker per k: more than any sum of costs


# --------------------------------------------------------------------------- observation parsing
@dataclass(frozen=True)
class ObservationParts:
    """One observation batch split into named parts (float64, leading axes ``[...]`` as given).

    ``position`` [..., 2] km; ``heading`` [...] rad (atan2 of the velocity slot, whatever its
    unit); ``to_estimate`` [..., M, 2] km, ``q_hat_j - p`` (sign normalised across layouts);
    ``has_estimate`` [..., M] (the estimate slot is not exactly zero); ``others`` [..., N-1, 2] km,
    ``p_k - p``; ``ranges`` [..., M] km, -1 where missing; ``depth_km`` [..., M] (reference layout
    only, else None); ``origin`` [..., 2] km, the last in-range position (reference layout only,
    else None); ``velocity_mps`` [..., M, 2] m/s, the estimated target velocity (zeros where the
    estimator has none: no estimate yet, or a static model such as the LS); ``spread_km``
    [..., M] km, sqrt(trace P) of the estimate (0 without an estimate; None when the estimator
    has no velocity slots, ``not config.estimator_has_velocity``).
    """

    position: np.ndarray
    heading: np.ndarray
    to_estimate: np.ndarray
    has_estimate: np.ndarray
    others: np.ndarray
    ranges: np.ndarray
    depth_km: np.ndarray | None
    origin: np.ndarray | None
    velocity_mps: np.ndarray
    spread_km: np.ndarray | None


def split_observation(obs: np.ndarray, config: TrackingConfig) -> ObservationParts:
    """Split ``obs [..., obs_dim]`` by ``config.observation_layout`` (paper or reference).

    Paper layout: ``[p, v, (p - q_hat_j)_j, (p_k - p)_k, z_j]``. Reference layout:
    ``[v, p, (q_hat_j - p)_j, (p_k - p)_k, z_j, depth_j, origin]``. A velocity-carrying estimator
    (``config.estimator_has_velocity``) appends ``(vx_j, vy_j, spread_j)_j`` to either layout
    (``_kernels.observe``). The estimate slot is exactly zero while target j has no estimate;
    that is what ``has_estimate`` reports.
    """
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape[-1:] != (config.obs_dim,):
        raise ValueError(
            f"observation has shape {obs.shape}; expected [..., {config.obs_dim}] "
            f"(obs_dim of the {config.observation_layout!r} layout, N={config.num_trackers}, "
            f"M={config.num_targets})"
        )
    n, m = config.num_trackers, config.num_targets
    lead = obs.shape[:-1]
    if config.observation_layout == "paper":
        position, velocity = obs[..., 0:2], obs[..., 2:4]
        to_estimate = -obs[..., 4 : 4 + 2 * m]
    else:
        velocity, position = obs[..., 0:2], obs[..., 2:4]
        to_estimate = obs[..., 4 : 4 + 2 * m]
    start = 4 + 2 * m
    others = obs[..., start : start + 2 * (n - 1)].reshape(lead + (n - 1, 2))
    start += 2 * (n - 1)
    ranges = obs[..., start : start + m]
    start += m
    depth_km = origin = None
    if config.observation_layout == "reference":
        depth_km = obs[..., start : start + m]
        origin = obs[..., start + m : start + m + 2]
        start += m + 2
    target_velocity = np.zeros(lead + (m, 2))
    spread_km = None
    if config.estimator_has_velocity:
        tail = obs[..., start : start + 3 * m].reshape(lead + (m, 3))
        target_velocity, spread_km = tail[..., :2], tail[..., 2]
    to_estimate = to_estimate.reshape(lead + (m, 2)) + 0.0  # + 0.0 turns -0.0 into 0.0
    has_estimate = (to_estimate != 0.0).any(axis=-1)
    heading = np.arctan2(velocity[..., 1], velocity[..., 0])
    return ObservationParts(
        position, heading, to_estimate, has_estimate, others, ranges, depth_km, origin, target_velocity, spread_km
    )


def _choose_target(parts: ObservationParts, target: int | str) -> np.ndarray:
    """Index [...] of the followed target: fixed, or the nearest one that has an estimate."""
    m = parts.has_estimate.shape[-1]
    if target != "nearest":
        return np.full(parts.has_estimate.shape[:-1], int(target), dtype=np.int64)
    distance = np.hypot(parts.to_estimate[..., 0], parts.to_estimate[..., 1])
    distance = np.where(parts.has_estimate, distance, np.inf)
    chosen = np.argmin(distance, axis=-1)
    return np.where(parts.has_estimate.any(axis=-1), chosen, 0) if m > 1 else chosen


def _take(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values[..., index, ...] along the target axis (axis len(index.shape))."""
    axis = index.ndim
    expanded = index.reshape(index.shape + (1,) * (values.ndim - index.ndim))
    return np.take_along_axis(values, expanded, axis=axis).squeeze(axis)


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angle wrapped into [-pi, pi)."""
    return np.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def _check_target(target: int | str, config: TrackingConfig) -> int | str:
    if target == "nearest":
        return target
    if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or not 0 <= target < config.num_targets:
        raise ValueError(f"target={target!r} is invalid; allowed: 'nearest' or an integer in [0, {config.num_targets - 1}]")
    return int(target)


def _check_real(name: str, value: object, low: float, high: float = math.inf, or_none: bool = False) -> None:
    """One-line ValueError unless ``value`` is a real number in [low, high) (finite)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not low <= value < high:
        interval = f"a finite number >= {low:g}" if high == math.inf else f"a number in [{low:g}, {high:g})"
        raise ValueError(f"{name}={value!r} is invalid; allowed: {interval}{' or None' if or_none else ''}")


def _checked_mask(mask: np.ndarray, b: int, n: int) -> np.ndarray | None:
    """A ``reset`` mask as bool [B] or [B, N] for a state of B envs x N trackers; None when it is
    for another batch size (the stateful policy then starts afresh)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim not in (1, 2) or mask.shape[1:] not in ((), (n,)):
        raise ValueError(f"reset mask has shape {mask.shape}; expected (B,) or (B, {n})")
    return mask if mask.shape[0] == b else None


# --------------------------------------------------------------------------- base class
class _Policy:
    """Shared call conventions: batch ``__call__``, one-env ``act_dict``, ``reset``."""

    def __init__(self, config: TrackingConfig):
        if not isinstance(config, TrackingConfig):
            raise ValueError(f"config must be a TrackingConfig; got {type(config).__name__}")
        self.config = config
        self.agents = [f"tracker_{i}" for i in range(config.num_trackers)]

    # Whether the actions are clipped to [-1, 1]. False (the faithful ReferenceOrbit only) asks for
    # an env that applies them unclipped: ``experiments.evaluation.evaluate_policy`` then flies the
    # policy with ``TrackingConfig.clip_actions = False``.
    clip_actions = True

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``[B, N, 1]`` float32 for observations ``[B, N, obs_dim]``, in [-1, 1] unless
        ``clip_actions`` is False."""
        obs = np.asarray(obs)
        expected = (self.config.num_trackers, self.config.obs_dim)
        if obs.ndim != 3 or obs.shape[1:] != expected:
            raise ValueError(f"observations have shape {obs.shape}; expected [B, {expected[0]}, {expected[1]}]")
        action = self._act(split_observation(obs, self.config))
        if self.clip_actions:
            action = np.clip(action, -1.0, 1.0)
        return action.astype(np.float32)[..., None]

    def act_dict(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One env (PettingZoo face): ``{agent: obs (obs_dim,)}`` to ``{agent: action (1,) float32}``.

        Agents are ``tracker_0 .. tracker_{N-1}``; every one of them must be present (the env's
        trackers live and end together). The returned dict has the same keys, so
        ``env.step(policy.act_dict(observations))`` works. This is the batch call on a batch of
        one, so it gives the same action as ``policy(obs)`` for the same observation; a stateful
        policy keeps one state for it (sized for one env), and ``reset()`` restarts it.
        """
        missing = [a for a in self.agents if a not in observations]
        extra = [a for a in observations if a not in self.agents]
        if missing or extra:
            raise ValueError(f"observations must hold exactly the agents {self.agents}; missing {missing}, unknown {extra}")
        batch = np.stack([np.asarray(observations[a]) for a in self.agents])[None]
        actions = self(batch)[0]
        return {a: actions[i] for i, a in enumerate(self.agents) if a in observations}

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Restart the per-(env, tracker) state of the rows in ``mask`` (all rows if None)."""

    def _act(self, parts: ObservationParts) -> np.ndarray:  # [B, N]
        raise NotImplementedError


# --------------------------------------------------------------------------- straight run
class StraightRun(_Policy):
    """Constant zero yaw: a straight line, so the observer points are collinear.

    Collinear observers leave the LS mirror-ambiguous across the track (``degenerate`` in the
    info); it is the cautionary baseline, not a way to localise.
    """

    def _act(self, parts: ObservationParts) -> np.ndarray:
        return np.zeros(parts.heading.shape)


# --------------------------------------------------------------------------- predefined path
class PredefinedPath(_Policy):
    """Go to the current LS estimate and circle it (the paper's "predefined path", section V).

    The circle: centre the current estimate ``q_hat`` of the followed target (it moves as ranges
    arrive; the controller always follows the latest one), radius
    ``R = max(sqrt(2) * depth, MIN_RADIUS_FACTOR * min_turning_radius)`` (``radius_km``). The paper
    asks for ``R >= sqrt(2) * depth``; the floor of 1.1 times the tightest polygon (about 110 m)
    leaves yaw authority to correct an outward radial error, which a circle at exactly the minimum
    radius cannot (its steady orbit already needs |a| = 1).

    Guidance (a vector field for a circle, e.g. Nelson et al. 2007): with ``r = p - q_hat``,
    ``d = |r|``, ``phi = atan2(r)``, orbit sense ``s = sign(r x v)`` (the sense the tracker is
    already turning round the centre, so it never reverses on the orbit), the desired course is

        chi = phi + s * (pi/2 + atan((d - R) / lookahead))

    (tangent to the circle, bent inward or outward by the radial error; far away it points
    straight at the centre). On the circle the vertices of the flown polygon should lie on the
    circle, which needs a turn of ``delta = 2 asin(L / 2R)`` per step (L = step length); the next
    leg's heading is therefore ``chi + s * delta / 2 * w`` with ``w = 1 / (1 + ((d - R)/lookahead)^2)``
    fading the feed-forward away from the circle. The action is the heading change to that course
    divided by ``max_yaw_step_rad``, clipped to [-1, 1]. Stateless.

    Before the followed target has an estimate (its slot is exactly zero, the first 3 steps)
    the tracker turns at the constant rate ``pre_estimate_action`` so the first LS points are not
    collinear. The default 1 (the tightest, 100 m circle) bends the first four points through
    0.9 rad; a gentler turn makes the first estimate worse: over 5000 seeded starts the largest
    first-60-step distance to the estimate was 1.22 km with 1.0, 1.35 km with 0.7 and 1.52 km with
    0.5 (one d_max termination).

    Depth: ``depth_m`` if given; otherwise the depth observed per target (reference layout), or
    ``config.max_depth_m`` if set (random depths: the radius is then right for the deepest one),
    else ``config.depth_m``.
    """

    def __init__(
        self,
        config: TrackingConfig,
        depth_m: float | None = None,
        radius_km: float | None = None,
        lookahead_km: float | None = None,
        pre_estimate_action: float = 1.0,
        target: int | str = "nearest",
    ):
        super().__init__(config)
        self.target = _check_target(target, config)
        for name, value in (("depth_m", depth_m), ("radius_km", radius_km), ("lookahead_km", lookahead_km)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value)):
                raise ValueError(f"{name}={value!r} is invalid; allowed: None or a finite number > 0")
        if isinstance(pre_estimate_action, bool) or not isinstance(pre_estimate_action, (int, float)) or not -1.0 <= pre_estimate_action <= 1.0:
            raise ValueError(f"pre_estimate_action={pre_estimate_action!r} is invalid; allowed: a number in [-1, 1]")
        self.min_radius_km = MIN_RADIUS_FACTOR * config.min_turning_radius_km
        self._fixed_radius = radius_km
        self._depth_from_obs = depth_m is None and config.observation_layout == "reference"
        if depth_m is None:
            depth_m = config.max_depth_m if config.max_depth_m is not None else config.depth_m
        self.depth_m = float(depth_m)
        self.lookahead_km = lookahead_km
        self.pre_estimate_action = float(pre_estimate_action)

    @property
    def radius_km(self) -> float:
        """Circle radius for ``depth_m`` (the per-target observed depth overrides it in the
        reference layout unless ``depth_m`` or ``radius_km`` was given)."""
        if self._fixed_radius is not None:
            return float(self._fixed_radius)
        return float(self.radius_for_depth(self.depth_m / 1000.0))

    def radius_for_depth(self, depth_km: np.ndarray | float) -> np.ndarray:
        """``max(sqrt(2) * depth, MIN_RADIUS_FACTOR * min_turning_radius)`` in km."""
        return np.maximum(math.sqrt(2.0) * np.asarray(depth_km, dtype=np.float64), self.min_radius_km)

    def _act(self, parts: ObservationParts) -> np.ndarray:
        return self._steer(parts, _choose_target(parts, self.target))

    def _steer(self, parts: ObservationParts, chosen: np.ndarray, extra_radius_km: np.ndarray | float = 0.0) -> np.ndarray:
        """Actions [B, N] that fly the circle round target ``chosen`` [B, N], ``extra_radius_km`` wider."""
        cfg = self.config
        known = _take(parts.has_estimate, chosen)
        radius = self._radius(parts, chosen) + extra_radius_km
        offset, drift = self._centre(parts, chosen, radius)
        step = cfg.step_length_km
        lookahead = self.lookahead_km if self.lookahead_km is not None else np.maximum(2.0 * step, 0.5 * radius)
        rx, ry = offset[..., 0], offset[..., 1]
        distance = np.hypot(rx, ry)
        phi = np.arctan2(ry, rx)
        psi = parts.heading
        wx, wy = np.cos(psi), np.sin(psi)  # direction of the motion relative to the centre
        if drift is not None:
            wx, wy = step * wx - drift[..., 0], step * wy - drift[..., 1]
        cross = rx * wy - ry * wx
        sense = np.where(cross >= 0.0, 1.0, -1.0)
        ratio = (distance - radius) / lookahead
        course = phi + sense * (0.5 * math.pi + np.arctan(ratio))
        relative_step = step if drift is None else _ground_heading(course, drift, step)[1]
        turn = 2.0 * np.arcsin(np.minimum(relative_step / (2.0 * radius), 1.0))
        course = course + sense * 0.5 * turn / (1.0 + ratio * ratio)
        if drift is not None:
            course = _ground_heading(course, drift, step)[0]
        action = _wrap(course - psi) / cfg.max_yaw_step_rad
        return np.where(known, action, self.pre_estimate_action)

    def _radius(self, parts: ObservationParts, chosen: np.ndarray) -> np.ndarray:
        """Circle radius [B, N] km round target ``chosen``."""
        if self._fixed_radius is not None:
            return np.full(chosen.shape, float(self._fixed_radius))
        if self._depth_from_obs:
            return self.radius_for_depth(_take(parts.depth_km, chosen))
        return np.full(chosen.shape, self.radius_km)

    def _centre(self, parts: ObservationParts, chosen: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """``p - centre`` [B, N, 2] km and the centre's displacement per step (None: a fixed centre).

        The predefined path circles the latest estimate as if it stood still.
        """
        return -_take(parts.to_estimate, chosen), None


def _ground_heading(course: np.ndarray, drift: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading whose ground step minus the centre's ``drift`` points along ``course``, and that relative step.

    Solves ``step * g(psi) = drift + s * g(course)`` for the relative step ``s > 0`` (km per step);
    ``drift`` must be shorter than ``step`` (``LeadPath`` caps it), so a solution always exists.
    """
    ux, uy = np.cos(course), np.sin(course)
    along = drift[..., 0] * ux + drift[..., 1] * uy
    across = drift[..., 0] * uy - drift[..., 1] * ux
    relative = np.sqrt(np.maximum(step * step - across * across, 0.0)) - along
    return np.arctan2(drift[..., 1] + relative * uy, drift[..., 0] + relative * ux), relative


# --------------------------------------------------------------------------- reference orbit
class ReferenceOrbit(_Policy):
    """The public code's ``utilities.circle_path`` (reference section 5.5), per (env, tracker).

    With the heading ``psi`` and the bearing ``beta`` to the estimate (both in [0, 2 pi)), the
    distance ``d = |q_hat - p|`` and ``k`` the call count since the last reset (1 on the first):

    * approach, ``d > 2 r`` or ``k < 4``: bang-bang toward ``beta`` exactly as coded: if
      ``psi - beta > pi`` turn +1 (direction +1); if ``0 < psi - beta < pi`` direction -1 and
      turn -1, or 0 within pi/4; if ``beta - psi > pi`` turn -1 (direction -1); if
      ``0 < beta - psi < pi`` direction +1 and turn +1, or 0 within pi/4; otherwise 0
      (direction kept). The turn ``direction`` is stored per (env, tracker). Before the first
      estimate (calls 2-3: the estimate slot is zero, so ``beta = atan2(0, 0) = 0``) this steers
      toward heading 0, as the public code does;
    * orbit: ``0.4 (theta + 0.7) direction - (1 - alpha_r)`` with ``theta`` the angle between the
      heading and the bearing (arccos of the unit vectors' dot product, [0, pi]) and
      ``alpha_r = 64.181 r^-0.872`` (r in metres; 1.065 at 110 m). Not clipped: at most
      ``0.4 (pi + 0.7) - (1 - alpha_r) = 1.60`` (0.48 rad per step), which the public env applies
      unclipped (section 1.4);
    * ``k < 2`` (the first call): -1.

    The unclipped turn needs an env that does not clip: the policy says so with
    ``clip_actions = False``, and ``experiments.evaluation.evaluate_policy`` flies it with
    ``TrackingConfig.clip_actions = False`` (the other policies keep the clipping env; their
    actions are in [-1, 1] anyway, so paired episodes stay paired). Driving an env directly, build
    it with ``config.replace(clip_actions=False)``, or the env clips the turn to 0.3 rad.

    ``clipped=True`` gives rostrack's earlier version (``reference-orbit-clipped``): the output
    clipped to [-1, 1], and -1 (the tightest turn) instead of the bang-bang branch while the
    followed target has no estimate. On Test 2b at 15 m, the paper's 100 episodes, the pooled IQM
    error over steps 3-75 is 3.53 m for this faithful version and 3.66 m for the clipped one
    (``rostrack compare saca-test2b-15m-fast reference-orbit reference-orbit-clipped predefined
    --episodes 100 --reference reference-orbit``).

    ``reset(mask)`` sets ``k = 0`` and ``direction = -1`` (the public code's ``k == 1`` reset)
    for those rows; call it after ``env.reset()`` and, with auto-reset, for the rows where
    ``terminated | truncated``. Other differences from the public code: (1) it runs on every env
    and tracker (the public code handles one); (2) with no estimate at ``k >= 4`` (only with
    dropouts or a maximum range) the orbit branch divides by zero in the public code (NaN), so
    that case returns -1. A ``reset`` mask of another batch size drops the state (the next call
    starts fresh).
    """

    def __init__(
        self,
        config: TrackingConfig,
        radius_m: float = REFERENCE_ORBIT_RADIUS_M,
        target: int | str = "nearest",
        clipped: bool = False,
    ):
        super().__init__(config)
        if isinstance(radius_m, bool) or not isinstance(radius_m, (int, float)) or not 0 < radius_m < math.inf:
            raise ValueError(f"radius_m={radius_m!r} is invalid; allowed: a finite number > 0 (metres)")
        if not isinstance(clipped, bool):
            raise ValueError(f"clipped={clipped!r} is invalid; allowed: True or False")
        self.target = _check_target(target, config)
        self.radius_m = float(radius_m)
        self.radius_km = self.radius_m / 1000.0
        self.alpha_r = 64.181 * self.radius_m ** (-0.872)  # the public code's power-law fit
        self.clip_actions = clipped
        self.step_count = np.zeros((0, config.num_trackers), dtype=np.int64)  # k per (env, tracker)
        self.direction = np.zeros((0, config.num_trackers))  # stored turn direction +-1

    def reset(self, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self.step_count[:] = 0
            self.direction[:] = -1.0
            return
        b, n = self.step_count.shape
        mask = _checked_mask(mask, b, n)
        if mask is None:
            self.step_count = np.zeros((0, n), dtype=np.int64)  # another batch: the next call starts fresh
            self.direction = np.zeros((0, n))
            return
        if mask.ndim == 1:
            mask = np.broadcast_to(mask[:, None], (b, n))
        self.step_count[mask] = 0
        self.direction[mask] = -1.0

    def _act(self, parts: ObservationParts) -> np.ndarray:
        shape = parts.heading.shape
        if self.step_count.shape != shape:
            self.step_count = np.zeros(shape, dtype=np.int64)
            self.direction = np.full(shape, -1.0)
        self.step_count += 1
        k = self.step_count
        two_pi = 2.0 * math.pi
        chosen = _choose_target(parts, self.target)
        rel = _take(parts.to_estimate, chosen)  # q_hat - p
        known = _take(parts.has_estimate, chosen)
        psi = np.remainder(parts.heading, two_pi)
        beta = np.remainder(np.arctan2(rel[..., 1], rel[..., 0]), two_pi)
        distance = np.hypot(rel[..., 0], rel[..., 1])

        # Approach (bang-bang), branch by branch as in the public code.
        ahead = psi - beta  # > 0 when psi > beta
        quarter = math.pi / 4.0
        c1 = (ahead > math.pi) & (psi > beta)
        c2 = ~c1 & (ahead < math.pi) & (psi > beta)
        c3 = ~c1 & ~c2 & (-ahead > math.pi) & (psi < beta)
        c4 = ~c1 & ~c2 & ~c3 & (-ahead < math.pi) & (psi < beta)
        new_direction = np.select([c1, c2, c3, c4], [1.0, -1.0, -1.0, 1.0], self.direction)
        approach = np.select(
            [c1, c2, c3, c4],
            [1.0, np.where(ahead < quarter, 0.0, -1.0), -1.0, np.where(-ahead < quarter, 0.0, 1.0)],
            0.0,
        )
        approaching = (distance > 2.0 * self.radius_km) | (k < 4)
        self.direction = np.where(approaching, new_direction, self.direction)

        # Orbit: theta = angle between heading and bearing.
        safe = np.where(distance > 0.0, distance, 1.0)
        cos_theta = (np.cos(psi) * rel[..., 0] + np.sin(psi) * rel[..., 1]) / safe
        theta = np.arccos(np.clip(cos_theta, -1.0, 1.0))
        orbit = 0.4 * (theta + 0.7) * self.direction - (1.0 - self.alpha_r)

        action = np.where(approaching, approach, orbit)
        # No estimate: the public code's orbit branch would give NaN; the clipped version also
        # replaces the approach branch's turn toward heading 0 (calls 2-3) with -1.
        no_estimate = ~known if self.clip_actions else ~known & ~approaching
        return np.where((k < 2) | no_estimate, -1.0, action)


# --------------------------------------------------------------------------- lead path
class LeadPath(PredefinedPath):
    """The predefined circle round where the followed target is going, flown relative to it.

    Needs an estimator with velocity (``config.estimator_has_velocity``: "ekf", "pf"); with any
    other it is exactly ``PredefinedPath``. Three changes to the predefined circle:

    * moving-centre compensation: the vector field gives the course *relative to the target*; the
      tracker flies the heading whose ground velocity minus the target's points along it
      (``_ground_heading``), so it circles the target instead of trailing behind it. The feed-forward
      turn uses the relative step (faster against the target's motion than with it);
    * the radius grows with the estimate's spread, ``R + spread_gain * sqrt(trace P)``: a circle
      round an estimate that is off by more than R leaves the target outside it, where the
      geometry stays poor; the wider circle encloses the target while the filter is unsure and
      shrinks to R as it converges. It is for uncertainty only: fed the true target, a wider fixed
      circle is worse (medium, 300 m instead of 110 m: 26 m instead of 6 m). A radius grown with
      the target's speed so the relative circle stays flyable, ``R_min (1 + V/v)^2``, was worse too;
    * lead: the centre is ``q_hat + v_hat * T``, with ``T`` the time to reach the circle round
      the moving centre, the smallest ``T >= 0`` with ``|q_hat + v_hat T - p| = R + L T`` (L the
      tracker's step), at most ``max_lead_s``; 0 on or inside the circle, so the steady orbit is
      centred on the estimate (a fixed 60 s or 170 s lead measured no better).

    The estimated velocity is capped at ``MAX_DRIFT_FRACTION`` of the vehicle's speed (so the
    compensating heading exists), and one faster than the vehicle is not followed at all: the
    centre is taken as static, so far from it the field points straight at it (pure pursuit, what
    a slower vehicle can do best). A diverged filter reports such speeds, and chasing them makes
    the run-away self-reinforcing: 11 of 1000 static-target episodes ran off at 2 m/s.

    Measured with the EKF, 1000 episodes (5 evaluation seeds x 200), pooled steady-state median
    error (steps 126-200) / share of episodes whose final error is above 50 m:

    ==================================  ==============  =============
    variant                             medium          hard
    ==================================  ==============  =============
    PredefinedPath                      12.0 m / 0.34   321 m / 0.88
    LeadPath (defaults)                 9.0 m / 0.25    199 m / 0.82
    without compensation                9.1 m / 0.25    232 m / 0.84
    without lead (``max_lead_s=0``)     9.1 m / 0.27    208 m / 0.80
    ``spread_gain`` 0                   10.8 m / 0.35   280 m / 0.83
    ``spread_gain`` 2                   8.9 m / 0.27    224 m / 0.79
    ``spread_gain`` 8                   10.4 m / 0.24   195 m / 0.80
    following estimates faster than v   9.6 m / 0.27    188 m / 0.78
    ==================================  ==============  =============

    (the seed-to-seed range of the median is about +-1.5 m on medium and +-20 m on hard; a static
    target: 0.32 m / 0.000 against the predefined path's 0.31 m / 0.000). Stateless. Other
    keyword arguments are ``PredefinedPath``'s.
    """

    def __init__(self, config: TrackingConfig, spread_gain: float = 4.0, max_lead_s: float = 600.0, **kwargs):
        super().__init__(config, **kwargs)
        _check_real("spread_gain", spread_gain, 0.0)
        _check_real("max_lead_s", max_lead_s, 0.0)
        self.spread_gain = float(spread_gain)
        self.max_lead_steps = float(max_lead_s) / config.dt_s

    def _drift(self, parts: ObservationParts, chosen: np.ndarray) -> np.ndarray:
        """Displacement per step [B, N, 2] km of the followed target's estimate, capped (class docstring)."""
        step = self.config.step_length_km
        drift = _take(parts.velocity_mps, chosen) * (self.config.dt_s / 1000.0)
        speed = np.hypot(drift[..., 0], drift[..., 1])
        scale = np.where(speed > step, 0.0, np.minimum(1.0, MAX_DRIFT_FRACTION * step / np.maximum(speed, 1e-12)))
        return drift * scale[..., None]

    def _radius(self, parts: ObservationParts, chosen: np.ndarray) -> np.ndarray:
        radius = super()._radius(parts, chosen)
        if parts.spread_km is None:
            return radius
        return radius + self.spread_gain * _take(parts.spread_km, chosen)

    def _centre(self, parts: ObservationParts, chosen: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if not self.config.estimator_has_velocity:
            return super()._centre(parts, chosen, radius)
        to_estimate = _take(parts.to_estimate, chosen)  # q_hat - p
        drift = self._drift(parts, chosen)
        step = self.config.step_length_km
        # |D + v T|^2 = (R + L T)^2 as a T^2 + 2 half_b T + c = 0; a < 0 as |v| < L.
        a = (drift * drift).sum(axis=-1) - step * step
        half_b = (to_estimate * drift).sum(axis=-1) - step * radius
        c = (to_estimate * to_estimate).sum(axis=-1) - radius * radius
        lead = np.where(c > 0.0, (half_b + np.sqrt(np.maximum(half_b * half_b - a * c, 0.0))) / -a, 0.0)
        lead = np.minimum(lead, self.max_lead_steps)
        return -(to_estimate + drift * lead[..., None]), drift


# --------------------------------------------------------------------------- assignment
class AssignmentPath(_Policy):
    """Several trackers and targets: each tracker circles its own target, chosen by the Hungarian
    algorithm on the estimated distances, and trackers steer clear of each other.

    Assignment, per env: the distances ``|q_hat_j - p_i|`` of all N trackers to all M targets
    (from the N observations of the env, which the batch call sees together) go to
    ``scipy.optimize.linear_sum_assignment``, which minimises the total distance. With N > M every
    target gets one tracker before any gets a second (round-robin: the k-th tracker of a target
    costs k * ``_SEAT_COST`` more); with N < M the trackers take the N targets that minimise the
    total distance (the nearest ones) and the others are not followed. Targets without an
    estimate come last (``_UNKNOWN_COST``); a tracker assigned one turns at the constant rate
    ``pre_estimate_action`` until it has one.

    Hysteresis: the assignment is kept unless the optimal one is shorter in total by more than
    ``max(hysteresis_fraction * current, hysteresis_km)`` (20 % and 100 m by default), so trackers
    do not swap targets back and forth as the distances change; it is made afresh after a reset
    and whenever the set of targets with an estimate changes.

    Each tracker flies the ``circle`` path ("lead" or "predefined") round its target. Two
    trackers sharing a target fly concentric circles ``ring_spacing_km`` apart (default twice
    ``tracker_collision_km``), the k-th in index order on the k-th ring, so their circles never
    come closer than that. Trackers may still meet on their way or where the circles of targets
    close together overlap, and a tracker may cross another target's estimate (within
    ``min_distance_km`` of one ends the episode), so ``_deconflict`` changes the action of a
    tracker about to come within ``safety_km`` of another (default 1.5 ``tracker_collision_km``)
    or within ``clearance_km`` of an estimate (default 2 ``min_distance_km``).

    Measured on 3 trackers x 3 medium targets, 200 episodes (seed 1_000_000), steady-state median
    error / share of final errors above 50 m / episodes ended by a collision, by passing an
    estimate within d_min:

    ==============================  ========================  ========================
    policy                          LS                        EKF
    ==============================  ========================  ========================
    PredefinedPath (nearest)        112 m / 0.89 / 162 / 13   10.5 m / 0.32 / 159 / 4
    AssignmentPath, no avoidance    51 m / 0.56 / 45 / 37     6.3 m / 0.31 / 51 / 21
    trackers avoided only           51 m / 0.56 / 0 / 55      5.9 m / 0.32 / 0 / 33
    AssignmentPath (defaults)       51 m / 0.56 / 0 / 42      3.6 m / 0.28 / 0 / 13
    ==============================  ========================  ========================

    (most d_min endings left are the tracker's own target's estimate jumping onto it: a median
    jump of 43 m in that step with the LS, 14 m with the EKF, more than a turn can dodge).

    State: the assignment per env (sized from the first batch; a batch of another size starts
    afresh). ``reset(mask)`` with a [B] or [B, N] mask restarts the envs where any tracker is
    masked (an env's trackers end together); ``reset()`` restarts all; ``get_state`` /
    ``set_state`` save and restore it (``rostrack_mpe.residual`` checkpoints it with the env).
    """

    def __init__(
        self,
        config: TrackingConfig,
        circle: str = "lead",
        hysteresis_fraction: float = 0.2,
        hysteresis_km: float = 0.1,
        ring_spacing_km: float | None = None,
        safety_km: float | None = None,
        clearance_km: float | None = None,
    ):
        super().__init__(config)
        circles = {"lead": LeadPath, "predefined": PredefinedPath}
        if circle not in circles:
            raise ValueError(f"circle={circle!r} is invalid; allowed: {', '.join(map(repr, circles))}")
        _check_real("hysteresis_fraction", hysteresis_fraction, 0.0, 1.0)
        _check_real("hysteresis_km", hysteresis_km, 0.0)
        for name, value in (("ring_spacing_km", ring_spacing_km), ("safety_km", safety_km), ("clearance_km", clearance_km)):
            if value is not None:
                _check_real(name, value, 0.0, or_none=True)
        self.circle = circles[circle](config)
        self.hysteresis_fraction = float(hysteresis_fraction)
        self.hysteresis_km = float(hysteresis_km)
        collision = config.tracker_collision_km
        self.ring_spacing_km = 2.0 * collision if ring_spacing_km is None else float(ring_spacing_km)
        self.safety_km = 1.5 * collision if safety_km is None else float(safety_km)
        self.clearance_km = 2.0 * config.min_distance_km if clearance_km is None else float(clearance_km)
        self._seats = -(-config.num_trackers // config.num_targets)  # trackers per target, rounded up
        self._resize(0)

    def reset(self, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self.fresh[:] = True
            return
        mask = _checked_mask(mask, *self.assignment.shape)
        if mask is None:
            self._resize(0)  # another batch: the next call starts fresh
            return
        self.fresh[mask if mask.ndim == 1 else mask.any(axis=1)] = True

    def get_state(self) -> dict[str, np.ndarray]:
        """The per-env assignment state (copies), for ``set_state``: a residual env checkpoints it."""
        return {"assignment": self.assignment.copy(), "assigned_known": self.assigned_known.copy(), "fresh": self.fresh.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what ``get_state`` returned (for the same N trackers and M targets)."""
        n, m = self.config.num_trackers, self.config.num_targets
        if not isinstance(state, dict) or set(state) != {"assignment", "assigned_known", "fresh"}:
            raise ValueError("AssignmentPath.set_state needs the dict of its own get_state() (keys 'assigned_known', 'assignment', 'fresh')")
        assignment = np.asarray(state["assignment"])
        b = assignment.shape[0] if assignment.ndim == 2 else -1
        shapes = {"assignment": (b, n), "assigned_known": (b, m), "fresh": (b,)}
        for key, shape in shapes.items():
            if np.shape(state[key]) != shape:
                raise ValueError(f"AssignmentPath state {key!r} has shape {np.shape(state[key])}; expected {shape} for {n} trackers x {m} targets")
        if assignment.size and not (0 <= assignment.min() and assignment.max() < m):
            raise ValueError(f"AssignmentPath state 'assignment' holds targets outside 0..{m - 1}")
        self._resize(b)
        self.assignment[:] = assignment
        self.assigned_known[:] = state["assigned_known"]
        self.fresh[:] = state["fresh"]

    def _resize(self, b: int) -> None:
        n, m = self.config.num_trackers, self.config.num_targets
        self.assignment = np.zeros((b, n), dtype=np.int64)  # target per (env, tracker)
        self.assigned_known = np.zeros((b, m), dtype=bool)  # targets with an estimate when assigned
        self.fresh = np.ones(b, dtype=bool)  # to be assigned afresh at the next call

    def _best(self, cost: np.ndarray) -> np.ndarray:
        """The optimal round-robin assignment [N] for one env's costs [N, M]."""
        from scipy.optimize import linear_sum_assignment

        m = cost.shape[1]
        seats = np.tile(cost, (1, self._seats)) + np.repeat(np.arange(self._seats) * _SEAT_COST, m)
        rows, cols = linear_sum_assignment(seats)
        targets = np.empty(cost.shape[0], dtype=np.int64)
        targets[rows] = cols % m
        return targets

    def _act(self, parts: ObservationParts) -> np.ndarray:
        b, n = parts.heading.shape
        if self.assignment.shape[0] != b:
            self._resize(b)
        known = parts.has_estimate[:, 0, :]  # the trackers of an env share the estimates
        distance = np.where(known[:, None, :], np.hypot(parts.to_estimate[..., 0], parts.to_estimate[..., 1]), 0.0)
        cost = np.where(known[:, None, :], distance, _UNKNOWN_COST)
        trackers = np.arange(n)
        for env in range(b):
            best = self._best(cost[env])
            if self.fresh[env] or not np.array_equal(known[env], self.assigned_known[env]):
                keep = False
            else:
                current = distance[env, trackers, self.assignment[env]].sum()
                saving = current - distance[env, trackers, best].sum()
                keep = saving <= max(self.hysteresis_fraction * current, self.hysteresis_km)
            if not keep:
                self.assignment[env] = best
                self.assigned_known[env] = known[env]
                self.fresh[env] = False
        shared = self.assignment[:, :, None] == self.assignment[:, None, :]  # [B, N, N]
        ring = np.tril(shared, k=-1).sum(axis=2)  # trackers of lower index on the same target
        action = self.circle._steer(parts, self.assignment, ring * self.ring_spacing_km)
        return self._deconflict(parts, np.clip(action, -1.0, 1.0))

    def _deconflict(self, parts: ObservationParts, action: np.ndarray) -> np.ndarray:
        """Actions [B, N] changed so that no tracker is about to come too close to another tracker
        (``safety_km``) or to a target estimate (``clearance_km``).

        Trackers in index order: each keeps its action unless, flying straight on for
        ``AVOID_HORIZON_STEPS`` steps at the heading it gives, it would come within ``safety_km``
        of another tracker flying its planned heading (the final actions of those before it) or
        within ``clearance_km`` of an estimate moving at its estimated velocity; then it takes the
        safe action of ``AVOID_ACTIONS`` nearest its own, or, when none is safe, the one with the
        widest margin.
        """
        action = action.copy()
        for i in range(self.config.num_trackers):
            own = action[:, i, None]
            unsafe = np.flatnonzero(self._margin(parts, action, i, own, slice(None))[:, 0] < 0.0)
            if unsafe.size == 0:
                continue
            candidates = np.concatenate((own[unsafe], np.broadcast_to(AVOID_ACTIONS, (unsafe.size, AVOID_ACTIONS.size))), axis=1)
            margin = self._margin(parts, action, i, candidates, unsafe)  # [R, K]
            safe = margin >= 0.0
            change = np.where(safe, np.abs(candidates - own[unsafe]), np.inf)
            pick = np.where(safe.any(axis=1), np.argmin(change, axis=1), np.argmax(margin, axis=1))
            action[unsafe, i] = np.take_along_axis(candidates, pick[:, None], axis=1)[:, 0]
        return action

    def _margin(self, parts: ObservationParts, action: np.ndarray, i: int, candidates: np.ndarray, rows) -> np.ndarray:
        """Smallest predicted clearance beyond the required one [R, K] km of tracker ``i`` in ``rows``
        for each of its ``candidates`` [R, K] actions (the other trackers fly ``action``)."""
        cfg = self.config
        steps = np.arange(1, AVOID_HORIZON_STEPS + 1)[:, None]  # [H, 1]

        def path(position: np.ndarray, heading: np.ndarray) -> np.ndarray:  # [..., 2], [...] -> [..., H, 2]
            direction = np.stack((np.cos(heading), np.sin(heading)), axis=-1)
            return position[..., None, :] + cfg.step_length_km * steps * direction[..., None, :]

        position, heading = parts.position[rows], parts.heading[rows]
        own = path(position[:, i, None, :], heading[:, i, None] + cfg.max_yaw_step_rad * candidates)  # [R, K, H, 2]
        trackers = path(position, heading + cfg.max_yaw_step_rad * action[rows])  # [R, N, H, 2]
        drift = parts.velocity_mps[rows, i] * (cfg.dt_s / 1000.0)  # [R, M, 2] km per step
        estimates = (position[:, i, None, :] + parts.to_estimate[rows, i])[:, :, None, :] + steps * drift[:, :, None, :]
        to_trackers = np.linalg.norm(own[:, :, None] - trackers[:, None], axis=-1).min(axis=-1)  # [R, K, N]
        to_trackers[:, :, i] = np.inf
        to_estimates = np.linalg.norm(own[:, :, None] - estimates[:, None], axis=-1).min(axis=-1)  # [R, K, M]
        to_estimates = np.where(parts.has_estimate[rows, i, None, :], to_estimates, np.inf)
        return np.minimum(to_trackers.min(axis=-1) - self.safety_km, to_estimates.min(axis=-1) - self.clearance_km)
