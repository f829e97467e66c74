"""Hand-written baseline paths, as policies usable on both faces of the tracking world.

Every policy is built from the ``TrackingConfig`` of the env it drives and maps a batch of
observations ``obs [B, N, obs_dim]`` (what ``TrackingVectorEnv`` returns) to yaw commands
``[B, N, 1]`` float32 in [-1, 1]::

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
  (reference-code-behaviour.md section 5.5), radius 110 m. Stateful (step counter, turn direction).
* ``StraightRun``: constant zero yaw; the collinear geometry that the LS cannot solve. Stateless.

State and resets: a stateful policy keeps one state per (env, tracker), sized from the first batch
it sees (a batch of another size starts a fresh state). Call ``policy.reset()`` after
``env.reset()``, and with the vector env's auto-reset call ``policy.reset(terminated | truncated)``
(a [B] or [B, N] boolean mask) after every ``step``, before the next call, so the rows that began a
new episode restart their state. ``reset`` is a no-op for the stateless policies, so the same loop
drives all three.

Several trackers and targets: each tracker steers by its own observation. ``PredefinedPath`` and
``ReferenceOrbit`` follow the *nearest estimated* target (smallest ``|p - q_hat_j|`` among the
targets that already have an estimate; target 0 while none has). Pass ``target=j`` to follow one
fixed target instead. Nothing keeps two trackers apart: two trackers circling the same target may
come within ``tracker_collision_km`` of each other.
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
    "REFERENCE_ORBIT_RADIUS_M",
]

REFERENCE_ORBIT_RADIUS_M = 110.0  # CIRCLE_RADI of the public evaluation script (section 5.5)
# The predefined circle is at least this multiple of the minimum turning radius, so the guidance
# law keeps yaw authority to correct an outward radial error (at exactly the minimum radius the
# steady orbit already needs |a| = 1). 1.1 * 100.3 m = 110 m, the public code's circle radius.
MIN_RADIUS_FACTOR = 1.1


# --------------------------------------------------------------------------- observation parsing
@dataclass(frozen=True)
class ObservationParts:
    """One observation batch split into named parts (float64, leading axes ``[...]`` as given).

    ``position`` [..., 2] km; ``heading`` [...] rad (atan2 of the velocity slot, whatever its
    unit); ``to_estimate`` [..., M, 2] km, ``q_hat_j - p`` (sign normalised across layouts);
    ``has_estimate`` [..., M] (the estimate slot is not exactly zero); ``others`` [..., N-1, 2] km,
    ``p_k - p``; ``ranges`` [..., M] km, -1 where missing; ``depth_km`` [..., M] (reference layout
    only, else None); ``origin`` [..., 2] km, the last in-range position (reference layout only,
    else None).
    """

    position: np.ndarray
    heading: np.ndarray
    to_estimate: np.ndarray
    has_estimate: np.ndarray
    others: np.ndarray
    ranges: np.ndarray
    depth_km: np.ndarray | None
    origin: np.ndarray | None


def split_observation(obs: np.ndarray, config: TrackingConfig) -> ObservationParts:
    """Split ``obs [..., obs_dim]`` by ``config.observation_layout`` (paper or reference).

    Paper layout: ``[p, v, (p - q_hat_j)_j, (p_k - p)_k, z_j]``. Reference layout:
    ``[v, p, (q_hat_j - p)_j, (p_k - p)_k, z_j, depth_j, origin]``. The estimate slot is exactly
    zero while target j has no LS estimate; that is what ``has_estimate`` reports.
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
    depth_km = origin = None
    if config.observation_layout == "reference":
        depth_km = obs[..., start + m : start + 2 * m]
        origin = obs[..., start + 2 * m : start + 2 * m + 2]
    to_estimate = to_estimate.reshape(lead + (m, 2)) + 0.0  # + 0.0 turns -0.0 into 0.0
    has_estimate = (to_estimate != 0.0).any(axis=-1)
    heading = np.arctan2(velocity[..., 1], velocity[..., 0])
    return ObservationParts(position, heading, to_estimate, has_estimate, others, ranges, depth_km, origin)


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


# --------------------------------------------------------------------------- base class
class _Policy:
    """Shared call conventions: batch ``__call__``, one-env ``act_dict``, ``reset``."""

    def __init__(self, config: TrackingConfig):
        if not isinstance(config, TrackingConfig):
            raise ValueError(f"config must be a TrackingConfig; got {type(config).__name__}")
        self.config = config
        self.agents = [f"tracker_{i}" for i in range(config.num_trackers)]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``[B, N, 1]`` float32 in [-1, 1] for observations ``[B, N, obs_dim]``."""
        obs = np.asarray(obs)
        expected = (self.config.num_trackers, self.config.obs_dim)
        if obs.ndim != 3 or obs.shape[1:] != expected:
            raise ValueError(f"observations have shape {obs.shape}; expected [B, {expected[0]}, {expected[1]}]")
        action = self._act(split_observation(obs, self.config))
        return np.clip(action, -1.0, 1.0).astype(np.float32)[..., None]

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
        cfg = self.config
        chosen = _choose_target(parts, self.target)
        to_estimate = _take(parts.to_estimate, chosen)  # [B, N, 2] q_hat - p
        known = _take(parts.has_estimate, chosen)
        if self._fixed_radius is not None:
            radius = np.full(chosen.shape, float(self._fixed_radius))
        elif self._depth_from_obs:
            radius = self.radius_for_depth(_take(parts.depth_km, chosen))
        else:
            radius = np.full(chosen.shape, self.radius_km)
        step = cfg.step_length_km
        lookahead = self.lookahead_km if self.lookahead_km is not None else np.maximum(2.0 * step, 0.5 * radius)
        rx, ry = -to_estimate[..., 0], -to_estimate[..., 1]  # p - q_hat
        distance = np.hypot(rx, ry)
        phi = np.arctan2(ry, rx)
        psi = parts.heading
        cross = rx * np.sin(psi) - ry * np.cos(psi)
        sense = np.where(cross >= 0.0, 1.0, -1.0)
        ratio = (distance - radius) / lookahead
        course = phi + sense * (0.5 * math.pi + np.arctan(ratio))
        turn = 2.0 * np.arcsin(np.minimum(step / (2.0 * radius), 1.0))
        course = course + sense * 0.5 * turn / (1.0 + ratio * ratio)
        action = _wrap(course - psi) / cfg.max_yaw_step_rad
        return np.where(known, action, self.pre_estimate_action)


# --------------------------------------------------------------------------- reference orbit
class ReferenceOrbit(_Policy):
    """The public code's ``utilities.circle_path`` (reference section 5.5), per (env, tracker).

    With the heading ``psi`` and the bearing ``beta`` to the estimate (both in [0, 2 pi)), the
    distance ``d = |q_hat - p|`` and ``k`` the call count since the last reset (1 on the first):

    * approach, ``d > 2 r`` or ``k < 4``: bang-bang toward ``beta`` exactly as coded: if
      ``psi - beta > pi`` turn +1 (direction +1); if ``0 < psi - beta < pi`` direction -1 and
      turn -1, or 0 within pi/4; if ``beta - psi > pi`` turn -1 (direction -1); if
      ``0 < beta - psi < pi`` direction +1 and turn +1, or 0 within pi/4; otherwise 0
      (direction kept). The turn ``direction`` is stored per (env, tracker);
    * orbit: ``0.4 (theta + 0.7) direction - (1 - alpha_r)`` with ``theta`` the angle between the
      heading and the bearing (arccos of the unit vectors' dot product, [0, pi]) and
      ``alpha_r = 64.181 r^-0.872`` (r in metres; 1.065 at 110 m);
    * ``k < 2`` (the first call), or no estimate of the followed target yet: -1.

    ``reset(mask)`` sets ``k = 0`` and ``direction = -1`` (the public code's ``k == 1`` reset)
    for those rows; call it after ``env.reset()`` and, with auto-reset, for the rows where
    ``terminated | truncated``. Differences from the public code: (1) the output is clipped to
    [-1, 1] (the public code returns up to about 1.54, i.e. 0.46 rad per step, and its env does
    not clip; our env clips anyway, so the clip only makes the returned action honest); (2) it
    runs on every env and tracker (the public code handles one); (3) while the followed target
    has no estimate (slot exactly zero) the orbit branch would divide by zero (NaN in the public
    code), so that case returns -1 (the tightest turn, so the first LS points are not collinear);
    ``k`` still counts and, while ``k < 4``, the direction is still set from ``beta = 0``.
    A ``reset`` mask of another batch size drops the state (the next call starts fresh).
    """

    def __init__(self, config: TrackingConfig, radius_m: float = REFERENCE_ORBIT_RADIUS_M, target: int | str = "nearest"):
        super().__init__(config)
        if isinstance(radius_m, bool) or not isinstance(radius_m, (int, float)) or not 0 < radius_m < math.inf:
            raise ValueError(f"radius_m={radius_m!r} is invalid; allowed: a finite number > 0 (metres)")
        self.target = _check_target(target, config)
        self.radius_m = float(radius_m)
        self.radius_km = self.radius_m / 1000.0
        self.alpha_r = 64.181 * self.radius_m ** (-0.872)
        self.step_count = np.zeros((0, config.num_trackers), dtype=np.int64)  # k per (env, tracker)
        self.direction = np.zeros((0, config.num_trackers))  # stored turn direction +-1

    def reset(self, mask: np.ndarray | None = None) -> None:
        if mask is None:
            self.step_count[:] = 0
            self.direction[:] = -1.0
            return
        mask = np.asarray(mask, dtype=bool)
        b, n = self.step_count.shape
        if mask.ndim not in (1, 2) or mask.shape[1:] not in ((), (n,)):
            raise ValueError(f"reset mask has shape {mask.shape}; expected (B,) or (B, {n})")
        if mask.shape[0] != b:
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
        return np.where((k < 2) | ~known, -1.0, action)
