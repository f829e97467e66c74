"""Turn what a user types (a baseline name, a run folder, a checkpoint, a shipped policy) into a policy.

A policy is anything with ``__call__(obs [B, N, obs_dim]) -> actions [B, N, 1]`` and
``reset(mask)`` (a no-op for stateless ones). ``resolve_policy`` returns a ``PolicySpec``: a name,
the env config the policy was trained on (None for baselines) and ``make(config)``, which builds
the policy for the env config it will be evaluated on.

Accepted specs, tried in this order:

1. a baseline name: ``predefined`` (``rostrack_mpe.policies.PredefinedPath``), ``reference-orbit``
   (``ReferenceOrbit``, the public code's controller, unclipped as it flies there),
   ``reference-orbit-clipped`` (``ReferenceOrbit(clipped=True)``, rostrack's earlier version:
   clipped to [-1, 1], -1 before the first estimate), ``straight`` (``StraightRun``), ``lead``
   (``LeadPath``, for moving targets with a velocity-carrying estimator), ``assignment``
   (``AssignmentPath``, several trackers and targets), ``predefined-truth`` (``TruthCircle``: the
   circle around the true target, a diagnostic that reads the env's state);
2. a path to a run folder (``runs/<name>``, holding ``config.toml`` and ``checkpoints/``), or to a
   checkpoint file inside one (``runs/<name>/checkpoints/final.pt``);
3. the name of a shipped policy (a folder under ``experiments/checkpoints/``, same layout as a
   run folder), e.g. ``saca-test2b-15m``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments.config import BASELINES
from experiments.errors import UserError
from experiments.learners import load_learner

SHIPPED_DIR = Path(__file__).resolve().parent / "checkpoints"
CHECKPOINT_SUFFIXES = (".pt",)
FINAL_CHECKPOINT = "final.pt"


@dataclass
class PolicySpec:
    name: str
    kind: str  # "baseline" or "learned"
    make: Callable[[Any], Any]  # TrackingConfig -> policy
    train_config: Any = None  # RunConfig of the run that produced it (learned only)
    source: str = ""  # folder or checkpoint path

    @property
    def env_config(self) -> Any:
        return None if self.train_config is None else self.train_config.env


class LearnedPolicy:
    """A trained learner as a deterministic policy: ``predict(obs, deterministic=True)``. A rostrack
    learner of a residual run returns the env's action itself (its config records the residual
    env; ``algorithms.base``); only for a learner without ``to_env_action`` (a stand-in that
    returns corrections) is the run's base path added here, with the same
    ``rostrack_mpe.residual.compose``."""

    def __init__(self, learner: Any, name: str, obs_dim: int, residual_base: Any = None, residual_scale: float = 1.0):
        self.learner = learner
        self.name = name
        self.obs_dim = obs_dim
        self.residual_base = residual_base
        self.residual_scale = residual_scale

    @classmethod
    def of_run(cls, learner: Any, cfg: Any, name: str | None = None) -> LearnedPolicy:
        """The policy a run config trains: its observation size and, for a learner that does not
        compose residuals itself, the run's residual base. The base is built from the run's own env
        config, so the policy stays the same function of the observation on whatever env it is
        evaluated."""
        base = None
        if cfg.run.residual_base and getattr(learner, "to_env_action", None) is None:
            from rostrack_mpe.residual import residual_base

            base = residual_base(cfg.run.residual_base, cfg.env)
        return cls(learner, cfg.run.name if name is None else name, cfg.env.obs_dim, base, cfg.run.residual_scale)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise UserError(
                f"policy {self.name!r} was trained on observations of size {self.obs_dim}; this env gives {obs.shape[-1]} "
                "(evaluate it on the env config it was trained on)"
            )
        actions = np.asarray(self.learner.predict(obs, deterministic=True), dtype=np.float64).reshape(obs.shape[:2] + (1,))
        if self.residual_base is None:
            return actions
        from rostrack_mpe.residual import compose

        return compose(self.residual_base(obs), actions, self.residual_scale)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """The actors are feed-forward; a residual base with per-episode state (the assignment
        path) restarts for the envs in ``mask``."""
        for base in (getattr(self.learner, "to_env_action", None), self.residual_base):
            if base is not None:
                base.reset(mask)


def baseline(name: str, config: Any) -> Any:
    from rostrack_mpe.policies import AssignmentPath, LeadPath, PredefinedPath, ReferenceOrbit, StraightRun

    classes = {
        "predefined": PredefinedPath,
        "reference-orbit": ReferenceOrbit,
        "reference-orbit-clipped": functools.partial(ReferenceOrbit, clipped=True),
        "straight": StraightRun,
        "lead": LeadPath,
        "assignment": AssignmentPath,
        "predefined-truth": TruthCircle,
    }
    policy = classes[name](config)
    policy.name = name
    return policy


class TruthCircle:
    """A diagnostic yardstick, not a controller: the predefined circle flown around the *true*
    targets (it reads the env's state, which no real vehicle knows). Against ``predefined`` it shows
    how much of the error comes from following a noisy estimate rather than from the filter."""

    def __init__(self, config: Any):
        from rostrack_mpe.policies import PredefinedPath

        if config.observation_layout != "paper":
            raise UserError("predefined-truth needs observation_layout = 'paper'")
        self.path = PredefinedPath(config)
        self.num_targets = config.num_targets
        self.venv = None

    def bind(self, venv: Any) -> None:
        """The env whose true target positions it reads (evaluation calls this)."""
        self.venv = venv

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.venv is None:
            raise UserError("predefined-truth reads the true targets: it runs only inside `rostrack evaluate` / `bench`")
        state = self.venv.world.state
        truth = np.array(obs, dtype=np.float32, copy=True)
        offsets = state.tracker_pos[:, :, None, :] - state.target_pos[:, None, :, :]  # p - q_j, [B, N, M, 2]
        truth[:, :, 4 : 4 + 2 * self.num_targets] = offsets.reshape(obs.shape[0], obs.shape[1], -1)
        return self.path(truth)

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.path.reset(mask)


def shipped_policies() -> list[str]:
    if not SHIPPED_DIR.is_dir():
        return []
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if not p.name.startswith(".") and (p / "config.toml").is_file())  # .*: being shipped


def find_checkpoint(run_dir: Path) -> Path:
    """``checkpoints/final.pt`` of a run folder, else its newest ``checkpoints/*.pt``."""
    folder = run_dir / "checkpoints"
    final = folder / FINAL_CHECKPOINT
    if final.is_file():
        return final
    candidates = sorted(folder.glob("checkpoint_*.pt")) if folder.is_dir() else []  # zero-padded episode counts
    if not candidates:
        raise UserError(f"{run_dir}: no checkpoint in {folder} (did the training finish?)")
    return candidates[-1]


def run_dir_of_checkpoint(checkpoint: Path) -> Path:
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        if (folder / "config.toml").is_file():
            return folder
    raise UserError(
        f"{checkpoint}: cannot find the run's config.toml next to the checkpoint or one folder up; "
        "a checkpoint must stay inside its run folder (runs/<name>/checkpoints/)"
    )


def resolve_policy(spec: str) -> PolicySpec:
    """A baseline name, a run folder, a checkpoint file or a shipped policy name -> ``PolicySpec``."""
    if spec in BASELINES:
        return PolicySpec(name=spec, kind="baseline", make=lambda config, _n=spec: baseline(_n, config))
    path = Path(spec)
    if not path.exists() and "/" not in spec and (SHIPPED_DIR / spec).is_dir():
        path = SHIPPED_DIR / spec
    if not path.exists():
        shipped = ", ".join(shipped_policies()) or "none"
        raise UserError(
            f"policy {spec!r} not found; allowed: a baseline ({', '.join(BASELINES)}), a run folder, "
            f"a checkpoint file (.pt), or a shipped policy ({shipped})"
        )
    if path.is_dir():
        if not (path / "config.toml").is_file():
            raise UserError(f"{path}: not a run folder (no config.toml)")
        run_dir, checkpoint = path, find_checkpoint(path)
    else:
        if path.suffix not in CHECKPOINT_SUFFIXES:
            raise UserError(f"{path}: not a checkpoint; allowed: a run folder or a {'/'.join(CHECKPOINT_SUFFIXES)} file")
        run_dir, checkpoint = run_dir_of_checkpoint(path), path
    from experiments.config import load_config

    run_config = load_config(run_dir / "config.toml")
    name = run_dir.name if run_dir.parent == SHIPPED_DIR else run_config.run.name

    def make(config: Any, _checkpoint: Path = checkpoint, _run: Any = run_config, _name: str = name) -> LearnedPolicy:
        learner = load_learner(_checkpoint, _run)
        policy = LearnedPolicy.of_run(learner, _run, _name)
        if getattr(learner, "entity_layout", None) is not None and config is not None:
            # an entity (DeepSets) policy flies any number of trackers and targets: read this env's
            try:
                learner.set_entity_layout(config)
            except ValueError as exc:
                raise UserError(f"policy {_name!r} cannot fly this env: {exc}") from None
            policy.obs_dim = config.obs_dim
        return policy

    return PolicySpec(name=name, kind="learned", make=make, train_config=run_config, source=str(checkpoint))
