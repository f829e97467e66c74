"""Run config -> learner: the module that builds and loads the learners of ``algorithms/``.

The learner's config class (``cls.config_class``, a frozen dataclass with ``from_dict``) gets the
``[algo]`` table (seed, parallel envs, device, threads, logging and checkpoint cadence included,
with the learner's defaults; ``device = "auto"`` is resolved here, ``resolved_device``) and the
whole env: ``env_id="tracking"``, ``env_kwargs`` =
every ``[env]`` field plus ``residual_base`` / ``residual_scale`` for a residual run
(``env_kwargs``). The learner builds its env from them (``algorithms.envs.make_vector_env``), so
every checkpoint records it: ``SAC.load(final.pt)`` rebuilds that env, and a ``--resume`` whose env
differs from the checkpoint's is refused, with or without config.toml. ``algorithms`` is imported
only when a learner is needed (it imports torch).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from experiments.config import ALGORITHMS, NONE_WORDS, ConfigError, RunConfig
from experiments.errors import UserError

NOT_IN_ALGO = ("env_id", "env_kwargs")  # the env comes from [env]


def algorithms_package():
    """The ``algorithms`` package, or a one-line UserError if it cannot be imported."""
    try:
        import algorithms
    except ImportError as exc:
        raise UserError(f"the learners (package 'algorithms') cannot be imported: {exc}") from None
    return algorithms


def learner_class(name: str) -> type:
    """The learner class for ``name`` ("ddpg", "td3", "sac")."""
    if name not in ALGORITHMS:
        raise UserError(f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    alg = algorithms_package()
    registry = getattr(alg, "ALGORITHMS", None) or getattr(alg, "LEARNERS", None)
    if isinstance(registry, dict) and name in registry:
        return registry[name]
    for attr in (name.upper(), name.capitalize()):
        cls = getattr(alg, attr, None)
        if isinstance(cls, type):
            return cls
    raise UserError(f"the learners package has no {name!r} learner (expected algorithms.{name.upper()})")


def learner_config(cfg: RunConfig) -> Any:
    """The learner's config object for a run config; errors name the file and the [algo] key."""
    import dataclasses

    cls = learner_class(cfg.run.algorithm)
    fields = {f.name: f for f in dataclasses.fields(cls.config_class)}
    source = cfg.source or "<config>"
    values: dict[str, Any] = {}
    for key, value in cfg.algo.items():
        if key in NOT_IN_ALGO:
            raise ConfigError(f"{source}: [algo] {key}: the env is configured in [env]")
        if key not in fields:
            import difflib

            allowed = [f for f in fields if f not in NOT_IN_ALGO]
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"{source}: [algo] unknown key {key!r} for {cfg.run.algorithm}{hint}; allowed: {', '.join(allowed)}"
            )
        if isinstance(value, str) and value.lower() in NONE_WORDS and "None" in str(fields[key].type):
            value = None  # TOML has no None: an optional field's None is written "none"
        values[key] = tuple(value) if isinstance(value, list) else value
    if "device" in values:
        values["device"] = resolved_device(values["device"])
    values["env_id"], values["env_kwargs"] = "tracking", env_kwargs(cfg)
    try:
        return cls.config_class.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: [algo] {exc}") from None


def resolved_device(device: Any) -> Any:
    """``[algo] device = "auto"``: "cuda" where torch sees a GPU, else "cpu" (a convenience of the
    config file; the learner takes a torch device string). Any other value is the learner's to check."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def env_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """The learner config's ``env_kwargs`` for a run: every ``[env]`` field, plus the residual base
    and scale of ``[run]`` when it learns residuals."""
    from algorithms.envs import tracking_env_kwargs

    return tracking_env_kwargs(cfg.env, cfg.run.residual_base, cfg.run.residual_scale)


def make_env(cfg: RunConfig, num_envs: int | None = None) -> Any:
    """The training env, as the learner builds it: the vector env of ``[env]``, wrapped for
    residual actions if ``[run] residual_base`` names a base path."""
    from algorithms.envs import make_vector_env

    return make_vector_env("tracking", num_envs or learner_config(cfg).num_envs, **env_kwargs(cfg))


def build_learner(cfg: RunConfig) -> Any:
    """A new learner for a run; it builds its env from its config (``env_kwargs``)."""
    return learner_class(cfg.run.algorithm)(learner_config(cfg))


def load_learner(checkpoint: str | Path, cfg: RunConfig) -> Any:
    """An inference-ready learner from a checkpoint file of the run ``cfg`` (its config.toml):
    that config gives the env of a format-1 checkpoint and must match a format-2 one's. A damaged
    file, another algorithm or another env is a one-line UserError."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise UserError(f"checkpoint {checkpoint} does not exist")
    try:
        return learner_class(cfg.run.algorithm).load(checkpoint, env_kwargs=env_kwargs(cfg))
    except ValueError as exc:  # CorruptCheckpointError, another algorithm or format, an env unlike config.toml's
        raise UserError(str(exc)) from None
