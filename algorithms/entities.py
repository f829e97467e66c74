"""Per-entity, egocentric features of the tracking observation, for networks that fly any N x M.

A tracker's observation in the paper layout (``rostrack_mpe._kernels.observe``) is, with N trackers
and M targets,

    [p (2, km), v (2, m/s), p - q_hat_j (2 per target, km; 0 without an estimate),
     p_k - p (2 per other tracker, km), z_j (1 per target, km; -1 when missing)]

and, when the estimator carries velocity (EKF, PF), per target ``[vx_j, vy_j (m/s), spread_j (km)]``.
Its size depends on N and M, so an MLP on it is tied to one team size. ``entity_features`` cuts it
into a set of *target tokens* and a set of *other-tracker tokens* whose sizes do not depend on N or M
(the DeepSets networks of ``algorithms.networks`` encode each token with one shared MLP and pool).

Every vector is rotated into the tracker's own heading frame (x along its velocity, y to its left)
and the absolute position p is dropped, so the features, and a network on them, do not change when
the whole scene is shifted or rotated. Lengths are divided by ``LENGTH_SCALE_KM`` (0.5 km, the
scale of the initial geometry) so the inputs are of order 1; velocities stay in m/s (the targets
move at 0.1-0.9 m/s). Target token (``target_feature_dim``: 6, or 10 with velocity), in the order

    [dx, dy, (vx, vy), |d|, (|v|), z, has_range, has_estimate, (spread)]

    dx, dy, |d|    the estimate relative to the tracker, d = q_hat_j - p, rotated, / 0.5 km
                   (0 without an estimate)
    vx, vy, |v|    the estimated target velocity, rotated, m/s                    (with velocity)
    z              the range z_j / 0.5 km (0 when missing)
    has_range      1 if z_j was measured this step
    has_estimate   1 if the estimator has a position for target j (the observation writes
                   p - q_hat = 0 without one; with velocity also spread > 0)
    spread         log(1 + spread_j in metres) / 4 (1 m -> 0.17, 50 m -> 0.98)    (with velocity)

Other-tracker token (``TRACKER_FEATURES`` = 3): ``[dx, dy, |d|]`` for d = p_k - p, rotated, / 0.5 km.
There are no self features: after removing position and heading only the speed is left, which is
a constant of the env.

``EntityLearnerMixin`` gives DDPG, TD3 and SAC the ``network="deepsets"`` plumbing: the layout of
the env they train on, and ``set_entity_layout`` to predict zero-shot on another N x M.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from algorithms.envs import residual_composer
from algorithms.multiagent import SharedLayout

NETWORKS = ("mlp", "deepsets")
LENGTH_SCALE_KM = 0.5
SPREAD_LOG_DIVISOR = 4.0
TRACKER_FEATURES = 3


def target_feature_dim(velocity: bool) -> int:
    """Features of one target token: 6, or 10 when the estimator carries velocity."""
    return 10 if velocity else 6


@dataclass(frozen=True)
class EntityLayout:
    """Where the entities sit in a paper-layout observation: N trackers, M targets, and whether the
    per-target velocity and spread slots are present (``TrackingConfig.estimator_has_velocity``)."""

    num_trackers: int
    num_targets: int
    velocity: bool

    def __post_init__(self) -> None:
        for name in ("num_trackers", "num_targets"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"EntityLayout.{name}={value!r} is invalid; allowed: an integer >= 1")
            object.__setattr__(self, name, int(value))
        if not isinstance(self.velocity, (bool, np.bool_)):
            raise ValueError(f"EntityLayout.velocity={self.velocity!r} is invalid; allowed: True or False")
        object.__setattr__(self, "velocity", bool(self.velocity))

    @classmethod
    def from_tracking_config(cls, config: Any) -> EntityLayout:
        """The layout of a ``TrackingConfig``'s observation (paper layout only)."""
        if config.observation_layout != "paper":
            raise ValueError(
                f"observation_layout={config.observation_layout!r} is not supported by the entity network; "
                "allowed: 'paper'"
            )
        return cls(config.num_trackers, config.num_targets, bool(config.estimator_has_velocity))

    @classmethod
    def from_env_kwargs(cls, env_kwargs: dict[str, Any]) -> EntityLayout:
        """The layout of the tracking env that ``algorithms.envs.make_vector_env("tracking", ...)``
        builds from ``env_kwargs`` (``TrackingConfig`` fields, residual keys ignored)."""
        from rostrack_mpe.config import TrackingConfig

        fields = {k: v for k, v in env_kwargs.items() if k not in ("residual_base", "residual_scale")}
        return cls.from_tracking_config(TrackingConfig.from_dict(fields))

    @property
    def target_features(self) -> int:
        return target_feature_dim(self.velocity)

    @property
    def obs_dim(self) -> int:
        """4 + 2M + 2(N - 1) + M, plus 3M with velocity (``TrackingConfig.obs_dim``)."""
        n, m = self.num_trackers, self.num_targets
        return 4 + 3 * m + 2 * (n - 1) + (3 * m if self.velocity else 0)

    def describe(self) -> str:
        return f"{self.num_trackers} x {self.num_targets}{' with velocity' if self.velocity else ''} (obs_dim {self.obs_dim})"


def _as_float(mask, like):
    return mask.to(like.dtype) if isinstance(mask, torch.Tensor) else mask.astype(like.dtype)


@functools.lru_cache(maxsize=128)
def _gather(layout: EntityLayout, device: str | None):
    """The observation columns of the 2-vectors ``entity_features`` rotates, in the order
    ``v, (rel_j, vel_j) per target, rel_k per other tracker`` (no vel_j without velocity), and the
    real factor each is scaled by (numpy arrays, or torch tensors on ``device``)."""
    n, m = layout.num_trackers, layout.num_targets
    vel0 = 4 + 3 * m + 2 * (n - 1)
    columns, weights = [2, 3], []
    for j in range(m):
        columns += [4 + 2 * j, 5 + 2 * j]
        weights.append(-1.0 / LENGTH_SCALE_KM)  # d = q_hat - p = -(p - q_hat)
        if layout.velocity:
            columns += [vel0 + 3 * j, vel0 + 3 * j + 1]
            weights.append(1.0)  # m/s
    for k in range(n - 1):
        columns += [4 + 2 * m + 2 * k, 5 + 2 * m + 2 * k]
        weights.append(1.0 / LENGTH_SCALE_KM)
    columns, weights = np.array(columns, np.int64), np.array(weights, np.float32)
    if device is None:
        return columns, weights
    return torch.from_numpy(columns).to(device), torch.from_numpy(weights).to(device)


def entity_features(obs, layout: EntityLayout, vectorized: bool = False):
    """Observations ``[..., obs_dim]`` (numpy or torch, float32) -> ``(targets [..., M, F_t],
    trackers [..., N - 1, 3])`` in the tracker's heading frame (see the module docstring).

    Torch (training batches): all 2-vectors are gathered at once (one indexing op) and rotated
    together, which keeps the op count low. Numpy (acting) runs one numba loop over the rows, or,
    with ``vectorized=True``, the torch code's numpy twin (the tests compare all three)."""
    if obs.shape[-1] != layout.obs_dim:
        raise ValueError(
            f"observations have {obs.shape[-1]} features; the entity layout {layout.describe()} expects "
            f"{layout.obs_dim} (set the learner's layout for this env: set_entity_layout)"
        )
    n, m = layout.num_trackers, layout.num_targets
    lead = tuple(obs.shape[:-1])
    if not isinstance(obs, torch.Tensor) and not vectorized:
        # acting: one compiled loop instead of ~30 numpy calls of ~5 us each
        rows = np.ascontiguousarray(obs, dtype=np.float32).reshape(-1, obs.shape[-1])
        targets = np.empty((rows.shape[0], m, layout.target_features), np.float32)
        trackers = np.empty((rows.shape[0], n - 1, TRACKER_FEATURES), np.float32)
        _features_kernel()(rows, n, m, layout.velocity, targets, trackers)
        return targets.reshape(lead + targets.shape[1:]), trackers.reshape(lead + trackers.shape[1:])
    per_target = 2 if layout.velocity else 1  # vectors per target
    count = per_target * m + n - 1
    if isinstance(obs, torch.Tensor):
        xp, cat = torch, torch.cat
        columns, weights = _gather(layout, str(obs.device))
        vectors = obs.index_select(-1, columns).view(lead + (count + 1, 2))
    else:
        xp, cat = np, np.concatenate
        columns, weights = _gather(layout, None)
        vectors = obs[..., columns].reshape(lead + (count + 1, 2))
    heading = vectors[..., 0:1, :]  # [..., 1, 2]
    unit = heading / xp.sqrt((heading * heading).sum(-1, keepdims=True)).clip(min=1e-12)
    cos, sin = unit[..., 0:1], unit[..., 1:2]  # [..., 1, 1]
    scaled = vectors[..., 1:, :] * weights[:, None]  # [..., count, 2]
    x, y = scaled[..., 0:1], scaled[..., 1:2]
    planar = cat((cos * x + sin * y, cos * y - sin * x), -1)  # rotated by minus the heading
    length = xp.sqrt((scaled * scaled).sum(-1, keepdims=True))  # [..., count, 1]

    z0 = 4 + 2 * m + 2 * (n - 1)
    z = obs[..., z0 : z0 + m]
    has_range = _as_float(z >= 0.0, obs)
    target_length = length[..., : per_target * m, 0].reshape(lead + (m, per_target))
    known = target_length[..., 0] > 0.0
    scalars = [z * has_range * (1.0 / LENGTH_SCALE_KM), has_range]
    if layout.velocity:
        spread = obs[..., z0 + m + 2 : z0 + 4 * m : 3]
        known = known | (spread > 0.0)
        scalars += [_as_float(known, obs), xp.log1p(spread.clip(min=0.0) * 1000.0) * (1.0 / SPREAD_LOG_DIVISOR)]
    else:
        scalars.append(_as_float(known, obs))
    target_planar = planar[..., : per_target * m, :].reshape(lead + (m, 2 * per_target))
    targets = cat((target_planar, target_length, xp.stack(scalars, -1)), -1)
    trackers = cat((planar[..., per_target * m :, :], length[..., per_target * m :, :]), -1)
    return targets, trackers


@functools.cache
def _features_kernel():
    """``entity_features`` for numpy rows ``[R, obs_dim]`` as a numba loop, compiled on first use."""
    from numba import njit

    @njit(cache=True)
    def kernel(obs, n, m, velocity, targets, trackers):
        inv_scale = 1.0 / LENGTH_SCALE_KM
        z0 = 4 + 2 * m + 2 * (n - 1)
        v0 = z0 + m
        for r in range(obs.shape[0]):
            o = obs[r]
            speed = math.sqrt(o[2] * o[2] + o[3] * o[3])
            speed = max(speed, 1e-12)
            c, s = o[2] / speed, o[3] / speed
            for j in range(m):
                dx, dy = -o[4 + 2 * j] * inv_scale, -o[5 + 2 * j] * inv_scale
                z = o[z0 + j]
                has_z = 1.0 if z >= 0.0 else 0.0
                t = targets[r, j]
                t[0] = c * dx + s * dy
                t[1] = c * dy - s * dx
                if velocity:
                    vx, vy, spread = o[v0 + 3 * j], o[v0 + 3 * j + 1], o[v0 + 3 * j + 2]
                    t[2] = c * vx + s * vy
                    t[3] = c * vy - s * vx
                    t[4] = math.sqrt(dx * dx + dy * dy)
                    t[5] = math.sqrt(vx * vx + vy * vy)
                    t[6] = z * has_z * inv_scale
                    t[7] = has_z
                    t[8] = 1.0 if (dx != 0.0 or dy != 0.0 or spread > 0.0) else 0.0
                    t[9] = math.log1p(max(spread, 0.0) * 1000.0) / SPREAD_LOG_DIVISOR
                else:
                    t[2] = math.sqrt(dx * dx + dy * dy)
                    t[3] = z * has_z * inv_scale
                    t[4] = has_z
                    t[5] = 1.0 if (dx != 0.0 or dy != 0.0) else 0.0
            for k in range(n - 1):
                kx, ky = o[4 + 2 * m + 2 * k] * inv_scale, o[5 + 2 * m + 2 * k] * inv_scale
                trackers[r, k, 0] = c * kx + s * ky
                trackers[r, k, 1] = c * ky - s * kx
                trackers[r, k, 2] = math.sqrt(kx * kx + ky * ky)

    return kernel


class EntitySharedLayout(SharedLayout):
    """``SharedLayout`` whose actor input takes the observation size of the array it is given, so a
    learner can act on observations of another N x M than the one it trains on."""

    def policy_obs(self, obs):
        return obs.reshape(1, -1, obs.shape[-1])


def resolve_entity_layout(env, config, spec) -> EntityLayout:
    """The layout a ``network="deepsets"`` learner trains on: its env's ``config`` (a
    ``rostrack_mpe`` vector env, or a wrapper that forwards ``config`` such as
    ``ResidualVectorEnv``), else the tracking env its ``config.env_kwargs`` describe. The result
    must give the learner's observation size."""
    from rostrack_mpe.config import TrackingConfig

    env_config = getattr(env, "config", None) if env is not None else None
    if isinstance(env_config, TrackingConfig):
        layout, source = EntityLayout.from_tracking_config(env_config), "the env's config"
    elif env is None and config.env_id == "tracking":
        layout, source = EntityLayout.from_env_kwargs(config.env_kwargs), "config.env_kwargs"
    else:
        raise ValueError(
            "network='deepsets' needs a rostrack tracking env: pass env= a rostrack_mpe vector env "
            f"(this one, {type(env).__name__}, has no TrackingConfig `config`), or env_id='tracking' with env_kwargs"
        )
    if layout.obs_dim != spec.obs_dim:
        raise ValueError(
            f"network='deepsets': {source} gives the layout {layout.describe()}, but the learner's observations "
            f"have {spec.obs_dim} features; pass env= the env it was trained on, or env_kwargs with its "
            "num_trackers, num_targets and estimator"
        )
    return layout


def coerce_layout(layout) -> EntityLayout:
    """An ``EntityLayout``, or one from a ``TrackingConfig``."""
    if isinstance(layout, EntityLayout):
        return layout
    if hasattr(layout, "observation_layout") and hasattr(layout, "num_targets"):
        return EntityLayout.from_tracking_config(layout)
    raise ValueError(f"layout={layout!r} is invalid; allowed: an EntityLayout or a TrackingConfig")


class EntityLearnerMixin:
    """The ``network="deepsets"`` side of a learner (mixed into DDPG, TD3, SAC before
    ``OffPolicyLearner``). With ``network="mlp"`` nothing here runs and ``entity_layout`` is None.

    ``train_entity_layout`` is the layout of the env the learner trains on (fixed);
    ``entity_layout`` the one its networks read now, which ``predict`` accepts. Zero-shot::

        learner = SAC.load("runs/team3x3/checkpoints/final.pt")
        learner.set_entity_layout(TrackingConfig(num_trackers=5, num_targets=5, estimator="ekf"))
        actions = learner.predict(obs_5x5)              # [B, 5, obs_dim of 5 x 5]
        with learner.using_entity_layout(layout_2x2):   # or temporarily
            actions = learner.predict(obs_2x2)

    Training (``learn``, ``train``) needs the training layout back.
    """

    entity_layout: EntityLayout | None = None
    train_entity_layout: EntityLayout | None = None

    def _init_entity_layout(self) -> EntityLayout:
        """Called by ``_build`` for ``network="deepsets"``: the training layout, and a replay/acting
        layout that accepts any observation size."""
        if self.config.multi_agent != "shared":
            raise ValueError(
                f"network='deepsets' supports multi_agent='shared' only; got {self.config.multi_agent!r}"
            )
        layout = resolve_entity_layout(self.env, self.config, self.spec)
        self.train_entity_layout = self.entity_layout = layout
        spec = self.spec
        if self.num_seeds == 1:  # a seed ensemble's update engine keeps its seed-stacked layout (it never acts)
            self.layout = EntitySharedLayout(spec.num_agents, spec.obs_dim, spec.action_dim)
        return layout

    def set_entity_layout(self, layout) -> EntityLayout | None:
        """Make the networks read observations of ``layout`` (an ``EntityLayout`` or a
        ``TrackingConfig`` of paper layout, with the same velocity slots as the training env);
        returns the previous layout. A residual learner's base path is rebuilt for that config
        (so it needs the config, or the training layout back)."""
        if self.train_entity_layout is None:
            raise ValueError(
                f"set_entity_layout needs network='deepsets'; this learner has network={self.config.network!r}"
            )
        given, layout = layout, coerce_layout(layout)  # a TrackingConfig given is kept for the base path
        if layout.velocity != self.train_entity_layout.velocity:
            have = "carries" if self.train_entity_layout.velocity else "does not carry"
            raise ValueError(
                f"the networks were built for an estimator that {have} target velocity; the layout "
                f"{layout.describe()} differs (use an estimator of the same kind: ekf/pf vs ls)"
            )
        composer = self.to_env_action
        if composer is not None:
            # a residual learner's predict adds a base path, which must be built for this env's size
            if not isinstance(given, EntityLayout):
                composer = composer.for_config(given)
            elif layout == self.train_entity_layout:
                composer = residual_composer(self.config.env_id, self.config.env_kwargs)
            else:
                raise ValueError(
                    "a residual learner's base path is built for an env config: pass the TrackingConfig, not a layout"
                )
        previous = self.entity_layout
        for net in self._networks().values():
            net.layout = layout
        self.entity_layout = layout
        self.to_env_action = composer
        return previous

    @contextlib.contextmanager
    def using_entity_layout(self, layout) -> Iterator[EntityLayout]:
        """``set_entity_layout(layout)`` for the ``with`` block, then back to the previous one."""
        previous = self.set_entity_layout(layout)
        try:
            yield self.entity_layout
        finally:
            self.set_entity_layout(previous)

    def _require_train_layout(self) -> None:
        if self.entity_layout != self.train_entity_layout:
            raise ValueError(
                f"the networks read the layout {self.entity_layout.describe()}, the learner trains on "
                f"{self.train_entity_layout.describe()}: set_entity_layout(learner.train_entity_layout) first"
            )

    def learning(self, *args, **kwargs):
        self._require_train_layout()
        return super().learning(*args, **kwargs)

    def train(self, *args, **kwargs) -> None:
        self._require_train_layout()
        return super().train(*args, **kwargs)


def entity_sizes(hidden_sizes: tuple[int, ...]) -> tuple[int, int]:
    """The per-entity encoders' layer sizes for a network with ``hidden_sizes``: two layers of the
    last hidden size (32 for the paper's [64, 32]; the pooled vector then has 4 x 32 features).
    Wider encoders cost time in every elementwise op over ``[E, B, M, H]``; 32 is enough for
    tokens of 3 to 10 features."""
    return (hidden_sizes[-1], hidden_sizes[-1])


__all__ = [
    "EntityLayout",
    "EntityLearnerMixin",
    "EntitySharedLayout",
    "LENGTH_SCALE_KM",
    "NETWORKS",
    "TRACKER_FEATURES",
    "coerce_layout",
    "entity_features",
    "entity_sizes",
    "resolve_entity_layout",
    "target_feature_dim",
]
