"""Hand-written PyTorch learners for the vector tracking env: DDPG, TD3 and SAC.

    from algorithms import SAC, SACConfig
    from rostrack_mpe import tracking_v0

    venv = tracking_v0.vector_env(num_envs=8)
    model = SAC(SACConfig.paper_auto(), venv)
    model.learn(4_000_000, log_dir="runs/saca", checkpoint_dir="runs/saca/ckpt", resume=True)
    actions = model.predict(obs)                      # deterministic: tanh(mean)
    model.save("saca.pt"); model = SAC.load("saca.pt")

A checkpoint records the env (``config.env_id``, ``config.env_kwargs``): ``SAC.load(path).learn(n)``
goes on training on that env, and ``predict`` of a residual learner returns the env's action. Every
file carries a SHA-256 digest checked on load (``CorruptCheckpointError`` if it does not match).

Layout: ``base.py`` (config fields, the loop, acting, logging rows, NaN checks), ``state.py``
(checkpoint state, save/load/resume, sync points), ``validation.py`` (field checks), one file per
algorithm holding its whole gradient step (``ddpg.py``, ``td3.py``, ``sac.py``) and ``updates.py``
(the pieces they share: TD target, critic fit, delays), ``networks.py``, ``optim.py``,
``buffer.py``, ``noise.py``, ``schedules.py``, ``multiagent.py`` (parameter sharing / centralised
critics), ``logger.py``, ``checkpoint.py``, ``envs.py`` (the vector env interface, ``EnvSpec``,
Gymnasium adapter and a toy task).
"""

from algorithms.base import NonFiniteLossError, OffPolicyConfig, OffPolicyLearner
from algorithms.checkpoint import CorruptCheckpointError, latest_checkpoint
from algorithms.ddpg import DDPG, DDPGConfig
from algorithms.envs import EnvSpec, GymVectorEnv, TargetMatchVectorEnv, make_vector_env
from algorithms.sac import SAC, SACConfig
from algorithms.schedules import BatchSizeSchedule, ExponentialDecay
from algorithms.state import read_checkpoint
from algorithms.td3 import TD3, TD3Config

ALGORITHMS: dict[str, type[OffPolicyLearner]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}


def _lookup(name: str) -> type[OffPolicyLearner]:
    key = name.lower() if isinstance(name, str) else name
    if key not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    return ALGORITHMS[key]


def config_class(name: str) -> type[OffPolicyConfig]:
    """The config dataclass of algorithm ``name`` ("ddpg", "td3" or "sac")."""
    return _lookup(name).config_class


def make_learner(name: str, config: OffPolicyConfig | dict | None = None, env=None) -> OffPolicyLearner:
    """A learner by name; ``config`` may be the algorithm's config, a dict of its fields, or None (defaults)."""
    cls = _lookup(name)
    if isinstance(config, dict):
        config = cls.config_class.from_dict(config)
    return cls(config, env)


def load_learner(path, env=None, *, env_kwargs: dict | None = None) -> OffPolicyLearner:
    """Load a checkpoint of any of the algorithms (file, or directory of checkpoints); the
    arguments are those of ``OffPolicyLearner.load``."""
    from algorithms import checkpoint as ckpt

    file = ckpt.resolve(path)
    state = read_checkpoint(file)
    return _lookup(state["algorithm"])._from_state(state, file, env, env_kwargs)


__all__ = [
    "ALGORITHMS",
    "BatchSizeSchedule",
    "CorruptCheckpointError",
    "DDPG",
    "DDPGConfig",
    "EnvSpec",
    "ExponentialDecay",
    "GymVectorEnv",
    "NonFiniteLossError",
    "OffPolicyConfig",
    "OffPolicyLearner",
    "SAC",
    "SACConfig",
    "TD3",
    "TD3Config",
    "TargetMatchVectorEnv",
    "config_class",
    "latest_checkpoint",
    "load_learner",
    "make_learner",
    "make_vector_env",
    "read_checkpoint",
]
